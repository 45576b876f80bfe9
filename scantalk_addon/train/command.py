"""`python -m scantalk_addon train ...` and `... evaluate ...`: their flags and what they run.

Kept out of cli.py so that cli.py only registers the two subcommands (`add_commands`) and hands
the parsed arguments over (`run`). Only argparse is imported here at module level: `--help` stays
instant, torch loads when a command runs.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _subjects(value: str) -> list[str]:
    names = [s.strip() for s in value.replace(" ", ",").split(",") if s.strip()]
    if not names:
        raise argparse.ArgumentTypeError("give subject ids separated by commas")
    return names


def _positive(value: str) -> int:
    try:
        n = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {value!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"{value} must be at least 1")
    return n


def add_commands(sub: argparse._SubParsersAction) -> None:
    """Register `train` and `evaluate` on the CLI's subparsers."""
    tr = sub.add_parser(
        "train", help="train or fine-tune ScanTalk (the official recipe; torchrun for several processes)",
        description="Train on the official processed datasets (DIR/vocaset, DIR/Biwi_6, DIR/Multiface) or a "
                    "studio folder with manifest.json. Writes RUN/checkpoint.pth.tar (official format), "
                    "RUN/log.csv and RUN/tensorboard/. See docs/training.md.")
    tr.add_argument("--data", required=True, metavar="DIR", help="dataset folder (see docs/training.md)")
    tr.add_argument("--out", required=True, metavar="RUN", help="run folder: checkpoint, log.csv, tensorboard/")
    tr.add_argument("--init", metavar="CKPT", help="start from this checkpoint (default: the installed weights)")
    tr.add_argument("--from-scratch", action="store_true",
                    help="keep only --init's HuBERT; initialise the rest as the official constructor does")
    length = tr.add_mutually_exclusive_group()
    length.add_argument("--epochs", type=_positive, help="epochs to run (default 200, the official)")
    length.add_argument("--steps", type=_positive, help="optimiser steps to run in all")
    tr.add_argument("--loss", choices=("mse", "masked"), default="mse",
                    help="mse (the released training) or masked (rec + lip + velocity, weights 1/1/1)")
    tr.add_argument("--lr", type=float, default=1e-4, help="Adam learning rate (default 1e-4)")
    tr.add_argument("--no-shuffle", action="store_true", help="training sentences in sorted file-name order")
    tr.add_argument("--no-audio-dropout", action="store_true",
                    help="HuBERT's dropouts, LayerDrop and SpecAugment off")
    tr.add_argument("--as-released", action="store_true",
                    help="reproduce the official bugs: no gradient clipping, velocity over vertices")
    tr.add_argument("--train", choices=("all", "decoder"), default="all",
                    help="all: HuBERT fine-tuned, its CNN frozen (official); decoder: HuBERT frozen entirely")
    tr.add_argument("--train-subjects", type=_subjects, metavar="S,S,...", help="default: the official split")
    tr.add_argument("--val-subjects", type=_subjects, metavar="S,S,...", help="default: the official split")
    tr.add_argument("--device", default="cpu", help="cpu, cuda, cuda:N or auto (default cpu)")
    tr.add_argument("--batch", type=_positive,
                    help="samples per optimiser step over all ranks (default: one per rank; official 1)")
    tr.add_argument("--seed", type=int, default=0, help="shuffling and dropout seed (default 0)")
    tr.add_argument("--save-every", type=int, default=50, metavar="N",
                    help="also checkpoint every N steps (default 50; 0: only at epoch ends)")
    tr.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    tr.add_argument("--threads", type=_positive, help="torch CPU threads per process (default 1: see docs/training.md)")
    tr.add_argument("--chunk", type=_positive, help="decoder frames per backward chunk (default: by memory)")
    tr.add_argument("--no-progress", action="store_true", help="no progress line on stderr")
    tr.add_argument("--no-cache", action="store_true", help="do not read or write the operator cache")

    ev = sub.add_parser(
        "evaluate", help="LVE, MVE, FDD, ABS-FDD as the official metrics (checkpoint on data, or files)",
        description="Either --checkpoint C --data DIR (the test split), or --pred X --gt Y --template T "
                    "--lips L --upper U (two .npy files or two folders of them). Writes --out metrics.json.")
    ev.add_argument("--checkpoint", metavar="CKPT", help="checkpoint to evaluate (default: the installed weights)")
    ev.add_argument("--data", metavar="DIR", help="dataset folder (its test split)")
    ev.add_argument("--subjects", type=_subjects, metavar="S,S,...", help="test subjects (default: official)")
    ev.add_argument("--pred", metavar="X", help="prediction .npy or folder")
    ev.add_argument("--gt", metavar="Y", help="ground-truth .npy or folder (names as in --pred)")
    ev.add_argument("--template", metavar="T", help="neutral mesh (or .npy) of --pred/--gt")
    ev.add_argument("--lips", metavar="L", help="lip vertex indices (.npy 0-based, or VOCA's .mat)")
    ev.add_argument("--upper", metavar="U", help="upper-face vertex indices (.npy 0-based)")
    ev.add_argument("--gt-fps", type=float, default=30, help="ground truth's frame rate (60: taken [::2])")
    ev.add_argument("--pred-fps", type=float, default=30, help="predictions' frame rate (default 30)")
    ev.add_argument("--as-released", action="store_true",
                    help="the released script's frame-rate bug: 60 fps ground truth not subsampled")
    ev.add_argument("--device", default="cpu", help="cpu, cuda or auto (checkpoint mode)")
    ev.add_argument("--out", required=True, metavar="metrics.json", help="where the metrics go (JSON)")


def run(args: argparse.Namespace) -> int:
    """Run `train` or `evaluate` from parsed arguments; ScanTalkError propagates to the CLI."""
    if args.command == "train":
        return _train(args)
    return _evaluate(args)


def _train(args: argparse.Namespace) -> int:
    from .loop import Options, train

    opts = Options(data=args.data, out=args.out, init=args.init, from_scratch=args.from_scratch,
                   epochs=args.epochs, steps=args.steps, loss=args.loss, lr=args.lr, shuffle=not args.no_shuffle,
                   audio_dropout=not args.no_audio_dropout, as_released=args.as_released, train=args.train,
                   train_subjects=args.train_subjects, val_subjects=args.val_subjects, device=args.device,
                   batch=args.batch, seed=args.seed, save_every=args.save_every, resume=args.resume,
                   threads=args.threads, chunk=args.chunk, progress=not args.no_progress,
                   use_cache=not args.no_cache)
    try:
        train(opts)
    except KeyboardInterrupt:  # the loop saved the last finished step before re-raising
        print(f"error: interrupted; {Path(args.out) / 'checkpoint.pth.tar'} holds the last finished step, "
              "continue with --resume", file=sys.stderr)
        return 130
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from ..errors import DataError
    from ..formats.atomic import check_writable
    from .evaluate import check_rates, evaluate_checkpoint, evaluate_files, write_json

    check_writable(Path(args.out), "--out")  # before minutes of scoring, and before anything is read
    check_rates(args.gt_fps, args.pred_fps, args.as_released)
    files = [args.pred, args.gt, args.template, args.lips, args.upper]
    if args.data:
        if any(files):
            raise DataError("give either --data (with --checkpoint) or --pred/--gt/--template/--lips/--upper")
        report = evaluate_checkpoint(args.checkpoint, args.data, args.subjects, args.as_released, args.device)
    elif all(files):
        report = evaluate_files(args.pred, args.gt, args.template, args.lips, args.upper, args.gt_fps,
                                args.pred_fps, args.as_released)
    else:
        raise DataError("evaluate needs --data DIR, or all of --pred, --gt, --template, --lips and --upper")
    out = report.as_json()
    write_json(out, Path(args.out))
    print(json.dumps({k: out[k] for k in ("LVE", "MVE", "FDD", "ABS_FDD", "frames")}), file=sys.stdout)
    return 0

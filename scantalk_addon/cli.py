"""Command line: `python -m scantalk_addon animate|align|solve|rig|batch|install-weights|inspect-checkpoint|train|evaluate`.

Contract (scripts and the CI depend on it):
* exit 0 on success; exit 2 with ONE line ``error: <message>`` on stderr for every user error
  (`ScanTalkError`, bad arguments) — never a traceback for those; 130 when interrupted;
  `batch` exits 1 when some rows failed (batch/command.py).
* nothing is written unless the whole run succeeds (formats.py writes atomically).
* with ``--timings`` the last line on stderr is one JSON object
  ``{"load", "audio", "operators", "network", "write"}`` in seconds (.npy/.pc2 are written while the
  network runs, formats.FrameStream: their "write" is the final sync and rename).
Heavy modules (torch, the pipeline) are imported only when a command needs them, so ``--help``
and ``--version`` are instant.

Why this file is small: it is the parser tree and its dispatch only. Each command registers its options
and runs from its room's `command.py` (`animate/`, `align/`, `solve/`, `autorig/` for `rig`, `batch/`, `train/`); the options and
messages several commands share sit in `console/` (a room may not import this file). `install-weights` and
`inspect-checkpoint`, a few lines each, stay here.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence

from .console.output import one_line, say
from .errors import user_error

PROG = "python -m scantalk_addon"


def version() -> str:
    """The extension's version: the package's `__version__`, else blender_manifest.toml, else 'unknown'."""
    try:
        from . import __version__  # type: ignore[attr-defined]

        return str(__version__)
    except ImportError:
        pass
    here = Path(__file__).resolve().parent
    for manifest in (here / "blender_manifest.toml", here.parent / "blender_manifest.toml"):
        try:
            for line in manifest.read_text(encoding="utf-8").splitlines():
                key, _, value = line.partition("=")
                if key.strip() == "version":
                    return value.strip().strip("\"'")
        except OSError:
            continue
    return "unknown"


class _Parser(argparse.ArgumentParser):
    """argparse, but errors are the one-line `error: ...` + exit 2 of the rest of the CLI."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"error: {message} (see `{self.prog} --help`)\n")


def build_parser() -> argparse.ArgumentParser:
    """The parser tree: each command registers its own options from its room's command module."""
    from .align import command as align_command
    from .animate import command as animate_command
    from .autorig import command as rig_command
    from .batch import command as batch_command
    from .solve import command as solve_command
    from .train import command as train_command  # `train` and `evaluate` (issue 21)

    parser = _Parser(prog=PROG, description="Animate a face mesh from speech with ScanTalk.")
    parser.add_argument("--version", action="version", version=f"ScanTalk for Blender {version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    animate_command.add_command(sub)
    align_command.add_command(sub)
    solve_command.add_command(sub)
    rig_command.add_command(sub)  # issue 25: ARKit keys for any head

    iw = sub.add_parser("install-weights", help="validate a checkpoint and install it into the user cache",
                        description="Validate FILE as a ScanTalk checkpoint and copy it into the weights "
                                    "folder, where `animate` finds it without --checkpoint.")
    iw.add_argument("file", metavar="FILE", help="the downloaded .pth.tar checkpoint")

    ic = sub.add_parser("inspect-checkpoint", help="print what a checkpoint file holds (runs nothing from it)",
                        description="Print what FILE holds: format, top-level entries, where the weights are, "
                                    "parameter count, HuBERT size, extra entries, sha256, and whether ScanTalk "
                                    "can use it (exit 0) or not (exit 2, with the reason).")
    ic.add_argument("file", metavar="FILE", help="the .pth.tar checkpoint")
    ic.add_argument("--json", action="store_true", help="print the report as one JSON object")

    batch_command.add_command(sub)
    train_command.add_commands(sub)
    return parser


def _install_weights(args: argparse.Namespace) -> int:
    from .net.install import install_weights

    dest = install_weights(args.file)
    say(f"installed {args.file} as {dest}; `animate` now finds it without --checkpoint")
    return 0


def _inspect_checkpoint(args: argparse.Namespace) -> int:
    from .net.checkpoint_report import inspect_checkpoint  # lazy: imports torch

    report = inspect_checkpoint(args.file)
    try:  # a non-ASCII path must not crash a cp1252 console
        sys.stdout.reconfigure(errors="backslashreplace")  # type: ignore[union-attr]
    except (AttributeError, ValueError):
        pass
    print(json.dumps(report.to_json(), indent=1) if args.json else "\n".join(report.lines()), flush=True)
    if not report.usable:
        say(f"error: {one_line(report.problem)}")
        return 2
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit status (0 ok, 2 user error, 130 interrupted)."""
    try:  # a non-ASCII path in a message must not crash a cp1252 console
        sys.stderr.reconfigure(errors="backslashreplace")  # type: ignore[union-attr]
    except (AttributeError, ValueError):
        pass
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_usage(sys.stderr)
        say("error: a command is required: animate, align, solve, rig, batch, install-weights, inspect-checkpoint, "
             "train or evaluate")
        return 2
    try:
        if args.command not in ("install-weights", "inspect-checkpoint"):
            from .mesh.headroom import take_blas_buffers  # before any command's first BLAS call: it cannot hang

            take_blas_buffers()
        if args.command == "animate":
            from .animate.command import run as run_animate

            return run_animate(args)
        if args.command == "align":
            from .align.command import run as run_align

            return run_align(args)
        if args.command == "solve":
            from .solve.command import run as run_solve

            return run_solve(args)
        if args.command == "rig":
            from .autorig.command import run as run_rig

            return run_rig(args)
        if args.command == "inspect-checkpoint":
            return _inspect_checkpoint(args)
        if args.command == "batch":
            from .batch.command import batch

            return batch(args, version())
        if args.command in ("train", "evaluate"):
            from .train.command import run as run_train_command

            return run_train_command(args)
        return _install_weights(args)
    except KeyboardInterrupt:
        say("error: interrupted; nothing was written")
        return 130
    except Exception as exc:  # a user error, or a failed allocation in any library, on any thread
        shown = user_error(exc)
        if shown is None:
            raise  # a bug: keep its traceback
        say(f"error: {one_line(str(shown)) or type(shown).__name__}")
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

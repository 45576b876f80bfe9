"""The training loop: the official recipe (spec: scantalk-training.md §b), resumable, on any number of ranks.

Per optimiser step: `zero_grad`; for each of the step's samples (batch 1 = the official; several
ranks share a step's samples) forward and backward through `network.step_gradients`; the ranks'
gradients are summed; `clip_grad_norm_(params, 10)` (fixed: after the backward, where it acts;
`as_released`: before it, where it sees no gradient and does nothing — so it is skipped); Adam
(lr 1e-4, betas (0.9, 0.999), eps 1e-8, no weight decay) over *all* parameters as the official
script builds it (frozen ones are skipped by Adam since they get no gradient).

Order and randomness: each epoch is one pass over the training sentences of all datasets mixed, in
a permutation drawn from (seed, epoch) (`shuffle=False`: sorted by file name); each sample's
HuBERT dropouts / LayerDrop / SpecAugment draw from generators seeded by (seed, step, sample).
So a resumed run continues exactly as the uninterrupted one would have.

Checkpoints: RUN/checkpoint.pth.tar in the official format (`epoch`, `autoencoder_state_dict`,
`optimizer_state_dict`) plus `scantalk_train` (step, epoch, position in the epoch, the options),
written atomically by rank 0 every `save_every` steps, at each epoch's end, at the end, and on
Ctrl-C / SIGTERM (then the run stops and `--resume` continues it).
"""

from __future__ import annotations

import math
import os
import signal
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..errors import DataError, OutputError, ScanTalkError
from ..formats.atomic import check_writable
from . import distributed as dist_
from .data import Data, Sample, Subject, audio, ground_truth, open_data, validate
from .log import CsvLog, EventWriter
from .losses import Chunked, LossSpec, whole_clip
from .network import AudioTraining, TrainOperators, TrainScanTalk, frames_per_chunk, step_gradients

CHECKPOINT = "checkpoint.pth.tar"
LOG = "log.csv"
CLIP_NORM = 10.0
DEFAULT_EPOCHS = 200  # the official range(200)


class TrainingError(ScanTalkError):
    """The run cannot start or continue as asked (existing run without --resume, bad options)."""


@dataclass
class Options:
    """Everything `python -m scantalk_addon train` accepts (see command.py for the flags)."""

    data: str
    out: str
    init: str | None = None
    from_scratch: bool = False
    epochs: int | None = None
    steps: int | None = None
    loss: str = "mse"
    lr: float = 1e-4
    shuffle: bool = True
    audio_dropout: bool = True
    as_released: bool = False
    train: str = "all"
    train_subjects: list[str] | None = None
    val_subjects: list[str] | None = None
    device: str = "cpu"
    batch: int | None = None  # samples per optimiser step over all ranks (default: one per rank)
    seed: int = 0
    save_every: int = 50
    resume: bool = False
    threads: int | None = None
    chunk: int | None = None
    progress: bool = True
    use_cache: bool = True

    def loss_spec(self) -> LossSpec:
        return LossSpec(self.loss, vertex_velocity=self.as_released)


@dataclass
class Position:
    """Where a run stands: optimiser steps done, current epoch, samples of that epoch consumed."""

    step: int = 0
    epoch: int = 0
    position: int = 0
    done: bool = False
    history: list[float] = field(default_factory=list)  # validation losses, one per validation


def pick_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise TrainingError(f"--device {name}: this torch has no CUDA device; use --device cpu")
    if name not in ("cpu",) and not name.startswith("cuda"):
        raise TrainingError(f"--device {name!r}: use cpu, cuda, cuda:N or auto")
    return torch.device(name)


class Operators:
    """Each subject's operators, computed (or read from the operator cache) once, on the device."""

    def __init__(self, device: torch.device, use_cache: bool = True) -> None:
        self.device = device
        self.use_cache = use_cache
        self._ops: dict[str, TrainOperators] = {}

    def get(self, subject: Subject) -> TrainOperators:
        if subject.key not in self._ops:
            from ..mesh.opcache import load_or_compute

            try:
                ops, _hit = load_or_compute(subject.vertices, subject.faces, 128, use_cache=self.use_cache)
            except ScanTalkError as exc:
                raise DataError(f"{subject.source} ({subject.key}): {exc}") from None
            self._ops[subject.key] = TrainOperators.from_numpy(ops.mass, ops.evals, ops.evecs, ops.grad_x,
                                                               ops.grad_y, self.device)
        return self._ops[subject.key]


@dataclass
class Loaded:
    """One sample as tensors on the device."""

    sample: Sample
    wave: torch.Tensor
    template: torch.Tensor
    target: torch.Tensor
    ops: TrainOperators
    lips: np.ndarray | None


def load_sample(data: Data, sample: Sample, ops: Operators) -> Loaded:
    subject = data.subjects[sample.subject]
    dev = ops.device
    return Loaded(sample, torch.from_numpy(audio(sample)).to(dev),
                  torch.from_numpy(np.asarray(subject.vertices, dtype=np.float32)).to(dev),
                  torch.from_numpy(ground_truth(sample)).to(dev), ops.get(subject), subject.lips)


def _sample_rng(seed: int, step: int, index: int) -> np.random.Generator:
    torch.manual_seed(hash((seed, step, index)) & 0x7FFFFFFF)
    return np.random.default_rng([seed, step, index])


def epoch_order(samples: list[Sample], epoch: int, seed: int, shuffle: bool) -> list[Sample]:
    """The training sentences of one epoch: sorted by file name, then permuted by (seed, epoch)."""
    ordered = sorted(samples, key=lambda s: (s.wav.name, s.key))
    if not shuffle:
        return ordered
    perm = np.random.default_rng([seed, epoch, 0x5CA7]).permutation(len(ordered))
    return [ordered[i] for i in perm]


def predict(model: TrainScanTalk, item: Loaded, chunk: int | None = None) -> torch.Tensor:
    """(T, V, 3) positions at the ground truth's length, no graph (the official `forward` path)."""
    with torch.no_grad():
        model.clamp_times()
        n = int(item.target.shape[0])
        latent = model.audio_latent(item.wave, n)
        feats = model.vertex_features(item.template, item.ops)
        step = chunk or frames_per_chunk(item.ops.n_vertices, model.sizes.latent, budget=1 << 22)
        return torch.cat([model.decode(feats, latent[a:a + step], item.ops) for a in range(0, n, step)]) + item.template


def validation_loss(model: TrainScanTalk, items: list[Loaded], spec: LossSpec) -> tuple[float, dict[str, float]]:
    """The official validation: eval mode, no grad, the criterion's running mean over the samples."""
    was = model.training
    model.eval()
    sums: dict[str, float] = {}
    try:
        for item in items:
            terms = whole_clip(spec, predict(model, item), item.target, item.lips)
            for k, v in terms.items():
                sums[k] = sums.get(k, 0.0) + float(v)
    finally:
        model.train(was)
    parts = {k: v / len(items) for k, v in sums.items()}
    return sum(parts.values()), parts


def _atomic_save(obj: dict, path: Path) -> None:
    """torch.save through a temp file and a rename: a crash mid-write leaves the previous checkpoint."""
    from ..formats.atomic import atomic_write

    atomic_write(path, lambda fh: torch.save(obj, fh))


def checkpoint_dict(model: TrainScanTalk, optim: torch.optim.Optimizer, pos: Position, opts: Options) -> dict:
    return {"epoch": pos.epoch, "autoencoder_state_dict": model.official_state_dict(),
            "optimizer_state_dict": optim.state_dict(),
            "scantalk_train": {"step": pos.step, "epoch": pos.epoch, "position": pos.position, "done": pos.done,
                               "history": list(pos.history),
                               "options": {k: ("" if v is None else v if isinstance(v, (int, float, bool)) else str(v))
                                           for k, v in asdict(opts).items()}}}


def build_model(opts: Options, device: torch.device) -> TrainScanTalk:
    from ..net.checkpoint import load_checkpoint
    from ..paths import find_checkpoint

    weights = load_checkpoint(find_checkpoint(opts.init))
    model = TrainScanTalk.from_weights(weights, keep="audio" if opts.from_scratch else "all")
    model.set_trainable(opts.train)
    model.set_audio_training(AudioTraining() if opts.audio_dropout else AudioTraining.off())
    return model.to(device)


def _resume(run: Path, model: TrainScanTalk, optim: torch.optim.Optimizer, device: torch.device) -> Position:
    from ..net.checkpoint import read_checkpoint

    ckpt = read_checkpoint(run / CHECKPOINT)
    info = ckpt.get("scantalk_train") if isinstance(ckpt, dict) else None
    if not isinstance(info, dict):
        raise TrainingError(f"{run / CHECKPOINT} was not written by `train` (no resume record); start a new --out")
    model.load_state_dict(ckpt["autoencoder_state_dict"])
    optim.load_state_dict(ckpt["optimizer_state_dict"])
    return Position(step=int(info["step"]), epoch=int(info["epoch"]), position=int(info["position"]),
                    done=bool(info["done"]), history=[float(x) for x in info.get("history", [])])


class _Progress:
    """One status line on stderr (rewritten in place on a terminal, every 10th step otherwise)."""

    def __init__(self, total: int | None, enabled: bool) -> None:
        self.total, self.enabled = total, enabled
        self.tty = sys.stderr.isatty()
        self.t0 = time.monotonic()
        self.steps = 0

    def update(self, pos: Position, loss: float, mean: float) -> None:
        if not self.enabled:
            return
        self.steps += 1
        rate = (time.monotonic() - self.t0) / self.steps
        if self.total:
            frac = min(1.0, pos.step / self.total)
            bar = "#" * int(24 * frac) + "." * (24 - int(24 * frac))
            where = f"[{bar}] {pos.step}/{self.total}"
        else:
            where = f"step {pos.step}"
        line = f"epoch {pos.epoch} {where} loss {loss:.4e} (mean {mean:.4e}) {rate:.2f} s/step"
        if self.tty:
            print("\r" + line, end="", file=sys.stderr, flush=True)
        elif pos.step % 10 == 0 or pos.step == self.total:
            print(line, file=sys.stderr, flush=True)

    def note(self, text: str) -> None:
        if self.enabled:
            print(("\n" if self.tty else "") + text, file=sys.stderr, flush=True)


def train(opts: Options) -> Position:
    """Run (or resume) a training run; returns where it stopped. See the module docstring."""
    if opts.loss not in ("mse", "masked"):
        raise TrainingError(f"--loss {opts.loss!r}: use mse or masked")
    if opts.train not in ("all", "decoder"):
        raise TrainingError(f"--train {opts.train!r}: use all or decoder")
    if opts.epochs is not None and opts.steps is not None:
        raise TrainingError("give --epochs or --steps, not both")
    device = pick_device(opts.device)
    if device.type == "cuda" and int(os.environ.get("WORLD_SIZE", "1")) > 1:
        device = torch.device(f"cuda:{int(os.environ.get('LOCAL_RANK', '0'))}")
        torch.cuda.set_device(device)
    threads = torch.get_num_threads()
    # One thread per process unless told: on a shared CPU two OpenMP threads per op collapse when anything
    # else wants a core (a FLAME step: 10 s at one thread, 74 s at two, measured with other work running).
    torch.set_num_threads(int(opts.threads) if opts.threads else 1 if device.type == "cpu" else threads)
    world = dist_.from_environment(device)
    try:
        return _train(opts, device, world)
    finally:
        dist_.leave(world)
        torch.set_num_threads(threads)


def _train(opts: Options, device: torch.device, world: dist_.World) -> Position:
    run = Path(opts.out)
    if world.main:  # checked here, made last (just before the log): a refused run leaves nothing behind
        check_writable(run, "--out", folder=True)
        if (run / CHECKPOINT).exists() and not opts.resume:
            raise TrainingError(f"{run} already holds a run ({CHECKPOINT}); pass --resume to continue it, "
                                "or choose another --out")
        if opts.resume and not (run / CHECKPOINT).exists():
            raise TrainingError(f"--resume: {run / CHECKPOINT} does not exist; start without --resume")
    dist_.barrier(world)
    data = open_data(opts.data, opts.train_subjects, opts.val_subjects)
    train_set, val_set = data.split("train"), data.split("val")
    if not train_set:
        raise DataError(f"no training sentence under {opts.data} (check --train-subjects)")
    spec = opts.loss_spec()
    mine = (train_set + val_set)[world.rank::world.size]
    problem: DataError | None = None
    try:
        validate(data, mine, need_lips=spec.kind == "masked")
    except DataError as exc:
        if not world.active:
            raise
        problem = exc
    if dist_.total(float(problem is not None), world) > 0:
        raise problem or DataError("other ranks found problems in the data (their messages name the files); "
                                   "nothing was trained")
    batch = opts.batch or world.size
    if batch % world.size:
        raise TrainingError(f"--batch {batch} is not a multiple of the {world.size} ranks")

    model = build_model(opts, device)
    params = list(model.parameters())
    optim = torch.optim.Adam(params, lr=opts.lr)  # the official: every parameter, defaults otherwise
    pos = _resume(run, model, optim, device) if opts.resume else Position()
    steps_per_epoch = math.ceil(len(train_set) / batch)
    total = opts.steps if opts.steps is not None else (opts.epochs or DEFAULT_EPOCHS) * steps_per_epoch
    if pos.step < total:
        pos.done = False  # a finished run resumed with more --steps / --epochs goes on
    ops = Operators(device, opts.use_cache)
    if world.main:
        try:
            run.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"--out {run} cannot be made ({exc.strerror or exc}); choose another --out") from None
    log = CsvLog(run / LOG, spec.components(), resume_step=pos.step if opts.resume else None) if world.main else None
    events = EventWriter(run / "tensorboard") if world.main else None
    progress = _Progress(total, opts.progress and world.main)
    val_items = [load_sample(data, s, ops) for s in sorted(val_set, key=lambda s: s.key)] if world.main else []

    def save() -> None:
        if world.main:
            _atomic_save(checkpoint_dict(model, optim, pos, opts), run / CHECKPOINT)

    def validate_now() -> None:
        if world.main and val_items:
            loss, parts = validation_loss(model, val_items, spec)
            pos.history.append(loss)
            log.row(pos.step, pos.epoch, "val", loss, parts)
            events.scalars(pos.step, {"val/loss": loss, **{f"val/{k}": v for k, v in parts.items()}})
            progress.note(f"epoch {pos.epoch} step {pos.step}: validation loss {loss:.6e}")
        dist_.barrier(world)

    stop = {"signal": False}

    def on_term(_signum: int, _frame: object) -> None:
        stop["signal"] = True

    old_term = signal.signal(signal.SIGTERM, on_term) if _main_thread() else None
    model.train()
    running, count = 0.0, 0
    try:
        while pos.step < total and not pos.done:
            order = epoch_order(train_set, pos.epoch, opts.seed, opts.shuffle)
            while pos.position < len(order) and pos.step < total:
                chunk = order[pos.position:pos.position + batch]
                parts_sum: dict[str, float] = {}
                grads: list[torch.Tensor | None] = [None] * len(params)
                model.clamp_times()  # every rank, even one without a sample this step: the weights stay equal
                for i in range(world.rank, len(chunk), world.size):
                    item = load_sample(data, chunk[i], ops)
                    rng = _sample_rng(opts.seed, pos.step, pos.position + i)
                    crit = Chunked(spec, item.target.shape[0], item.ops.n_vertices, item.lips)
                    optim.zero_grad()
                    terms = step_gradients(model, item.wave, item.template, item.target, item.ops, crit, rng,
                                           opts.chunk, scale=1.0 / len(chunk))
                    _add_sample(grads, params)
                    for k, v in terms.items():
                        parts_sum[k] = parts_sum.get(k, 0.0) + v
                for p, g in zip(params, grads):
                    p.grad = g
                dist_.sum_gradients(params, world)
                if not opts.as_released:
                    torch.nn.utils.clip_grad_norm_(params, CLIP_NORM)
                optim.step()
                parts = {k: dist_.total(parts_sum.get(k, 0.0), world) / len(chunk) for k in spec.components()}
                loss = sum(parts.values())
                pos.step += 1
                pos.position += len(chunk)
                running, count = running + loss, count + 1
                if world.main:
                    name = chunk[0].key if len(chunk) == 1 else f"{chunk[0].key}+{len(chunk) - 1}"
                    log.row(pos.step, pos.epoch, name, loss, parts)
                    events.scalars(pos.step, {"train/loss": loss, **{f"train/{k}": v for k, v in parts.items()}})
                progress.update(pos, loss, running / count)
                if stop["signal"]:
                    raise KeyboardInterrupt
                if opts.save_every and pos.step % opts.save_every == 0:
                    save()
            if pos.position >= len(order):
                validate_now()
                pos.epoch += 1
                pos.position = 0
                running, count = 0.0, 0
                save()
        if pos.position > 0:
            validate_now()  # the end of the run, mid-epoch (an epoch's end has just validated)
        pos.done = True
        save()
        progress.note(f"done: {pos.step} steps; checkpoint {run / CHECKPOINT}")
        return pos
    except KeyboardInterrupt:
        save()
        progress.note(f"stopped at step {pos.step}; checkpoint saved, continue with --resume")
        raise
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
        if log is not None:
            log.close()
        if events is not None:
            events.close()


def _add_sample(grads: list[torch.Tensor | None], params: list[torch.nn.Parameter]) -> None:
    """grads += this sample's .grad, parameter by parameter. Each sample's gradient is computed from
    zero and the samples are then added in order, so a step's gradient is the same sum whether one
    process runs its samples or each of several ranks runs one and the all-reduce adds them."""
    for j, p in enumerate(params):
        if p.grad is not None:
            grads[j] = p.grad if grads[j] is None else grads[j].add_(p.grad)
            p.grad = None


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()

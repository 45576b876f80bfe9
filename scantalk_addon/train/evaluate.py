"""`evaluate`: the official metrics of a checkpoint on a dataset's test split, or of prediction files.

Checkpoint mode runs the network as the official `scantalk_test.py` does (eval mode, `forward` at
the ground truth's frame count) on every test sentence, then scores it (metrics.py). File mode
scores (T, V, 3) `.npy` predictions against ground truth on one template. Ground truth recorded
at 60 fps (VOCA) is taken [::2] as the loader does, unless `as_released` (the published script's
comparison of 30 fps predictions with 60 fps ground truth).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..errors import DataError, ScanTalkError
from ..mesh.npyfile import read_npy
from .data import Sample, open_data, read_mesh, read_motion, validate, vertex_indices
from .metrics import Report, align_rate, score_sequence


def write_json(obj: dict, path: Path) -> None:
    """Atomic write (temp file + rename): a failed run leaves no half-written metrics."""
    from ..formats.atomic import atomic_write

    try:
        text = json.dumps(obj, indent=1, allow_nan=False)  # NaN is not JSON: never write it
    except ValueError:
        raise DataError(f"the metrics are not finite numbers; {path} was not written (an earlier one is kept)") \
            from None
    atomic_write(path, lambda fh: fh.write(text.encode("utf-8")))


def check_rates(gt_fps: float, pred_fps: float, as_released: bool = False) -> None:
    """DataError unless both rates are positive and the ground truth's is a whole multiple of the predictions'
    (60 → 30: every 2nd frame); `as_released` compares the frames as they are, so any two positive rates do."""
    for flag, rate in (("--gt-fps", gt_fps), ("--pred-fps", pred_fps)):
        if not (isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0):
            raise DataError(f"{flag} {rate!r} must be a positive frame rate (frames per second)")
    if as_released or gt_fps == pred_fps:
        return
    step = gt_fps / pred_fps
    if step != int(step):
        raise DataError(f"--gt-fps {gt_fps:g} is not a whole multiple of --pred-fps {pred_fps:g}: the ground truth "
                        "is taken every N-th frame to meet the predictions' rate (e.g. 60 and 30), so give rates "
                        "where the predictions' divides the ground truth's, or resample one of them")


def _finite(frames: np.ndarray, path: Path | str, what: str) -> None:
    from ..formats.frames import first_nonfinite_frame

    bad = first_nonfinite_frame(frames)
    if bad is not None:
        raise DataError(f"{what} {path}: frame {bad} holds NaN or infinite positions; nothing was scored "
                        "(an earlier metrics file is kept)")


def read_template(path: Path) -> np.ndarray:
    """The neutral (V, 3) positions of --template: a mesh file or a .npy of (V, 3) / (3V,) numbers, finite."""
    if path.suffix.lower() != ".npy":
        return read_mesh(path).vertices
    arr = read_npy(path, DataError, "--template")
    if not isinstance(arr, np.ndarray) or arr.dtype.kind not in "fiu" or arr.size == 0 or arr.size % 3:
        raise DataError(f"--template {path} holds {getattr(arr, 'dtype', 'no')} values of shape "
                        f"{getattr(arr, 'shape', '?')}; give (V, 3) vertex positions")
    tpl = arr.reshape(-1, 3).astype(np.float64)
    if not np.isfinite(tpl).all():
        raise DataError(f"--template {path}: vertex {int(np.flatnonzero(~np.isfinite(tpl).all(axis=1))[0])} "
                        "has NaN or infinite coordinates")
    return tpl


def evaluate_checkpoint(checkpoint: str | None, data_dir: str, subjects: list[str] | None = None,
                        as_released: bool = False, device: str = "cpu", use_cache: bool = True) -> Report:
    """Score a checkpoint on the test split (official subjects, or `subjects`) of `data_dir`."""
    import torch

    from ..net.checkpoint import load_checkpoint
    from ..paths import find_checkpoint
    from .loop import Operators, load_sample, pick_device, predict
    from .network import TrainScanTalk

    data = open_data(data_dir, test_subjects=subjects) if subjects is not None else open_data(data_dir)
    samples = sorted(data.split("test"), key=lambda s: s.key)
    if not samples:
        raise DataError(f"no test sentence under {data_dir} (the official test subjects, or --subjects S,S)")
    validate(data, samples)
    dev = pick_device(device)
    model = TrainScanTalk.from_weights(load_checkpoint(find_checkpoint(checkpoint))).to(dev).eval()
    ops = Operators(dev, use_cache)
    report = Report()
    for s in samples:
        item = load_sample(data, s, ops)
        pred = predict(model, item).cpu().numpy()
        _finite(pred, s.name, "the checkpoint's prediction for")
        subject = data.subjects[s.subject]
        gt = _raw_gt(s) if as_released else item.target.cpu().numpy()
        report.add(_score(s, pred, gt, subject))
        del item
        torch.cuda.empty_cache() if dev.type == "cuda" else None
    return report


def _raw_gt(s: Sample) -> np.ndarray:
    return read_motion(s.motion)  # the stored rate: 60 fps for VOCA


def _score(s: Sample, pred: np.ndarray, gt: np.ndarray, subject) -> object:
    if subject.lips is None or subject.upper is None:
        raise DataError(f"{subject.source}: the lip and upper-face vertex indices are needed for the metrics")
    return score_sequence(s.name, pred, gt, subject.vertices, subject.lips, subject.upper, dataset=s.dataset)


def _pairs(pred: Path, gt: Path) -> list[tuple[str, Path, Path]]:
    if pred.is_dir() != gt.is_dir():
        raise DataError(f"--pred {pred} and --gt {gt} must be two .npy files or two folders of them")
    if not pred.is_dir():
        return [(pred.stem, pred, gt)]
    names = sorted(p.name for p in pred.iterdir() if p.suffix == ".npy")
    missing = [n for n in names if not (gt / n).is_file()]
    if missing:
        raise DataError(f"{gt} has no ground truth for {', '.join(missing[:5])}"
                        + (f" and {len(missing) - 5} more" if len(missing) > 5 else ""))
    if not names:
        raise DataError(f"{pred} holds no .npy predictions")
    return [(Path(n).stem, pred / n, gt / n) for n in names]


def evaluate_files(pred: str, gt: str, template: str, lips: str, upper: str, gt_fps: float = 30,
                   pred_fps: float = 30, as_released: bool = False) -> Report:
    """Score predictions against ground truth on one template (files matched by name in folders)."""
    check_rates(gt_fps, pred_fps, as_released)
    tpath = Path(template)
    tpl = read_template(tpath)
    v = tpl.shape[0]
    lip_idx, upper_idx = vertex_indices(Path(lips), "lip", v), vertex_indices(Path(upper), "upper-face", v)
    report = Report()
    for name, p, g in _pairs(Path(pred), Path(gt)):
        try:
            pr, gt_frames = read_motion(p), read_motion(g)
        except ScanTalkError as exc:
            raise DataError(str(exc)) from None
        for arr, path, what in ((pr, p, "prediction"), (gt_frames, g, "ground truth")):
            if arr.shape[1] != v:
                raise DataError(f"{path}: {arr.shape[1]} vertices, but the template {tpath} has {v}")
            _finite(arr, path, what)
        report.add(score_sequence(name, pr, align_rate(gt_frames, gt_fps, pred_fps, as_released), tpl,
                                  lip_idx, upper_idx))
    return report

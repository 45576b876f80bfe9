"""LVE, MVE, FDD and ABS-FDD as the official `compute_metrics.py` computes them (spec §c).

Per sequence: prediction and ground truth are both cut to the shorter one's frames (from the
start); motion = positions − the subject's template; for each, per upper-face vertex the squared
displacement norm per frame, its population std over time, averaged over those vertices; FDD of
the sequence = ground truth's − prediction's (signed). Over all sequences, frames are pooled:
  MVE = mean over pooled frames and vertices of |gt − pred| (metres);
  LVE = mean over pooled frames of the max over lip vertices of |gt − pred|² (m², no root);
  FDD = mean over sequences of the signed FDD; ABS_FDD = mean of its absolute value.
Everything here is float64 (the official script is float32 for MVE/LVE: ~1e-7 relative apart).

The frame-rate bug of the released script (VOCA's 60 fps ground truth compared, after the cut, to
30 fps predictions) is the caller's choice: `align_rate` takes 60 fps ground truth [::2] as the
loader does (the fix), or leaves it (`as_released`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

KEYS = ("LVE", "MVE", "FDD", "ABS_FDD")


def align_rate(gt: np.ndarray, gt_fps: float, pred_fps: float, as_released: bool = False) -> np.ndarray:
    """Ground truth at the predictions' rate: every 2nd frame of 60 fps for 30 fps (the loader's
    `[::2]`); unchanged with `as_released` (the published metrics' frame-rate bug) or equal rates."""
    if as_released or gt_fps == pred_fps:
        return gt
    step = gt_fps / pred_fps
    if step != int(step):
        raise ValueError(f"ground truth at {gt_fps:g} fps cannot be subsampled to {pred_fps:g} fps")
    return gt[::int(step)]


def _upper_std(motion: np.ndarray, upper: np.ndarray) -> float:
    sq = np.sum(np.square(motion[:, upper, :]), axis=2)  # (T, U)
    return float(np.mean(np.std(sq, axis=0)))


@dataclass
class SequenceScore:
    """One sequence's share of the pooled metrics (sums over its frames) and its FDD."""

    name: str
    frames: int
    n_vertices: int
    dist_sum: float  # Σ over frames and vertices of |gt − pred|
    lip_max_sum: float  # Σ over frames of max over lips of |gt − pred|²
    fdd: float
    dataset: str = ""

    def as_json(self) -> dict[str, float | int | str]:
        return {"name": self.name, "dataset": self.dataset, "frames": self.frames,
                "MVE": self.dist_sum / (self.frames * self.n_vertices), "LVE": self.lip_max_sum / self.frames,
                "FDD": self.fdd}


def score_sequence(name: str, pred: np.ndarray, gt: np.ndarray, template: np.ndarray, lips: np.ndarray,
                   upper: np.ndarray, dataset: str = "") -> SequenceScore:
    """Score one (T, V, 3) prediction against its ground truth (both cut to the shorter length)."""
    v = int(template.reshape(-1, 3).shape[0])
    gt = np.asarray(gt).reshape(-1, v, 3)
    pred = np.asarray(pred).reshape(-1, v, 3)
    n = min(gt.shape[0], pred.shape[0])
    if n < 1:
        raise ValueError(f"{name}: no frames to compare")
    gt = gt[:n].astype(np.float64)
    pred = pred[:n].astype(np.float64)
    tpl = np.asarray(template, dtype=np.float64).reshape(1, v, 3)
    diff = gt - pred
    dist = np.linalg.norm(diff, axis=2)  # (T, V)
    lip_max = np.max(np.sum(np.square(diff[:, lips, :]), axis=2), axis=1)  # (T,)
    fdd = _upper_std(gt - tpl, upper) - _upper_std(pred - tpl, upper)
    return SequenceScore(name=name, frames=n, n_vertices=v, dist_sum=float(dist.sum()),
                         lip_max_sum=float(lip_max.sum()), fdd=fdd, dataset=dataset)


@dataclass
class Report:
    """The pooled metrics over scored sequences (metrics.json's content)."""

    sequences: list[SequenceScore] = field(default_factory=list)

    def add(self, score: SequenceScore) -> None:
        self.sequences.append(score)

    def summary(self, seqs: list[SequenceScore] | None = None) -> dict[str, float | int]:
        seqs = self.sequences if seqs is None else seqs
        if not seqs:
            raise ValueError("no sequences were scored")
        frames = sum(s.frames for s in seqs)
        entries = sum(s.frames * s.n_vertices for s in seqs)
        fdd = [s.fdd for s in seqs]
        return {"LVE": sum(s.lip_max_sum for s in seqs) / frames, "MVE": sum(s.dist_sum for s in seqs) / entries,
                "FDD": sum(fdd) / len(fdd), "ABS_FDD": sum(abs(f) for f in fdd) / len(fdd), "frames": frames}

    def as_json(self) -> dict:
        out: dict = dict(self.summary())
        names = sorted({s.dataset for s in self.sequences if s.dataset})
        if len(names) > 1:
            out["datasets"] = {n: self.summary([s for s in self.sequences if s.dataset == n]) for n in names}
        out["sequences"] = {s.name: s.as_json() for s in self.sequences}
        return out

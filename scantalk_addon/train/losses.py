"""The official training losses (spec: scantalk-training.md §b), whole-clip and chunked.

* `mse`: `nn.MSELoss()` on absolute positions — the mean of all T·V·3 squared errors (m²). The loss
  the released script trains with.
* `masked`: the repository's `Masked_Loss`, weights 1/1/1: rec (the MSE) + mouth (the MSE over the
  dataset's lip vertices, all frames) + vel (the MSE of consecutive differences). Released, the
  differences run over dim 1 of (T, V, 3) tensors, i.e. over consecutive *vertex indices*
  (`vertex_velocity=True`, reproduced by `--as-released`); fixed (the default) they run over frames.

`whole_clip(...)` computes a loss on whole (T, V, 3) tensors exactly as written above (validation,
tests). `Chunked` gives the same sums split over chunks of frames for `network.step_gradients`:
each chunk's terms are divided by the whole clip's denominators, so the chunks add up to the loss.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

LOSSES = ("mse", "masked")


@dataclass(frozen=True)
class LossSpec:
    """Which loss, and the released velocity axis or the fixed one."""

    kind: str = "mse"
    vertex_velocity: bool = False  # True: the released bug (differences over vertices)

    def components(self) -> tuple[str, ...]:
        return ("rec",) if self.kind == "mse" else ("rec", "mouth", "vel")


def _mse(a: Tensor, b: Tensor) -> Tensor:
    return torch.mean((a - b) ** 2)


def whole_clip(spec: LossSpec, pred: Tensor, target: Tensor, lips: np.ndarray | None = None) -> dict[str, Tensor]:
    """{component: value} on (T, V, 3) tensors; the loss is their sum."""
    rec = _mse(pred, target)
    if spec.kind == "mse":
        return {"rec": rec}
    idx = torch.as_tensor(_lips(lips), device=pred.device)
    mouth = _mse(pred[:, idx, :], target[:, idx, :])
    if spec.vertex_velocity:
        vel = _mse(pred[:, 1:, :] - pred[:, :-1, :], target[:, 1:, :] - target[:, :-1, :])
    elif pred.shape[0] < 2:
        vel = pred.sum() * 0.0  # one frame: no velocity (the released axis cannot be empty)
    else:
        vel = _mse(pred[1:] - pred[:-1], target[1:] - target[:-1])
    return {"rec": rec, "mouth": mouth, "vel": vel}


def _lips(lips: np.ndarray | None) -> np.ndarray:
    if lips is None or len(lips) == 0:
        raise ValueError("the masked loss needs the dataset's lip vertex indices")
    return np.asarray(lips, dtype=np.int64)


class Chunked:
    """`whole_clip`'s terms for frames [lo, hi) of a T-frame clip (network.ChunkCriterion).

    A chunk passes its frames plus, when it does not start the clip, the frame before (`first` = 1):
    that frame's own terms belong to the previous chunk and only its pairing with the next frame
    (the time velocity) is counted here.
    """

    def __init__(self, spec: LossSpec, n_frames: int, n_vertices: int, lips: np.ndarray | None = None) -> None:
        self.spec = spec
        self.t, self.v = int(n_frames), int(n_vertices)
        self.lips = None if spec.kind == "mse" else _lips(lips)
        self._idx: Tensor | None = None
        #: Only the time velocity couples frames: the other terms need no overlap between chunks.
        self.needs_previous_frame = spec.kind == "masked" and not spec.vertex_velocity

    def __call__(self, pred: Tensor, target: Tensor, first: int) -> dict[str, Tensor]:
        own_p, own_t = pred[first:], target[first:]
        out = {"rec": ((own_p - own_t) ** 2).sum() / (self.t * self.v * 3)}
        if self.spec.kind == "mse":
            return out
        if self._idx is None or self._idx.device != pred.device:
            self._idx = torch.as_tensor(self.lips, device=pred.device)
        idx = self._idx
        out["mouth"] = ((own_p[:, idx] - own_t[:, idx]) ** 2).sum() / (self.t * len(self.lips) * 3)
        if self.spec.vertex_velocity:
            dp = own_p[:, 1:] - own_p[:, :-1]
            dt = own_t[:, 1:] - own_t[:, :-1]
            out["vel"] = ((dp - dt) ** 2).sum() / (self.t * (self.v - 1) * 3)
        elif self.t < 2 or pred.shape[0] < 2:
            out["vel"] = pred.sum() * 0.0
        else:
            dp = pred[1:] - pred[:-1]
            dt = target[1:] - target[:-1]
            out["vel"] = ((dp - dt) ** 2).sum() / ((self.t - 1) * self.v * 3)
        return out

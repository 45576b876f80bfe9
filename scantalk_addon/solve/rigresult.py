"""The rig solve's result as the worker hands it to Blender: one .npz (no pickle), numpy only.

Blender's process reads it (operators/), so this module imports nothing heavier than numpy and never the
solver. Arrays: `names` (K,), `arkit` (K,, "" for none), `weights` (T, K) float32 in [0, 1], `solved` (K,) bool,
`no_effect` (N,), `fps`, `residual_max`/`residual_rms` (object units), `residual_max_mm`/`residual_rms_mm`
(NaN when the network's scale is unknown), `frame_max` (T,) per-frame max residual (object units), and with
Keep Residual the compact corrective keys of what the rig cannot express: `corrective_basis` (C, V, 3),
`corrective_weights` (T, C) in [0, 1], `corrective_offset` (V, 3) (weight 1; zeros when there is none).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class RigResult:
    names: list[str]
    arkit: list[str]
    weights: np.ndarray
    solved: np.ndarray
    no_effect: list[str]
    fps: float
    residual_max: float
    residual_rms: float
    residual_max_mm: float
    residual_rms_mm: float
    frame_max: np.ndarray
    corrective_basis: np.ndarray | None = None
    corrective_weights: np.ndarray | None = None
    corrective_offset: np.ndarray | None = None

    def summary(self) -> dict:
        """What the panel and the report show (JSON-able)."""
        return {"keys": len(self.names), "arkit": sum(bool(a) for a in self.arkit),
                "no_effect": list(self.no_effect), "residual_max": self.residual_max,
                "residual_rms": self.residual_rms, "residual_max_mm": self.residual_max_mm,
                "residual_rms_mm": self.residual_rms_mm,
                "corrective_keys": 0 if self.corrective_basis is None else int(len(self.corrective_basis))}


def save_rig_result(path: str | Path, result, corrective=None) -> None:
    """Write a solver.RigSolve (and a motion.compact.Compact of the residual, or None) as the .npz above."""
    mm = result.residual_mm
    arrays = {
        "names": np.array(result.names), "arkit": np.array([a or "" for a in result.match.arkit]),
        "weights": np.asarray(result.weights, np.float32), "solved": np.asarray(result.solved, bool),
        "no_effect": np.array(list(result.no_effect), dtype=str), "fps": np.float64(result.fps),
        "residual_max": np.float64(result.residual.max), "residual_rms": np.float64(result.residual.rms),
        "residual_max_mm": np.float64(mm.max if mm is not None else np.nan),
        "residual_rms_mm": np.float64(mm.rms if mm is not None else np.nan),
        "frame_max": np.asarray(result.residual.frame_max, np.float32),
    }
    if corrective is not None:
        arrays |= {"corrective_basis": corrective.basis.astype(np.float32),
                   "corrective_weights": corrective.weights.astype(np.float32),
                   "corrective_offset": corrective.offset.astype(np.float32)}
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


def read_rig_result(path: str | Path) -> RigResult:
    with np.load(path, allow_pickle=False) as z:
        extra = {k: z[k] for k in ("corrective_basis", "corrective_weights", "corrective_offset") if k in z.files}
        return RigResult(
            names=[str(n) for n in z["names"]], arkit=[str(a) for a in z["arkit"]],
            weights=np.asarray(z["weights"], np.float32), solved=np.asarray(z["solved"], bool),
            no_effect=[str(n) for n in z["no_effect"]], fps=float(z["fps"]),
            residual_max=float(z["residual_max"]), residual_rms=float(z["residual_rms"]),
            residual_max_mm=float(z["residual_max_mm"]), residual_rms_mm=float(z["residual_rms_mm"]),
            frame_max=np.asarray(z["frame_max"], np.float32), **extra)

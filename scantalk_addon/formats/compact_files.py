"""The compact output as files: .npz arrays or a glTF 2.0 binary (gltf.py), chosen by the suffix.

Kept apart from motion/compact.py (the factorisation itself) so that the maths never imports a
writer and the writers import the maths: the one direction, no import circle.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import OutputError
from ..motion.compact import DEFAULT_MAX_ERROR_M, DEFAULT_MAX_K, Compact, compact_animation
from .atomic import atomic_write
from .gltf import write_glb


def save_npz(path: str | Path, result: Compact, fps: int) -> Path:
    """Write the compact result as an .npz (no pickled objects), atomically; see docs/engine-api.md."""
    arrays = {
        "basis": result.basis, "weights": result.weights, "offset": result.offset, "fps": np.int64(fps),
        "k": np.int64(result.k),
        "max_error": np.float64(result.max_error), "rms_error": np.float64(result.rms_error),
        "max_error_m": np.float64(result.max_error_m),
    }
    return atomic_write(Path(path), lambda fh: np.savez(fh, **arrays))


def write_compact(path: str | Path, frames: np.ndarray, rest: np.ndarray, triangles: np.ndarray, fps: int,
                  max_error: float = DEFAULT_MAX_ERROR_M, max_k: int = DEFAULT_MAX_K,
                  scale: float = 1.0) -> tuple[Path, Compact]:
    """Factor `frames` about `rest` and write it by suffix: .glb (gltf.write_glb) or .npz (save_npz)."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in (".glb", ".npz"):
        raise OutputError(f"a compact output is .glb or .npz, not {suffix or 'no suffix'} ({p})")
    result = compact_animation(frames, rest, max_error=max_error, max_k=max_k, scale=scale)
    if suffix == ".npz":
        return save_npz(p, result, fps), result
    return write_glb(p, rest, triangles, result, fps), result

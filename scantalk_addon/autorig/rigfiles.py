"""A made rig out to a file `solve --rig` and `animate --rig` read back (solve/rigfile.py `load_rig`).

* `.npz`: `neutral` (V, 3) float32 = the mesh's own vertices (order, units, coordinates), `names` (K,) unicode,
  `deltas` (K, V, 3) float32 in the mesh's units, and `triangles` (F, 3) int64 so that `animate --rig` has the
  faces the network needs; no pickle.
* `.glb`: the mesh (vertex order kept) with K morph targets named in `mesh.extras.targetNames`, written by
  formats/gltf.py's writer with no animation (a rig at rest; `solve --output .glb` adds the weights).
Both are written atomically (formats/atomic.py), so a refusal or a failed write leaves nothing behind.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from ..errors import OutputError
from ..formats.atomic import atomic_write, check_parent
from ..formats.gltf import morph_glb_bytes

RIG_SUFFIXES = (".npz", ".glb")


def check_rig_output(path: str | Path) -> Path:
    """The output path, refused before any compute when it cannot take a rig (suffix, folder)."""
    import os

    path = Path(path)
    if path.suffix.lower() not in RIG_SUFFIXES:
        raise OutputError(f"a rig is written as .npz or .glb, not {path.suffix or 'a name without a suffix'} ({path}); "
                          "choose --output RIG.npz or RIG.glb")
    if path.is_dir():
        raise OutputError(f"cannot write output {path}: a folder of that name exists; choose another --output")
    parent = check_parent(path, create=False)
    if not os.access(parent, os.W_OK):
        raise OutputError(f"cannot write output {path}: the folder {parent} is not writable; choose another --output")
    return path


def rig_npz_bytes(neutral: np.ndarray, triangles: np.ndarray, names, deltas: np.ndarray) -> bytes:
    """The .npz as bytes (numpy's format, no pickle)."""
    buf = io.BytesIO()
    np.savez(buf, neutral=np.ascontiguousarray(neutral, dtype=np.float32),
             names=np.array([str(n) for n in names], dtype=np.str_),
             deltas=np.ascontiguousarray(deltas, dtype=np.float32),
             triangles=np.ascontiguousarray(triangles, dtype=np.int64))
    return buf.getvalue()


def rig_glb_bytes(neutral: np.ndarray, triangles: np.ndarray, names, deltas: np.ndarray, name: str = "ScanTalk") -> bytes:
    """The .glb as bytes: the mesh and its named morph targets, no animation."""
    names = [str(n) for n in names]
    return morph_glb_bytes(neutral, triangles, names, np.asarray(deltas, dtype=np.float32),
                           np.zeros((0, len(names)), dtype=np.float32), fps=30.0, name=name)


def write_rig(path: str | Path, made, triangles: np.ndarray) -> Path:
    """Write `made` (autorig.build.MadeRig) with the mesh's `triangles` by the suffix of `path`; returns it."""
    path = check_rig_output(path)
    if path.suffix.lower() == ".npz":
        data = rig_npz_bytes(made.neutral, triangles, made.names, made.deltas)
    else:
        data = rig_glb_bytes(made.neutral, triangles, made.names, made.deltas, name=path.stem or "ScanTalk")
    return atomic_write(path, lambda fh: fh.write(data))


__all__ = ["RIG_SUFFIXES", "OutputError", "check_rig_output", "rig_glb_bytes", "rig_npz_bytes", "write_rig"]

"""On-disk cache of DiffusionNet operators, keyed by the exact mesh the network sees.

Operators cost ~1 s for a 5k-vertex face and grow superlinearly with V, while artists re-run the
same neutral mesh with many audio clips; a hit is a single uncompressed `.npz` read.

Safety rules:
- The key hashes the float32-rounded positions (what `geometry.compute_operators` uses), the
  int64 faces, k, the shapes and `FORMAT_VERSION`, so any change that changes the operators
  changes the file name.
- Files are read with `allow_pickle=False` (a cache directory is not a trusted source of code).
- Writers write a private temp file in the same directory and `os.replace` it into place, so
  concurrent writers of one key leave one complete file and readers never see a partial one.
- Anything wrong with a cached file (truncated, corrupt, wrong shapes) is a miss: recompute and
  overwrite. A cache directory that cannot be created or written is not an error either.

A long-lived process (the warm worker) can also keep recent operator sets in memory
(`keep_in_memory(max_bytes)`, off by default): same key, checked before the file, and every
computed or loaded set is still written to / read from disk as above.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import threading
from collections import OrderedDict
from pathlib import Path

import numpy as np
import scipy.sparse

from .geometry import Operators, compute_operators
from ..paths import operator_cache_dir

#: Bump whenever the stored layout or the operators' definition changes (invalidates old files).
FORMAT_VERSION = 1

_SPARSE = ("grad_x", "grad_y")


def _canonical(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) little-endian float32 and (F, 3) little-endian int64, C order: the hashed bytes."""
    v = np.ascontiguousarray(np.asarray(vertices), dtype="<f4")
    f = np.ascontiguousarray(np.asarray(faces), dtype="<i8")
    return v, f


def cache_key(vertices: np.ndarray, faces: np.ndarray, k: int) -> str:
    """sha256 hex of the float32 positions, int64 faces, k, FORMAT_VERSION and both shapes."""
    v, f = _canonical(vertices, faces)
    h = hashlib.sha256()
    header = f"scantalk-operators;format={FORMAT_VERSION};k={int(k)};v={v.shape};f={f.shape};"
    h.update(header.encode("ascii"))
    h.update(v.tobytes())
    h.update(b";")
    h.update(f.tobytes())
    return h.hexdigest()


def _to_arrays(ops: Operators, key: str) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {
        "key": np.array(key),
        "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
        "mass": ops.mass,
        "evals": ops.evals,
        "evecs": ops.evecs,
    }
    for name in _SPARSE:
        m = getattr(ops, name).tocsr()
        out[f"{name}_data"] = m.data
        out[f"{name}_indices"] = m.indices
        out[f"{name}_indptr"] = m.indptr
        out[f"{name}_shape"] = np.array(m.shape, dtype=np.int64)
    return out


def _from_file(path: Path, key: str, n_vertices: int, k: int) -> Operators | None:
    """The cached operators, or None if the file is missing or not exactly what we expect."""
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["key"]) != key or int(z["format_version"]) != FORMAT_VERSION:
                return None
            mass, evals, evecs = z["mass"], z["evals"], z["evecs"]
            grads = {}
            for name in _SPARSE:
                shape = tuple(int(s) for s in z[f"{name}_shape"])
                data, indices, indptr = (
                    z[f"{name}_data"], z[f"{name}_indices"], z[f"{name}_indptr"]
                )
                if (shape != (n_vertices, n_vertices) or indptr.shape != (n_vertices + 1,)
                        or data.shape != indices.shape or data.dtype != np.float64
                        or indices.dtype.kind not in "iu" or indptr.dtype.kind not in "iu"
                        or indptr[0] != 0 or indptr[-1] != data.shape[0]
                        or np.any(np.diff(indptr) < 0)
                        or (indices.size and (indices.min() < 0 or indices.max() >= n_vertices))):
                    return None
                grads[name] = scipy.sparse.csr_matrix((data, indices, indptr), shape=shape)
    except Exception:  # noqa: BLE001 - any unreadable file is a miss, never a crash
        return None
    n_k = min(int(k), n_vertices)
    if (mass.shape != (n_vertices,) or evals.shape != (n_k,) or evecs.shape != (n_vertices, n_k)
            or not all(a.dtype == np.float64 for a in (mass, evals, evecs))):
        return None
    if not (np.all(np.isfinite(mass)) and np.all(np.isfinite(evals))
            and np.all(np.isfinite(evecs))
            and all(np.all(np.isfinite(g.data)) for g in grads.values())):
        return None
    return Operators(mass=mass, evals=evals, evecs=evecs,
                     grad_x=grads["grad_x"], grad_y=grads["grad_y"])


def _write(path: Path, arrays: dict[str, np.ndarray]) -> bool:
    """Atomically write `arrays` to `path`; False (and no leftovers) if the directory won't take it."""
    tmp_name = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp_name = tempfile.mkstemp(prefix=".writing-", suffix=".npz", dir=path.parent)
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp_name, path)
        return True
    except OSError:
        if tmp_name is not None:
            try:
                os.unlink(tmp_name)
            except OSError:
                pass
        return False


_memory: "OrderedDict[str, Operators]" = OrderedDict()  # key -> operators, most recently used last
_memory_lock = threading.Lock()
_memory_budget = 0


def _nbytes(ops: Operators) -> int:
    total = ops.mass.nbytes + ops.evals.nbytes + ops.evecs.nbytes
    for name in _SPARSE:
        m = getattr(ops, name)
        total += m.data.nbytes + m.indices.nbytes + m.indptr.nbytes
    return int(total)


def keep_in_memory(max_bytes: int) -> None:
    """Keep the most recently used operator sets, up to `max_bytes` in all, in this process
    (0: none, the default; a set larger than the budget is never kept)."""
    global _memory_budget
    with _memory_lock:
        _memory_budget = max(0, int(max_bytes))
        _trim()


def memory_keys() -> list[str]:
    """Keys held in memory, least recently used first (for tests)."""
    with _memory_lock:
        return list(_memory)


def _trim() -> None:
    total = sum(_nbytes(o) for o in _memory.values())
    while _memory and total > _memory_budget:
        _key, old = _memory.popitem(last=False)
        total -= _nbytes(old)


def _remember(key: str, ops: Operators) -> None:
    with _memory_lock:
        if _memory_budget <= 0 or _nbytes(ops) > _memory_budget:
            return
        _memory[key] = ops
        _memory.move_to_end(key)
        _trim()


def _recall(key: str) -> Operators | None:
    with _memory_lock:
        ops = _memory.get(key)
        if ops is not None:
            _memory.move_to_end(key)
        return ops


def load_or_compute(
    vertices: np.ndarray,
    faces: np.ndarray,
    k: int = 128,
    cache_dir: str | os.PathLike[str] | None = None,
    use_cache: bool = True,
) -> tuple[Operators, bool]:
    """Operators of the mesh and whether they came from the cache.

    `cache_dir` defaults to `paths.operator_cache_dir()`. With `use_cache=False` the cache is
    neither read nor written.
    """
    if not use_cache:
        return compute_operators(vertices, faces, k), False
    try:
        v, f = _canonical(vertices, faces)
    except (TypeError, ValueError):
        return compute_operators(vertices, faces, k), False  # raises the MeshError that says why
    if v.ndim != 2 or f.ndim != 2:
        return compute_operators(vertices, faces, k), False
    key = cache_key(v, f, k)
    held = _recall(key)
    if held is not None:
        return held, True
    directory = Path(cache_dir) if cache_dir is not None else operator_cache_dir()
    path = directory / f"{key}.npz"
    cached = _from_file(path, key, v.shape[0], k)
    if cached is not None:
        _remember(key, cached)
        return cached, True
    ops = compute_operators(vertices, faces, k)  # validates the caller's arrays itself
    _write(path, _to_arrays(ops, key))
    _remember(key, ops)
    return ops, False

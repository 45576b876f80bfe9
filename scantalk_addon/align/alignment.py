"""Mapping between the caller's space and the space the network was trained in (spec §7).

The network applies no centring, scaling or rotation: it expects metres, Y up, the face looking
along +Z, the head near the origin (FLAME). Output positions are mapped back with the exact
inverse, so the result lands in the caller's own space (displacements scaled by 1/s and rotated
into the mesh's frame).

Every alignment is a `Similarity` (similarity.py). The fixed modes are a table of named
transforms; `auto` estimates one per mesh (headfit.py); a JSON file or a `Similarity` is a manual
alignment. `resolve_alignment` turns any of these into the transform the pipeline applies.

| mode      | transform (mesh → network)                                                     |
|-----------|--------------------------------------------------------------------------------|
| `none`    | identity: the mesh already is in the training space                            |
| `blender` | (x, y, z) → (x, z, −y): Blender's Z up, a character facing −Y (the front view) |
| `auto`    | estimated by `headfit.fit_head` (scale snapped to a unit, rotation, position)  |
| `*.json`  | `{"matrix": 4x4 row-major}` written by `align` or by hand                      |
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path
from typing import Callable

import numpy as np

from ..errors import AlignmentError, ScanTalkError
from .headfit import CONFIDENCE_THRESHOLD, HeadFit, fit_head
from .mouth import closed_mouth_lip_line
from .similarity import Similarity

__all__ = [
    "ALIGN_MODES", "CONFIDENCE_THRESHOLD", "FIXED_MODES", "HeadFit", "Similarity", "closed_mouth_lip_line",
    "fit_head", "fixed_alignment", "from_network", "read_alignment", "resolve_alignment", "space_warnings",
    "to_network", "write_alignment",
]

_Map = Callable[[np.ndarray], np.ndarray]


def _identity(x: np.ndarray) -> np.ndarray:
    return x.copy()


def _blender_to_network(x: np.ndarray) -> np.ndarray:
    # Blender: x right, z up, a character faces −Y (the front view looks along +Y).
    # Network: x right, y up, the face looks along +Z.  So (x, y, z) → (x, z, −y).
    out = np.empty_like(x)
    out[..., 0] = x[..., 0]
    out[..., 1] = x[..., 2]
    out[..., 2] = -x[..., 1]
    return out


def _network_to_blender(x: np.ndarray) -> np.ndarray:
    # inverse: (x, y, z) → (x, −z, y)
    out = np.empty_like(x)
    out[..., 0] = x[..., 0]
    out[..., 1] = -x[..., 2]
    out[..., 2] = x[..., 1]
    return out


#: mode name → (to_network, from_network)
_MODES: dict[str, tuple[_Map, _Map]] = {
    "none": (_identity, _identity),
    "blender": (_blender_to_network, _network_to_blender),
}

#: mode name → the same mapping as a Similarity (what resolve_alignment returns)
_FIXED: dict[str, np.ndarray] = {
    "none": np.eye(4),
    "blender": np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0], [0, -1.0, 0, 0], [0, 0, 0, 1.0]]),
}

#: Modes that need no mesh (to_network / from_network accept these).
FIXED_MODES: tuple[str, ...] = tuple(_MODES)

#: The valid `align` names, for CLI choices and UI enums (a .json path is also accepted where files are).
ALIGN_MODES: tuple[str, ...] = FIXED_MODES + ("auto",)


def _lookup(mode: str) -> tuple[_Map, _Map]:
    key = mode.lower() if isinstance(mode, str) else mode
    try:
        return _MODES[key]
    except (KeyError, TypeError):
        raise ScanTalkError(
            f"unknown alignment mode {mode!r}; valid modes: {', '.join(FIXED_MODES)}"
        ) from None


def _check(vertices: np.ndarray) -> np.ndarray:
    arr = np.asarray(vertices)
    if arr.ndim not in (2, 3) or arr.shape[-1] != 3:
        raise ScanTalkError(
            f"alignment expects (V, 3) vertices or (T, V, 3) frames, got shape {arr.shape}"
        )
    if not np.issubdtype(arr.dtype, np.floating):
        arr = arr.astype(np.float64)
    return arr


#: Plausible size of a head in the network's space (FLAME: ~0.2 m wide, ~0.32 m tall).
HEAD_EXTENT_M: tuple[float, float] = (0.05, 0.6)


def space_warnings(vertices: np.ndarray, mode: str = "none") -> list[str]:
    """Warnings when a mesh, once mapped with `mode`, does not look like a head in network space.

    The network does no normalisation, so a mesh in centimetres or far from the origin animates
    as noise; a warning (not an error: the user may know better) says what to fix.
    """
    net = to_network(np.asarray(vertices, dtype=np.float64).reshape(-1, 3), mode)
    finite = net[np.isfinite(net).all(axis=1)]
    if len(finite) == 0:
        return []
    lo, hi = finite.min(axis=0), finite.max(axis=0)
    extent = float((hi - lo).max())
    out: list[str] = []
    if not HEAD_EXTENT_M[0] <= extent <= HEAD_EXTENT_M[1]:
        out.append(
            f"the mesh is {extent:.3g} units across; ScanTalk expects a head in metres (about 0.2 m wide, "
            "like FLAME), so the animation will look wrong: scale the mesh (centimetres: x 0.01, "
            "millimetres: x 0.001) before animating, or use --align auto"
        )
    centre = 0.5 * (lo + hi)
    distance = float(np.linalg.norm(centre))
    if distance > 0.25 and distance > extent:
        out.append(
            f"the mesh's centre is {distance:.3g} units from the origin; ScanTalk expects the head near the "
            "origin (like FLAME): move it there before animating, or use --align auto"
        )
    return out


def to_network(vertices: np.ndarray, mode: str = "none") -> np.ndarray:
    """Caller's space → network space; (V, 3) or (T, V, 3); returns a new array, dtype kept."""
    fwd, _ = _lookup(mode)
    return fwd(_check(vertices))


def from_network(vertices: np.ndarray, mode: str = "none") -> np.ndarray:
    """Network space → caller's space (exact inverse of `to_network`); (V, 3) or (T, V, 3)."""
    _, inv = _lookup(mode)
    return inv(_check(vertices))


def fixed_alignment(mode: str) -> Similarity:
    """The Similarity of a fixed mode ('none', 'blender')."""
    _lookup(mode)
    return Similarity.from_matrix(_FIXED[mode.lower()])


def read_alignment(path: str | os.PathLike[str]) -> Similarity:
    """A manual alignment from a JSON file `{"matrix": [[4 floats] x 4], ...}` (other keys ignored)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise AlignmentError(f"alignment file not found: {p}; write one with `align --mesh M --output {p.name}`") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise AlignmentError(f"cannot read alignment file {p}: {exc}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise AlignmentError(f"alignment file {p} is not valid JSON ({exc}); it needs a \"matrix\" of 4 rows of 4 numbers") from None
    if not isinstance(data, dict) or "matrix" not in data:
        raise AlignmentError(f"alignment file {p} has no \"matrix\" key; it needs {{\"matrix\": [[4 numbers] x 4]}}")
    try:
        return Similarity.from_matrix(data["matrix"])
    except AlignmentError as exc:
        raise AlignmentError(f"alignment file {p}: {exc}") from None


def write_alignment(path: str | os.PathLike[str], fit: HeadFit | Similarity) -> None:
    """Write the JSON form atomically (temp file + os.replace): a failed write leaves nothing behind."""
    if isinstance(fit, Similarity):
        fit = HeadFit(fit, 1.0, ())
    p = Path(path)
    text = json.dumps(fit.to_json(), indent=2) + "\n"
    fd, tmp = tempfile.mkstemp(prefix=".align-", suffix=".json.tmp", dir=p.parent if str(p.parent) else ".")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def resolve_alignment(align: str | os.PathLike[str] | Similarity, vertices: np.ndarray, triangles: np.ndarray,
                      weights: np.ndarray | None = None) -> tuple[Similarity, HeadFit | None]:
    """Any `align` value → the transform to apply; the HeadFit too when it was estimated ('auto')."""
    if isinstance(align, Similarity):
        return align, None
    if isinstance(align, (str, os.PathLike)):
        name = os.fspath(align)
        key = name.lower()
        if key == "auto":
            fit = fit_head(vertices, triangles, weights)
            return fit.transform, fit
        if key in _FIXED:
            return fixed_alignment(key), None
        if key.endswith(".json") or Path(name).is_file():
            return read_alignment(name), None
    raise AlignmentError(
        f"unknown alignment {align!r}; use one of {', '.join(ALIGN_MODES)} or the path of a .json file "
        "written by `align`"
    )

"""Mapping between the caller's space and the space the network was trained in (spec §7).

The network applies no centring, scaling or rotation: it expects metres, Y up, the face looking
along +Z, the head near the origin (FLAME). Blender is Z up with the front view looking at −Y,
so a head modelled facing the Blender front camera needs the axis swap below. Output positions
are mapped back with the exact inverse so the result lands in the caller's own space.

Each mode is a pair of functions on (..., 3) arrays; more modes (e.g. an automatic fit that
also scales and centres) can be added to `_MODES` without touching the callers. Modes that
need per-mesh parameters can be added later as objects with the same two methods.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from .errors import ScanTalkError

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

#: The valid `align` values, for CLI choices and UI enums.
ALIGN_MODES: tuple[str, ...] = tuple(_MODES)


def _lookup(mode: str) -> tuple[_Map, _Map]:
    key = mode.lower() if isinstance(mode, str) else mode
    try:
        return _MODES[key]
    except (KeyError, TypeError):
        raise ScanTalkError(
            f"unknown alignment mode {mode!r}; valid modes: {', '.join(ALIGN_MODES)}"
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
            "millimetres: x 0.001) before animating"
        )
    centre = 0.5 * (lo + hi)
    distance = float(np.linalg.norm(centre))
    if distance > 0.25 and distance > extent:
        out.append(
            f"the mesh's centre is {distance:.3g} units from the origin; ScanTalk expects the head near the "
            "origin (like FLAME): move it there before animating"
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

"""Which vertices the network animates, and by how much (numpy only: the add-on may import it).

A region is per-vertex weights (V,) in [0, 1]: the head of a full character, with a painted
falloff at the neck. The network runs on the region's sub-mesh only — vertices of weight > 0 and
the faces wholly inside them — every other vertex stays exactly where it is, and weights below 1
scale the displacement. Without a region every vertex has weight 1. Vertices that belong to no
face (loose points, or cut off by the region's border) have no sub-mesh to run on and stay still
too, so unreferenced vertices are the same case as vertices outside the region (`submesh`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ..errors import RegionError, ScanTalkError
from .npyfile import read_npy

#: Limits of `strength`: 0 = no motion, 1 = the network's own motion, 2 = twice as large.
STRENGTH_RANGE: tuple[float, float] = (0.0, 2.0)


def region_weights(region: np.ndarray, n_vertices: int) -> np.ndarray:
    """(V,) float64 weights in [0, 1] from per-vertex weights, a per-vertex bool mask or vertex indices.

    Integer arrays are vertex indices (weight 1 there, 0 elsewhere); float arrays must have one
    weight per vertex. Raises RegionError naming the problem: wrong shape or length, indices out
    of range, NaN or infinite, negative or above 1, nothing selected.
    """
    arr = np.asarray(region)
    if arr.ndim != 1:
        raise RegionError(f"a region must be a 1-D array of vertex indices or of {n_vertices} per-vertex weights, "
                          f"got shape {arr.shape}")
    if arr.dtype == bool:
        if len(arr) != n_vertices:
            raise RegionError(f"the region mask has {len(arr)} entries but the mesh has {n_vertices} vertices; "
                              "give one entry per vertex, in the mesh's vertex order")
        weights = arr.astype(np.float64)
    elif np.issubdtype(arr.dtype, np.integer):
        if arr.size and (int(arr.min()) < 0 or int(arr.max()) >= n_vertices):
            bad = arr[(arr < 0) | (arr >= n_vertices)]
            raise RegionError(f"{len(bad)} region vertex indices are out of range (valid 0..{n_vertices - 1}, "
                              f"found {int(bad[0])}); the region was made for another mesh")
        weights = np.zeros(n_vertices, dtype=np.float64)
        weights[arr] = 1.0
    elif np.issubdtype(arr.dtype, np.floating):
        if len(arr) != n_vertices:
            raise RegionError(f"the region has {len(arr)} weights but the mesh has {n_vertices} vertices; give one "
                              "weight per vertex (in the mesh's vertex order) or an integer array of vertex indices")
        weights = arr.astype(np.float64)
        if not np.isfinite(weights).all():
            raise RegionError(f"{int((~np.isfinite(weights)).sum())} region weights are NaN or infinite "
                              f"(first: vertex {int(np.flatnonzero(~np.isfinite(weights))[0])}); weights must be in [0, 1]")
        if weights.min() < 0.0 or weights.max() > 1.0:
            lo, hi = float(weights.min()), float(weights.max())
            raise RegionError(f"region weights must be in [0, 1], found {lo if lo < 0 else hi:g}; "
                              "0 keeps a vertex still, 1 moves it fully")
    else:
        raise RegionError(f"a region must hold vertex indices (integers) or weights (floats), not {arr.dtype}")
    if not (weights > 0).any():
        raise RegionError("the region is empty (no vertex has a weight above 0); select or paint the face's vertices")
    return weights


def read_vertex_file(path: str | os.PathLike[str], n_vertices: int, flag: str, what: str,
                     error: type[ScanTalkError] = RegionError) -> np.ndarray:
    """The one 1-D array of a per-vertex .npy a flag names (--region, --jaw-follow), checked against the mesh.

    Integers are vertex indices (each in 0..V-1); a bool mask or floats are one value per vertex (V of them,
    finite). `error` (the flag's own class) names the flag, the file and what is wrong; nothing in the file can
    run code (allow_pickle=False). Used by `load_region` and live/options.load_followed alike.
    """
    label = f"{flag} {path}"
    if not os.path.exists(path):
        raise error(f"{flag} file not found: {path}; check the path")
    arr = read_npy(path, error, f"{flag}: cannot read the {what} file")
    if arr.ndim != 1 or len(arr) == 0:
        raise error(f"{label}: give one 1-D array of vertex indices or of {n_vertices} per-vertex values, "
                    f"not shape {arr.shape}")
    kind = arr.dtype.kind
    if kind in "iu":
        bad = arr[(arr < 0) | (arr >= n_vertices)]
        if bad.size:
            raise error(f"{label}: {bad.size} {what} vertex indices are out of range (valid 0..{n_vertices - 1}, "
                        f"found {int(bad[0])}); the file was made for another mesh")
    elif kind in "bf":
        if len(arr) != n_vertices:
            raise error(f"{label}: the {what} has {len(arr)} {'weights' if kind == 'f' else 'mask entries'} but the "
                        f"mesh has {n_vertices} vertices; give one per vertex (in the mesh's vertex order) or an "
                        "integer array of vertex indices")
        if kind == "f" and not np.isfinite(arr).all():
            raise error(f"{label}: the value of vertex {int(np.flatnonzero(~np.isfinite(arr))[0])} is NaN or "
                        "infinite")
    else:
        raise error(f"{label}: a {what} holds vertex indices (integers) or per-vertex values (floats, bools), "
                    f"not {arr.dtype}")
    return arr


def load_region(path: str | os.PathLike[str], n_vertices: int, flag: str = "--region") -> np.ndarray:
    """Read a `.npy` region file (vertex indices or per-vertex weights) as (V,) weights."""
    arr = read_vertex_file(path, n_vertices, flag, "region")
    try:
        return region_weights(arr, n_vertices)
    except RegionError as exc:
        raise RegionError(f"{flag} {path}: {exc}") from None


def check_strength(strength: float) -> float:
    """`strength` as a float in STRENGTH_RANGE; RegionError otherwise."""
    lo, hi = STRENGTH_RANGE
    try:
        value = float(strength)
    except (TypeError, ValueError):
        raise RegionError(f"strength must be a number from {lo:g} to {hi:g}, got {strength!r}") from None
    if not lo <= value <= hi:  # also refuses NaN
        raise RegionError(f"strength must be from {lo:g} to {hi:g} (1 = the network's own motion), got {value:g}")
    return value


@dataclass(frozen=True)
class SubMesh:
    """The part of a mesh the network runs on."""

    moving: np.ndarray  # (V,) bool: vertices of the sub-mesh (weight > 0 and in a face wholly inside)
    triangles: np.ndarray  # (F', 3) int64: the faces wholly inside, indexing the sub-mesh's vertices
    loose: int  # vertices of weight > 0 left still because no face wholly inside the region uses them

    @property
    def everything(self) -> bool:
        return bool(self.moving.all())


def submesh(triangles: np.ndarray, n_vertices: int, weights: np.ndarray | None = None) -> SubMesh:
    """The sub-mesh of the vertices with weight > 0 (all vertices when `weights` is None).

    Raises RegionError when the region holds no whole face (e.g. a selection of isolated vertices).
    """
    tris = np.asarray(triangles, dtype=np.int64)
    inside = np.ones(n_vertices, dtype=bool) if weights is None else np.asarray(weights) > 0
    tris = tris[inside[tris].all(axis=1)] if weights is not None else tris
    if len(tris) == 0:
        raise RegionError("the region holds no whole face (only isolated vertices or edges); "
                          "select or paint the face's surface, not single vertices")
    moving = np.zeros(n_vertices, dtype=bool)
    moving[tris.reshape(-1)] = True
    new_index = np.cumsum(moving) - 1
    return SubMesh(moving=moving, triangles=new_index[tris] if not moving.all() else tris,
                   loose=int((inside & ~moving).sum()))

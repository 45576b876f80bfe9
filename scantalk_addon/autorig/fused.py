"""Fused eyes: a scan whose lids and eyeballs are one surface. The blink closes along that surface.

The template's lids have an opening and nothing in it; a fused mesh has skin there (the visible eyeball, a
cap). Copying the nearest lid's offsets onto the cap would move its upper half down with the upper lid and its
lower half up with the lower one, through each other: a fold. Instead the cap's offsets are the harmonic
interpolation of the offsets round it (Δd = 0 on the cap, the transferred offsets on its rim): when the lids
meet, the cap is drawn together between them, like a curtain, with no fold.

The cap: the mesh's skin vertices inside the registered template's lid margin (seen along the view axis,
off the registered template's surface by more than CAP_OFF_TEMPLATE_M (a lid lies on it, the eyeball under an
opening does not), in front of the eyeball's centre and facing forward (normal·z > CAP_FACING) — so an eye socket behind the lids, which faces
the eyeball, is never taken for a cap.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

CAP_SHRINK = 1.0
#: and off the registered template by more than this (metres): the lids of a mesh with open eyes lie on it
CAP_OFF_TEMPLATE_M = 0.0005
CAP_FACING = 0.3


def _inside(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """(P,) bool: 2-D points inside the closed polygon (even-odd ray casting)."""
    x, y = points[:, 0:1], points[:, 1:2]
    a, b = polygon, np.roll(polygon, -1, axis=0)
    crosses = (a[None, :, 1] > y) != (b[None, :, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        at = a[None, :, 0] + (y - a[None, :, 1]) * (b[None, :, 0] - a[None, :, 0]) / (b[None, :, 1] - a[None, :, 1])
    return (crosses & (x < at)).sum(axis=1) % 2 == 1


def cap_vertices(net: np.ndarray, normals: np.ndarray, candidates: np.ndarray, loops: tuple[np.ndarray, ...],
                 registered: np.ndarray, eye_centres: np.ndarray) -> np.ndarray:
    """Indices (into net) of the candidate vertices that close an eye opening (module docstring)."""
    out = []
    for loop, centre in zip(loops, eye_centres):
        ring = registered[loop]
        mid = ring.mean(axis=0)
        order = np.argsort(np.arctan2(ring[:, 1] - mid[1], ring[:, 0] - mid[0]))
        polygon = mid[:2] + CAP_SHRINK * (ring[order, :2] - mid[:2])
        c = candidates[(normals[candidates, 2] > CAP_FACING) & (net[candidates, 2] > centre[2])]
        near = np.linalg.norm(net[c, :2] - mid[:2], axis=1) < np.linalg.norm(ring[:, :2] - mid[:2], axis=1).max()
        c = c[near]
        out.append(c[_inside(net[c, :2], polygon)])
    return np.concatenate(out) if out else np.zeros(0, dtype=np.int64)


class CapFill:
    """The harmonic fill of the cap vertices from their rim, factored once for every key."""

    def __init__(self, triangles: np.ndarray, n_vertices: int, cap: np.ndarray) -> None:
        e = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
        a = scipy.sparse.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n_vertices, n_vertices)).tocsr()
        a = ((a + a.T) > 0).astype(np.float64)
        self.lap = (scipy.sparse.diags(np.asarray(a.sum(axis=1)).ravel()) - a).tocsr()
        self.cap = cap
        sub = self.lap[cap][:, cap] + 1e-9 * scipy.sparse.eye(len(cap))
        self._lu = scipy.sparse.linalg.splu(sub.tocsc())

    def __call__(self, d: np.ndarray) -> np.ndarray:
        """`d` (V, 3) with its cap rows replaced by the harmonic fill of the others (in place; returned)."""
        d[self.cap] = 0.0
        d[self.cap] = self._lu.solve(-np.ascontiguousarray((self.lap @ d)[self.cap]))
        return d

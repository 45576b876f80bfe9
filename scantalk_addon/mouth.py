"""Is there an opening between the lips? (paper §4.4: without one the network cannot open the mouth).

Judged in the training space (after alignment), where the mouth of every training head lies in
the same box below the nose. The mouth is open when the surface has a hole there (boundary edges
between the lips, as FLAME has) or the front surface along the midline drops deep between the
lips (a modelled mouth bag); otherwise the lips are one sheet and the line where they meet is
returned so the artist can see it (and cut it).
"""

from __future__ import annotations

import numpy as np

#: the mouth box in the training space, metres: |x| <= half width, y range, in front of z (FLAME, VOCASET,
#: BIWI, Multiface and thanos all have their mouth centre inside it: y -0.054 .. -0.037)
MOUTH_HALF_WIDTH_M = 0.028
MOUTH_Y_RANGE_M = (-0.075, -0.02)
MOUTH_FRONT_Z_M = 0.015
#: the lip line: vertices of the front surface within this height of the crease between the lips
LIP_LINE_HALF_HEIGHT_M = 0.002


def _boundary_edges(triangles: np.ndarray) -> np.ndarray:
    """(B, 2) edges used by exactly one triangle."""
    f = np.asarray(triangles, dtype=np.int64)
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    e = e[e[:, 0] != e[:, 1]]
    uniq, counts = np.unique(e, axis=0, return_counts=True)
    return uniq[counts == 1]


def _in_mouth_box(v: np.ndarray) -> np.ndarray:
    return ((np.abs(v[:, 0]) <= MOUTH_HALF_WIDTH_M) & (v[:, 1] >= MOUTH_Y_RANGE_M[0])
            & (v[:, 1] <= MOUTH_Y_RANGE_M[1]) & (v[:, 2] >= MOUTH_FRONT_Z_M))


def closed_mouth_lip_line(net_vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray | None:
    """Indices of the lip-line vertices when the lips are closed; None when open or there is no mouth to judge."""
    v = np.asarray(net_vertices, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    if len(f) == 0:
        return None
    used = np.zeros(len(v), dtype=bool)
    used[f.reshape(-1)] = True
    box = _in_mouth_box(v) & used
    if box.sum() < 12:
        return None  # nothing in the mouth region: not a face there, cannot judge
    edges = _boundary_edges(f)
    if len(edges) and (box[edges[:, 0]] & box[edges[:, 1]]).any():
        return None  # a hole between the lips
    # the crease between the lips: the deepest point of the midline's front profile in the box
    idx = np.flatnonzero(box)
    pts = v[idx]
    mid = np.abs(pts[:, 0]) <= 0.004
    if mid.sum() < 4:
        return None
    mp = pts[mid]
    bins = np.round((mp[:, 1] - MOUTH_Y_RANGE_M[0]) / 0.002).astype(np.int64)
    front = np.full(bins.max() + 1, -np.inf)
    np.maximum.at(front, bins, mp[:, 2])
    ok = np.isfinite(front)
    ys = MOUTH_Y_RANGE_M[0] + 0.002 * np.flatnonzero(ok)
    zs = front[ok]
    if len(zs) < 3:
        return None
    interior = slice(1, len(zs) - 1)
    crease = int(np.argmin(zs[interior])) + 1
    y_lip = float(ys[crease])
    depth = float(min(zs[:crease].max(), zs[crease + 1:].max()) - zs[crease])
    if depth > 0.006:
        return None  # the front surface drops deep between the lips: a modelled aperture
    near = (np.abs(pts[:, 1] - y_lip) <= LIP_LINE_HALF_HEIGHT_M + 1e-9) & (pts[:, 2] >= zs[crease] - 0.012)
    line = idx[near]
    return line if len(line) else None

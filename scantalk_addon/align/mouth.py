"""Is there an opening between the lips? (paper §4.4: without one the network cannot open the mouth).

Judged in the training space (after alignment), where the mouth of every training head lies in
the same box below the nose. The mouth is open when the surface has a hole there (boundary edges
between the lips, as FLAME has) or when the way over the surface from the upper lip to the lower
one is much longer than the way through the air (a modelled mouth bag); otherwise the lips are one
sheet and the line where they meet is returned so the artist can see it (and cut it).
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
    n = int(e.max()) + 1 if len(e) else 1
    keys, counts = np.unique(e[:, 0] * n + e[:, 1], return_counts=True)  # 1-D keys: unique(axis=0) is ~20x slower
    once = keys[counts == 1]
    return np.stack([once // n, once % n], axis=1)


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
    # an edge with both ends in the box lies only in faces touching the box: count those faces alone
    edges = _boundary_edges(f[box[f].any(axis=1)])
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
    crease = _crease(zs)
    y_lip, z_lip = float(ys[crease]), float(zs[crease])
    # the lips are one sheet when the way over the surface from the upper lip to the lower one is
    # about as short as the way through the air; through a mouth bag or round a slit it is far longer
    frontal = idx[pts[:, 2] >= z_lip - 0.012]
    upper = frontal[(np.abs(v[frontal, 0]) <= 0.006) & (v[frontal, 1] > y_lip + 0.003) & (v[frontal, 1] < y_lip + 0.009)]
    lower = frontal[(np.abs(v[frontal, 0]) <= 0.006) & (v[frontal, 1] < y_lip - 0.003) & (v[frontal, 1] > y_lip - 0.009)]
    if len(upper) == 0 or len(lower) == 0:
        return None
    through_air = float(np.min(np.linalg.norm(v[upper][:, None] - v[lower][None], axis=2)))
    region = np.linalg.norm(v - [0.0, y_lip, z_lip], axis=1) <= 0.04
    over_surface = _surface_distance(v, f, region, upper, lower, limit=GEODESIC_RATIO * through_air + 0.004)
    if over_surface > GEODESIC_RATIO * through_air + 0.004:
        return None
    pts_y = v[idx, 1]
    line = idx[(np.abs(pts_y - y_lip) <= LIP_LINE_HALF_HEIGHT_M + 1e-9) & (v[idx, 2] >= z_lip - 0.012)]
    return line if len(line) else None


#: lips count as closed when the shortest way over the surface between them is at most this many times
#: the straight distance (+ 4 mm): a closed scan has ~1.2, a filled slit ~1.5, FLAME's open mouth is a hole
GEODESIC_RATIO = 2.0


def _crease(zs: np.ndarray) -> int:
    """Index of the lip line in a front profile (top to bottom not assumed): the lowest point between the
    two most prominent bulges (the lips), else the lowest inner point (the chin's fold is a crease too,
    but below a bulge only on one side)."""
    inner = np.arange(1, len(zs) - 1)
    peaks = inner[(zs[inner] >= zs[inner - 1]) & (zs[inner] >= zs[inner + 1])]
    if len(peaks) >= 2:
        a, b = np.sort(peaks[np.argsort(zs[peaks])[-2:]])
        if b - a >= 2:
            return int(a + np.argmin(zs[a:b + 1]))
    return int(np.argmin(zs[1:-1])) + 1


def _surface_distance(v: np.ndarray, f: np.ndarray, region: np.ndarray, sources: np.ndarray,
                      targets: np.ndarray, limit: float) -> float:
    """Shortest edge path from any source to any target vertex, inside `region` (inf beyond `limit`)."""
    tri = f[region[f].all(axis=1)]
    e = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    e = np.concatenate([e, e[:, ::-1]])
    length = np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1)
    dist = np.full(len(v), np.inf)
    dist[sources] = 0.0
    for _ in range(200):  # Bellman-Ford on a few hundred vertices; stops when nothing improves
        cand = dist[e[:, 0]] + length
        new = dist.copy()
        np.minimum.at(new, e[:, 1], cand)
        new[new > limit] = np.inf
        if np.array_equal(new, dist):
            break
        dist = new
    return float(dist[targets].min())

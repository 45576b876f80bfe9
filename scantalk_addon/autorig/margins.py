"""The lid and lip margins: where the template's skin turns into its sockets, and where a skin-only mesh ends.

Why: closest points alone let the template slide along the skin, and the blink and the lip keys change fastest
exactly at the margins (a lid margin 1 mm off leaves a blink 1 mm open). A mesh whose eyes and mouth are open
holes has its margins as boundary edges; pairing them with the template's margins (both ways, within
MAX_DISTANCE_M) pins them. A mesh without such holes (fused eyes, a mouth bag) gives no pairs and loses nothing.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .template import EYE_SOCKET_LEFT, EYE_SOCKET_RIGHT, FACE, MOUTH_SOCKET, Template

MAX_DISTANCE_M = 0.006
#: candidate segments per query
_K = 12


def _edges(f: np.ndarray) -> np.ndarray:
    return np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])


def template_margin_segments(template: Template) -> np.ndarray:
    """(S, 2) template edges between two face vertices that both touch a socket (the margins' polylines)."""
    e = _edges(template.triangles)
    part = template.part
    socket = np.isin(part, (MOUTH_SOCKET, EYE_SOCKET_LEFT, EYE_SOCKET_RIGHT))
    touches = np.zeros(len(part), dtype=bool)
    cross = (part[e[:, 0]] == FACE) & socket[e[:, 1]]
    touches[e[cross, 0]] = True
    seg = e[touches[e[:, 0]] & touches[e[:, 1]]]
    return np.unique(np.sort(seg, axis=1), axis=0)


def boundary_segments(f: np.ndarray) -> np.ndarray:
    """(B, 2) edges used by one face only."""
    e = np.sort(_edges(f), axis=1)
    uniq, counts = np.unique(e, axis=0, return_counts=True)
    return uniq[counts == 1]


def closest_on_segments(points: np.ndarray, v: np.ndarray, seg: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(distance, segment index, t in [0, 1]) of each point's closest point on the segments (v[a] + t (v[b] − v[a]))."""
    a, b = v[seg[:, 0]], v[seg[:, 1]]
    k = min(_K, len(seg))
    _, cand = cKDTree(0.5 * (a + b)).query(points, k=k)
    cand = cand.reshape(len(points), k)
    pa, ab = a[cand], (b - a)[cand]
    t = np.clip(((points[:, None] - pa) * ab).sum(axis=2) / np.maximum((ab * ab).sum(axis=2), 1e-30), 0.0, 1.0)
    d = np.linalg.norm(pa + t[..., None] * ab - points[:, None], axis=2)
    best = np.argmin(d, axis=1)
    rows = np.arange(len(points))
    return d[rows, best], cand[rows, best], t[rows, best]


def loops(seg: np.ndarray) -> list[np.ndarray]:
    """The vertex sets of the connected components of a segment graph."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    ids, inv = np.unique(seg, return_inverse=True)
    inv = inv.reshape(seg.shape)
    g = coo_matrix((np.ones(len(seg)), (inv[:, 0], inv[:, 1])), shape=(len(ids), len(ids)))
    _, label = connected_components(g, directed=False)
    return [ids[label == k] for k in range(label.max() + 1)]


def corner_pairs(x: np.ndarray, t_loops: list[np.ndarray], target_v: np.ndarray,
                 m_loops: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(template vertex ids, target points): the corners (the two ends across x: the eyes' canthi, the mouth's
    corners) of each template margin loop paired with those of the mesh's boundary loop that matches it (its
    centre within CORNER_MATCH of the loop's width, its width within 30 %). Closest points let a margin slide along
    itself; its corners do not."""
    ids, points = [], []
    for loop in t_loops:
        p = x[loop]
        width = np.ptp(p[:, 0])
        best, best_d = None, np.inf
        for m in m_loops:
            q = target_v[m]
            d = np.linalg.norm(q.mean(axis=0) - p.mean(axis=0))
            if d < CORNER_MATCH * width and abs(np.ptp(q[:, 0]) - width) < 0.3 * width and d < best_d:
                best, best_d = m, d
        if best is None:
            continue
        q = target_v[best]
        ids += [loop[np.argmin(p[:, 0])], loop[np.argmax(p[:, 0])]]
        points += [q[np.argmin(q[:, 0])], q[np.argmax(q[:, 0])]]
    return np.array(ids, dtype=np.int64), np.array(points).reshape(-1, 3)


#: a boundary loop matches a template margin when their centres are this share of its width apart
CORNER_MATCH = 0.3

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

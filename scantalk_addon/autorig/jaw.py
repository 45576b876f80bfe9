"""The lower teeth, gums and tongue move rigidly with the jaw.

The ICT kit's jaw keys turn its lower teeth rigidly (jawOpen 25.3 degrees); tools/make_autorig_template.py
stores each key's rigid motion of them (Kabsch). Each vertex of a mesh's inner shells takes that motion when
its nearest kit teeth, gums or tongue point (after the registration's shift of the mouth) is one the kit's jaw
moves: per vertex, not per shell, because a gums-and-tongue shell is one piece
from the palate to the floor of the mouth, and ICT's jawOpen moves only its lower part (moving the whole shell
moved the upper gums by 40 mm, which cost the round trip on heads with shells: docs/auto-rig.md).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse
from scipy.spatial import cKDTree

from .template import Template

#: a point's vote is the moving share of this many nearest kit inner points, averaged this many times
LOWER_NEIGHBOURS = 8
SMOOTH_ROUNDS = 20
#: a key moves the jaw when its rigid motion moves a point 1 cm from the hinge by more than this (metres)
MOVES_M = 1e-5
#: a piece of the inner shells this much of which the vote moves (or keeps) moves (or stays) whole
WHOLE_SHARE = 0.7


def lower_vertices(net_points: np.ndarray, template: Template, shift: np.ndarray,
                   triangles: np.ndarray | None = None, pieces: np.ndarray | None = None) -> np.ndarray:
    """(N,) bool: the inner-shell points that move with the jaw (module docstring). ICT's own jawOpen moves each
    of its inner points fully or not at all, so the choice is per point, not a blend: the share of a point's
    LOWER_NEIGHBOURS nearest kit points that move, averaged SMOOTH_ROUNDS times over its neighbours along the
    shells' `triangles` (over the N points), over one half. The averaging is what keeps the line between the
    moving and the still part clean where the mesh's inner shells lie a little off the kit's (another identity):
    the nearest kit point alone interleaves them there, and the faces between turn over (c2: 1,354 faces flipped
    by the jaw keys at weight 1; 36 with the averaging, where a whole shell moved 5). `pieces` (N,): the shell
    each point is on (mesh/shells.py's connected shells), for _whole_pieces."""
    _, nearest = cKDTree(template.inner_points).query(net_points - shift, k=LOWER_NEIGHBOURS)
    share = template.inner_lower[nearest].mean(axis=1)
    if triangles is not None and len(triangles):
        e = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
        n = len(net_points)
        a = scipy.sparse.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
        a = (((a + a.T) > 0).astype(np.float64) + scipy.sparse.eye(n)).tocsr()
        a = scipy.sparse.diags(1.0 / np.asarray(a.sum(axis=1)).ravel()) @ a
        for _ in range(SMOOTH_ROUNDS):
            share = a @ share
    lower = share > 0.5
    return lower if pieces is None else _whole_pieces(lower, pieces)


def _whole_pieces(lower: np.ndarray, pieces: np.ndarray) -> np.ndarray:
    """A piece of the inner shells (a connected component: one tooth, a row of teeth) that mostly moves or
    mostly stays moves or stays whole: a tooth is rigid. On a dense mesh the vote's averaging reaches less far,
    and an upper tooth's tip, which lies against the lower teeth, was voted down with the jaw (c6, 100k: 13-28 %
    of five upper teeth, whose faces then folded). A piece the vote splits evenly (gums and tongue from the
    palate to the floor of the mouth) keeps its per-vertex line. `pieces` (N,): each point's piece label."""
    _, piece = np.unique(pieces, return_inverse=True)
    share = np.bincount(piece, weights=lower.astype(np.float64)) / np.bincount(piece)
    whole = (share <= 1.0 - WHOLE_SHARE) | (share >= WHOLE_SHARE)
    return np.where(whole[piece], share[piece] >= 0.5, lower)


def jaw_keys(template: Template) -> list[int]:
    """Indices of the template's keys that move the lower teeth."""
    probe = template.eye_centre.mean(axis=0) + np.array([0.0, -0.06, 0.0])
    return [k for k in range(len(template.names))
            if np.linalg.norm(template.jaw_rotation[k] @ probe + template.jaw_translation[k] - probe) > MOVES_M]


def jaw_delta(template: Template, k: int, net_points: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """(N, 3) network-space offsets: key k's rigid motion of the kit's lower teeth, moved by `shift`."""
    q = net_points - shift
    return q @ template.jaw_rotation[k].T + template.jaw_translation[k] - q

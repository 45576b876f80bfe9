"""The lower teeth, gums and tongue move rigidly with the jaw.

The ICT kit's jaw keys turn its lower teeth rigidly (jawOpen 25.3 degrees); tools/make_autorig_template.py
stores each key's rigid motion of them (Kabsch). Each vertex of a mesh's inner shells takes that motion in
the share of its LOWER_NEIGHBOURS nearest kit teeth, gums and tongue points (after the registration's shift of
the mouth) that the kit's jaw moves: per vertex, not per shell, because a gums-and-tongue shell is one piece
from the palate to the floor of the mouth, and ICT's jawOpen moves only its lower part (moving the whole shell
moved the upper gums by 40 mm, which cost the round trip on heads with shells: docs/auto-rig.md).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse
from scipy.spatial import cKDTree

from .template import Template

#: a key moves the jaw when its rigid motion moves a point 1 cm from the hinge by more than this (metres)
MOVES_M = 1e-5


#: a vertex's jaw share is the lower share of this many nearest kit inner points
LOWER_NEIGHBOURS = 8


#: Jacobi rounds of neighbour averaging of the share along the shells' own edges (a smooth hinge, as ICT's)
SMOOTH_ROUNDS = 20


def lower_weights(net_points: np.ndarray, template: Template, shift: np.ndarray,
                  triangles: np.ndarray | None = None) -> np.ndarray:
    """(N,) in [0, 1]: how much of the jaw's rigid motion each inner-shell point takes (module docstring);
    `triangles` (over the N points): the shells' faces, along which the share is smoothed."""
    _, nearest = cKDTree(template.inner_points).query(net_points - shift, k=LOWER_NEIGHBOURS)
    share = template.inner_lower[nearest].mean(axis=1)
    if triangles is None or not len(triangles):
        return share
    e = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    n = len(net_points)
    a = scipy.sparse.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    a = ((a + a.T) > 0).astype(np.float64)
    a = (a + scipy.sparse.eye(n)).tocsr()
    a = scipy.sparse.diags(1.0 / np.asarray(a.sum(axis=1)).ravel()) @ a
    for _ in range(SMOOTH_ROUNDS):
        share = a @ share
    return share


def jaw_keys(template: Template) -> list[int]:
    """Indices of the template's keys that move the lower teeth."""
    probe = template.eye_centre.mean(axis=0) + np.array([0.0, -0.06, 0.0])
    return [k for k in range(len(template.names))
            if np.linalg.norm(template.jaw_rotation[k] @ probe + template.jaw_translation[k] - probe) > MOVES_M]


def jaw_delta(template: Template, k: int, net_points: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """(N, 3) network-space offsets: key k's rigid motion of the kit's lower teeth, moved by `shift`."""
    q = net_points - shift
    return q @ template.jaw_rotation[k].T + template.jaw_translation[k] - q

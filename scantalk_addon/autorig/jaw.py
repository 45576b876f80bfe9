"""The lower teeth, gums and tongue move rigidly with the jaw.

The ICT kit's jaw keys turn its lower teeth rigidly (jawOpen 25.3 degrees); tools/make_autorig_template.py
stores each key's rigid motion of them (Kabsch). A mesh's inner shells that lie nearer the kit's lower teeth
and gums than its upper ones (after the registration's shift of the mouth) take that motion; the others stay.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .template import Template

#: a key moves the jaw when its rigid motion moves a point 1 cm from the hinge by more than this (metres)
MOVES_M = 1e-5


def lower_shells(net: np.ndarray, shell_of_vertex: np.ndarray, hidden: list[int], template: Template,
                 shift: np.ndarray) -> list[int]:
    """The hidden shells that move with the jaw: most of their vertices are nearest the kit's lower parts."""
    tree = cKDTree(template.inner_points)
    out = []
    for s in hidden:
        p = net[shell_of_vertex == s] - shift
        _, nearest = tree.query(p)
        if template.inner_lower[nearest].mean() > 0.5:
            out.append(s)
    return out


def jaw_keys(template: Template) -> list[int]:
    """Indices of the template's keys that move the lower teeth."""
    probe = template.eye_centre.mean(axis=0) + np.array([0.0, -0.06, 0.0])
    return [k for k in range(len(template.names))
            if np.linalg.norm(template.jaw_rotation[k] @ probe + template.jaw_translation[k] - probe) > MOVES_M]


def jaw_delta(template: Template, k: int, net_points: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """(N, 3) network-space offsets: key k's rigid motion of the kit's lower teeth, moved by `shift`."""
    q = net_points - shift
    return q @ template.jaw_rotation[k].T + template.jaw_translation[k] - q

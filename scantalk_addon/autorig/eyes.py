"""The eyeLook keys on separate eyeballs: each eyeball shell turns about its own centre.

The ICT kit's eyeLook keys move only the lids (its eyeballs turn by a separate control), so the turn is the
engine's own: LOOK_DEG at weight 1, as the gaze layer assumes (live/gaze.py key_range_deg: ARKit's captures
reach about 30 degrees). Directions in the network's frame (x to the character's left, y up, z forward).
"""

from __future__ import annotations

import numpy as np

LOOK_DEG = 30.0

#: key -> (eye: 0 left / 1 right, axis, sign): a turn about `axis` by sign x LOOK_DEG (right-handed)
LOOK_KEYS: dict[str, tuple[int, tuple[float, float, float], float]] = {
    "eyeLookUpLeft": (0, (1.0, 0.0, 0.0), -1.0), "eyeLookDownLeft": (0, (1.0, 0.0, 0.0), 1.0),
    "eyeLookInLeft": (0, (0.0, 1.0, 0.0), -1.0), "eyeLookOutLeft": (0, (0.0, 1.0, 0.0), 1.0),
    "eyeLookUpRight": (1, (1.0, 0.0, 0.0), -1.0), "eyeLookDownRight": (1, (1.0, 0.0, 0.0), 1.0),
    "eyeLookInRight": (1, (0.0, 1.0, 0.0), 1.0), "eyeLookOutRight": (1, (0.0, 1.0, 0.0), -1.0),
}


def rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    k = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * (kx @ kx)


def sphere_centre(p: np.ndarray) -> np.ndarray:
    """Least-squares sphere centre of points p (N, 3)."""
    a = np.hstack([2.0 * p, np.ones((len(p), 1))])
    sol, *_ = np.linalg.lstsq(a, (p ** 2).sum(axis=1), rcond=None)
    return sol[:3]


def eyeball_groups(net: np.ndarray, shell_of_vertex: np.ndarray, eyeball_shells: list[int]) -> list[tuple[np.ndarray, np.ndarray]]:
    """[(vertex indices, centre)] for the left eye then the right (x > 0 is the character's left); the shells
    of one eye (cornea and sclera) are joined; an eye without a shell is left out (empty indices)."""
    out = []
    for side in (1.0, -1.0):
        shells = [s for s in eyeball_shells if side * net[shell_of_vertex == s, 0].mean() > 0]
        idx = np.flatnonzero(np.isin(shell_of_vertex, shells)) if shells else np.zeros(0, dtype=np.int64)
        centre = sphere_centre(net[idx]) if len(idx) >= 4 else np.zeros(3)
        out.append((idx, centre))
    return out


def look_delta(name: str, net_points: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """(N, 3) network-space offsets that turn the points about `centre` as key `name` does at weight 1."""
    _, axis, sign = LOOK_KEYS[name]
    r = rotation(np.array(axis), np.radians(sign * LOOK_DEG))
    p = net_points - centre
    return p @ r.T - p

"""Where the preview movie's camera goes: in front of the face, framing the head (pure numpy, no bpy).

The network's space says where a head's front is: Y up, the face looking along +Z, metres, the
head near the origin. The run that animated an object recorded the matrix that took its local
coordinates there (alignment Auto, Empty, Blender or None), so the camera is placed in the
network's space — on the +Z axis through the head's centre, looking back along -Z with +Y up —
and carried into the scene by the object's world matrix and that matrix's inverse. This works
for a head alone, a full character (only the points near the network's head are framed) and
any units, up axis and facing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

HEAD_RADIUS_M = 0.3  # points farther than this from the network's origin are not the head (a body, a hat)
SENSOR_MM = 36.0  # Blender's default sensor width (sensor_fit AUTO: the larger image side)
LENS_MM = 50.0
MARGIN = 1.15  # the head fills 1 / MARGIN of the frame's tighter side


@dataclass(frozen=True)
class CameraPlacement:
    """A camera's world matrix (4, 4) (rotation orthonormal, no scale), its lens, and clip distances."""

    matrix_world: np.ndarray
    lens_mm: float
    clip_start: float
    clip_end: float


def head_points(local: np.ndarray, to_network: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """(N, 3) float64 network-space points of the head: the animated region (weights > 0) if given,
    else the points within HEAD_RADIUS_M of the network's origin (all of them if none is)."""
    m = np.asarray(to_network, dtype=np.float64)
    if m.shape != (4, 4):
        raise ValueError(f"to_network must be (4, 4), got {m.shape}")
    pts = np.asarray(local, dtype=np.float64) @ m[:3, :3].T + m[:3, 3]
    if weights is not None:
        chosen = pts[np.asarray(weights) > 0]
    else:
        chosen = pts[np.linalg.norm(pts, axis=1) <= HEAD_RADIUS_M]
    return chosen if len(chosen) >= 3 else pts


def front_camera(points_net: np.ndarray, network_to_world: np.ndarray, aspect: float,
                 lens_mm: float = LENS_MM, margin: float = MARGIN) -> CameraPlacement:
    """A camera in front of `points_net` ((N, 3), network space) that frames all of them.

    `network_to_world` (4, 4) carries network coordinates into the scene (the object's world
    matrix after the inverse of its local -> network matrix). `aspect` = width / height.
    """
    p = np.asarray(points_net, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise ValueError(f"points_net must be (N, 3) with N > 0, got {p.shape}")
    if not aspect > 0:
        raise ValueError(f"aspect must be positive, got {aspect}")
    lo, hi = p.min(axis=0), p.max(axis=0)
    centre, half = (lo + hi) / 2.0, np.maximum((hi - lo) / 2.0, 1e-6)
    tan_wide = SENSOR_MM / 2.0 / lens_mm  # half-angle tangent along the larger image side
    tan_x, tan_y = (tan_wide, tan_wide / aspect) if aspect >= 1.0 else (tan_wide * aspect, tan_wide)
    distance = half[2] + margin * max(half[0] / tan_x, half[1] / tan_y)
    eye = centre + np.array([0.0, 0.0, distance])

    a = np.asarray(network_to_world, dtype=np.float64)
    if a.shape != (4, 4):
        raise ValueError(f"network_to_world must be (4, 4), got {a.shape}")
    lin = a[:3, :3]
    x = lin @ np.array([1.0, 0.0, 0.0])
    y = lin @ np.array([0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y -= x * (x @ y)  # Gram-Schmidt: a sheared or unevenly scaled object still gives a rotation
    y /= np.linalg.norm(y)
    z = np.cross(x, y)  # the camera looks along its -Z: from the eye back to the face
    out = np.eye(4)
    out[:3, 0], out[:3, 1], out[:3, 2] = x, y, z
    out[:3, 3] = lin @ eye + a[:3, 3]
    dist_world = float(np.linalg.norm(lin @ np.array([0.0, 0.0, distance])))
    return CameraPlacement(matrix_world=out, lens_mm=float(lens_mm), clip_start=dist_world * 0.01,
                           clip_end=dist_world * 20.0)


__all__ = ["CameraPlacement", "front_camera", "head_points"]

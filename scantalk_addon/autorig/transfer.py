"""Each template expression carried onto the mesh's own vertices: the offset at the vertex's closest point on
the registered template (barycentric), unchanged in direction.

Why copy rather than re-orient (deformation transfer): the ICT model is additive, an expression's offsets are
the same vectors whatever the identity, so the right offset at a point is the template's offset at the
corresponding point; re-orienting it by the local rotation of the registration would move it off that (docs/auto-rig.md).
Vertices far from the template (shoulders, hair, a hat) fade to no motion between FADE_NEAR_M and FADE_FAR_M.
"""

from __future__ import annotations

import numpy as np

from .closest import barycentric, closest, interpolation_matrix

FADE_NEAR_M = 0.006
FADE_FAR_M = 0.015


def transfer_matrix(points: np.ndarray, registered: np.ndarray, triangles: np.ndarray):
    """(P, N) CSR: each point's barycentric weights on the registered template, faded with distance."""
    d, tri, c = closest(points, registered, triangles)
    w = barycentric(c, registered, triangles[tri])
    fade = np.clip((FADE_FAR_M - d) / (FADE_FAR_M - FADE_NEAR_M), 0.0, 1.0)
    m = interpolation_matrix(triangles[tri], w * fade[:, None], len(registered))
    m.eliminate_zeros()
    return m, d

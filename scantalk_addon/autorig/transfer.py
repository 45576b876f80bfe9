"""Each template expression carried onto the mesh's own vertices: the offset at the vertex's closest point on
the registered template (barycentric), unchanged in direction.

Why copy rather than re-orient (deformation transfer): the ICT model is additive, an expression's offsets are
the same vectors whatever the identity, so the right offset at a point is the template's offset at the
corresponding point; re-orienting it by the local rotation of the registration would move it off that
(docs/auto-rig.md). Where two sheets of skin lie close and face each other (the lips where they touch, the
floor and roof of the mouth bag) the closest point can be on the wrong sheet, so a vertex whose closest
template triangle faces away from it takes the closest point on the triangles round the template vertex
nearest it in position and normal together. Vertices far from the template (shoulders, hair, a hat) fade to
no motion between FADE_NEAR_M and FADE_FAR_M.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..mesh.geometry import face_normals, vertex_normals
from .closest import barycentric, closest, interpolation_matrix

FADE_NEAR_M = 0.006
FADE_FAR_M = 0.015
#: a closest triangle whose normal and the vertex's have a cosine under this is on the wrong sheet
FACING_COS = 0.0
#: metres per unit of normal difference in the fallback's nearest-vertex search
NORMAL_WEIGHT_M = 0.01


def _project(points: np.ndarray, v: np.ndarray, tris: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest point (clipped barycentric projection) of each point on each of its candidate triangles
    tris (P, C, 3): (squared distance (P, C), barycentric weights (P, C, 3))."""
    p_rep = np.repeat(points, tris.shape[1], axis=0)
    flat = tris.reshape(-1, 3)
    # a plane projection first, then the clip keeps it on the triangle
    a, b, c = v[flat[:, 0]], v[flat[:, 1]], v[flat[:, 2]]
    n = np.cross(b - a, c - a)
    nn = np.maximum((n * n).sum(axis=1, keepdims=True), 1e-30)
    q = p_rep - ((p_rep - a) * n).sum(axis=1, keepdims=True) / nn * n
    w = barycentric(q, v, flat)
    on = np.einsum("pk,pkc->pc", w, v[flat])
    d2 = ((on - p_rep) ** 2).sum(axis=1)
    return d2.reshape(tris.shape[:2]), w.reshape(tris.shape)


def transfer_matrix(points: np.ndarray, registered: np.ndarray, triangles: np.ndarray,
                    normals: np.ndarray | None = None):
    """(P, N) CSR: each point's barycentric weights on the registered template, faded with distance; the
    distances; and the template triangle each point was carried from. `normals` (P, 3): the points' normals,
    for the wrong-sheet check (None: no check)."""
    d, tri, c = closest(points, registered, triangles)
    corners = triangles[tri]
    w = barycentric(c, registered, corners)
    if normals is not None:
        fn = face_normals(registered, triangles)[0]
        wrong = np.flatnonzero((fn[tri] * normals).sum(axis=1) < FACING_COS)
        if len(wrong):
            vn = vertex_normals(registered, triangles)
            tree = cKDTree(np.hstack([registered, NORMAL_WEIGHT_M * vn]))
            _, nearest = tree.query(np.hstack([points[wrong], NORMAL_WEIGHT_M * normals[wrong]]))
            # the triangles round each nearest vertex (padded with the first)
            order = np.argsort(triangles.reshape(-1), kind="stable")
            owner = order // 3
            counts = np.bincount(triangles.reshape(-1), minlength=len(registered))
            start = np.concatenate([[0], np.cumsum(counts)[:-1]])
            width = int(counts[nearest].max())
            k = np.minimum(np.arange(width)[None], counts[nearest][:, None] - 1)
            cand = owner[start[nearest][:, None] + k]  # (W, width)
            facing = (fn[cand] * normals[wrong][:, None]).sum(axis=2) >= FACING_COS
            d2, wc = _project(points[wrong], registered, triangles[cand])
            d2 = np.where(facing, d2, d2 + 1.0)  # a facing triangle wins over any that faces away
            best = np.argmin(d2, axis=1)
            rows = np.arange(len(wrong))
            tri[wrong] = cand[rows, best]
            corners[wrong] = triangles[tri[wrong]]
            w[wrong] = wc[rows, best]
            chosen = d2[rows, best]
            d[wrong] = np.sqrt(np.where(chosen >= 1.0, chosen - 1.0, chosen))
    fade = np.clip((FADE_FAR_M - d) / (FADE_FAR_M - FADE_NEAR_M), 0.0, 1.0)
    m = interpolation_matrix(corners, w * fade[:, None], len(registered))
    m.eliminate_zeros()
    return m, d, tri

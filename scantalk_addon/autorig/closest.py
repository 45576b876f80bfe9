"""Closest points on a triangle mesh and their barycentric weights (libigl's AABB tree, as mesh/proxy.py)."""

from __future__ import annotations

import numpy as np
import scipy.sparse


def closest(points: np.ndarray, vertices: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(distance, triangle index, closest point) of each point on the mesh."""
    import igl

    d2, tri, c = igl.point_mesh_squared_distance(np.ascontiguousarray(points, dtype=np.float64),
                                                 np.ascontiguousarray(vertices, dtype=np.float64),
                                                 np.ascontiguousarray(triangles, dtype=np.int64))
    return np.sqrt(np.maximum(d2, 0.0)), np.asarray(tri, dtype=np.int64), c


class SurfaceTree:
    """A mesh's AABB tree built once for many closest-point queries (the registration queries the mesh ~20
    times: building the tree is 2/3 of a one-off query's cost)."""

    def __init__(self, vertices: np.ndarray, triangles: np.ndarray) -> None:
        import igl

        self.vertices = np.ascontiguousarray(vertices, dtype=np.float64)
        self.triangles = np.ascontiguousarray(triangles, dtype=np.int64)
        self._tree = igl.AABB()
        self._tree.init(self.vertices, self.triangles)

    def closest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(distance, triangle index, closest point) of each point."""
        d2, tri, c = self._tree.squared_distance(self.vertices, self.triangles,
                                                 np.ascontiguousarray(points, dtype=np.float64))
        return np.sqrt(np.maximum(d2, 0.0)), np.asarray(tri, dtype=np.int64), c


def barycentric(c: np.ndarray, vertices: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """(N, 3) barycentric weights of points c on triangles tri (N, 3) (clipped to the triangle; a degenerate
    triangle gives its nearest corner)."""
    a, b, d = (vertices[tri[:, k]] for k in range(3))
    v0, v1, v2 = b - a, d - a, c - a
    d00, d01, d11 = (v0 * v0).sum(1), (v0 * v1).sum(1), (v1 * v1).sum(1)
    d20, d21 = (v2 * v0).sum(1), (v2 * v1).sum(1)
    den = d00 * d11 - d01 * d01
    ok = den > 1e-30 * np.maximum(d00 * d11, 1e-300)
    den = np.where(ok, den, 1.0)
    w1 = (d11 * d20 - d01 * d21) / den
    w2 = (d00 * d21 - d01 * d20) / den
    w = np.clip(np.stack([1.0 - w1 - w2, w1, w2], axis=1), 0.0, None)
    s = w.sum(axis=1)
    bad = ~ok | ~(s > 1e-12)
    if bad.any():
        corners = np.stack([a[bad], b[bad], d[bad]], axis=1)
        nearest = np.argmin(((corners - c[bad][:, None]) ** 2).sum(axis=2), axis=1)
        w[bad] = 0.0
        w[np.flatnonzero(bad), nearest] = 1.0
        s[bad] = 1.0
    return w / s[:, None]


def interpolation_matrix(tri_vertices: np.ndarray, weights: np.ndarray, n: int) -> scipy.sparse.csr_matrix:
    """(P, n) CSR: row p holds point p's barycentric weights on its triangle's corners `tri_vertices` (P, 3)."""
    p = len(tri_vertices)
    return scipy.sparse.csr_matrix((weights.reshape(-1), tri_vertices.reshape(-1), np.arange(0, 3 * p + 1, 3)),
                                   shape=(p, n))

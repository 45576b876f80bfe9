"""Scan-like heads built from the oracle's FLAME meshes, the same at every run (seeded numpy, no file written).

A scan of a head is not a clean template: it has holes where the scanner saw nothing (the back of the head),
noise, a thin strip a lash or a hair strand left, and specks and loose pieces around and inside it. The
network was trained on FLAME-like heads and the official code runs it on whatever the file holds, so these are
the meshes on which the engine's defaults must give the official output (issue 24). No FLAME-derived mesh is
committed (FLAME has its own licence): `scan_like` builds it from ../shared at test time, and
tests/engine/data/ holds only the official code's displacements on it.
"""

from __future__ import annotations

import numpy as np

#: name -> (oracle mesh, subdivide once, audio, seconds of it, style, seed)
CASES = {
    "flame_subdivided_scan": ("FLAME_sample.ply", True, "speech_b_16k.wav", 0.45, "vocaset", 24),
    "flame_decimated_scan": ("flame_decimated.ply", False, "speech_a_16k.wav", 0.5, "BIWI", 25),
}

NOISE_M = 0.0002  # 0.2 mm, every vertex of the head and eyeballs
HOLE_RADIUS_M = 0.018
#: points behind and around the back of the head (FLAME: Y up, +Z forward, metres); the nearest skin vertex
#: to each is a hole's centre
HOLE_TARGETS = ((0.0, 0.06, -0.2), (0.07, 0.0, -0.16), (-0.06, 0.1, -0.14))


def subdivide(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each triangle into four at its edges' midpoints; new vertices follow the old, in sorted-edge order."""
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    edges, inverse = np.unique(e, axis=0, return_inverse=True)
    mid = len(v) + inverse.reshape(3, -1).T  # (F, 3): the midpoints of edges 01, 12, 20
    a, b, c = f[:, 0], f[:, 1], f[:, 2]
    ab, bc, ca = mid[:, 0], mid[:, 1], mid[:, 2]
    faces = np.concatenate([np.stack(t, 1) for t in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))])
    return np.concatenate([v, 0.5 * (v[edges[:, 0]] + v[edges[:, 1]])]), faces


def _compact(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop vertices no face uses (the reference would feed them to the network; a scan has none)."""
    used = np.zeros(len(v), dtype=bool)
    used[f.ravel()] = True
    new = np.cumsum(used) - 1
    return v[used], new[f]


def _tetra(centre: np.ndarray, size: float) -> tuple[np.ndarray, np.ndarray]:
    v = centre + size * np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=float)
    return v, np.array([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]])


def _strip(start: np.ndarray, end: np.ndarray, n: int, width: float) -> tuple[np.ndarray, np.ndarray]:
    """An open ribbon of 2n vertices from start to end, `width` wide (upwards): a lash row or a hair strand."""
    t = np.linspace(0.0, 1.0, n)[:, None]
    line = start + t * (end - start)
    sag = np.sin(np.pi * t) * np.array([0.0, 0.002, 0.003])  # curved as a lash row is
    v = np.concatenate([line + sag, line + sag + [0.0, width, 0.0005]])
    f = np.array([[i, i + 1, n + i] for i in range(n - 1)] + [[i + 1, n + i + 1, n + i] for i in range(n - 1)])
    return v, f


def _grid(corner: np.ndarray, du: np.ndarray, dv: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """A flat n x n patch: a loose piece of a scan (a bit of shoulder or hair the scanner cut off)."""
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    v = corner + (i.reshape(-1, 1) * du + j.reshape(-1, 1) * dv) / (n - 1)
    k = (i[:-1, :-1] * n + j[:-1, :-1]).ravel()
    f = np.concatenate([np.stack([k, k + n, k + 1], 1), np.stack([k + 1, k + n, k + n + 1], 1)])
    return v, f


def scan_like(head_v: np.ndarray, head_f: np.ndarray, subdivided: bool, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The oracle FLAME (skin and two eyeballs) as a scan: subdivided or not, holes cut at the back, 0.2 mm of
    noise, a lash-like strip of 66 vertices, specks outside and one inside, and a loose piece by the neck."""
    rng = np.random.default_rng(seed)
    v, f = np.asarray(head_v, dtype=np.float64), np.asarray(head_f, dtype=np.int64)
    if subdivided:
        v, f = subdivide(v, f)
    for target in HOLE_TARGETS:
        centre = v[np.argmin(np.linalg.norm(v - target, axis=1))]
        near = np.linalg.norm(v - centre, axis=1) < HOLE_RADIUS_M
        f = f[~near[f].any(axis=1)]
    v, f = _compact(v, f)
    v = v + rng.normal(0.0, NOISE_M, v.shape)
    parts = [(v, f), _strip(np.array([0.018, 0.036, 0.085]), np.array([0.052, 0.033, 0.07]), 33, 0.0012)]
    # specks: tiny closed and open bits 3-8 mm off the face, and one inside the skull
    on_face = np.flatnonzero(v[:, 2] > 0.04)
    for k in rng.choice(on_face, size=5, replace=False):
        outward = v[k] - v.mean(axis=0)
        parts.append(_tetra(v[k] + outward / np.linalg.norm(outward) * rng.uniform(0.003, 0.008), 0.0006))
    k = rng.choice(on_face)
    tri = v[k] + [0.0, 0.0, 0.005] + rng.normal(0.0, 0.001, (3, 3))
    parts.append((tri, np.array([[0, 1, 2]])))
    parts.append(_tetra(np.array([0.0, 0.02, -0.04]), 0.001))  # inside: a hidden speck, far from teeth
    parts.append(_grid(np.array([0.08, -0.16, -0.04]), np.array([0.04, 0.0, 0.0]), np.array([0.0, 0.0, 0.04]), 6))
    offsets = np.cumsum([0] + [len(p[0]) for p in parts])
    return (np.concatenate([p[0] for p in parts]),
            np.concatenate([p[1] + o for p, o in zip(parts, offsets)]).astype(np.int64))

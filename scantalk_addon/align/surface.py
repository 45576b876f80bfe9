"""Geometry the head fit needs of a mesh, independent of any reference: vertex areas and normals,
nearest points, symmetry (mirror) planes, batched Kabsch, and `_Surface`, what every search of one mesh
shares (samples drawn by vertex index with a fixed seed, so a moved copy gets the same samples).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import AlignmentError

_REFINE_NORMAL_W = 0.002  # near the answer: only keep the far side of a thin lip or ear out
_TILT_DEG = 12.0  # tilt of the extra mirror planes tried around each found one

#: area-weighted RMS radius of a head in the training space (FLAME 0.116, BIWI mask 0.071, Multiface
#: with shoulders 0.142 m): only the coarse start, the face fit estimates the scale
_HEAD_RMS_M = 0.105


_HAND_ALIGN = (
    "align it by hand: in Blender choose the 'EMPTY' alignment and place the Empty on the head "
    "(its axes: Y up, +Z out of the face, 1 unit = 1 m), or on the command line use --align blender "
    "or a T.json file (see docs/alignment.md)"
)


_N_SYM = 800  # points for the symmetry plane


_N_FIT = 3000  # points for the hypothesis ICP


def _face_geometry(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(V,) lumped vertex areas and (V, 3) area-weighted vertex normals (unnormalised)."""
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    n = len(v)
    idx = f.reshape(-1)
    areas = np.bincount(idx, weights=np.repeat(area / 3.0, 3), minlength=n)
    normals = np.stack([np.bincount(idx, weights=np.repeat(cross[:, k], 3), minlength=n) for k in range(3)], axis=1)
    return areas, normals


def vertex_areas(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(V,) lumped area: a third of each adjacent triangle's area."""
    return _face_geometry(np.asarray(vertices, dtype=np.float64), np.asarray(triangles, dtype=np.int64))[0]


def _nearest(a: np.ndarray, b: np.ndarray, dtype: type = np.float64) -> tuple[np.ndarray, np.ndarray]:
    """For each row of a (M, D) the index into b (N, D) of its nearest point, and the distance.

    dtype float32 halves the time where only the index matters (the search of starting poses)."""
    a, b = a.astype(dtype, copy=False), b.astype(dtype, copy=False)
    bb = np.einsum("ij,ij->i", b, b)
    step = max(1, 2_000_000 // max(len(b), 1))  # rows per block: ~16 MB of distances at a time
    idx = np.empty(len(a), dtype=np.int64)
    dist = np.empty(len(a))
    for lo in range(0, len(a), step):
        blk = a[lo:lo + step]
        d2 = bb[None, :] - 2.0 * blk @ b.T
        i = np.argmin(d2, axis=1)
        idx[lo:lo + step] = i
        dist[lo:lo + step] = d2[np.arange(len(blk)), i] + np.einsum("ij,ij->i", blk, blk)
    return idx, np.sqrt(np.maximum(dist, 0.0))


def _octant_directions(n: int) -> np.ndarray:
    """Unit directions, one per +-pair, spread over the sphere and unchanged by flipping any axis's sign.

    Used in the mesh's principal-axes frame, whose axes have arbitrary signs: a set that does not care
    keeps the search equivariant (a moved mesh tries the same directions relative to itself)."""
    k = np.arange(n) + 0.5
    z = k / n
    phi = np.pi * (1 + 5**0.5) * k
    r = np.sqrt(1 - z**2)
    octant = np.abs(np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1))  # first octant
    signs = np.array([[1, 1, 1], [-1, 1, 1], [1, -1, 1], [1, 1, -1]], dtype=np.float64)  # one of each +- pair
    return (octant[None] * signs[:, None]).reshape(-1, 3)


def _trimmed_mean(d: np.ndarray, keep: float = 0.7, axis: int = -1) -> np.ndarray:
    k = max(1, int(d.shape[axis] * keep))
    return np.mean(np.sort(d, axis=axis)[..., :k], axis=axis)


def _symmetry_planes(x: np.ndarray, keep: int = 3) -> list[tuple[float, np.ndarray, float]]:
    """[(residual, normal, offset)], best first: planes n.x = offset that mirror the point set onto itself.

    Several are kept: a face-only mask is nearly as symmetric top/bottom as left/right, so the
    face fit decides among them."""
    cov = x.T @ x / len(x)
    _, axes = np.linalg.eigh(cov)
    candidates = np.concatenate([axes.T, _octant_directions(16) @ axes.T])
    probe = x[: min(len(x), 200)]
    scores = []
    for n in candidates:
        mirrored = probe - 2.0 * (probe @ n)[:, None] * n
        scores.append(_trimmed_mean(_nearest(mirrored, x, np.float32)[1]))
    best = []
    half = x[: len(x) // 2]
    for j in np.argsort(scores)[: keep + 1]:
        n, off = candidates[j].copy(), 0.0
        for _ in range(8):
            mirrored = half - 2.0 * (half @ n - off)[:, None] * n
            i, d = _nearest(mirrored, x, np.float32)
            inl = d <= np.quantile(d, 0.7)
            u = half[inl] - x[i[inl]]  # a point minus its mirror partner: along the normal
            u = u[np.linalg.norm(u, axis=1) > 1e-12]
            if len(u) < 10:
                break
            w, vecs = np.linalg.eigh(u.T @ u)
            n_new = vecs[:, -1] * np.sign(vecs[:, -1] @ n or 1.0)
            mid = 0.5 * (half[inl] + x[i[inl]])
            n, off = n_new, float(np.mean(mid @ n_new))
        mirrored = x - 2.0 * (x @ n - off)[:, None] * n
        best.append((float(_trimmed_mean(_nearest(mirrored, x, np.float32)[1])), n, off))
    best.sort(key=lambda b: b[0])
    distinct: list[tuple[float, np.ndarray, float]] = []
    for cand in best:
        if all(abs(cand[1] @ other[1]) < np.cos(np.radians(10)) for other in distinct):
            distinct.append(cand)
    return distinct[:keep]


def _tilts(x: np.ndarray, n: np.ndarray) -> list[np.ndarray]:
    """n tilted by _TILT_DEG towards +-e1 and +-e2: e1 the principal axis of the points x most in the
    plane (made perpendicular to n), e2 = n x e1. Both signs of each, so the set moves with the mesh."""
    if _TILT_DEG <= 0:
        return []
    _, axes = np.linalg.eigh(x.T @ x)
    a0 = axes[:, int(np.argmin(np.abs(axes.T @ n)))]
    e1 = a0 - (a0 @ n) * n
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    c, s = np.cos(np.radians(_TILT_DEG)), np.sin(np.radians(_TILT_DEG))
    return [c * n + s * e for e in (e1, -e1, e2, -e2)]


def _kabsch_batch(p: np.ndarray, q: np.ndarray, w: np.ndarray, with_scale: bool) -> tuple:
    """Weighted similarity (s, R, t) with s R p + t ~ q, for batches (H, K, 3); Umeyama's method."""
    ws = w.sum(axis=1, keepdims=True)
    pc = (w[..., None] * p).sum(1) / ws
    qc = (w[..., None] * q).sum(1) / ws
    pp, qq = p - pc[:, None], q - qc[:, None]
    h = np.einsum("hk,hki,hkj->hij", w, pp, qq) / ws[..., None]
    u, sv, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.swapaxes(vt, 1, 2) @ np.swapaxes(u, 1, 2)))
    dm = np.ones((len(p), 3))
    dm[:, 2] = d
    r = np.swapaxes(vt, 1, 2) @ (dm[:, :, None] * np.swapaxes(u, 1, 2))
    if with_scale:
        var = (w * (pp**2).sum(-1)).sum(1) / ws[:, 0]
        s = (sv * dm).sum(1) / var
    else:
        s = np.ones(len(p))
    t = qc - s[:, None] * np.einsum("hij,hj->hi", r, pc)
    return s, r, t


@dataclass(frozen=True)
class _Surface:
    """What every search of one mesh shares: vertices, outward unit normals, the vertices with surface
    (idx), its area, centre c and coarse scale s0, the symmetry planes and the sampled fit points
    (centred, times s0)."""

    v: np.ndarray
    normals: np.ndarray
    idx: np.ndarray
    area: float
    c: np.ndarray
    s0: float
    planes: list
    fit_pts: np.ndarray
    fit_nrm: np.ndarray

    @classmethod
    def of(cls, vertices: np.ndarray, triangles: np.ndarray, weights: np.ndarray | None) -> _Surface:
        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(triangles, dtype=np.int64)
        areas, normals = _face_geometry(v, f)
        if weights is not None:
            areas = areas * (np.asarray(weights, dtype=np.float64).reshape(-1) > 0)
        idx = np.flatnonzero(areas > 0)
        area = float(areas.sum())  # the surface (of the region) in the mesh's units: which dataset's kind it is
        if len(idx) < 50:
            raise AlignmentError(f"the mesh has too little surface ({len(idx)} vertices in faces) to fit a head; {_HAND_ALIGN}")
        rng = np.random.default_rng(20240601)
        if len(idx) > 200_000:  # sampling by index never looks at coordinates: equivariant
            idx = np.sort(rng.choice(idx, 200_000, replace=False))
        a = areas[idx]
        c = (a[:, None] * v[idx]).sum(0) / a.sum()
        rms = float(np.sqrt((a * ((v[idx] - c) ** 2).sum(1)).sum() / a.sum()))
        if not rms > 0:
            raise AlignmentError(f"the mesh has no extent to fit a head to; {_HAND_ALIGN}")
        s0 = _HEAD_RMS_M / rms
        unit_normals = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
        if (a * np.einsum("ij,ij->i", v[idx] - c, unit_normals[idx])).sum() < 0:  # wound inwards: flip to outward
            unit_normals = -unit_normals

        def sample(n: int) -> np.ndarray:
            return idx[rng.choice(len(idx), min(n, len(idx)), replace=False, p=a / a.sum())]  # random order: any prefix is a fair sample

        planes = _symmetry_planes((v[sample(_N_SYM)] - c) * s0)
        planes = [pl for pl in planes if pl[0] <= 1.5 * planes[0][0]]  # a clearly worse plane is no head's
        fit_idx = sample(_N_FIT)
        return cls(v, unit_normals, idx, area, c, s0, planes, (v[fit_idx] - c) * s0, unit_normals[fit_idx])


_N_MIRROR_QUERY = 1000  # points mirrored per step


_N_MIRROR_TARGET = 5000  # points they are paired with


def _mirror_plane(p: np.ndarray, pn: np.ndarray, iters: int = 10) -> tuple[np.ndarray, float]:
    """(n, d): the plane n.x = d that mirrors the surface (points p, unit normals pn; training space,
    metres) best onto itself, started from x = 0 (where the coarse fit put the face's plane).

    Point-to-plane ICP of the mirror image: each step pairs every mirrored point with the surface
    point nearest it (position and normal, the normal mirrored too), and moves the plane to bring the
    mirrored points onto the partners' tangent planes; pairs beyond 3 median distances are left out."""
    rng = np.random.default_rng(11)  # the points come in vertex order: a fixed draw keeps the fit equivariant
    pick = rng.choice(len(p), min(len(p), _N_MIRROR_TARGET), replace=False)
    target, tn = p[pick], pn[pick]
    query, qn = target[: _N_MIRROR_QUERY], tn[: _N_MIRROR_QUERY]
    aug = np.concatenate([target, _REFINE_NORMAL_W * tn], axis=1)
    n, d = np.array([1.0, 0.0, 0.0]), 0.0
    for _ in range(iters):
        h = query @ n - d
        mirrored = query - 2.0 * h[:, None] * n
        mn = qn - 2.0 * (qn @ n)[:, None] * n
        i, dist = _nearest(np.concatenate([mirrored, _REFINE_NORMAL_W * mn], axis=1), aug, np.float32)
        m = tn[i]
        keep = dist <= 3.0 * np.median(dist)
        res = ((mirrored - target[i]) * m).sum(1)
        # d(mirrored) = -2 [(query . dn - dd) n + h dn], dn = a e1 + b e2 (perpendicular to n)
        e1 = np.cross(n, [0.0, 1.0, 0.0] if abs(n[1]) < 0.9 else [0.0, 0.0, 1.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        mn_dot = m @ n
        cols = [-2.0 * ((query @ e) * mn_dot + h * (m @ e)) for e in (e1, e2)] + [2.0 * mn_dot]
        a = np.stack(cols, axis=1)[keep]
        step = np.linalg.lstsq(a, -res[keep], rcond=None)[0]
        n = n + step[0] * e1 + step[1] * e2
        n /= np.linalg.norm(n)
        d += step[2]
        if np.hypot(step[0], step[1]) < 1e-5 and abs(step[2]) < 1e-6:
            break
    return n, d


def _onto_mirror_plane(placed: np.ndarray, placed_normals: np.ndarray, r: np.ndarray,
                       t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The pose turned and shifted (least turn) so that the face's own mirror plane is exactly x = 0.

    The training heads' mirror planes lie within 0.1-1.2 degrees and 0.2 mm of x = 0 (measured), so
    this fixes yaw, roll and the sideways shift from the whole surface instead of the reference points."""
    n, d = _mirror_plane(placed, placed_normals)
    ex = np.array([1.0, 0.0, 0.0])
    axis = np.cross(n, ex)
    sin, cos = np.linalg.norm(axis), float(n @ ex)
    if sin < 1e-12:
        return r, t - d * ex
    k = axis / sin
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    turn = np.eye(3) + sin * kx + (1 - cos) * kx @ kx  # takes n to +x
    return turn @ r, turn @ t - d * ex

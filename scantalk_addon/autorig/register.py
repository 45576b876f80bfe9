"""Non-rigid registration of the template's skin onto the mesh (both in the network's space, metres).

Why this form (docs/auto-rig.md has the measurements): the head fit has already placed both heads in one
space, so what is left is a similarity (heads differ in size and the fit's datasets sit 1-2 cm apart) and a
smooth field of displacements (the identity). Both are found by ICP:
1. a similarity ICP of the template's face onto the mesh (trimmed, normals compatible);
2. a displacement field U on the template's vertices minimising
       Σ_forward ‖x_i + u_i − c_i‖² + Σ_margins (…) + α (‖L U‖² + MEMBRANE · Uᵀ K U)
   (c_i: closest point of template vertex i on the mesh; the margins: margins.py; L the template's graph
   Laplacian, K = D − A), α lowered from stiff to supple. Each step is one sparse symmetric solve. A backward
   term (mesh vertices onto the template, BACKWARD_WEIGHT) is there but off: measured, it made the keys worse.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from ..errors import CancelledError
from ..mesh.geometry import face_normals, vertex_normals
from .closest import SurfaceTree, barycentric, closest, interpolation_matrix
from .margins import MAX_DISTANCE_M as MARGIN_DISTANCE_M
from .margins import boundary_segments, closest_on_segments, corner_pairs, loops, template_margin_segments
from .template import EYE_SOCKET_LEFT, EYE_SOCKET_RIGHT, FACE, HEAD_AND_NECK, MOUTH_SOCKET, Template

#: (stiffness α, ICP steps at it), stiff to supple
SCHEDULE: tuple[tuple[float, int], ...] = ((100.0, 2), (30.0, 2), (10.0, 2), (3.0, 2), (1.0, 2), (0.3, 2))
SIMILARITY_STEPS = 6
#: a pair is used only while its points are this close (metres) and their normals agree this well (cosine)
MAX_DISTANCE_M = 0.012
MIN_NORMAL_COS = 0.5
#: weight of the membrane term beside the bi-Laplacian (relative)
MEMBRANE = 0.05
#: weight of a margin pair (the lid and lip margins, margins.py) against a skin pair's 1
MARGIN_WEIGHT = 4.0
#: weight of a margin corner pair (the eyes' canthi, the mouth's corners)
CORNER_WEIGHT = 20.0
#: weight of the backward pairs relative to the forward ones: 0 (off) since the ablation (docs/auto-rig.md):
#: at 1 they cost c2's left blink 21.3 % against 19.5 % without, c1's 15.1 against 12.7, c0's median 3.1 against 2.9
BACKWARD_WEIGHT = 0.0
#: the backward term uses at most this many mesh vertices (spread by index stride)
MAX_BACKWARD = 12_000


@dataclass(frozen=True)
class Registration:
    vertices: np.ndarray  # (N, 3) the registered template, network space
    similarity: tuple[float, np.ndarray, np.ndarray]  # scale, rotation, translation of step 1
    residual_mm: float  # median distance of the template's face vertices to the mesh after registration


def _umeyama(p: np.ndarray, q: np.ndarray, w: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """s, R, t minimising Σ w ‖s R p + t − q‖²."""
    w = w / w.sum()
    pc, qc = w @ p, w @ q
    pp, qq = p - pc, q - qc
    h = (pp * w[:, None]).T @ qq
    u, sv, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    dm = np.diag([1.0, 1.0, d])
    r = vt.T @ dm @ u.T
    var = float((w * (pp ** 2).sum(axis=1)).sum())
    s = float((sv * np.diag(dm)).sum() / max(var, 1e-30))
    return s, r, qc - s * r @ pc


def _membrane(f: np.ndarray, n: int) -> scipy.sparse.csr_matrix:
    """The graph Laplacian D − A (Σ over edges of ‖u_i − u_j‖²): keeps the parts no pair reaches (the mouth
    and eye sockets a skin-only mesh lacks) moving as their rim does, where the bi-Laplacian alone extrapolates
    the rim's gradient (the mouth bag flew 10 cm)."""
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    a = scipy.sparse.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    a = ((a + a.T) > 0).astype(np.float64)
    return (scipy.sparse.diags(np.asarray(a.sum(axis=1)).ravel()) - a).tocsr()


def _laplacian(f: np.ndarray, n: int) -> scipy.sparse.csr_matrix:
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    a = scipy.sparse.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    a = ((a + a.T) > 0).astype(np.float64)
    deg = np.asarray(a.sum(axis=1)).ravel()
    return (scipy.sparse.eye(n) - scipy.sparse.diags(1.0 / np.maximum(deg, 1.0)) @ a).tocsr()


def _solve(a: scipy.sparse.csr_matrix, rhs: np.ndarray) -> np.ndarray:
    """A x = rhs for the symmetric positive definite A: one sparse LU in a symmetric (minimum degree on A + Aᵀ)
    ordering, 0.5 s for the 14k-vertex template where SuperLU's default column ordering takes 1.3 s; conjugate
    gradients needed thousands of steps at the stiff start."""
    lu = scipy.sparse.linalg.splu(a.tocsc(), permc_spec="MMD_AT_PLUS_A", options=dict(SymmetricMode=True))
    return lu.solve(np.ascontiguousarray(rhs))


class _Target:
    """The mesh's surface the template is pulled onto."""

    def __init__(self, v: np.ndarray, f: np.ndarray, outer: np.ndarray | None = None) -> None:
        self.v, self.f = v, f
        self.face_normals = face_normals(v, f)[0]
        self.tree = SurfaceTree(v, f)
        used = np.unique(f)
        if outer is not None:  # the backward pairs come from the outer skin only (the template's outer skin)
            used = used[np.asarray(outer, dtype=bool)[used]]
        stride = max(1, int(np.ceil(len(used) / MAX_BACKWARD)))
        self.samples = used[::stride]
        self.sample_normals = vertex_normals(v, f)[self.samples]

    def pairs(self, x: np.ndarray, xn: np.ndarray, max_d: float) -> tuple[np.ndarray, np.ndarray]:
        """Closest points of x on the mesh and the pairs' weights (0 for rejected)."""
        d, tri, c = self.tree.closest(x)
        cos = (self.face_normals[tri] * xn).sum(axis=1)
        return c, ((d < max_d) & (cos > MIN_NORMAL_COS)).astype(np.float64)


def register(template: Template, v: np.ndarray, f: np.ndarray, boundary: np.ndarray | None = None,
             outer: np.ndarray | None = None,
             should_stop: Callable[[], bool] | None = None,
             progress: Callable[[float], None] | None = None) -> Registration:
    """The template's skin registered onto the mesh (v, f), both in the network's space. `boundary` (B, 2): the
    mesh's own boundary edges (where its skin ends: open eyes and mouth, a neck cut) for the margin pairs; None:
    the boundary of f (pass the real one where f is a cut-out of the skin, or its cut would pose as margins).
    `outer` (V,) bool: the mesh's outer skin, where the backward pairs start (its hidden patches, the lips' inner
    sides and the mouth bag, stay in the surface the template is pulled onto but pull nothing onto the
    template's outer skin); None: all of it."""
    def check() -> None:
        if should_stop is not None and should_stop():
            raise CancelledError("the rig was cancelled; no keys were made")

    target = _Target(np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64), outer)
    tv, tf = template.vertices.copy(), template.triangles
    n = len(tv)
    outer = np.isin(template.part, (FACE, HEAD_AND_NECK))
    face = template.part == FACE
    # triangles the backward pairs may land on: the outer skin (not the sockets a skin-only mesh lacks)
    tri_outer = ~np.isin(template.part[tf], (MOUTH_SOCKET, EYE_SOCKET_LEFT, EYE_SOCKET_RIGHT)).any(axis=1)
    otf = tf[tri_outer]

    # 1. similarity ICP of the face
    s_all, r_all, t_all = 1.0, np.eye(3), np.zeros(3)
    for step in range(SIMILARITY_STEPS):
        check()
        xn = vertex_normals(tv, tf)
        c, w = target.pairs(tv[face], xn[face], MAX_DISTANCE_M * (2.0 if step < 3 else 1.0))
        if w.sum() < 20:
            break
        d = np.linalg.norm(c - tv[face], axis=1)
        w = w * (d <= np.quantile(d[w > 0], 0.9))
        s, r, t = _umeyama(tv[face], c, w)
        tv = s * tv @ r.T + t
        s_all, r_all, t_all = s * s_all, r @ r_all, s * r @ t_all + t
    x0 = tv.copy()

    # 2. the displacement field
    t_seg = template_margin_segments(template)
    t_margin = np.unique(t_seg)
    m_seg = boundary_segments(target.f) if boundary is None else np.asarray(boundary, dtype=np.int64).reshape(-1, 2)
    m_margin = np.unique(m_seg)
    t_loops = loops(t_seg) if len(t_seg) else []
    m_loops = loops(m_seg) if len(m_seg) else []
    lap = _laplacian(tf, n)
    membrane = _membrane(tf, n)
    ltl = (lap.T @ lap + MEMBRANE * membrane).tocsr()
    u = np.zeros_like(x0)
    total = sum(k for _, k in SCHEDULE)
    done = 0
    for alpha, steps in SCHEDULE:
        for _ in range(steps):
            check()
            x = x0 + u
            xn = vertex_normals(x, tf)
            c_outer, wf_outer = target.pairs(x[outer], xn[outer], MAX_DISTANCE_M)
            c, wf = np.zeros_like(x), np.zeros(n)
            c[outer], wf[outer] = c_outer, wf_outer
            a = scipy.sparse.diags(wf) + alpha * ltl + 1e-8 * scipy.sparse.eye(n)
            rhs = wf[:, None] * (c - x0)
            if BACKWARD_WEIGHT > 0:  # backward: mesh samples onto the current template's outer skin
                p = target.v[target.samples]
                d, tri, cb = closest(p, x, otf)
                tri_n = face_normals(x, otf)[0][tri]
                keep = (d < MAX_DISTANCE_M) & ((tri_n * target.sample_normals).sum(axis=1) > MIN_NORMAL_COS)
                b = interpolation_matrix(otf[tri[keep]], barycentric(cb[keep], x, otf[tri[keep]]), n)
                bw = BACKWARD_WEIGHT * len(face) / max(1, keep.sum())  # the two terms weigh alike overall
                a = a + bw * (b.T @ b)
                rhs = rhs + bw * (b.T @ (p[keep] - b @ x0))
            if MARGIN_WEIGHT > 0 and len(m_seg) and len(t_seg):  # the margins, both ways
                d, si, t = closest_on_segments(x[t_margin], target.v, m_seg)
                ok = d < MARGIN_DISTANCE_M
                on = (1 - t[ok, None]) * target.v[m_seg[si[ok], 0]] + t[ok, None] * target.v[m_seg[si[ok], 1]]
                wm = np.zeros(n)
                wm[t_margin[ok]] = MARGIN_WEIGHT
                cm = np.zeros_like(x)
                cm[t_margin[ok]] = on
                d, si, t = closest_on_segments(target.v[m_margin], x, t_seg)
                ok = d < MARGIN_DISTANCE_M
                rows = np.repeat(np.arange(int(ok.sum())), 2)
                cols = t_seg[si[ok]].reshape(-1)
                vals = np.stack([1 - t[ok], t[ok]], axis=1).reshape(-1)
                bm = scipy.sparse.csr_matrix((vals, (rows, cols)), shape=(int(ok.sum()), n))
                ci, cp = corner_pairs(x, t_loops, target.v, m_loops)
                wm[ci] += CORNER_WEIGHT
                cm[ci] = (cm[ci] * (wm[ci] - CORNER_WEIGHT)[:, None] + CORNER_WEIGHT * cp) / wm[ci][:, None]
                a = a + scipy.sparse.diags(wm) + MARGIN_WEIGHT * (bm.T @ bm)
                rhs = rhs + wm[:, None] * (cm - x0) + MARGIN_WEIGHT * (bm.T @ (target.v[m_margin[ok]] - bm @ x0))
            u = _solve(a, rhs)
            done += 1
            if progress is not None:
                progress(done / total)
    x = x0 + u
    d, _, _ = target.tree.closest(x[face])
    return Registration(vertices=x, similarity=(s_all, r_all, t_all), residual_mm=float(np.median(d) * 1000.0))

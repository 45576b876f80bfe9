"""DiffusionNet operators of a triangle mesh (spec §4), reproducing the official reference.

The ScanTalk weights were trained on operators computed by DiffusionNet's preprocessing, so every
constant here is the reference's, quirks included: the Laplacian's denominator epsilon of 1e-10 is
*added* to ‖cross‖, the mass gets + 1e-8·mean, face normals are divided by ‖cross‖ + 1e-6, the
tangent X axis by ‖X‖ + 1e-6, and the per-vertex least-squares gradient uses a 1e-5 regulariser.

Everything is vectorised (no per-vertex Python loop) and memory is linear in V: only sparse
matrices and (V, K) / (E, ·) arrays are built, never a dense V×V one.

Shapes: V vertices, F faces, E directed edges, K eigenpairs.

Deliberate deviations from the reference, all on inputs where the reference itself misbehaves:
- Degenerate faces (a repeated index, coincident points, or three points collinear up to float32
  rounding: see `nondegenerate_faces`) are left out of the Laplacian, mass and normals. Their
  cotangent weights are 0/1e-10, |e|²/1e-10 or ~|e|/h: either nothing or a huge spurious
  coupling that wrecks the eigensolve; their area and normal are (nearly) zero anyway. Their
  edges are still gradient edges, as in the reference, whose edge list is the sparsity pattern
  of a Laplacian built from every face.
- A vertex whose normal sum is zero (unreferenced, only in degenerate faces, or cancelling
  normals) gets the normalised area-weighted normal, else +Z. The reference wiggles the mesh with
  a seeded RNG and finally draws a random normal; the gradient features are invariant to the
  tangent frame's rotation, so only determinism and finiteness matter here.
- Fewer than ``k`` eigenpairs exist on a mesh with V ≤ k: then all V are returned (K = V), from
  a dense solve. Small meshes (V ≤ _DENSE_MAX_V) always use the dense solver, which is exact and
  avoids ARPACK's limits for k close to V.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import glob
import os
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

from ..errors import MeshError, is_out_of_memory

#: Reference constants (spec §4). Changing any of them changes the network's output.
LAPLACIAN_DENOM_EPS = 1e-10
MASS_EPS = 1e-8
EIG_EPS = 1e-8
NORMAL_DIVIDE_EPS = 1e-6
GRAD_REG = 1e-5

#: Meshes with at most this many vertices are solved densely (O(V³): ~0.15 s at 600, about what
#: ARPACK takes there), which also covers k close to or above V.
_DENSE_MAX_V = 600
#: Seed of the fixed ARPACK start vector, for a deterministic solve. (Measured: no faster than
#: ARPACK's random start here, 388 operator applications on FLAME either way.)
_V0_SEED = 0
#: ARPACK's convergence tolerance. Its default (0, machine precision) costs ~25 % more Lanczos
#: restarts for nothing the float32 network can see: measured on FLAME, 1e-12 gives the same
#: eigenvalues to 5e-15 (relative) and the same eigenspaces to 2e-12 (0.63 s vs 0.83 s).
_EIG_TOL = 1e-12
#: How many times a failed eigensolve is retried with a larger diagonal shift (as the reference).
_EIG_RETRIES = 4
#: ARPACK's shift-invert point as a fraction of Weyl's estimate of λ_k (4πk / area). ARPACK
#: returns the k eigenvalues nearest the shift; with the shift inside the wanted band instead of
#: at 0 the band's top converges sooner (one implicit restart fewer: 258 operator applications
#: instead of 323 on FLAME, decimated FLAME, BIWI, thanos and FLAME subdivided; 20-35 % less
#: time). λ_k / Weyl is 0.84-0.94 on those heads, so 0.35 keeps the shift under λ_k / 2, which
#: is what makes the k nearest the shift the k smallest (checked after each solve).
_SHIFT_OF_WEYL = 0.35


@dataclass(frozen=True)
class Operators:
    """What DiffusionNet needs of a mesh; shared by every frame of an animation."""

    mass: np.ndarray  # (V,) float64, barycentric areas + 1e-8·mean
    evals: np.ndarray  # (K,) float64, ascending, >= 0
    evecs: np.ndarray  # (V, K) float64, M-orthonormal
    grad_x: scipy.sparse.csr_matrix  # (V, V) float64
    grad_y: scipy.sparse.csr_matrix  # (V, V) float64


# ----------------------------------------------------------------------------------------------
# input handling


def _prepare(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions rounded to float32 then widened to float64 (as the reference); faces int64.

    The rounding matters: the reference is fed float32 positions, and the cache key is
    computed from them too, so float64 inputs that round alike give the same operators.
    """
    v = np.asarray(vertices)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise MeshError(f"vertices must have shape (V, 3), got {v.shape}; pass xyz positions")
    if f.ndim != 2 or f.shape[1] != 3:
        raise MeshError(f"faces must have shape (F, 3), got {f.shape}; triangulate the mesh first")
    if v.shape[0] == 0:
        raise MeshError("the mesh has no vertices; select a mesh object with geometry")
    if f.shape[0] == 0:
        raise MeshError("the mesh has no faces; ScanTalk needs a triangle mesh, not a point cloud")
    if f.dtype.kind not in "iu":
        if not np.all(np.isfinite(f)) or np.any(f != np.round(f)):
            raise MeshError("face indices must be integers")
    f = f.astype(np.int64, copy=False)
    if f.min() < 0 or f.max() >= v.shape[0]:
        raise MeshError(
            f"face indices must lie in [0, {v.shape[0] - 1}], got [{f.min()}, {f.max()}]; "
            "the faces do not belong to these vertices"
        )
    v = np.ascontiguousarray(v.astype(np.float32).astype(np.float64))
    if not np.all(np.isfinite(v)):
        raise MeshError("the mesh has NaN or infinite vertex positions (after rounding to float32)")
    return v, np.ascontiguousarray(f)


def face_cross(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(F, 3) cross(p1 − p0, p2 − p0): twice the area times the unit normal."""
    p0 = v[f[:, 0]]
    return np.cross(v[f[:, 1]] - p0, v[f[:, 2]] - p0)


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """((F, 3) unit normals (zero for a face of no area), (F,) twice each face's area)."""
    cr = face_cross(vertices, faces)
    doubled = np.linalg.norm(cr, axis=1)
    return cr / np.maximum(doubled, 1e-30)[:, None], doubled


# ----------------------------------------------------------------------------------------------
# Laplacian and mass


def cotan_laplacian(vertices: np.ndarray, faces: np.ndarray) -> scipy.sparse.csr_matrix:
    """(V, V) weak cotangent Laplacian, PSD, with the reference's *added* 1e-10 denominator.

    For each corner k of a face with opposite edge (i, j):
    w = ½ · dot(p_i − p_k, p_j − p_k) / (‖cross(p_i − p_k, p_j − p_k)‖ + 1e-10),
    added to L_ii, L_jj and subtracted from L_ij, L_ji. Positions are used as given (float64);
    `compute_operators` rounds them to float32 first and drops zero-area faces.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    n = v.shape[0]
    rows, cols, vals = [], [], []
    for c in range(3):
        k, i, j = f[:, c], f[:, (c + 1) % 3], f[:, (c + 2) % 3]
        a = v[i] - v[k]
        b = v[j] - v[k]
        w = 0.5 * np.einsum("ij,ij->i", a, b) / (
            np.linalg.norm(np.cross(a, b), axis=1) + LAPLACIAN_DENOM_EPS
        )
        rows += [i, j, i, j]
        cols += [i, j, j, i]
        vals += [w, w, -w, -w]
    lap = scipy.sparse.coo_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)
    ).tocsr()  # sums duplicates
    lap.sum_duplicates()
    return lap


def vertex_mass(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V,) lumped mass: a third of each incident face's area, then + 1e-8·mean.

    The 1e-8·mean keeps M positive definite for unreferenced vertices (the reference's constant).
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    area = 0.5 * np.linalg.norm(face_cross(v, f), axis=1)
    mass = np.bincount(f.ravel(), weights=np.repeat(area / 3.0, 3), minlength=v.shape[0])
    return mass + MASS_EPS * np.mean(mass)


# ----------------------------------------------------------------------------------------------
# eigenbasis


@functools.lru_cache(maxsize=1)
def _scipy_openblas() -> ctypes.CDLL | None:
    """SciPy's bundled OpenBLAS (the one ARPACK calls), or None where there is none (e.g. macOS
    Accelerate builds) or it cannot be opened. Opening an already-loaded library returns it."""
    libs_dir = os.path.dirname(os.path.abspath(scipy.__file__)) + ".libs"
    for path in sorted(glob.glob(os.path.join(libs_dir, "libscipy_openblas*"))):
        try:
            lib = ctypes.CDLL(path)
            get, set_ = lib.scipy_openblas_get_num_threads, lib.scipy_openblas_set_num_threads
        except (OSError, AttributeError):
            continue
        get.restype, get.argtypes = ctypes.c_int, []
        set_.restype, set_.argtypes = None, [ctypes.c_int]
        return lib
    return None


@contextlib.contextmanager
def _single_threaded_blas() -> Iterator[None]:
    """Run ARPACK with one BLAS thread.

    ARPACK's work is small level-2 BLAS calls (dgemv on V×ncv). Multi-threaded OpenBLAS gains at
    most ~1.5× on an idle machine, but when the cores are busy (Blender, other jobs) its
    spin-waiting threads made FLAME's eigensolve 5-10× slower (measured: 0.8 s → 7 s on 2 cores).
    A no-op where SciPy's OpenBLAS cannot be found.
    """
    lib = _scipy_openblas()
    if lib is None:
        yield
        return
    old = lib.scipy_openblas_get_num_threads()
    lib.scipy_openblas_set_num_threads(1)
    try:
        yield
    finally:
        lib.scipy_openblas_set_num_threads(max(1, old))


def _v0(n: int) -> np.ndarray:
    """Fixed ARPACK start vector: a deterministic solve (ARPACK's default start is random)."""
    return np.random.default_rng(_V0_SEED).uniform(-1.0, 1.0, n)


def _eig_once(a: scipy.sparse.csc_matrix, mass: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """One solve. ARPACK keeps SciPy's default basis (ncv = 2k + 1): a smaller one (1.5k) was
    ~25 % faster on FLAME but 3× slower, or did not converge at all, on meshes with repeated
    components (two identical spheres: every eigenvalue doubled), like a pair of eyeballs.

    Shift-invert at σ = 0.35 · 4πk/area (see _SHIFT_OF_WEYL) gives the k eigenvalues nearest σ;
    they are the k smallest when the largest of them is ≥ 2σ (then every eigenvalue left out,
    all being ≥ 0, lies farther from σ than σ itself). Otherwise (a mesh far from Weyl's law)
    the solve is redone at the reference's σ = 1e-8, where nearest means smallest.
    """
    n = a.shape[0]
    if n <= _DENSE_MAX_V or k >= n - 1:
        w, phi = scipy.linalg.eigh(a.toarray(), np.diag(mass), subset_by_index=[0, min(k, n) - 1])
        return w, phi
    m = scipy.sparse.diags(mass)
    sigma = _SHIFT_OF_WEYL * 4.0 * np.pi * k / float(np.sum(mass))
    with _single_threaded_blas():
        if np.isfinite(sigma) and sigma > EIG_EPS:
            try:
                w, phi = scipy.sparse.linalg.eigsh(a, k=k, M=m, sigma=sigma, v0=_v0(n), tol=_EIG_TOL)
            except (RuntimeError, ValueError, scipy.sparse.linalg.ArpackError) as exc:
                if is_out_of_memory(exc):  # SuperLU words a failed malloc as a RuntimeError: no retry
                    raise
                # e.g. A − σM singular to working precision: the reference's own solve decides
            else:
                if np.all(np.isfinite(w)) and w.max() >= 2.0 * sigma:
                    return w, phi
        return scipy.sparse.linalg.eigsh(a, k=k, M=m, sigma=EIG_EPS, v0=_v0(n), tol=_EIG_TOL)


def laplacian_eigenbasis(
    lap: scipy.sparse.spmatrix, mass: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """The k smallest pairs of (L + 1e-8·I) φ = λ M φ: (K,) λ ascending ≥ 0, (V, K) φ M-orthonormal.

    Shift-invert ARPACK (σ inside the wanted band, else the reference's 1e-8: `_eig_once`);
    on failure the diagonal shift grows by 1e-8·10^n
    (n = 1..4, cumulative, as the reference) before giving up with a MeshError.
    """
    n = lap.shape[0]
    k = int(min(k, n))
    if k <= 0:
        return np.zeros(0), np.zeros((n, 0))
    eye = scipy.sparse.identity(n, format="csc")
    a = (lap + EIG_EPS * eye).tocsc()
    last_error: Exception | None = None
    for attempt in range(_EIG_RETRIES + 1):
        if attempt:
            a = (a + (EIG_EPS * 10**attempt) * eye).tocsc()
        try:
            evals, evecs = _eig_once(a, mass, k)
        except (RuntimeError, ValueError, np.linalg.LinAlgError,
                scipy.sparse.linalg.ArpackError) as exc:  # ArpackNoConvergence is an ArpackError
            if is_out_of_memory(exc):  # not a degenerate mesh: a larger shift would fail the same way
                raise
            last_error = exc
            continue
        if np.all(np.isfinite(evals)) and np.all(np.isfinite(evecs)):
            order = np.argsort(evals, kind="stable")
            return np.clip(evals[order], 0.0, None), np.ascontiguousarray(evecs[:, order])
        last_error = FloatingPointError("non-finite eigenpairs")
    raise MeshError(
        f"could not compute the mesh's Laplacian eigenbasis (k={k}, V={n}): {last_error}; "
        "the mesh is probably badly degenerate: remove duplicate or zero-area faces and "
        "merge coincident vertices"
    )


# ----------------------------------------------------------------------------------------------
# normals, tangent frames, gradient


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) unit vertex normals: normalised sum of the faces' cross / (‖cross‖ + 1e-6).

    The 1e-6 divide epsilon is the reference's quirk (it de-weights faces whose ‖cross‖ is not
    ≫ 1e-6, i.e. small triangles on metre-scale meshes). Zero sums fall back to the area-weighted
    normal, then +Z, so the result is always finite and unit length.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    n_v = v.shape[0]
    cr = face_cross(v, f)
    fn = cr / (np.linalg.norm(cr, axis=1, keepdims=True) + NORMAL_DIVIDE_EPS)
    idx = f.ravel()

    def scatter(face_vals: np.ndarray) -> np.ndarray:
        rep = np.repeat(face_vals, 3, axis=0)
        return np.stack(
            [np.bincount(idx, weights=rep[:, c], minlength=n_v) for c in range(3)], axis=1
        )

    normals = scatter(fn)
    length = np.linalg.norm(normals, axis=1)
    bad = ~(np.isfinite(length) & (length > 0))
    if np.any(bad):
        area_n = scatter(cr)[bad]
        area_len = np.linalg.norm(area_n, axis=1)
        ok = np.isfinite(area_len) & (area_len > 0)
        fallback = np.tile([0.0, 0.0, 1.0], (int(bad.sum()), 1))
        fallback[ok] = area_n[ok]
        normals[bad] = fallback
        length[bad] = np.where(ok, area_len, 1.0)
    return normals / length[:, None]


def tangent_frames(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) X and Y axes of each vertex's tangent plane, as the reference builds them.

    X = e_x unless |n·e_x| ≥ 0.9 (then e_y), projected on the tangent plane and divided by
    ‖X‖ + 1e-6 (the reference's quirk); Y = n × X.
    """
    n = np.asarray(normals, dtype=np.float64)
    use_x = np.abs(n[:, 0]) < 0.9
    cand = np.zeros_like(n)
    cand[use_x, 0] = 1.0
    cand[~use_x, 1] = 1.0
    x = cand - n * np.einsum("ij,ij->i", cand, n)[:, None]
    x = x / (np.linalg.norm(x, axis=1, keepdims=True) + NORMAL_DIVIDE_EPS)
    y = np.cross(n, x)
    return x, y


def mesh_edges(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """(E,) tails and tips of the directed mesh edges: every unordered pair of distinct vertices
    sharing a face, both directions, sorted by (tail, tip).

    This is the off-diagonal sparsity pattern of the Laplacian (an edge whose cotangent weight
    happens to be 0 is still an edge), which is what the reference's gradient uses.
    """
    f = np.asarray(faces, dtype=np.int64)
    a = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    b = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    keep = a != b
    a, b = a[keep], b[keep]
    n = np.int64(n_vertices)
    key = np.unique(np.concatenate([a * n + b, b * n + a]))
    return key // n, key % n


def gradient_matrices(
    vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray | None = None
) -> tuple[scipy.sparse.csr_matrix, scipy.sparse.csr_matrix]:
    """(V, V) grad_x, grad_y: per-vertex regularised least-squares gradient in the tangent frame.

    With E_i the (n_i, 2) tangent coordinates of vertex i's outgoing edges,
    g_i = (E_iᵀE_i + 1e-5·I)⁻¹ E_iᵀ (f_N − f_i). The 2×2 systems are accumulated with bincount
    and inverted in closed form for all vertices at once. A vertex without edges gets a zero row.
    """
    v = np.asarray(vertices, dtype=np.float64)
    n_v = v.shape[0]
    if normals is None:
        normals = vertex_normals(v, faces)
    bx, by = tangent_frames(normals)
    tail, tip = mesh_edges(faces, n_v)
    d = v[tip] - v[tail]
    ex = np.einsum("ij,ij->i", d, bx[tail])
    ey = np.einsum("ij,ij->i", d, by[tail])
    sxx = np.bincount(tail, weights=ex * ex, minlength=n_v) + GRAD_REG
    sxy = np.bincount(tail, weights=ex * ey, minlength=n_v)
    syy = np.bincount(tail, weights=ey * ey, minlength=n_v) + GRAD_REG
    det = sxx * syy - sxy * sxy  # ≥ GRAD_REG² > 0: the regulariser keeps it invertible
    ixx, ixy, iyy = syy / det, -sxy / det, sxx / det
    gx = ixx[tail] * ex + ixy[tail] * ey
    gy = ixy[tail] * ex + iyy[tail] * ey
    diag = np.arange(n_v)
    rows = np.concatenate([tail, diag])
    cols = np.concatenate([tip, diag])

    def build(coef: np.ndarray) -> scipy.sparse.csr_matrix:
        self_coef = -np.bincount(tail, weights=coef, minlength=n_v)
        m = scipy.sparse.csr_matrix(
            (np.concatenate([coef, self_coef]), (rows, cols)), shape=(n_v, n_v)
        )
        m.sum_duplicates()
        m.sort_indices()
        return m

    return build(gx), build(gy)


# ----------------------------------------------------------------------------------------------
# the whole thing


#: A face is degenerate when its height is below this many float32 ulps of its coordinates.
_DEGENERATE_ULPS = 4.0


def nondegenerate_faces(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F',) indices of the faces that are not degenerate.

    Degenerate = zero area, or collinear up to the float32 rounding of the positions: height
    (‖cross‖ / longest edge) ≤ 4 float32 ulps of the face's largest coordinate. Rounding
    moves a point by ≤ ½ ulp per coordinate, so three collinear points rounded to float32 land
    below that; real triangles (even slivers of a million-vertex head) are orders of magnitude
    taller. The reference keeps such faces and gets cotangents of ~|e|/h (≫ 1e4) from them.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    p = v[f]  # (F, 3, 3)
    cross_norm = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    longest = np.linalg.norm(p - np.roll(p, 1, axis=1), axis=2).max(axis=1)
    scale = np.abs(p).max(axis=(1, 2))
    tiny = _DEGENERATE_ULPS * float(np.finfo(np.float32).eps) * scale
    ok = (cross_norm > 0) & (cross_norm > tiny * longest)
    return np.flatnonzero(ok)


def compute_operators(vertices: np.ndarray, faces: np.ndarray, k: int = 128) -> Operators:
    """DiffusionNet operators of a triangle mesh, matching the official preprocessing (spec §4).

    vertices (V, 3) any float dtype (rounded to float32 first, as the reference is fed),
    faces (F, 3) integer triangles. Returns K = min(k, V) eigenpairs. Raises MeshError for
    unusable input (no faces, bad indices, non-finite positions, no face with nonzero area).
    """
    if int(k) < 0:
        raise ValueError(f"k must be >= 0, got {k}")
    v, f = _prepare(vertices, faces)
    good = f[nondegenerate_faces(v, f)]
    if good.shape[0] == 0:
        raise MeshError(
            "every face of the mesh has zero area; ScanTalk needs a surface, check the mesh"
        )
    lap = cotan_laplacian(v, good)
    mass = vertex_mass(v, good)
    evals, evecs = laplacian_eigenbasis(lap, mass, int(k))
    grad_x, grad_y = gradient_matrices(v, f, vertex_normals(v, good))
    return Operators(mass=mass, evals=evals, evecs=evecs, grad_x=grad_x, grad_y=grad_y)

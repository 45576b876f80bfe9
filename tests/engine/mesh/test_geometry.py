"""DiffusionNet operators (spec §4): the reference's constants and the properties the network relies on."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.sparse
import scipy.sparse.linalg
import trimesh

from scantalk_addon.mesh import geometry
from scantalk_addon.errors import MeshError
from scantalk_addon.mesh.geometry import Operators, compute_operators


def _load(path: Path) -> tuple[np.ndarray, np.ndarray]:
    mesh = trimesh.load(path, process=False)  # process=False keeps the file's vertex order
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


@pytest.fixture(scope="module")
def flame(oracle_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    return _load(oracle_dir / "FLAME_sample.ply")


@pytest.fixture(scope="module")
def flame_ops(flame) -> Operators:
    return compute_operators(*flame, k=128)


@pytest.fixture(scope="module")
def decimated(oracle_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    return _load(oracle_dir / "flame_decimated.ply")


def _sphere(subdivisions: int = 3, offset: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    return np.asarray(s.vertices) + [offset, 0.0, 0.0], np.asarray(s.faces, dtype=np.int64)


def _bumpy_sphere() -> tuple[np.ndarray, np.ndarray]:
    """An icosphere with jittered vertices, so that it has obtuse and sliver-ish triangles."""
    v, f = _sphere(3)
    rng = np.random.default_rng(7)
    return v * rng.uniform(0.8, 1.2, (len(v), 1)), f


def _reference_cotan(p_k: np.ndarray, p_i: np.ndarray, p_j: np.ndarray) -> float:
    a, b = p_i - p_k, p_j - p_k
    return 0.5 * float(np.dot(a, b)) / (float(np.linalg.norm(np.cross(a, b))) + 1e-10)


# ----------------------------------------------------------------------------------------------
# Laplacian


def test_cotan_weight_adds_1e10_to_the_denominator_on_a_right_isosceles_triangle():
    # Legs of 1e-5 m: ‖cross‖ = 1e-10, so the added epsilon halves the weight (0.25, not 0.5);
    # exact cotangents (igl.cotmatrix) or a clamp would give 0.5.
    s = 1e-5
    v = np.array([[0.0, 0.0, 0.0], [s, 0.0, 0.0], [0.0, s, 0.0]])
    f = np.array([[0, 1, 2]])
    lap = geometry.cotan_laplacian(v, f).toarray()
    w_01 = _reference_cotan(v[2], v[0], v[1])  # corner 2 is opposite edge (0, 1)
    assert w_01 == pytest.approx(0.5 * s * s / (s * s + 1e-10), rel=1e-15)
    assert w_01 == pytest.approx(0.25, rel=1e-9)
    assert lap[0, 1] == pytest.approx(-w_01, rel=1e-14)
    assert lap[1, 2] == pytest.approx(0.0, abs=1e-20)  # the right angle at 0 is opposite (1, 2)
    assert lap[0, 0] == pytest.approx(2 * w_01, rel=1e-14)


def test_cotan_weight_on_a_unit_right_isosceles_triangle_is_half_up_to_the_epsilon():
    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    lap = geometry.cotan_laplacian(v, np.array([[0, 1, 2]])).toarray()
    assert lap[0, 1] == pytest.approx(-0.5 / (1.0 + 1e-10), rel=1e-15)
    assert lap[0, 2] == pytest.approx(-0.5 / (1.0 + 1e-10), rel=1e-15)


def test_laplacian_matches_a_per_corner_loop_of_the_reference_formula(decimated):
    v, f = decimated
    v = v.astype(np.float32).astype(np.float64)
    expected = np.zeros((len(v), len(v)))
    for tri in f[:400]:
        for c in range(3):
            k, i, j = tri[c], tri[(c + 1) % 3], tri[(c + 2) % 3]
            w = _reference_cotan(v[k], v[i], v[j])
            expected[i, i] += w
            expected[j, j] += w
            expected[i, j] -= w
            expected[j, i] -= w
    got = geometry.cotan_laplacian(v, f[:400]).toarray()
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12 * np.abs(expected).max())


def test_laplacian_is_symmetric_psd_and_annihilates_constants():
    v, f = _bumpy_sphere()
    lap = geometry.cotan_laplacian(v, f)
    assert abs(lap - lap.T).max() == 0.0
    scale = abs(lap).max()
    assert np.abs(lap @ np.ones(len(v))).max() < 1e-12 * scale
    eig = np.linalg.eigvalsh(lap.toarray())
    assert eig.min() > -1e-10 * scale
    assert np.sum(eig < 1e-9 * scale) == 1  # connected: exactly one null vector


# ----------------------------------------------------------------------------------------------
# mass


def test_mass_sums_to_surface_area_plus_the_1e8_mean(flame):
    v, f = flame
    v32 = v.astype(np.float32).astype(np.float64)
    mass = geometry.vertex_mass(v32, f)
    area = trimesh.Trimesh(v32, f, process=False).area
    assert mass.sum() == pytest.approx(area * (1 + 1e-8), rel=1e-12)
    assert mass.sum() != pytest.approx(area, rel=1e-10)  # the 1e-8·mean is really there


def test_mass_is_a_third_of_each_incident_face_area():
    v = np.array([[0.0, 0, 0], [2, 0, 0], [0, 2, 0], [2, 2, 0]])
    f = np.array([[0, 1, 2], [1, 3, 2]])  # two faces of area 2
    raw = np.array([2 / 3, 4 / 3, 4 / 3, 2 / 3])
    np.testing.assert_allclose(geometry.vertex_mass(v, f), raw + 1e-8 * raw.mean(), rtol=1e-15)


# ----------------------------------------------------------------------------------------------
# eigenbasis


def test_sphere_eigenvalues_ascend_from_zero_with_a_threefold_l1_cluster():
    v, f = _sphere(4)  # 2,562 vertices: the ARPACK path
    assert len(v) > geometry._DENSE_MAX_V
    ops = compute_operators(v, f, k=16)
    ev = ops.evals
    assert ev.shape == (16,)
    assert np.all(np.diff(ev) >= 0) and np.all(ev >= 0)
    # L·1 = 0, so the constant's eigenvalue is the +1e-8·I shift over the mean mass: ≈ 1e-8·V/area
    assert ev[0] == pytest.approx(1e-8 * len(v) / ops.mass.sum(), rel=1e-2)
    # unit sphere: l(l+1) = 2 (x3), 6 (x5), 12 (x7); a fine icosphere is within a few percent
    np.testing.assert_allclose(ev[1:4], 2.0, rtol=0.02)
    assert (ev[3] - ev[1]) / ev[1] < 1e-3
    assert ev[4] / ev[3] > 2.5
    np.testing.assert_allclose(ev[4:9], 6.0, rtol=0.03)


def test_evecs_are_mass_orthonormal_and_solve_the_generalised_problem(flame, flame_ops):
    v, f = flame
    ops = flame_ops
    assert ops.evecs.shape == (len(v), 128) and ops.evals.shape == (128,)
    assert ops.evecs.dtype == np.float64 and ops.mass.dtype == np.float64
    gram = ops.evecs.T @ (ops.mass[:, None] * ops.evecs)
    np.testing.assert_allclose(gram, np.eye(128), atol=1e-8)
    lap = geometry.cotan_laplacian(v.astype(np.float32).astype(np.float64), f)
    shifted = lap + 1e-8 * scipy.sparse.identity(len(v))
    resid = shifted @ ops.evecs - ops.mass[:, None] * ops.evecs * ops.evals
    assert np.abs(resid).max() < 1e-8 * max(1.0, ops.evals.max()) * ops.mass.max()


def test_flame_has_three_near_zero_eigenvalues_one_per_component(flame_ops):
    ev = flame_ops.evals
    assert np.all(np.diff(ev) >= 0)
    assert ev[2] < 1e-2 and ev[3] > 10.0  # head + two eyeballs; the +1e-8·I lifts them off 0


def test_two_spheres_give_two_near_zero_eigenvalues():
    v1, f1 = _sphere(4)
    v2, f2 = _sphere(4, offset=3.0)
    ops = compute_operators(np.vstack([v1, v2]), np.vstack([f1, f2 + len(v1)]), k=10)
    assert ops.evals[0] < 1e-5 and ops.evals[1] < 1e-5
    assert ops.evals[2] > 1.0
    # each null vector is constant on each sphere (a combination of the two indicators)
    for j in range(2):
        phi = ops.evecs[:, j]
        assert np.ptp(phi[: len(v1)]) < 1e-6 and np.ptp(phi[len(v1):]) < 1e-6


def test_dense_and_arpack_eigen_paths_agree(monkeypatch):
    v, f = _bumpy_sphere()
    assert len(v) > geometry._DENSE_MAX_V
    arpack = compute_operators(v, f, k=24)
    monkeypatch.setattr(geometry, "_DENSE_MAX_V", 10**6)
    dense = compute_operators(v, f, k=24)
    # the dense solver's error is absolute (~eps·λ_max), shift-invert ARPACK's relative
    np.testing.assert_allclose(dense.evals, arpack.evals, rtol=1e-9, atol=1e-10 * arpack.evals.max())
    # compare spectral projections (eigenvector signs and rotations in a cluster are free)
    x = np.random.default_rng(1).standard_normal(len(v))
    proj = [o.evecs @ (o.evecs.T @ (o.mass * x)) for o in (arpack, dense)]
    np.testing.assert_allclose(proj[0], proj[1], atol=1e-8 * np.abs(proj[1]).max())


def test_eigensolve_is_deterministic(decimated):
    a = compute_operators(*decimated, k=32)
    b = compute_operators(*decimated, k=32)
    assert np.array_equal(a.evals, b.evals) and np.array_equal(a.evecs, b.evecs)


def test_eigensolve_retries_with_a_larger_shift_then_raises_mesh_error(monkeypatch):
    v, f = _sphere(2)
    shifts = []
    real = geometry._eig_once

    def flaky(a, mass, k):
        shifts.append(a.diagonal().copy())
        if len(shifts) < 3:
            raise RuntimeError("Factor is exactly singular")
        return real(a, mass, k)

    monkeypatch.setattr(geometry, "_eig_once", flaky)
    ops = compute_operators(v, f, k=8)
    assert len(shifts) == 3 and np.all(np.isfinite(ops.evals))
    np.testing.assert_allclose(shifts[1] - shifts[0], 1e-7, rtol=1e-6)  # + 1e-8·10^1
    np.testing.assert_allclose(shifts[2] - shifts[1], 1e-6, rtol=1e-6)  # + 1e-8·10^2

    def broken(a, mass, k):
        raise RuntimeError("Factor is exactly singular")

    monkeypatch.setattr(geometry, "_eig_once", broken)
    with pytest.raises(MeshError, match="eigenbasis"):
        compute_operators(v, f, k=8)


def test_mesh_smaller_than_k_returns_all_eigenpairs():
    v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.2]])
    f = np.array([[0, 1, 2], [1, 3, 2]])
    ops = compute_operators(v, f, k=128)
    assert ops.evals.shape == (4,) and ops.evecs.shape == (4, 4)
    assert ops.evals[0] < 1e-6
    np.testing.assert_allclose(ops.evecs.T @ (ops.mass[:, None] * ops.evecs), np.eye(4), atol=1e-9)


# ----------------------------------------------------------------------------------------------
# normals, frames, gradient


def test_vertex_normal_uses_the_reference_1e6_divide_epsilon():
    # Vertex 0 is shared by a big face (‖cross‖ = 1, normal +Z) and a tiny one (‖cross‖ = 1e-6,
    # normal -Y): the tiny one counts half (1e-6 / (1e-6 + 1e-6)), the big one 1/(1 + 1e-6).
    t = 1e-3
    v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [t, 0, 0], [0, 0, t]])
    f = np.array([[0, 1, 2], [0, 3, 4]])
    n = geometry.vertex_normals(v, f)
    expected = np.array([0.0, -0.5, 1.0 / (1.0 + 1e-6)])
    np.testing.assert_allclose(n[0], expected / np.linalg.norm(expected), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(n[4], [0.0, -1.0, 0.0], atol=1e-15)


def test_tangent_frames_are_orthogonal_and_switch_to_y_near_x_normals():
    n = np.array([[0.0, 0, 1], [1, 0, 0], [0.95, 0.0, np.sqrt(1 - 0.95**2)], [0.6, 0.8, 0]])
    x, y = geometry.tangent_frames(n)
    assert np.abs(np.einsum("ij,ij->i", x, n)).max() < 1e-15
    assert np.abs(np.einsum("ij,ij->i", y, n)).max() < 1e-15
    assert np.abs(np.einsum("ij,ij->i", x, y)).max() < 1e-15
    # the reference divides by ‖X‖ + 1e-6, so the axes are a hair shorter than 1
    lengths = np.linalg.norm(x, axis=1)
    assert np.all(lengths < 1.0) and np.all(lengths > 1.0 - 2e-6)
    assert x[1] @ [0, 1, 0] > 0.99 and x[2][1] > 0.99  # |n·e_x| >= 0.9: X from e_y
    assert x[0] @ [1, 0, 0] > 0.99 and abs(x[3][2]) < 1e-15 and x[3][0] > 0  # else from e_x


def test_vertex_normals_are_finite_unit_vectors_for_isolated_and_cancelling_vertices():
    v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 5]])
    f = np.array([[0, 1, 2], [0, 2, 1]])  # two opposite faces cancel; vertex 3 is unreferenced
    n = geometry.vertex_normals(v, f)
    assert np.all(np.isfinite(n))
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, rtol=1e-15)
    np.testing.assert_allclose(n[3], [0.0, 0.0, 1.0])


def _grid(n: int = 9, h: float = 1.0, jitter: float = 0.2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A jittered n×n grid in the z=0 plane (spacing h), triangulated; also the interior mask."""
    ii, jj = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    xy = np.stack([ii.ravel(), jj.ravel()], axis=1).astype(float) * h
    interior = ((ii > 0) & (ii < n - 1) & (jj > 0) & (jj < n - 1)).ravel()
    rng = np.random.default_rng(3)
    xy[interior] += rng.uniform(-jitter, jitter, (interior.sum(), 2)) * h
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    f = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return np.column_stack([xy, np.zeros(len(xy))]), f, interior


@pytest.mark.parametrize("tilt", [0.0, 0.7], ids=["flat", "tilted"])
def test_gradient_of_a_linear_function_is_exact_at_interior_vertices(tilt):
    # On a plane with unit spacing, EᵀE ≥ ~2 so the 1e-5 regulariser biases g by ≲ 1e-5
    # relative; the frames' ‖X‖/(‖X‖+1e-6) quirk adds ~2e-6. Tolerance: 3e-5 of |∇f|.
    v, f, interior = _grid()
    c, s = np.cos(tilt), np.sin(tilt)
    rot = np.array([[1, 0, 0], [0, c, -s], [0, s, c]]) @ np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    v = v @ rot.T
    v = v.astype(np.float32).astype(np.float64)  # what compute_operators computes with
    grad_true = np.array([0.3, -1.2, 0.8])
    values = v @ grad_true
    ops = compute_operators(v, f, k=8)
    x_axis, y_axis = geometry.tangent_frames(geometry.vertex_normals(v, f))
    expected = np.stack([x_axis @ grad_true, y_axis @ grad_true], axis=1)
    got = np.stack([ops.grad_x @ values, ops.grad_y @ values], axis=1)
    tangential = np.linalg.norm(expected, axis=1)[interior].max()
    assert tangential > 0.5
    np.testing.assert_allclose(got[interior], expected[interior], rtol=0, atol=3e-5 * tangential)
    # rows sum to zero: the gradient of a constant is zero everywhere
    assert np.abs(ops.grad_x @ np.ones(len(v))).max() < 1e-10
    assert np.abs(ops.grad_y @ np.ones(len(v))).max() < 1e-10


def test_gradient_matches_a_per_vertex_least_squares_loop(decimated):
    v, f = decimated
    v = v.astype(np.float32).astype(np.float64)
    ops = compute_operators(v, f, k=4)
    x_axis, y_axis = geometry.tangent_frames(geometry.vertex_normals(v, f))
    neighbours: list[set[int]] = [set() for _ in range(len(v))]
    for a, b, c in f:
        for p, q in ((a, b), (b, c), (c, a)):
            if p != q:
                neighbours[p].add(q)
                neighbours[q].add(p)
    gx = ops.grad_x.tolil()
    gy = ops.grad_y.tolil()
    for i in range(0, len(v), 7):
        js = sorted(neighbours[i])
        d = v[js] - v[i]
        e = np.stack([d @ x_axis[i], d @ y_axis[i]], axis=1)
        coef = np.linalg.inv(e.T @ e + 1e-5 * np.eye(2)) @ e.T  # (2, n_i)
        scale = np.abs(coef).max()
        for row, mat in ((0, gx), (1, gy)):
            np.testing.assert_allclose(mat[i, js].toarray().ravel(), coef[row], atol=1e-12 * scale)
            assert mat[i, i] == pytest.approx(-coef[row].sum(), abs=1e-12 * scale)
            assert mat[i].nnz <= len(js) + 1


# ----------------------------------------------------------------------------------------------
# robustness and invariance


def test_shuffling_vertex_order_permutes_operators_consistently(decimated):
    v, f = decimated
    perm = np.random.default_rng(11).permutation(len(v))
    inverse = np.argsort(perm)
    a = compute_operators(v, f, k=20)
    b = compute_operators(v[perm], inverse[f], k=20)
    np.testing.assert_allclose(b.mass, a.mass[perm], rtol=1e-13)
    np.testing.assert_allclose(b.evals, a.evals, rtol=1e-9, atol=1e-11 * a.evals.max())
    for ga, gb in ((a.grad_x, b.grad_x), (a.grad_y, b.grad_y)):
        permuted = ga[perm][:, perm]
        assert abs(gb - permuted).max() < 1e-10 * abs(ga).max()
    x = np.random.default_rng(2).standard_normal(len(v))
    proj_a = (a.evecs @ (a.evecs.T @ (a.mass * x)))[perm]
    proj_b = b.evecs @ (b.evecs.T @ (b.mass * x[perm]))
    np.testing.assert_allclose(proj_b, proj_a, atol=1e-8 * np.abs(proj_a).max())


def test_degenerate_faces_and_unreferenced_vertices_give_finite_operators():
    v, f = _sphere(3)
    n = len(v)
    a, b = f[0, 0], f[0, 1]
    extra_v = np.array([(v[a] + v[b]) / 2, [9.0, 9.0, 9.0], v[a]])  # midpoint, unreferenced, copy
    bad_f = np.array([
        [a, a, b],          # repeated index
        [a, n, b],          # collinear: the midpoint of edge (a, b)
        [a, n + 2, f[0, 2]],  # coincident vertices a and n+2: zero area
    ])
    vv, ff = np.vstack([v, extra_v]), np.vstack([f, bad_f])
    ops = compute_operators(vv, ff, k=12)
    for arr in (ops.mass, ops.evals, ops.evecs, ops.grad_x.data, ops.grad_y.data):
        assert np.all(np.isfinite(arr))
    clean = compute_operators(v, f, k=12)
    np.testing.assert_allclose(ops.mass[:n], clean.mass[:n], rtol=1e-7)
    # the degenerate faces add no area: the extra vertices only get the 1e-8·mean floor
    raw_mean = (clean.mass.sum() / (1 + 1e-8)) / len(vv)
    np.testing.assert_allclose(ops.mass[n:], 1e-8 * raw_mean, rtol=1e-6)
    # and they do not disturb the spectrum of the surface (no huge 0/1e-10 weights)
    np.testing.assert_allclose(ops.evals[1:10], clean.evals[1:10], rtol=1e-6)
    unreferenced = n + 1
    assert ops.grad_x[unreferenced].count_nonzero() == 0
    assert ops.grad_y[unreferenced].count_nonzero() == 0


def test_positions_are_rounded_to_float32_before_computing(decimated):
    v, f = decimated
    v32 = v.astype(np.float32)
    nudged = v32.astype(np.float64) + np.spacing(v32).astype(np.float64) * 0.25  # rounds back
    a = compute_operators(v32, f, k=8)
    b = compute_operators(nudged, f, k=8)
    assert np.array_equal(a.mass, b.mass) and np.array_equal(a.evals, b.evals)
    assert (a.grad_x != b.grad_x).nnz == 0


def test_operators_have_the_documented_types_and_shapes(flame, flame_ops):
    v, _ = flame
    ops = flame_ops
    assert ops.mass.shape == (len(v),)
    for g in (ops.grad_x, ops.grad_y):
        assert isinstance(g, scipy.sparse.csr_matrix)
        assert g.shape == (len(v), len(v)) and g.dtype == np.float64
        assert np.all(np.isfinite(g.data))
    assert np.all(ops.evals >= 0) and np.all(np.diff(ops.evals) >= 0)


@pytest.mark.parametrize(
    "vertices, faces, match",
    [
        (np.zeros((3, 3)), np.array([[0, 1, 2]]), "zero area"),
        (np.eye(3), np.array([[0, 1, 3]]), "face indices"),
        (np.eye(3), np.zeros((0, 3), dtype=np.int64), "no faces"),
        (np.array([[0.0, 0, 0], [1, 0, 0], [np.nan, 1, 0]]), np.array([[0, 1, 2]]), "NaN"),
        (np.eye(3)[:, :2], np.array([[0, 1, 2]]), "shape"),
    ],
    ids=["all-degenerate", "index-out-of-range", "no-faces", "nan-position", "2d-positions"],
)
def test_unusable_meshes_raise_mesh_error(vertices, faces, match):
    with pytest.raises(MeshError, match=match):
        compute_operators(vertices, faces)


def test_edges_with_zero_cotan_weight_are_still_gradient_edges():
    # On an unjittered unit grid the diagonals face two right angles: cotan weight exactly 0.
    v, f, interior = _grid(n=5, jitter=0.0)
    lap = geometry.cotan_laplacian(v, f)
    centre = 12  # grid point (2, 2); its diagonal neighbour across faces (a, b, c), (a, c, d)
    diagonal = 18  # grid point (3, 3)
    assert interior[centre] and lap[centre, diagonal] == 0.0
    ops = compute_operators(v, f, k=4)
    assert ops.grad_x[centre, diagonal] != 0.0 and ops.grad_y[centre, diagonal] != 0.0
    tails, tips = geometry.mesh_edges(f, len(v))
    assert np.sum(tails == centre) == 6  # 4 axis neighbours + 2 diagonals


def test_eigensolve_runs_with_one_blas_thread_and_restores_the_setting(monkeypatch):
    # Multi-threaded OpenBLAS made ARPACK 5-10x slower on busy cores; see _single_threaded_blas.
    lib = geometry._scipy_openblas()
    if lib is None:  # SciPy without a bundled OpenBLAS (macOS Accelerate): nothing to limit
        import sys

        assert sys.platform == "darwin"
        return
    before = lib.scipy_openblas_get_num_threads()
    seen = []
    real = scipy.sparse.linalg.eigsh

    def spy(*args, **kwargs):
        seen.append(lib.scipy_openblas_get_num_threads())
        return real(*args, **kwargs)

    monkeypatch.setattr(scipy.sparse.linalg, "eigsh", spy)
    v, f = _sphere(4)
    compute_operators(v, f, k=8)
    assert seen == [1]
    assert lib.scipy_openblas_get_num_threads() == before


def test_two_identical_spheres_with_doubled_spectrum_converge_at_k128():
    # Repeated components (like a pair of eyeballs) double every eigenvalue; a too-small ARPACK
    # basis then converges very slowly or not at all.
    v1, f1 = _sphere(3)  # 642 vertices each: together beyond the dense-solver size
    ops = compute_operators(np.vstack([v1, v1 + [3.0, 0, 0]]), np.vstack([f1, f1 + len(v1)]), k=128)
    ev = ops.evals
    assert ev.shape == (128,) and np.all(np.diff(ev) >= 0)
    # (float32 rounding of the shifted copy splits each pair by ~1e-8 relative)
    np.testing.assert_allclose(ev[0::2][:40], ev[1::2][:40], rtol=1e-6, atol=1e-9)


def test_shift_inside_the_band_gives_the_reference_shifts_eigenbasis_and_falls_back_when_unsure(
        decimated, monkeypatch):
    """σ = 0.35·4πk/area (fewer ARPACK restarts) finds the same k smallest pairs as σ = 1e-8; a shift
    too high to guarantee that (monkeypatched: λ_k < 2σ) is rejected and the 1e-8 solve is used."""
    v, f = decimated
    lap = geometry.cotan_laplacian(v.astype(np.float32).astype(np.float64), f)
    mass = geometry.vertex_mass(v.astype(np.float32).astype(np.float64), f)
    a = (lap + 1e-8 * scipy.sparse.identity(len(v))).tocsc()
    sigmas = []
    real = scipy.sparse.linalg.eigsh

    def spy(*args, **kwargs):
        sigmas.append(kwargs["sigma"])
        return real(*args, **kwargs)

    monkeypatch.setattr(scipy.sparse.linalg, "eigsh", spy)
    w, phi = geometry._eig_once(a, mass, 64)
    assert len(sigmas) == 1 and sigmas[0] > 1.0 and w.max() >= 2 * sigmas[0]
    w_ref, phi_ref = real(a, k=64, M=scipy.sparse.diags(mass), sigma=1e-8, v0=geometry._v0(len(v)), tol=0)
    order, order_ref = np.argsort(w), np.argsort(w_ref)
    # shift-invert's error is relative to |λ − σ|: ~1e-15·λ_k absolute for λ far below σ
    np.testing.assert_allclose(w[order], w_ref[order_ref], rtol=1e-10, atol=1e-14 * w_ref.max())
    # the same diffusion operator Φ exp(−λt) Φᵀ M (sign and rotation inside a cluster are free)
    x = np.random.default_rng(3).standard_normal(len(v))
    heat = [p @ (np.exp(-e * 1e-3) * (p.T @ (mass * x))) for e, p in ((w, phi), (w_ref, phi_ref))]
    np.testing.assert_allclose(heat[0], heat[1], atol=1e-9 * np.abs(heat[1]).max())

    sigmas.clear()
    monkeypatch.setattr(geometry, "_SHIFT_OF_WEYL", 5.0)  # σ above λ_64 / 2: not provably the smallest
    w2, _ = geometry._eig_once(a, mass, 64)
    assert sigmas[0] > 1.0 and sigmas[-1] == 1e-8 and len(sigmas) == 2
    np.testing.assert_allclose(np.sort(w2), w_ref[order_ref], rtol=1e-10)

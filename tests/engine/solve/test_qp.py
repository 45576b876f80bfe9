"""The whole-clip bounded QP (solve/qp.py) against a general-purpose bounded optimiser on small problems."""

from __future__ import annotations

import numpy as np
import scipy.optimize

from scantalk_addon.solve.qp import difference_penalty, solve_box_qp


def _dense(banded: np.ndarray) -> np.ndarray:
    t = banded.shape[1]
    a = np.diag(banded[2])
    a += np.diag(banded[1, 1:], 1) + np.diag(banded[1, 1:], -1)
    a += np.diag(banded[0, 2:], 2) + np.diag(banded[0, 2:], -2)
    assert a.shape == (t, t)
    return a


def test_the_banded_difference_penalty_is_d1td1_plus_d2td2() -> None:
    t = 9
    d1 = np.diff(np.eye(t), axis=0)
    d2 = np.diff(np.eye(t), n=2, axis=0)
    expected = 0.3 * d1.T @ d1 + 1.7 * d2.T @ d2
    assert np.allclose(_dense(difference_penalty(t, 0.3, 1.7)), expected)


def test_per_row_strengths_give_d1t_diag_d1_plus_d2t_diag_d2() -> None:
    """The residual-aware smoothing weights each difference on its own; the banded form must stay exact."""
    t = 9
    rng = np.random.default_rng(2)
    a, b = rng.uniform(0.0, 2.0, t - 1), rng.uniform(0.0, 2.0, t - 2)
    d1 = np.diff(np.eye(t), axis=0)
    d2 = np.diff(np.eye(t), n=2, axis=0)
    expected = d1.T @ np.diag(a) @ d1 + d2.T @ np.diag(b) @ d2
    assert np.allclose(_dense(difference_penalty(t, a, b)), expected)


def _reference(p, q, lo, hi, first, second):
    """The same objective minimised by L-BFGS-B on the flattened variables."""
    t, k = q.shape
    d1 = np.diff(np.eye(t), axis=0)
    d2 = np.diff(np.eye(t), n=2, axis=0)
    lmat = first * d1.T @ d1 + second * d2.T @ d2
    hess = np.kron(np.eye(t) + lmat, p)  # row-major vec(X): frame blocks of K

    def f(x):
        g = hess @ x + q.reshape(-1)
        return 0.5 * x @ hess @ x + q.reshape(-1) @ x, g

    bounds = list(zip(np.broadcast_to(lo, q.shape).reshape(-1), np.broadcast_to(hi, q.shape).reshape(-1)))
    out = scipy.optimize.minimize(f, np.zeros(t * k), jac=True, bounds=bounds, method="L-BFGS-B",
                                  options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 20000})
    return out.x.reshape(t, k)


def test_the_box_qp_finds_the_bounded_optimum_with_and_without_smoothing() -> None:
    rng = np.random.default_rng(3)
    t, k = 40, 6
    a = rng.normal(size=(20, k))
    p = a.T @ a / 20 + 0.05 * np.eye(k)
    q = rng.normal(size=(t, k))
    for first, second in [(0.0, 0.0), (0.5, 2.0)]:
        got = solve_box_qp(p, q, 0.0, 1.0, first, second, tol=1e-9, max_iter=20000)
        ref = _reference(p, q, 0.0, 1.0, first, second)
        assert got.converged
        assert got.x.min() >= 0.0 and got.x.max() <= 1.0
        assert np.abs(got.x - ref).max() < 1e-4
        assert ((got.x == 0.0) | (got.x == 1.0)).any(), "the test should exercise the bounds"


def test_per_element_upper_bounds_hold_exactly() -> None:
    rng = np.random.default_rng(4)
    t, k = 30, 4
    p = np.eye(k) * 2.0
    q = -rng.uniform(1.0, 3.0, size=(t, k))  # every weight wants to be above 0.5
    hi = np.ones((t, k))
    hi[::2, 1] = 0.0
    got = solve_box_qp(p, q, 0.0, hi, 0.0, 1.0)
    assert (got.x[::2, 1] == 0.0).all()
    assert np.allclose(got.x, _reference(p, q, 0.0, hi, 0.0, 1.0), atol=1e-4)

"""The whole-clip bounded quadratic program behind the rig solve, solved by ADMM on its own structure.

    minimise over X (T, K):  Σ_t ½ x_tᵀ P x_t + q_tᵀ x_t  +  ½ Σ_t (ΔX)_tᵀ P (ΔX)_t …     subject to  lo ≤ X ≤ hi

P (K, K) is one frame's curvature (data, ridge, symmetry), q (T, K) the linear term, and the roughness of the
weights over time (first and second differences, L = a·D1ᵀD1 + b·D2ᵀD2: a pentadiagonal T×T matrix) is measured
in the same metric P as the data: the Hessian is (I + L)⊗P. Without the box, the answer is then exactly the
unsmoothed one passed through the low-pass filter (I + L)⁻¹, the same for every direction of the key space:
smoothing costs a small key or an ill-determined mix of keys no more than it costs the jaw. With
P = U diag(μ) Uᵀ the ADMM x-step (Q + ρI) x = b splits into K independent pentadiagonal T×T systems
μ_k (I + L) + ρ I, factorised once together (one banded Cholesky) and solved in O(T·K). One iteration costs two (T, K)·(K, K) products and K
banded solves, so 3,600 frames × 53 keys take milliseconds per iteration; a dense or sparse direct solve of the
190k-variable box-constrained problem would not fit the 5 s budget, and a per-frame solve (Audio2Face's) cannot
see the frames after the current one. The box is enforced by the projection, so the answer Z lies in
[lo, hi] exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg


@dataclass(frozen=True)
class QPResult:
    x: np.ndarray  # (T, K) float64 inside [lo, hi]
    iterations: int
    converged: bool


def difference_penalty(n_frames: int, first: float | np.ndarray, second: float | np.ndarray) -> np.ndarray:
    """L in upper banded form (3, T) for scipy: D1ᵀ diag(first) D1 + D2ᵀ diag(second) D2 (D_k: k-th differences).

    Each strength is one number for every row, or one per row ((T − 1,) and (T − 2,)): the residual-aware
    smoothing (solver.py) weakens the rows of frames the rig reproduces exactly, and the matrix stays banded.
    """
    t = n_frames
    diag = np.zeros(t)
    off1 = np.zeros(t)  # off1[i] couples i-1 and i (upper form: row 1, column i)
    off2 = np.zeros(t)
    rows1 = np.broadcast_to(np.asarray(first, dtype=np.float64), (max(t - 1, 0),))
    if t >= 2 and rows1.any():
        diag[:-1] += rows1  # row i of D1 is (-1, 1) on frames i, i+1
        diag[1:] += rows1
        off1[1:] += -rows1
    rows = np.broadcast_to(np.asarray(second, dtype=np.float64), (max(t - 2, 0),))
    if t >= 3 and rows.any():
        diag[:-2] += rows  # row i of D2 is (1, -2, 1) on frames i, i+1, i+2
        diag[1:-1] += 4.0 * rows
        diag[2:] += rows
        off1[1:-1] += -2.0 * rows  # couples i and i+1
        off1[2:] += -2.0 * rows  # couples i+1 and i+2
        off2[2:] += rows  # couples i and i+2
    return np.vstack([off2, off1, diag])


class _Factor:
    """(μ_k (I + L) + ρ I) for every k, factorised as one banded matrix: in the eigenbasis of P the keys do not
    couple, so with the frames of key 0 first, then key 1's, … the whole (T·K)² system is pentadiagonal and one
    banded Cholesky (and one banded solve per iteration) does all K at once."""

    def __init__(self, banded: np.ndarray | None, mu: np.ndarray, rho: float) -> None:
        self.rho = rho
        self.shift = mu + rho
        self.chol: np.ndarray | None = None
        if banded is not None:
            t = banded.shape[1]
            ab = np.tile(banded, (1, len(mu))) * np.repeat(mu, t)
            ab[-1] += np.repeat(self.shift, t)
            self.chol = scipy.linalg.cholesky_banded(ab, lower=False, check_finite=False)

    def solve(self, rhs_u: np.ndarray) -> np.ndarray:
        """rhs in the eigenbasis (T, K) -> solution in the eigenbasis."""
        if self.chol is None:
            return rhs_u / self.shift
        flat = scipy.linalg.cho_solve_banded((self.chol, False), rhs_u.T.reshape(-1), check_finite=False)
        return flat.reshape(rhs_u.shape[1], rhs_u.shape[0]).T


def solve_box_qp(p: np.ndarray, q: np.ndarray, lo: np.ndarray | float, hi: np.ndarray | float,
                 first: float | np.ndarray = 0.0, second: float | np.ndarray = 0.0, x0: np.ndarray | None = None,
                 tol: float = 1e-5, max_iter: int = 3000) -> QPResult:
    """Minimise ½ tr(Xᵀ(I + L)XP) + Σ qᵀx, L = D1ᵀ diag(first) D1 + D2ᵀ diag(second) D2, over lo ≤ X ≤ hi.

    p (K, K) symmetric positive definite; q (T, K); lo/hi scalars or (T, K). `tol`: the largest change of a
    weight between iterations and the largest gap between the unconstrained and the projected iterate at the end.
    """
    t, k = q.shape
    mu, u = np.linalg.eigh(p)
    mu = np.maximum(mu, 1e-12 * max(mu.max(), 1e-30))
    first_top = float(np.max(first)) if np.size(first) else 0.0
    second_top = float(np.max(second)) if np.size(second) else 0.0
    banded = difference_penalty(t, first, second) if t >= 2 and (first_top or second_top) else None
    # ρ in the middle of the Hessian's spectrum (geometric mean), the usual choice for a fast start.
    top = mu.max() * (1.0 + 4.0 * first_top + 16.0 * second_top)
    rho = float(np.sqrt(mu.min() * top))
    factor = _Factor(banded, mu, rho)
    z = np.clip(np.zeros((t, k)) if x0 is None else x0, lo, hi)
    w = np.zeros((t, k))  # the scaled dual
    # Fast ADMM with restart (Goldstein, O'Donoghue, Setzer & Baraniuk 2014, Alg. 8): Nesterov's momentum on
    # (z, w), dropped whenever the combined residual stops falling. On the ICT clip it needs about 2/3 of the
    # iterations of over-relaxed ADMM (145 against 215, measured on 3,600 frames × 53 keys).
    z_hat, w_hat = z, w
    momentum, combined = 1.0, np.inf
    converged = False
    it = 0
    for it in range(1, max_iter + 1):
        x = factor.solve((rho * (z_hat - w_hat) - q) @ u) @ u.T
        z_new = np.clip(x + w_hat, lo, hi)
        w_new = w_hat + x - z_new
        primal = float(np.abs(x - z_new).max())
        dual = float(np.abs(z_new - z).max())
        if primal < tol and dual < tol:
            z = z_new
            converged = True
            break
        c = float(np.square(w_new - w_hat).sum() + np.square(z_new - z_hat).sum())
        if c < 0.999 * combined:
            ahead = (1.0 + np.sqrt(1.0 + 4.0 * momentum * momentum)) / 2.0
            beta = (momentum - 1.0) / ahead
            z_hat, w_hat = z_new + beta * (z_new - z), w_new + beta * (w_new - w)
            momentum, combined = ahead, c
            z, w = z_new, w_new
        else:  # restart from the last accepted iterate
            momentum, combined = 1.0, combined / 0.999
            z_hat, w_hat = z, w
        if it % 25 == 0:
            # Residual balancing: a primal gap much larger than the dual step wants a stiffer ρ, and vice versa.
            ratio = primal / max(dual, 1e-12)
            if ratio > 10.0 or ratio < 0.1:
                scale = float(np.clip(np.sqrt(ratio), 0.2, 5.0))
                rho *= scale
                w, w_hat = w / scale, w_hat / scale
                factor = _Factor(banded, mu, rho)
                momentum, combined = 1.0, np.inf
    return QPResult(x=z, iterations=it, converged=converged)

"""Solve a motion onto a character's own shape keys: per-frame weights in [0, 1], the whole clip at once.

Given the rest positions n (V, 3), K shape offsets B_k (V, 3) and a motion M_t (T, V, 3), find W (T, K) with

    min  Σ_t ‖B w_t − (M_t − n)‖²_R / s   + λ1 Σ w + λ2 ‖w‖² + λs Σ_pairs (w_L − w_R)²
                                           + λd1 ‖Δw‖² + λd2 ‖Δ²w‖²,          0 ≤ w ≤ 1,

R the per-vertex region weights. s = trace(BᵀRB) / K, a typical key's own squared size, makes every λ
unit-free: the same numbers work for a rig in mm, cm or m, any up axis, any vertex order or density (all of
those scale or permute BᵀRB and Bᵀd together). The temporal λs are per frame at 30 fps and rescaled to the
clip's fps, so they smooth the same time span whatever the rate. They are residual-aware: a frame the keys
reproduce exactly is not smoothed (its weights are fixed by the data, and their speed is the motion's own); a
frame of which the keys miss a tenth or more gets the full strength. Mutually exclusive pairs (jawLeft/jawRight,
…) are settled as Audio2Face does, but over the whole clip: after a first solve the smaller key of each pair
is held at 0 on each frame and the clip is solved again. Per-key gain and offset come last (then clamped).
The data only enter through BᵀRB (K, K) and BᵀR(M_t − n) (T, K), computed in one pass over the motion in
chunks; a second pass measures the residual per vertex. docs/rig-solve.md says why these choices.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import RigError
from .names import RigMatch, match_rig
from .qp import QPResult, solve_box_qp

#: Frames per chunk of the passes over the motion: 256 × 26.7k vertices × 3 × 4 bytes ≈ 80 MB at a time.
CHUNK_FRAMES = 256
#: A key whose size inside the region is below this share of the largest key's has no effect there.
NO_EFFECT_SHARE = 1e-3
#: The fps the temporal strengths are stated at.
REFERENCE_FPS = 30.0


@dataclass(frozen=True)
class SolveSettings:
    """Strengths of the regularisers (unit-free, see the module docstring) and the solve's tolerance.

    Defaults: docs/rig-solve.md gives the measurements they come from.
    """

    sparsity: float = 1e-4  # λ1: a small push of unused keys to exactly 0
    ridge: float = 1e-4  # λ2: keeps near-duplicate keys from trading large opposite weights
    symmetry: float = 1e-3  # λs: left/right mirror pairs move together unless the motion says otherwise
    smooth_velocity: float = 0.0  # λd1
    smooth_acceleration: float = 0.6  # λd2: halves the weights' jitter on the network's output
    # The smoothing is residual-aware: a frame of which the keys cannot reproduce this share of the motion or more
    # gets the full λd1/λd2; at a quarter of it or less, none. Motion the rig reproduces exactly keeps its own
    # speed. 0: full strength on every frame.
    smooth_residual: float = 0.1
    exclusive: bool = True  # jawLeft/jawRight, mouthLeft/mouthRight, eyeLookIn/Out … never both fire
    tolerance: float = 1e-5
    max_iterations: int = 3000

    def __post_init__(self) -> None:
        for name in ("sparsity", "ridge", "symmetry", "smooth_velocity", "smooth_acceleration", "smooth_residual"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0.0):
                raise RigError(f"the solve's {name} must be a number >= 0, got {value!r}")


@dataclass(frozen=True)
class Residual:
    """What the keys cannot express, per vertex |M_t − n − B w_t| over the region's vertices."""

    max: float
    rms: float
    frame_max: np.ndarray  # (T,)
    frame_rms: np.ndarray  # (T,)

    def scaled(self, factor: float) -> Residual:
        return Residual(self.max * factor, self.rms * factor, self.frame_max * factor, self.frame_rms * factor)

    def summary(self) -> dict[str, float]:
        return {"max": float(self.max), "rms": float(self.rms)}


@dataclass(frozen=True)
class RigSolve:
    """The solved weights and the report on them."""

    weights: np.ndarray  # (T, K) float32, every value in [0, 1]; keys left out are 0
    names: tuple[str, ...]
    match: RigMatch
    fps: float
    solved: np.ndarray  # (K,) bool: keys that took part
    no_effect: tuple[str, ...]  # keys that do not move the region: reported and left out
    residual: Residual  # in the object's units
    residual_mm: Residual | None  # in mm of the network's space (when the scale is known)
    iterations: int
    converged: bool
    warnings: list[str] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)  # seconds: "project", "qp", "residual"


@dataclass(frozen=True)
class Rig:
    """A character's rest shape and relative shape keys, checked: neutral (V, 3), deltas (K, V, 3) float32."""

    neutral: np.ndarray
    deltas: np.ndarray
    names: tuple[str, ...]

    @classmethod
    def from_arrays(cls, neutral: np.ndarray, deltas: np.ndarray, names: list[str] | tuple[str, ...]) -> Rig:
        neutral = np.asarray(neutral, dtype=np.float32)
        deltas = np.asarray(deltas, dtype=np.float32)
        names = tuple(str(n) for n in names)
        if neutral.ndim != 2 or neutral.shape[1] != 3 or len(neutral) == 0:
            raise RigError(f"the rig's rest positions must be (V, 3), got shape {neutral.shape}")
        if deltas.ndim != 3 or len(deltas) == 0:
            raise RigError("the rig has no shape keys to solve onto; add relative shape keys (or pick some)")
        if deltas.shape[1:] != neutral.shape:
            raise RigError(f"the rig's shape keys are for {deltas.shape[1]} vertices but its mesh has "
                           f"{len(neutral)}; export the keys with the mesh they belong to")
        if len(names) != len(deltas):
            raise RigError(f"the rig has {len(deltas)} shape keys but {len(names)} names")
        if len(set(names)) != len(names):
            dupes = sorted({n for n in names if names.count(n) > 1})
            raise RigError(f"the rig's shape-key names repeat ({', '.join(dupes)}); give every key its own name")
        if not (np.isfinite(neutral).all() and np.isfinite(deltas).all()):
            raise RigError("the rig's positions or shape keys hold NaN or infinite values; fix the mesh first")
        return cls(neutral, deltas, names)


def check_motion(rig: Rig, motion: np.ndarray) -> np.ndarray:
    """The motion as (T, V, 3) float32 on the rig's vertices, or RigError saying what is wrong with it."""
    motion = np.asarray(motion)
    if motion.ndim != 3 or motion.shape[2] != 3 or motion.shape[0] == 0:
        raise RigError(f"the motion must be (frames, vertices, 3) positions, got shape {motion.shape}")
    if motion.shape[1] != len(rig.neutral):
        raise RigError(f"the motion moves {motion.shape[1]} vertices but the rig has {len(rig.neutral)}; "
                       "give a motion made on this mesh, with its vertices in the rig's order")
    motion = motion.astype(np.float32, copy=False)
    for start in range(0, len(motion), CHUNK_FRAMES):
        if not np.isfinite(motion[start:start + CHUNK_FRAMES]).all():
            raise RigError("the motion holds NaN or infinite positions; nothing was solved")
    return motion


def _region(rig: Rig, region: np.ndarray | None) -> np.ndarray:
    if region is None:
        return np.ones(len(rig.neutral), dtype=np.float32)
    r = np.asarray(region, dtype=np.float32).reshape(-1)
    if r.shape != (len(rig.neutral),) or not np.isfinite(r).all() or r.min() < 0:
        raise RigError(f"the region must give one weight >= 0 per vertex ({len(rig.neutral)}), "
                       f"got {r.shape[0]} values")
    if not r.max() > 0:
        raise RigError("the region is empty (every weight is 0); paint or pick the part of the face to solve")
    return r


def _gains(values: dict[str, float] | None, names: tuple[str, ...], default: float, what: str) -> np.ndarray:
    out = np.full(len(names), default, dtype=np.float64)
    for name, value in (values or {}).items():
        if name not in names:
            raise RigError(f"a {what} is given for {name!r}, which is no key of this rig")
        out[names.index(name)] = float(value)
    return out


def solve(rig: Rig, motion: np.ndarray, fps: float, settings: SolveSettings | None = None,
          region: np.ndarray | None = None, keys: list[str] | None = None,
          mapping: dict[str, str | None] | None = None, gain: dict[str, float] | None = None,
          offset: dict[str, float] | None = None, mm_per_unit: float | None = None) -> RigSolve:
    """Weights (T, K) of the rig's keys that best reproduce `motion` (T, V, 3 absolute positions).

    `keys`: solve onto these keys only (others stay 0). `region` (V,): per-vertex weights of the data term.
    `mm_per_unit`: mm of the network's space per object unit, to report the residual there too.
    """
    settings = settings or SolveSettings()
    if not fps > 0:
        raise RigError(f"the fps must be positive, got {fps!r}")
    motion = check_motion(rig, motion)
    r = _region(rig, region)
    match = match_rig(rig.names, mapping)
    names = rig.names
    chosen = np.ones(len(names), dtype=bool)
    if keys is not None:
        unknown = sorted(set(keys) - set(names))
        if unknown:
            raise RigError(f"--keys names keys the rig does not have: {', '.join(unknown)}")
        chosen = np.array([n in set(keys) for n in names])
    gains = _gains(gain, names, 1.0, "gain")
    offsets = _gains(offset, names, 0.0, "offset")

    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    k_all = len(names)
    b = rig.deltas.reshape(k_all, -1)  # (K, 3V)
    r3 = np.repeat(r, 3)
    br = b * r3  # (K, 3V): BᵀR
    gram = (br.astype(np.float64) @ b.T.astype(np.float64))  # (K, K)
    size = np.sqrt(np.maximum(np.diag(gram), 0.0))
    effective = size > NO_EFFECT_SHARE * size.max() if size.max() > 0 else np.zeros(k_all, bool)
    no_effect = tuple(n for n, c, e in zip(names, chosen, effective) if c and not e)
    active = chosen & effective
    if not active.any():
        raise RigError("none of the chosen shape keys moves the region; pick keys that move the face "
                       "(or widen the region)")
    idx = np.flatnonzero(active)
    warnings = []
    if no_effect:
        warnings.append(f"{len(no_effect)} shape keys do not move the region and were left out: "
                        f"{', '.join(no_effect)}")

    # Pass 1: BᵀR(M_t − n) for every frame.
    neutral_flat = rig.neutral.reshape(-1)
    bt = np.ascontiguousarray(br[idx].T)  # (3V, K')
    rhs = np.empty((len(motion), len(idx)), dtype=np.float64)
    energy = np.empty(len(motion), dtype=np.float64)  # ‖M_t − n‖²_R, for the residual-aware smoothing
    weighted = not bool((r == 1.0).all())
    for start in range(0, len(motion), CHUNK_FRAMES):
        chunk = motion[start:start + CHUNK_FRAMES].reshape(-1, neutral_flat.size) - neutral_flat
        rhs[start:start + len(chunk)] = chunk @ bt
        # float32 einsum: 7x faster than a float64 one, and its rounding (~5e-6) is below that of the product above
        energy[start:start + len(chunk)] = np.einsum("ij,ij->i", chunk, chunk * r3 if weighted else chunk)
    timings["project"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    x = _solve_normalised(gram[np.ix_(idx, idx)], rhs, energy, fps, settings, match, idx)
    timings["qp"] = time.perf_counter() - t0
    weights = np.zeros((len(motion), k_all), dtype=np.float64)
    weights[:, idx] = x.x
    weights = np.clip(weights * gains + offsets, 0.0, 1.0)
    weights[:, ~active] = 0.0
    weights = weights.astype(np.float32)

    t0 = time.perf_counter()
    residual = measure_residual(rig, motion, weights, r)
    timings["residual"] = time.perf_counter() - t0
    residual_mm = residual.scaled(mm_per_unit) if mm_per_unit else None
    if not x.converged:
        warnings.append(f"the solve stopped after {x.iterations} iterations before reaching its tolerance; "
                        "the weights are close but not exact")
    return RigSolve(weights=weights, names=names, match=match, fps=float(fps), solved=active, no_effect=no_effect,
                    residual=residual, residual_mm=residual_mm, iterations=x.iterations, converged=x.converged,
                    warnings=warnings, timings=timings)


def unexplained(g: np.ndarray, h: np.ndarray, energy: np.ndarray) -> np.ndarray:
    """(T,) per frame, the share of the motion no mix of the keys reproduces: sqrt(‖r‖² / ‖d‖²) with r the
    unbounded least-squares residual (‖r‖² = ‖d‖² − hᵀG⁺h, so no solve is needed). Unit-free, in [0, 1]; about 0
    for rig-exact motion (float32 rounding of h leaves ~0.005), 1 for a still frame with nothing but noise."""
    mu, u = np.linalg.eigh(g)
    keep = mu > 1e-10 * max(mu.max(), 1e-300)
    proj = h @ u[:, keep]
    explained = np.einsum("tk,tk->t", proj, proj / mu[keep])
    still = 1e-12 * float(np.diag(g).mean())  # a frame that does not move at all has nothing to smooth
    return np.sqrt(np.clip((energy - explained) / np.maximum(energy, still), 0.0, 1.0))


def smoothing_rows(share: np.ndarray, full_at: float, order: int) -> np.ndarray:
    """(T − order,) strength factor in [0, 1] of each difference of that order (frames i … i + order): the largest
    unexplained share of its frames, ramped from 0 at full_at / 4 (above float32 rounding) to 1 at full_at
    (all ones when full_at is 0)."""
    rows = max(len(share) - order, 0)
    if not full_at:
        return np.ones(rows)
    f = np.clip((share - 0.25 * full_at) / (0.75 * full_at), 0.0, 1.0)
    out = f[:rows].copy()
    for j in range(1, order + 1):
        np.maximum(out, f[j:j + rows], out=out)
    return out


def _solve_normalised(g: np.ndarray, h: np.ndarray, energy: np.ndarray, fps: float, settings: SolveSettings,
                      match: RigMatch, idx: np.ndarray) -> QPResult:
    """The QP on the active keys (g = BᵀRB, h = BᵀR(M − n), energy = ‖M − n‖²_R, data in the object's units),
    weights out.

    Each regulariser acts on a key in proportion to that key's own size D_k = g_kk (relative to the mean s):
    a ridge or an L1 push of the same λ then biases a small key (an eye look) exactly as much as the jaw,
    and units cancel. Solved in y_k = c_k w_k with c_k = sqrt(D_k / s), where every term but the data is
    the same for every key, so the temporal term stays one banded matrix (qp.py); the box becomes [0, c_k].
    """
    k = len(idx)
    diag = np.maximum(np.diag(g), 1e-300)
    s = float(diag.mean())
    c = np.sqrt(diag / s)
    where = {int(key): i for i, key in enumerate(idx)}
    rows = [(where[a], where[b]) for a, b in match.pairs if a in where and b in where]
    sym = np.zeros((len(rows), k))
    for n, (a, b) in enumerate(rows):
        sym[n, a], sym[n, b] = np.sqrt(c[b] / c[a]), -np.sqrt(c[a] / c[b])
    # ½yᵀPy + qᵀy is the objective: P = 2(C⁻¹GC⁻¹/s + λ2 I + λs SᵀS), q = −2C⁻¹h/s + λ1 c.
    p = 2.0 * (g / np.outer(c, c) / s + settings.ridge * np.eye(k) + settings.symmetry * sym.T @ sym)
    q = -2.0 * (h / c) / s + settings.sparsity * c
    rate = fps / REFERENCE_FPS
    first = settings.smooth_velocity * rate ** 2  # measured in P's metric (qp.py): P carries the 2
    second = settings.smooth_acceleration * rate ** 4
    if settings.smooth_residual and (first or second):
        share = unexplained(g, h, energy)
        first = first * smoothing_rows(share, settings.smooth_residual, 1)
        second = second * smoothing_rows(share, settings.smooth_residual, 2)
    hi = np.broadcast_to(c, q.shape).copy()
    result = solve_box_qp(p, q, 0.0, hi, first, second, tol=settings.tolerance, max_iter=settings.max_iterations)
    pairs = [(where[a], where[b]) for a, b in match.exclusive if a in where and b in where]
    if settings.exclusive and pairs:
        w = result.x / c
        for a, b in pairs:
            hi[w[:, a] < w[:, b], a] = 0.0
            hi[w[:, a] >= w[:, b], b] = 0.0
        again = solve_box_qp(p, q, 0.0, hi, first, second, x0=result.x, tol=settings.tolerance,
                             max_iter=settings.max_iterations)
        result = QPResult(again.x, result.iterations + again.iterations, result.converged and again.converged)
    return QPResult(np.clip(result.x / c, 0.0, 1.0), result.iterations, result.converged)


def measure_residual(rig: Rig, motion: np.ndarray, weights: np.ndarray, region: np.ndarray | None = None
                     ) -> Residual:
    """Per vertex |M_t − n − Σ w B| over the region's vertices (weight > 0): max and RMS, overall and per frame."""
    inside = _region(rig, region) > 0
    everything = bool(inside.all())
    cols = slice(None) if everything else np.flatnonzero(inside)
    k = len(rig.deltas)
    # The rest shape rides along as one more key of weight 1, so a chunk's error is one product and one pass.
    b = np.concatenate([rig.deltas.reshape(k, -1, 3)[:, cols].reshape(k, -1), rig.neutral[cols].reshape(1, -1)])
    frame_max = np.empty(len(motion))
    frame_sq = np.empty(len(motion))
    for start in range(0, len(motion), CHUNK_FRAMES):
        stop = min(start + CHUNK_FRAMES, len(motion))
        part = motion[start:stop] if everything else motion[start:stop][:, cols]
        w = np.ones((stop - start, k + 1), dtype=np.float32)
        w[:, :k] = weights[start:stop]
        err = w @ b
        err -= part.reshape(stop - start, -1)
        np.square(err, out=err)
        err = err.reshape(stop - start, -1, 3)
        dist2 = err[..., 0] + err[..., 1] + err[..., 2]  # 10x faster than einsum or .sum(axis=2) here
        frame_max[start:stop] = np.sqrt(dist2.max(axis=1))
        frame_sq[start:stop] = dist2.mean(axis=1, dtype=np.float64)
    return Residual(max=float(frame_max.max()), rms=float(np.sqrt(frame_sq.mean())),
                    frame_max=frame_max, frame_rms=np.sqrt(frame_sq))


def residual_frames(rig: Rig, motion: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(T, V, 3) float32: what the keys cannot express, M_t − n − Σ w B (Keep Residual bakes it as corrective keys)."""
    out = np.empty_like(motion, dtype=np.float32)
    b = rig.deltas.reshape(len(rig.deltas), -1)
    for start in range(0, len(motion), CHUNK_FRAMES):
        stop = min(start + CHUNK_FRAMES, len(motion))
        part = motion[start:stop].reshape(stop - start, -1) - rig.neutral.reshape(-1)
        part -= weights[start:stop].astype(np.float32) @ b
        out[start:stop] = part.reshape(stop - start, -1, 3)
    return out

"""Compact output: K basis shapes and per-frame weights that reproduce the animation.

One shape key (or morph target) per frame is exact but heavy: Blender steps a 3,599-key object at
about 2 fps, and no game engine takes one morph target per frame. Speech motion is low-rank (a few
dozen mouth and jaw shapes mixed over time), so the displacement sequence X (T × 3V) is factored
by a truncated SVD, X ≈ W B, into K basis shapes B (K, V, 3) and weights W (T, K):

    frame t ≈ rest + Σ_k W[t, k] · B[k]

**How K is chosen.** K is the smallest number of shapes for which the reconstruction error —
the distance |reconstructed - engine output| of *every* vertex at *every* frame — is at most
`max_error`, capped by `max_k`. If the cap is hit, the result keeps `max_k` shapes, says so
(`capped`) and reports the error it achieved.

**Units.** `max_error` is in the *network's* metres (0.2 mm by default): the accuracy the motion
was made at, whatever the caller's units. The displacements are in the caller's units; the
alignment scale `scale` (network metres per caller unit, `pipeline.Animation.scale`) turns the
target into the caller's units, ``max_error / scale``. A head modelled in centimetres (scale
0.01) thus gets a 0.02 cm target, the same motion accuracy as a head in metres. The reported
`max_error` and `rms_error` are in the caller's units; `max_error_m` is the former in metres.

**How it is fast.** A randomized range finder (Halko, Martinsson & Tropp 2011) finds the top
``max_k + 8`` right singular vectors of X: it starts from that many random frames (the shapes
themselves, where a Gaussian sketch would cost a product) and runs one power iteration, three
float32 matrix products over X in all. On the 2-minute oracle clip this loses nothing against a
Gaussian start (RMS error at K = 64: 0.2775 vs 0.2768 mm; the optimum from the exact SVD is
0.2690 mm), while skipping the power iteration would cost 35 % (0.363 mm). The weights are the *exact* projections of X on those orthonormal
vectors, so the residual energy per frame for every K comes from one cumulative sum. The
per-vertex maximum error is checked exactly: a binary search over K on the frames with the
largest residual energy, then one full pass over all frames with the final float32 arrays (if a
frame outside the sample fails, it joins the sample and the search goes on). Only vertices that
move are factored. Measured: a 2-minute FLAME clip (3,599 × 5,023) in well under 2 s, see
docs/benchmarks.md.

**Weight range [0, 1].** Blender's shape-key sliders default to 0..1 and its glTF importer keeps
them there (clamping anything below 0), Unity clamps blend shapes to 0..100 % and many engines
refuse negative morph weights, so every weight lies in [0, 1]. Each SVD shape B_k is first scaled
so that its weight w_k peaks at exactly +1 over the clip; its weights then lie in [m_k, 1], with m_k
the clip's minimum. A shape whose m_k < 0 is re-based: weight u_k = (w_k - m_k) / (1 - m_k) (0 at
its lowest frame, 1 at its highest), shape (1 - m_k) B_k, and the constant Σ m_k B_k that this
takes out goes to one extra shape, the **offset** (`Compact.offset`, the `ScanTalk_Offset` key or
morph target), whose weight is 1 at every frame:

    frame t = rest + offset + Σ_k u_k(t) · (1 - m_k) B_k  =  rest + Σ_k w_k(t) · B_k

— the same reconstruction, exact in real arithmetic; the error pass below measures the final
float32 arrays (offset included), so `max_error` is what a player shows. A shape whose weight never
goes below 0 is kept as it is. K counts the basis shapes; the offset is an extra key when it is not
zero (`has_offset`; with SVD shapes it nearly always is: speech displacements are mostly one
constant offset from the rest mesh). `keys()` lists all the keys a writer makes, the offset's
weight column (ones) included.
"""

from __future__ import annotations

import math
import warnings as _warnings
from dataclasses import dataclass

import numpy as np

from ..errors import MotionError

BASIS_PREFIX = "ScanTalk_B"  # basis keys / morph targets ScanTalk_B00, ScanTalk_B01, ...
OFFSET_NAME = "ScanTalk_Offset"  # the constant shape, weight 1 over the clip
DEFAULT_MAX_ERROR_M = 2e-4  # 0.2 mm in the network's space
DEFAULT_MAX_K = 64
MAX_K_LIMIT = 256  # more shapes than this is no longer "compact"; use the PC2/Mesh Cache output
_OVERSAMPLE = 8
_SAMPLE_FRAMES = 96  # frames of largest residual energy that steer the search for K
_CHUNK = 256  # frames per block in the exact error pass (keeps the residual in cache)


@dataclass
class Compact:
    """A factored animation: frame t = rest + offset + weights[t] @ basis (over K)."""

    basis: np.ndarray  # (K, V, 3) float32, caller's units
    weights: np.ndarray  # (T, K) float32 in [0, 1], each column's max is exactly 1
    offset: np.ndarray  # (V, 3) float32, caller's units: the constant shape (weight 1 at every frame)
    max_error: float  # caller's units: max over frames and vertices of |reconstruction - input|
    rms_error: float  # caller's units: RMS of that distance over all frames and vertices
    k: int
    frame_errors: np.ndarray  # (T,) float64: the max error of each frame (caller's units)
    target: float  # the target in caller's units (max_error_m / scale)
    scale: float = 1.0  # network metres per caller unit
    capped: bool = False  # max_k was reached before the target

    @property
    def max_error_m(self) -> float:
        return self.max_error * self.scale

    @property
    def has_offset(self) -> bool:
        """Whether the offset shape is needed (not all zero): writers add its key only then."""
        return bool(self.offset.any())

    def keys(self) -> tuple[list[str], np.ndarray, np.ndarray]:
        """What a writer makes: names, shapes (K', V, 3) and weights (T, K') float32, K' = K + has_offset.

        The basis keys `ScanTalk_B00`... come first, then `ScanTalk_Offset` (weight 1 at every frame).
        """
        return key_layout(self.basis, self.weights, self.offset)

    def reconstruct(self, frames: slice | np.ndarray | None = None) -> np.ndarray:
        """Displacements (T', V, 3) float32 of the given frames (all by default)."""
        w = self.weights if frames is None else self.weights[frames]
        k, v = self.basis.shape[0], self.basis.shape[1]
        out = (w @ self.basis.reshape(k, v * 3)).reshape(len(w), v, 3)
        out += self.offset[None]
        return out.astype(np.float32, copy=False)

    def summary(self) -> dict[str, object]:
        """The JSON fields a caller reports (worker "done" message, CLI)."""
        return {"k": self.k, "max_error": self.max_error, "rms_error": self.rms_error,
                "max_error_m": self.max_error_m, "target_m": self.target * self.scale, "capped": self.capped}


def key_layout(basis: np.ndarray, weights: np.ndarray, offset: np.ndarray) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Names, shapes (K', V, 3) and weights (T, K') float32 of the keys for basis (K, V, 3), weights
    (T, K) and offset (V, 3): the K basis keys, then the offset key (weights all 1) unless it is zero."""
    basis = np.asarray(basis, dtype=np.float32)
    weights = np.asarray(weights, dtype=np.float32)
    offset = np.asarray(offset, dtype=np.float32)
    k = basis.shape[0]
    if basis.ndim != 3 or offset.shape != basis.shape[1:] or weights.ndim != 2 or weights.shape[1] != k:
        raise ValueError(f"basis (K, V, 3), weights (T, K) and offset (V, 3) do not fit: {basis.shape}, "
                         f"{weights.shape}, {offset.shape}")
    names = [f"{BASIS_PREFIX}{i:02d}" for i in range(k)]
    if not offset.any():
        return names, basis, weights
    shapes = np.concatenate([basis, offset[None]])
    return names + [OFFSET_NAME], shapes, np.concatenate([weights, np.ones((len(weights), 1), np.float32)], axis=1)


def check_settings(max_error: float, max_k: int) -> tuple[float, int]:
    """Validate the target (metres, > 0) and the cap (1..MAX_K_LIMIT); MotionError otherwise."""
    try:
        err = float(max_error)
    except (TypeError, ValueError):
        raise MotionError(f"the compact max error must be a number of metres, got {max_error!r}") from None
    if not (err > 0.0 and math.isfinite(err)):
        raise MotionError(f"the compact max error must be above 0 metres (default {DEFAULT_MAX_ERROR_M:g}), got {err:g}")
    if isinstance(max_k, bool) or not isinstance(max_k, (int, np.integer)) or not 1 <= int(max_k) <= MAX_K_LIMIT:
        raise MotionError(f"the compact key cap must be a whole number from 1 to {MAX_K_LIMIT}, got {max_k!r}")
    return err, int(max_k)


def _orthonormal(a: np.ndarray) -> np.ndarray:
    """Orthonormal float32 columns spanning `a` (n, l): Cholesky-QR through the small l×l Gram, twice.

    The l×l eigenproblem in float64 costs nothing next to a Householder QR of the tall matrix
    (measured 0.7 s each for 15,069 × 72 on the busy 2-core machine, this: ~10 ms); directions
    with a negligible share are dropped, so a rank-deficient sketch still gives exact columns.
    """
    q = a.astype(np.float64)
    for _ in range(2):  # the second pass restores orthogonality lost to the first's conditioning
        evals, evecs = np.linalg.eigh(q.T @ q)
        keep = evals > evals[-1] * 1e-13
        q = q @ (evecs[:, keep] / np.sqrt(evals[keep]))
    return q.astype(np.float32)


def _frame_errors(x: np.ndarray, w: np.ndarray, b: np.ndarray, rows: np.ndarray | None = None,
                  offset: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """Per-frame max vertex distance |x - (offset + w @ b)| (float64 (T',)) over `rows`, and the sum of squared distances."""
    n = len(x) if rows is None else len(rows)
    out = np.empty(n, dtype=np.float64)
    sq = 0.0
    for s in range(0, n, _CHUNK):
        r = slice(s, min(s + _CHUNK, n)) if rows is None else rows[s:s + _CHUNK]  # a slice copies nothing
        diff = w[r] @ b
        if offset is not None:
            diff += offset
        diff -= x[r]
        np.square(diff, out=diff)
        d2 = diff[:, 0::3] + diff[:, 1::3]
        d2 += diff[:, 2::3]  # (t, V') squared distances
        out[s:s + len(d2)] = np.sqrt(d2.max(axis=1))
        sq += float(d2.sum(dtype=np.float64))
    return out, sq


def _rebase(w64: np.ndarray, b64: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weights in [0, 1]: (u (T, k), shapes (k, n), offset (n,)) float32 from weights w64 (T, k) peaking at
    +1 and shapes b64 (k, n), float64; see the module docstring. u @ shapes + offset = w64 @ b64 exactly
    (before the float32 rounding)."""
    m = np.minimum(w64.min(axis=0), 0.0)  # a shape whose weights never go below 0 stays as it is
    span = 1.0 - m  # >= 1
    u = (w64 - m) / span  # the peak row gives (1 - m) / (1 - m) = 1 and the lowest 0, exactly
    return u.astype(np.float32), (b64 * span[:, None]).astype(np.float32), (m @ b64).astype(np.float32)


def compact(displacements: np.ndarray, max_error: float = DEFAULT_MAX_ERROR_M, max_k: int = DEFAULT_MAX_K,
            scale: float = 1.0, seed: int = 0) -> Compact:
    """Factor displacements (T, V, 3) into K shapes; see the module docstring for K, units and range.

    `max_error` in network metres, `scale` network metres per unit of `displacements`. Warns
    (UserWarning) when `max_k` shapes do not reach the target.
    """
    disp = np.asarray(displacements, dtype=np.float32)
    if disp.ndim != 3 or disp.shape[2] != 3 or disp.shape[0] < 1 or disp.shape[1] < 1:
        raise ValueError(f"displacements must be a (T, V, 3) array with T, V >= 1, got shape {disp.shape}")
    if not np.isfinite(disp).all():
        raise ValueError("displacements hold NaN or infinity")
    err_m, max_k = check_settings(max_error, max_k)
    if not (float(scale) > 0.0 and math.isfinite(float(scale))):
        raise ValueError(f"scale must be a positive number (network metres per unit), got {scale!r}")
    target = err_m / float(scale)
    n_frames, n_verts = disp.shape[:2]

    moving = np.flatnonzero((disp.max(axis=0) != 0.0).any(axis=1) | (disp.min(axis=0) != 0.0).any(axis=1))
    x = disp[:, moving].reshape(n_frames, -1) if len(moving) < n_verts else disp.reshape(n_frames, -1)

    def result(k: int, w: np.ndarray, b: np.ndarray, off: np.ndarray, frame_err: np.ndarray, sq: float,
               capped: bool) -> Compact:
        basis = np.zeros((k, n_verts, 3), dtype=np.float32)
        basis[:, moving] = b.reshape(k, len(moving), 3)
        offset = np.zeros((n_verts, 3), dtype=np.float32)
        offset[moving] = off.reshape(len(moving), 3)
        rms = math.sqrt(sq / (n_frames * n_verts))
        return Compact(basis=basis, weights=np.ascontiguousarray(w, dtype=np.float32), offset=offset,
                       max_error=float(frame_err.max()), rms_error=rms, k=k, frame_errors=frame_err,
                       target=target, scale=float(scale), capped=capped)

    if len(moving) == 0:  # nothing moves: no shapes needed
        return result(0, np.zeros((n_frames, 0), np.float32), np.zeros((0, 0), np.float32), np.zeros(0, np.float32),
                      np.zeros(n_frames), 0.0, False)

    # Randomized range finder in the 3V' (row) space: start from `width` random frames (the shapes
    # themselves, no product needed), then one power iteration.
    width = min(max_k + _OVERSAMPLE, n_frames, x.shape[1])
    rows = np.sort(np.random.default_rng(seed).choice(n_frames, width, replace=False))
    q = _orthonormal(x[rows].T)  # (3V', l)
    q = _orthonormal(x.T @ _orthonormal(x @ q))
    bmat = (x @ q).astype(np.float64)  # (T, l): X in the basis q
    u, s, wt = np.linalg.svd(bmat, full_matrices=False)
    proj = u * s  # (T, l): exact projections of X on the orthonormal vectors q @ wt.T
    vecs = (q @ wt.T.astype(np.float32)).T  # (l, 3V') float32, orthonormal rows, by decreasing s
    kmax = min(max_k, len(s))

    # Normalise: each shape scaled so its weight peaks at exactly +1 over the clip (in [-1, 1] here;
    # re-based into [0, 1] with the offset shape for the result, `_rebase`).
    peak_rows = np.abs(proj[:, :kmax]).argmax(axis=0)
    peaks = proj[peak_rows, np.arange(kmax)]
    peaks[peaks == 0.0] = 1.0
    w64 = proj[:, :kmax] / peaks
    weights = w64.astype(np.float32)
    basis = (vecs[:kmax] * peaks[:, None].astype(np.float32)).astype(np.float32)

    # Residual energy per frame after k shapes (exact for orthonormal shapes), to pick sample frames.
    energy = np.einsum("ij,ij->i", x, x, dtype=np.float64)
    residual = energy[:, None] - np.concatenate([np.zeros((n_frames, 1)), np.cumsum(proj[:, :kmax] ** 2, axis=1)],
                                                axis=1)  # (T, kmax + 1)

    def sample_error(k: int, extra: np.ndarray) -> float:
        rows = np.union1d(np.argsort(residual[:, k])[-_SAMPLE_FRAMES:], extra)
        return float(_frame_errors(x, weights[:, :k], basis[:k], rows)[0].max())

    extra = np.zeros(0, dtype=np.int64)
    lo = 1
    while True:
        # smallest k in lo..kmax whose sampled frames meet the target (binary search; kmax if none)
        hi = kmax
        if sample_error(hi, extra) <= target:
            while lo < hi:
                mid = (lo + hi) // 2
                if sample_error(mid, extra) <= target:
                    hi = mid
                else:
                    lo = mid + 1
        k = hi
        # the exact pass, on the arrays that are written: weights in [0, 1], their shapes and the offset
        w01, shapes, off = _rebase(w64[:, :k], vecs[:k].astype(np.float64) * peaks[:k, None])
        frame_err, sq = _frame_errors(x, w01, shapes, offset=off)
        failing = np.flatnonzero(frame_err > target)
        if len(failing) == 0 or k == kmax:
            break
        extra = np.union1d(extra, failing)
        lo = k + 1
    capped = len(failing) > 0
    if capped:
        _warnings.warn(
            f"{kmax} compact shapes reach a max error of {frame_err.max() * scale * 1e3:.3f} mm, above the "
            f"{err_m * 1e3:.3f} mm target; raise the key cap (max {MAX_K_LIMIT}) or the error target",
            UserWarning, stacklevel=2)
    return result(k, w01, shapes, off, frame_err, sq, capped)


def compact_animation(frames: np.ndarray, rest: np.ndarray, max_error: float = DEFAULT_MAX_ERROR_M,
                      max_k: int = DEFAULT_MAX_K, scale: float = 1.0) -> Compact:
    """`compact` of absolute positions frames (T, V, 3) about the rest mesh (V, 3), caller's units."""
    frames = np.asarray(frames, dtype=np.float32)
    rest = np.asarray(rest, dtype=np.float32)
    if rest.shape != frames.shape[1:]:
        raise ValueError(f"rest must be (V, 3) = {frames.shape[1:]}, got {rest.shape}")
    return compact(frames - rest[None], max_error=max_error, max_k=max_k, scale=scale)

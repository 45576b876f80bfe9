"""Known weights and the motion they make on a rig: the ground truth the solver's recovery is measured on.

Shared by the tests and bench/bench_solve.py (which puts this folder on sys.path).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

ICT = Path("ict_facekit") / "ict_face_arkit.npz"  # under the shared testdata folder (conftest's testdata_dir)


def load_ict(testdata: Path) -> tuple[np.ndarray, np.ndarray, list[str], np.ndarray]:
    """(neutral (V, 3), deltas (K, V, 3), names, triangles (F, 3)) of the ICT Face Model rig (centimetres, Y up)."""
    z = np.load(Path(testdata) / ICT, allow_pickle=False)
    counts, flat = z["poly_counts"], z["poly_indices"]
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    tris = [np.stack([flat[s] * np.ones(c - 2, int), flat[s + 1:s + c - 1], flat[s + 2:s + c]], axis=1)
            for s, c in zip(starts, counts)]
    return z["neutral"], z["deltas"], [str(n) for n in z["names"]], np.concatenate(tris).astype(np.int64)


def known_weights(n_frames: int, names: list[str], exclusive: tuple[tuple[int, int], ...], seed: int = 0,
                  max_active: int = 8, lengths: tuple[int, int] = (8, 40)) -> np.ndarray:
    """(T, K) weights in [0, 1]: smooth bumps (sin² windows of `lengths` frames, peaks 0.2–1), at most `max_active`
    keys non-zero on any frame, never both keys of an exclusive pair at once."""
    rng = np.random.default_rng(seed)
    k = len(names)
    w = np.zeros((n_frames, k))
    partner = {a: b for a, b in exclusive} | {b: a for a, b in exclusive}
    for _ in range(n_frames * 3):
        key = int(rng.integers(k))
        length = int(rng.integers(lengths[0], lengths[1] + 1))
        start = int(rng.integers(-length // 2, n_frames - length // 2))
        span = slice(max(start, 0), min(start + length, n_frames))
        if span.stop - span.start < 2:
            continue
        active = (w[span] > 0).sum(axis=1) + (w[span, key] == 0)
        if active.max() > max_active or (key in partner and (w[span, partner[key]] > 0).any()):
            continue
        if (w[span, key] > 0).any():
            continue
        phase = (np.arange(span.start, span.stop) - start + 0.5) / length
        w[span, key] = rng.uniform(0.2, 1.0) * np.sin(np.pi * phase) ** 2
    return np.clip(w, 0.0, 1.0)


def motion_of(neutral: np.ndarray, deltas: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(T, V, 3) float32 absolute positions: neutral + Σ_k w_k B_k."""
    k = len(deltas)
    return (neutral[None] + (weights.astype(np.float32) @ deltas.reshape(k, -1)).reshape(len(weights), -1, 3)
            ).astype(np.float32)


FLIP_X = np.array([-1.0, 1.0, 1.0], dtype=np.float32)


def mirror_map(neutral: np.ndarray) -> np.ndarray:
    """(V,) for each vertex the vertex nearest its reflection across x = 0 (the ICT neutral is symmetric about
    x = 0 in its own frame: the median distance is 0 and 98.6 % of the map is its own inverse)."""
    from scipy.spatial import cKDTree

    return cKDTree(neutral).query(neutral * FLIP_X)[1]


def mirrored(field: np.ndarray, mirror: np.ndarray) -> np.ndarray:
    """A displacement field (…, V, 3) reflected across x = 0 through the mirror vertex map."""
    return field[..., mirror, :] * FLIP_X


def mirror_rig(neutral: np.ndarray, deltas: np.ndarray, names: list[str], pairs, directions) -> np.ndarray:
    """(K, V, 3) deltas of a rig whose right keys are exact mirror images of its left keys: each pair's (and each
    left/right direction pair's, jawLeft → jawRight) second key is the first one reflected; every other key is
    made mirror-symmetric (the mean of itself and its reflection)."""
    mirror = mirror_map(neutral)
    out = deltas.copy()
    done = set()
    for a, b in list(pairs) + [(names.index(left), names.index(right)) for left, right in directions]:
        out[b] = mirrored(deltas[a], mirror)
        done |= {a, b}
    for c in sorted(set(range(len(names))) - done):
        out[c] = 0.5 * (deltas[c] + mirrored(deltas[c], mirror))
    return out

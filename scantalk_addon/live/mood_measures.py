"""What the mood checks measure on a rig's geometry (numpy only): the lip gap, and whether moods are told apart.

Shared by bench/bench_moods.py and the tests so both measure the same thing:
* `lip_pair`: the upper and lower lip midline vertices of a rig, found from its own jawOpen key.
* `lip_gap`: the least distance between them per frame after applying weights (T, K) to the rig.
* `nearest_centroid`: each sample's nearest class centroid, for the separability of the presets.
"""

from __future__ import annotations

import numpy as np

from ..errors import LivelinessError


def lip_pair(neutral: np.ndarray, deltas: np.ndarray, names: list[str], candidates: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray]:
    """(upper, lower) vertex indices of the lips' midline, found from the rig's jawOpen: the midline vertices
    (|x| under 2 % of the head's width) near the lips' contact that the jaw carries little (upper lip, under 30 %
    of the most it carries one) or much (lower lip, over 70 %). The contact is the nearest such pair at rest;
    "near" is within 3 % of the head's height of it."""
    from ..solve.names import arkit_name

    jaw = [i for i, n in enumerate(names) if arkit_name(n) == "jawOpen"]
    if not jaw:
        raise LivelinessError("the rig has no jawOpen key to find its lips by")
    v = np.asarray(neutral, dtype=np.float64)
    size = v.max(0) - v.min(0)
    pool = np.arange(len(v)) if candidates is None else np.asarray(candidates)
    mid = pool[np.abs(v[pool, 0] - np.median(v[pool, 0])) < 0.02 * size[0]]
    moved = np.linalg.norm(deltas[jaw[0]][mid], axis=1)
    upper, lower = mid[(moved > 0) & (moved < 0.3 * moved.max())], mid[moved > 0.7 * moved.max()]
    rest = np.linalg.norm(v[upper][:, None] - v[lower][None], axis=2)
    i, j = np.unravel_index(int(np.argmin(rest)), rest.shape)
    contact = 0.5 * (v[upper[i]] + v[lower[j]])
    near = 0.03 * size[1]
    return (upper[np.linalg.norm(v[upper] - contact, axis=1) < near],
            lower[np.linalg.norm(v[lower] - contact, axis=1) < near])


def lip_gap(neutral: np.ndarray, deltas: np.ndarray, weights: np.ndarray,
            pair: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """(T,) the lip gap with `weights` (T, K) applied to the rig: the least distance between an upper and a
    lower lip midline vertex (so lips that press and slide still read as closed)."""
    up, lo = (np.asarray(p) for p in pair)
    idx = np.concatenate([up, lo])
    pos = np.asarray(neutral, dtype=np.float64)[idx][None] + np.einsum("tk,kvc->tvc", weights, deltas[:, idx])
    a, b = pos[:, :len(up)], pos[:, len(up):]
    return np.linalg.norm(a[:, :, None] - b[:, None], axis=3).min(axis=(1, 2))


def nearest_centroid(train: dict[str, np.ndarray], test: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """For each class of `test` ((N, D) samples), the class of the nearest centroid of `train` per sample."""
    labels = list(train)
    centroids = np.stack([np.asarray(train[c]).mean(axis=0) for c in labels])
    out = {}
    for c, x in test.items():
        d = np.linalg.norm(np.asarray(x)[:, None, :] - centroids[None], axis=2)
        out[c] = np.array(labels)[np.argmin(d, axis=1)]
    return out


def syllable_weights(speaking: np.ndarray, fps: float, names: list[str], rate_hz: float = 4.0,
                     closure_every_s: float = 0.75) -> np.ndarray:
    """(T, K) stand-in for a speech solve (the checks have no trained network): in speech the jaw opens and
    closes per syllable (jawOpen up to 0.35 at `rate_hz`) and every `closure_every_s` the lips close for a
    bilabial (/p b m/: jawOpen 0.08 with mouthClose 0.08 and mouthPress 0.2, three frames); in pauses, rest."""
    from ..solve.names import arkit_name

    n = len(speaking)
    t = np.arange(n) / fps
    col = {a: [i for i, nm in enumerate(names) if arkit_name(nm) == a] for a in
           ("jawOpen", "mouthClose", "mouthPressLeft", "mouthPressRight")}
    w = np.zeros((n, len(names)))
    talk = np.asarray(speaking, dtype=bool)
    jaw = 0.35 * (0.5 - 0.5 * np.cos(2 * np.pi * rate_hz * t)) * talk
    closing = talk & (np.floor(t / closure_every_s) != np.floor((t - 3 / fps) / closure_every_s))
    jaw[closing] = 0.08
    for i in col["jawOpen"]:
        w[:, i] = jaw
    for i in col["mouthClose"]:
        w[closing, i] = 0.08
    for i in col["mouthPressLeft"] + col["mouthPressRight"]:
        w[closing, i] = 0.2
    return w

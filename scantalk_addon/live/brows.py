"""Brow raises on pitch accents: browInnerUp and browOuterUp that lead the stressed word (numpy only).

Brows rise with F0 rises in about 71 % of cases and tend to come just before the pitch accent (Cavé et al.
1996; Gast 2023); eyebrow beats come mostly with a focal accent, not with every one (Ambrazaitis & House).
So not every accent gets a raise: each is drawn with a probability that grows with its F0 excursion over the
speaker's local baseline (audio/prosody.find_accents), SHARE on average and never more than MAX_SHARE of the
accents (the weakest drawn ones are dropped; when the draw picks none, the largest accent is taken, so a
short clip with accents is not left still), with at least REFRACTORY_S between two raises (brows that
flap on every word read as a tic). A raise peaks LEAD_S before the accent's F0 peak (drawn per raise) and
never in a speech pause: one that would is moved to where the speech starts again (still before the
accent). Its height grows with the excursion (HEIGHT x excursion / REFERENCE_ST, clipped, a little seeded
jitter), times the strength (0-2; 0 gives nothing). Shape: a smoothstep rise over RISE_S, a smoothstep
fall over FALL_S; RISE_S + FALL_S < REFRACTORY_S, so two raises never merge and each peak is where it was
put. browOuterUp moves OUTER_SHARE of browInnerUp.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..audio.prosody import Accents
from ..errors import LivelinessError

BROW_KEYS: tuple[str, ...] = ("browInnerUp", "browOuterUpLeft", "browOuterUpRight")
#: mean share of accents that get a raise, and the most there may be
SHARE = 0.3
MAX_SHARE = 0.4
#: the raise's peak comes this long before the accent's F0 peak (uniform in the range, seconds)
LEAD_S = (0.03, 0.20)
RISE_S = 0.25
FALL_S = 0.50
REFRACTORY_S = 1.0
#: peak browInnerUp at strength 1 for an accent REFERENCE_ST over the baseline; heights clipped to this range
HEIGHT = 0.35
REFERENCE_ST = 4.0
HEIGHT_RANGE = (0.4, 1.6)
JITTER = 0.1
OUTER_SHARE = 0.8
MAX_STRENGTH = 2.0


def check_strength(s: object, what: str) -> None:
    """LivelinessError unless `s` is a number from 0 to MAX_STRENGTH (the brows' and the nods' one rule)."""
    if isinstance(s, bool) or not isinstance(s, (int, float, np.floating)) or not (
            np.isfinite(s) and 0.0 <= s <= MAX_STRENGTH):
        raise LivelinessError(f"{what} strength must be a number from 0 to {MAX_STRENGTH:g}, got {s!r}")


@dataclass(frozen=True)
class BrowSettings:
    """How strong the raises are: 0 (none) to 2 (twice the default height)."""

    strength: float = 1.0

    def checked(self) -> BrowSettings:
        check_strength(self.strength, "brow")
        return self


@dataclass(frozen=True)
class Raises:
    """The raises placed: peak times (s), heights (browInnerUp), and the accent each belongs to."""

    peaks: np.ndarray
    heights: np.ndarray
    accent: np.ndarray  # (R,) index into the Accents


def choose_accents(accents: Accents, rng: np.random.Generator, share: float, max_share: float,
                   refractory_s: float) -> np.ndarray:
    """Indices (in time order) of the accents that get a movement: each drawn with a probability growing with
    its excursion (mean `share`), at least `refractory_s` apart (the larger wins), at most `max_share` of all."""
    n = len(accents)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    exc = np.asarray(accents.excursion_st, dtype=np.float64)
    p = np.clip(share * exc / max(exc.mean(), 1e-9), 0.0, 1.0)
    drawn = np.flatnonzero(rng.uniform(size=n) < p)
    kept: list[int] = []
    for i in drawn[np.argsort(-exc[drawn], kind="stable")]:
        if all(abs(accents.times[i] - accents.times[j]) >= refractory_s for j in kept):
            kept.append(int(i))
    most = int(np.floor(max_share * n))
    if not kept and most >= 1:  # a clip with accents moves at least once: on its largest accent
        kept = [int(np.argmax(exc))]
    kept = sorted(kept, key=lambda i: -exc[i])[:most]
    return np.array(sorted(kept), dtype=np.int64)


def place_raises(accents: Accents, rng: np.random.Generator, settings: BrowSettings,
                 pause: np.ndarray | None = None, fps: float = 30.0) -> Raises:
    """Which accents get a raise, when it peaks and how high; `pause` (T,) at `fps`: the speech pauses."""
    s = settings.checked()
    chosen = choose_accents(accents, rng, SHARE, MAX_SHARE, REFRACTORY_S)
    leads = rng.uniform(*LEAD_S, size=len(chosen))
    jitter = rng.uniform(1 - JITTER, 1 + JITTER, size=len(chosen))
    if s.strength == 0 or len(chosen) == 0:
        return Raises(np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.int64))
    times = accents.times[chosen] - leads
    if pause is not None and len(pause):
        times = np.array([_out_of_pause(t, a, pause, fps) for t, a in zip(times, accents.times[chosen])])
    scale = np.clip(accents.excursion_st[chosen] / REFERENCE_ST, *HEIGHT_RANGE)
    heights = np.minimum(1.0, HEIGHT * s.strength * scale * jitter)
    return Raises(times, heights, chosen)


def _out_of_pause(t: float, accent_t: float, pause: np.ndarray, fps: float) -> float:
    """`t`, or where the speech starts again after it if `t` is in a pause (not past the accent)."""
    i = int(round(t * fps))
    if i < 0 or i >= len(pause) or not pause[i]:
        return t
    j = i
    while j < len(pause) and pause[j]:
        j += 1
    return min(j / fps, accent_t)


def _ease(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def raise_curve(raises: Raises, n_frames: int, fps: float) -> np.ndarray:
    """(T,) browInnerUp weight per frame (frame i at i / fps)."""
    t = np.arange(n_frames) / fps
    out = np.zeros(n_frames)
    for peak, h in zip(raises.peaks, raises.heights):
        u = t - peak
        w = np.where(u < 0, _ease(1 + u / RISE_S), 1 - _ease(u / FALL_S)) * h
        np.maximum(out, w, out=out)
    return out


def brow_channels(raises: Raises, n_frames: int, fps: float) -> dict[str, np.ndarray]:
    """The ARKit brow channels of the raises: browInnerUp, browOuterUpLeft/Right."""
    inner = raise_curve(raises, n_frames, fps)
    outer = OUTER_SHARE * inner
    return {"browInnerUp": inner, "browOuterUpLeft": outer, "browOuterUpRight": outer.copy()}

"""Seeded blinks: when they start and the weight curve that drives the blink keys (numpy only).

ScanTalk's training sets hold no blinks, so a talking head stares. Audio2Face blinks every 3 s, Live2D's
auto-blink has a mean interval, a maximum deviation and closing / closed / opening periods; this does the
same on a jittered grid: blink k is due at offset + k x interval, moved by up to +- spread / 2 x interval
at random (so intervals range over interval x (1 +- spread)), or, when the audio has pauses, into the
nearest pause within MAX_SHIFT x interval of its grid point (people blink between phrases). Anchoring to
the grid rather than adding up random intervals keeps the mean interval on the setting: over n blinks it
is off by at most (spread / 2 + MAX_SHIFT) x 2 / (n - 1) of it, 6 % for a minute of 3.5 s blinks, where a
sum of random intervals wanders by 6 % per standard deviation. The grid and the jitter are drawn from the
seed alone, so the pauses never change how many blinks there are. Blinks never overlap (at least REST_S of
open eye between two) and one that cannot finish before the clip ends is not started: none is cut short.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import LivelinessError

#: a blink lands in a pause at most this share of the interval from its grid point
MAX_SHIFT = 0.5
#: open eye at least this long between two blinks
REST_S = 0.3
#: a blink starting in a pause starts this long after the pause begins (the last syllable has ended)
PAUSE_LEAD_S = 0.05


@dataclass(frozen=True)
class BlinkSettings:
    """Mean interval and its spread; the blink's closing, closed and opening times (s); peak weight."""

    interval_s: float = 3.5
    spread: float = 0.4
    closing_s: float = 0.1
    closed_s: float = 0.05
    opening_s: float = 0.2
    strength: float = 1.0
    in_pauses: bool = True

    @property
    def length_s(self) -> float:
        return self.closing_s + self.closed_s + self.opening_s

    def checked(self) -> BlinkSettings:
        for name in ("interval_s", "closing_s", "opening_s"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise LivelinessError(f"blink {name.replace('_s', '')} time must be a positive number of seconds, "
                                      f"got {value!r}")
        if not (np.isfinite(self.closed_s) and self.closed_s >= 0):
            raise LivelinessError(f"the blink's closed time must be 0 s or more, got {self.closed_s!r}")
        if not 0 <= self.spread < 1:
            raise LivelinessError(f"blink spread must be from 0 (regular) to below 1, got {self.spread!r}")
        if not 0 < self.strength <= 1:
            raise LivelinessError(f"blink strength must be above 0 and at most 1, got {self.strength!r}")
        shortest = (self.length_s + REST_S) / (1 - self.spread)
        if self.interval_s < shortest:
            raise LivelinessError(f"a blink interval of {self.interval_s:g} s leaves no open eye between blinks "
                                  f"of {self.length_s:g} s with a spread of {self.spread:g}; use at least "
                                  f"{shortest:.2f} s (people blink every 2 to 6 s)")
        return self


def blink_starts(duration_s: float, settings: BlinkSettings, rng: np.random.Generator,
                 pauses: list[tuple[float, float]] | None = None) -> np.ndarray:
    """Start times (s) of the blinks in a clip of `duration_s`; `pauses`: [start, end) times of speech pauses."""
    s = settings.checked()
    n = int(duration_s / s.interval_s) + 2
    grid = s.interval_s * (rng.uniform(0.3, 0.7) + np.arange(n))
    jittered = grid + s.interval_s * rng.uniform(-s.spread / 2, s.spread / 2, n)
    starts: list[float] = []
    for g, t in zip(grid, jittered):
        earliest = starts[-1] + s.length_s + REST_S if starts else 0.0
        if s.in_pauses and pauses:
            t = _into_pause(t, g, MAX_SHIFT * s.interval_s, s.length_s, pauses, earliest)
        t = max(t, earliest)
        if t > duration_s - s.length_s:
            break
        starts.append(float(t))
    return np.array(starts)


def _into_pause(t: float, grid: float, reach: float, length: float, pauses: list[tuple[float, float]],
                earliest: float) -> float:
    """The time in a pause nearest `t` within `reach` of the grid point (not before `earliest`), else `t`.
    A blink fits inside a pause long enough for it; in a shorter one it starts just after the pause begins."""
    best, best_shift = t, np.inf
    for a, b in pauses:
        lo = max(a + PAUSE_LEAD_S, earliest, grid - reach)
        hi = min(b - length if b - a >= length + PAUSE_LEAD_S else a + PAUSE_LEAD_S, grid + reach, b)
        if lo > hi:
            continue
        candidate = min(max(t, lo), hi)
        if abs(candidate - t) < best_shift:
            best, best_shift = candidate, abs(candidate - t)
    return best


def _ease(x: np.ndarray) -> np.ndarray:
    """0 -> 1 smoothly (smoothstep) on [0, 1]."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def blink_curve(starts: np.ndarray, n_frames: int, fps: float, settings: BlinkSettings) -> np.ndarray:
    """(T,) float64 blink weight per frame (frame i at i / fps): 0 open, `strength` closed."""
    s = settings.checked()
    t = np.arange(n_frames) / fps
    out = np.zeros(n_frames)
    for start in np.asarray(starts, dtype=np.float64):
        u = t - start
        w = np.where(u < s.closing_s, _ease(u / s.closing_s),
                     np.where(u < s.closing_s + s.closed_s, 1.0,
                              1.0 - _ease((u - s.closing_s - s.closed_s) / s.opening_s)))
        w[(u <= 0) | (u >= s.length_s)] = 0.0
        np.maximum(out, w, out=out)
    return out * s.strength

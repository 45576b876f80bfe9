"""Head nods on pitch accents, laid on the head motion's pitch (numpy only).

A stressed word often comes with a head beat (Ambrazaitis & House; Albrecht, Haber & Seidel drove the head
from pitch and power). The nods are the brows' kin (live/brows.choose_accents): each accent is drawn with a
probability growing with its F0 excursion (SHARE on average, MAX_SHARE at most, REFRACTORY_S apart). A nod
is a small dip of the head (pitch > 0 nods down, live/head_motion.py's axes) that peaks at the accent, moved
by up to DELAY_S (drawn per nod), a smoothstep down over DOWN_S and back up over UP_S, its depth DEGREES x
excursion / REFERENCE_ST (clipped) times the strength (0-2). The nods go on the head motion's pitch, so they
reach the object's delta rotation or the head bone in Blender and the Live Link `HeadPitch` column; the
head motion's own caps bound its noise, not the nods.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..audio.prosody import Accents
from .brows import MAX_STRENGTH as BROWS_MAX_STRENGTH
from .brows import check_strength, choose_accents

SHARE = 0.45
MAX_SHARE = 0.6
REFRACTORY_S = 0.8
#: the nod's deepest point relative to the accent's F0 peak (uniform in the range, seconds)
DELAY_S = (-0.08, 0.12)
DOWN_S = 0.15
UP_S = 0.35
DEGREES = 1.5
REFERENCE_ST = 4.0
DEPTH_RANGE = (0.5, 1.5)
MAX_STRENGTH = BROWS_MAX_STRENGTH  # one rule for both (brows.check_strength)


@dataclass(frozen=True)
class NodSettings:
    """How deep the nods are: 0 (none) to 2 (twice the default depth)."""

    strength: float = 1.0

    def checked(self) -> NodSettings:
        check_strength(self.strength, "nod")
        return self


@dataclass(frozen=True)
class Nods:
    """The nods placed: deepest-point times (s), depths (degrees), the accent each belongs to."""

    peaks: np.ndarray
    depths: np.ndarray
    accent: np.ndarray


def place_nods(accents: Accents, rng: np.random.Generator, settings: NodSettings) -> Nods:
    s = settings.checked()
    chosen = choose_accents(accents, rng, SHARE, MAX_SHARE, REFRACTORY_S)
    delays = rng.uniform(*DELAY_S, size=len(chosen))
    if s.strength == 0 or len(chosen) == 0:
        return Nods(np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.int64))
    depth = DEGREES * s.strength * np.clip(accents.excursion_st[chosen] / REFERENCE_ST, *DEPTH_RANGE)
    return Nods(accents.times[chosen] + delays, depth, chosen)


def _ease(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def nod_pitch(nods: Nods, n_frames: int, fps: float) -> np.ndarray:
    """(T,) degrees of pitch (> 0 down) per frame; nods never overlap (REFRACTORY_S > DOWN_S + UP_S)."""
    t = np.arange(n_frames) / fps
    out = np.zeros(n_frames)
    for peak, depth in zip(nods.peaks, nods.depths):
        u = t - peak
        out += np.where(u < 0, _ease(1 + u / DOWN_S), 1 - _ease(u / UP_S)) * depth
    return out

"""Speech-following head motion: slow pitch, yaw and roll that nod and turn with the voice (numpy only).

MetaHuman's audio solve moves the head by default; a head bolted still looks dead. Per axis a seeded
white noise is low-passed (a Gaussian of SMOOTH_S), then gated by the speech energy (audio/pauses.py:
0 in silence, up to 1 at the loud level): angle = energy x (noise - k), where k = sum(energy x noise) /
sum(energy) makes the clip's mean exactly zero without moving the silent frames (a plain mean subtraction
would tilt the head in every pause). The curve is then scaled so its largest excursion is the axis's
cap: never beyond it, and the head rests where the voice does. Degrees; pitch > 0 nods up, yaw > 0 turns
to the character's left, roll > 0 tilts it towards its left shoulder (as the caller maps the axes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import LivelinessError

#: standard deviation of the Gaussian low-pass, seconds: a nod lasts about a second
SMOOTH_S = 0.35


@dataclass(frozen=True)
class HeadSettings:
    """Caps (largest rotation, degrees) per axis."""

    pitch_deg: float = 3.0
    yaw_deg: float = 4.0
    roll_deg: float = 2.0

    def caps(self) -> np.ndarray:
        caps = np.array([self.pitch_deg, self.yaw_deg, self.roll_deg], dtype=np.float64)
        if not (np.isfinite(caps).all() and (caps >= 0).all() and (caps <= 30).all()):
            raise LivelinessError(f"head motion caps must be from 0 to 30 degrees, got pitch {self.pitch_deg!r}, "
                                  f"yaw {self.yaw_deg!r}, roll {self.roll_deg!r}")
        return caps


def _low_pass(noise: np.ndarray, sigma_frames: float) -> np.ndarray:
    """Each column convolved with a Gaussian (reflecting at the ends, so the clip's edges are not damped)."""
    radius = max(1, int(np.ceil(3 * sigma_frames)))
    kernel = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma_frames) ** 2)
    kernel /= kernel.sum()
    padded = np.pad(noise, ((radius, radius), (0, 0)), mode="reflect" if len(noise) > radius else "edge")
    return np.stack([np.convolve(padded[:, c], kernel, mode="valid") for c in range(noise.shape[1])], axis=1)


def head_rotation(energy: np.ndarray, fps: float, settings: HeadSettings, rng: np.random.Generator) -> np.ndarray:
    """(T, 3) float64 (pitch, yaw, roll) degrees per frame from the per-frame speech energy (T,) in [0, 1]."""
    caps = settings.caps()
    e = np.asarray(energy, dtype=np.float64)
    if e.ndim != 1 or not np.isfinite(e).all() or (e < 0).any():
        raise LivelinessError("head motion needs a finite, non-negative energy per frame (audio/pauses.find_speech)")
    noise = _low_pass(rng.standard_normal((len(e), 3)), SMOOTH_S * fps)
    total = e.sum()
    if total <= 0:
        return np.zeros((len(e), 3))  # no speech: the head rests
    angle = e[:, None] * (noise - (e[:, None] * noise).sum(axis=0) / total)
    peak = np.abs(angle).max(axis=0)
    return angle * np.where(peak > 0, caps / np.where(peak > 0, peak, 1.0), 0.0)

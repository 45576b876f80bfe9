"""Motion controls: how much, how smooth, how early, and how the clip starts and ends.

The network gives one displacement per vertex per output frame. Artists tune that motion with
four controls, applied in this order to the displacements (T, V, 3), before they are added to
the rest mesh:

* ``strength``  — scale (0..2, region.check_strength; the pipeline multiplies it into the region
  weights, so this module applies it only when called on its own).
* ``smoothing`` — a Gaussian filter along time whose full width at half maximum is this many
  output frames (0 = off). It is symmetric, so zero-phase: the lips do not lag the sound. The
  clip's ends are held (``mode="nearest"``), so the first and last frames do not shrink toward 0.
* ``offset``    — shift the animation against the sound by whole frames; negative = the mouth
  moves earlier (lip sync is usually judged best a frame or two early). Frames shifted in from
  outside the clip are the rest pose (zero displacement); the frame count is unchanged.
* ``blend_frames`` — ease in from the rest pose over the first N frames and out to it over the
  last N (smoothstep, so the motion starts and stops without a jerk): frame 0 and frame T-1 are
  the rest pose; frame N is the full motion.

The defaults (1, 0, 0, 0) return the input array itself, untouched: the network output bit for bit.
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass, replace

import numpy as np

from .errors import MotionError
from .region import check_strength

SMOOTHING_MAX = 30.0  # frames (1 s at 30 fps): wider blurs the speech away
OFFSET_MAX = 300  # frames (10 s at 30 fps) either way
BLEND_MAX = 300  # frames
_FWHM_PER_SIGMA = 2.0 * math.sqrt(2.0 * math.log(2.0))  # 2.3548


def _whole(name: str, value: object, hi: int, lo: int) -> int:
    """`value` as an int in lo..hi; integral floats (2.0) are accepted, 1.5 is not."""
    try:
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        out = operator.index(value)  # type: ignore[arg-type]
    except TypeError:
        raise MotionError(f"{name} must be a whole number of frames, got {value!r}") from None
    if isinstance(value, bool) or not lo <= out <= hi:
        raise MotionError(f"{name} must be a whole number of frames from {lo} to {hi}, got {value!r}")
    return int(out)


@dataclass(frozen=True)
class MotionControls:
    """Validated motion controls; the defaults reproduce the network output exactly."""

    strength: float = 1.0
    smoothing: float = 0.0  # frames, FWHM of the temporal Gaussian; 0 = off
    offset: int = 0  # frames; negative = earlier
    blend_frames: int = 0  # frames of ease-in and ease-out

    def __post_init__(self) -> None:
        object.__setattr__(self, "strength", check_strength(self.strength))
        try:
            smoothing = float(self.smoothing)
        except (TypeError, ValueError):
            raise MotionError(f"smoothing must be a number of frames from 0 to {SMOOTHING_MAX:g}, "
                              f"got {self.smoothing!r}") from None
        if not 0.0 <= smoothing <= SMOOTHING_MAX:  # also refuses NaN
            raise MotionError(f"smoothing must be from 0 (off) to {SMOOTHING_MAX:g} frames, got {smoothing:g}")
        object.__setattr__(self, "smoothing", smoothing)
        object.__setattr__(self, "offset", _whole("offset", self.offset, OFFSET_MAX, -OFFSET_MAX))
        object.__setattr__(self, "blend_frames", _whole("blend_frames", self.blend_frames, BLEND_MAX, 0))

    @property
    def is_default(self) -> bool:
        """True when `apply_motion` would return its input unchanged."""
        return self.strength == 1.0 and self.is_timing_default

    @property
    def is_timing_default(self) -> bool:
        """True when smoothing, offset and blending are all off (strength aside)."""
        return self.smoothing == 0.0 and self.offset == 0 and self.blend_frames == 0

    def timing_only(self) -> MotionControls:
        """These controls with strength 1 (for callers that scale the motion themselves)."""
        return replace(self, strength=1.0)


def blend_envelope(n_frames: int, blend_frames: int) -> np.ndarray:
    """(T,) float32 weights: smoothstep from 0 at frame 0 to 1 at frame N, and back to 0 at frame T-1.

    With 2N > T-1 the ramps meet and the envelope peaks below 1 (a very short clip never reaches
    full motion rather than jumping).
    """
    t = np.arange(n_frames, dtype=np.float64)
    if blend_frames <= 0:
        return np.ones(n_frames, dtype=np.float32)
    x = np.clip(np.minimum(t, (n_frames - 1) - t) / blend_frames, 0.0, 1.0)
    return (x * x * (3.0 - 2.0 * x)).astype(np.float32)


def apply_motion(displacements: np.ndarray, controls: MotionControls | None = None) -> np.ndarray:
    """Apply `controls` to displacements (T, V, 3) float32 along T; returns (T, V, 3) float32.

    With default controls (or None) the input array itself is returned (no copy, no arithmetic).
    Otherwise the input is not modified.
    """
    disp = np.asarray(displacements)
    if disp.ndim != 3 or disp.shape[2] != 3:
        raise ValueError(f"displacements must be a (T, V, 3) array, got shape {disp.shape}")
    if controls is None or controls.is_default:
        return displacements if isinstance(displacements, np.ndarray) else disp
    out = disp.astype(np.float32, copy=True)
    n = out.shape[0]
    if controls.strength != 1.0:
        out *= np.float32(controls.strength)
    if controls.smoothing > 0.0 and n > 1:
        from scipy.ndimage import gaussian_filter1d  # lazy: only smoothing needs it

        sigma = controls.smoothing / _FWHM_PER_SIGMA
        out = gaussian_filter1d(out, sigma, axis=0, mode="nearest", truncate=4.0).astype(np.float32, copy=False)
    if controls.offset:
        shifted = np.zeros_like(out)
        k = controls.offset
        if abs(k) < n:  # out[t] = disp[t - k]; -k = how many frames earlier
            if k > 0:
                shifted[k:] = out[: n - k]
            else:
                shifted[: n + k] = out[-k:]
        out = shifted
    if controls.blend_frames:
        out *= blend_envelope(n, controls.blend_frames)[:, None, None]
    return out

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
from typing import Callable

import numpy as np

from ..errors import MotionError
from ..mesh.region import check_strength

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


class MotionStream:
    """`apply_motion` for a clip that arrives a run of frames at a time, in order: bounded memory.

    `push(d)` hands over the next displacements (n, V, 3) float32 (frames [pushed, pushed + n));
    `close()` follows the last. `emit(start, out)` receives the result in order, as runs of
    output frames: exactly the values ``apply_motion(whole clip, controls)[start:start + len(out)]``
    would hold, bit for bit. Smoothing is a per-frame weighted sum over the frames within its radius
    (``int(4 sigma + 0.5)``, scipy's), so a run is computed once the frames a radius beyond it have
    arrived, from a window that holds all of its neighbours (the clip's own ends are held as
    `apply_motion` holds them); at most about two radii plus `min_run` frames are kept. The offset
    is a shift of the frame index (the rest pose, zeros, shifted in), blending a per-frame factor.
    """

    def __init__(self, controls: MotionControls | None, n_frames: int, frame_shape: tuple[int, ...],
                 emit: Callable[[int, np.ndarray], None], min_run: int = 64) -> None:
        self.controls = controls if controls is not None else MotionControls()
        self.n = int(n_frames)
        self.frame_shape = tuple(frame_shape)
        self.emit = emit
        self.min_run = max(1, int(min_run))
        c = self.controls
        self._env = blend_envelope(self.n, c.blend_frames) if c.blend_frames else None
        self._sigma = c.smoothing / _FWHM_PER_SIGMA if c.smoothing > 0.0 and self.n > 1 else None
        # one frame beyond scipy's radius: a wider window changes nothing inside it
        self._radius = int(4.0 * self._sigma + 0.5) + 1 if self._sigma is not None else 0
        self._buf = np.empty((0,) + self.frame_shape, dtype=np.float32)  # frames [_buf_lo, _pushed)
        self._buf_lo = 0
        self._pushed = 0
        self._smoothed = 0  # frames [0, _smoothed) of the smoothed clip are done
        self._out = 0  # output frames [0, _out) emitted

    def push(self, disp: np.ndarray) -> None:
        d = np.asarray(disp)
        if d.shape[1:] != self.frame_shape or self._pushed + d.shape[0] > self.n:
            raise ValueError(f"expected frames of shape {self.frame_shape}, at most {self.n} in all; "
                             f"got {d.shape} after {self._pushed}")
        if self.controls.strength != 1.0:
            d = d.astype(np.float32) * np.float32(self.controls.strength)
        start = self._pushed
        self._pushed += d.shape[0]
        if self._sigma is None:
            self._shifted(start, d)
            return
        self._buf = np.concatenate([self._buf, d.astype(np.float32, copy=False)])
        self._smooth()

    def close(self) -> None:
        if self._pushed != self.n:
            raise ValueError(f"the clip has {self.n} frames but {self._pushed} were pushed")
        if self._sigma is not None:
            self._smooth()
        self._zeros_until(self.n)

    def _smooth(self) -> None:
        from scipy.ndimage import gaussian_filter1d

        r = self._radius
        limit = self.n if self._pushed == self.n else self._pushed - r
        if limit <= self._smoothed or (limit < self.n and limit - self._smoothed < self.min_run):
            return
        lo = max(0, self._smoothed - r)
        hi = min(self.n, limit + r)
        window = self._buf[lo - self._buf_lo:hi - self._buf_lo]
        out = gaussian_filter1d(window, self._sigma, axis=0, mode="nearest", truncate=4.0)
        self._shifted(self._smoothed, out[self._smoothed - lo:limit - lo].astype(np.float32, copy=False))
        self._smoothed = limit
        keep = max(0, limit - r)
        self._buf = self._buf[keep - self._buf_lo:].copy()
        self._buf_lo = keep

    def _shifted(self, start: int, run: np.ndarray) -> None:
        """Frames [start, start + len(run)) of the smoothed clip → output frames shifted by the offset."""
        k = self.controls.offset
        a, b = max(start + k, 0), min(start + len(run) + k, self.n)
        if b <= a:
            return
        self._zeros_until(a)
        self._send(a, run[a - k - start:b - k - start])

    def _zeros_until(self, t: int) -> None:
        while self._out < t:
            self._send(self._out, np.zeros((min(t - self._out, self.min_run),) + self.frame_shape, np.float32))

    def _send(self, start: int, run: np.ndarray) -> None:
        assert start == self._out, (start, self._out)
        if self._env is not None:
            run = run * self._env[start:start + len(run), None, None]
        self._out += len(run)
        self.emit(start, run)

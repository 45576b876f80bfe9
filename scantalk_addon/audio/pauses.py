"""Where the speech pauses are and how loud the voice is, per animation frame (numpy only).

Blinks are placed in the pauses (people blink between phrases more than inside them) and the head moves
with the voice's energy and rests in silence, so both need the waveform reduced to one number per frame.
The level is judged against the clip itself, not an absolute dB: a quiet recording has pauses too. Per
frame the RMS over a window of one frame's length (at least 20 ms) is taken in dB; the clip's floor and
its loud level are its 5th and 95th percentiles, and a frame is silent below FLOOR + PAUSE_SHARE of the way
to the loud level. A clip whose loud and quiet frames differ by less than MIN_RANGE_DB has no pauses
(continuous noise or continuous speech). Silent runs shorter than MIN_PAUSE_S are gaps between syllables,
not pauses. The energy is smoothed over ENERGY_SMOOTH_S (it follows phrases, not syllables) and fades out
at a pause's edges.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import AudioError

SAMPLE_RATE = 16_000
#: a frame is silent below floor + this share of the way from the floor to the loud level (in dB)
PAUSE_SHARE = 0.35
#: less than this between the clip's quiet and loud frames: no pause can be told from speech
MIN_RANGE_DB = 12.0
#: silent runs shorter than this are gaps between syllables
MIN_PAUSE_S = 0.2
#: the energy curve is smoothed over this long (a moving average), so it follows phrases, not syllables
ENERGY_SMOOTH_S = 0.3


@dataclass(frozen=True)
class Speech:
    """Per frame (T,): `pause` True in a speech pause; `energy` in [0, 1], 0 in silence, 1 at the loud level."""

    fps: float
    pause: np.ndarray
    energy: np.ndarray

    @property
    def n_frames(self) -> int:
        return len(self.pause)


def frame_levels_db(samples: np.ndarray, fps: float, n_frames: int | None = None,
                    rate: int = SAMPLE_RATE) -> np.ndarray:
    """(T,) RMS level in dB of the window around each frame i (at i / fps); frames past the end are silent."""
    x = _checked(samples, fps)
    if n_frames is None:
        n_frames = max(1, int(np.ceil(len(x) / rate * fps)))
    half = max(int(rate / fps / 2), int(0.01 * rate))
    centres = np.round(np.arange(n_frames) * rate / fps).astype(np.int64)
    csum = np.concatenate([[0.0], np.cumsum(x * x)])
    lo = np.clip(centres - half, 0, len(x))
    hi = np.clip(centres + half, 0, len(x))
    power = (csum[hi] - csum[lo]) / np.maximum(hi - lo, 1)
    return 10.0 * np.log10(np.maximum(power, 1e-12))


def find_speech(samples: np.ndarray, fps: float, n_frames: int | None = None, rate: int = SAMPLE_RATE) -> Speech:
    """The pauses and the energy of a mono waveform (any scale; 16 kHz unless `rate` says), at `fps`."""
    level = frame_levels_db(samples, fps, n_frames, rate)
    floor, loud = np.percentile(level, 5), np.percentile(level, 95)
    if loud - floor < MIN_RANGE_DB:
        # no pause can be told apart: all speech (energy 1) unless the clip is digital silence
        silent = bool(loud <= -100.0)
        return Speech(fps, np.full(len(level), silent), np.full(len(level), 0.0 if silent else 1.0))
    threshold = floor + PAUSE_SHARE * (loud - floor)
    pause = _drop_short_runs(level < threshold, max(1, int(round(MIN_PAUSE_S * fps))))
    raw = np.clip((level - threshold) / (loud - threshold), 0.0, 1.0)
    raw[pause] = 0.0
    width = max(1, int(round(ENERGY_SMOOTH_S * fps)))
    # times the smoothed speech mask: the energy still fades smoothly into a pause, but twice as fast
    # (quadratically), so what moves with it comes to rest early in the pause
    return Speech(fps, pause, _moving_average(raw, width) * _moving_average((~pause).astype(np.float64), width))


def pause_runs(pause: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) frame ranges of the True runs of a (T,) bool mask."""
    p = np.concatenate([[False], np.asarray(pause, dtype=bool), [False]])
    edges = np.flatnonzero(p[1:] != p[:-1])
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]


def _drop_short_runs(mask: np.ndarray, shortest: int) -> np.ndarray:
    out = mask.copy()
    for a, b in pause_runs(mask):
        if b - a < shortest:
            out[a:b] = False
    return out


def _moving_average(x: np.ndarray, width: int) -> np.ndarray:
    if width <= 1:
        return x.copy()
    kernel = np.ones(width) / width
    padded = np.pad(x, (width // 2, width - 1 - width // 2), mode="edge")
    return np.convolve(padded, kernel, mode="valid")


def _checked(samples: np.ndarray, fps: float) -> np.ndarray:
    x = np.asarray(samples, dtype=np.float64)
    if x.ndim != 1 or len(x) == 0:
        raise AudioError(f"finding speech pauses needs a mono waveform (N,) with samples, got shape {x.shape}")
    if not np.isfinite(x).all():
        raise AudioError("the waveform has NaN or infinite samples; re-export the audio")
    if not (np.isfinite(fps) and fps > 0):
        raise AudioError(f"the frame rate must be a positive number, got {fps!r}")
    return x

"""Pitch (F0) and energy of the speech, and its pitch accents.

Brows rise and heads nod on the words a speaker stresses, and a stressed word carries a pitch accent: an F0
peak well above the speaker's local baseline. This module finds them; live/brows.py and live/nods.py turn
them into motion.

Pitch is Praat's autocorrelation tracker (Boersma 1993, "To Pitch (ac)...") through praat-parselmouth, the
phonetics field's own tool, with Praat's standard settings: 10 ms steps, 60-500 Hz, 3-period windows, its
voicing and path-finder costs. Why Praat and not our own YIN, WORLD (pyworld) or librosa's pYIN:
docs/liveliness.md ("Which pitch tracker") has the side-by-side comparison; in short, it is the most accurate
on a voice with a known F0 track, as cheap as numpy YIN, and has wheels for every platform and Python line
the extension builds (pyworld has none for Linux or macOS; pYIN costs 90x more). parselmouth is imported
where the pitch is tracked, in the worker, so Blender's own process (which imports live/) never loads it.
Praat's frames are centred in the sound, so the clip is padded with half a window of zeros at each end
(Praat's frames then cover the whole clip) and its F0 is read onto our frames j x HOP_S: where both
neighbouring Praat frames are voiced, interpolated in log F0; else the nearer one's. A frame is voiced where
Praat says so and the frame is loud enough (ENERGY_RANGE_DB below the clip's loud level at most).
**Energy** is our own: the RMS level in dB of WINDOW_S around each frame.

Accents: on the voiced frames F0 in semitones (re 100 Hz), smoothed over SMOOTH_S; the speaker's local
baseline is the BASELINE_PERCENTILE-th percentile of the voiced semitones within ±BASELINE_S; an accent is
a local maximum over ±PEAK_HALF_S, on a voiced frame within ±PEAK_HALF_S of a level within
ACCENT_ENERGY_DB of the clip's loud level (the stressed syllable), at least MIN_EXCURSION_ST above the
baseline, at least MIN_GAP_S after the previous one (the larger wins).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np

from ..errors import AudioError
from .pauses import pause_runs

SAMPLE_RATE = 16_000
#: frames every 10 ms; the level is the RMS of the 40 ms around each (two periods of the lowest voice, 60 Hz)
HOP_S = 0.010
WINDOW_S = 0.040
F0_MIN_HZ = 60.0
F0_MAX_HZ = 500.0
#: Praat's autocorrelation window is this many periods of the lowest pitch (its "To Pitch (ac)" default)
PRAAT_PERIODS_PER_WINDOW = 3.0
#: a frame more than this below the clip's loud level (95th percentile, dB) is not voiced
ENERGY_RANGE_DB = 30.0
#: below this (dB of the samples' own scale) a frame is digital silence, however quiet the clip
DIGITAL_SILENCE_DB = -100.0
#: accents: smoothing of the semitone contour, the baseline's half window and percentile
SMOOTH_S = 0.05
BASELINE_S = 1.0
BASELINE_PERCENTILE = 30.0
#: a peak is the largest within ±PEAK_HALF_S, at least MIN_EXCURSION_ST over the baseline
PEAK_HALF_S = 0.12
MIN_EXCURSION_ST = 1.5
MIN_GAP_S = 0.25
#: an accent's frame is within this of the clip's loud level (a stressed syllable is loud)
ACCENT_ENERGY_DB = 15.0


@dataclass(frozen=True)
class Prosody:
    """Per analysis frame (N,), frame j at j x hop_s: F0 in Hz (0 where unvoiced), voiced, level in dB."""

    hop_s: float
    f0_hz: np.ndarray
    voiced: np.ndarray
    level_db: np.ndarray

    @property
    def times(self) -> np.ndarray:
        return np.arange(len(self.f0_hz)) * self.hop_s

    def semitones(self) -> np.ndarray:
        """(N,) F0 in semitones re 100 Hz, NaN where unvoiced."""
        out = np.full(len(self.f0_hz), np.nan)
        out[self.voiced] = 12.0 * np.log2(self.f0_hz[self.voiced] / 100.0)
        return out


@dataclass(frozen=True)
class Accents:
    """Pitch accents: F0 peak times (s), their excursion over the local baseline (semitones), F0 at the peak."""

    times: np.ndarray
    excursion_st: np.ndarray
    f0_hz: np.ndarray

    def __len__(self) -> int:
        return len(self.times)


def _checked(samples: np.ndarray, rate: int) -> np.ndarray:
    x = np.asarray(samples, dtype=np.float64)
    if x.ndim != 1 or len(x) == 0:
        raise AudioError(f"pitch tracking needs a mono waveform (N,) with samples, got shape {x.shape}")
    if not np.isfinite(x).all():
        raise AudioError("the waveform has NaN or infinite samples; re-export the audio")
    if not (isinstance(rate, (int, np.integer)) and rate >= 8000):
        raise AudioError(f"pitch tracking needs a sample rate of at least 8000 Hz, got {rate!r}")
    return x


def track_pitch(samples: np.ndarray, rate: int = SAMPLE_RATE, f0_min: float = F0_MIN_HZ,
                f0_max: float = F0_MAX_HZ) -> Prosody:
    """F0 and level of a mono waveform (any scale), every HOP_S; see the module docstring."""
    x = _checked(samples, rate)
    if not 20.0 <= f0_min < f0_max <= rate / 4:
        raise AudioError(f"the pitch range must satisfy 20 Hz <= min < max <= {rate / 4:g} Hz, got {f0_min}-{f0_max}")
    n = max(1, int(np.ceil(len(x) / rate / HOP_S)))
    level = _frame_levels(x, rate, n)
    f0 = _praat_f0(x, rate, n, f0_min, f0_max)
    voiced = (f0 > 0) & (level > np.percentile(level, 95) - ENERGY_RANGE_DB) & (level > DIGITAL_SILENCE_DB)
    return Prosody(HOP_S, np.where(voiced, f0, 0.0), voiced, level)


def _frame_levels(x: np.ndarray, rate: int, n: int) -> np.ndarray:
    """(n,) RMS level in dB of the WINDOW_S centred on each frame j x HOP_S (zeros beyond the clip)."""
    win = int(round(WINDOW_S * rate))
    starts = np.round(np.arange(n) * HOP_S * rate).astype(np.int64)  # exact at any rate: no drift
    padded = np.zeros(max(int(starts[-1]) + win, win // 2 + len(x)))
    padded[win // 2:win // 2 + len(x)] = x
    csum = np.concatenate([[0.0], np.cumsum(padded * padded)])
    return 10.0 * np.log10(np.maximum((csum[starts + win] - csum[starts]) / win, 1e-12))


def _praat_f0(x: np.ndarray, rate: int, n: int, f0_min: float, f0_max: float) -> np.ndarray:
    """(n,) Praat's F0 (Hz, 0 where unvoiced) read onto the frames j x HOP_S; see the module docstring."""
    try:
        import parselmouth  # here, not at import: the worker tracks pitch; Blender's process imports live/ only
    except ImportError:  # an Engine Python set up without it (the extension bundles it)
        raise AudioError(f"pitch tracking (brows, nods) needs praat-parselmouth, which {sys.executable} lacks: "
                         "install it there with `python -m pip install praat-parselmouth==0.4.7`") from None

    pad = int(np.ceil(PRAAT_PERIODS_PER_WINDOW / 2 / f0_min * rate)) + 1  # half a window: frames cover the clip
    sound = parselmouth.Sound(np.concatenate([np.zeros(pad), x, np.zeros(pad)]), sampling_frequency=float(rate))
    pitch = sound.to_pitch_ac(time_step=HOP_S, pitch_floor=f0_min, pitch_ceiling=f0_max)
    f = np.nan_to_num(np.asarray(pitch.selected_array["frequency"], dtype=np.float64))
    pos = (np.arange(n) * HOP_S + pad / rate - pitch.x1) / pitch.dx  # our frames in Praat's frame numbers
    lo = np.clip(np.floor(pos).astype(np.int64), 0, len(f) - 1)
    hi = np.minimum(lo + 1, len(f) - 1)
    frac = np.clip(pos - lo, 0.0, 1.0)
    both = (f[lo] > 0) & (f[hi] > 0)
    log_f = (1.0 - frac) * np.log(np.where(both, f[lo], 1.0)) + frac * np.log(np.where(both, f[hi], 1.0))
    return np.where(both, np.exp(log_f), np.where(frac < 0.5, f[lo], f[hi]))


def _smooth_voiced(st: np.ndarray, width: int) -> np.ndarray:
    """A moving average within each voiced run (NaN stays NaN; never across a gap)."""
    out = st.copy()
    if width <= 1:
        return out
    for a, b in pause_runs(np.isfinite(st)):
        seg = st[a:b]
        k = min(width, b - a)
        pad = np.pad(seg, (k // 2, k - 1 - k // 2), mode="edge")
        out[a:b] = np.convolve(pad, np.ones(k) / k, mode="valid")
    return out


def local_baseline(st: np.ndarray, hop_s: float) -> np.ndarray:
    """(N,) the BASELINE_PERCENTILE-th percentile of the voiced semitones within ±BASELINE_S (NaN: none)."""
    half = max(1, int(round(BASELINE_S / hop_s)))
    padded = np.pad(st, half, constant_values=np.nan)
    windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * half + 1)[::1]
    step = max(1, half // 10)  # the baseline moves slowly: evaluate every `step` frames, hold between
    idx = np.arange(0, len(st), step)
    vals = np.full(len(idx), np.nan)
    sub = windows[idx]
    ok = np.isfinite(sub).any(axis=1)
    if ok.any():
        vals[ok] = np.nanpercentile(sub[ok], BASELINE_PERCENTILE, axis=1)
    return np.repeat(vals, step)[:len(st)]


def find_accents(prosody: Prosody) -> Accents:
    """The pitch accents of a tracked clip; see the module docstring."""
    hop = prosody.hop_s
    st = _smooth_voiced(prosody.semitones(), max(1, int(round(SMOOTH_S / hop))))
    base = local_baseline(st, hop)
    excursion = st - base
    loud = np.percentile(prosody.level_db, 95)
    half = max(1, int(round(PEAK_HALF_S / hop)))
    # the syllable around the peak is loud (an F0 peak may come late in it, where the level already falls)
    near_level = np.lib.stride_tricks.sliding_window_view(
        np.pad(prosody.level_db, half, mode="edge"), 2 * half + 1).max(axis=1)
    ok = np.isfinite(excursion) & (excursion >= MIN_EXCURSION_ST) & (near_level >= loud - ACCENT_ENERGY_DB)
    filled = np.where(np.isfinite(st), st, -np.inf)
    padded = np.pad(filled, half, constant_values=-np.inf)
    local_max = np.lib.stride_tricks.sliding_window_view(padded, 2 * half + 1).max(axis=1)
    peaks = np.flatnonzero(ok & (filled >= local_max))
    # at most one per MIN_GAP_S: the larger excursion wins (greedy, largest first)
    order = peaks[np.argsort(-excursion[peaks], kind="stable")]
    gap = MIN_GAP_S / hop
    kept: list[int] = []
    for p in order:
        if all(abs(p - q) >= gap for q in kept):
            kept.append(int(p))
    kept.sort()
    idx = np.array(kept, dtype=np.int64)
    return Accents(times=idx * hop, excursion_st=excursion[idx] if len(idx) else np.zeros(0),
                   f0_hz=prosody.f0_hz[idx] if len(idx) else np.zeros(0))

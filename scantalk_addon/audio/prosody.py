"""Pitch (F0) and energy of the speech, and its pitch accents (numpy only).

Brows rise and heads nod on the words a speaker stresses, and a stressed word carries a pitch accent: an F0
peak well above the speaker's local baseline. This module finds them; live/brows.py and live/nods.py turn
them into motion.

Pitch is YIN (de Cheveigné & Kawahara 2002): per analysis frame (HOP_S apart, WINDOW_S long) the difference
function d(τ) of the signal with itself shifted by τ, computed for every frame at once through one FFT,
then its cumulative-mean normalised form d'(τ); the period is the first τ where d' dips below YIN_THRESHOLD,
refined to the bottom of that dip and by a parabola through it. A frame is voiced where that dip is below
VOICED_THRESHOLD and the frame is loud enough (ENERGY_RANGE_DB below the clip's loud level at most). Single
voiced frames and one-frame octave jumps are cleaned by a 5-frame median within each voiced run.
Why our own and not Praat (praat-parselmouth), WORLD (pyworld) or librosa's pYIN: docs/liveliness.md
("Prosody") has the side-by-side comparison; in short, on a synthetic voice with a known F0 track this is as
accurate as Praat, 40x cheaper than pYIN, needs no 9-10 MB wheel per platform in the extension (pyworld has
no Linux or macOS wheels at all) and keeps the live/ room importable in Blender's own process.

Accents: on the voiced frames F0 in semitones (re 100 Hz), smoothed over SMOOTH_S; the speaker's local
baseline is the BASELINE_PERCENTILE-th percentile of the voiced semitones within ±BASELINE_S; an accent is
a local maximum over ±PEAK_HALF_S, on a voiced frame within ±PEAK_HALF_S of a level within
ACCENT_ENERGY_DB of the clip's loud level (the stressed syllable), at least MIN_EXCURSION_ST above the baseline, at least MIN_GAP_S after the previous one (the
larger wins).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import AudioError

SAMPLE_RATE = 16_000
#: the pitch is searched at 8 kHz (F0 and its first harmonics lie far below 4 kHz): half the work of 16 kHz
ANALYSIS_RATE = 8_000
#: analysis frames every 10 ms, each 40 ms long (two periods of the lowest voice, 60 Hz, fit in it with room)
HOP_S = 0.010
WINDOW_S = 0.040
F0_MIN_HZ = 60.0
F0_MAX_HZ = 500.0
#: YIN's absolute threshold on d'(τ): the first dip below it is the period
YIN_THRESHOLD = 0.15
#: a frame is voiced where its best dip is below this (aperiodic frames stay near 1)
VOICED_THRESHOLD = 0.25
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
    if not 20.0 <= f0_min < f0_max <= ANALYSIS_RATE / 4:
        raise AudioError(f"the pitch range must satisfy 20 Hz <= min < max <= {ANALYSIS_RATE / 4:g} Hz, "
                         f"got {f0_min}-{f0_max}")
    n = max(1, int(np.ceil(len(x) / rate / HOP_S)))
    x = _resampled(x, rate, ANALYSIS_RATE)
    rate = ANALYSIS_RATE
    hop, win = int(round(HOP_S * rate)), int(round(WINDOW_S * rate))
    tau_min, tau_max = int(np.floor(rate / f0_max)), int(np.ceil(rate / f0_min))
    span = win + tau_max + 1
    # frame j covers samples [j*hop - win/2, j*hop - win/2 + span): centred on j*hop
    padded = np.concatenate([np.zeros(win // 2), x, np.zeros(span + hop)])
    frames_all = np.lib.stride_tricks.sliding_window_view(padded, span)[::hop][:n]
    csum = np.concatenate([[0.0], np.cumsum(padded * padded)])
    starts = np.arange(len(frames_all)) * hop
    level = 10.0 * np.log10(np.maximum((csum[starts + win] - csum[starts]) / win, 1e-12))
    if len(level) < n:
        level = np.concatenate([level, np.full(n - len(level), -120.0)])
    loud = np.percentile(level, 95)
    # only frames loud enough to be voiced are searched (the pauses cost nothing)
    loud_enough = np.flatnonzero((level[:len(frames_all)] > loud - ENERGY_RANGE_DB)
                                 & (level[:len(frames_all)] > DIGITAL_SILENCE_DB))
    period, best = np.zeros(n), np.ones(n)
    for chunk in np.array_split(loud_enough, max(1, len(loud_enough) // 2048)):
        if len(chunk):
            period[chunk], best[chunk] = _yin(frames_all[chunk], win, tau_min, tau_max)
    voiced = (best < VOICED_THRESHOLD) & (level > loud - ENERGY_RANGE_DB) & (level > DIGITAL_SILENCE_DB) & (period > 0)
    f0 = np.where(voiced, rate / np.where(period > 0, period, 1.0), 0.0)
    f0, voiced = _clean(f0, voiced)
    return Prosody(HOP_S, f0, voiced, level)


def _resampled(x: np.ndarray, rate: int, to: int) -> np.ndarray:
    """`x` at `to` Hz (band-limited, through the FFT); unchanged when it already is."""
    if rate == to:
        return x
    m = max(1, int(round(len(x) * to / rate)))
    spectrum = np.fft.rfft(x)
    keep = min(len(spectrum), m // 2 + 1)
    return np.fft.irfft(spectrum[:keep], m) * (m / len(x))


def _yin(frames: np.ndarray, win: int, tau_min: int, tau_max: int) -> tuple[np.ndarray, np.ndarray]:
    """(period in samples, d' there) of each frame (M, win + tau_max + 1), through one FFT for all."""
    frames = frames - frames[:, :win].mean(axis=1, keepdims=True)
    span = frames.shape[1]
    size = 1 << int(np.ceil(np.log2(span + win)))
    head = np.fft.rfft(frames[:, :win], size)
    whole = np.fft.rfft(frames, size)
    cross = np.fft.irfft(np.conj(head) * whole, size)[:, :tau_max + 1]  # r(τ) = Σ_j x_j x_{j+τ}, j < win
    sq = np.concatenate([np.zeros((len(frames), 1)), np.cumsum(frames * frames, axis=1)], axis=1)
    taus = np.arange(tau_max + 1)
    energy_tau = sq[:, taus + win] - sq[:, taus]
    d = np.maximum(sq[:, win][:, None] + energy_tau - 2.0 * cross, 0.0)
    cum = np.cumsum(d[:, 1:], axis=1)
    dn = np.ones_like(d)
    dn[:, 1:] = d[:, 1:] * taus[1:] / np.maximum(cum, 1e-12)
    dn[:, :tau_min] = 1.0
    return _yin_periods(dn, tau_min, tau_max)


def _yin_periods(dn: np.ndarray, tau_min: int, tau_max: int) -> tuple[np.ndarray, np.ndarray]:
    """Per frame the period (samples, parabola-refined; 0 if none) and d' at it."""
    n = len(dn)
    below = dn < YIN_THRESHOLD
    below[:, :tau_min] = False
    has = below.any(axis=1)
    first = np.where(has, below.argmax(axis=1), np.argmin(dn[:, :tau_max], axis=1))
    rows = np.arange(n)
    tau = first.copy()
    # walk down to the bottom of the dip (a few steps at most: vectorised, bounded)
    for _ in range(tau_max):
        nxt = np.minimum(tau + 1, tau_max)
        step = (dn[rows, nxt] < dn[rows, tau]) & (nxt > tau)
        if not step.any():
            break
        tau = np.where(step, nxt, tau)
    best = dn[rows, tau]
    lo, hi = np.maximum(tau - 1, 0), np.minimum(tau + 1, tau_max)
    a, b, c = dn[rows, lo], best, dn[rows, hi]
    denom = a - 2 * b + c
    shift = np.where((np.abs(denom) > 1e-12) & (lo < tau) & (hi > tau), 0.5 * (a - c) / np.where(
        np.abs(denom) > 1e-12, denom, 1.0), 0.0)
    period = np.where(tau >= tau_min, tau + np.clip(shift, -0.5, 0.5), 0.0)
    return period, best


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    p = np.concatenate([[False], mask, [False]])
    edges = np.flatnonzero(p[1:] != p[:-1])
    return list(zip(edges[::2].tolist(), edges[1::2].tolist()))


def _clean(f0: np.ndarray, voiced: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Voiced runs of 3 frames or more only, each median-filtered over 5 frames (in log F0)."""
    out_f0, out_v = np.zeros_like(f0), np.zeros_like(voiced)
    for a, b in _runs(voiced):
        if b - a < 3:
            continue
        seg = np.log(f0[a:b])
        pad = np.pad(seg, 2, mode="edge")
        med = np.median(np.lib.stride_tricks.sliding_window_view(pad, 5), axis=1)
        out_f0[a:b] = np.exp(med)
        out_v[a:b] = True
    return out_f0, out_v


def _smooth_voiced(st: np.ndarray, width: int) -> np.ndarray:
    """A moving average within each voiced run (NaN stays NaN; never across a gap)."""
    out = st.copy()
    if width <= 1:
        return out
    for a, b in _runs(np.isfinite(st)):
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

"""A synthetic voice whose pitch is known: to measure a pitch tracker and the accents against (numpy only).

Recorded speech never says where its F0 truly is, nor which syllable carries the accent; this voice does.
It is a source-filter voice: a glottal source, a sum of harmonics of the designed F0 with a -12 dB/octave
tilt, through a vowel's formants (the magnitude of a cascade of resonators, evaluated at each harmonic's
frequency, so no IIR filter runs sample by sample), its loudness shaped into syllables (about 4 a second)
and phrases with silent pauses between them. Each phrase's F0 falls (declination) from its start to its
end, and the accents are bumps of a given size (semitones) on top, at given times. Used by the tests
(tests/engine/audio/test_prosody.py, tests/engine/live/test_brows.py) and bench/bench_prosody.py.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: three formants (Hz) and bandwidths (Hz) of a neutral vowel (a schwa)
FORMANTS = ((500.0, 80.0), (1500.0, 100.0), (2500.0, 120.0))
#: syllables a second
SYLLABLE_HZ = 4.2
#: harmonics up to this frequency (Hz): the formants above are the voice's character, not its pitch
TOP_HZ = 4000.0


@dataclass(frozen=True)
class Voice:
    """The waveform (16 kHz mono) and what it truly holds."""

    samples: np.ndarray
    rate: int
    f0_hz: np.ndarray  # (N,) the designed F0 per sample (0 in pauses and unvoiced gaps)
    accent_times: np.ndarray  # (A,) seconds: the F0 peaks placed
    accent_st: np.ndarray  # (A,) their size over the phrase's declining baseline, semitones
    phrases: tuple[tuple[float, float], ...]  # [start, end) seconds of speech

    def f0_at(self, times: np.ndarray) -> np.ndarray:
        """The true F0 (Hz, 0 where unvoiced) at `times` (s)."""
        idx = np.clip(np.round(np.asarray(times) * self.rate).astype(np.int64), 0, len(self.f0_hz) - 1)
        return self.f0_hz[idx]


def _formant_gain(freq: np.ndarray) -> np.ndarray:
    g = np.ones_like(freq)
    for f, bw in FORMANTS:
        # magnitude of a two-pole resonator, normalised to 1 at 0 Hz
        g *= f * f / np.sqrt((f * f - freq * freq) ** 2 + (bw * freq) ** 2)
    return g


def synth_voice(accents: list[tuple[float, float]], phrases: list[tuple[float, float]], duration_s: float,
                rate: int = 16_000, base_hz: float = 120.0, declination_st: float = 2.0,
                accent_width_s: float = 0.08, seed: int = 0) -> Voice:
    """A voice of `duration_s`, speaking in `phrases` ([start, end) s), with `accents` (time s, size semitones)
    as F0 bumps (Gaussian, sigma `accent_width_s`, each on its nearest syllable's nucleus) over a baseline falling `declination_st` over each phrase
    from `base_hz`. Between syllables the voice goes briefly unvoiced (a little noise, like a consonant)."""
    rng = np.random.default_rng(seed)
    n = int(round(duration_s * rate))
    t = np.arange(n) / rate
    speaking = np.zeros(n, dtype=bool)
    st = np.zeros(n)
    for a, b in phrases:
        inside = (t >= a) & (t < b)
        speaking |= inside
        st[inside] = -declination_st * (t[inside] - a) / max(b - a, 1e-9)
    # syllables: a raised-cosine loudness at SYLLABLE_HZ; the troughs are unvoiced (consonants). An accent
    # sits on a stressed syllable: each is moved to the nucleus (loudest point) of the syllable nearest it.
    offset = rng.uniform(0, 1.0 / SYLLABLE_HZ)
    syl_phase = 2 * np.pi * SYLLABLE_HZ * (t - offset)
    envelope = 0.5 - 0.5 * np.cos(syl_phase)
    accents = [(offset + (np.round((at - offset) * SYLLABLE_HZ - 0.5) + 0.5) / SYLLABLE_HZ, size)
               for at, size in accents]
    for at, size in accents:
        st += size * np.exp(-0.5 * ((t - at) / accent_width_s) ** 2)
    f0 = base_hz * 2.0 ** (st / 12.0)
    voiced = speaking & (envelope > 0.12)
    # accented syllables are louder (stress), as in speech
    stress = np.ones(n)
    for at, size in accents:
        stress += 0.5 * min(size / 4.0, 1.0) * np.exp(-0.5 * ((t - at) / 0.12) ** 2)
    phase = 2 * np.pi * np.cumsum(np.where(speaking, f0, base_hz)) / rate
    out = np.zeros(n)
    f0_eff = np.where(speaking, f0, base_hz)
    top = min(TOP_HZ, 0.45 * rate)
    coarse = f0_eff[::16]  # the formant gains change slowly: evaluated every 16 samples, held between
    k = 1
    while k * coarse.min() <= top:
        freq = k * coarse
        amp = np.repeat(np.where(freq < top, _formant_gain(freq) / (k * k), 0.0), 16)[:n]
        out += amp * np.sin(k * phase)
        k += 1
    out *= envelope * stress * voiced
    consonant = speaking & ~voiced
    out += consonant * 0.02 * rng.standard_normal(n)
    out += 1e-4 * rng.standard_normal(n)  # a quiet room
    out *= 0.3 / max(np.abs(out).max(), 1e-12)
    true_f0 = np.where(voiced, f0, 0.0)
    order = np.argsort([a for a, _ in accents]) if accents else np.zeros(0, dtype=int)
    return Voice(samples=out, rate=rate, f0_hz=true_f0,
                 accent_times=np.array([accents[i][0] for i in order], dtype=np.float64),
                 accent_st=np.array([accents[i][1] for i in order], dtype=np.float64),
                 phrases=tuple((float(a), float(b)) for a, b in phrases))


def placed_voice(duration_s: float = 60.0, seed: int = 0, rate: int = 16_000) -> Voice:
    """A standard test voice: phrases of 2-4 s with 0.5-1.2 s pauses, an accent of 2-6 semitones every
    0.6-1.4 s inside each phrase (none in its first or last 0.3 s), all drawn from `seed`."""
    rng = np.random.default_rng(seed)
    phrases, accents = [], []
    t = 0.4
    while t < duration_s - 1.0:
        length = min(rng.uniform(2.0, 4.0), duration_s - 0.5 - t)
        phrases.append((t, t + length))
        a = t + rng.uniform(0.3, 0.7)
        while a < t + length - 0.3:
            accents.append((float(a), float(rng.uniform(2.0, 6.0))))
            a += rng.uniform(0.6, 1.4)
        t += length + rng.uniform(0.5, 1.2)
    return synth_voice(accents, phrases, duration_s, rate=rate, seed=seed)

"""Pitch and accents (audio/prosody.py) on a synthetic voice whose F0 track and accents we placed ourselves."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from scantalk_addon.audio.prosody import find_accents, track_pitch
from scantalk_addon.audio.voice_synth import placed_voice, synth_voice
from scantalk_addon.errors import AudioError


@pytest.fixture(scope="module")
def voice():
    return placed_voice(20.0, seed=5)


@pytest.fixture(scope="module")
def tracked(voice):
    return track_pitch(voice.samples, voice.rate)


def test_pitch_follows_the_designed_f0_within_a_few_cents(voice, tracked):
    true = voice.f0_at(tracked.times)
    both = (true > 0) & tracked.voiced
    cents = np.abs(1200 * np.log2(tracked.f0_hz[both] / true[both]))
    assert np.median(cents) < 10
    assert np.mean(cents > 50) < 0.02  # octave and gross errors
    assert both.sum() / (true > 0).sum() > 0.95  # voiced frames found
    assert (tracked.voiced & (true == 0)).sum() / tracked.voiced.sum() < 0.1  # little voicing where there is none


def test_a_pitch_an_octave_higher_is_tracked_an_octave_higher():
    low = synth_voice([], [(0.2, 1.8)], 2.0, base_hz=110.0, declination_st=0.0)
    high = synth_voice([], [(0.2, 1.8)], 2.0, base_hz=220.0, declination_st=0.0)
    f_low, f_high = (np.median(p.f0_hz[p.voiced]) for p in (track_pitch(low.samples), track_pitch(high.samples)))
    assert f_low == pytest.approx(110.0, rel=0.01) and f_high == pytest.approx(220.0, rel=0.01)


def test_silence_and_noise_have_no_pitch_and_no_accents():
    rng = np.random.default_rng(0)
    for samples in (np.zeros(16000 * 3), 0.1 * rng.standard_normal(16000 * 3)):
        p = track_pitch(samples)
        assert p.voiced.mean() < 0.05
        assert len(find_accents(p)) == 0


def test_accents_are_found_at_the_places_they_were_put(voice, tracked):
    accents = find_accents(tracked)
    placed = voice.accent_times
    assert len(placed) >= 12
    miss = np.abs(accents.times[:, None] - placed[None]).min(axis=0)
    extra = np.abs(accents.times[:, None] - placed[None]).min(axis=1)
    assert np.mean(miss <= 0.05) >= 0.9  # placed ones found within 50 ms
    assert np.mean(extra <= 0.05) >= 0.9  # and what is found is what was placed
    # the excursion found grows with the size placed
    nearest = np.abs(accents.times[:, None] - placed[None]).argmin(axis=1)
    ok = extra <= 0.05
    rho = np.corrcoef(np.argsort(np.argsort(accents.excursion_st[ok])),
                      np.argsort(np.argsort(voice.accent_st[nearest[ok]])))[0, 1]
    assert rho > 0.6


def test_a_flat_voice_has_no_accents():
    flat = synth_voice([], [(0.3, 3.3), (4.0, 7.0)], 7.5, declination_st=0.0)
    assert len(find_accents(track_pitch(flat.samples))) == 0


@pytest.mark.parametrize("samples, rate, fragment", [
    (np.zeros((100, 2)), 16000, "mono waveform"),
    (np.array([0.0, np.nan, 0.0]), 16000, "NaN or infinite"),
    (np.zeros(1000), 4000, "sample rate of at least 8000"),
])
def test_bad_input_is_one_clear_error(samples, rate, fragment):
    with pytest.raises(AudioError, match=fragment):
        track_pitch(samples, rate)


def test_a_bad_pitch_range_is_refused():
    with pytest.raises(AudioError, match="pitch range"):
        track_pitch(np.zeros(16000), f0_min=300.0, f0_max=100.0)


@pytest.mark.parametrize("rate", [11025, 16000, 22050, 44100])
def test_the_frames_stay_on_the_clips_time_at_any_sample_rate(rate):
    """Praat's frames and the level's are read onto j x 10 ms: a voiced stretch 25.0-28.0 s into a 30 s clip
    is found there (a level window rounded per frame would drift by tens of ms at 11025 Hz)."""
    t = np.arange(30 * rate) / rate
    tone = sum(np.sin(2 * np.pi * 150.0 * k * t) / k for k in range(1, 6)) * ((t >= 25.0) & (t < 28.0))
    p = track_pitch(tone, rate)
    onset, offset = np.flatnonzero(p.voiced)[[0, -1]]
    assert abs(onset - 2500) <= 3 and abs(offset - 2800) <= 3, (onset, offset)
    loud = np.flatnonzero(p.level_db > p.level_db.max() - 6.0)
    assert abs(loud[0] - 2500) <= 2 and abs(loud[-1] - 2800) <= 2, (loud[0], loud[-1])
    assert np.median(p.f0_hz[p.voiced]) == pytest.approx(150.0, rel=0.005)


def test_a_python_without_parselmouth_is_one_clear_error_naming_the_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "parselmouth", None)  # `import parselmouth` raises ImportError
    with pytest.raises(AudioError, match=r"needs praat-parselmouth.*pip install praat-parselmouth==0\.4\.7"):
        track_pitch(np.zeros(16000))

"""Speech pauses and energy per frame: found where the voice stops, whatever the recording's level."""

from __future__ import annotations

import wave

import numpy as np
import pytest

from scantalk_addon.audio.pauses import find_speech, pause_runs
from scantalk_addon.errors import AudioError


def _speech(oracle_dir) -> np.ndarray:
    with wave.open(str(oracle_dir / "speech_b_16k.wav"), "rb") as w:
        return np.frombuffer(w.readframes(w.getnframes()), dtype=np.int16) / 32768.0


@pytest.fixture(scope="module")
def with_gap(oracle_dir) -> np.ndarray:
    """Speech, 1.5 s of faint noise, speech again: one pause from 3.87 s to 5.37 s."""
    x = _speech(oracle_dir)
    quiet = np.random.default_rng(0).standard_normal(24_000) * 1e-4
    return np.concatenate([x, quiet, x])


def test_the_inserted_silence_is_a_pause_and_the_speech_around_it_is_not(with_gap):
    sp = find_speech(with_gap, 30.0)
    gap = (int(np.ceil(3.87 * 30)) + 3, int(5.37 * 30) - 3)
    assert sp.pause[gap[0]:gap[1]].all()
    runs = pause_runs(sp.pause)
    assert any(a <= gap[0] and b >= gap[1] for a, b in runs)
    assert sp.pause.mean() < 0.4  # most of the clip is speech


def test_energy_is_zero_in_pauses_and_rises_with_the_voice(with_gap):
    sp = find_speech(with_gap, 30.0)
    assert sp.energy.min() >= 0.0 and sp.energy.max() <= 1.0
    assert (sp.energy[sp.pause] < 0.3).all() and np.median(sp.energy[sp.pause]) == 0.0
    assert sp.energy[~sp.pause].mean() > 0.3


def test_pauses_do_not_depend_on_the_recording_level(with_gap):
    a, b = find_speech(with_gap, 25.0), find_speech(with_gap * 0.1, 25.0)
    np.testing.assert_array_equal(a.pause, b.pause)
    np.testing.assert_allclose(a.energy, b.energy, atol=1e-5)


def test_steady_noise_has_no_pauses_and_digital_silence_is_all_pause():
    noise = np.random.default_rng(1).standard_normal(16_000 * 3)
    sp = find_speech(noise, 30.0)
    assert not sp.pause.any() and (sp.energy == 1.0).all()
    quiet = find_speech(np.zeros(16_000), 30.0)
    assert quiet.pause.all() and (quiet.energy == 0).all()


def test_the_frame_count_can_be_given(with_gap):
    assert find_speech(with_gap, 30.0, n_frames=17).n_frames == 17


@pytest.mark.parametrize("samples, fps", [(np.zeros((2, 100)), 30.0), (np.array([]), 30.0),
                                          (np.array([0.0, np.nan]), 30.0), (np.zeros(100), 0.0)])
def test_bad_input_is_an_audio_error(samples, fps):
    with pytest.raises(AudioError):
        find_speech(samples, fps)

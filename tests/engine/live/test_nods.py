"""Head nods on pitch accents (live/nods.py), in the head motion's pitch: the Live Link HeadPitch column."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from scantalk_addon.audio.voice_synth import placed_voice
from scantalk_addon.errors import LivelinessError
from scantalk_addon.live.layer import LivelinessSettings, make_liveliness
from scantalk_addon.live.nods import NodSettings

FPS = 30.0


@pytest.fixture(scope="module")
def voice():
    return placed_voice(30.0, seed=4)


def _pair(voice, seed=0, strength=1.0):
    """(with nods, without) for the same seed."""
    n = int(len(voice.samples) / voice.rate * FPS)
    s = LivelinessSettings(head_motion=True, nods=True, seed=seed, nod=NodSettings(strength=strength))
    return (make_liveliness(s, n, FPS, voice.samples, voice.rate),
            make_liveliness(dataclasses.replace(s, nods=False), n, FPS, voice.samples, voice.rate))


def _peaks(curve, floor=0.05):
    left, right = np.r_[-np.inf, curve[:-1]], np.r_[curve[1:], -np.inf]
    return np.flatnonzero((curve > floor) & (curve > left) & (curve >= right))


def test_nods_in_head_pitch_come_within_300_ms_of_an_accent(voice):
    for seed in range(3):
        nodded, plain = _pair(voice, seed)
        pitch = nodded.live_link_columns()["HeadPitch"] - plain.live_link_columns()["HeadPitch"]
        p = _peaks(np.degrees(pitch))
        assert len(p) >= 3
        near = np.array([np.min(np.abs(f / FPS - nodded.accents.times)) for f in p])
        assert np.mean(near <= 0.300) >= 0.7
        # only the pitch moves: yaw and roll are the head motion's own
        assert np.array_equal(nodded.head[:, 1:], plain.head[:, 1:])


def test_nods_are_seeded_and_strength_zero_gives_none(voice):
    a, plain = _pair(voice, 1)
    b, _ = _pair(voice, 1)
    assert np.array_equal(a.head, b.head)
    other, _ = _pair(voice, 2)
    assert not np.array_equal(a.head, other.head)
    zero, plain0 = _pair(voice, 1, strength=0.0)
    assert np.array_equal(zero.head, plain0.head) and len(zero.nod_peaks) == 0


def test_nods_need_head_motion_and_a_strength_from_0_to_2(voice):
    with pytest.raises(LivelinessError, match="turn head motion on"):
        make_liveliness(LivelinessSettings(nods=True), 30, FPS, voice.samples[:16000])
    with pytest.raises(LivelinessError, match="nod strength must be a number from 0 to 2"):
        make_liveliness(LivelinessSettings(head_motion=True, nods=True, nod=NodSettings(strength=3.0)), 30, FPS,
                        voice.samples[:16000])

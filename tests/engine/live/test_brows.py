"""Brow raises on pitch accents (live/brows.py through the liveliness layer), on a synthetic voice whose accents
we placed: they lead the accents, on a few of them, higher on the larger ones, never in silence, seeded."""

from __future__ import annotations

import numpy as np
import pytest

from scantalk_addon.audio.pauses import find_speech
from scantalk_addon.audio.voice_synth import placed_voice
from scantalk_addon.errors import LivelinessError
from scantalk_addon.live.brows import BrowSettings
from scantalk_addon.live.layer import LivelinessSettings, make_liveliness
from scantalk_addon.live.options import check_rig_keys

FPS = 30.0


@pytest.fixture(scope="module")
def voice():
    return placed_voice(40.0, seed=2)


def _live(voice, seed=0, strength=1.0):
    n = int(len(voice.samples) / voice.rate * FPS)
    return make_liveliness(LivelinessSettings(brows=True, seed=seed, brow=BrowSettings(strength=strength)), n, FPS,
                           voice.samples, voice.rate)


def _peaks(curve):
    left, right = np.r_[-np.inf, curve[:-1]], np.r_[curve[1:], -np.inf]
    return np.flatnonzero((curve > 0.02) & (curve > left) & (curve >= right))


@pytest.fixture(scope="module")
def lively(voice):
    return [_live(voice, seed) for seed in range(3)]


def test_brow_raises_peak_just_before_an_accent(lively):
    for live in lively:
        t = _peaks(live.channels["browInnerUp"]) / FPS
        assert len(t) >= 3
        rel = np.array([(x - live.accents.times)[np.argmin(np.abs(x - live.accents.times))] for x in t])
        assert np.mean((rel >= -0.300) & (rel <= 0.150)) >= 0.7
        assert np.median(rel) < 0  # they lead


def test_raises_come_on_at_most_two_in_five_accents(lively):
    for live in lively:
        assert 0 < len(_peaks(live.channels["browInnerUp"])) <= 0.4 * len(live.accents)


def test_a_raise_is_higher_on_a_larger_accent(lively):
    for live in lively:
        curve = live.channels["browInnerUp"]
        p = _peaks(curve)
        nearest = np.abs(p[:, None] / FPS - live.accents.times[None]).argmin(axis=1)
        ranks = [np.argsort(np.argsort(x)) for x in (curve[p], live.accents.excursion_st[nearest])]
        assert np.corrcoef(*ranks)[0, 1] >= 0.3


def test_both_outer_brows_rise_with_the_inner_one(lively):
    live = lively[0]
    inner = live.channels["browInnerUp"]
    for side in ("browOuterUpLeft", "browOuterUpRight"):
        outer = live.channels[side]
        assert outer.max() > 0 and np.array_equal(outer > 0, inner > 0)


def test_no_raise_peaks_in_a_speech_pause(voice, lively):
    pause = find_speech(voice.samples, FPS, lively[0].n_frames, voice.rate).pause
    for live in lively:
        assert np.mean(pause[_peaks(live.channels["browInnerUp"])]) <= 0.1


def test_silence_gives_no_raise():
    n = int(5 * FPS)
    quiet = 1e-4 * np.random.default_rng(0).standard_normal(5 * 16000)
    live = make_liveliness(LivelinessSettings(brows=True), n, FPS, quiet)
    assert len(live.accents) == 0 and not live.channels["browInnerUp"].any()


def test_the_same_seed_gives_the_same_raises_and_another_seed_others(voice, lively):
    again = _live(voice, 0)
    assert all(np.array_equal(again.channels[k], lively[0].channels[k]) for k in again.channels)
    assert not np.array_equal(lively[0].channels["browInnerUp"], lively[1].channels["browInnerUp"])


def test_strength_zero_gives_nothing_and_strength_two_twice_as_high_capped_at_1(voice, lively):
    assert not _live(voice, 0, strength=0.0).channels["browInnerUp"].any()
    double = _live(voice, 0, strength=2.0).channels["browInnerUp"]
    one = lively[0].channels["browInnerUp"]
    assert np.array_equal(double > 0, one > 0)
    assert np.all(double <= 2 * one + 1e-12) and np.all(double >= one)  # twice as high, a key's weight capped at 1
    assert double.max() >= min(1.0, 2 * one.max()) - 0.01


def test_turning_brows_on_keeps_the_other_parts_as_they_were(voice):
    n = int(len(voice.samples) / voice.rate * FPS)
    base = LivelinessSettings(blinks=True, gaze=True, head_motion=True, seed=4)
    plain = make_liveliness(base, n, FPS, voice.samples)
    import dataclasses

    both = make_liveliness(dataclasses.replace(base, brows=True), n, FPS, voice.samples)
    assert all(np.array_equal(plain.channels[k], both.channels[k]) for k in plain.channels)
    assert np.array_equal(plain.head, both.head)


@pytest.mark.parametrize("strength", [-0.1, 2.5, float("nan"), True])
def test_a_strength_outside_0_to_2_is_refused(voice, strength):
    with pytest.raises(LivelinessError, match="brow strength must be a number from 0 to 2"):
        make_liveliness(LivelinessSettings(brows=True, brow=BrowSettings(strength=strength)), 30, FPS,
                        voice.samples[:16000])


def test_brows_need_the_audio_and_the_rigs_brow_keys():
    with pytest.raises(LivelinessError, match="follow the voice's pitch"):
        make_liveliness(LivelinessSettings(brows=True), 30, FPS, None)
    with pytest.raises(LivelinessError, match="no brow keys"):
        check_rig_keys(LivelinessSettings(brows=True), ["jawOpen", "eyeBlinkLeft"])
    check_rig_keys(LivelinessSettings(brows=True), ["jawOpen", "browInnerUp_L", "browInnerUp_R"])  # ICT's split


def test_the_workers_curves_carry_the_raises_and_the_nods(voice):
    from scantalk_addon.live.job import curves_for_job

    n = int(len(voice.samples) / voice.rate * FPS)
    spec = {"brows": True, "brow_strength": 1.0, "head_motion": True, "nods": True, "nod_strength": 1.0, "seed": 2}
    curves = curves_for_job(spec, n, FPS, voice.samples)
    assert curves["accents"] > 0 and curves["brow_raises"] > 0 and curves["nods"] > 0
    assert len(curves["channels"]["browInnerUp"]) == n and max(curves["channels"]["browInnerUp"]) > 0
    assert len(curves["head"]) == n
    with pytest.raises(LivelinessError, match="brow strength"):
        curves_for_job(dict(spec, brow_strength=5), n, FPS, voice.samples)


def test_a_short_clip_with_accents_gets_at_least_one_raise():
    from scantalk_addon.audio.voice_synth import placed_voice as make

    short = make(12.0, seed=6)
    n = int(12 * FPS)
    for seed in range(8):  # seed 5 draws none of its 9 accents: the largest is taken
        live = make_liveliness(LivelinessSettings(brows=True, seed=seed), n, FPS, short.samples)
        assert len(live.accents) >= 3 and 1 <= len(live.brow_peaks) <= 0.4 * len(live.accents)

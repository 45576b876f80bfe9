"""Moods (issue 26): presets written as FACS action units, sampled over time without pops, capped on the mouth
while speaking, laid over a rig's solved weights, and told apart by the upper face of the ICT rig's output."""

from __future__ import annotations

import wave

import numpy as np
import pytest

from scantalk_addon.audio.pauses import find_speech
from scantalk_addon.errors import LivelinessError
from scantalk_addon.live.layer import LivelinessSettings, make_liveliness
from scantalk_addon.live.mood_measures import lip_gap, lip_pair, nearest_centroid, syllable_weights
from scantalk_addon.live.mood_timeline import (MAX_RATE, MoodChange, MoodSettings, largest_step, lower_envelope,
                                               mood_layer, parse_mood)
from scantalk_addon.live.moods import AU_KEYS, INTENSITY, MOOD_NAMES, PRESETS, is_upper_face, signature
from scantalk_addon.solve.names import ARKIT_NAMES, arkit_name

FPS = 30.0
ISSUE_MOODS = ("neutral", "happy", "sad", "angry", "disgusted", "afraid", "surprised", "contemptuous", "confident",
               "excited", "bored", "playful", "confused")


@pytest.fixture(scope="module")
def speech(oracle_dir) -> np.ndarray:
    """speech_a then 1.2 s of silence then speech_b: pauses the speech mask finds."""
    clips = []
    for name in ("speech_a_16k.wav", "speech_b_16k.wav"):
        with wave.open(str(oracle_dir / name), "rb") as w:
            clips.append(np.frombuffer(w.readframes(w.getnframes()), dtype=np.int16) / 32768.0)
    return np.concatenate([clips[0], np.zeros(int(1.2 * 16000)), clips[1], np.zeros(int(1.0 * 16000))])


def _one(mood: str, intensity: float = 1.0, transition: float = 0.5) -> MoodSettings:
    return MoodSettings((MoodChange(0.0, mood, intensity),), transition)


def test_the_issues_thirteen_moods_are_presets_each_from_its_action_units_with_an_upper_face():
    assert set(ISSUE_MOODS) <= set(MOOD_NAMES)
    for name in MOOD_NAMES:
        w = signature(name)
        assert set(w) <= set(ARKIT_NAMES) and all(0 < x <= 1 for x in w.values()), name
        assert PRESETS[name].source
        if name != "neutral":
            assert any(is_upper_face(k) for k in w), f"{name} has no upper face: it would vanish while speaking"
    # happiness is AU6 + AU12 (EMFACS): cheek raiser and lip corner puller, both sides, at the letters written
    assert signature("happy") == {k: INTENSITY[letter] for unit, letter in PRESETS["happy"].units
                                  for k in AU_KEYS[int(unit)]}
    # contempt is one-sided: the right corner dimples, the left does not
    assert "mouthDimpleRight" in signature("contemptuous") and "mouthDimpleLeft" not in signature("contemptuous")
    assert signature("neutral") == {}


def test_intensity_scales_the_signature_and_clips_each_weight_at_one():
    half, full, most = signature("surprised", 0.5), signature("surprised"), signature("surprised", 1.5)
    assert half["browInnerUp"] == pytest.approx(0.5 * full["browInnerUp"])
    assert max(most.values()) == 1.0 and most["jawOpen"] == pytest.approx(1.5 * full["jawOpen"])


@pytest.mark.parametrize("bad, fragment", [
    (lambda: signature("grumpy"), "unknown mood 'grumpy'"),
    (lambda: signature("happy", 1.6), "from 0 (none) to 1.5"),
    (lambda: parse_mood("sad:-0.1"), "from 0 (none) to 1.5"),
    (lambda: parse_mood("sad:lots"), "must be a number"),
    (lambda: _one("happy", 1.0, -0.2).checked(), "from 0.1 to 2 s"),
    (lambda: MoodSettings((MoodChange(0, "sad"), MoodChange(0, "happy"))).checked(), "not after the one before"),
])
def test_bad_moods_are_one_liveliness_error_each(bad, fragment):
    with pytest.raises(LivelinessError, match=fragment.replace("(", r"\(").replace(")", r"\)")):
        bad()


def test_no_weight_moves_more_than_0_05_per_frame_in_any_transition_at_any_intensity(speech):
    talk = ~find_speech(speech, FPS, int(len(speech) / 16000 * FPS)).pause
    for transition in (0.1, 0.3, 2.0):
        for level in (0.2, 1.0, 1.5):
            changes = tuple(MoodChange(0.8 * i, m, level) for i, m in enumerate(MOOD_NAMES + MOOD_NAMES[::-1]))
            n = int(0.8 * len(changes) * FPS) + 45
            for mask in (None, np.resize(talk, n), np.zeros(n, bool)):
                layer = mood_layer(MoodSettings(changes, transition), n, FPS, mask)
                assert layer and largest_step(layer) <= 0.05, (transition, level)


def test_a_change_too_large_for_its_transition_is_stretched_not_cut_short():
    n = 90
    layer = mood_layer(MoodSettings((MoodChange(0, "neutral", 0), MoodChange(1.0, "surprised", 1.5)), 0.1), n, FPS,
                       np.zeros(n, bool))
    brow = layer["browInnerUp"]  # 0 -> 1 (clipped 0.7 x 1.5): 1.5 / MAX_RATE s, not 0.1 s
    start, end = np.argmax(brow > 0), np.argmax(brow >= 1.0 - 1e-9)
    assert (end - start) / FPS == pytest.approx(1.5 / MAX_RATE, abs=2 / FPS)
    assert brow[start - 1] == 0 and brow[-1] == pytest.approx(1.0)


def test_a_change_during_a_transition_starts_from_where_the_face_is():
    n = 60
    layer = mood_layer(MoodSettings((MoodChange(0, "happy"), MoodChange(0.5, "sad"), MoodChange(0.7, "angry")), 1.0),
                       n, FPS, np.zeros(n, bool))
    assert largest_step(layer) <= MAX_RATE / FPS + 1e-12
    assert layer["browDownLeft"][-1] == pytest.approx(signature("angry")["browDownLeft"], abs=0.02)


def test_a_keyed_intensity_curve_is_followed_and_eased_where_it_jumps():
    n = 90
    keyed = ((0.0, 0.0), (1.0, 0.0), (1.0001, 1.0), (3.0, 1.0))  # a jump at 1 s
    # the constant intensity is the property's value where the run started (0 here): the keyed curve wins
    layer = mood_layer(MoodSettings((MoodChange(0, "happy", 0.0),), first_intensity=keyed), n, FPS,
                       np.zeros(n, bool))
    smile = layer["mouthSmileLeft"]
    assert smile[0] == 0 and smile[-1] == pytest.approx(signature("happy")["mouthSmileLeft"])
    assert largest_step(layer) <= MAX_RATE / FPS + 1e-12


def test_the_speech_cap_comes_down_before_the_speech_and_back_in_the_pause():
    ceiling = np.r_[np.ones(30), np.zeros(30), np.ones(30)]
    c = lower_envelope(ceiling, 0.05)
    assert (c <= ceiling).all() and np.abs(np.diff(c)).max() <= 0.05 + 1e-12
    assert c[30] == 0 and c[59] == 0 and c[29] == pytest.approx(0.05) and c[10] == 1  # down before speech begins


def test_upper_face_at_full_strength_while_speaking_mouth_only_in_silence(speech):
    n = int(len(speech) / 16000 * FPS)
    talk = ~find_speech(speech, FPS, n).pause
    layer = make_liveliness(LivelinessSettings(mood=_one("surprised")), n, FPS, speech).added
    sig = signature("surprised")
    assert talk.sum() > 100 and (~talk).sum() > 30
    np.testing.assert_allclose(layer["browInnerUp"], sig["browInnerUp"])  # speech or not
    assert layer["jawOpen"][talk].max() == 0  # the jaw is the speech's
    assert layer["jawOpen"].max() == pytest.approx(sig["jawOpen"])  # and the mood's in the pause


def test_the_mood_is_added_over_solved_weights_onto_split_keys_and_clipped(ict_head, speech):
    names = ict_head["names"]
    n = 120
    live = make_liveliness(LivelinessSettings(mood=_one("sad")), n, FPS, speech[: int(n / FPS * 16000)])
    solved = np.random.default_rng(0).uniform(0, 0.5, (n, len(names)))
    out = live.onto_weights(solved, names)
    for side in ("browInnerUp_L", "browInnerUp_R"):  # ICT splits ARKit's browInnerUp
        k = names.index(side)
        np.testing.assert_allclose(out[:, k], np.clip(solved[:, k] + live.added["browInnerUp"], 0, 1))
    untouched = [i for i, nm in enumerate(names) if arkit_name(nm) not in live.added]
    np.testing.assert_array_equal(out[:, untouched], solved[:, untouched])
    assert out.max() <= 1.0


@pytest.fixture(scope="module")
def ict_speech(ict_head, speech):
    """The ICT rig with a stand-in speech solve of the spliced clip, its speech mask and lip midline."""
    v, d, names = ict_head["neutral"], ict_head["deltas"], ict_head["names"]
    n = int(len(speech) / 16000 * FPS)
    talk = ~find_speech(speech, FPS, n).pause
    solved = syllable_weights(talk, FPS, names)
    pair = lip_pair(v, d, names, np.arange(*ict_head["parts"]["face"]))
    return {"n": n, "talk": talk, "solved": solved, "pair": pair, "gap": lip_gap(v, d, solved, pair),
            "rest": float(lip_gap(v, d, np.zeros((1, len(names))), pair)[0])}


@pytest.mark.parametrize("mood", ISSUE_MOODS)
def test_closed_lips_stay_closed_under_every_mood_while_speaking(mood, ict_head, ict_speech, speech):
    """On the frames where the speech closes the lips, the lip gap with the mood at intensity 1 is <= 110 %
    of the gap without it (measured on the ICT rig's geometry); in silence the mood has its whole mouth."""
    s = ict_speech
    closed = s["talk"] & (s["gap"] <= s["rest"] + 0.01)
    assert closed.sum() > 20
    live = make_liveliness(LivelinessSettings(mood=_one(mood)), s["n"], FPS, speech)
    gap = lip_gap(ict_head["neutral"], ict_head["deltas"], live.onto_weights(s["solved"], ict_head["names"]),
                  s["pair"])
    assert np.max(gap[closed] / s["gap"][closed]) <= 1.10
    if "jawOpen" in signature(mood):  # surprise, fear, excitement open the mouth, but only in the pauses
        assert np.mean(gap[~s["talk"]] / s["gap"][~s["talk"]]) > 2


def test_the_thirteen_moods_are_told_apart_by_the_upper_face_of_the_ict_rig_output(ict_head, ict_speech, speech):
    """Nearest centroid on the rig output's upper-face keys (blinks and gaze on): centroids from one seed's clip,
    every clip mean of another seed nearest its own mood, and nearly every frame too (blinks blur a few)."""
    s, names = ict_speech, ict_head["names"]
    cols = [i for i, nm in enumerate(names) if arkit_name(nm) and is_upper_face(arkit_name(nm))]
    clips: dict[int, dict[str, np.ndarray]] = {0: {}, 1: {}}
    for mood in MOOD_NAMES:
        for seed in clips:
            live = make_liveliness(LivelinessSettings(blinks=True, gaze=True, seed=seed, mood=_one(mood)), s["n"], FPS,
                                   speech)
            clips[seed][mood] = live.onto_weights(s["solved"], names)[:, cols]
    means = nearest_centroid(clips[0], {m: x.mean(axis=0, keepdims=True) for m, x in clips[1].items()})
    assert all(means[m][0] == m for m in MOOD_NAMES), means
    frames = nearest_centroid(clips[0], clips[1])
    assert np.mean([np.mean(frames[m] == m) for m in MOOD_NAMES]) >= 0.9


def test_the_blender_jobs_mood_turns_scene_frames_into_the_clips_seconds(speech):
    """Blender sends frames (its timed list, its keyed Intensity read per frame): frame f of a 24 fps scene that
    starts at 10 is (f - 10) / 24 s into the clip; the curves come back as plain lists."""
    from scantalk_addon.live.job import curves_for_job, mood_of

    spec = {"mood": "happy", "intensity": 0.0, "transition": 0.3, "frame_start": 10, "scene_fps": 24.0,
            "timed": [{"frame": 58, "mood": "sad", "intensity": 1.0}],
            "intensity_keys": [[10, 0.0], [34, 1.0], [200, 1.0]]}
    mood = mood_of(spec)
    assert mood.changes == (MoodChange(0.0, "happy", 0.0), MoodChange(2.0, "sad", 1.0))
    assert mood.first_intensity[1] == (1.0, 1.0)
    n = 90
    out = curves_for_job({"mood": spec}, n, FPS, np.zeros(int(n / FPS * 16000)))
    cheek = np.array(out["moods"]["cheekSquintLeft"])
    assert cheek[0] == 0 and cheek[30] == pytest.approx(signature("happy")["cheekSquintLeft"], abs=0.02)
    assert cheek[-1] == 0 and out["moods"]["browInnerUp"][-1] == pytest.approx(signature("sad")["browInnerUp"])
    with pytest.raises(LivelinessError, match="unknown mood"):
        mood_of(dict(spec, mood="grumpy"))
    with pytest.raises(LivelinessError, match="before the animation's first frame"):
        mood_of(dict(spec, timed=[{"frame": 3, "mood": "sad", "intensity": 1.0}]))

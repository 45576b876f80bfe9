"""The liveliness layer on a rig: found by the keys' names, laid over solved weights, the lips untouched."""

from __future__ import annotations

import wave

import numpy as np
import pytest

from scantalk_addon.align.mouth import MOUTH_FRONT_Z_M, MOUTH_HALF_WIDTH_M, MOUTH_Y_RANGE_M
from scantalk_addon.errors import LivelinessError
from scantalk_addon.live.layer import LivelinessSettings, keys_for, make_liveliness

FPS = 30.0


@pytest.fixture(scope="module")
def speech(oracle_dir) -> np.ndarray:
    with wave.open(str(oracle_dir / "speech_a_16k.wav"), "rb") as w:
        return np.frombuffer(w.readframes(w.getnframes()), dtype=np.int16) / 32768.0


def test_blink_and_look_keys_are_found_by_name_in_any_convention(ict_head):
    assert keys_for(ict_head["names"]) == {"blinks": True, "gaze": True, "brows": True}
    assert keys_for(["EyeBlinkLeft", "EyeBlinkRight", "JawOpen"]) == {"blinks": True, "gaze": False, "brows": False}
    assert keys_for(["jawOpen", "smile", "eyeBlink_L"]) == {"blinks": False, "gaze": False,
                                                            "brows": False}  # one eye is not a blink


def test_the_layer_goes_onto_the_blink_and_look_keys_only(ict_head, speech):
    names = ict_head["names"]
    n = 150
    live = make_liveliness(LivelinessSettings(blinks=True, gaze=True, seed=0), n, FPS, speech)
    solved = np.random.default_rng(0).uniform(0, 0.3, (n, len(names)))
    out = live.onto_weights(solved, names)
    touched = {i for i, nm in enumerate(names) if nm.startswith(("eyeBlink", "eyeLook"))}
    for i, nm in enumerate(names):
        if i in touched:
            np.testing.assert_array_equal(out[:, i], np.maximum(solved[:, i], live.channels[_arkit(nm)]))
        else:
            np.testing.assert_array_equal(out[:, i], solved[:, i])
    assert out[:, names.index("eyeBlink_L")].max() == pytest.approx(1.0)
    with pytest.raises(LivelinessError):
        live.onto_weights(solved[:10], names)


def _arkit(name: str) -> str:
    from scantalk_addon.solve.names import arkit_name

    return arkit_name(name)


def test_the_lips_are_untouched_by_blinks_and_gaze_on_the_ict_rig(ict_placed, speech):
    """Every vertex of the skin in the mouth box moves by <= 0.01 mm against the same weights without them."""
    v, d, names = ict_placed["neutral"], ict_placed["deltas"], ict_placed["names"]
    net = ict_placed["to_network"].to_network(v)
    mouth = ict_placed["shells"].fit_mask & (np.abs(net[:, 0]) <= MOUTH_HALF_WIDTH_M) \
        & (net[:, 1] >= MOUTH_Y_RANGE_M[0]) & (net[:, 1] <= MOUTH_Y_RANGE_M[1]) & (net[:, 2] >= MOUTH_FRONT_Z_M)
    assert mouth.sum() > 500
    n = 150
    live = make_liveliness(LivelinessSettings(blinks=True, gaze=True, seed=1), n, FPS, speech)
    base = np.zeros((n, len(names)))
    base[:, names.index("jawOpen")] = np.linspace(0, 0.6, n)
    diff = live.onto_weights(base, names) - base
    moved = np.abs(np.einsum("tk,kvi->tvi", diff, d[:, mouth])).max()
    assert moved * 10 <= 0.01  # mm; ICT is in centimetres


def test_each_part_has_its_own_stream_so_toggling_one_leaves_the_others(speech):
    both = make_liveliness(LivelinessSettings(blinks=True, gaze=True, head_motion=True, seed=5), 150, FPS, speech)
    alone = make_liveliness(LivelinessSettings(blinks=True, seed=5), 150, FPS, speech)
    np.testing.assert_array_equal(both.channels["eyeBlinkLeft"], alone.channels["eyeBlinkLeft"])
    assert alone.head is None and alone.gaze is None and set(alone.channels) == {"eyeBlinkLeft", "eyeBlinkRight"}
    again = make_liveliness(LivelinessSettings(blinks=True, gaze=True, head_motion=True, seed=5), 150, FPS, speech)
    assert all(np.array_equal(both.channels[k], again.channels[k]) for k in both.channels)
    assert np.array_equal(both.head, again.head)


def test_live_link_columns_are_radians_of_the_head_and_eye_angles(speech):
    live = make_liveliness(LivelinessSettings(gaze=True, head_motion=True, seed=0), 150, FPS, speech)
    cols = live.live_link_columns()
    assert set(cols) == {"HeadYaw", "HeadPitch", "HeadRoll", "LeftEyeYaw", "LeftEyePitch", "RightEyeYaw", "RightEyePitch"}
    np.testing.assert_allclose(cols["HeadYaw"], np.radians(live.head[:, 1]))
    np.testing.assert_allclose(cols["RightEyePitch"], np.radians(live.gaze[:, 1]))


def test_head_motion_needs_the_audio_and_bad_seeds_are_refused():
    with pytest.raises(LivelinessError, match="audio"):
        make_liveliness(LivelinessSettings(head_motion=True), 30, FPS)
    for seed in (-1, 1.5, True):
        with pytest.raises(LivelinessError, match="seed"):
            make_liveliness(LivelinessSettings(blinks=True, seed=seed), 30, FPS)

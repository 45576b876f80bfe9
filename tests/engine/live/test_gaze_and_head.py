"""Gaze saccades and head motion: reproducible, mostly ahead, within caps, zero mean, resting in silence."""

from __future__ import annotations

import numpy as np
import pytest

from scantalk_addon.errors import LivelinessError
from scantalk_addon.live.gaze import LOOK_KEYS, GazeSettings, gaze_angles, gaze_key_weights
from scantalk_addon.live.head_motion import HeadSettings, head_rotation

FPS = 30.0


def test_gaze_is_reproducible_by_seed_and_mostly_looks_ahead():
    s = GazeSettings(amplitude_deg=4.0)
    a = gaze_angles(1800, FPS, s, np.random.default_rng(0))
    assert np.array_equal(a, gaze_angles(1800, FPS, s, np.random.default_rng(0)))
    assert not np.array_equal(a, gaze_angles(1800, FPS, s, np.random.default_rng(1)))
    assert np.median(np.abs(a[:, 0])) < s.amplitude_deg and np.abs(a).max() <= 2.5 * s.amplitude_deg + 1e-9
    jumps = np.abs(np.diff(a, axis=0)).max(axis=1) > 0.05
    assert 0.5 * 1.2 * 60 < (np.diff(jumps.astype(int)) == 1).sum() < 2 * 1.2 * 60  # about `rate` saccades a second


def test_gaze_weights_turn_both_eyes_the_same_way_and_never_fire_opposite_keys():
    angles = np.array([[6.0, 0.0], [-3.0, 4.5], [0.0, -9.0]])
    w = gaze_key_weights(angles, GazeSettings(key_range_deg=30.0))
    assert set(w) == set(LOOK_KEYS)
    np.testing.assert_allclose(w["eyeLookOutLeft"], [0.2, 0, 0])
    np.testing.assert_allclose(w["eyeLookInRight"], [0.2, 0, 0])
    np.testing.assert_allclose(w["eyeLookInLeft"], [0, 0.1, 0])
    np.testing.assert_allclose(w["eyeLookUpRight"], [0, 0.15, 0])
    np.testing.assert_allclose(w["eyeLookDownLeft"], [0, 0, 0.3])
    for a, b in (("eyeLookInLeft", "eyeLookOutLeft"), ("eyeLookUpLeft", "eyeLookDownLeft")):
        assert not (w[a] * w[b]).any()


def _speechlike(n: int) -> np.ndarray:
    """Energy: 3 s phrases and 1 s silences."""
    t = np.arange(n) / FPS
    return np.where((t % 4.0) < 3.0, 0.5 + 0.5 * np.abs(np.sin(7 * t)), 0.0)


def test_head_rotation_stays_within_its_caps_has_zero_mean_and_rests_in_silence():
    e = _speechlike(1800)
    settings = HeadSettings(pitch_deg=3.0, yaw_deg=5.0, roll_deg=1.5)
    for seed in range(5):
        h = head_rotation(e, FPS, settings, np.random.default_rng(seed))
        assert (np.abs(h).max(axis=0) <= settings.caps() + 1e-12).all()
        assert np.abs(h.mean(axis=0)).max() <= 1e-9
        silent = e == 0
        assert (h[silent] == 0).all()  # the gate is zero there: the head is at rest
        assert np.sqrt((h[~silent] ** 2).mean()) > 0.5


def test_head_rotation_is_reproducible_by_seed_and_still_without_speech():
    e = _speechlike(300)
    a = head_rotation(e, FPS, HeadSettings(), np.random.default_rng(2))
    assert np.array_equal(a, head_rotation(e, FPS, HeadSettings(), np.random.default_rng(2)))
    assert not np.array_equal(a, head_rotation(e, FPS, HeadSettings(), np.random.default_rng(3)))
    assert (head_rotation(np.zeros(90), FPS, HeadSettings(), np.random.default_rng(0)) == 0).all()


@pytest.mark.parametrize("make", [lambda: GazeSettings(amplitude_deg=90).checked(), lambda: GazeSettings(rate_hz=0).checked(),
                                  lambda: HeadSettings(yaw_deg=-1).caps(), lambda: HeadSettings(roll_deg=float("inf")).caps(),
                                  lambda: head_rotation(np.array([0.5, np.nan]), FPS, HeadSettings(), np.random.default_rng(0))])
def test_unusable_settings_are_refused_with_a_liveliness_error(make):
    with pytest.raises(LivelinessError):
        make()


def test_object_deltas_turn_the_head_about_its_pivot_by_the_angles_in_the_networks_axes():
    """Blender: world = (loc + dloc) + D @ R @ (s x), D the delta rotation (XYZ Euler); the head pivot stays put
    and the mesh, seen in the network's space, turns by the asked pitch / yaw / roll."""
    from scantalk_addon.align.similarity import Similarity
    from scantalk_addon.live.head_motion import HEAD_PIVOT_M, _axis_rotations, object_deltas

    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    r_net = q * np.sign(np.linalg.det(q))
    to_net = Similarity.from_parts(0.01, r_net, [0.01, -0.02, 0.03])  # mesh in cm, turned
    q2, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    rot = q2 * np.sign(np.linalg.det(q2))  # the object's own rotation
    scale = 2.0
    angles = np.array([[3.0, -4.0, 1.5], [0.0, 0.0, 0.0]])
    euler, dloc = object_deltas(angles, to_net.matrix, rot, scale)

    def euler_xyz(e):
        return _axis_rotations(np.degrees(e)[None])[0]

    pivot = to_net.from_network(HEAD_PIVOT_M[None])[0]
    for t in range(len(angles)):
        d = euler_xyz(euler[t])
        def world(x, t=t, d=d):
            return dloc[t] + d @ rot @ (scale * x)

        np.testing.assert_allclose(world(pivot), rot @ (scale * pivot), atol=1e-9)
        x = pivot + rng.standard_normal(3)
        # back in the mesh's frame, the turn is the network-axes rotation
        moved_local = np.linalg.solve(scale * rot, world(x))
        expected = to_net.from_network((_axis_rotations(angles[t:t + 1])[0] @ (to_net.to_network(x[None])[0]
                                        - HEAD_PIVOT_M) + HEAD_PIVOT_M)[None])[0]
        np.testing.assert_allclose(moved_local, expected, atol=1e-9)


def test_eye_deltas_turn_the_gaze_left_and_up_in_the_eyes_parent_frame():
    """Looking left turns the gaze (+z in the network's space) towards +x, looking up towards +y; in a parent
    frame turned against the network's, the same turn, written in that frame."""
    from scantalk_addon.live.gaze import eye_deltas
    from scantalk_addon.live.head_motion import _axis_rotations

    frame = np.eye(3)
    left, up = eye_deltas(np.array([[10.0, 0.0], [0.0, 10.0]]), frame)
    gaze_left = _axis_rotations(np.degrees(left)[None])[0] @ [0, 0, 1.0]
    gaze_up = _axis_rotations(np.degrees(up)[None])[0] @ [0, 0, 1.0]
    assert gaze_left[0] > 0.17 and abs(gaze_left[1]) < 1e-9
    assert gaze_up[1] > 0.17 and abs(gaze_up[0]) < 1e-9
    q, _ = np.linalg.qr(np.random.default_rng(3).standard_normal((3, 3)))
    q *= np.sign(np.linalg.det(q))  # network axes -> the parent's frame
    (e,) = eye_deltas(np.array([[10.0, 0.0]]), q)
    np.testing.assert_allclose(_axis_rotations(np.degrees(e)[None])[0] @ (q @ [0, 0, 1.0]), q @ gaze_left, atol=1e-12)

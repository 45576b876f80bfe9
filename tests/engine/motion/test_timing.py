"""Frame mapping maths (scantalk_addon.motion.timing): model fps -> scene fps, Mesh Cache and shape-key keys."""

import numpy as np
import pytest

from scantalk_addon.motion import timing


@pytest.mark.parametrize(
    "fps, base, expected", [(30, 1.0, 30.0), (24, 1.0, 24.0), (30, 1.001, 30 / 1.001), (25, 1.0, 25.0)]
)
def test_scene_rate(fps, base, expected):
    assert timing.scene_rate(fps, base) == pytest.approx(expected)


def test_scene_rate_refuses_nonsense():
    with pytest.raises(ValueError):
        timing.scene_rate(0, 1.0)
    with pytest.raises(ValueError):
        timing.scene_rate(24, 0.0)


@pytest.mark.parametrize("scene_fps, model_fps", [(30, 30), (24, 30), (25, 25), (60, 30), (30, 25), (30 / 1.001, 30)])
def test_output_frame_times_follow_the_rule(scene_fps, model_fps):
    t = timing.output_frame_times(10, 7, scene_fps, model_fps)
    np.testing.assert_allclose(t, 7 + np.arange(10) * scene_fps / model_fps)


@pytest.mark.parametrize("scene_fps, model_fps, start", [(30, 30, 1), (24, 30, 1), (24, 30, 13), (60, 25, 0), (30 / 1.001, 30, 5)])
def test_mesh_cache_sample_lands_on_output_frames(scene_fps, model_fps, start):
    mc = timing.mesh_cache_timing(start, scene_fps, model_fps)
    t = timing.output_frame_times(50, start, scene_fps, model_fps)
    samples = np.array([timing.mesh_cache_sample(f, mc) for f in t])
    np.testing.assert_allclose(samples, np.arange(50), atol=1e-9)


def test_mesh_cache_identity_at_equal_rates():
    mc = timing.mesh_cache_timing(1, 30, 30)
    assert (mc.frame_start, mc.frame_scale) == (1.0, 1.0)


def test_frame_end_is_extended_never_shortened():
    # 115 frames at 30 fps on a 24 fps scene from frame 1: last output at 1 + 114 * 0.8 = 92.2 -> 93
    assert timing.last_scene_frame(115, 1, 24, 30) == 93
    assert timing.extended_frame_end(250, 115, 1, 24, 30) == 250
    assert timing.extended_frame_end(40, 115, 1, 24, 30) == 93
    # equal rates: last output frame lands exactly on a whole frame, no extra frame
    assert timing.last_scene_frame(115, 1, 30, 30) == 115


def test_keyframe_table_shape_and_values():
    kt = timing.shape_key_keyframes(4, 1, 24, 30)
    assert kt.counts.tolist() == [2, 3, 3, 2]
    assert kt.co.dtype == np.float32 and kt.co.shape == (10, 2)
    np.testing.assert_allclose(kt.key(0), [[1.0, 1.0], [1.8, 0.0]], atol=1e-6)
    np.testing.assert_allclose(kt.key(1), [[1.0, 0.0], [1.8, 1.0], [2.6, 0.0]], atol=1e-6)
    np.testing.assert_allclose(kt.key(3), [[2.6, 0.0], [3.4, 1.0]], atol=1e-6)


def test_single_frame_clip_has_one_keyframe():
    kt = timing.shape_key_keyframes(1, 5, 24, 30)
    assert kt.counts.tolist() == [1]
    np.testing.assert_allclose(kt.co, [[5.0, 1.0]])


def _linear_eval(points, x):
    """What a LINEAR F-curve with constant extrapolation returns at x."""
    return float(np.interp(x, points[:, 0], points[:, 1]))


@pytest.mark.parametrize("scene_fps, model_fps", [(30, 30), (24, 30), (25, 30), (60, 25), (30 / 1.001, 30)])
def test_keyed_weights_reproduce_linear_interpolation(scene_fps, model_fps):
    rng = np.random.default_rng(0)
    T, V, start = 12, 5, 3
    rest = rng.normal(size=(V, 3))
    frames = rest + 0.01 * rng.normal(size=(T, V, 3))
    kt = timing.shape_key_keyframes(T, start, scene_fps, model_fps)
    for f in np.linspace(start - 2, start + T * scene_fps / model_fps + 2, 57):
        w = np.array([_linear_eval(kt.key(i).astype(np.float64), f) for i in range(T)])
        np.testing.assert_allclose(w, timing.shape_key_weights(f, T, start, scene_fps, model_fps), atol=1e-5)
        assert w.sum() == pytest.approx(1.0, abs=1e-5)
        mixed = rest + np.tensordot(w, frames - rest, axes=1)
        np.testing.assert_allclose(mixed, timing.expected_pose(frames, f, start, scene_fps, model_fps), atol=1e-6)


def test_expected_pose_hits_frames_and_midpoints():
    frames = np.arange(4 * 2 * 3, dtype=np.float32).reshape(4, 2, 3)
    np.testing.assert_allclose(timing.expected_pose(frames, 1, 1, 30, 30), frames[0])
    np.testing.assert_allclose(timing.expected_pose(frames, 3, 1, 30, 30), frames[2])
    np.testing.assert_allclose(timing.expected_pose(frames, 2.5, 1, 30, 30), (frames[1] + frames[2]) / 2)
    # 24 fps scene: scene frame 2 is model frame 1.25
    np.testing.assert_allclose(timing.expected_pose(frames, 2, 1, 24, 30), frames[1] * 0.75 + frames[2] * 0.25)
    # clamped outside the clip
    np.testing.assert_allclose(timing.expected_pose(frames, -10, 1, 24, 30), frames[0])
    np.testing.assert_allclose(timing.expected_pose(frames, 100, 1, 24, 30), frames[3])

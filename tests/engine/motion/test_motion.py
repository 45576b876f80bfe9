"""Motion controls (motion.py) on the network's real output, and through pipeline.animate."""


import numpy as np
import pytest

from scantalk_addon.errors import MotionError, RegionError
from scantalk_addon.mesh.meshio import load_mesh
from scantalk_addon.motion.controls import MotionControls, apply_motion, blend_envelope



@pytest.fixture(scope="module")
def case(oracle_dir):
    """The oracle's decimated-FLAME case: rest mesh, the engine's expected output, displacements."""
    mesh = load_mesh(oracle_dir / "flame_decimated.ply")
    rest = mesh.vertices.astype(np.float32)
    expected = np.load(oracle_dir / "decimated_speech_a_expected.npy")
    return mesh, rest, expected, expected - rest[None]


def test_defaults_return_the_network_output_itself(case):
    disp = case[3]
    assert apply_motion(disp, MotionControls()) is disp
    assert apply_motion(disp, None) is disp
    assert MotionControls().is_default and not MotionControls(offset=1).is_default


def test_strength_scales_and_the_input_is_not_modified(case):
    disp = case[3]
    before = disp.copy()
    out = apply_motion(disp, MotionControls(strength=0.5))
    assert np.array_equal(out, disp * np.float32(0.5)) and out.dtype == np.float32
    assert np.array_equal(disp, before)


def test_offset_shifts_whole_frames_with_rest_pose_outside(case):
    disp = case[3]
    early = apply_motion(disp, MotionControls(offset=-2))
    late = apply_motion(disp, MotionControls(offset=3))
    assert early.shape == late.shape == disp.shape  # frame count unchanged
    assert np.array_equal(early[:-2], disp[2:]) and not early[-2:].any()  # frame t shows t+2: earlier
    assert np.array_equal(late[3:], disp[:-3]) and not late[:3].any()
    assert not apply_motion(disp, MotionControls(offset=len(disp))).any()


def test_smoothing_is_zero_phase_and_damps_the_frame_to_frame_jitter(case):
    disp = case[3]
    out = apply_motion(disp, MotionControls(smoothing=4))
    assert out.shape == disp.shape and out.dtype == np.float32
    jitter = lambda a: np.sqrt((np.diff(a, axis=0) ** 2).mean())  # noqa: E731
    assert jitter(out) < 0.7 * jitter(disp)
    # no lag: the smoothed motion lines up best with the original at shift 0, not a frame later
    a = disp.reshape(len(disp), -1) - disp.reshape(len(disp), -1).mean(0)
    b = out.reshape(len(out), -1) - out.reshape(len(out), -1).mean(0)
    lags = range(-3, 4)
    corr = [float((a[max(0, -s):len(a) - max(0, s)] * b[max(0, s):len(b) - max(0, -s)]).sum()) for s in lags]
    assert list(lags)[int(np.argmax(corr))] == 0
    # a pulse keeps its centre and its area (the filter is symmetric and normalised)
    pulse = np.zeros((41, 1, 3), np.float32)
    pulse[20] = 1.0
    spread = apply_motion(pulse, MotionControls(smoothing=5))[:, 0, 0]
    assert int(np.argmax(spread)) == 20 and spread.sum() == pytest.approx(1.0, abs=1e-5)
    half = spread / spread.max()  # smoothing = the full width at half maximum, in frames
    assert np.interp(0.5, half[:21], np.arange(21)) == pytest.approx(20 - 2.5, abs=0.1)


def test_blend_frames_ease_from_and_to_the_rest_pose(case):
    disp = case[3]
    n = 10
    out = apply_motion(disp, MotionControls(blend_frames=n))
    assert not out[0].any() and not out[-1].any()
    assert np.array_equal(out[n:len(disp) - n], disp[n:len(disp) - n])
    env = blend_envelope(len(disp), n)
    assert np.all(np.diff(env[: n + 1]) > 0) and np.all(np.diff(env[-n - 1:]) < 0)
    assert np.allclose(out, disp * env[:, None, None], atol=1e-7)
    short = blend_envelope(5, 10)  # ramps meet in a short clip: it never jumps to full motion
    assert short.max() < 1.0 and short[0] == short[-1] == 0.0


@pytest.mark.parametrize(("kwargs", "error", "words"), [
    ({"smoothing": -1}, MotionError, "smoothing"),
    ({"smoothing": float("nan")}, MotionError, "smoothing"),
    ({"smoothing": 1000}, MotionError, "30"),
    ({"offset": 1.5}, MotionError, "whole number"),
    ({"offset": True}, MotionError, "offset"),
    ({"offset": 10_000}, MotionError, "-300 to 300"),
    ({"blend_frames": -2}, MotionError, "blend_frames"),
    ({"blend_frames": "3"}, MotionError, "blend_frames"),
    ({"strength": 3}, RegionError, "strength"),
], ids=["neg-smoothing", "nan-smoothing", "huge-smoothing", "half-offset", "bool-offset", "huge-offset",
        "neg-blend", "str-blend", "strength"])
def test_bad_controls_are_refused_with_the_range(kwargs, error, words):
    with pytest.raises(error, match=words):
        MotionControls(**kwargs)


def test_integral_floats_are_whole_frames():
    assert MotionControls(offset=-2.0, blend_frames=np.int64(3)) == MotionControls(offset=-2, blend_frames=3)


def test_pipeline_applies_the_controls_to_the_network_output(oracle_dir, case, tmp_path):
    """animate(motion=...) = rest + apply_motion(the engine's default output - rest), to the oracle tolerance."""
    from scantalk_addon.pipeline import animate

    mesh, rest, expected, disp = case
    controls = MotionControls(strength=0.8, smoothing=2.5, offset=-1, blend_frames=4)
    anim = animate(mesh.vertices, mesh.triangles, oracle_dir / "speech_a_16k.wav", oracle_dir / "scantalk_random.pth.tar",
                   style="biwi", motion=controls, cache_dir=tmp_path, threads=2)
    want = rest[None] + apply_motion(disp, controls)
    assert anim.frames.shape == expected.shape and anim.scale == 1.0
    assert np.abs(anim.frames - want).max() <= 1e-5
    with pytest.raises(ValueError, match="not two different values"):
        animate(mesh.vertices, mesh.triangles, oracle_dir / "speech_a_16k.wav", oracle_dir / "scantalk_random.pth.tar",
                strength=0.5, motion=controls)

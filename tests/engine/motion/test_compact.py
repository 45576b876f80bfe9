"""compact.py: K basis shapes + weights on the network's real output (the oracle's FLAME case)."""

import warnings

import numpy as np
import pytest

from scantalk_addon.formats.compact_files import save_npz
from scantalk_addon.motion.compact import OFFSET_NAME, Compact, _rebase, compact, compact_animation
from scantalk_addon.errors import MotionError
from scantalk_addon.mesh.meshio import load_mesh



@pytest.fixture(scope="module")
def flame(oracle_dir):
    """FLAME rest mesh and the engine's output on speech b (115 frames, 5,023 vertices)."""
    mesh = load_mesh(oracle_dir / "FLAME_sample.ply")
    rest = mesh.vertices.astype(np.float32)
    frames = np.load(oracle_dir / "flame_speech_b_expected.npy")
    return rest, frames, frames - rest[None]


def vertex_errors(result: Compact, disp: np.ndarray) -> np.ndarray:
    """(T, V) distances, recomputed here from the stored float32 arrays (offset + weights @ basis)."""
    rec = np.einsum("tk,kvc->tvc", result.weights.astype(np.float64), result.basis.astype(np.float64))
    rec += result.offset.astype(np.float64)[None]
    return np.linalg.norm(rec - disp, axis=2)


def test_every_frame_meets_the_target_with_the_fewest_shapes(flame):
    rest, frames, disp = flame
    result = compact_animation(frames, rest, max_error=2e-4, max_k=128)
    err = vertex_errors(result, disp)
    assert not result.capped and 0 < result.k < len(disp)
    assert err.max() <= 2e-4 and result.max_error == pytest.approx(err.max(), rel=1e-4)
    assert result.rms_error == pytest.approx(np.sqrt((err**2).mean()), rel=1e-4)
    assert np.allclose(result.frame_errors, err.max(axis=1), rtol=1e-4, atol=1e-8)  # float32 sums
    assert result.basis.shape == (result.k, disp.shape[1], 3) and result.weights.shape == (len(disp), result.k)
    assert result.basis.dtype == result.weights.dtype == np.float32
    # one shape fewer does not meet the target: K is the smallest
    with pytest.warns(UserWarning, match="above the 0.200 mm target"):
        fewer = compact(disp, max_error=2e-4, max_k=result.k - 1)
    assert fewer.capped and fewer.max_error > 2e-4
    # a looser target needs fewer shapes
    assert compact(disp, max_error=1e-3, max_k=128).k < result.k


def test_weights_lie_in_zero_to_one_with_the_constant_in_the_offset_shape(flame):
    """Every weight in [0, 1] (Blender's default sliders, what its glTF importer and game engines
    accept); each key peaks at exactly 1, a re-based one reaches exactly 0; the offset key carries
    the constant, and the keys a writer makes reproduce the reconstruction."""
    disp = flame[2]
    with pytest.warns(UserWarning):  # 32 shapes do not reach 0.5 mm on this output; the range holds anyway
        result = compact(disp, max_error=5e-4, max_k=32)
    w = result.weights
    assert w.min() >= 0.0 and w.max() <= 1.0 and np.all(w.max(axis=0) == 1.0)
    rebased = w.min(axis=0) == 0.0
    assert rebased.sum() >= result.k - 1, w.min(axis=0)  # SVD shapes swing both ways: nearly all are re-based
    assert result.has_offset and result.offset.dtype == np.float32 and result.offset.shape == disp.shape[1:]
    # the reported error is that of the arrays as written, offset included
    assert result.max_error == pytest.approx(vertex_errors(result, disp).max(), rel=1e-4)
    names, shapes, keyed = result.keys()
    assert names == [f"ScanTalk_B{k:02d}" for k in range(result.k)] + [OFFSET_NAME]
    assert shapes.shape == (result.k + 1, *disp.shape[1:]) and keyed.shape == (len(disp), result.k + 1)
    assert np.array_equal(keyed[:, -1], np.ones(len(disp))) and np.array_equal(keyed[:, :-1], w)
    assert np.array_equal(shapes[-1], result.offset) and np.array_equal(shapes[:-1], result.basis)
    rec = np.einsum("tk,kvc->tvc", keyed.astype(np.float64), shapes.astype(np.float64))
    assert np.abs(rec - result.reconstruct()).max() <= 1e-7


def test_rebasing_keeps_the_reconstruction_to_float32_rounding():
    """u @ shapes + offset == w @ b for signed weights w that peak at +1 (the form before the re-base)."""
    rng = np.random.default_rng(5)
    w = rng.uniform(-1.0, 1.0, size=(300, 6))
    w /= w.max(axis=0)  # each column peaks at exactly +1; its minimum is below 0
    w[:, 5] = np.abs(w[:, 5]) / np.abs(w[:, 5]).max()  # one column never below 0: kept as it is
    b = rng.normal(scale=1e-2, size=(6, 900))
    u, shapes, off = _rebase(w, b)
    assert u.dtype == shapes.dtype == off.dtype == np.float32
    assert u.min() == 0.0 and u.max() == 1.0 and np.all(u.min(axis=0)[:5] == 0.0) and np.all(u.max(axis=0) == 1.0)
    assert np.array_equal(u[:, 5], w[:, 5].astype(np.float32)) and np.array_equal(shapes[5], b[5].astype(np.float32))
    want = w @ b
    got = u.astype(np.float64) @ shapes.astype(np.float64) + off.astype(np.float64)
    assert np.abs(got - want).max() <= 8 * np.finfo(np.float32).eps * np.abs(want).max()


def test_a_motion_whose_weights_never_go_negative_needs_no_offset_key():
    rng = np.random.default_rng(7)
    shape = rng.normal(scale=3e-3, size=(1, 400, 3)).astype(np.float32)
    w = np.abs(np.sin(np.linspace(0.0, 9.0, 90)))[:, None].astype(np.float32)  # jaw opening: 0..1, never below
    result = compact(np.einsum("tk,kvc->tvc", w, shape), max_error=1e-6)
    assert result.k == 1 and not result.has_offset and not result.offset.any()
    names, shapes, keyed = result.keys()
    assert names == ["ScanTalk_B00"] and shapes.shape == (1, 400, 3) and keyed.shape == (90, 1)


def test_the_cap_keeps_max_k_shapes_reports_the_error_and_warns(flame):
    disp = flame[2]
    with pytest.warns(UserWarning, match="4 compact shapes reach a max error of"):
        result = compact(disp, max_k=4)
    err = vertex_errors(result, disp)
    assert result.capped and result.k == 4
    assert result.max_error == pytest.approx(err.max(), rel=1e-4) and result.max_error > result.target
    assert result.summary()["capped"] is True


def test_the_target_is_in_network_metres_whatever_the_callers_units(flame):
    disp = flame[2][:60]
    in_metres = compact(disp, max_error=1e-3, max_k=64)
    in_cm = compact(disp * 100.0, max_error=1e-3, max_k=64, scale=0.01)  # a head modelled in centimetres
    assert 1 < in_metres.k < len(disp) and in_metres.max_error <= 1e-3
    assert in_cm.k == in_metres.k and in_cm.target == pytest.approx(0.1)
    assert in_cm.max_error_m == pytest.approx(in_metres.max_error_m, rel=1e-3)
    assert np.allclose(in_cm.basis, in_metres.basis * 100.0, atol=1e-5)


def test_still_vertices_stay_exactly_still_and_nothing_moving_needs_no_shape(flame):
    disp = flame[2][:60].copy()
    disp[:, 1000:] = 0.0  # a region: only the first 1,000 vertices move
    result = compact(disp, max_error=3e-4, max_k=64)
    assert not result.basis[:, 1000:].any() and not result.offset[1000:].any()
    assert vertex_errors(result, disp).max() <= 3e-4
    nothing = compact(np.zeros((7, 20, 3), np.float32))
    assert nothing.k == 0 and nothing.basis.shape == (0, 20, 3) and nothing.weights.shape == (7, 0)
    assert not nothing.has_offset and nothing.keys()[0] == []
    assert nothing.max_error == 0.0


def test_an_exactly_low_rank_motion_gives_its_rank():
    rng = np.random.default_rng(3)
    shapes = rng.normal(scale=3e-3, size=(5, 900, 3)).astype(np.float32)
    weights = np.cumsum(rng.normal(size=(400, 5)), axis=0).astype(np.float32)  # smooth-ish curves
    disp = np.einsum("tk,kvc->tvc", weights, shapes).astype(np.float32)
    result = compact(disp, max_error=1e-6)
    assert result.k == 5 and result.max_error <= 1e-6


def test_npz_holds_plain_arrays(flame, tmp_path):
    result = compact(flame[2][:40], max_error=5e-4, max_k=64)
    path = save_npz(tmp_path / "c.npz", result, fps=30)
    with np.load(path, allow_pickle=False) as z:
        assert set(z.files) == {"basis", "weights", "offset", "fps", "k", "max_error", "rms_error", "max_error_m"}
        assert np.array_equal(z["basis"], result.basis) and np.array_equal(z["weights"], result.weights)
        assert np.array_equal(z["offset"], result.offset)
        assert int(z["fps"]) == 30 and int(z["k"]) == result.k and float(z["max_error"]) == result.max_error


@pytest.mark.parametrize(("kwargs", "words"), [
    ({"max_error": 0.0}, "above 0"), ({"max_error": float("nan")}, "above 0"), ({"max_error": "x"}, "number"),
    ({"max_k": 0}, "1 to 256"), ({"max_k": 1000}, "1 to 256"), ({"max_k": 2.5}, "whole number"),
])
def test_bad_settings_are_refused(kwargs, words):
    with warnings.catch_warnings(), pytest.raises(MotionError, match=words):
        compact(np.ones((3, 4, 3), np.float32), **kwargs)

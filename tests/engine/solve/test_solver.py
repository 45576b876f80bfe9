"""The rig solve (solve/solver.py) on a real rig no one here made: the ICT Face Model's 53 ARKit-style keys.

Known weights -> motion -> solve must give the weights back; the same on a copy of the rig in mm, Z up, with its
vertices shuffled and its keys renamed; symmetric motion gives symmetric weights; exclusive pairs never both
fire; keys that cannot move the region are left out; bad input is refused without a half result.
"""

from __future__ import annotations

import numpy as np
import pytest
from rig_motion import known_weights, load_ict, mirror_map, mirror_rig, mirrored, motion_of
from scipy.spatial import cKDTree

from scantalk_addon.errors import RigError
from scantalk_addon.solve.names import match_rig
from scantalk_addon.solve.solver import (Rig, SolveSettings, measure_residual, residual_frames, smoothing_rows,
                                        solve, unexplained)

FRAMES = 150


@pytest.fixture(scope="module")
def ict(testdata_dir):
    neutral, deltas, names, _ = load_ict(testdata_dir)
    return Rig.from_arrays(neutral, deltas, names)


@pytest.fixture(scope="module")
def truth(ict):
    """Known weights: sin² bumps of 0.5-2 s, <= 8 keys per frame, exclusive pairs respected; and their motion."""
    weights = known_weights(FRAMES, list(ict.names), match_rig(ict.names).exclusive, seed=7, lengths=(15, 60))
    return weights, motion_of(ict.neutral, ict.deltas, weights)


@pytest.fixture(scope="module")
def solved(ict, truth):
    return solve(ict, truth[1], fps=30, mm_per_unit=10.0)  # the ICT rig is in cm


def test_known_weights_come_back_with_the_default_settings(solved, truth) -> None:
    error = np.abs(solved.weights - truth[0])
    assert error.mean() <= 0.02 and error.max() <= 0.10
    assert solved.weights.dtype == np.float32 and solved.weights.min() >= 0.0 and solved.weights.max() <= 1.0
    assert solved.converged and solved.no_effect == ()


def test_without_smoothing_and_symmetry_the_mesh_comes_back_within_a_tenth_of_a_mm(ict, truth) -> None:
    """The data term alone is exact; the default regularisers' bias is measured in bench_solve.py."""
    got = solve(ict, truth[1], fps=30, settings=SolveSettings(symmetry=0.0, smooth_acceleration=0.0),
                mm_per_unit=10.0)
    assert got.residual_mm.max <= 0.1
    assert np.abs(got.weights - truth[0]).max() <= 0.02


def test_with_the_default_settings_the_mesh_comes_back_within_a_tenth_of_a_mm(solved, ict, truth) -> None:
    """Rig-exact motion leaves nothing unexplained, so the residual-aware smoothing stands back and the fast
    bumps keep their speed (full-strength smoothing everywhere costs about 0.3 mm here)."""
    assert solved.residual_mm.max <= 0.1
    full = solve(ict, truth[1], fps=30, settings=SolveSettings(smooth_residual=0.0), mm_per_unit=10.0)
    assert full.residual_mm.max > 2.0 * solved.residual_mm.max, "the test should see the smoothing's cost"


def test_the_unexplained_share_is_about_0_for_rig_motion_and_large_for_noise(ict, truth) -> None:
    k = len(ict.names)
    b = ict.deltas.reshape(k, -1)
    g = b.astype(np.float64) @ b.T.astype(np.float64)
    rng = np.random.default_rng(8)
    for motion, lo, hi in ((truth[1], 0.0, 0.01), (truth[1] + rng.normal(scale=0.03, size=truth[1].shape), 0.03, 1.0)):
        d = (motion.reshape(len(motion), -1) - ict.neutral.reshape(-1)).astype(np.float32)
        share = unexplained(g, (d @ b.T).astype(np.float64), np.einsum("ij,ij->i", d, d, dtype=np.float64))
        assert share.shape == (FRAMES,) and lo <= share.min() and share.max() <= hi
    assert smoothing_rows(np.array([0.0, 0.0, 0.2, 0.0, 0.0, 0.0]), 0.1, 2).tolist() == [1.0, 1.0, 1.0, 0.0]
    assert smoothing_rows(np.array([0.05, 0.05]), 0.1, 1).tolist() == [pytest.approx(1 / 3)]
    assert smoothing_rows(np.zeros(5), 0.0, 2).tolist() == [1.0, 1.0, 1.0]


def test_the_residual_is_reported_in_object_units_and_in_mm(solved, ict, truth) -> None:
    res = solved.residual
    assert res.frame_max.shape == (FRAMES,) == res.frame_rms.shape
    assert res.max == pytest.approx(res.frame_max.max()) and res.rms <= res.max
    assert solved.residual_mm.max == pytest.approx(10.0 * res.max)
    direct = residual_frames(ict, truth[1], solved.weights)
    assert np.sqrt((direct ** 2).sum(axis=2)).max() == pytest.approx(res.max, rel=1e-4)
    assert measure_residual(ict, truth[1], truth[0].astype(np.float32)).max < 1e-4  # the truth itself: ~0


def test_the_same_rig_in_mm_z_up_shuffled_and_renamed_gives_the_same_weights(ict, truth, solved) -> None:
    rng = np.random.default_rng(1)
    order = rng.permutation(len(ict.neutral))
    rot = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # Y up -> Z up
    neutral = (ict.neutral @ rot.T * 10.0)[order]
    deltas = (ict.deltas @ rot.T * 10.0)[:, order]
    live_link = [n.replace("_L", "Left").replace("_R", "Right") for n in ict.names]
    live_link = [n[0].upper() + n[1:] for n in live_link]
    other = Rig.from_arrays(neutral + [0.0, 0.0, 1500.0], deltas, live_link)  # standing height, in mm
    motion = ((truth[1] @ rot.T * 10.0) + [0.0, 0.0, 1500.0])[:, order]
    got = solve(other, motion, fps=30, mm_per_unit=1.0)
    assert np.abs(got.weights - solved.weights).max() < 2e-3
    error = np.abs(got.weights - truth[0])
    assert error.mean() <= 0.02 and error.max() <= 0.10
    assert got.match.arkit == match_rig(ict.names).arkit
    assert got.residual_mm.max == pytest.approx(solved.residual_mm.max, rel=0.05, abs=1e-3)


@pytest.fixture(scope="module")
def symmetric_weights(ict):
    match = match_rig(ict.names)
    weights = known_weights(90, list(ict.names), match.exclusive, seed=3, lengths=(15, 60))
    for a, b in match.pairs:
        weights[:, b] = weights[:, a]
    return weights


def test_the_motion_of_symmetric_weights_gives_symmetric_weights(ict, symmetric_weights) -> None:
    got = solve(ict, motion_of(ict.neutral, ict.deltas, symmetric_weights), fps=30)
    assert max(np.abs(got.weights[:, a] - got.weights[:, b]).max() for a, b in got.match.pairs) <= 0.02


def test_a_mirror_symmetric_motion_gives_nearly_symmetric_weights(ict, symmetric_weights) -> None:
    """The motion mirrored across x = 0 and averaged with itself. The ICT rig's own left and right keys are not
    exact mirrors (mouthLowerDown_L mirrored differs from _R), so the best fit is not symmetric either: 0.025 on
    this 90-frame clip, 0.06-0.10 on bench_solve.py's 600 frames (the issue's target is 0.02: a miss, see
    docs/rig-solve.md). The bound guards this clip against getting worse."""
    motion = motion_of(ict.neutral, ict.deltas, symmetric_weights)
    _, mirror = cKDTree(ict.neutral).query(ict.neutral * [-1.0, 1.0, 1.0])
    disp = motion - ict.neutral
    symmetric = ict.neutral + 0.5 * (disp + disp[:, mirror] * [-1.0, 1.0, 1.0])
    got = solve(ict, symmetric.astype(np.float32), fps=30)
    gaps = [np.abs(got.weights[:, a] - got.weights[:, b]).max() for a, b in got.match.pairs]
    assert max(gaps) <= 0.03


DIRECTIONS = (("jawLeft", "jawRight"), ("mouthLeft", "mouthRight"))


def test_on_a_rig_with_mirror_image_keys_a_mirror_symmetric_motion_gives_symmetric_weights(ict, symmetric_weights
                                                                                          ) -> None:
    """The issue's symmetry target where it can hold: the ICT rig rebuilt so that every right key is its left key
    reflected across x = 0 (rig_motion.mirror_rig), and a motion that is its own mirror image."""
    match = match_rig(ict.names)
    rig = Rig.from_arrays(ict.neutral, mirror_rig(ict.neutral, ict.deltas, list(ict.names), match.pairs, DIRECTIONS),
                          ict.names)
    weights = symmetric_weights.copy()
    weights[:, [ict.names.index(n) for pair in DIRECTIONS for n in pair]] = 0.0  # a symmetric face looks ahead
    disp = motion_of(rig.neutral, rig.deltas, weights) - rig.neutral
    symmetric = (rig.neutral + 0.5 * (disp + mirrored(disp, mirror_map(rig.neutral)))).astype(np.float32)
    got = solve(rig, symmetric, fps=30)
    assert max(np.abs(got.weights[:, a] - got.weights[:, b]).max() for a, b in match.pairs) <= 0.02
    assert np.abs(got.weights - weights).max() <= 0.02


def test_exclusive_pairs_never_both_fire(ict, truth) -> None:
    rng = np.random.default_rng(5)
    noisy = truth[1] + rng.normal(scale=0.02, size=truth[1].shape).astype(np.float32)
    got = solve(ict, noisy, fps=30)
    for a, b in got.match.exclusive:
        assert not ((got.weights[:, a] > 0) & (got.weights[:, b] > 0)).any(), (ict.names[a], ict.names[b])
    free = solve(ict, noisy, fps=30, settings=SolveSettings(exclusive=False))
    assert any(((free.weights[:, a] > 0) & (free.weights[:, b] > 0)).any() for a, b in got.match.exclusive), \
        "the noise should make some pair fire together without the rule, or this test protects nothing"


def test_default_smoothing_lowers_the_weights_jitter_on_noisy_motion(ict, truth) -> None:
    rng = np.random.default_rng(6)
    noisy = truth[1] + rng.normal(scale=0.03, size=truth[1].shape).astype(np.float32)
    rough = solve(ict, noisy, fps=30, settings=SolveSettings(smooth_acceleration=0.0))
    smooth = solve(ict, noisy, fps=30)
    jitter = [np.abs(np.diff(s.weights.astype(np.float64), n=2, axis=0)).mean() for s in (rough, smooth)]
    assert jitter[1] <= 0.5 * jitter[0]
    assert smooth.residual.rms <= 1.05 * rough.residual.rms


def test_keys_that_do_not_move_the_region_are_reported_and_left_out(ict, truth) -> None:
    region = np.zeros(len(ict.neutral), dtype=np.float32)
    region[17039:21451] = 1.0  # the teeth: only the jaw keys move them
    got = solve(ict, truth[1], fps=30, region=region)
    assert set(got.no_effect) == set(ict.names) - {"jawOpen", "jawForward", "jawLeft", "jawRight"}
    left_out = [ict.names.index(n) for n in got.no_effect]
    assert (got.weights[:, left_out] == 0).all() and not got.solved[left_out].any()
    assert any("do not move the region" in w for w in got.warnings)


def test_keys_narrow_the_set_and_gain_offset_apply_after_the_solve(ict, truth, solved) -> None:
    got = solve(ict, truth[1], fps=30, keys=["jawOpen", "mouthClose"])
    others = [i for i, n in enumerate(ict.names) if n not in ("jawOpen", "mouthClose")]
    assert (got.weights[:, others] == 0).all() and got.weights[:, ict.names.index("jawOpen")].max() > 0
    jaw = ict.names.index("jawOpen")
    scaled = solve(ict, truth[1], fps=30, gain={"jawOpen": 2.0}, offset={"jawOpen": 0.1})
    assert np.allclose(scaled.weights[:, jaw], np.clip(2.0 * solved.weights[:, jaw] + 0.1, 0, 1), atol=1e-5)


@pytest.mark.parametrize("change, message", [
    (lambda rig, m: (rig, m[:, :100]), "moves 100 vertices but the rig has"),
    (lambda rig, m: (rig, np.where(np.arange(m.shape[1])[None, :, None] == 5, np.nan, m)), "NaN"),
    (lambda rig, m: (rig, m[0]), "must be \\(frames, vertices, 3\\)"),
])
def test_bad_motion_is_refused_with_what_is_wrong(ict, truth, change, message) -> None:
    rig, motion = change(ict, truth[1][:4])
    with pytest.raises(RigError, match=message):
        solve(rig, motion, fps=30)


def test_bad_rigs_and_options_are_refused(ict, truth) -> None:
    with pytest.raises(RigError, match="no shape keys"):
        Rig.from_arrays(ict.neutral, np.zeros((0,) + ict.neutral.shape), [])
    with pytest.raises(RigError, match="repeat"):
        Rig.from_arrays(ict.neutral, ict.deltas[:2], ["a", "a"])
    with pytest.raises(RigError, match="none of the chosen shape keys moves the region"):
        solve(Rig.from_arrays(ict.neutral, np.zeros((2,) + ict.neutral.shape), ["a", "b"]), truth[1][:3], fps=30)
    with pytest.raises(RigError, match="does not have: nope"):
        solve(ict, truth[1][:3], fps=30, keys=["nope"])
    with pytest.raises(RigError, match="region is empty"):
        solve(ict, truth[1][:3], fps=30, region=np.zeros(len(ict.neutral)))
    with pytest.raises(RigError, match="sparsity"):
        SolveSettings(sparsity=-1.0)

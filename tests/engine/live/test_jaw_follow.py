"""Jaw follow by fit: teeth and tongue follow the bone, rigidly, where a plain rigid chin fit falls short.

The ICT head with its teeth and tongue taken out of every key and its jawOpen driven alone (0 -> 1 -> 0
over 60 frames) on the skin: the followed lower teeth and tongue must move rigidly and land, at every
frame, within a mean of 15 % of their own motion from where the rig's real jawOpen puts them.
"""

from __future__ import annotations

import numpy as np
import pytest

from scantalk_addon.errors import LivelinessError
from scantalk_addon.live import jaw_follow
from scantalk_addon.live.jaw_follow import chin_rigid, fit_jaw, follow, rig_positions


@pytest.fixture(scope="module")
def jaw_case(ict_placed) -> dict:
    v, d, names, parts = ict_placed["neutral"], ict_placed["deltas"], ict_placed["names"], ict_placed["parts"]
    jaw = d[names.index("jawOpen")]
    inner = np.zeros(len(v), dtype=bool)
    for p in ("teeth", "gums_and_tongue"):
        inner[slice(*parts[p])] = True
    followed = np.flatnonzero(inner & (np.linalg.norm(jaw, axis=1) > 1e-3))  # the lower teeth and the tongue
    w = np.concatenate([np.linspace(0, 1, 31), np.linspace(1, 0, 31)[1:-1]])
    frames = v[None] + w[:, None, None] * np.where(inner[:, None], 0.0, jaw)[None]
    weights = np.zeros((len(w), len(names)))
    weights[:, names.index("jawOpen")] = w
    target = rig_positions(v, d, weights, followed)
    return {"v": v, "frames": frames, "followed": followed, "target": target, "w": w,
            "to_network": ict_placed["to_network"], "skin": ict_placed["shells"].fit_mask}


def _error_ratio(case: dict, placed: np.ndarray) -> np.ndarray:
    own = np.linalg.norm(case["target"] - case["v"][case["followed"]], axis=2).mean(axis=1)
    err = np.linalg.norm(placed - case["target"], axis=2).mean(axis=1)
    return err[own > 0] / own[own > 0]


def test_followed_teeth_and_tongue_land_within_15_percent_of_the_rigs_jaw_at_every_frame(jaw_case):
    motion = fit_jaw(jaw_case["v"], jaw_case["frames"], jaw_case["to_network"], candidates=jaw_case["skin"])
    out = follow(jaw_case["frames"], jaw_case["v"], jaw_case["followed"], motion)
    assert _error_ratio(jaw_case, out[:, jaw_case["followed"]]).max() <= 0.15
    assert np.degrees(np.abs(motion.angles)).max() > 20  # it reaches the bone's 25 degrees, not the skin's
    others = np.setdiff1d(np.arange(len(jaw_case["v"])), jaw_case["followed"])
    assert np.array_equal(out[:, others], jaw_case["frames"][:, others])  # nothing else is touched


def test_the_followed_vertices_move_rigidly(jaw_case):
    motion = fit_jaw(jaw_case["v"], jaw_case["frames"], jaw_case["to_network"], candidates=jaw_case["skin"])
    moved = follow(jaw_case["frames"], jaw_case["v"], jaw_case["followed"], motion)[:, jaw_case["followed"]]
    rest = jaw_case["v"][jaw_case["followed"]]
    rot, trans = chin_rigid(rest, moved, np.arange(len(rest)))
    rigid = np.einsum("tij,nj->tni", rot, rest) + trans[:, None]
    assert np.linalg.norm(rigid - moved, axis=2).max() * 10 <= 0.1  # mm (ICT is in cm)


def test_a_plain_rigid_fit_of_the_chin_does_not_reach_the_bone(jaw_case):
    """Why fit_jaw exists: the Kabsch fit of the chin box turns a fraction of the bone's angle."""
    net = jaw_case["to_network"].to_network(jaw_case["v"])
    box = jaw_case["skin"] & (net[:, 1] < jaw_follow.CHIN_BELOW_Y_M) & (np.abs(net[:, 0]) < jaw_follow.CHIN_HALF_WIDTH_M) \
        & (net[:, 2] > jaw_follow.CHIN_FRONT_Z_M)
    rot, trans = chin_rigid(jaw_case["v"], jaw_case["frames"], np.flatnonzero(box))
    placed = np.einsum("tij,nj->tni", rot, jaw_case["v"][jaw_case["followed"]]) + trans[:, None]
    assert _error_ratio(jaw_case, placed).max() > 0.15


def test_a_still_chin_leaves_the_teeth_still(jaw_case):
    still = np.repeat(jaw_case["v"][None], 5, axis=0)
    motion = fit_jaw(jaw_case["v"], still, jaw_case["to_network"], candidates=jaw_case["skin"])
    out = follow(still, jaw_case["v"], jaw_case["followed"], motion)
    np.testing.assert_allclose(out, still, atol=1e-9)


def test_bad_input_is_a_liveliness_error(jaw_case):
    v, frames = jaw_case["v"], jaw_case["frames"]
    motion = fit_jaw(v, frames[:3], jaw_case["to_network"], candidates=jaw_case["skin"])
    with pytest.raises(LivelinessError):
        follow(frames[:3], v, np.array([len(v)]), motion)
    with pytest.raises(LivelinessError):
        fit_jaw(v, frames[:, :100], jaw_case["to_network"])
    with pytest.raises(LivelinessError, match="no chin"):
        fit_jaw(v, frames[:3], jaw_case["to_network"], candidates=np.zeros(len(v), dtype=bool))

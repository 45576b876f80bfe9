"""The auto-rig's metrics (rig_metrics.py) measure what they say.

ICT's own keys on the kit's own head score no error, no flips and local keys; a key 10 % too large reads 10 %; a
missing key reads as missing; a face flipped by hand is flagged; a jaw that lifts the forehead is caught; the
lid gap reads ICT's own blink as nearly closed and an open eye as open; the round trip through the solver gives
the true weights back on the true keys.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from rig_metrics import (Turns, evaluate, eye_gap, flips, key_errors, lid_gaps, lips_part, locality, passes,
                         round_trip, summary)


@dataclass
class Rig:
    neutral: np.ndarray
    names: tuple
    deltas: np.ndarray


def truth_rig(ch) -> Rig:
    return Rig(ch.vertices.copy(), tuple(ch.names), ch.true_deltas.copy())


def test_ict_own_keys_on_its_own_head_meet_every_target(ict):
    result = evaluate(ict, truth_rig(ict), combinations=40, frames=60)
    assert result["summary"]["median"] == 0.0 and result["summary"]["good_count"] == 51
    assert result["flips"].total == 0
    assert all(passes(result).values()), passes(result)


def test_scaled_key_reads_its_scale_error_and_a_missing_key_reads_inf(remeshed):
    rig = truth_rig(remeshed)
    k = rig.names.index("mouthPucker")
    rig.deltas[k] *= 1.1
    drop = rig.names.index("cheekPuff")
    rig = Rig(rig.neutral, rig.names[:drop] + rig.names[drop + 1:], np.delete(rig.deltas, drop, axis=0))
    errors = key_errors(remeshed, rig)
    assert errors["mouthPucker"] == pytest.approx(0.1, abs=1e-5)
    assert errors["cheekPuff"] == float("inf")
    assert errors["jawOpen"] == pytest.approx(0.0, abs=1e-6)
    s = summary(errors)
    assert s["good_count"] == 50 and s["mouthPucker"] == pytest.approx(0.1, abs=1e-5)


def test_flip_metric_flags_a_face_flipped_by_hand(remeshed):
    rig = truth_rig(remeshed)
    assert flips(rig, remeshed.triangles, remeshed, combinations=20).total == 0
    k = rig.names.index("mouthSmileLeft")
    moving = np.linalg.norm(rig.deltas[k], axis=1)
    face = int(np.argmax(moving[remeshed.triangles].min(axis=1)))  # a face the key moves, far from any edge
    a, b, c = remeshed.triangles[face]
    v = rig.neutral.astype(np.float64)
    rig.deltas[k][a] += (2 * (0.5 * (v[b] + v[c]) - v[a]) - 0 * v[a]).astype(np.float32)  # a through edge bc
    turned = Turns(v, remeshed.triangles)(rig.deltas[k].astype(np.float64))
    assert turned[face] > 150
    found = flips(rig, remeshed.triangles, remeshed, combinations=20)
    assert found.per_key["mouthSmileLeft"] >= 1 and found.combos >= 1
    assert sum(n for name, n in found.per_key.items() if name != "mouthSmileLeft") == 0


def test_locality_catches_a_jaw_that_lifts_the_forehead(remeshed):
    rig = truth_rig(remeshed)
    assert max(locality(remeshed, rig).values()) < 0.01
    k = rig.names.index("jawOpen")
    chin = np.linalg.norm(rig.deltas[k], axis=1).max()
    up = remeshed.rotation @ np.array([0.0, 1.0, 0.0])
    rig.deltas[k][remeshed.regions["forehead"]] += (0.05 * chin * up).astype(np.float32)
    assert locality(remeshed, rig)["jawOpen_forehead"] == pytest.approx(0.05, rel=0.05)


def test_lid_gap_reads_ict_own_blink_nearly_closed_and_an_unmoved_lid_open(ict, remeshed):
    own = lid_gaps(ict, truth_rig(ict))
    for key in ("eyeBlinkLeft", "eyeBlinkRight"):
        assert 0.8 < own[key]["open_cm"] < 1.2  # the kit's eye opening, about a centimetre
        assert 0.02 <= own[key]["ict"] <= 0.08  # ICT's own blink leaves ~4 % on its own head
    gaps = lid_gaps(remeshed, truth_rig(remeshed))
    for key in ("eyeBlinkLeft", "eyeBlinkRight"):
        assert 0.01 <= gaps[key]["ict"] <= 0.25  # remeshed identities: 2–17 % (bench/bench_autorig.py)
        assert gaps[key]["pass"]
    open_gap, half = eye_gap(remeshed, "left", 0.5 * remeshed.true_key("eyeBlinkLeft"))
    assert gaps["eyeBlinkLeft"]["ict"] * open_gap < half < open_gap
    still = truth_rig(remeshed)
    still.deltas[still.names.index("eyeBlinkLeft")] = 0.0
    gaps = lid_gaps(remeshed, still)
    assert gaps["eyeBlinkLeft"]["made"] == pytest.approx(1.0) and not gaps["eyeBlinkLeft"]["pass"]


def test_jaw_open_parts_the_lips(remeshed):
    lips = lips_part(remeshed, truth_rig(remeshed))
    assert lips["rest_mm"] < 2.0 and lips["ict_mm"] > 15.0


def test_round_trip_gives_the_true_weights_back_on_the_true_keys_and_not_on_wrong_ones(remeshed):
    assert round_trip(remeshed, truth_rig(remeshed), frames=60)["mean"] < 0.002
    rig = truth_rig(remeshed)
    rng = np.random.default_rng(1)
    rig.deltas[:] = rig.deltas[rng.permutation(len(rig.deltas))]  # every key's offsets under another name
    assert round_trip(remeshed, rig, frames=60)["mean"] > 0.02


def test_a_fused_eyes_cap_is_not_judged_by_the_builders_still_cap_convention(fused):
    from rig_metrics import judged

    rig = truth_rig(fused)
    cap = ~judged(fused)
    assert cap.any() and cap.sum() < 0.2 * len(cap)
    k = rig.names.index("eyeBlinkLeft")
    rig.deltas[k][cap] += np.float32(0.3)  # a method that closes the lid along the surface moves the cap
    assert key_errors(fused, rig)["eyeBlinkLeft"] == 0.0

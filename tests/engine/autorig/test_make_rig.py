"""make_rig's behaviour on a small ICT-made head: its skin (a 6k-vertex proxy, so the topology is not the
template's), the kit's own eyeballs, teeth, gums and tongue as separate shells."""

from __future__ import annotations

import numpy as np
import pytest

from scantalk_addon.autorig.build import MadeRig, make_rig
from scantalk_addon.autorig.eyes import LOOK_DEG
from scantalk_addon.errors import AlignmentError, CancelledError, RegionError
from scantalk_addon.mesh.proxy import build_proxy
from scantalk_addon.solve.names import ARKIT_NAMES

SKIN = ("face", "head_and_neck", "mouth_socket", "eye_socket_left", "eye_socket_right")
INNER = ("gums_and_tongue", "teeth", "eyeball_left", "eyeball_right")


@pytest.fixture(scope="module")
def head(ict_head: dict) -> dict:
    v, f, parts = ict_head["neutral"], ict_head["triangles"], ict_head["parts"]
    skin_end = max(parts[p][1] for p in SKIN)
    sf = f[(f < skin_end).all(axis=1)]
    px = build_proxy(v[:skin_end], sf, 6000)
    pieces_v, pieces_f, offset, source = [px.vertices], [px.triangles], len(px.vertices), [px.seeds]
    for name in INNER:
        a, b = parts[name]
        inside = ((f >= a) & (f < b)).all(axis=1)
        pieces_v.append(v[a:b])
        pieces_f.append(f[inside] - a + offset)
        source.append(np.arange(a, b))
        offset += b - a
    src = np.concatenate(source)
    names = ict_head["names"]
    return {"vertices": np.concatenate(pieces_v), "triangles": np.concatenate(pieces_f), "source": src,
            "n_skin": len(px.vertices), "part_of": {n: np.flatnonzero((src >= parts[n][0]) & (src < parts[n][1]))
                                                     for n in parts},
            "truth": {n: ict_head["deltas"][names.index(n)][src] for n in names}}


@pytest.fixture(scope="module")
def rig(head: dict) -> MadeRig:
    return make_rig(head["vertices"], head["triangles"])


def test_the_keys_have_apples_arkit_names_with_one_brow_inner_up_and_one_cheek_puff(rig: MadeRig) -> None:
    assert set(rig.names) <= set(ARKIT_NAMES)
    assert len(rig.names) == 51 and len(set(rig.names)) == 51
    assert {"browInnerUp", "cheekPuff", "eyeBlinkLeft", "jawOpen"} <= set(rig.names)
    assert set(rig.names) | set(rig.not_made) == set(ARKIT_NAMES)
    assert "tongue" in rig.not_made["tongueOut"]


def test_the_rig_keeps_the_mesh_as_given(head: dict, rig: MadeRig) -> None:
    assert rig.neutral.dtype == np.float32 and np.array_equal(rig.neutral, head["vertices"].astype(np.float32))
    assert rig.deltas.shape == (len(rig.names), len(head["vertices"]), 3) and rig.deltas.dtype == np.float32


def test_the_skin_keys_match_the_kits_own_keys(head: dict, rig: MadeRig) -> None:
    skin = np.arange(head["n_skin"])
    for arkit, kit in (("jawOpen", "jawOpen"), ("eyeBlinkLeft", "eyeBlink_L"), ("mouthPucker", "mouthPucker")):
        truth = head["truth"][kit][skin]
        moved = np.linalg.norm(truth, axis=1) > 0.05  # cm: the 0.5 mm the bench counts from
        made = rig.deltas[rig.names.index(arkit)][skin]
        assert np.linalg.norm(made[moved] - truth[moved]) / np.linalg.norm(truth[moved]) < 0.15, arkit


def test_each_eyeball_turns_about_its_own_centre_by_the_look_angle(head: dict, rig: MadeRig) -> None:
    left, right = head["part_of"]["eyeball_left"], head["part_of"]["eyeball_right"]
    p = head["vertices"][left].astype(np.float64)
    a = np.hstack([2 * p, np.ones((len(p), 1))])
    centre = np.linalg.lstsq(a, (p ** 2).sum(axis=1), rcond=None)[0][:3]
    d = rig.deltas[rig.names.index("eyeLookUpLeft")]
    q = p + d[left]
    assert np.allclose(np.linalg.norm(q - centre, axis=1), np.linalg.norm(p - centre, axis=1), atol=1e-3)
    front = np.argmax(p[:, 2])  # the pupil's point looks along +Z: after the turn it looks up by LOOK_DEG
    before, after = p[front] - centre, q[front] - centre
    angle = np.degrees(np.arccos(np.dot(before, after) / np.linalg.norm(before) / np.linalg.norm(after)))
    assert angle == pytest.approx(LOOK_DEG, abs=0.5) and after[1] > before[1]
    assert np.abs(d[right]).max() == 0.0


def test_the_lower_teeth_move_rigidly_with_the_jaw_and_the_upper_teeth_stay(head: dict, rig: MadeRig) -> None:
    teeth = head["part_of"]["teeth"]
    jaw = rig.deltas[rig.names.index("jawOpen")][teeth].astype(np.float64)
    moving = np.linalg.norm(jaw, axis=1) > 0.1  # cm
    assert 0.3 < moving.mean() < 0.7  # the lower half of the teeth
    assert np.abs(jaw[~moving]).max() == 0.0
    p = head["vertices"][teeth][moving]
    q = p + jaw[moving]
    i, j = np.random.default_rng(0).integers(0, len(p), (2, 500))
    assert np.allclose(np.linalg.norm(q[i] - q[j], axis=1), np.linalg.norm(p[i] - p[j], axis=1), atol=1e-4)
    truth = head["truth"]["jawOpen"][teeth][moving]
    assert np.linalg.norm(jaw[moving] - truth) / np.linalg.norm(truth) < 0.1


def test_jaw_open_moves_the_gums_and_tongue_only_where_the_kits_own_jaw_open_does(head: dict, rig: MadeRig) -> None:
    gums = head["part_of"]["gums_and_tongue"]
    made = np.linalg.norm(rig.deltas[rig.names.index("jawOpen")][gums].astype(np.float64), axis=1)
    true = np.linalg.norm(head["truth"]["jawOpen"][gums], axis=1)
    still, moving = true < 0.01, true > 0.1  # cm: the palate's gums stay, the floor of the mouth follows the jaw
    assert still.mean() > 0.2 and moving.mean() > 0.2
    # cm: the unfold (autorig/unfold.py) hinges the faces at the line between them a little
    assert (made[still] < 0.05).mean() > 0.95, np.quantile(made[still], [0.9, 0.95, 0.99])
    assert (made[moving] > 0.1).mean() > 0.95


def test_keys_are_zero_outside_the_region(head: dict) -> None:
    n = head["n_skin"]  # the skin alone: one shell, no visibility pass
    v, f = head["vertices"][:n], head["triangles"][(head["triangles"] < n).all(axis=1)]
    weights = np.zeros(len(v))
    weights[v[:, 1] < v[:, 1].mean()] = 1.0  # the lower half of the head
    rig = make_rig(v, f, region=weights)
    assert np.abs(rig.deltas[:, weights == 0]).max() == 0.0
    assert np.abs(rig.deltas[rig.names.index("jawOpen")]).max() > 1.0  # cm


def test_a_mesh_that_is_no_head_is_refused_with_the_head_fits_reason() -> None:
    import trimesh

    box = trimesh.creation.box(extents=(0.2, 0.3, 0.25))
    with pytest.raises(AlignmentError):
        make_rig(np.asarray(box.vertices), np.asarray(box.faces))


def test_a_region_that_holds_no_face_is_refused(head: dict) -> None:
    v = head["vertices"]
    weights = (v[:, 2] < np.quantile(v[:head["n_skin"], 2], 0.05)).astype(float)  # the back of the head
    with pytest.raises(RegionError, match="no part of the face"):
        make_rig(v, head["triangles"], region=weights)


@pytest.mark.parametrize("stop_at", ["at once", "registration"])
def test_a_cancel_raises_and_returns_no_rig(head: dict, stop_at: str) -> None:
    stages: list[str] = []
    with pytest.raises(CancelledError):
        make_rig(head["vertices"], head["triangles"], should_stop=lambda: stop_at == "at once" or stop_at in stages,
                 progress=lambda x, s: stages.append(s))
    assert "transfer" not in stages


def _turn_degrees(v: np.ndarray, f: np.ndarray, d: np.ndarray) -> np.ndarray:
    def normals(p):
        n = np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]])
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    return np.degrees(np.arccos(np.clip((normals(v) * normals(v + d)).sum(axis=1), -1.0, 1.0)))


def test_no_key_folds_a_face_over_where_the_kits_own_key_turns_it_less_than_60_degrees(head: dict,
                                                                                        rig: MadeRig) -> None:
    v, f = head["vertices"].astype(np.float64), head["triangles"]
    arkit_to_kit = {"jawOpen": "jawOpen", "mouthClose": "mouthClose", "mouthFunnel": "mouthFunnel",
                    "mouthPucker": "mouthPucker", "mouthRollLower": "mouthRollLower", "mouthSmileLeft": "mouthSmile_L",
                    "mouthLeft": "mouthLeft", "jawLeft": "jawLeft", "eyeBlinkLeft": "eyeBlink_L"}
    folded = {}
    for arkit, kit in arkit_to_kit.items():
        made = _turn_degrees(v, f, rig.deltas[rig.names.index(arkit)].astype(np.float64))
        true = _turn_degrees(v, f, head["truth"][kit].astype(np.float64))
        folded[arkit] = int(((made > 90.0) & (true < 60.0)).sum())
    assert sum(folded.values()) == 0, folded

"""ARKit-52 names across conventions, left/right pairs and exclusive pairs read from a rig's key names."""

from __future__ import annotations

import json

import numpy as np
import pytest

from scantalk_addon.errors import RigError
from scantalk_addon.solve.names import (
    ARKIT_NAMES, HEAD_AND_EYE_COLUMNS, LIVE_LINK_NAMES, arkit_name, key_side, load_mapping, match_rig,
)


def test_the_52_names_are_in_live_link_order_and_unique() -> None:
    assert len(ARKIT_NAMES) == 52 == len(set(ARKIT_NAMES))
    assert ARKIT_NAMES[:2] == ("eyeBlinkLeft", "eyeLookDownLeft")
    assert ARKIT_NAMES[14:18] == ("jawForward", "jawLeft", "jawRight", "jawOpen")
    assert ARKIT_NAMES[21:23] == ("mouthLeft", "mouthRight")
    assert ARKIT_NAMES[-1] == "tongueOut"
    assert LIVE_LINK_NAMES[0] == "EyeBlinkLeft" and len(HEAD_AND_EYE_COLUMNS) == 9


@pytest.mark.parametrize("spelling", [
    "eyeBlinkLeft", "EyeBlinkLeft", "eyeBlink_L", "eyeBlink.L", "eyeBlink_l", "eyeBlink-Left",
    "blendShape1.eyeBlinkLeft", "AK_12_EyeBlinkLeft", "EYEBLINK_L", "eyeblinkleft", "eye_blink_L", "eyeBlinkL",
])
def test_every_convention_of_a_sided_name_finds_the_arkit_name(spelling: str) -> None:
    assert arkit_name(spelling) == "eyeBlinkLeft"


@pytest.mark.parametrize("spelling, expected", [
    ("AK_25_JawOpen", "jawOpen"), ("blendShape2.mouthSmile_R", "mouthSmileRight"), ("JAWRIGHT", "jawRight"),
    ("mouthRollLower", "mouthRollLower"), ("browInnerUp_L", "browInnerUp"), ("cheekPuff_R", "cheekPuff"),
    ("TongueOut", "tongueOut"), ("mouthFunnel", "mouthFunnel"),
])
def test_other_names_and_halves_of_unsided_shapes(spelling: str, expected: str) -> None:
    assert arkit_name(spelling) == expected


@pytest.mark.parametrize("name", ["Basis", "smirk_L", "xjawopen", "myjawopenish", "mouth_L", "ScanTalk_0001", ""])
def test_names_that_are_no_arkit_name_give_none(name: str) -> None:
    """A name must end with an ARKit name at a word start: 'xjawopen' is not jawOpen; 'mouth_L' is not mouthLeft."""
    assert arkit_name(name) is None


def test_sides_from_names() -> None:
    assert [key_side(n) for n in ("a_L", "a.r", "aLeft", "a_right", "aR", "Basis", "L")] == \
        ["L", "R", "L", "R", "R", None, None]


def test_the_ict_rig_maps_every_key_and_pairs_its_halves(testdata_dir) -> None:
    names = [str(n) for n in np.load(testdata_dir / "ict_facekit" / "ict_face_arkit.npz")["names"]]
    match = match_rig(names)
    assert match.without_arkit == ()
    assert len(set(match.arkit)) == 51  # 52 less tongueOut; browInnerUp and cheekPuff come in two halves
    channels = match.channel_keys()
    assert channels["browInnerUp"] == (names.index("browInnerUp_L"), names.index("browInnerUp_R"))
    by_name = {(names[i], names[j]) for i, j in match.pairs}
    assert ("eyeBlink_L", "eyeBlink_R") in by_name and ("cheekPuff_L", "cheekPuff_R") in by_name
    assert ("eyeLookIn_L", "eyeLookIn_R") in by_name
    assert not any(a.startswith(("jaw", "mouthLeft", "mouthRight")) for pair in by_name for a in pair)
    sided = [n for n in names if n.endswith(("_L", "_R"))]
    assert len(match.pairs) == len(sided) // 2 == 20  # every _L with its _R
    exclusive = {frozenset((names[i], names[j])) for i, j in match.exclusive}
    assert exclusive == {frozenset(p) for p in [("jawLeft", "jawRight"), ("mouthLeft", "mouthRight"),
                                                ("eyeLookIn_L", "eyeLookOut_L"), ("eyeLookIn_R", "eyeLookOut_R"),
                                                ("eyeLookUp_L", "eyeLookDown_L"), ("eyeLookUp_R", "eyeLookDown_R")]}


def test_keys_without_arkit_names_still_pair_by_name() -> None:
    match = match_rig(["Basis", "smirk_L", "smirk.R", "sneer", "jawOpen"])
    assert match.arkit == (None, None, None, None, "jawOpen")
    assert match.pairs == ((1, 2),)
    assert match.without_arkit == ("Basis", "smirk_L", "smirk.R", "sneer")


def test_a_mapping_overrides_and_completes_the_names() -> None:
    match = match_rig(["Jaw_Down", "Blink_Lf", "blink_R_custom", "eyeBlink_L"],
                      {"Jaw_Down": "JawOpen", "Blink_Lf": "eyeBlink_R", "eyeBlink_L": None})
    assert match.arkit == ("jawOpen", "eyeBlinkRight", None, None)
    assert match.sides[1] == "R"


def test_a_mapping_splits_an_unsided_shape_by_the_keys_side() -> None:
    match = match_rig(["BrowsUp_L", "BrowsUp_R"], {"BrowsUp_L": "browInnerUp", "BrowsUp_R": "BrowInnerUp"})
    assert match.arkit == ("browInnerUp", "browInnerUp") and match.pairs == ((0, 1),)


def test_a_mapping_with_unknown_keys_or_non_arkit_values_is_refused() -> None:
    with pytest.raises(RigError, match="does not have: Nope"):
        match_rig(["jawOpen"], {"Nope": "jawOpen"})
    with pytest.raises(RigError, match="no ARKit name"):
        match_rig(["jawOpen"], {"jawOpen": "mouthWide"})


def test_load_mapping_reads_json_and_refuses_other_shapes(tmp_path) -> None:
    good = tmp_path / "map.json"
    good.write_text(json.dumps({"Jaw": "jawOpen", "Extra": None}))
    assert load_mapping(good) == {"Jaw": "jawOpen", "Extra": None}
    bad = tmp_path / "bad.json"
    bad.write_text("[1, 2]")
    with pytest.raises(RigError, match="one JSON object"):
        load_mapping(bad)
    bad.write_text("{not json")
    with pytest.raises(RigError, match="not readable JSON"):
        load_mapping(bad)
    with pytest.raises(RigError, match="not found"):
        load_mapping(tmp_path / "missing.json")

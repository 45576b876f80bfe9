"""Issue 25 in Blender: Make ARKit Keys, and a raw scan to ScanTalk's motion on its own new ARKit keys in one
click (scenarios_autorig.py; the real make_rig and the oracle's random checkpoint, in the worker)."""

import pytest

from scantalk_addon.solve.names import ARKIT_NAMES


@pytest.fixture
def autorig_params(oracle_dir, oracle) -> dict:
    return {"mesh": str(oracle_dir / "flame_decimated.ply"), "audio": str(oracle_dir / "speech_a_16k.wav"),
            "checkpoint": oracle["checkpoint"]}


def test_a_raw_obj_scan_goes_to_arkit_weights_on_its_own_new_keys_blinking_and_looking_in_one_click(
        blender, autorig_params):
    info = blender.run("autorig_one_click", **autorig_params)
    assert info["status"] == ["FINISHED"], info
    assert info["defaults"] == {"output": "DEFAULT", "default_output": "RIG", "operator_output": "RIG",
                                "align": "AUTO", "blinks": True, "gaze": True, "style": "VOCASET",
                                "vertex_group": ""}, "the one click ran on settings that are not the defaults"
    assert info["said_first"], "the panel did not say that Animate makes the keys first"
    assert info["offered_before"] and not info["offered_after"], "the panel's Make ARKit Keys button is wrong"
    made = info["keys"][1:]
    assert info["keys"][0] == "Basis" and set(made) <= set(ARKIT_NAMES) and len(made) == info["made"]["keys"] >= 51
    assert "tongueOut" in info["made"]["not_made"]
    assert info["result_output"] == "RIG" and info["rig"]["keys"] == len(made) == info["rig"]["arkit"]
    assert info["solved_keys"] == sorted(made), "the motion was not solved onto every made key"
    assert info["jaw_range"] > 0.05, "the solved jawOpen does not move"
    assert info["blink_keys"] == ["eyeBlinkLeft", "eyeBlinkRight"] and info["blink_max"] > 0.9, info["blink_max"]
    assert len(info["looks"]) >= 4 and max(info["looks"].values()) > 0.01, info["looks"]
    assert info["lid_travel_mm"] > 2.0, "the blink does not move the scan's lids (mm: the OBJ is in millimetres)"
    assert "had no ARKit keys, so they were made first" in blender.last_output, "the click did not say so"
    assert info["undone"] == {"keys": False, "result_output": "", "made_keys": "", "frame_end": 10,
                              "more_to_undo": False}, "one undo did not take the whole click back"
    # the same defaults on a mesh that is no head: the head fit's reason, nothing changed
    assert "fit a head" in info["no_head"] and "none were added and nothing changed" in info["no_head"], info
    assert info["no_head_unchanged"], "a refused default run changed the mesh"
    print(f"\n[scantalk] one click on a raw {info['n_vertices']}-vertex OBJ scan: {len(made)} ARKit keys made and "
          f"{info['frames']} frames solved onto them in {info['click_s']:.1f} s (keys "
          f"{info['made']['seconds']:.1f} s in the worker, worker process {info['worker_s']:.1f} s, Blender write "
          f"{info['write_s']:.2f} s); blink peak {info['blink_max']:.2f}, lid travel {info['lid_travel_mm']:.1f} mm")


def test_make_arkit_keys_adds_beside_the_artists_keys_refuses_taken_names_and_cancels_cleanly(
        blender, autorig_params):
    info = blender.run("make_arkit_keys", **autorig_params)
    assert info["poll"]
    keys = info["keys"]
    assert keys[:3] == ["Basis", "Fat", "Custom"] and set(keys[3:]) <= set(ARKIT_NAMES) and len(keys[3:]) >= 51
    assert info["artist_same"] and info["artist_curves_same"], "the artist's keys or their action changed"
    assert info["drivers"] == ['key_blocks["Custom"].value']
    assert set(info["values"].values()) == {0.0} and info["relative"] == ["Basis"]
    assert info["jaw_open_mm"] > 3.0, "jawOpen does not open the scan's jaw (mm)"
    assert "Replace" in info["refused_again"] and info["refused_unchanged"]
    assert info["keys_after_replace"] == keys, "Replace added keys of its own instead of replacing"
    assert info["replaced_jaw_err"] < 1e-3 and info["artist_same_after_replace"]
    # Esc mid-way: no key, no Basis, no job left, said so
    assert info["cancel_status"] == ["CANCELLED"] and info["cancel_unchanged"], info
    assert not info["busy_poll"], "Animate could start while the keys were being made"
    assert any("no key was added" in text for _kind, text in info["cancel_reports"]), info["cancel_reports"]
    assert info["cancel_dirs_left"] == []
    assert "head" in info["no_head"] and info["no_head_unchanged"]
    assert "region holds no part of the face" in info["no_face"] and info["no_face_unchanged"], info["no_face"]
    print(f"\n[scantalk] Make ARKit Keys on {len(keys) - 3} keys: {info['make_s']:.1f} s; Esc at stage "
          f"{info['cancel_stage']!r} ended in {info['cancel_s']:.1f} s")


def test_make_arkit_keys_is_one_undo_step(blender, autorig_params):
    info = blender.run("make_arkit_keys_one_undo_step", **autorig_params)
    made = info["made"]
    assert made[:3] == ["Basis", "Fat", "Custom"] and len(made[3:]) >= 51, made
    assert info["undone_diff"] == {} and info["undone_keys"] == ["Basis", "Fat", "Custom"], info["undone_diff"]
    assert not info["more_to_undo"], "Make ARKit Keys left more than one undo step"
    assert info["redone_keys"] == made and info["redone_made"] == len(made) - 3, info


def test_the_made_keys_are_written_all_or_nothing(blender, autorig_params):
    info = blender.run("made_keys_all_or_nothing", **autorig_params)
    assert info["fresh_unchanged"], "a failed write left keys or a Basis on a scan that had none"
    assert info["replace_unchanged"], "a failed Replace left new keys, or the replaced key changed"
    assert info["solve_lost_unchanged"], "the keys made first stayed though the solve could not be written"

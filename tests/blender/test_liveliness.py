"""Issue 20 in Blender: the Liveliness box, blinks / gaze / head motion on ScanTalk's own NLA tracks, jaw
follow of a vertex group, re-run and Clear replacing only ScanTalk's, and no blink keys -> refused."""

from __future__ import annotations


def test_liveliness_keys_on_scantalks_own_tracks_and_clear_removes_only_them(blender, params, oracle):
    info = blender.run("liveliness", long_audio=oracle["audio"], **params)
    print(f"\n[scantalk] liveliness: blink peak {info['blink_max']:.3f} (evaluated {info['blink_value_at_peak']:.3f}), "
          f"head max {info['head_max_deg']:.2f} deg, jaw group moved {info['jaw_moved_m'] * 1000:.3f} mm "
          f"(rigid to {info['jaw_rigid_err_m'] * 1000:.2e} mm)")
    assert info["panel_props"] == ["blink_interval", "blinks", "gaze", "head_motion", "jaw_follow", "liveliness_seed"]
    assert info["tracks"] == [1, 1] and info["key_blend"] == "ADD"
    assert 'key_blocks["eyeBlink_L"].value[0]' in info["key_paths"]
    assert 'key_blocks["eyeLookIn_L"].value[0]' in info["key_paths"]
    assert not any("Smile" in k for k in info["key_paths"])
    assert info["blink_max"] > 0.99 and info["blink_value_at_peak"] > 0.5
    assert info["artist_action_kept"] and info["artist_smile_curve_same"]
    assert info["head_moves"] and info["head_max_deg"] <= 6.0
    assert info["rotation_euler"] == [0.0, 0.0, 0.0]
    assert info["jaw_moved_m"] > 0 and info["jaw_rigid_err_m"] <= 1e-5
    assert info["rerun_tracks"] == [1, 1] and info["rerun_same"] and info["other_seed_differs"]
    order = info["rig_track_order"]
    assert order.index("ScanTalk Liveliness") > order.index("ScanTalk"), order  # above the rig solve's track
    assert info["rig_blink_at_peak"] > 0.99
    assert 0 < info["eye_turn_deg"] <= 2.5 * 4.0 + 1e-3 and info["eyes_same"]  # both eyes look the same way
    assert info["eye_rest_after_clear"] == [0.1, 0.0, 0.0]
    assert 0 < info["bone_turn_deg"] <= 6.0 and info["bone_run_object_tracks"] == 0  # the bone turns, not the object
    assert info["bone_paths"] == ['pose.bones["EyeBoneL"]', 'pose.bones["EyeBoneR"]', 'pose.bones["Head"]']
    assert info["eye_tracks_in_bone_run"] == [0, 0]  # the eye objects were left out this time: their tracks went
    assert info["after_clear_tracks"] == [0, 0, 0, 0, 0] and info["actions_removed"] >= 2 and info["artist_action_after_clear"]
    assert "eyeBlink" in info["no_keys_refusal"] and info["no_keys_unchanged"]
    assert info["no_keys_panel"]
    assert info["made_first_panel"] == [], "the panel greys out what the click's made ARKit keys will carry"


def test_brows_and_nods_key_on_scantalks_own_tracks_from_the_liveliness_box(blender, params, tmp_path):
    """Issue 26: a voice with accents we placed (audio/voice_synth.py); the brow raises peak before them."""
    import wave

    import numpy as np

    from scantalk_addon.audio.voice_synth import placed_voice

    voice = placed_voice(12.0, seed=6)
    path = tmp_path / "voice.wav"
    with wave.open(str(path), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(voice.rate)
        w.writeframes((np.clip(voice.samples, -1, 1) * 32767).astype("<i2").tobytes())
    info = blender.run("prosody", voice=str(path), **params)
    assert info["panel_props"] == ["brow_strength", "brows", "nod_strength", "nods"]
    assert info["tracks"] == [1, 1] and info["key_blend"] == "ADD"
    assert {'key_blocks["browInnerUp"].value[0]', 'key_blocks["browOuterUp_L"].value[0]',
            'key_blocks["browOuterUp_R"].value[0]'} <= set(info["key_paths"])
    assert not any("Smile" in k for k in info["key_paths"]) and info["artist_curves_same"]
    assert info["brow_max"] > 0.05 and info["brow_value_at_peak"] > 0.5 * info["brow_max"]
    # the raises lead the placed accents (frame 1 = time 0 at 30 fps)
    rel = [min(((f - 1) / 30.0 - t for t in voice.accent_times), key=abs) for f in info["brow_peak_frames"]]
    assert rel and sum(-0.3 <= r <= 0.15 for r in rel) >= 0.7 * len(rel)
    assert 0 < info["head_pitch_max_deg"] <= 3.0 + 2 * 1.5 * 1.5 + 1e-6  # the head's cap plus the deepest nod
    assert info["zero_strength_brow_max"] == 0.0
    assert "head motion" in info["nods_refusal"].lower() and info["nods_refusal_unchanged"]
    assert info["after_clear_tracks"] == [0, 0] and info["artist_after_clear"]
    assert info["no_keys_panel"] and "brow keys" in info["no_keys_refusal"]

"""Issue 26 in Blender: the Mood box keyed on ScanTalk's Liveliness track (blend Add), the keyed intensity read
per frame, a timed change of mood, no pops, the artist's action untouched, Clear removing exactly it."""

from __future__ import annotations


def test_mood_box_keys_scantalks_liveliness_track_follows_keyed_intensity_and_clear_removes_it(blender, params):
    info = blender.run("moods", **params)
    print(f"\n[scantalk] moods: cheek {info['cheek_at']}, brow {info['brow_at']}, step {info['largest_step']:.4f}")
    assert info["panel_props"] == ["mood", "mood_intensity", "mood_transition"]
    assert info["panel_list"] == ["SCANTALK_UL_timed_moods"]
    assert info["panel_ops"] == ["scantalk.mood_add", "scantalk.mood_remove"]
    assert info["timed"] == [[60, "SAD", 1.0]] or info["timed"] == [(60, "SAD", 1.0)]
    assert info["tracks"] == 1 and info["blend"] == "ADD"
    assert not any("Smile\"]" in k and "mouth" not in k for k in info["paths"])  # the artist's own key is left
    cheek, brow = info["cheek_at"], info["brow_at"]
    assert cheek["1"] < 0.02 < cheek["15"] < cheek["30"]  # the keyed intensity, 0 at frame 1 rising to 1 at 30
    assert cheek["30"] >= 0.45 and cheek["55"] >= 0.45  # happy's cheeks (0.5) at full intensity
    assert cheek["110"] < 0.02 and brow["110"] >= 0.69  # sad from frame 60: the cheeks gone, the inner brows up
    assert brow["30"] < 0.02
    assert info["largest_step"] <= 0.05 and info["frame_spacing"] <= 1.0001  # one key per frame, no pops
    assert abs(info["brow_curve_110"] + info["add_base"] - brow["110"]) < 1e-4  # Add over the RNA default (5.0: 1)
    assert info["artist_kept"] and info["artist_curve_same"]
    assert info["rerun_tracks"] == 1
    assert info["after_clear_tracks"] == 0 and info["owned_left"] == [] and info["artist_after_clear"]
    assert info["intensity_curve_kept"]
    assert info["plain_panel"] and info["plain_tracks"] == 0
    assert info["made_first_panel"] == [], "the Mood box is greyed out though the click makes the ARKit keys first"

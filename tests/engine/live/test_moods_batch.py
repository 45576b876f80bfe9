"""The batch manifest's mood columns (mood, moods, mood_transition): checked per row by the moods' own checks;
a mesh row (vertex output) with a mood is that row's error, a Blender row carries the timed changes."""

from __future__ import annotations

import json

from scantalk_addon.batch.manifest import read_manifest
from scantalk_addon.live.mood_timeline import MoodChange


def test_blender_rows_carry_the_mood_columns_and_bad_cells_are_the_rows_own_errors(tmp_path):
    (tmp_path / "changes.json").write_text(json.dumps([{"time": 1.5, "mood": "sad", "intensity": 0.6}]))
    (tmp_path / "shots.csv").write_text(
        "blend,object,audio,mood,moods,mood_transition,id\n"
        "a.blend,Face,a.wav,happy:0.8,changes.json,0.4,good\n"
        "a.blend,Face,b.wav,grumpy,,,bad_mood\n"
        "a.blend,Face,c.wav,sad:2,,,too_strong\n"
        "a.blend,Face,d.wav,sad,,-1,negative\n"
        "a.blend,Face,e.wav,,,,plain\n")
    rows = {r.id: r for r in read_manifest(tmp_path / "shots.csv", source="blend")}
    good = rows["good"]
    assert good.error is None and good.mood == "happy:0.8" and good.mood_transition == 0.4
    assert good.moods == (MoodChange(1.5, "sad", 0.6),)
    assert "unknown mood 'grumpy'" in rows["bad_mood"].error
    assert "from 0 (none) to 1.5" in rows["too_strong"].error
    assert "from 0.1 to 2 s" in rows["negative"].error
    assert rows["plain"].error is None and rows["plain"].mood == "" and rows["plain"].moods == ()


def test_a_mood_on_a_mesh_row_is_that_rows_error_saying_it_needs_a_rig(tmp_path):
    (tmp_path / "lines.csv").write_text("mesh,audio,mood,id\nhead.ply,a.wav,happy,one\nhead.ply,b.wav,,two\n")
    rows = {r.id: r for r in read_manifest(tmp_path / "lines.csv")}
    assert "drive a rig's own keys" in rows["one"].error and rows["two"].error is None

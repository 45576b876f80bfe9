"""Issue 12 inside the bpy module: audio files beyond WAV (decoded with Blender's `aud`) and sound
strips already in the Sequencer. One scenario (`audio_sources`) does every run, to keep the number
of Blender processes small. The test files are made by the pytest side with soundfile (FLAC, MP3)
and here by Blender's own movie writer (a video without sound), so CI needs no ffmpeg.
"""

from __future__ import annotations

import os
from pathlib import Path

import bpy
import numpy as np

from scenarios import (ADDON, activate, addon_module, animate, compare, draw_panel, expect_refusal, flame,
                       fresh_scene, no_job_left, snapshot, strips)

MODEL_FPS = 30


def _has_aud() -> bool:
    try:
        import aud  # noqa: F401
    except ImportError:
        return False
    return True


def _render_silent_video(path_stem: str) -> str:
    """A 10-frame MPEG-4 video with no audio stream, written by Blender's own FFmpeg output."""
    sc = fresh_scene(30)
    sc.frame_start, sc.frame_end = 1, 10
    sc.render.resolution_x, sc.render.resolution_y, sc.render.resolution_percentage = 32, 32, 100
    se = sc.sequence_editor_create()
    coll = se.strips if hasattr(se, "strips") else se.sequences
    kw = {"length": 10} if "length" in coll.bl_rna.functions["new_effect"].parameters else {"frame_end": 11}
    coll.new_effect(name="Colour", type="COLOR", channel=1, frame_start=1, **kw)
    sc.render.use_sequencer = True
    ims = sc.render.image_settings
    if hasattr(ims, "media_type"):  # 5.0+: movies are a media type of their own
        ims.media_type = "VIDEO"
    ims.file_format = "FFMPEG"
    sc.render.ffmpeg.format, sc.render.ffmpeg.codec, sc.render.ffmpeg.audio_codec = "MPEG4", "H264", "NONE"
    sc.render.filepath = path_stem
    bpy.ops.render.render(animation=True)
    out = [str(p) for p in Path(path_stem).parent.glob(Path(path_stem).name + "*.mp4")]
    assert len(out) == 1, out
    return out[0]


def _set_trim(strip, content_start: int, trim_start: int) -> None:
    """Place the strip's sound at `content_start` and trim `trim_start` frames off its left end."""
    if hasattr(strip, "left_handle_offset"):  # 5.2 names
        strip.content_start = content_start
        strip.left_handle_offset = trim_start
    else:
        strip.frame_start = content_start
        strip.frame_offset_start = trim_start


def _sound_strips(sc) -> list:
    return [st for st in strips(sc) if st.type == "SOUND"]


def s_audio_sources(p: dict) -> dict:
    oracle = np.load(p["expected"])
    T = oracle.shape[0]
    info: dict = {"aud": _has_aud(), "audaspace": bool(bpy.app.build_options.audaspace)}
    src = addon_module("operators.audio_source")
    props = bpy.ops.scantalk.animate_from_audio.get_rna_type().properties
    assert "sound_strip" in props and "sound_strip" in addon_module("operators.request").PUBLIC_PROPERTIES

    if not info["aud"]:
        # bpy 4.2 from PyPI: no audio at all. Non-WAV files and sound strips are refused, clearly.
        sc = fresh_scene(30)
        ob = flame(p)
        before = snapshot(ob)
        info["flac_msg"] = expect_refusal(lambda: animate(p, audio_path=p["flac"]), "no audio support")
        assert "ffmpeg -i in.flac" in info["flac_msg"], info["flac_msg"]
        info["strip_msg"] = expect_refusal(lambda: animate(p, audio_path=None, sound_strip="Dialog"),
                                           "no audio support")
        ob.scantalk.audio_source = "STRIP"
        reason = addon_module("operators.request").disabled_reason(bpy.context)
        assert reason and "no audio support" in reason, reason
        assert snapshot(ob) == before
        no_job_left()
        return info

    video = _render_silent_video(os.path.join(p["tmp"], "silent_"))

    # 1. FLAC at 16 kHz mono, picked as a file: exactly the WAV result (the oracle).
    sc = fresh_scene(30)
    ob = flame(p)
    animate(p, audio_path=p["flac"])
    s = ob.scantalk
    assert s.last_frames == T and s.last_frame_start == 1
    info["flac_rows"] = compare(ob, oracle, [1, 2, 31, 58, 1 + (T - 1), 41.5], 1, 30)
    assert len(_sound_strips(sc)) == (1 if info["audaspace"] else 0)  # the file's strip, added as for a WAV

    # 2. MP3: runs, same frame count.
    animate(p, audio_path=p["mp3"], output="MESH_CACHE")
    assert ob.scantalk.last_frames == T, (ob.scantalk.last_frames, T)
    info["mp3_frames"] = ob.scantalk.last_frames

    # 3. Bad audio: refused, saying which and what to do, nothing changed.
    before = snapshot(ob)
    msgs = {}
    msgs["corrupt_mp3"] = expect_refusal(lambda: animate(p, audio_path=p["corrupt_mp3"]), "cannot decode")
    msgs["silent_video"] = expect_refusal(lambda: animate(p, audio_path=video), "no audio stream")
    msgs["both"] = expect_refusal(lambda: animate(p, sound_strip="Dialog"), "not both")
    msgs["no_strip"] = expect_refusal(lambda: animate(p, audio_path=None, sound_strip="Dialog"), "no strip named")
    assert snapshot(ob) == before, "a refused run changed something"
    no_job_left()

    # 4. A sound strip: sound at frame 10, 12 frames trimmed at its start (heard from frame 22).
    se = sc.sequence_editor_create()
    coll = se.strips if hasattr(se, "strips") else se.sequences
    dialog = coll.new_sound(name="Dialog", filepath=p["audio"], channel=3, frame_start=10)
    _set_trim(dialog, 10, 12)
    other = coll.new_effect(name="Title", type="COLOR", channel=4, frame_start=1,
                            **({"length": 5} if "length" in coll.bl_rna.functions["new_effect"].parameters
                               else {"frame_end": 6}))
    msgs["not_sound"] = expect_refusal(lambda: animate(p, audio_path=None, sound_strip=other.name), "not a sound strip")
    before_strip = (dialog.name, dialog.channel, dialog.frame_final_start, dialog.frame_final_end)
    animate(p, audio_path=None, sound_strip="Dialog")
    s = ob.scantalk
    trimmed = np.load(p["trimmed_expected"])
    assert s.last_frame_start == 22 and s.last_frames == trimmed.shape[0], (s.last_frame_start, s.last_frames)
    info["strip_rows"] = compare(ob, trimmed, [22, 23, 40, 22 + trimmed.shape[0] - 1, 30.5], 22, 30)
    sounds = _sound_strips(sc)
    assert [st.name for st in sounds] == ["Dialog"], [st.name for st in sounds]  # ScanTalk's old strip went, none added
    assert (dialog.name, dialog.channel, dialog.frame_final_start, dialog.frame_final_end) == before_strip
    assert s.result_strip == ""

    # 5. Move and trim the strip, re-run from the object's settings (default: the strip under the playhead).
    _set_trim(dialog, 40, 30)  # sound at frame 40, heard from frame 70
    sc.frame_current = 75
    s.audio_source, s.sound_strip = "STRIP", ""
    assert src.default_strip(sc).name == "Dialog"
    drawn = draw_panel()
    assert ("prop", "sound_strip") in drawn and ("label", "Using 'Dialog' (under the playhead), from frame 70") in drawn, drawn
    animate(p, audio_path=None)
    assert s.last_frame_start == 70 and s.last_frames < trimmed.shape[0], (s.last_frame_start, s.last_frames)
    info["moved"] = [s.last_frame_start, s.last_frames]
    assert [st.name for st in _sound_strips(sc)] == ["Dialog"]

    # 6. The default is the strip under the playhead, else the first; the search list offers sound strips only.
    second = coll.new_sound(name="Reply", filepath=p["short_audio"], channel=5, frame_start=300)
    sc.frame_current = 301
    assert src.default_strip(sc).name == "Reply"
    sc.frame_current = 250
    assert src.default_strip(sc).name == "Dialog"
    props_mod = addon_module("settings")
    assert props_mod.sound_strip_names(None, bpy.context, "") == ["Dialog", "Reply"]
    assert props_mod.sound_strip_names(None, bpy.context, "rep") == ["Reply"]

    # 7. A muted strip whose sound data is gone (its sound datablock deleted): refused, nothing changed.
    second.mute = True
    bpy.data.sounds.remove(second.sound)
    assert second.sound is None
    sc.frame_set(sc.frame_current)  # keyed shape-key values follow the frame: evaluate before comparing
    before = snapshot(ob)
    msgs["no_sound_data"] = expect_refusal(lambda: animate(p, audio_path=None, sound_strip="Reply"), "no sound data")
    after = snapshot(ob)
    assert after == before, {k: (before[k], after[k]) for k in before if before[k] != after[k]}

    # 8. ScanTalk's own strip picked as the source: it stays (adopted), still one strip per sound.
    for st in list(_sound_strips(sc)):
        coll.remove(st)
    s.audio_source = "FILE"
    animate(p, audio_path=p["short_audio"])
    own = _sound_strips(sc)
    assert len(own) == 1 and own[0].get("scantalk_owned") == ob.name
    animate(p, audio_path=None, sound_strip=own[0].name)
    kept = _sound_strips(sc)
    assert [st.name for st in kept] == [own[0].name] and kept[0].get("scantalk_owned") is None
    bpy.ops.scantalk.clear()
    assert [st.name for st in _sound_strips(sc)] == [own[0].name], "Clear removed the artist's chosen strip"

    info["messages"] = msgs
    no_job_left()
    activate(ob)
    assert ADDON in bpy.context.preferences.addons
    return info


SCENARIOS = {name[2:]: fn for name, fn in globals().items() if name.startswith("s_")}

"""Issue 26 in Blender: the Mood box (mood, keyed intensity, transition, timed changes) keyed on ScanTalk's own
Liveliness NLA track of the Key, blend Add, the artist's action on top; Clear removes exactly it."""

from __future__ import annotations

import numpy as np

import bpy
from scenarios import action_fcurves, activate, animate, draw_panel, flame, fresh_scene
from scenarios_liveliness import TRACK, _strip_curves, _tracks

KEYS = ("browInnerUp_L", "browInnerUp_R", "browDown_L", "browDown_R", "cheekSquint_L", "cheekSquint_R",
        "mouthSmile_L", "mouthSmile_R", "mouthFrown_L", "mouthFrown_R", "jawOpen", "Smile")


def _mood_face(p: dict) -> bpy.types.Object:
    """FLAME with ARKit keys (ICT spelling) and the artist's own keyed Smile."""
    ob = flame(p)
    ob.shape_key_add(name="Basis", from_mix=False)
    for i, name in enumerate(KEYS):
        kb = ob.shape_key_add(name=name, from_mix=False)
        co = np.empty(len(kb.data) * 3, np.float32)
        kb.data.foreach_get("co", co)
        co = co.reshape(-1, 3)
        co[i * 10:(i + 1) * 10, 1] += 0.002
        kb.data.foreach_set("co", co.ravel())
    smile = ob.data.shape_keys.key_blocks["Smile"]
    smile.keyframe_insert("value", frame=1)
    smile.value = 0.5
    smile.keyframe_insert("value", frame=30)
    return ob


def s_moods(p: dict) -> dict:
    sc = fresh_scene(30)
    sc.frame_end = 150
    ob = _mood_face(p)
    artist_action = ob.data.shape_keys.animation_data.action.name
    artist_curves = action_fcurves(ob.data.shape_keys)
    out: dict = {}
    s = ob.scantalk
    s.mood = "HAPPY"
    s.mood_transition = 0.3
    # the artist keys the intensity: 0 at frame 1, 1 at frame 30 (the run reads it at every frame)
    s.mood_intensity = 0.0
    ob.keyframe_insert('scantalk.mood_intensity', frame=1)
    s.mood_intensity = 1.0
    ob.keyframe_insert('scantalk.mood_intensity', frame=30)
    # a timed change: sad from frame 60, added with the list's own button at the current frame
    sc.frame_set(60)
    activate(ob)
    bpy.ops.scantalk.mood_add()
    s.timed_moods[0].mood = "SAD"
    s.timed_moods[0].intensity = 1.0
    out["timed"] = [(t.frame, t.mood, t.intensity) for t in s.timed_moods]
    s.show_mood = True
    log = draw_panel()
    out["panel_props"] = sorted({n for kind, n in log if kind == "prop"} & {"mood", "mood_intensity", "mood_transition"})
    out["panel_list"] = [n for kind, n in log if kind == "template_list"]
    out["panel_ops"] = sorted({n for kind, n in log if kind == "operator" and n.startswith("scantalk.mood")})
    sc.frame_set(1)

    animate(p, blinks=False, gaze=False)
    tracks = _tracks(ob.data.shape_keys)
    out["tracks"] = len(tracks)
    out["blend"] = tracks[0].strips[0].blend_type if tracks else None
    curves = _strip_curves(tracks[0])
    out["paths"] = sorted(curves)
    cheek = curves['key_blocks["cheekSquint_L"].value[0]']
    brow = curves['key_blocks["browInnerUp_L"].value[0]']
    out["largest_step"] = max(float(np.abs(np.diff(c[:, 1])).max()) for c in curves.values())
    out["frame_spacing"] = float(np.diff(cheek[:, 0]).max())
    # what Blender evaluates (blend Add over nothing beneath: the curve is the mood less the RNA default)
    kbs = ob.data.shape_keys.key_blocks
    out["cheek_at"], out["brow_at"] = {}, {}
    for f in (1, 15, 30, 55, 110):
        sc.frame_set(f)
        out["cheek_at"][f] = float(kbs["cheekSquint_L"].value)
        out["brow_at"][f] = float(kbs["browInnerUp_L"].value)
    out["brow_curve_110"] = float(np.interp(110, brow[:, 0], brow[:, 1]))
    out["add_base"] = float(bpy.types.ShapeKey.bl_rna.properties["value"].default)
    sc.frame_set(1)
    out["artist_kept"] = ob.data.shape_keys.animation_data.action is not None and \
        ob.data.shape_keys.animation_data.action.name == artist_action
    out["artist_curve_same"] = action_fcurves(ob.data.shape_keys).get('key_blocks["Smile"].value') == \
        artist_curves['key_blocks["Smile"].value']
    # a re-run replaces the track, Clear removes exactly it and its action
    animate(p, blinks=False, gaze=False)
    out["rerun_tracks"] = len(_tracks(ob.data.shape_keys))
    owned = [a.name for a in bpy.data.actions if a.get("scantalk_liveliness") == ob.name]
    bpy.ops.scantalk.clear()
    out["after_clear_tracks"] = len(_tracks(ob.data.shape_keys))
    out["owned_left"] = [n for n in owned if n in bpy.data.actions]
    out["artist_after_clear"] = artist_action in bpy.data.actions
    out["intensity_curve_kept"] = ob.animation_data is not None and ob.animation_data.action is not None
    # a face without the moods' keys: skipped with a warning from the settings, the panel says why
    plain = flame(p, "Plain")
    plain.scantalk.mood = "ANGRY"
    plain.scantalk.show_mood = True
    activate(plain)
    out["made_first_panel"] = [t for kind, t in draw_panel() if kind == "label" and "for a mood" in t]
    plain.scantalk.output = "SHAPE_KEYS"  # the default (Character's Shape Keys) would make the keys first
    out["plain_panel"] = [t for kind, t in draw_panel() if kind == "label" and "No ARKit keys for a mood" in t]
    animate(p, blinks=False, gaze=False)
    pk = plain.data.shape_keys
    out["plain_tracks"] = len(_tracks(pk)) if pk is not None else 0
    out["track_name"] = TRACK
    return out


SCENARIOS = {"moods": s_moods}

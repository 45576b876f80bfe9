"""Issue 20 in Blender: blinks, gaze and head motion keyed on ScanTalk's own NLA tracks; jaw follow by group.
Issue 26: brow raises and nods on the pitch accents ("prosody").

One scenario per issue runs everything in one Blender process, to keep the suite short.
"""

from __future__ import annotations

import numpy as np

import bpy
from scenarios import action_fcurves, activate, animate, draw_panel, expect_refusal, flame, fresh_scene, snapshot

TRACK = "ScanTalk Liveliness"


def _keyed_face(p: dict) -> tuple[bpy.types.Object, str]:
    """FLAME with the artist's own keys: blink and look keys (ARKit names, ICT spelling), a keyed Smile."""
    ob = flame(p)
    ob.shape_key_add(name="Basis", from_mix=False)
    for i, name in enumerate(("eyeBlink_L", "eyeBlink_R", "eyeLookIn_L", "eyeLookOut_L", "eyeLookUp_L",
                              "eyeLookDown_L", "Smile")):
        kb = ob.shape_key_add(name=name, from_mix=False)
        co = np.empty(len(kb.data) * 3, np.float32)
        kb.data.foreach_get("co", co)
        co = co.reshape(-1, 3)
        co[i * 10:(i + 1) * 10, 1] += 0.002  # ten vertices each: any offset will do for keying
        kb.data.foreach_set("co", co.ravel())
    smile = ob.data.shape_keys.key_blocks["Smile"]
    smile.keyframe_insert("value", frame=1)
    smile.value = 0.5
    smile.keyframe_insert("value", frame=30)
    return ob, ob.data.shape_keys.animation_data.action.name


def _tracks(id_data) -> list:
    ad = id_data.animation_data if id_data is not None else None
    return [t for t in ad.nla_tracks if t.name == TRACK] if ad is not None else []


def _strip_curves(track) -> dict:
    """{data path[index]: keyframes} of the track's one strip's action."""
    strip = track.strips[0]
    act = strip.action
    if hasattr(act, "layers") and len(act.layers):
        coll = [fc for layer in act.layers for st in layer.strips for bag in st.channelbags for fc in bag.fcurves]
    else:
        coll = act.fcurves
    out = {}
    for fc in coll:
        co = np.empty(len(fc.keyframe_points) * 2, np.float32)
        fc.keyframe_points.foreach_get("co", co)
        out[f"{fc.data_path}[{fc.array_index}]"] = co.reshape(-1, 2)
    return out


def s_liveliness(p: dict) -> dict:
    sc = fresh_scene(30)
    sc.frame_end = 200
    ob, artist_action = _keyed_face(p)
    artist_curves = action_fcurves(ob.data.shape_keys)
    out: dict = {}

    # the panel's Liveliness box names real properties and offers blinks here
    ob.scantalk.show_liveliness = True
    log = draw_panel()
    out["panel_props"] = sorted({n for kind, n in log if kind == "prop"} & {
        "blinks", "blink_interval", "gaze", "head_motion", "jaw_follow", "liveliness_seed"})

    ob.vertex_groups.new(name="Lower").add(list(range(3000, 3060)), 1.0, "REPLACE")
    eyes = []
    for name, x in (("EyeL", 0.03), ("EyeR", -0.03)):  # eye objects parented to the face, at its eyes
        eye = bpy.data.objects.new(name, None)
        sc.collection.objects.link(eye)
        eye.parent = ob
        eye.location = (x, 0.03, 0.02)
        eye.delta_rotation_euler = (0.1, 0.0, 0.0)  # the artist's own rest turn: kept, restored by Clear
        eyes.append(eye)
    activate(ob)
    kw = dict(audio_path=p["long_audio"], blinks=True, blink_interval=1.2, gaze=True, head_motion=True,
              liveliness_seed=3, jaw_follow="GROUP", jaw_follow_group="Lower", gaze_eye_left="EyeL",
              gaze_eye_right="EyeR")
    animate(p, **kw)
    key_tracks, ob_tracks = _tracks(ob.data.shape_keys), _tracks(ob)
    out["tracks"] = [len(key_tracks), len(ob_tracks)]
    out["key_blend"] = key_tracks[0].strips[0].blend_type
    curves = _strip_curves(key_tracks[0])
    out["key_paths"] = sorted(curves)
    blink = curves['key_blocks["eyeBlink_L"].value[0]']
    # the strip adds to the RNA default of a key's value where nothing beneath animates it (0 before 5.0, 1 from
    # 5.0): ScanTalk's curve is the blink less that base
    out["blink_max"] = float(blink[:, 1].max()) + float(bpy.types.ShapeKey.bl_rna.properties["value"].default)
    out["artist_action_kept"] = ob.data.shape_keys.animation_data.action.name == artist_action or \
        artist_action in bpy.data.actions
    out["artist_smile_curve_same"] = action_fcurves(ob.data.shape_keys).get('key_blocks["Smile"].value') == \
        artist_curves['key_blocks["Smile"].value']
    # evaluated: the blink key closes when the curve says so
    peak = float(blink[int(np.argmax(blink[:, 1])), 0])
    sc.frame_set(int(round(peak)))
    out["blink_value_at_peak"] = float(ob.data.shape_keys.key_blocks["eyeBlink_L"].value)
    # head motion: the delta rotation is animated, small, and the artist's rotation untouched
    head = _strip_curves(ob_tracks[0])
    rot = np.stack([head[f"delta_rotation_euler[{i}]"][:, 1] for i in range(3)], axis=1)
    out["head_max_deg"] = float(np.degrees(np.abs(rot)).max())
    out["head_moves"] = bool(np.abs(rot).max() > 1e-4)
    out["rotation_euler"] = list(ob.rotation_euler)
    eye_curves = [_strip_curves(_tracks(e)[0]) for e in eyes]
    eye_rot = np.stack([eye_curves[0][f"delta_rotation_euler[{i}]"][:, 1] for i in range(3)], axis=1)
    out["eye_turn_deg"] = float(np.degrees(np.abs(eye_rot - [0.1, 0.0, 0.0])).max())
    out["eyes_same"] = all(np.array_equal(eye_curves[0][k], eye_curves[1][k]) for k in eye_curves[0])
    # jaw follow: the group moves rigidly (distances inside it kept) at a frame where it moved
    from scenarios import evaluated

    rest = np.array([v.co for v in ob.data.vertices])[3000:3060]
    rigid, moved = 0.0, 0.0
    for f in (5, 15, 25):
        pos = evaluated(ob, f)[3000:3060]
        moved = max(moved, float(np.abs(pos - rest).max()))
        d0 = np.linalg.norm(rest[:, None] - rest[None], axis=2)
        d1 = np.linalg.norm(pos[:, None] - pos[None], axis=2)
        rigid = max(rigid, float(np.abs(d1 - d0).max()))
    out["jaw_moved_m"], out["jaw_rigid_err_m"] = moved, rigid

    # re-run with the same seed: replaced (one track each), the same curves
    animate(p, **kw)
    again = _strip_curves(_tracks(ob.data.shape_keys)[0])
    out["rerun_tracks"] = [len(_tracks(ob.data.shape_keys)), len(_tracks(ob))]
    out["rerun_same"] = all(np.array_equal(again[k], curves[k]) for k in curves)
    kw2 = dict(kw, liveliness_seed=4)
    animate(p, **kw2)
    other = _strip_curves(_tracks(ob.data.shape_keys)[0])
    out["other_seed_differs"] = any(not np.array_equal(other[k], curves[k]) for k in curves)

    # over the rig solve (Output: Character's Shape Keys): the blink track lies above the solve's and adds to it;
    # the head turns a bone of an armature this time
    arm = bpy.data.objects.new("Rig", bpy.data.armatures.new("Rig"))
    sc.collection.objects.link(arm)
    activate(arm)
    bpy.ops.object.mode_set(mode="EDIT")
    bone = arm.data.edit_bones.new("Head")
    bone.head, bone.tail = (0.0, -0.07, -0.045), (0.0, 0.05, -0.045)
    for name, x in (("EyeBoneL", 0.03), ("EyeBoneR", -0.03)):
        eb = arm.data.edit_bones.new(name)
        eb.head, eb.tail = (x, 0.03, 0.02), (x, 0.03, 0.05)  # pointing forward, out of the eye
    bpy.ops.object.mode_set(mode="OBJECT")
    for name in ("Head", "EyeBoneL", "EyeBoneR"):
        arm.pose.bones[name].rotation_mode = "XYZ"
    activate(ob)
    animate(p, **dict(kw, output="RIG", jaw_follow="NONE", head_armature="Rig", head_bone="Head",
                      gaze_eye_left="", gaze_eye_right="", gaze_armature="Rig", gaze_bone_left="EyeBoneL",
                      gaze_bone_right="EyeBoneR"))
    bone_curves = {k: v for t in _tracks(arm) for k, v in _strip_curves(t).items()}
    out["bone_paths"] = sorted({k.split(".rotation")[0] for k in bone_curves})
    out["eye_tracks_in_bone_run"] = [len(_tracks(e)) for e in eyes]
    turn = np.stack([bone_curves[f'pose.bones["Head"].rotation_euler[{i}]'][:, 1] for i in range(3)], axis=1)
    out["bone_turn_deg"] = float(np.degrees(np.abs(turn)).max())
    out["bone_run_object_tracks"] = len(_tracks(ob))
    names = [t.name for t in ob.data.shape_keys.animation_data.nla_tracks]
    out["rig_track_order"] = names
    rig_curves = _strip_curves(_tracks(ob.data.shape_keys)[0])
    rb = rig_curves['key_blocks["eyeBlink_L"].value[0]']
    peak = float(rb[int(np.argmax(rb[:, 1])), 0])
    sc.frame_set(int(round(peak)))
    out["rig_blink_at_peak"] = float(ob.data.shape_keys.key_blocks["eyeBlink_L"].value)

    # Clear removes ScanTalk's tracks and actions, not the artist's
    n_actions = len(bpy.data.actions)
    bpy.ops.scantalk.clear()
    out["after_clear_tracks"] = [len(_tracks(ob.data.shape_keys)), len(_tracks(ob))] + [len(_tracks(e)) for e in eyes]
    out["after_clear_tracks"].append(len(_tracks(arm)))
    out["eye_rest_after_clear"] = [round(x, 6) for x in eyes[0].delta_rotation_euler]
    out["actions_removed"] = n_actions - len(bpy.data.actions)
    out["artist_action_after_clear"] = artist_action in bpy.data.actions

    # a mesh without blink keys: blinks asked for by a script are refused, nothing changed; from the panel it is off
    plain = flame(p, "Plain")
    activate(plain)
    before = snapshot(plain)
    out["no_keys_refusal"] = expect_refusal(lambda: animate(p, blinks=True), "eyeBlink")
    out["no_keys_unchanged"] = snapshot(plain) == before
    plain.scantalk.show_liveliness = True
    plain.scantalk.show_mood = True
    # with the default output (Character's Shape Keys) the click makes the ARKit keys first: nothing is greyed out
    out["made_first_panel"] = [text for kind, text in draw_panel() if kind == "label" and "on this mesh" in text]
    plain.scantalk.output = "SHAPE_KEYS"  # a vertex output keeps the mesh's own keys: none to blink with
    out["no_keys_panel"] = [text for kind, text in draw_panel() if kind == "label" and "No eyeBlink" in text]
    return out


def s_prosody(p: dict) -> dict:
    """Issue 26: the Brows and Nods checkboxes; brow raises on the Key's ScanTalk Liveliness track (blend Add),
    nods in the head's delta rotation; strength 0 keys no raise; Clear removes exactly ScanTalk's tracks."""
    sc = fresh_scene(30)
    sc.frame_end = 600
    ob = flame(p)
    ob.shape_key_add(name="Basis", from_mix=False)
    for i, name in enumerate(("browInnerUp", "browOuterUp_L", "browOuterUp_R", "Smile")):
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
    artist = action_fcurves(ob.data.shape_keys)
    out: dict = {}
    ob.scantalk.show_liveliness = True
    ob.scantalk.head_motion = False
    log = draw_panel()
    out["panel_props"] = sorted({n for kind, n in log if kind == "prop"} & {"brows", "brow_strength", "nods",
                                                                           "nod_strength"})
    activate(ob)
    # the network on a 1,000-vertex proxy of the head: what is checked is keyed on the brow keys and the head,
    # not the network's motion, and 12 s of speech on all 5,023 vertices cost twice the scenario's time
    kw = dict(audio_path=p["voice"], blinks=False, gaze=False, brows=True, brow_strength=1.0, head_motion=True,
              nods=True, liveliness_seed=5, proxy_vertices=1000)
    animate(p, **kw)
    key_tracks, ob_tracks = _tracks(ob.data.shape_keys), _tracks(ob)
    out["tracks"] = [len(key_tracks), len(ob_tracks)]
    out["key_blend"] = key_tracks[0].strips[0].blend_type if key_tracks else None
    curves = _strip_curves(key_tracks[0])
    out["key_paths"] = sorted(curves)
    # the keyed curve is the weight less the key's RNA default, from which an Add strip starts (1 from 5.0 on)
    base = float(bpy.types.ShapeKey.bl_rna.properties["value"].default)
    inner = curves['key_blocks["browInnerUp"].value[0]'].copy()
    inner[:, 1] += base
    out["brow_max"] = float(inner[:, 1].max())
    left, right = np.r_[-1.0, inner[:-1, 1]], np.r_[inner[1:, 1], -1.0]
    out["brow_peak_frames"] = [float(f) for f in inner[(inner[:, 1] > 0.02) & (inner[:, 1] > left)
                                                      & (inner[:, 1] >= right), 0]]
    peak = float(inner[int(np.argmax(inner[:, 1])), 0])
    sc.frame_set(int(round(peak)))
    out["brow_value_at_peak"] = float(ob.data.shape_keys.key_blocks["browInnerUp"].value)
    head = _strip_curves(ob_tracks[0])
    out["head_pitch_max_deg"] = float(np.degrees(np.abs(head["delta_rotation_euler[0]"][:, 1])).max())
    out["artist_curves_same"] = action_fcurves(ob.data.shape_keys).get('key_blocks["Smile"].value') == \
        artist['key_blocks["Smile"].value']
    # strength 0: no raise keyed (nothing moves the brows), the rest as before
    animate(p, **dict(kw, brow_strength=0.0))
    zero = _strip_curves(_tracks(ob.data.shape_keys)[0]) if _tracks(ob.data.shape_keys) else {}
    out["zero_strength_brow_max"] = float(max((v[:, 1].max() + base for k, v in zero.items() if "brow" in k),
                                              default=0.0))
    # nods without head motion, asked by a script: refused, nothing changed
    before = snapshot(ob)
    out["nods_refusal"] = expect_refusal(lambda: animate(p, **dict(kw, head_motion=False)), "head motion")
    out["nods_refusal_unchanged"] = snapshot(ob) == before
    # Clear: ScanTalk's tracks go, the artist's Smile stays
    bpy.ops.scantalk.clear()
    out["after_clear_tracks"] = [len(_tracks(ob.data.shape_keys)), len(_tracks(ob))]
    out["artist_after_clear"] = action_fcurves(ob.data.shape_keys).get('key_blocks["Smile"].value') == \
        artist['key_blocks["Smile"].value']
    # a mesh without brow keys: the panel says so; a script asking for brows is refused
    plain = flame(p, "Plain")
    activate(plain)
    plain.scantalk.show_liveliness = True
    plain.scantalk.output = "SHAPE_KEYS"  # the default (Character's Shape Keys) would make the keys first
    out["no_keys_panel"] = [text for kind, text in draw_panel() if kind == "label" and "No brow keys" in text]
    out["no_keys_refusal"] = expect_refusal(lambda: animate(p, audio_path=p["voice"], brows=True), "brow keys")
    return out


SCENARIOS = {"liveliness": s_liveliness, "prosody": s_prosody}

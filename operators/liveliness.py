# SPDX-License-Identifier: GPL-3.0-or-later
"""Liveliness on an object (main thread only; the curves come from the worker, scantalk_addon/live/job.py).

What ScanTalk owns here, and nothing else is changed or removed:
* an NLA track named `ScanTalk Liveliness` on the object's Key, whose one strip (blend Add, so a blink lays
  over a rig solve's weights on a track below) plays an action
  ScanTalk made (tagged `scantalk_liveliness`) with LINEAR F-curves on the object's own eyeBlink, eyeLook and
  brow keys (issue 26's brow raises; its nods are in the head motion's pitch): the artist's action, keyframes and drivers stay untouched and keep playing on top;
* the same track on the object, whose action keys its delta rotation and delta location (head motion about
  the top of the neck): the artist's rotation and location keep their own values and curves;
* the same track on the eye objects the artist picked for the gaze (their delta rotation);
* the mood (issue 26) on the Key's same track and action: the worker's mood weights, added there to the
  blink and look curves of the same keys (blend Add lays them over the speech below).
Every such action is tagged with the face object's name, so Clear finds them wherever they are.
Blinks and gaze only act where the keys exist; with none the option is off (the panel says why), and no
geometry is ever added. Clear and a re-run remove exactly these.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import bpy
import numpy as np

from .. import compat
from ..scantalk_addon.errors import LivelinessError
from ..scantalk_addon.live.blinks import BlinkSettings
from ..scantalk_addon.live.brows import BrowSettings
from ..scantalk_addon.live.nods import NodSettings
from ..scantalk_addon.live.gaze import eye_deltas, eye_frame
from ..scantalk_addon.live.head_motion import euler_xyz, object_deltas, turn_in_frame
from ..scantalk_addon.live.layer import keys_for
from ..scantalk_addon.live.moods import signature
from ..scantalk_addon.motion import timing
from ..scantalk_addon.solve.names import match_rig
from ..settings import LIVELINESS_PROPERTIES
from . import request
from .fcurves import set_linear_keys

TRACK_NAME = "ScanTalk Liveliness"
OWNED_TAG = "scantalk_liveliness"
REST_TAG = "scantalk_delta_rest"  # an object's own delta rotation and location, kept while ScanTalk keys them


def _delta_rest(obj: bpy.types.Object) -> np.ndarray:
    """(6,) the object's own delta rotation and location: recorded before ScanTalk first keys them (an animated
    property keeps its last evaluated value, so reading it on a re-run would add the old turn)."""
    if REST_TAG not in obj:
        obj[REST_TAG] = [*obj.delta_rotation_euler, *obj.delta_location]
    return np.array(obj[REST_TAG], dtype=np.float64)


def _restore_rest(obj: bpy.types.Object) -> None:
    if REST_TAG in obj:
        rest = list(obj[REST_TAG])
        del obj[REST_TAG]
        obj.delta_rotation_euler = rest[:3]
        obj.delta_location = rest[3:]
KEY_PREFIX = "ScanTalk_"  # ScanTalk's own result keys (results.KEY_PREFIX) are never blink keys

PROPERTIES = LIVELINESS_PROPERTIES


@dataclass
class LiveRequest:
    """What to add after the result is written."""

    blinks: bool = False
    gaze: bool = False
    head_motion: bool = False
    blink_interval: float = 3.5
    seed: int = 0
    brows: bool = False  # issue 26: brow raises and nods on the pitch accents
    brow_strength: float = 1.0
    nods: bool = False
    nod_strength: float = 1.0
    followed: np.ndarray | None = None  # vertex indices that follow the jaw
    eyes: tuple[str, ...] = ()  # eye objects the gaze turns
    head_bone: tuple[str, str] | None = None  # (armature object, bone) the head motion turns; None: the object
    eye_bones: tuple[tuple[str, str], ...] = ()  # (armature object, bone) pairs the gaze turns
    mood: dict[str, Any] | None = None  # the job's "mood" (live/job.mood_of), or None
    notes: list[str] = field(default_factory=list)  # what was skipped and why (reported as warnings)

    def job(self) -> dict[str, Any]:
        """The worker job's liveliness entries (the jaw-follow file is staged by the caller)."""
        if not (self.blinks or self.gaze or self.head_motion or self.mood or self.brows):
            return {}
        return {"liveliness": {"blinks": self.blinks, "gaze": self.gaze, "head_motion": self.head_motion,
                               "blink_interval": self.blink_interval, "seed": self.seed, "brows": self.brows,
                               "brow_strength": self.brow_strength, "nods": self.nods,
                               "nod_strength": self.nod_strength,
                               **({"mood": self.mood} if self.mood else {})}}


def key_names(ob: bpy.types.Object) -> list[str]:
    """The object's own relative shape keys (not the Basis, not ScanTalk's)."""
    key = ob.data.shape_keys if ob is not None and ob.type == "MESH" else None
    if key is None or not key.use_relative:
        return []
    return [kb.name for kb in key.key_blocks[1:] if not kb.name.startswith(KEY_PREFIX)]


def available(ob: bpy.types.Object) -> dict[str, bool]:
    """{"blinks": the object has eyeBlink keys for both eyes, "gaze": it has eyeLook keys, "brows": it has
    browInnerUp or browOuterUp keys} (by name)."""
    return keys_for(key_names(ob))


def _eye_names(ob: bpy.types.Object, given: Mapping[str, Any] | None = None) -> tuple[str, ...]:
    given = given or {}
    return tuple(n for n in (given.get(k, getattr(ob.scantalk, k)) for k in ("gaze_eye_left", "gaze_eye_right")) if n)


def _eye_bone_names(ob: bpy.types.Object, given: Mapping[str, Any] | None = None) -> tuple[str, tuple[str, ...]]:
    given = given or {}
    arm = str(given.get("gaze_armature", ob.scantalk.gaze_armature))
    bones = tuple(n for n in (given.get(k, getattr(ob.scantalk, k)) for k in ("gaze_bone_left", "gaze_bone_right"))
                  if n)
    return arm, bones


def _bone(armature: str, bone: str, what: str) -> tuple[str, str]:
    """(armature, bone), checked: an armature object with that bone, rotation XYZ Euler; LivelinessError."""
    arm = bpy.data.objects.get(armature)
    if arm is None or arm.type != "ARMATURE":
        raise LivelinessError(f"{what}: '{armature}' is no armature object: pick the rig's armature, or leave it empty")
    pb = arm.pose.bones.get(bone)
    if pb is None:
        raise LivelinessError(f"{what}: the armature '{armature}' has no bone '{bone}': pick one of its bones")
    if pb.rotation_mode != "XYZ":
        raise LivelinessError(f"{what}: the bone '{bone}' uses rotation mode {pb.rotation_mode}; ScanTalk keys its "
                              "rotation as XYZ Euler: set it to XYZ Euler")
    return armature, bone


def missing_reason(ob: bpy.types.Object, part: str, given: Mapping[str, Any] | None = None,
                   made_first: bool = False) -> str | None:
    """Why blinks, gaze or brows cannot act on `ob` (the panel's and poll's message), or None. `made_first`: the
    click makes the ARKit keys before it animates, and the made keys carry every part."""
    if made_first or available(ob)[part]:
        return None
    if part == "gaze" and (_eye_names(ob, given) or _eye_bone_names(ob, given)[1]):
        return None
    keys = {"blinks": "eyeBlink keys for both eyes (eyeBlinkLeft/Right, eyeBlink_L/_R, ...)",
            "gaze": "eyeLook keys (eyeLookInLeft, eyeLookUp_L, ...)",
            "brows": "brow keys (browInnerUp, browOuterUpLeft, browInnerUp_L, ...)"}[part]
    return f"'{ob.name}' has no {keys}: ScanTalk never adds geometry, it drives the object's own keys"


MOOD_PATH = "scantalk.mood_intensity"


def mood_keys_reason(ob: bpy.types.Object, made_first: bool = False) -> str | None:
    """Why a mood cannot act on `ob` (none of the moods' ARKit keys), or None; `made_first` as missing_reason."""
    if made_first:
        return None
    found = set(match_rig(key_names(ob)).channel_keys())
    if found & {k for m in ("happy", "sad", "surprised", "angry") for k in signature(m)}:
        return None
    return (f"'{ob.name}' has none of the moods' ARKit keys (browInnerUp, mouthSmile_L, ...): ScanTalk never adds "
            "geometry, it drives the object's own keys")


def _intensity_keys(ob: bpy.types.Object, frame_start: int) -> list[list[float]]:
    """The artist's keyed Intensity read at every scene frame from `frame_start` to the scene's end (or its
    last keyframe), as [frame, value] pairs; [] when it is not animated."""
    ad = ob.animation_data
    coll = compat.fcurves(ad.action, ob) if ad is not None and ad.action is not None else None
    fc = coll.find(MOOD_PATH) if coll is not None else None
    if fc is None or not len(fc.keyframe_points):
        return []
    last = max(int(bpy.context.scene.frame_end), int(max(k.co[0] for k in fc.keyframe_points)) + 1, frame_start + 1)
    return [[float(f), float(fc.evaluate(f))] for f in range(int(frame_start), last + 1)]


def mood_request(ob: bpy.types.Object, frame_start: int) -> dict[str, Any] | None:
    """The job's mood from the object's Mood box (live/job.mood_of reads it), or None when it adds nothing."""
    s = ob.scantalk
    keys = _intensity_keys(ob, frame_start)
    timed = [{"frame": int(t.frame), "mood": t.mood.lower(), "intensity": float(t.intensity)} for t in s.timed_moods]
    if s.mood == "NEUTRAL" and not timed:
        return None
    scene = bpy.context.scene
    return {"mood": s.mood.lower(), "intensity": float(s.mood_intensity), "transition": float(s.mood_transition),
            "timed": timed, "intensity_keys": keys, "frame_start": int(frame_start),
            "scene_fps": timing.scene_rate(scene.render.fps, scene.render.fps_base)}


def gather(ob: bpy.types.Object, given: Mapping[str, Any], output: str, frame_start: int = 1,
           made_keys: tuple[str, ...] = ()) -> LiveRequest:
    """The liveliness of a run from the operator's given properties and the object's settings. Blinks or gaze
    asked for explicitly (a script) on an object without the keys is an error; from the settings they are
    skipped (the panel shows them disabled). `made_keys`: the ARKit keys the run makes first (issue 25), which
    count as the object's. Raises LivelinessError / RegionError, changing nothing."""
    s = ob.scantalk

    def value(name: str) -> Any:
        return given[name] if name in given else getattr(s, name)

    found = keys_for(key_names(ob) + list(made_keys)) if made_keys else available(ob)
    eyes = _eye_names(ob, given)
    for name in eyes:
        eye = bpy.data.objects.get(name)
        if eye is None or eye == ob:
            raise LivelinessError(f"no other object named '{name}' to turn as an eye: pick the eye objects, or "
                                  "leave Left Eye / Right Eye empty")
        if eye.rotation_mode != "XYZ":
            raise LivelinessError(f"the eye '{name}' uses rotation mode {eye.rotation_mode}; the gaze keys its "
                                  "delta rotation as XYZ Euler: set it to XYZ Euler")
    eye_armature, eye_bones = _eye_bone_names(ob, given)
    found = dict(found, gaze=found["gaze"] or bool(eyes) or bool(eye_bones))
    live = LiveRequest(head_motion=bool(value("head_motion")), blink_interval=float(value("blink_interval")),
                       seed=int(value("liveliness_seed")))
    live.brow_strength, live.nod_strength = float(value("brow_strength")), float(value("nod_strength"))
    for part in ("blinks", "gaze", "brows"):
        wanted = bool(value(part))
        if wanted and not found[part]:
            if part in given:
                raise LivelinessError(missing_reason(ob, part))
            wanted = False
        if wanted and output == "MESH_CACHE" and not (part == "gaze" and (eyes or eye_bones)):
            live.notes.append(f"{part} skipped: the Mesh Cache output overwrites the shape keys they drive; use "
                              "Shape Keys or Compact Shape Keys")
            wanted = False
        setattr(live, part, wanted)
    if live.gaze:
        live.eyes = eyes
        live.eye_bones = tuple(_bone(eye_armature, b, "Eye Armature") for b in eye_bones)
    mood = mood_request(ob, frame_start)
    mood_reason = None if mood is None else mood_keys_reason(ob, made_first=bool(made_keys))
    if mood_reason is not None:
        live.notes.append(f"mood skipped: {mood_reason}")
    elif mood is not None and output == "MESH_CACHE":
        live.notes.append("mood skipped: the Mesh Cache output overwrites the shape keys it drives; use Shape Keys, "
                          "Compact Shape Keys or Character's Shape Keys")
    elif mood is not None:
        from ..scantalk_addon.live.job import mood_of

        mood_of(mood)  # checked now (LivelinessError), not after the network
        live.mood = mood
    if live.blinks:
        BlinkSettings(interval_s=live.blink_interval).checked()
    live.nods = bool(value("nods"))
    if live.nods and not live.head_motion:
        if "nods" in given:
            raise LivelinessError("nods go on the head motion's pitch: turn Head Motion on too")
        live.nods = False  # the panel greys Nods out without Head Motion
    BrowSettings(strength=live.brow_strength).checked()
    NodSettings(strength=live.nod_strength).checked()
    if live.seed < 0:
        raise LivelinessError(f"the liveliness seed must be 0 or more, got {live.seed}")
    armature, bone = str(value("head_armature")), str(value("head_bone"))
    if live.head_motion and (armature or bone):
        live.head_bone = _bone(armature, bone, "Head Armature")
    elif live.head_motion and ob.rotation_mode != "XYZ":
        raise LivelinessError(f"head motion keys the delta rotation as XYZ Euler, but '{ob.name}' uses "
                              f"{ob.rotation_mode}: set its rotation mode to XYZ Euler or turn Head Motion off")
    if live.head_motion and live.head_bone is None and not np.allclose(ob.scale, ob.scale[0], rtol=1e-4):
        raise LivelinessError(f"head motion needs a uniform scale, but '{ob.name}' is scaled {tuple(ob.scale)}: "
                              "apply the scale (Ctrl A) or turn Head Motion off")
    if value("jaw_follow") == "GROUP":
        group = str(value("jaw_follow_group"))
        if not group:
            raise LivelinessError("Jaw Follow 'Vertex Group' needs a group: pick the lower teeth and tongue's group")
        reason = request.vertex_group_reason(ob, group)
        if reason:
            raise LivelinessError(reason)
        followed = np.flatnonzero(request.vertex_group_weights(ob, group) > 0)
        if len(followed) == 0:
            raise LivelinessError(f"vertex group '{group}' of '{ob.name}' holds no vertex; assign the lower teeth "
                                  "and tongue to it")
        live.followed = followed
    return live


# ----------------------------------------------------------------------------- writing


def _track_action(id_data: bpy.types.ID, name: str, curves: list[tuple[str, int, np.ndarray]],
                  frame_start: int, blend: str, owner: str) -> bpy.types.Action:
    """An owned action with LINEAR F-curves (data path, index, (N, 2) keyframes), played by a new strip
    (blend `blend`) on a new `ScanTalk Liveliness` track of `id_data`. The F-curves are made while the action is
    assigned (action slots on 4.4+), then the artist's action and slot are put back as they were."""
    ad = id_data.animation_data or id_data.animation_data_create()
    action = bpy.data.actions.new(name)
    action[OWNED_TAG] = owner
    old_action = ad.action
    old_slot = getattr(ad, "action_slot", None) if old_action is not None else None
    linear = bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items["LINEAR"].value
    try:
        ad.action = action
        for path, index, co in curves:
            fc = compat.ensure_fcurve(action, id_data, path, group="ScanTalk Liveliness", index=index)
            set_linear_keys(fc, co, linear)
    finally:
        ad.action = old_action
        if old_slot is not None and getattr(ad, "action_slot", None) != old_slot:
            ad.action_slot = old_slot
    track = ad.nla_tracks.new()
    track.name = TRACK_NAME
    strip = track.strips.new(TRACK_NAME, int(frame_start), action)
    strip.blend_type = blend
    if hasattr(strip, "action_slot") and strip.action_slot is None and len(action.slots):
        strip.action_slot = action.slots[0]
    return action


def _paths_below(id_data: bpy.types.ID) -> set[str]:
    """Data paths the NLA tracks of `id_data` (not ScanTalk's liveliness, not muted) animate."""
    ad = id_data.animation_data
    paths: set[str] = set()
    for track in ad.nla_tracks if ad is not None else ():
        if track.name == TRACK_NAME or track.mute:
            continue
        for strip in track.strips:
            act = strip.action
            if act is None:
                continue
            if hasattr(act, "layers") and len(act.layers):
                paths.update(fc.data_path for layer in act.layers for st in layer.strips for bag in st.channelbags
                             for fc in bag.fcurves)
            elif hasattr(act, "fcurves"):
                paths.update(fc.data_path for fc in act.fcurves)
    return paths


def _add_base(key: bpy.types.Key, path: str, below: set[str]) -> float:
    """What an Add strip adds to where nothing beneath animates `path`: NLA starts from the property's RNA default,
    which for a shape key's value is 0 up to Blender 4.5 and 1 from 5.0 on (so a blink of 0.3 would read 1)."""
    if path in below:
        return 0.0
    return float(type(key.key_blocks[0]).bl_rna.properties["value"].default) if len(key.key_blocks) else 0.0


def write(ob: bpy.types.Object, curves: Mapping[str, Any], frame_start: int, scene_fps: float,
          network_matrix: list, eyes: tuple[str, ...] = (), head_bone: tuple[str, str] | None = None,
          eye_bones: tuple[tuple[str, str], ...] = ()) -> list[str]:
    """Key the worker's curves (live/job.curves_for_job) on `ob`; returns what was added, for the report."""
    clear(ob)
    added: list[str] = []
    fps = float(curves["fps"])
    channels = {k: np.asarray(v, dtype=np.float64) for k, v in dict(curves.get("channels") or {}).items()}
    moods = {k: np.asarray(v, dtype=np.float64) for k, v in dict(curves.get("moods") or {}).items()}
    if channels or moods:
        names = key_names(ob)
        by_channel = match_rig(names).channel_keys()
        per_key: dict[str, np.ndarray] = {}
        for layer in (channels, moods):  # one curve per key: the blink or look, plus the mood (both Add)
            for c, keys in by_channel.items():
                for k in (keys if c in layer else ()):
                    per_key[names[k]] = per_key[names[k]] + layer[c] if names[k] in per_key else layer[c]
        rows = list(per_key.items())
        if rows:
            key = ob.data.shape_keys
            below = _paths_below(key)
            paths = [f'key_blocks["{name}"].value' for name, _ in rows]
            base = np.array([_add_base(key, path, below) for path in paths])
            kt = timing.weight_keyframes(np.stack([w for _, w in rows], axis=1) - base, frame_start, scene_fps, fps)
            _track_action(key, f"ScanTalk_Live_{ob.name}", [(path, 0, kt.key(i)) for i, path in enumerate(paths)],
                          frame_start, "ADD", ob.name)  # over a rig solve's weights on the track below
            added.append(f"{curves.get('blinks', 0)} blinks" if "eyeBlinkLeft" in channels else "")
            added.append("gaze" if "eyeLookInLeft" in channels else "")
            added.append(f"mood on {sum(1 for c, ks in by_channel.items() if c in moods for _ in ks)} keys"
                         if moods else "")
            added.append(f"{curves.get('brow_raises', 0)} brow raises" if "browInnerUp" in channels else "")
    arm = bpy.data.objects.get(head_bone[0]) if head_bone is not None else None
    if curves.get("head") is not None and arm is not None and head_bone[1] in arm.pose.bones:
        # the bone turns in its rest frame (pose = rest @ rotation), about its head (the joint)
        rest = np.array(arm.matrix_world) @ np.array(arm.data.bones[head_bone[1]].matrix_local)
        frame = eye_frame(np.array(ob.matrix_world), np.asarray(network_matrix), rest)
        euler = euler_xyz(turn_in_frame(np.asarray(curves["head"], dtype=np.float64), frame))
        kt = timing.weight_keyframes(euler, frame_start, scene_fps, fps)
        path = f'pose.bones["{head_bone[1]}"].rotation_euler'
        _track_action(arm, f"ScanTalk_Head_{ob.name}", [(path, i, kt.key(i)) for i in range(3)], frame_start,
                      "ADD", ob.name)  # over the rig's own pose on the tracks below
        added.append(f"head motion on bone {head_bone[1]}" + (f" ({curves['nods']} nods)" if curves.get("nods") else ""))
    elif curves.get("head") is not None:
        angles = np.asarray(curves["head"], dtype=np.float64)
        rotation = np.array(ob.rotation_euler.to_matrix())
        euler, dloc = object_deltas(angles, np.asarray(network_matrix), rotation, float(ob.scale[0]))
        rest = _delta_rest(ob)
        base_rot, base_loc = rest[:3], rest[3:]
        kt = timing.weight_keyframes(np.concatenate([euler + base_rot, dloc + base_loc], axis=1), frame_start,
                                     scene_fps, fps)
        _track_action(ob, f"ScanTalk_Head_{ob.name}",
                      [("delta_rotation_euler", i, kt.key(i)) for i in range(3)]
                      + [("delta_location", i, kt.key(3 + i)) for i in range(3)], frame_start,
                      "REPLACE", ob.name)  # the whole delta: its resting value plus the turn
        added.append("head motion" + (f" ({curves['nods']} nods)" if curves.get("nods") else ""))
    if curves.get("gaze") is not None and eyes:
        angles = np.asarray(curves["gaze"], dtype=np.float64)
        for name in eyes:
            eye = bpy.data.objects.get(name)
            if eye is None:
                continue
            parent = np.array(eye.parent.matrix_world) if eye.parent is not None else None
            frame = eye_frame(np.array(ob.matrix_world), np.asarray(network_matrix), parent)
            euler = eye_deltas(angles, frame) + _delta_rest(eye)[:3]
            kt = timing.weight_keyframes(euler, frame_start, scene_fps, fps)
            _track_action(eye, f"ScanTalk_Gaze_{eye.name}", [("delta_rotation_euler", i, kt.key(i)) for i in range(3)],
                          frame_start, "REPLACE", ob.name)
        added.append(f"gaze on {', '.join(eyes)}")
    if curves.get("gaze") is not None and eye_bones:
        angles = np.asarray(curves["gaze"], dtype=np.float64)
        by_armature: dict[str, list[tuple[str, int, np.ndarray]]] = {}
        for armature, bone in eye_bones:
            arm_ob = bpy.data.objects.get(armature)
            if arm_ob is None or bone not in arm_ob.pose.bones:
                continue
            rest = np.array(arm_ob.matrix_world) @ np.array(arm_ob.data.bones[bone].matrix_local)
            euler = eye_deltas(angles, eye_frame(np.array(ob.matrix_world), np.asarray(network_matrix), rest))
            kt = timing.weight_keyframes(euler, frame_start, scene_fps, fps)
            by_armature.setdefault(armature, []).extend(
                (f'pose.bones["{bone}"].rotation_euler', i, kt.key(i)) for i in range(3))
        for armature, rows in by_armature.items():
            _track_action(bpy.data.objects[armature], f"ScanTalk_Gaze_{ob.name}", rows, frame_start, "ADD", ob.name)
        if by_armature:
            added.append(f"gaze on bones {', '.join(b for _, b in eye_bones)}")
    return [a for a in added if a]


def clear(ob: bpy.types.Object) -> list[str]:
    """Remove ScanTalk's liveliness tracks of `ob` (on it, its Key and its eye objects) and their actions."""
    removed = 0
    key = ob.data.shape_keys if ob.type == "MESH" else None
    for id_data in (ob, key, *(o for o in bpy.data.objects if o != ob)):
        ad = getattr(id_data, "animation_data", None) if id_data is not None else None
        if ad is None:
            continue
        for track in [t for t in ad.nla_tracks if t.name == TRACK_NAME]:
            actions = [st.action for st in track.strips if st.action is not None]
            if not actions or not all(a.get(OWNED_TAG) == ob.name for a in actions):
                continue  # another face's, or the artist's own track of that name
            ad.nla_tracks.remove(track)
            removed += 1
            if isinstance(id_data, bpy.types.Object):
                _restore_rest(id_data)
            for action in actions:
                if action.users == 0:
                    bpy.data.actions.remove(action)
    return ["the liveliness tracks"] if removed else []


# ----------------------------------------------------------------------------- the list of timed moods


class SCANTALK_OT_mood_add(bpy.types.Operator):
    """Add a change of mood at the current frame (the Mood box's list)"""

    bl_idname = "scantalk.mood_add"
    bl_label = "Add Timed Mood"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        ob = context.active_object
        if ob is None or ob.type != "MESH":
            cls.poll_message_set("Select the mesh object whose mood changes")
            return False
        return True

    def execute(self, context: bpy.types.Context) -> set[str]:
        s = context.active_object.scantalk
        item = s.timed_moods.add()
        item.frame = int(context.scene.frame_current)
        item.mood = s.mood
        s.timed_moods_index = len(s.timed_moods) - 1
        return {"FINISHED"}


class SCANTALK_OT_mood_remove(bpy.types.Operator):
    """Remove the selected change of mood from the list"""

    bl_idname = "scantalk.mood_remove"
    bl_label = "Remove Timed Mood"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        ob = context.active_object
        if ob is None or ob.type != "MESH" or not len(ob.scantalk.timed_moods):
            cls.poll_message_set("The list of timed moods is empty")
            return False
        return True

    def execute(self, context: bpy.types.Context) -> set[str]:
        s = context.active_object.scantalk
        s.timed_moods.remove(min(s.timed_moods_index, len(s.timed_moods) - 1))
        s.timed_moods_index = max(0, min(s.timed_moods_index, len(s.timed_moods) - 1))
        return {"FINISHED"}


CLASSES = (SCANTALK_OT_mood_add, SCANTALK_OT_mood_remove)

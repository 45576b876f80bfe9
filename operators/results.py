# SPDX-License-Identifier: GPL-3.0-or-later
"""Writing and removing the ScanTalk result on an object (main thread only; no maths here).

What ScanTalk owns on an object, and nothing else is ever changed or removed:
* shape keys named `ScanTalk_0000`, `ScanTalk_0001`, ... (Shape Keys: one per frame) or
  `ScanTalk_B00`, `ScanTalk_B01`, ... and `ScanTalk_Offset` (Compact Shape Keys: basis keys and the
  constant offset), and the Basis, if ScanTalk created it;
* the F-curves `key_blocks["ScanTalk_…"].value` — in the Key's existing action if the artist has
  one (added alongside the artist's curves), else in an action ScanTalk creates and owns;
* the modifier named `ScanTalk` (MESH_CACHE) and its PC2 file `//scantalk/<object>.pc2`;
* one sound strip per object (its name is recorded in `Object.scantalk.result_strip`);
* Output Character's Shape Keys: the NLA track `ScanTalk` on the Key and its one action (tagged), which keys
  the artist's own shape keys' values; the keys themselves, their static values, the artist's action and
  drivers are never touched (the artist's action plays on top of the track). With Keep Residual, compact
  corrective keys `ScanTalk_B00`... keyed in that same action.
Frame timing comes from `scantalk_addon.motion.timing`.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile

import bpy
import numpy as np

from ..scantalk_addon.motion import timing
from ..scantalk_addon.errors import MeshError, OutputError
from .. import compat
from . import liveliness
from .fcurves import set_linear_keys

KEY_PREFIX = "ScanTalk_"
MODIFIER_NAME = "ScanTalk"
FCURVE_PREFIX = f'key_blocks["{KEY_PREFIX}'
OWNED_TAG = "scantalk_owned"


# ----------------------------------------------------------------------------- inspection


def has_result(ob: bpy.types.Object) -> bool:
    s = ob.scantalk
    return bool(s.result_output) or MODIFIER_NAME in ob.modifiers or any(
        kb.name.startswith(KEY_PREFIX) for kb in (ob.data.shape_keys.key_blocks if ob.data.shape_keys else ())
    )


def cache_mismatch(ob: bpy.types.Object) -> str | None:
    """Why the object's ScanTalk Mesh Cache no longer fits the mesh, or None.

    Blender's Mesh Cache modifier silently leaves a mesh at rest when the vertex counts differ
    (the error is not exposed to Python), so ScanTalk checks it itself.
    """
    if ob is None or ob.type != "MESH":
        return None
    mod = ob.modifiers.get(MODIFIER_NAME)
    if mod is None or mod.type != "MESH_CACHE":
        return None
    n_mesh = len(ob.data.vertices)
    n_cache = ob.scantalk.result_vertex_count
    path = bpy.path.abspath(mod.filepath)
    if not os.path.isfile(path):
        return f"The ScanTalk cache file is missing ({path}): re-run Animate from Audio or Clear"
    if n_cache and n_cache != n_mesh:
        return (f"The mesh now has {n_mesh} vertices but its ScanTalk cache has {n_cache}: the Mesh Cache does nothing. "
                "Re-run Animate from Audio (or Clear) after editing the mesh")
    return None


# ----------------------------------------------------------------------------- clear


def _remove_strip(ob: bpy.types.Object) -> bool:
    s = ob.scantalk
    if not s.result_strip:
        return False
    scene = bpy.data.scenes.get(s.result_strip_scene) if s.result_strip_scene else None
    removed = False
    for sc in [scene] if scene is not None else list(bpy.data.scenes):
        se = sc.sequence_editor
        if se is None:
            continue
        strip = compat.strips_all(se).get(s.result_strip)
        if strip is not None and strip.type == "SOUND" and strip.get(OWNED_TAG) == ob.name:
            sound = getattr(strip, "sound", None)
            compat.strips(se).remove(strip)
            if sound is not None and sound.users == 0:
                bpy.data.sounds.remove(sound)
            removed = True
            break
    s.result_strip = ""
    s.result_strip_scene = ""
    return removed


def adopt_strip(ob: bpy.types.Object, scene: bpy.types.Scene, name: str) -> None:
    """The artist picked ScanTalk's own sound strip as the audio source: from now on it is theirs,
    so this re-run (and Clear) leaves it in place instead of removing it with the old result."""
    s = ob.scantalk
    if s.result_strip != name or (s.result_strip_scene and s.result_strip_scene != scene.name):
        return
    se = scene.sequence_editor
    strip = compat.strips_all(se).get(name) if se is not None else None
    if strip is not None and strip.get(OWNED_TAG) == ob.name:
        del strip[OWNED_TAG]
    s.result_strip = ""
    s.result_strip_scene = ""


def _remove_shape_keys(ob: bpy.types.Object) -> int:
    s = ob.scantalk
    key = ob.data.shape_keys
    if key is None:
        return 0
    ad = key.animation_data
    action = ad.action if ad is not None else None
    if action is not None:
        compat.remove_fcurves(action, key, FCURVE_PREFIX)
        if action.get(OWNED_TAG) and compat.fcurve_count(action, key) == 0:
            ad.action = None
            if action.users == 0:
                bpy.data.actions.remove(action)
    ours = [kb for kb in key.key_blocks if kb.name.startswith(KEY_PREFIX)]
    active = ob.active_shape_key.name if ob.active_shape_key is not None else None
    for kb in ours:
        ob.shape_key_remove(kb)
    key = ob.data.shape_keys
    if key is not None and s.result_created_basis and len(key.key_blocks) == 1:
        ob.shape_key_clear()  # only the Basis ScanTalk added is left: back to no shape keys
    elif key is not None and active is not None and active in key.key_blocks:
        ob.active_shape_key_index = key.key_blocks.find(active)
    s.result_created_basis = False
    s.result_action = ""
    s.result_action_owned = False
    return len(ours)


def _remove_modifier(ob: bpy.types.Object) -> bool:
    mod = ob.modifiers.get(MODIFIER_NAME)
    if mod is None or mod.type != "MESH_CACHE":
        return False
    ob.modifiers.remove(mod)
    return True


def clear_result(ob: bpy.types.Object, delete_cache_file: bool = False) -> list[str]:
    """Remove everything ScanTalk put on `ob`; returns what was removed (for the report)."""
    s = ob.scantalk
    removed: list[str] = []
    if _remove_rig_track(ob):
        removed.append("the solved weights (NLA track ScanTalk)")
    s.result_rig = ""
    n = _remove_shape_keys(ob)
    if n:
        removed.append(f"{n} shape keys")
    cache = s.result_cache_path
    if _remove_modifier(ob):
        removed.append("the Mesh Cache modifier")
    if delete_cache_file and cache:
        path = bpy.path.abspath(cache)
        try:
            os.remove(path)
            removed.append(f"the cache file {path}")
        except FileNotFoundError:
            pass
        except OSError:
            pass
    if _remove_strip(ob):
        removed.append("the sound strip")
    removed.extend(liveliness.clear(ob))  # issue 20: ScanTalk's liveliness NLA tracks
    s.result_output = ""
    s.result_key_count = 0
    s.result_cache_path = ""
    s.result_vertex_count = 0
    s.result_compact_k = 0
    s.result_compact_max_error = s.result_compact_rms_error = s.result_compact_max_error_m = 0.0
    s.result_compact_capped = False
    return removed


# ----------------------------------------------------------------------------- write


def replace_result(ob: bpy.types.Object, write, *args) -> None:
    """Clear the previous result, then `write(ob, *args)` the new one; a write that fails (or is
    interrupted) is cleared too, so the object never keeps half a result."""
    clear_result(ob)
    try:
        write(ob, *args)
    except BaseException:
        clear_result(ob)
        raise


def cache_destination(ob: bpy.types.Object) -> tuple[str, str, str | None]:
    """(absolute path, path for the modifier, warning) of the object's PC2 file."""
    name = bpy.path.clean_name(ob.name) + ".pc2"
    if bpy.data.filepath:
        rel = "//scantalk/" + name
        return bpy.path.abspath(rel), rel, None
    folder = os.path.join(tempfile.gettempdir(), "scantalk")
    path = os.path.join(folder, name)
    return path, path, (
        f"The .blend file is not saved, so the PC2 cache went to a temporary folder ({path}); "
        "save the file and re-run to keep the cache next to it"
    )


def install_cache_file(src: str, dest: str) -> None:
    """Copy the worker's PC2 to its final place atomically (temp name in the same folder, rename)."""
    folder = os.path.dirname(dest)
    try:
        os.makedirs(folder, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".scantalk-", suffix=".pc2", dir=folder)
        os.close(fd)
        try:
            shutil.copyfile(src, tmp)
            os.replace(tmp, dest)
        except BaseException:
            try:
                os.remove(tmp)
            except OSError:
                pass
            raise
    except OSError as exc:
        raise OutputError(f"cannot write the cache {dest}: {exc.strerror or exc}; save the .blend somewhere writable") from exc


def _add_keys(ob: bpy.types.Object, offsets: np.ndarray, names: list[str], absolute: bool) -> bool:
    """Relative keys `names` (to the reference key), one per row of `offsets` ((N, V, 3): absolute
    positions when `absolute`, else offsets from the reference key); returns whether the Basis was
    created. The artist's active key stays active."""
    active_index = ob.active_shape_key_index
    created_basis = ob.data.shape_keys is None
    if created_basis:
        ob.shape_key_add(name="Basis", from_mix=False)
    key = ob.data.shape_keys
    rest = None
    if not absolute:
        rest = np.empty(len(key.reference_key.data) * 3, dtype=np.float32)
        key.reference_key.data.foreach_get("co", rest)
    for name, row in zip(names, offsets):
        kb = ob.shape_key_add(name=name, from_mix=False)
        flat = np.ascontiguousarray(row, dtype=np.float32).ravel()
        kb.data.foreach_set("co", flat if absolute else rest + flat)
        kb.relative_key = key.reference_key
        kb.value = 0.0
    ob.active_shape_key_index = 0 if created_basis else active_index
    return created_basis


def _key_action(ob: bpy.types.Object) -> tuple[bpy.types.Action, bool]:
    """The Key's action (the artist's, else a new one ScanTalk owns) and whether ScanTalk owns it."""
    key = ob.data.shape_keys
    ad = key.animation_data or key.animation_data_create()
    owned = ad.action is None
    if owned:
        action = bpy.data.actions.new(f"ScanTalk_{ob.name}")
        action[OWNED_TAG] = True
        ad.action = action
    return ad.action, owned


def _key_curves(ob: bpy.types.Object, names: list[str], kt: timing.KeyframeTable) -> None:
    """LINEAR F-curves `key_blocks[name].value` from the keyframe table (key i -> names[i])."""
    s = ob.scantalk
    key = ob.data.shape_keys
    action, owned = _key_action(ob)
    linear = bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items["LINEAR"].value
    for i, name in enumerate(names):
        fc = compat.ensure_fcurve(action, key, f'key_blocks["{name}"].value', group="ScanTalk")
        set_linear_keys(fc, kt.key(i), linear)
    s.result_action = action.name
    s.result_action_owned = owned
    s.result_key_count = len(names)


def write_shape_keys(ob: bpy.types.Object, frames: np.ndarray, kt: timing.KeyframeTable) -> None:
    """One relative key per frame (relative to the reference key) with LINEAR value keys."""
    names = [f"{KEY_PREFIX}{i:04d}" for i in range(frames.shape[0])]
    ob.scantalk.result_created_basis = _add_keys(ob, frames, names, absolute=True)
    _key_curves(ob, names, kt)


def write_compact_keys(ob: bpy.types.Object, names: list[str], shapes: np.ndarray, kt: timing.KeyframeTable) -> None:
    """Relative keys `names` (`ScanTalk_B00`..., `ScanTalk_Offset`: scantalk_addon.motion.compact.key_layout),
    reference key + shapes[i], whose values are keyed with the weights (LINEAR). The weights lie in
    [0, 1], so the keys keep Blender's default 0..1 sliders (an animated value is clamped to them)."""
    ob.scantalk.result_created_basis = _add_keys(ob, shapes, names, absolute=False)
    _key_curves(ob, names, kt)


def write_mesh_cache(ob: bpy.types.Object, modifier_path: str, mc: timing.MeshCacheTiming) -> bpy.types.Modifier:
    """A MESH_CACHE modifier `ScanTalk` reading the PC2, first in the stack."""
    mod = ob.modifiers.new(MODIFIER_NAME, "MESH_CACHE")
    mod.cache_format = "PC2"
    mod.filepath = modifier_path
    mod.time_mode = "FRAME"
    mod.play_mode = "SCENE"
    mod.frame_start = mc.frame_start
    mod.frame_scale = mc.frame_scale
    mod.interpolation = "LINEAR"
    mod.deform_mode = "OVERWRITE"
    index = list(ob.modifiers).index(mod)
    if index != 0:
        ob.modifiers.move(index, 0)
    return mod


def add_sound_strip(scene: bpy.types.Scene, ob: bpy.types.Object, audio_path: str, frame_start: int,
                    length_frames: int) -> bpy.types.Strip:
    """One ScanTalk-owned sound strip for `ob`, on the lowest channel free over the clip."""
    se = scene.sequence_editor or scene.sequence_editor_create()
    end = frame_start + max(1, length_frames)
    used = {st.channel for st in compat.strips(se)
            if compat.strip_frames(st)[1] < end and compat.strip_frames(st)[2] > frame_start}
    channel = next(c for c in range(1, 129) if c not in used)
    strip = compat.strips(se).new_sound(name=f"ScanTalk {ob.name}", filepath=audio_path, channel=channel,
                                  frame_start=int(frame_start))
    strip[OWNED_TAG] = ob.name
    s = ob.scantalk
    s.result_strip = strip.name
    s.result_strip_scene = scene.name
    return strip


def check_still_fits(ob: bpy.types.Object | None, name: str, n_vertices: int) -> bpy.types.Object:
    """The object the run was for, unchanged in vertex count (it may be edited while the worker runs)."""
    if ob is None or ob.name != name or ob.type != "MESH":
        raise MeshError(f"the object '{name}' is gone or was renamed while ScanTalk was running; nothing was changed")
    if len(ob.data.vertices) != n_vertices:
        raise MeshError(
            f"'{name}' now has {len(ob.data.vertices)} vertices but was animated with {n_vertices}: it was edited while "
            "ScanTalk was running; nothing was changed, run it again"
        )
    if ob.mode == "EDIT":
        raise MeshError(f"'{name}' is in Edit Mode: leave Edit Mode and run again; nothing was changed")
    return ob


# ----------------------------------------------------------------------------- the character's own keys (issue 19)

RIG_TRACK = "ScanTalk"
VALUES_TAG = "scantalk_values_before"  # on ScanTalk's rig action: the solved keys' values before it keyed them


def _remove_rig_track(ob: bpy.types.Object) -> bool:
    """Remove ScanTalk's NLA track (only a track of that name whose strips play ScanTalk's actions)."""
    key = ob.data.shape_keys
    ad = key.animation_data if key is not None else None
    if ad is None:
        return False
    removed = False
    for track in list(ad.nla_tracks):
        actions = [st.action for st in track.strips]
        if track.name != RIG_TRACK or not actions or not all(a is not None and a.get(OWNED_TAG) for a in actions):
            continue
        ad.nla_tracks.remove(track)
        for action in actions:
            _restore_values(key, action)
            if action.users == 0:
                bpy.data.actions.remove(action)
        removed = True
    return removed


def _restore_values(key: bpy.types.Key, action: bpy.types.Action) -> None:
    """Give the solved keys back the values they had before ScanTalk keyed them (playing the track wrote its
    values into them), unless the artist's own action or a driver animates them."""
    ad = key.animation_data
    animated = set(compat.data_paths(ad.action, key)) if ad is not None and ad.action is not None else set()
    animated |= {fc.data_path for fc in ad.drivers} if ad is not None else set()
    for name, value in json.loads(action.get(VALUES_TAG, "{}")).items():
        kb = key.key_blocks.get(name)
        if kb is not None and f'key_blocks["{name}"].value' not in animated:
            kb.value = value


def write_rig(ob: bpy.types.Object, names: list[str], kt: timing.KeyframeTable,
              corrective: tuple[list[str], np.ndarray, timing.KeyframeTable] | None = None) -> None:
    """Key the weights of the artist's keys `names` (kt: key i -> names[i]) LINEAR in a new action of
    ScanTalk's on its own NLA track; `corrective` = (names, shapes, kt) adds and keys compact corrective keys."""
    s = ob.scantalk
    if corrective is not None:
        s.result_created_basis = _add_keys(ob, corrective[1], corrective[0], absolute=False)
    key = ob.data.shape_keys
    ad = key.animation_data or key.animation_data_create()
    artist_action, artist_slot = ad.action, compat.action_slot(ad)
    action = bpy.data.actions.new(f"ScanTalk_{ob.name}_rig")
    action[OWNED_TAG] = True
    action[VALUES_TAG] = json.dumps({n: key.key_blocks[n].value for n in names})
    linear = bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items["LINEAR"].value
    ad.action = action  # F-curves are made for the datablock's slot (compat.ensure_fcurve)
    try:
        for group, (curve_names, table) in (("ScanTalk", (names, kt)),
                                            ("ScanTalk Residual", corrective[::2] if corrective else ([], None))):
            for i, name in enumerate(curve_names):
                fc = compat.ensure_fcurve(action, key, f'key_blocks["{name}"].value', group=group)
                set_linear_keys(fc, table.key(i), linear)
        slot = compat.action_slot(ad)
    finally:
        compat.set_action(ad, artist_action, artist_slot)
    track = ad.nla_tracks.new()
    track.name = RIG_TRACK
    strip = track.strips.new("ScanTalk", int(round(action.frame_range[0])), action)
    compat.set_strip_slot(strip, slot)
    s.result_action = action.name
    s.result_action_owned = True
    s.result_key_count = len(names) + (len(corrective[0]) if corrective else 0)

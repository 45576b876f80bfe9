# SPDX-License-Identifier: GPL-3.0-or-later
"""Every Blender API difference between 4.2 LTS and 5.2 LTS that the add-on meets, in one place.

Each helper picks the API by feature (hasattr), not by version number, so a point release that
back-ports a feature still works. The integration suite runs this on bpy 4.2.23, 4.5, 5.0.1 and
5.2.3 (tests/blender scenario `compat`).

| what | 4.2 / 4.3 | 4.4+ / 5.x |
|---|---|---|
| F-curves of an action | `Action.fcurves` (legacy actions) | slotted actions: the channelbag of the slot the datablock uses (`Action.fcurves` is gone in 5.0); `fcurve_ensure_for_datablock(group_name=)` only from 5.0, on 4.4/4.5 the group is made in the channelbag |
| sequencer strips | `SequenceEditor.sequences` / `sequences_all` | `strips` / `strips_all` (renamed in 4.4; the old names are gone in 5.0) |
| strip frames | `frame_start`, `frame_final_start` / `_end` | 5.2: `content_start`, `left_handle` / `right_handle` (old names deprecated) |
| blend-relative file paths | `StringProperty` option refused | `PATH_SUPPORTS_BLEND_RELATIVE` (4.5+; 5.x warns on `//` paths without it) |
| extension user folder | `bpy.utils.extension_path_user` (4.2+) | same; absent when the add-on is loaded outside the extension system |
| EEVEE's engine id | `BLENDER_EEVEE_NEXT` (4.2–4.5) | `BLENDER_EEVEE` (5.0+) |
| movie / image output | `ImageFormatSettings.file_format` alone | 5.0+: `media_type` ('IMAGE' / 'VIDEO') first, then `file_format` |
| setting strip handles | `frame_final_start` / `frame_final_end` | 5.2: `left_handle` / `right_handle` |
| glTF operator options | 4.2 lacks e.g. `export_sampling_interpolation_fallback`, `export_merge_animation`, `import_select_created_objects`, `import_scene_as_collection` | 4.5+ have them; 5.2 adds `import_point_as_pointcloud` |

Not needed: timers (`bpy.app.timers` never fire in background/bpy-module runs on any line; the
operator blocks in `execute()` there and uses `event_timer_add` + `modal()` in the UI).
Lives at the package root because both `operators/` and `ui/` use it.
"""

from __future__ import annotations

from typing import Any, Iterable

import bpy

# ----------------------------------------------------------------------------- properties

#: Options for FILE_PATH properties that may hold `//`-relative paths: `PATH_SUPPORTS_BLEND_RELATIVE`
#: where the running Blender knows it (4.5 and 5.x accept it, 4.2 refuses it: "enum identifier not
#: found"); the RNA flag `Property.is_path_supports_blend_relative` appeared with it.
PATH_OPTIONS: set[str] = (
    {"PATH_SUPPORTS_BLEND_RELATIVE"} if "is_path_supports_blend_relative" in bpy.types.Property.bl_rna.properties
    else set()
)

# ----------------------------------------------------------------------------- extension paths


def extension_user_dir(addon_id: str, subdir: str) -> str | None:
    """`<user>/extensions/.user/<repo>/<id>/<subdir>`, created; None when not installed as an extension."""
    try:
        return bpy.utils.extension_path_user(addon_id, path=subdir, create=True)
    except (ValueError, AttributeError):  # a dev load outside the extension system: engine default
        return None


# ----------------------------------------------------------------------------- sequencer


def strips(se: bpy.types.SequenceEditor) -> Any:
    """The top-level strip collection (with `new_sound` / `remove`): `strips` (4.4+) or `sequences`."""
    return se.strips if hasattr(se, "strips") else se.sequences


def strips_all(se: bpy.types.SequenceEditor) -> Any:
    """Every strip, meta-strip contents included: `strips_all` (4.4+) or `sequences_all`."""
    return se.strips_all if hasattr(se, "strips_all") else se.sequences_all


def scene_strips(scene: bpy.types.Scene) -> list:
    """Every strip of the scene's Sequencer (meta strips' contents included); [] without one."""
    se = scene.sequence_editor
    return list(strips_all(se)) if se is not None else []


def strip_frames(strip: Any) -> tuple[float, int, int]:
    """(content start, left handle, right handle) of a strip in scene frames: where its source
    begins, its first visible frame, and the first frame after it. 5.2 names them `content_start`,
    `left_handle`, `right_handle` and deprecates `frame_start`, `frame_final_start`,
    `frame_final_end` (removed in 6.0); the values are the same."""
    if hasattr(strip, "left_handle"):
        return float(strip.content_start), int(strip.left_handle), int(strip.right_handle)
    return float(strip.frame_start), int(strip.frame_final_start), int(strip.frame_final_end)


# ----------------------------------------------------------------------------- F-curves


def _slotted(action: bpy.types.Action) -> bool:
    return hasattr(action, "fcurve_ensure_for_datablock")


def ensure_fcurve(action: bpy.types.Action, id_data: bpy.types.ID, data_path: str, group: str = "",
                  index: int = 0) -> bpy.types.FCurve:
    """An F-curve for `data_path` (array element `index`) in `action`, which must be assigned to `id_data` already.

    `fcurve_ensure_for_datablock` takes `group_name` from 5.0 on; on 4.4/4.5 the group is made in
    the slot's channelbag and assigned afterwards."""
    if _slotted(action):
        params = bpy.types.Action.bl_rna.functions["fcurve_ensure_for_datablock"].parameters
        if "group_name" in params or not group:
            kw = {"group_name": group} if group else {}
            return action.fcurve_ensure_for_datablock(id_data, data_path, index=index, **kw)
        fc = action.fcurve_ensure_for_datablock(id_data, data_path, index=index)
        bag = _channelbag(action, id_data)
        if bag is not None and (fc.group is None or fc.group.name != group):
            fc.group = bag.groups.get(group) or bag.groups.new(group)
        return fc
    fc = action.fcurves.find(data_path, index=index)
    if fc is None:
        fc = action.fcurves.new(data_path, index=index, action_group=group) if group else \
            action.fcurves.new(data_path, index=index)
    return fc


def _channelbag(action: bpy.types.Action, id_data: bpy.types.ID) -> Any | None:
    from bpy_extras import anim_utils

    ad = id_data.animation_data
    slot = getattr(ad, "action_slot", None) if ad is not None else None
    if slot is None:
        return None
    return anim_utils.action_get_channelbag_for_slot(action, slot)


def fcurves(action: bpy.types.Action, id_data: bpy.types.ID) -> Any | None:
    """The F-curve collection (with `.remove`) that animates `id_data` in `action`, or None."""
    if _slotted(action):
        bag = _channelbag(action, id_data)
        return bag.fcurves if bag is not None else None
    return action.fcurves


def remove_fcurves(action: bpy.types.Action, id_data: bpy.types.ID, data_path_prefix: str) -> int:
    """Remove the F-curves whose data path starts with the prefix; returns how many."""
    coll = fcurves(action, id_data)
    if coll is None:
        return 0
    doomed = [fc for fc in coll if fc.data_path.startswith(data_path_prefix)]
    for fc in doomed:
        coll.remove(fc)
    return len(doomed)


def fcurve_count(action: bpy.types.Action, id_data: bpy.types.ID | None = None) -> int:
    """F-curves of `action` for `id_data`'s slot (all of the action's when id_data is None)."""
    if id_data is not None:
        coll = fcurves(action, id_data)
        return len(coll) if coll is not None else 0
    if len(getattr(action, "layers", ())) > 0:
        return sum(len(bag.fcurves) for layer in action.layers for strip in layer.strips
                   for bag in getattr(strip, "channelbags", ()))
    return len(action.fcurves) if hasattr(action, "fcurves") else 0


def data_paths(action: bpy.types.Action, id_data: bpy.types.ID) -> Iterable[str]:
    coll = fcurves(action, id_data)
    return [fc.data_path for fc in coll] if coll is not None else []


def set_strip_handles(strip: Any, left: int, right: int) -> None:
    """Put a strip's first visible frame at `left` and the first frame after it at `right`."""
    if hasattr(strip, "left_handle"):
        strip.left_handle, strip.right_handle = int(left), int(right)
    else:
        strip.frame_final_start, strip.frame_final_end = int(left), int(right)


# ----------------------------------------------------------------------------- rendering


def render_engine(name: str) -> str:
    """The RenderSettings.engine id of 'WORKBENCH' or 'EEVEE' (EEVEE Next is `BLENDER_EEVEE_NEXT` on
    4.2-4.5 and `BLENDER_EEVEE` from 5.0, where the legacy EEVEE is gone)."""
    if name == "WORKBENCH":
        return "BLENDER_WORKBENCH"
    if name != "EEVEE":
        raise ValueError(f"unknown preview engine {name!r}: use 'WORKBENCH' or 'EEVEE'")
    items = bpy.types.RenderSettings.bl_rna.properties["engine"].enum_items
    return "BLENDER_EEVEE_NEXT" if "BLENDER_EEVEE_NEXT" in items else "BLENDER_EEVEE"


def set_output_format(image_settings: Any, file_format: str) -> None:
    """An image ('PNG', ...) or movie ('FFMPEG') output; 5.0+ first switch `media_type`, without which
    the format is refused or reset."""
    if "media_type" in image_settings.bl_rna.properties:
        image_settings.media_type = "VIDEO" if file_format == "FFMPEG" else "IMAGE"
    image_settings.file_format = file_format


def output_format_paths(image_settings: Any) -> tuple[str, ...]:
    """The image-settings properties to save and restore around a render, in the order to restore them."""
    names = ("media_type", "file_format", "color_mode", "color_depth", "compression")
    return tuple(n for n in names if n in image_settings.bl_rna.properties)


def operator_options(op: Any, wanted: dict[str, Any]) -> tuple[dict[str, Any], list[str]]:
    """The keyword arguments of `wanted` that operator `op` (e.g. bpy.ops.export_scene.gltf) takes on this
    Blender, and the names it lacks (options differ between the glTF add-on's versions)."""
    props = op.get_rna_type().properties
    have = {k: v for k, v in wanted.items() if k in props}
    return have, sorted(set(wanted) - set(have))


# --- NLA strips and action slots (issue 19: the rig solve's own track) ---


def action_slot(anim_data: Any) -> Any | None:
    """The slot the datablock's action plays (4.4+), None before slots existed or when none is assigned."""
    return getattr(anim_data, "action_slot", None)


def set_action(anim_data: Any, action: Any, slot: Any | None = None) -> None:
    """Assign `action` (may be None) and, on 4.4+, the slot it played before (a re-assignment keeps the
    artist's own slot: Blender would otherwise pick one by name)."""
    anim_data.action = action
    if slot is not None and action is not None and hasattr(anim_data, "action_slot"):
        anim_data.action_slot = slot


def set_strip_slot(strip: Any, slot: Any | None) -> None:
    """An NLA strip of a slotted action plays one slot (4.4+); older lines have no slots."""
    if slot is not None and hasattr(strip, "action_slot"):
        strip.action_slot = slot

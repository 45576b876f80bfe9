# SPDX-License-Identifier: GPL-3.0-or-later
"""F-curve access across Blender's animation APIs.

* 4.4+ (and 5.0, where `Action.fcurves` is gone): slotted/layered actions; F-curves live in the
  channelbag of the slot the datablock uses (`fcurve_ensure_for_datablock`).
* 4.2 / 4.3: legacy actions with `Action.fcurves`.
"""

from __future__ import annotations

from typing import Any, Iterable

import bpy


def ensure_fcurve(action: bpy.types.Action, id_data: bpy.types.ID, data_path: str, group: str = "") -> bpy.types.FCurve:
    """An F-curve for `data_path` in `action`, which must be assigned to `id_data` already."""
    if hasattr(action, "fcurve_ensure_for_datablock"):
        return action.fcurve_ensure_for_datablock(id_data, data_path, index=0, group_name=group)
    fc = action.fcurves.find(data_path, index=0)
    if fc is None:
        fc = action.fcurves.new(data_path, index=0, action_group=group) if group else action.fcurves.new(data_path, index=0)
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
    if hasattr(action, "fcurve_ensure_for_datablock"):  # 4.4+: slotted actions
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
    """F-curves of `action` for `id_data`'s slot (all of the action's when id_data is None, legacy)."""
    if id_data is not None:
        coll = fcurves(action, id_data)
        return len(coll) if coll is not None else 0
    if hasattr(action, "layers") and len(getattr(action, "layers", ())) > 0:
        total = 0
        for layer in action.layers:
            for strip in layer.strips:
                for bag in getattr(strip, "channelbags", ()):
                    total += len(bag.fcurves)
        return total
    return len(action.fcurves) if hasattr(action, "fcurves") else 0


def data_paths(action: bpy.types.Action, id_data: bpy.types.ID) -> Iterable[str]:
    coll = fcurves(action, id_data)
    return [fc.data_path for fc in coll] if coll is not None else []

# SPDX-License-Identifier: GPL-3.0-or-later
"""The object's ARKit keys: whether it has any, and writing the keys the worker made, all or nothing (issue 25).

Main thread only, no maths: the keys come from the worker (scantalk_addon/worker/madekeys.py) as offsets
from the rest shape; here they become relative shape keys on the object. What changes, and nothing else:
* a Basis, when the object had no shape keys;
* one new relative key per made name (value 0, relative to the reference key);
* with `replace`, a key of a made name that was already there gets the made shape (its name, place in the
  list, slider range, vertex group, and whatever keys or drives its value stay; it becomes relative to the
  reference key, since the made offsets are from the rest shape).
A failure part-way puts everything back (no new key, replaced keys as they were, no Basis of ours), so the
object is never left half-keyed. The made keys are the character's own from then on: Clear leaves them.
"""

from __future__ import annotations

import bpy
import numpy as np

from ..scantalk_addon.autorig.template import TEMPLATE_PATH
from ..scantalk_addon.errors import RigError
from ..scantalk_addon.solve.names import ARKIT_NAMES, arkit_name
from ..scantalk_addon.worker.madekeys import MadeKeys

RESULT_PREFIX = "ScanTalk_"  # ScanTalk's own result keys (results.KEY_PREFIX) are never ARKit keys


def own_key_names(ob: bpy.types.Object) -> list[str]:
    """The object's relative shape keys but the reference key and ScanTalk's result keys."""
    key = ob.data.shape_keys if ob is not None and ob.type == "MESH" else None
    if key is None:
        return []
    return [kb.name for kb in key.key_blocks if kb != key.reference_key and not kb.name.startswith(RESULT_PREFIX)]


def arkit_keys(ob: bpy.types.Object) -> list[str]:
    """The object's keys whose names feed an ARKit channel (eyeBlinkLeft, EyeBlink_L, ...)."""
    return [n for n in own_key_names(ob) if arkit_name(n) is not None]


def has_arkit_keys(ob: bpy.types.Object) -> bool:
    return bool(arkit_keys(ob))


def makeable_names() -> tuple[str, ...]:
    """The ARKit names the auto-rig makes (its template's keys; read without loading the template's shapes)."""
    try:
        with np.load(TEMPLATE_PATH, allow_pickle=False) as z:
            names = {str(n) for n in z["names"]}
    except (OSError, KeyError, ValueError):
        return ARKIT_NAMES  # a broken install: the worker says so when it runs
    return tuple(n for n in ARKIT_NAMES if n in names)


def conflicts(ob: bpy.types.Object, names) -> list[str]:
    """The names among `names` the object already has a shape key of."""
    key = ob.data.shape_keys
    if key is None:
        return []
    return [n for n in names if n in key.key_blocks]


def refuse_conflicts(ob: bpy.types.Object, names, replace: bool) -> None:
    """RigError when keys of these names are already there and `replace` is off."""
    taken = conflicts(ob, names)
    if taken and not replace:
        shown = ", ".join(taken[:6]) + (f" and {len(taken) - 6} more" if len(taken) > 6 else "")
        raise RigError(f"'{ob.name}' already has shape keys named {shown}: run Make ARKit Keys with Replace to "
                       "give them the made shapes, or rename them; nothing was changed")


def write_made_keys(ob: bpy.types.Object, keys: MadeKeys, replace: bool = False) -> tuple[list[str], list[str]]:
    """Add (or, with `replace`, overwrite) the made keys on `ob`, all or nothing; returns (added, replaced)."""
    if ob.data.shape_keys is not None and not ob.data.shape_keys.use_relative:
        raise RigError(f"'{ob.name}' uses absolute shape keys (Relative is off), which cannot hold ARKit keys: "
                       "turn Relative on; nothing was changed")
    refuse_conflicts(ob, keys.names, replace)
    n = len(ob.data.vertices)
    if keys.deltas.shape != (len(keys.names), n, 3):
        raise RigError(f"the made keys are for {keys.deltas.shape[1]} vertices, '{ob.name}' has {n}: it was edited "
                       "while ScanTalk was working; nothing was changed, run it again")
    active = ob.active_shape_key_index
    created_basis = ob.data.shape_keys is None
    added: list[str] = []
    replaced: dict[str, tuple[np.ndarray, str]] = {}  # name -> (its co before, its relative key before)
    try:
        if created_basis:
            ob.shape_key_add(name="Basis", from_mix=False)
        key = ob.data.shape_keys
        rest = np.empty(n * 3, dtype=np.float32)
        key.reference_key.data.foreach_get("co", rest)
        for name, delta in zip(keys.names, keys.deltas):
            kb = key.key_blocks.get(name)
            if kb is not None:
                before = np.empty(n * 3, dtype=np.float32)
                kb.data.foreach_get("co", before)
                replaced[name] = (before, kb.relative_key.name)
            else:
                kb = ob.shape_key_add(name=name, from_mix=False)
                added.append(kb.name)
                kb.value = 0.0
            kb.data.foreach_set("co", rest + np.ascontiguousarray(delta, dtype=np.float32).ravel())
            kb.relative_key = key.reference_key
    except BaseException:
        _undo(ob, added, replaced, created_basis)
        raise
    ob.active_shape_key_index = 0 if created_basis else active
    return added, list(replaced)


def _undo(ob: bpy.types.Object, added: list[str], replaced: dict[str, tuple[np.ndarray, str]],
          created_basis: bool) -> None:
    """Put the object's keys back as they were before write_made_keys."""
    key = ob.data.shape_keys
    if key is None:
        return
    for name in added:
        kb = key.key_blocks.get(name)
        if kb is not None:
            ob.shape_key_remove(kb)
    for name, (co, relative) in replaced.items():
        kb = key.key_blocks.get(name)
        if kb is not None:
            kb.data.foreach_set("co", co)
            if relative in key.key_blocks:
                kb.relative_key = key.key_blocks[relative]
    if created_basis and ob.data.shape_keys is not None and len(ob.data.shape_keys.key_blocks) <= 1:
        ob.shape_key_clear()


def remove_made_keys(ob: bpy.types.Object, added: list[str], created_basis: bool) -> None:
    """Take back keys write_made_keys added (a later step of the same click failed)."""
    _undo(ob, added, {}, created_basis)


def summary_line(info: dict) -> str:
    """E.g. '51 ARKit keys made (tongueOut not made), 12.3 s'."""
    not_made = list((info.get("not_made") or {}).keys())
    extra = f" ({', '.join(not_made)} not made)" if not_made else ""
    seconds = info.get("seconds")
    return f"{info.get('keys', 0)} ARKit keys made{extra}" + (f", {seconds:.1f} s" if seconds else "")

# SPDX-License-Identifier: GPL-3.0-or-later
"""Gather and check everything an Animate from Audio run needs, before anything is changed.

`gather()` reads Blender data on the main thread and returns a plain `Request` (numpy arrays,
absolute paths); every refusal is a ScanTalkError whose message names the problem and the fix.
`disabled_reason()` is the cheap subset used by `poll()` and the panel.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from typing import Any, Mapping

import bpy
import numpy as np

from ..scantalk_addon.align import placement
from ..scantalk_addon.motion.compact import DEFAULT_MAX_K
from ..scantalk_addon.errors import AlignmentError, CheckpointError, MeshError, RegionError, RigError, ScanTalkError
from ..scantalk_addon.motion.controls import MotionControls
from .. import compat
from ..scantalk_addon.worker import enginepy
from ..scantalk_addon.paths import find_checkpoint
from ..scantalk_addon.mesh.region import check_strength, region_weights
from ..settings import ADDON_ID, MOTION_PROPERTIES, OUTPUT_DEFAULT, OUTPUT_LABELS, keep_loaded_seconds, preferences
from . import arkitkeys, audio_source

#: Operator properties that form the public scripting contract.
PUBLIC_PROPERTIES = ("audio_path", "checkpoint_path", "style", "output", "align", "align_empty", "vertex_group",
                     "strength", "proxy_vertices", "smoothing", "offset", "blend_frames", "frame_start", "add_sound_strip",
                     "sound_strip")

_busy: dict[str, str] = {}  # "object": name of the object being animated (one job at a time)


def set_busy(object_name: str | None) -> None:
    if object_name is None:
        _busy.clear()
    else:
        _busy["object"] = object_name


def busy_object() -> str | None:
    return _busy.get("object")


@dataclass
class Request:
    object_name: str
    audio_path: str
    checkpoint_path: str
    style: str  # engine spelling: vocaset | multiface | biwi
    align: str | dict  # the worker's: auto | none | blender, or {"matrix": 4x4 rows} for an Empty
    align_mode: str  # the setting it came from: AUTO | NONE | BLENDER | EMPTY
    region: np.ndarray | None  # (V,) float32 vertex-group weights, None: the whole mesh
    strength: float
    proxy_vertices: int  # above this many animated vertices the network runs on a proxy; 0 = off
    output: str  # RIG (the default) | COMPACT_KEYS | SHAPE_KEYS | MESH_CACHE
    frame_start: int
    add_sound_strip: bool
    threads: int
    cache_dir: str | None
    vertices: np.ndarray  # (V, 3) float32, object local space (the Basis when there are shape keys)
    triangles: np.ndarray  # (F, 3) int64 from mesh.loop_triangles
    scene_name: str
    engine: enginepy.EnginePython | None = None  # the worker's interpreter (None: Blender's own)
    audio_samples: np.ndarray | None = None  # (N, C) float32 decoded by aud at audio_rate; None: the worker reads audio_path
    audio_rate: int = 0
    sound_strip: str = ""  # the sound strip the audio comes from (no strip is added then)
    keep_loaded_s: float = 0.0  # the warm worker waits this long for the next job; 0: a fresh worker per run
    motion: MotionControls = MotionControls()  # strength, smoothing, offset, blend_frames (checked)
    compact_max_k: int = DEFAULT_MAX_K  # cap on the basis keys of COMPACT_KEYS (the add-on preference)
    vertex_group: str = ""  # the vertex group animated ("" = the whole mesh)
    rig: RigKeys | None = None  # Output: Character's Shape Keys (issue 19)
    make_keys: bool = False  # issue 25: the object has no ARKit keys: the worker makes them first (rig: pending)


@dataclass
class RigKeys:
    """The object's own relative shape keys the motion is solved onto (Output: Character's Shape Keys)."""

    names: list[str]
    deltas: np.ndarray  # (K, V, 3) float32: each key's offset from its relative key (vertex group applied)
    mapping: dict | None  # {key: ARKit name or None} from the object's Key Mapping
    keep_residual: bool
    warnings: list[str]
    settings: dict | None = None  # solver.SolveSettings fields: smooth_acceleration, symmetry


# ----------------------------------------------------------------------------- the character's keys (issue 19)


def rig_keys(ob: bpy.types.Object, wanted: str = "", mapping_text: str = "", keep_residual: bool = False,
             settings: dict | None = None) -> RigKeys:
    """The relative shape keys to solve onto: `wanted` (comma-separated names), else every key but the reference
    and ScanTalk's own; muted and driven keys are left out (a driver would override the keyed weight)."""
    key = ob.data.shape_keys
    if key is None or len(key.key_blocks) < 2:
        raise RigError(f"'{ob.name}' has no shape keys to solve onto: add the character's expression keys "
                       "(or pick another output)")
    if not key.use_relative:
        raise RigError(f"'{ob.name}' uses absolute shape keys (Relative is off); the solve needs relative keys: "
                       "turn Relative on")
    driven = {fc.data_path for fc in key.animation_data.drivers} if key.animation_data is not None else set()
    names = [n.strip() for n in wanted.split(",") if n.strip()] if wanted else None
    blocks = {kb.name: kb for kb in key.key_blocks}
    if names is not None:
        unknown = [n for n in names if n not in blocks or blocks[n] == key.reference_key]
        if unknown:
            raise RigError(f"'{ob.name}' has no relative shape key {', '.join(repr(n) for n in unknown)} "
                           "(Solve Keys); fix the names")
    warnings = []
    chosen = []
    for kb in key.key_blocks:
        if kb == key.reference_key or kb.name.startswith("ScanTalk_") or (names is not None and kb.name not in names):
            continue
        if kb.mute or f'key_blocks["{kb.name}"].value' in driven:
            warnings.append(f"shape key '{kb.name}' is {'muted' if kb.mute else 'driven'}; it was not solved onto")
            continue
        chosen.append(kb)
    if not chosen:
        raise RigError(f"'{ob.name}' has no relative shape keys left to solve onto (all are the Basis, ScanTalk's, "
                       "muted or driven)")
    n = len(ob.data.vertices)
    deltas = np.empty((len(chosen), n, 3), dtype=np.float32)
    co = np.empty(n * 3, dtype=np.float32)
    base = np.empty(n * 3, dtype=np.float32)
    for i, kb in enumerate(chosen):
        kb.data.foreach_get("co", co)
        kb.relative_key.data.foreach_get("co", base)
        deltas[i] = (co - base).reshape(n, 3)
        if kb.vertex_group and kb.vertex_group in ob.vertex_groups:
            deltas[i] *= vertex_group_weights(ob, kb.vertex_group)[:, None]
    mapping = None
    if mapping_text.strip():
        try:
            mapping = json.loads(mapping_text)
        except ValueError as exc:
            raise RigError(f"the Key Mapping of '{ob.name}' is not JSON ({exc}); write it as "
                           '{"key name": "jawOpen", "other": null}') from None
        if not isinstance(mapping, dict):
            raise RigError(f"the Key Mapping of '{ob.name}' must be a JSON object of key name -> ARKit name or null")
        mapping = {k: v for k, v in mapping.items() if k in {kb.name for kb in chosen}}
    return RigKeys([kb.name for kb in chosen], deltas, mapping, keep_residual, warnings, settings)


def rig_settings(s) -> dict:
    """The object's solve strengths as solver.SolveSettings fields."""
    return {"smooth_acceleration": float(s.rig_smoothing), "symmetry": float(s.rig_symmetry)}


# ----------------------------------------------------------------------------- reasons


def object_reason(context: bpy.types.Context) -> str | None:
    """Why the active object cannot be animated, or None."""
    ob = context.active_object
    if ob is None:
        return "No active object: click the face mesh to make it active"
    if ob.type != "MESH":
        return f"The active object '{ob.name}' is a {ob.type.lower()}, not a mesh: ScanTalk animates mesh objects"
    if ob.mode == "EDIT":
        return "Leave Edit Mode first: ScanTalk reads the mesh as it is in Object Mode"
    if ob.library is not None or ob.data.library is not None:
        return f"'{ob.name}' is linked from a library: make it local to animate it"
    if busy_object() is not None:
        return f"ScanTalk is already animating '{busy_object()}': wait for it or press Cancel"
    return None


def empty_reason(name: str) -> str | None:
    """Why `name` cannot mark the network's space (Alignment: Empty), or None."""
    if not name:
        return "Alignment 'Empty' needs an Empty: pick one in Align Empty (Show Alignment makes one where Auto puts the head)"
    em = bpy.data.objects.get(name)
    if em is None:
        return f"No object named '{name}' for Align Empty: pick an existing Empty"
    if em.type != "EMPTY":
        return f"'{name}' is a {em.type.lower()}, not an Empty: Align Empty needs an Empty object"
    return None


def vertex_group_reason(ob: bpy.types.Object, name: str) -> str | None:
    """Why `name` is not a vertex group of `ob`, or None (an empty name means the whole mesh)."""
    if name and ob.vertex_groups.get(name) is None:
        return f"'{ob.name}' has no vertex group '{name}': pick one of its groups, or leave Vertex Group empty"
    return None


def configured_checkpoint(explicit: str = "", context: bpy.types.Context | None = None) -> str:
    """The checkpoint path to use (explicit, then preference, then $SCANTALK_CHECKPOINT and
    installed weights); raises CheckpointError / WeightsNotFoundError with where to get it."""
    if explicit:
        return str(find_checkpoint(bpy.path.abspath(explicit)))
    prefs = preferences(context)
    if prefs is not None and prefs.checkpoint_path:
        return str(find_checkpoint(bpy.path.abspath(prefs.checkpoint_path)))
    return str(find_checkpoint(None))


def poll_result(cls: Any, reason: str | None) -> bool:
    """poll()'s answer: False, with `reason` as the greyed-out button's explanation, or True when there is none."""
    if reason:
        cls.poll_message_set(reason)
        return False
    return True


def disabled_reason(context: bpy.types.Context, settings_too: bool = True) -> str | None:
    """Why the Animate from Audio button is disabled, or None.

    With `settings_too`, also the object's audio and the checkpoint configuration (the panel's
    button, which runs on those); a script passing `audio_path=` / `checkpoint_path=` is checked
    in execute() instead, with the same messages.
    """
    reason = object_reason(context)
    if reason or not settings_too:
        return reason
    s = context.active_object.scantalk
    reason = audio_source.settings_reason(context.scene, s)
    if reason:
        return reason
    reason = (empty_reason(s.align_empty) if s.align == "EMPTY" else None) or \
        vertex_group_reason(context.active_object, s.vertex_group)
    if reason:
        return reason
    try:
        configured_checkpoint("", context)
    except ScanTalkError:
        return "No checkpoint configured: set it in the add-on preferences (Edit > Preferences > Add-ons > ScanTalk)"
    problem = enginepy.quick_problem(_engine_preference(context))
    if problem:
        return problem[0].upper() + problem[1:]
    return None


# ----------------------------------------------------------------------------- gather


def _cache_dir() -> str | None:
    return compat.extension_user_dir(ADDON_ID, "cache")  # None outside the extension system: engine default


def _engine_preference(context: bpy.types.Context | None) -> str:
    prefs = preferences(context)
    return bpy.path.abspath(prefs.engine_python) if prefs is not None and prefs.engine_python else ""


def configured_engine(context: bpy.types.Context | None = None) -> enginepy.EnginePython:
    """The worker's interpreter (the Engine Python preference, $SCANTALK_ENGINE_PYTHON, else Blender's
    own), checked by running it once; raises EnginePythonError naming the problem and the fix."""
    return enginepy.resolve(_engine_preference(context))


def _threads(context: bpy.types.Context) -> int:
    prefs = preferences(context)
    n = int(prefs.threads) if prefs is not None else 0
    if n > 0:
        return n
    cores = os.cpu_count() or 1
    return cores if bpy.app.background else max(1, cores - 1)


def mesh_arrays(ob: bpy.types.Object) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) float32 rest positions (the reference shape key when there is one) and (F, 3) triangles."""
    me = ob.data
    n = len(me.vertices)
    co = np.empty(n * 3, dtype=np.float32)
    key = me.shape_keys
    if key is not None and key.reference_key is not None:
        key.reference_key.data.foreach_get("co", co)
    else:
        me.vertices.foreach_get("co", co)
    me.calc_loop_triangles()
    tris = np.empty(len(me.loop_triangles) * 3, dtype=np.int32)
    me.loop_triangles.foreach_get("vertices", tris)
    return co.reshape(n, 3), tris.reshape(-1, 3).astype(np.int64)


def vertex_group_weights(ob: bpy.types.Object, name: str) -> np.ndarray:
    """(V,) float32 weights of the vertex group `name` (0 for vertices outside it).

    Blender has no bulk (foreach_get) access to vertex-group weights, so this is the one loop over
    vertices in the add-on: 0.055 s for 32k vertices (bpy 5.0.1), run once per click.
    """
    group = ob.vertex_groups[name].index
    weights = np.zeros(len(ob.data.vertices), dtype=np.float32)
    for v in ob.data.vertices:
        for g in v.groups:
            if g.group == group:
                weights[v.index] = g.weight
    return weights


def region_of(ob: bpy.types.Object, name: str) -> np.ndarray | None:
    """The vertex group as checked region weights, None for the whole mesh; RegionError naming the group."""
    if not name:
        return None
    reason = vertex_group_reason(ob, name)
    if reason:
        raise RegionError(reason)
    weights = vertex_group_weights(ob, name)
    try:
        region_weights(weights, len(weights))
    except RegionError as exc:
        raise RegionError(f"vertex group '{name}' of '{ob.name}': {exc}") from None
    return weights


def job_alignment(context: bpy.types.Context, ob: bpy.types.Object, mode: str, empty_name: str) -> str | dict:
    """The worker's "align" for an Alignment setting: a mode name, or the Empty's matrix for 'EMPTY'."""
    if mode != "EMPTY":
        if mode not in ("AUTO", "NONE", "BLENDER"):
            raise AlignmentError(f"unknown alignment {mode!r}: use 'AUTO', 'NONE', 'BLENDER' or 'EMPTY'")
        return mode.lower()
    reason = empty_reason(empty_name)
    if reason:
        raise AlignmentError(reason)
    context.view_layer.update()  # world matrices of objects moved by a script are stale until then
    em = bpy.data.objects[empty_name]
    sim = placement.from_empty(np.array(em.matrix_world), np.array(ob.matrix_world), em.name, ob.name)
    return {"matrix": sim.matrix.tolist()}


def gather(context: bpy.types.Context, given: Mapping[str, Any]) -> Request:
    """Build a Request from the operator properties that were set (`given`) and the object's
    settings for the rest; raises ScanTalkError for any bad input, changing nothing."""
    reason = object_reason(context)
    if reason:
        raise MeshError(reason)
    ob = context.active_object
    scene = context.scene
    s = ob.scantalk
    me = ob.data
    if len(me.polygons) == 0:
        raise MeshError(f"the mesh '{ob.name}' has no faces: ScanTalk needs a surface, not loose vertices or edges")
    audio = audio_source.resolve(context, given, s)  # decodes non-WAV files and sound strips (aud)
    checkpoint = configured_checkpoint(given.get("checkpoint_path", ""), context)
    engine = configured_engine(context)

    output = given.get("output") or s.output
    prefs = preferences(context)
    if output == "DEFAULT":
        output = prefs.default_output if prefs is not None else OUTPUT_DEFAULT
    if output not in OUTPUT_LABELS:
        raise ScanTalkError(f"unknown output {output!r}: use {', '.join(repr(o) for o in OUTPUT_LABELS)}")
    key = me.shape_keys
    if output in ("COMPACT_KEYS", "SHAPE_KEYS") and key is not None and not key.use_relative:
        raise MeshError(
            f"'{ob.name}' uses absolute shape keys (Relative is off), which cannot hold ScanTalk's relative keys: "
            "turn Relative on, or use Output: Mesh Cache"
        )
    if "frame_start" in given:
        frame_start = int(given["frame_start"])
    else:
        frame_start = int(scene.frame_start if s.use_scene_start else s.frame_start)
    if audio.strip:
        frame_start = int(audio.frame_start)  # the strip's first visible frame
    style = str(given.get("style") or s.style)
    align_mode = str(given.get("align") or s.align).upper()
    align = job_alignment(context, ob, align_mode, str(given.get("align_empty") or s.align_empty))
    group = str(given["vertex_group"] if "vertex_group" in given else s.vertex_group)
    region = region_of(ob, group)
    strength = check_strength(given["strength"] if "strength" in given else s.strength)
    motion = MotionControls(strength, **{name: given[name] if name in given else getattr(s, name)
                                         for name in MOTION_PROPERTIES})  # MotionError naming a bad value
    vertices, triangles = mesh_arrays(ob)
    if len(triangles) == 0:
        raise MeshError(f"the mesh '{ob.name}' has no faces with area to triangulate")
    make_keys = output == "RIG" and needs_keys(ob)
    if make_keys and key is not None and not key.use_relative:
        raise RigError(f"'{ob.name}' uses absolute shape keys (Relative is off), which cannot hold ARKit keys: "
                       "turn Relative on")
    if make_keys:  # issue 25: no ARKit keys (and none chosen or mapped): made in the worker before the network
        rig = RigKeys([], np.zeros((0, len(vertices), 3), dtype=np.float32), None, s.keep_residual, [],
                      rig_settings(s))
    else:
        rig = rig_keys(ob, s.rig_keys, s.rig_mapping, s.keep_residual, rig_settings(s)) if output == "RIG" else None
    return Request(
        object_name=ob.name,
        audio_path=audio.path,
        checkpoint_path=checkpoint,
        style=style.lower(),
        align=align,
        align_mode=align_mode,
        region=region,
        strength=strength,
        proxy_vertices=max(0, int(given["proxy_vertices"] if "proxy_vertices" in given else s.proxy_vertices)),
        output=output,
        frame_start=frame_start,
        add_sound_strip=bool(given.get("add_sound_strip", s.add_sound_strip)) and not audio.strip,
        threads=_threads(context),
        cache_dir=_cache_dir(),
        vertices=vertices,
        triangles=triangles,
        scene_name=scene.name,
        engine=engine,
        audio_samples=audio.samples,
        audio_rate=audio.rate,
        sound_strip=audio.strip,
        keep_loaded_s=keep_loaded_seconds(preferences(context)),
        motion=motion,
        compact_max_k=int(prefs.compact_max_k) if prefs is not None else DEFAULT_MAX_K,
        vertex_group=group,
        rig=rig,
        make_keys=make_keys,
    )


def needs_keys(ob: bpy.types.Object) -> bool:
    """Output Character's Shape Keys on this object makes its ARKit keys first (issue 25): it has none by name,
    and no Solve Keys or Key Mapping says which of its keys to use."""
    s = ob.scantalk
    return not s.rig_keys.strip() and not s.rig_mapping.strip() and not arkitkeys.has_arkit_keys(ob)


__all__ = ["CheckpointError", "PUBLIC_PROPERTIES", "Request", "RigKeys", "disabled_reason", "empty_reason", "gather",
           "mesh_arrays", "object_reason", "region_of", "rig_keys", "vertex_group_reason"]

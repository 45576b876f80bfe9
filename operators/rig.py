# SPDX-License-Identifier: GPL-3.0-or-later
"""Output Character's Shape Keys and `scantalk.solve_to_shape_keys`: the motion solved onto the object's own keys.

The solve itself runs in the worker (Blender has no scipy; scantalk_addon/worker/rig.py); here the keys are
staged for it and its result written back (results.write_rig: ScanTalk's own action on its own NLA track).
"""

from __future__ import annotations

import json
import os
import time

import bpy
import numpy as np
from bpy.props import FloatProperty, IntProperty, StringProperty

from ..scantalk_addon.errors import RigError, ScanTalkError
from ..scantalk_addon.motion import timing
from ..scantalk_addon.motion.compact import key_layout
from ..scantalk_addon.solve.rigresult import read_rig_result
from ..scantalk_addon.worker import jobs
from . import request, results


def job_options(keys: request.RigKeys, compact_max_k: int) -> dict:
    """The worker job's rig options (worker/rig.py); the staged arrays come from stage_keys()."""
    return {"output_format": "rig", "rig_names": keys.names, "rig_mapping": keys.mapping,
            "keep_residual": keys.keep_residual, "compact_max_k": compact_max_k, "rig_settings": keys.settings}


def stage_keys(job: jobs.WorkerJob, keys: request.RigKeys) -> None:
    path = job.dir / "rig_deltas.npy"
    np.save(path, np.ascontiguousarray(keys.deltas, dtype=np.float32))
    job.job["rig_deltas"] = str(path)


def apply_result(ob: bpy.types.Object, done: jobs.Done, keys: request.RigKeys, frame_start: int,
                 scene_fps: float, model_fps: float | None = None) -> list[str]:
    """Write the worker's solve onto `ob` (replacing ScanTalk's previous result); returns warnings.
    `model_fps`: the motion's frame rate (default: the worker's, done.fps)."""
    fps = model_fps or done.fps
    try:
        result = read_rig_result(done.output)
    except (OSError, KeyError, ValueError) as exc:
        raise RigError(f"cannot read the worker's solve {done.output}: {exc}") from exc
    if result.names != keys.names or result.weights.shape != (done.frames, len(keys.names)):
        raise RigError("the worker's solve does not match the keys it was given; nothing was changed")
    missing = [n for n in keys.names if n not in ob.data.shape_keys.key_blocks]
    if missing:
        raise RigError(f"the shape keys {', '.join(missing)} of '{ob.name}' went away while ScanTalk was solving; "
                       "nothing was changed, run it again")
    kt = timing.weight_keyframes(result.weights, frame_start, scene_fps, fps)
    corrective = None
    if result.corrective_basis is not None:
        names, shapes, weights = key_layout(result.corrective_basis, result.corrective_weights,
                                            result.corrective_offset)
        corrective = (names, shapes, timing.weight_keyframes(weights, frame_start, scene_fps, fps))
    results.replace_result(ob, results.write_rig, keys.names, kt, corrective)
    ob.scantalk.result_rig = json.dumps(result.summary())
    warnings = list(keys.warnings)
    if result.no_effect:
        warnings.append(f"{len(result.no_effect)} shape keys do not move the animated part and stay at rest: "
                        f"{', '.join(result.no_effect)}")
    return warnings


def summary_line(ob: bpy.types.Object) -> str:
    """E.g. '52 keys, 51 ARKit names, residual max 1.234 mm'."""
    info = json.loads(ob.scantalk.result_rig or "{}")
    if not info:
        return ""
    mm = info.get("residual_max_mm")
    residual = (f"residual max {mm:.3f} mm" if mm is not None and np.isfinite(mm)
                else f"residual max {info.get('residual_max', 0.0):.4g} units")
    extra = f", {info['corrective_keys']} corrective keys" if info.get("corrective_keys") else ""
    return f"{info.get('keys', 0)} keys, {info.get('arkit', 0)} ARKit names, {residual}{extra}"


def no_effect(ob: bpy.types.Object) -> list[str]:
    """Keys the last solve found without effect on the animated part (for the panel)."""
    return list(json.loads(ob.scantalk.result_rig or "{}").get("no_effect", []))


class SCANTALK_OT_solve_to_shape_keys(bpy.types.Operator):
    """Solve a motion on this mesh's vertices (a PC2 or .npy of positions) onto the object's own shape keys"""

    bl_idname = "scantalk.solve_to_shape_keys"
    bl_label = "Solve to Shape Keys"
    bl_options = {"REGISTER", "UNDO"}

    motion_path: StringProperty(name="Motion", description="A .pc2 or .npy (frames, vertices, 3) of positions on "
                                "this mesh's vertices, in its local coordinates", subtype="FILE_PATH")
    fps: FloatProperty(name="FPS", description="The motion's frame rate (0: the scene's)", default=0.0,
                                 min=0.0)
    frame_start: IntProperty(name="Frame Start", description="Scene frame of the motion's first frame "
                                       "(not set: the scene start)", default=1)

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        reason = request.object_reason(context)
        if reason is None and request.busy_object() is not None:
            reason = "A ScanTalk job is running"
        return request.poll_result(cls, reason)

    def execute(self, context: bpy.types.Context) -> set[str]:
        t0 = time.perf_counter()
        ob = context.active_object
        scene = context.scene
        s = ob.scantalk
        try:
            path = bpy.path.abspath(self.motion_path)
            if not self.motion_path or not os.path.isfile(path):
                raise RigError(f"motion file not found: {path or '(none given)'}; give a .pc2 or .npy of positions")
            keys = request.rig_keys(ob, s.rig_keys, s.rig_mapping, s.keep_residual, request.rig_settings(s))
            vertices, triangles = request.mesh_arrays(ob)
            region = request.region_of(ob, s.vertex_group)
            sfps = timing.scene_rate(scene.render.fps, scene.render.fps_base)
            fps = float(self.fps) if self.fps > 0 else sfps
            frame_start = int(self.frame_start if self.properties.is_property_set("frame_start") else scene.frame_start)
            engine = request.configured_engine(context)
            align = request.job_alignment(context, ob, s.align, s.align_empty)
            job = jobs.WorkerJob({"task": "solve", "motion": path, "fps": fps, "align": align,
                                  **job_options(keys, 64)},
                                 python=engine.executable if engine is not None else None,
                                 isolated=engine is not None and engine.isolated)
            job.job["output"] = str(job.dir / "result.npz")
            try:
                job.stage_arrays(vertices, triangles, region)
                stage_keys(job, keys)
                job.start()
                done = job.wait()
                ob = results.check_still_fits(bpy.data.objects.get(ob.name), ob.name, len(vertices))
                t_write = time.perf_counter()
                warnings = apply_result(ob, done, keys, frame_start, sfps, fps)
                t_write = time.perf_counter() - t_write
                warnings = list(done.warnings) + warnings
            finally:
                job.cleanup()
        except ScanTalkError as exc:
            self.report({"ERROR"}, f"ScanTalk: {exc}")
            return {"CANCELLED"}
        s.result_output = "RIG"
        s.result_vertex_count = len(vertices)
        s.last_frames = done.frames
        s.last_write_s = t_write
        s.last_total_s = time.perf_counter() - t0
        end = timing.extended_frame_end(scene.frame_end, done.frames, frame_start, sfps, fps)
        if end != scene.frame_end:
            scene.frame_end = end
        ob.data.update()
        for w in warnings:
            self.report({"WARNING"}, f"ScanTalk: {w}")
        self.report({"INFO"}, f"ScanTalk: solved {done.frames} frames onto '{ob.name}': {summary_line(ob)}")
        return {"FINISHED"}


CLASSES = (SCANTALK_OT_solve_to_shape_keys,)

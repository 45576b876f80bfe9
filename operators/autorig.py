# SPDX-License-Identifier: GPL-3.0-or-later
"""`scantalk.make_arkit_keys`: the ARKit expression keys made for the active mesh, on its own topology (issue 25).

The keys are made in the worker (scantalk_addon/worker/rig.py, task "make_rig": the head fit, the template's
registration and the transfer need scipy, and a crash there cannot take Blender down), with progress and Esc
like Animate; only when it succeeded are they written (arkitkeys.write_made_keys: all or nothing), in the one
undo step of the operator. Cancel, a refusal (no head, a region without a face, names already taken) or an
error: no key is added, nothing changes.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time

import bpy
from bpy.props import BoolProperty

from ..scantalk_addon.errors import CancelledError, MeshError, RigError, ScanTalkError
from ..scantalk_addon.worker import jobs
from ..scantalk_addon.worker.madekeys import read_made_keys
from ..settings import keep_loaded_seconds, preferences
from . import arkitkeys, request, results, rig, warm
from .modal import RUNNING, WorkerModal


def _console(line: str) -> None:
    print(f"[ScanTalk worker] {line}", file=sys.stderr)


def _reason(context: bpy.types.Context) -> str | None:
    """Why the keys cannot be made on the active object, or None (poll's message)."""
    reason = request.object_reason(context)
    if reason:
        return reason
    ob = context.active_object
    if len(ob.data.polygons) == 0:
        return f"'{ob.name}' has no faces: the keys are made on a surface"
    key = ob.data.shape_keys
    if key is not None and not key.use_relative:
        return f"'{ob.name}' uses absolute shape keys (Relative is off): turn Relative on to add ARKit keys"
    return None


class MakeKeysRun:
    """One Make ARKit Keys in flight: the worker job, then the keys written (main thread)."""

    def __init__(self, context: bpy.types.Context, replace: bool, report) -> None:
        ob = context.active_object
        s = ob.scantalk
        self.report, self.replace, self.object_name = report, replace, ob.name
        self.t_click = time.perf_counter()
        arkitkeys.refuse_conflicts(ob, arkitkeys.makeable_names(), replace)  # before seconds of compute
        self.vertices, self.triangles = request.mesh_arrays(ob)
        if len(self.triangles) == 0:
            raise MeshError(f"the mesh '{ob.name}' has no faces with area to triangulate")
        region = request.region_of(ob, s.vertex_group)
        align = request.job_alignment(context, ob, s.align, s.align_empty)
        engine = request.configured_engine(context)
        prefs = preferences(context)
        keep = keep_loaded_seconds(prefs)
        self.job = jobs.WorkerJob({"task": "make_rig", "align": align},
                                  python=engine.executable if engine is not None else None,
                                  isolated=engine is not None and engine.isolated, stderr_sink=_console,
                                  warm=keep > 0, idle_timeout=keep)
        self.job.job["output"] = str(self.job.dir / "made_keys.npz")
        try:
            self.job.stage_arrays(self.vertices, self.triangles, region)
            self.job.start()
        except BaseException:
            self.job.cleanup()
            raise
        if self.job.warm:
            warm.watch()
        request.set_busy(ob.name)
        st = context.window_manager.scantalk_job
        st.running, st.object_name, st.stage, st.progress = True, ob.name, "starting", 0.0
        st.cancel_requested, st.message = False, ""

    def tick(self, context: bpy.types.Context) -> set[str] | None:
        """Poll the worker; None while it runs, else {'FINISHED'} / {'CANCELLED'} (all cleaned up)."""
        st = context.window_manager.scantalk_job
        if st.cancel_requested and not self.job._cancel_requested:
            self.job.cancel()
            st.stage = "cancelling"
        self.job.events()
        if not self.job.finished:
            if not st.cancel_requested:
                st.stage = self.job.stage
            st.progress = self.job.fraction
            return None
        return self.finish(context)

    def finish(self, context: bpy.types.Context) -> set[str]:
        st = context.window_manager.scantalk_job
        try:
            if self.job.error is not None:
                raise self.job.error
            assert self.job.result is not None
            self._apply(self.job.result)
            status = {"FINISHED"}
        except CancelledError:
            message = "making the ARKit keys was cancelled; no key was added"
            self.report({"WARNING"}, f"ScanTalk: {message}")
            st.message, status = message, {"CANCELLED"}
        except ScanTalkError as exc:
            self.report({"ERROR"}, f"ScanTalk: {exc}")
            st.message, status = str(exc), {"CANCELLED"}
        finally:
            self.abort(context)
        return status

    def abort(self, context: bpy.types.Context | None) -> None:
        self.job.cleanup()
        request.set_busy(None)
        if context is not None:
            st = context.window_manager.scantalk_job
            st.running, st.cancel_requested, st.stage, st.progress = False, False, "", 0.0

    def _apply(self, done: jobs.Done) -> None:
        ob = results.check_still_fits(bpy.data.objects.get(self.object_name), self.object_name, len(self.vertices))
        keys = read_made_keys(done.output, len(self.vertices))
        added, replaced = arkitkeys.write_made_keys(ob, keys, self.replace)
        info = dict(done.made_keys or {}, added=added, replaced=replaced,
                    total_s=time.perf_counter() - self.t_click)
        ob.scantalk.made_keys = json.dumps(info)
        ob.data.update()
        for w in done.warnings:
            self.report({"WARNING"}, f"ScanTalk: {w}")
        for name, why in keys.not_made.items():
            self.report({"INFO"}, f"ScanTalk: {name} not made: {why}")
        what = f"added {len(added)} ARKit shape keys" + (f", replaced {len(replaced)}" if replaced else "")
        self.report({"INFO"}, f"ScanTalk: {what} on '{ob.name}' ({arkitkeys.summary_line(info)}; "
                              f"total {info['total_s']:.1f} s)")


def apply_with_made_keys(ob: bpy.types.Object, done: jobs.Done, pending: request.RigKeys, frame_start: int,
                         scene_fps: float) -> tuple[list[str], str]:
    """Output Character's Shape Keys on an object without ARKit keys: write the keys the worker made first
    (job "rig_auto"), then the solve onto them; the keys are taken back if the solve cannot be written.
    Returns (warnings, the line saying what was made)."""
    info = dict(done.made_keys or {})
    if not info.get("file"):
        raise RigError("the worker made no ARKit keys for the solve; nothing was changed")
    keys = read_made_keys(info["file"], len(ob.data.vertices))
    created_basis = ob.data.shape_keys is None
    added, _replaced = arkitkeys.write_made_keys(ob, keys, replace=False)
    try:
        warnings = rig.apply_result(ob, done, dataclasses.replace(pending, names=list(keys.names), deltas=keys.deltas),
                                    frame_start, scene_fps)
    except BaseException:
        arkitkeys.remove_made_keys(ob, added, created_basis)
        raise
    info.pop("file")
    ob.scantalk.made_keys = json.dumps(dict(info, added=added, replaced=[]))
    for name, why in keys.not_made.items():
        warnings.append(f"{name} was not made: {why}")
    return list(keys.warnings) + warnings, arkitkeys.summary_line(info)


def active_run() -> MakeKeysRun | None:
    """The running Make ARKit Keys, for Cancel and unregister."""
    return RUNNING.get("make_keys")


class SCANTALK_OT_make_arkit_keys(WorkerModal, bpy.types.Operator):
    """Make the 52 ARKit expression shape keys for this head on its own topology (from the ICT Face Model), so the
    Character's Shape Keys output, blinks and gaze work on it; runs in a separate process, Esc cancels"""

    bl_idname = "scantalk.make_arkit_keys"
    bl_label = "Make ARKit Keys"
    bl_options = {"REGISTER", "UNDO"}

    replace: BoolProperty(name="Replace", description="Give keys of the same names already on the object the made "
                          "shapes (off: such keys are refused, nothing is changed)", default=False)

    run_kind = "make_keys"

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return request.poll_result(cls, _reason(context))

    def _start(self, context: bpy.types.Context) -> MakeKeysRun | None:
        try:
            return MakeKeysRun(context, self.replace, self.report)
        except ScanTalkError as exc:
            self.report({"ERROR"}, f"ScanTalk: {exc}")
            return None


CLASSES = (SCANTALK_OT_make_arkit_keys,)

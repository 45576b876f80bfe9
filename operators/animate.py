# SPDX-License-Identifier: GPL-3.0-or-later
"""Operators: Animate from Audio, Cancel, Clear, Check.

`scantalk.animate_from_audio` gathers the inputs (request.py), runs the worker process
(scantalk_addon.worker.jobs) and, only when it succeeded, writes the result (results.py). In the UI,
invoke() starts the worker and a 0.1 s modal timer polls it; under --background and from
scripts, execute() runs the same `Run` and blocks. `Run.finish()` is the one place that cleans
up, whatever happened.
"""

from __future__ import annotations

import json
import sys
import time
from typing import Any, Callable

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty

import numpy as np

from ..scantalk_addon.worker import jobs
from ..scantalk_addon.motion import timing
from ..scantalk_addon.motion.compact import key_layout
from ..scantalk_addon.errors import CancelledError, OutputError, ScanTalkError
from ..scantalk_addon.formats.frames import read_pc2
from ..scantalk_addon.motion.controls import BLEND_MAX, OFFSET_MAX, SMOOTHING_MAX
from ..settings import (ALIGN_DEFAULT, ALIGN_ITEMS, BLEND_DESCRIPTION, OFFSET_DESCRIPTION, OUTPUT_DEFAULT,
                             OUTPUT_ITEMS, OUTPUT_LABELS, PROXY_DEFAULT, PROXY_DESCRIPTION, SMOOTHING_DESCRIPTION,
                             STRENGTH_MAX, STRENGTH_MIN, STYLE_ITEMS)
from ..settings import (BLINK_INTERVAL_DEFAULT, BLINKS_DESCRIPTION, EYE_BONE_DESCRIPTION, EYE_DESCRIPTION,
                        GAZE_DESCRIPTION,
                        HEAD_BONE_DESCRIPTION, HEAD_MOTION_DESCRIPTION, JAW_FOLLOW_ITEMS, SEED_DESCRIPTION)
from ..settings import BROW_STRENGTH_DESCRIPTION, BROWS_DESCRIPTION, NOD_STRENGTH_DESCRIPTION, NODS_DESCRIPTION
from . import arkitkeys, autorig, liveliness, request, results, rig, warm
from .modal import RUNNING, WorkerModal

Report = Callable[[set, str], None]


def _console(line: str) -> None:
    print(f"[ScanTalk worker] {line}", file=sys.stderr)


class Run:
    """One animate request in flight: worker process + job state + applying the result."""

    def __init__(self, req: request.Request, report: Report, live: liveliness.LiveRequest | None = None) -> None:
        self.req = req
        self.report = report
        self.live = live or liveliness.LiveRequest()
        self.t_click = time.perf_counter()
        self.job = jobs.WorkerJob(
            {
                "audio": req.audio_path,
                "checkpoint": req.checkpoint_path,
                "style": req.style,
                "align": req.align,
                "strength": req.strength,
                "proxy_vertices": req.proxy_vertices,
                "smoothing": req.motion.smoothing,
                "offset": req.motion.offset,
                "blend_frames": req.motion.blend_frames,
                "cache_dir": req.cache_dir,
                "threads": req.threads,
                **({"output_format": "compact", "compact_max_k": req.compact_max_k}
                   if req.output == "COMPACT_KEYS" else {}),
                **(live.job() if live is not None else {}),
                **(rig.job_options(req.rig, req.compact_max_k) if req.output == "RIG" else {}),
            },
            python=req.engine.executable if req.engine is not None else None,
            isolated=req.engine is not None and req.engine.isolated,
            stderr_sink=_console,
            warm=req.keep_loaded_s > 0,
            idle_timeout=req.keep_loaded_s,
        )
        if req.output in ("COMPACT_KEYS", "RIG"):
            self.job.job["output"] = str(self.job.dir / "result.npz")
        if req.make_keys:  # issue 25: the object's ARKit keys made first, in the same worker job
            self.job.job.update(rig_auto=True, made_keys=str(self.job.dir / "made_keys.npz"))
        self._last_printed = ("", -1)
        self.status: set[str] | None = None

    # -- life cycle ----------------------------------------------------------------------

    def start(self, context: bpy.types.Context) -> None:
        try:
            self.job.stage_arrays(self.req.vertices, self.req.triangles, self.req.region)
            if self.live.followed is not None:  # issue 20: the jaw-follow vertices, for the worker
                np.save(self.job.dir / "jaw_follow.npy", self.live.followed)
                self.job.job["jaw_follow"] = str(self.job.dir / "jaw_follow.npy")
            if self.req.rig is not None and not self.req.make_keys:
                rig.stage_keys(self.job, self.req.rig)
            if self.req.audio_samples is not None:  # decoded by aud (not a WAV file, or a sound strip)
                self.job.stage_audio(self.req.audio_samples, self.req.audio_rate)
            self.job.start()
        except BaseException:
            self.job.cleanup()
            raise
        if self.job.warm:
            warm.watch()
        request.set_busy(self.req.object_name)
        st = context.window_manager.scantalk_job
        st.running, st.object_name, st.stage, st.progress = True, self.req.object_name, "starting", 0.0
        st.cancel_requested, st.message = False, ""

    def cancel(self) -> None:
        self.job.cancel()

    def tick(self, context: bpy.types.Context) -> set[str] | None:
        """Poll the worker; None while it runs, else {'FINISHED'} or {'CANCELLED'} (all cleaned up)."""
        st = context.window_manager.scantalk_job
        if st.cancel_requested and not self.job._cancel_requested:
            self.job.cancel()
            st.stage = "cancelling"
        self.job.events()
        if not self.job.finished:
            if not st.cancel_requested:
                st.stage = self.job.stage
            st.progress = self.job.fraction
            self._print_progress()
            return None
        return self.finish(context)

    def _print_progress(self) -> None:
        if not bpy.app.background:
            return
        pct = int(self.job.fraction * 10) * 10
        if (self.job.stage, pct) != self._last_printed:
            self._last_printed = (self.job.stage, pct)
            print(f"ScanTalk: {jobs.STAGE_LABELS.get(self.job.stage, self.job.stage)} {pct}%")

    def finish(self, context: bpy.types.Context) -> set[str]:
        """Apply the result when there is one, report, clean up. Called exactly once."""
        st = context.window_manager.scantalk_job
        try:
            if self.job.error is not None:
                raise self.job.error
            assert self.job.result is not None
            self._apply(context, self.job.result)
            self.status = {"FINISHED"}
        except CancelledError as exc:
            self.report({"WARNING"}, f"ScanTalk: {exc}")
            st.message = str(exc)
            self.status = {"CANCELLED"}
        except ScanTalkError as exc:
            message = str(exc)
            if self.req.make_keys and exc is self.job.error:  # refused in the worker (no head), before any write
                message += f" ('{self.req.object_name}' has no ARKit keys; none were added and nothing changed)"
            self.report({"ERROR"}, f"ScanTalk: {message}")
            st.message = message
            self.status = {"CANCELLED"}
        finally:
            self.job.cleanup()
            request.set_busy(None)
            st.running, st.cancel_requested, st.stage, st.progress = False, False, "", 0.0
        return self.status

    def abort(self, context: bpy.types.Context | None) -> None:
        """Stop now without applying (file closed, add-on disabled)."""
        self.job.cleanup()
        request.set_busy(None)
        if context is not None:
            st = context.window_manager.scantalk_job
            st.running, st.cancel_requested, st.stage, st.progress = False, False, "", 0.0

    # -- applying the result (main thread) ------------------------------------------------

    def _apply(self, context: bpy.types.Context, done: jobs.Done) -> None:
        t0 = time.perf_counter()
        req = self.req
        ob = results.check_still_fits(bpy.data.objects.get(req.object_name), req.object_name, len(req.vertices))
        scene = bpy.data.scenes.get(req.scene_name) or context.scene
        if done.vertices != len(req.vertices):
            raise ScanTalkError(f"the worker returned {done.vertices} vertices for a mesh of {len(req.vertices)}")
        sfps = timing.scene_rate(scene.render.fps, scene.render.fps_base)
        warnings = list(done.warnings)
        old_mismatch = results.cache_mismatch(ob)
        if old_mismatch:
            warnings.append("the previous ScanTalk cache did not fit the mesh any more; it was replaced")
        if req.sound_strip:  # ScanTalk's own strip chosen as the audio: it stays, as the artist's
            results.adopt_strip(ob, scene, req.sound_strip)

        if req.output == "MESH_CACHE":
            dest, mod_path, warn = results.cache_destination(ob)
            results.install_cache_file(done.output, dest)  # before touching the object: may fail
            if warn:
                warnings.append(warn)
            results.clear_result(ob)
            results.write_mesh_cache(ob, mod_path, timing.mesh_cache_timing(req.frame_start, sfps, done.fps))
            ob.scantalk.result_cache_path = mod_path
        elif req.output == "COMPACT_KEYS":
            k, names, shapes, weights = read_compact(done.output, done.frames, done.vertices)
            kt = timing.weight_keyframes(weights, req.frame_start, sfps, done.fps)
            results.replace_result(ob, results.write_compact_keys, names, shapes, kt)
            summary = done.compact or {}
            s = ob.scantalk
            s.result_compact_k = k
            s.result_compact_max_error = float(summary.get("max_error", 0.0))
            s.result_compact_rms_error = float(summary.get("rms_error", 0.0))
            s.result_compact_max_error_m = float(summary.get("max_error_m", 0.0))
            s.result_compact_capped = bool(summary.get("capped", False))
        elif req.output == "RIG" and req.make_keys:  # issue 25: the keys made first, then the solve onto them
            made_warnings, made_line = autorig.apply_with_made_keys(ob, done, req.rig, req.frame_start, sfps)
            warnings.extend(made_warnings)
            self.report({"INFO"}, f"ScanTalk: '{ob.name}' had no ARKit keys, so they were made first: {made_line}")
        elif req.output == "RIG":  # the character's own keys (operators/rig.py)
            warnings.extend(rig.apply_result(ob, done, req.rig, req.frame_start, sfps))
        else:
            frames, _start, _rate = read_pc2(done.output)
            kt = timing.shape_key_keyframes(done.frames, req.frame_start, sfps, done.fps)
            results.replace_result(ob, results.write_shape_keys, frames, kt)
        s = ob.scantalk
        s.result_output = req.output
        s.result_vertex_count = done.vertices
        s.last_alignment = json.dumps(done.alignment) if done.alignment is not None else ""
        s.last_network_matrix = json.dumps(network_matrix(req, done))
        s.last_vertex_group = req.vertex_group
        s.lip_line = json.dumps({"vertices": done.vertices, "indices": done.lip_line}) if done.lip_line else ""
        # issue 20: what the shells left out; the liveliness curves on ScanTalk's own NLA tracks
        s.last_left_out = done.left_out or ""
        warnings.extend(self.live.notes)
        lively = liveliness.write(ob, done.liveliness, req.frame_start, sfps, network_matrix(req, done),
                                  self.live.eyes, self.live.head_bone, self.live.eye_bones) if done.liveliness else []

        end = timing.extended_frame_end(scene.frame_end, done.frames, req.frame_start, sfps, done.fps)
        if end != scene.frame_end:
            scene.frame_end = end
        if req.add_sound_strip:
            length = timing.last_scene_frame(done.frames, req.frame_start, sfps, done.fps) - req.frame_start + 1
            try:
                results.add_sound_strip(scene, ob, req.audio_path, req.frame_start, length)
            except RuntimeError as exc:  # e.g. a Blender build without audio support
                warnings.append(f"no sound strip was added: {exc}")

        t_write = time.perf_counter() - t0
        engine = sum(v for k, v in done.timings.items() if k in ("load", "audio", "operators", "network", "write"))
        s.last_frames = done.frames
        s.last_fps = done.fps
        s.last_seconds = done.frames / done.fps
        s.last_frame_start = req.frame_start
        s.last_frame_end = timing.last_scene_frame(done.frames, req.frame_start, sfps, done.fps)
        s.last_engine_s = engine
        s.last_worker_s = done.timings.get("worker_total", engine)
        s.last_timings = json.dumps({k: round(v, 4) for k, v in done.timings.items()})
        s.last_write_s = t_write
        s.last_total_s = time.perf_counter() - self.t_click
        ob.data.update()
        for w in warnings:
            self.report({"WARNING"}, f"ScanTalk: {w}")
        what = OUTPUT_LABELS[req.output]
        if req.output == "RIG":
            what += f" ({rig.summary_line(ob)})"
        if req.output == "COMPACT_KEYS":
            what += (f" ({s.result_compact_k} keys, max error {s.result_compact_max_error_m * 1000:.3f} mm"
                     f"{', capped' if s.result_compact_capped else ''})")
        if lively:
            what += f" with {', '.join(lively)}"
        placed = f"alignment {req.align_mode.capitalize()}"
        if done.alignment is not None:
            placed += f" (confidence {float(done.alignment.get('confidence', 0.0)):.2f})"
        self.report(
            {"INFO"},
            f"ScanTalk: animated '{ob.name}': {done.frames} frames ({s.last_seconds:.2f} s at {done.fps} fps) as {what}, "
            f"{placed}, "
            f"frames {req.frame_start}-{s.last_frame_end}; engine {engine:.1f} s (worker process {s.last_worker_s:.1f} s), "
            f"Blender {t_write:.2f} s, "
            f"total {s.last_total_s:.1f} s",
        )


def read_compact(path: str, frames: int, vertices: int) -> tuple[int, list[str], np.ndarray, np.ndarray]:
    """The worker's compact .npz, checked against the run: (K basis shapes, the key names, shapes (K', V, 3),
    weights (T, K')) float32, K' = K + the offset key (compact.key_layout)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            basis = np.asarray(z["basis"], dtype=np.float32)
            weights = np.asarray(z["weights"], dtype=np.float32)
            offset = np.asarray(z["offset"], dtype=np.float32)
    except (OSError, KeyError, ValueError) as exc:
        raise OutputError(f"cannot read the worker's compact result {path}: {exc}") from exc
    k = basis.shape[0] if basis.ndim == 3 else -1
    if basis.shape != (k, vertices, 3) or weights.shape != (frames, k) or offset.shape != (vertices, 3):
        raise OutputError(f"the worker's compact result has basis {basis.shape}, weights {weights.shape} and offset "
                          f"{offset.shape}, expected (K, {vertices}, 3), ({frames}, K) and ({vertices}, 3)")
    if not np.isfinite(weights).all() or (weights.size and not 0.0 <= float(weights.min()) <= float(weights.max()) <= 1.0):
        raise OutputError("the worker's compact weights are not all within [0, 1]; nothing was changed")
    names, shapes, weights = key_layout(basis, weights, offset)
    return k, names, shapes, weights


def network_matrix(req: request.Request, done: jobs.Done) -> list:
    """The 4x4 (rows) that took the object's local coordinates into the network's space in this run."""
    if isinstance(req.align, dict):
        return [list(map(float, row)) for row in req.align["matrix"]]
    if done.alignment is not None and "matrix" in done.alignment:
        return [list(map(float, row)) for row in done.alignment["matrix"]]
    from ..scantalk_addon.align.alignment import fixed_alignment

    return fixed_alignment(str(req.align)).matrix.tolist()


def active_run() -> Run | None:
    """The running Animate, for Cancel and unregister."""
    return RUNNING.get("animate")


class SCANTALK_OT_animate_from_audio(WorkerModal, bpy.types.Operator):
    """Animate the active mesh from speech with the ScanTalk network (runs in a separate process)"""

    bl_idname = "scantalk.animate_from_audio"
    bl_label = "Animate from Audio"
    bl_options = {"REGISTER", "UNDO"}
    run_kind = "animate"  # modal.RUNNING's key

    audio_path: StringProperty(name="Audio", description="Speech audio file, WAV or any format Blender plays "
                               "(empty: the object's ScanTalk setting)", subtype="FILE_PATH")
    sound_strip: StringProperty(name="Sound Strip", description="Animate from this sound strip of the scene: its "
                                "sound between its handles, from its first visible frame (frame_start is ignored "
                                "and no strip is added)")
    checkpoint_path: StringProperty(name="Checkpoint", description="Checkpoint (empty: the add-on preference)",
                                    subtype="FILE_PATH")
    style: EnumProperty(name="Style", items=STYLE_ITEMS, default="VOCASET")
    output: EnumProperty(name="Output", items=OUTPUT_ITEMS, default=OUTPUT_DEFAULT)
    align: EnumProperty(name="Alignment", items=ALIGN_ITEMS, default=ALIGN_DEFAULT)
    align_empty: StringProperty(name="Align Empty", description="The Empty that marks the network's space "
                                "(Alignment: Empty; not given: the object's setting)")
    vertex_group: StringProperty(name="Vertex Group", description="Animate only this vertex group, weights scaling "
                                 "the motion ('' = the whole mesh; not given: the object's setting)")
    strength: FloatProperty(name="Strength", description="Scales the whole motion (not given: the object's setting)",
                            default=1.0, min=STRENGTH_MIN, max=STRENGTH_MAX)
    proxy_vertices: IntProperty(name="Proxy Above", description=PROXY_DESCRIPTION + " (not given: the object's setting)",
                                default=PROXY_DEFAULT, min=0)
    smoothing: FloatProperty(name="Smoothing", description=SMOOTHING_DESCRIPTION + " (not given: the object's setting)",
                             default=0.0, min=0.0, max=SMOOTHING_MAX)
    offset: IntProperty(name="Offset", description=OFFSET_DESCRIPTION + " (not given: the object's setting)",
                        default=0, min=-OFFSET_MAX, max=OFFSET_MAX)
    blend_frames: IntProperty(name="Blend Frames", description=BLEND_DESCRIPTION + " (not given: the object's setting)",
                              default=0, min=0, max=BLEND_MAX)
    frame_start: IntProperty(name="Frame Start", description="Scene frame of the first output frame "
                             "(not set: the object's setting, by default the scene start)", default=1)
    add_sound_strip: BoolProperty(name="Add Sound Strip", default=True)
    # liveliness (issue 20); not given: the object's settings
    blinks: BoolProperty(name="Blinks", description=BLINKS_DESCRIPTION, default=True)
    blink_interval: FloatProperty(name="Blink Interval", description="Mean seconds between blinks",
                                  default=BLINK_INTERVAL_DEFAULT, min=1.2, max=20.0)
    gaze: BoolProperty(name="Gaze", description=GAZE_DESCRIPTION, default=True)
    gaze_eye_left: StringProperty(name="Left Eye", description=EYE_DESCRIPTION)
    gaze_eye_right: StringProperty(name="Right Eye", description=EYE_DESCRIPTION)
    gaze_armature: StringProperty(name="Eye Armature", description=EYE_BONE_DESCRIPTION)
    gaze_bone_left: StringProperty(name="Left Eye Bone", description=EYE_BONE_DESCRIPTION)
    gaze_bone_right: StringProperty(name="Right Eye Bone", description=EYE_BONE_DESCRIPTION)
    head_motion: BoolProperty(name="Head Motion", description=HEAD_MOTION_DESCRIPTION, default=False)
    head_armature: StringProperty(name="Head Armature", description=HEAD_BONE_DESCRIPTION)
    head_bone: StringProperty(name="Head Bone", description=HEAD_BONE_DESCRIPTION)
    jaw_follow: EnumProperty(name="Jaw Follow", items=JAW_FOLLOW_ITEMS, default="NONE")
    jaw_follow_group: StringProperty(name="Jaw Group", description="Vertex group that follows the jaw")
    liveliness_seed: IntProperty(name="Seed", description=SEED_DESCRIPTION, default=0, min=0)
    # prosody (issue 26); not given: the object's settings
    brows: BoolProperty(name="Brows", description=BROWS_DESCRIPTION, default=False)
    brow_strength: FloatProperty(name="Brow Strength", description=BROW_STRENGTH_DESCRIPTION, default=1.0,
                                 min=0.0, max=2.0)
    nods: BoolProperty(name="Nods", description=NODS_DESCRIPTION, default=False)
    nod_strength: FloatProperty(name="Nod Strength", description=NOD_STRENGTH_DESCRIPTION, default=1.0,
                                min=0.0, max=2.0)

    _run = None  # the Run of this modal invocation (plain attribute: annotations are properties)
    _timer = None

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        # In the sidebar the button runs on the object's settings, so check those too there;
        # scripts pass properties that poll() cannot see, execute() checks them.
        in_panel = context.region is not None and context.region.type == "UI" and \
            context.area is not None and context.area.type == "VIEW_3D"
        return request.poll_result(cls, request.disabled_reason(context, settings_too=in_panel))

    def _given(self) -> dict[str, Any]:
        props = self.properties
        return {name: getattr(self, name) for name in request.PUBLIC_PROPERTIES + liveliness.PROPERTIES
                if props.is_property_set(name)}

    def _start(self, context: bpy.types.Context) -> Run | None:
        try:
            given = self._given()
            req = request.gather(context, given)
            made = arkitkeys.makeable_names() if req.make_keys else ()  # issue 25: blinks and gaze on them
            run = Run(req, self.report, liveliness.gather(context.active_object, given, req.output, req.frame_start,
                                                          made))
            run.start(context)
        except ScanTalkError as exc:
            self.report({"ERROR"}, f"ScanTalk: {exc}")
            return None
        return run


class SCANTALK_OT_cancel(bpy.types.Operator):
    """Stop the running ScanTalk job; the object is left as it was"""

    bl_idname = "scantalk.cancel"
    bl_label = "Cancel"
    bl_options = {"INTERNAL"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if request.busy_object() is None:
            cls.poll_message_set("No ScanTalk job is running")
            return False
        return True

    def execute(self, context: bpy.types.Context) -> set[str]:
        context.window_manager.scantalk_job.cancel_requested = True
        self.report({"INFO"}, "ScanTalk: cancelling")
        return {"FINISHED"}


class SCANTALK_OT_clear(bpy.types.Operator):
    """Remove the ScanTalk result (its shape keys and F-curves, Mesh Cache modifier, sound strip) from the active object"""

    bl_idname = "scantalk.clear"
    bl_label = "Clear ScanTalk Result"
    bl_options = {"REGISTER", "UNDO"}

    delete_cache_file: BoolProperty(name="Delete Cache File", description="Also delete the PC2 file", default=False)

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        reason = request.object_reason(context)
        if reason is None and not results.has_result(context.active_object):
            reason = f"'{context.active_object.name}' has no ScanTalk result"
        return request.poll_result(cls, reason)

    def execute(self, context: bpy.types.Context) -> set[str]:
        ob = context.active_object
        removed = results.clear_result(ob, delete_cache_file=self.delete_cache_file)
        ob.data.update()
        self.report({"INFO"}, f"ScanTalk: removed {', '.join(removed) if removed else 'nothing'} from '{ob.name}'")
        return {"FINISHED"}


class SCANTALK_OT_check(bpy.types.Operator):
    """Check that the active object's ScanTalk Mesh Cache still fits its mesh"""

    bl_idname = "scantalk.check"
    bl_label = "Check ScanTalk Cache"

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        ob = context.active_object
        if ob is None or ob.type != "MESH":
            cls.poll_message_set("No active mesh object")
            return False
        return True

    def execute(self, context: bpy.types.Context) -> set[str]:
        ob = context.active_object
        problem = results.cache_mismatch(ob)
        if problem:
            self.report({"ERROR"}, f"ScanTalk: {problem}")
            return {"CANCELLED"}
        self.report({"INFO"}, f"ScanTalk: '{ob.name}' is fine")
        return {"FINISHED"}


CLASSES = (SCANTALK_OT_animate_from_audio, SCANTALK_OT_cancel, SCANTALK_OT_clear, SCANTALK_OT_check)

# SPDX-License-Identifier: GPL-3.0-or-later
"""Preview movie: the animated object rendered from a front camera into an MP4 with the speech.

`scantalk.render_preview` renders the clip's frame range (the last run's first to last scene
frame) one frame at a time into PNGs in a temporary folder — so the UI can show progress and
Cancel between frames — then encodes them with Blender's own FFmpeg (H.264 in MP4, AAC audio)
from a temporary scene whose Sequencer holds the frames and copies of the scene's sound strips
over the clip (the speech: ScanTalk's strip, or the artist's). The movie is written to a temporary
name and renamed, so a cancelled or failed render leaves no partial file.

The camera is the object named "ScanTalk Preview Camera", created (framed on the head, see
scantalk_addon.align.preview) when absent and reused as the artist left it afterwards. The artist's
cameras are never changed; `scene.camera`, the frame and every render setting touched are saved
first and restored in `PreviewRender.finish()`, the one place that cleans up, whatever happened.
In the UI the operator is modal (one frame per timer tick, Esc or the panel's Cancel stop it);
from scripts and under --background execute() runs the same `PreviewRender` and blocks.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from typing import Any, Callable

import bpy
import numpy as np
from bpy.props import EnumProperty, IntVectorProperty, StringProperty

from .. import compat
from ..scantalk_addon.align import preview
from ..scantalk_addon.errors import CancelledError, OutputError, ScanTalkError
from ..settings import PREVIEW_CAMERA_NAME, PREVIEW_ENGINE_ITEMS
from . import audio_source, request, results
from .modal import redraw_3d_views

Report = Callable[[set, str], None]
OWNED_TAG = results.OWNED_TAG
ENCODE_SHARE = 0.1  # of the progress bar: the encoding pass after the frames


class PreviewError(OutputError):
    """The preview cannot be rendered (no result, no FFmpeg, bad path); nothing was changed."""


# ----------------------------------------------------------------------------- checks


def object_reason(context: bpy.types.Context) -> str | None:
    """Why the active object's preview cannot be rendered now, or None."""
    reason = request.object_reason(context)
    if reason:
        return reason
    ob = context.active_object
    if not results.has_result(ob) or not ob.scantalk.last_frames:
        return f"'{ob.name}' has no ScanTalk result to preview: run Animate from Audio first"
    if context.window_manager.scantalk_job.preview_running:
        return "A preview is already rendering: wait for it or press Cancel"
    if not bpy.app.build_options.codec_ffmpeg:
        return "This Blender build has no FFmpeg, so it cannot write MP4 movies"
    return None


def default_filepath(ob: bpy.types.Object) -> str:
    """`//scantalk/<object>_preview.mp4` next to a saved .blend, else the temporary folder."""
    name = bpy.path.clean_name(ob.name) + "_preview.mp4"
    if bpy.data.filepath:
        return bpy.path.abspath("//scantalk/" + name)
    return os.path.join(tempfile.gettempdir(), "scantalk", name)


def movie_path(ob: bpy.types.Object, filepath: str) -> str:
    """The absolute .mp4 path to write; PreviewError for a folder or another extension."""
    path = bpy.path.abspath(filepath) if filepath else default_filepath(ob)
    path = os.path.abspath(path)
    if os.path.isdir(path) or filepath.endswith(("/", os.sep)):
        raise PreviewError(f"the preview path {path} is a folder: give a file name ending in .mp4")
    if os.path.splitext(path)[1].lower() != ".mp4":
        raise PreviewError(f"the preview is an MP4 movie: give a file name ending in .mp4, not {path}")
    return path


# ----------------------------------------------------------------------------- camera


def preview_camera(scene: bpy.types.Scene, ob: bpy.types.Object, aspect: float) -> tuple[bpy.types.Object, bool]:
    """The ScanTalk preview camera (created and framed on the head when absent), and whether it was created.

    A camera of that name is reused as it is (the artist may have moved it); an object of that name
    that is not a camera is refused rather than replaced."""
    cam = bpy.data.objects.get(PREVIEW_CAMERA_NAME)
    if cam is not None:
        if cam.type != "CAMERA":
            raise PreviewError(f"'{PREVIEW_CAMERA_NAME}' is a {cam.type.lower()}, not a camera: rename it so ScanTalk "
                               "can create its preview camera")
        if scene.objects.get(cam.name) is None:
            scene.collection.objects.link(cam)
        return cam, False
    s = ob.scantalk
    try:
        to_network = np.array(json.loads(s.last_network_matrix), dtype=np.float64)
    except ValueError:
        to_network = np.eye(4)  # a result from before the matrix was recorded: the object's own axes
    rest, _tris = request.mesh_arrays(ob)
    weights = None
    if s.last_vertex_group and ob.vertex_groups.get(s.last_vertex_group) is not None:
        weights = request.vertex_group_weights(ob, s.last_vertex_group)
    points = preview.head_points(rest, to_network, weights)
    bpy.context.view_layer.update()
    to_world = np.array(ob.matrix_world, dtype=np.float64) @ np.linalg.inv(to_network)
    place = preview.front_camera(points, to_world, aspect)
    data = bpy.data.cameras.new(PREVIEW_CAMERA_NAME)
    data.lens, data.clip_start, data.clip_end = place.lens_mm, place.clip_start, place.clip_end
    data.sensor_fit = "AUTO"
    data.sensor_width = preview.SENSOR_MM
    cam = bpy.data.objects.new(PREVIEW_CAMERA_NAME, data)
    cam[OWNED_TAG] = ob.name
    scene.collection.objects.link(cam)
    cam.matrix_world = place.matrix_world.T.tolist()  # mathutils takes rows
    return cam, True


# ----------------------------------------------------------------------------- settings


class SavedSettings:
    """Values of RNA properties, captured before a render and put back afterwards (in capture order)."""

    def __init__(self) -> None:
        self._saved: list[tuple[Any, str, Any]] = []

    def set(self, owner: Any, name: str, value: Any) -> None:
        if not any(o == owner and n == name for o, n, _v in self._saved):
            current = getattr(owner, name)
            self._saved.append((owner, name, tuple(current) if hasattr(current, "__len__") and
                                not isinstance(current, str) else current))
        setattr(owner, name, value)

    def keep(self, owner: Any, names: tuple[str, ...]) -> None:
        for name in names:
            self.set(owner, name, getattr(owner, name))

    def restore(self) -> None:
        for owner, name, value in self._saved:
            try:
                setattr(owner, name, value)
            except (AttributeError, TypeError, ValueError, RuntimeError, ReferenceError):
                pass  # e.g. the camera was deleted meanwhile: leave that one
        self._saved.clear()


# ----------------------------------------------------------------------------- the render


class PreviewRender:
    """One preview in progress: frames rendered one by one, then encoded; `finish()` cleans up."""

    def __init__(self, context: bpy.types.Context, ob: bpy.types.Object, filepath: str, resolution: tuple[int, int],
                 engine: str, report: Report) -> None:
        reason = object_reason(context)
        if reason:
            raise PreviewError(reason)
        self.scene = context.scene
        self.ob_name = ob.name
        self.report = report
        self.path = movie_path(ob, filepath)
        self.width, self.height = int(resolution[0]), int(resolution[1])
        if self.width < 16 or self.height < 16:
            raise PreviewError(f"the preview resolution {self.width}x{self.height} is too small: use at least 16x16")
        self.width += self.width % 2  # H.264 needs even sizes
        self.height += self.height % 2
        self.engine = compat.render_engine(engine)
        s = ob.scantalk
        self.frame_start, self.frame_end = int(s.last_frame_start), int(s.last_frame_end)
        if self.frame_end < self.frame_start:
            raise PreviewError(f"'{ob.name}' has no frame range to preview: run Animate from Audio again")
        try:
            os.makedirs(os.path.dirname(self.path), exist_ok=True)
        except OSError as exc:
            raise PreviewError(f"cannot create the folder of {self.path}: {exc.strerror or exc}; pick another path") \
                from exc
        if not os.access(os.path.dirname(self.path), os.W_OK):
            raise PreviewError(f"the folder of {self.path} is not writable: pick another path")
        self.frames = list(range(self.frame_start, self.frame_end + 1))
        self.done = 0
        self.dir = tempfile.mkdtemp(prefix="scantalk-preview-")
        self.saved = SavedSettings()
        self.camera_created = False
        self.warnings: list[str] = []
        self.t0 = time.perf_counter()
        self.status: set[str] | None = None
        self._encode_scene: bpy.types.Scene | None = None
        self.frame_was = self.scene.frame_current
        self.has_audio = False
        self._new_sounds: list[str] = []  # Sound datablocks the encode scene's strips created

    @property
    def fraction(self) -> float:
        return (1.0 - ENCODE_SHARE) * self.done / len(self.frames)

    def start(self, context: bpy.types.Context) -> None:
        """Save the settings, set up the camera and the per-frame PNG output."""
        sc, r = self.scene, self.scene.render
        ob = bpy.data.objects[self.ob_name]
        if ob.hide_render:
            self.warnings.append(f"'{ob.name}' is hidden in renders (Disable in Renders), so it is not in the preview")
        cam, self.camera_created = preview_camera(sc, ob, self.width / self.height)
        self.saved.set(sc, "camera", cam)
        self.saved.set(r, "engine", self.engine)
        self.saved.set(r, "resolution_x", self.width)
        self.saved.set(r, "resolution_y", self.height)
        self.saved.set(r, "resolution_percentage", 100)
        self.saved.set(r, "pixel_aspect_x", 1.0)
        self.saved.set(r, "pixel_aspect_y", 1.0)
        self.saved.set(r, "use_sequencer", False)  # the 3D view, not the artist's edit
        self.saved.set(r, "use_compositing", False)
        self.saved.set(r, "film_transparent", False)
        self.saved.set(r, "use_file_extension", True)
        self.saved.keep(r, ("filepath",))
        ims = r.image_settings
        self.saved.keep(ims, compat.output_format_paths(ims))
        compat.set_output_format(ims, "PNG")
        self.saved.set(ims, "color_mode", "RGB")
        self.saved.set(ims, "color_depth", "8")
        self.saved.set(ims, "compression", 0)  # the PNGs live for seconds: speed over size
        if self.engine == "BLENDER_WORKBENCH":
            self.saved.set(sc.display, "render_aa", "OFF")  # 8 AA passes per frame cost 8x; a preview needs none
        st = context.window_manager.scantalk_job
        st.preview_running, st.preview_object, st.preview_progress = True, self.ob_name, 0.0
        st.preview_cancel_requested = False

    def step(self) -> bool:
        """Render the next frame; True when all frames are rendered."""
        frame = self.frames[self.done]
        self.scene.frame_set(frame)
        self.scene.render.filepath = os.path.join(self.dir, f"f{self.done:05d}")
        bpy.ops.render.render(write_still=True, scene=self.scene.name)
        self.done += 1
        return self.done == len(self.frames)

    def _sound_strips(self) -> list:
        end = self.frame_end + 1
        return [st for st in audio_source.sound_strips(self.scene) if not st.mute and st.sound is not None
                and compat.strip_frames(st)[1] < end and compat.strip_frames(st)[2] > self.frame_start]

    def encode(self) -> None:
        """The PNGs and the scene's speech into the MP4, through Blender's FFmpeg (a temporary scene's Sequencer)."""
        names = sorted(n for n in os.listdir(self.dir) if n.endswith(".png"))
        if len(names) != len(self.frames):
            raise PreviewError(f"only {len(names)} of {len(self.frames)} preview frames were rendered")
        src = self.scene
        enc = bpy.data.scenes.new("ScanTalk Preview Encode")
        self._encode_scene = enc
        r = enc.render
        r.fps, r.fps_base = src.render.fps, src.render.fps_base
        r.resolution_x, r.resolution_y, r.resolution_percentage = self.width, self.height, 100
        enc.view_settings.view_transform = "Standard"  # the frames already went through the scene's view transform
        enc.frame_start, enc.frame_end = 1, len(names)
        se = enc.sequence_editor_create()
        img = compat.strips(se).new_image(name="frames", filepath=os.path.join(self.dir, names[0]), channel=1,
                                          frame_start=1)
        for n in names[1:]:
            img.elements.append(n)
        shift = 1 - self.frame_start
        strips = self._sound_strips() if audio_source.can_decode() else []
        for i, st in enumerate(strips):
            path = bpy.path.abspath(st.sound.filepath, library=st.sound.library)
            if not os.path.isfile(path):
                why = "packed into the .blend (unpack it)" if st.sound.packed_file is not None else f"missing ({path})"
                self.warnings.append(f"the sound of strip '{st.name}' is {why}, so it is not in the preview")
                continue
            content, left, right = compat.strip_frames(st)
            new = compat.strips(se).new_sound(name=st.name, filepath=path, channel=2 + i,
                                              frame_start=int(round(content)) + shift)
            compat.set_strip_handles(new, left + shift, right + shift)
            if new.sound is not None:
                self._new_sounds.append(new.sound.name)
            for name in ("volume", "pan", "sound_offset"):
                if hasattr(st, name):
                    setattr(new, name, getattr(st, name))
        if not audio_source.can_decode():
            self.warnings.append("this Blender build has no audio support (e.g. the bpy 4.2 module from PyPI): "
                                 "the preview has no sound")
        elif not strips:
            self.warnings.append("the scene has no sound strip over the clip, so the preview has no sound")
        compat.set_output_format(r.image_settings, "FFMPEG")
        ff = r.ffmpeg
        ff.format, ff.codec = "MPEG4", "H264"
        ff.constant_rate_factor, ff.ffmpeg_preset = "MEDIUM", "REALTIME"
        self.has_audio = any(strip.type == "SOUND" for strip in compat.strips(se))
        ff.audio_codec = "AAC" if self.has_audio else "NONE"
        ff.audio_channels, ff.audio_mixrate, ff.audio_bitrate = "STEREO", 48000, 192
        fd, tmp = tempfile.mkstemp(prefix=".scantalk-preview-", suffix=".mp4", dir=os.path.dirname(self.path))
        os.close(fd)
        r.filepath, r.use_file_extension = tmp, False
        try:
            bpy.ops.render.render(animation=True, scene=enc.name)
            if not os.path.getsize(tmp):
                raise PreviewError(f"Blender's FFmpeg wrote an empty movie to {tmp}")
            os.replace(tmp, self.path)
        finally:
            if os.path.exists(tmp):
                os.remove(tmp)

    def finish(self, context: bpy.types.Context, error: BaseException | None) -> set[str]:
        """Restore everything, remove the temporary files, report. Called exactly once."""
        try:
            enc = self._encode_scene
            if enc is not None and enc.name in bpy.data.scenes:
                bpy.data.scenes.remove(enc)
            for name in self._new_sounds:
                sound = bpy.data.sounds.get(name)
                if sound is not None and sound.users == 0:
                    bpy.data.sounds.remove(sound)
            self.saved.restore()
            self.scene.frame_set(self.frame_was)  # re-evaluates the scene at the artist's frame
        finally:
            shutil.rmtree(self.dir, ignore_errors=True)
            st = context.window_manager.scantalk_job
            st.preview_running, st.preview_cancel_requested, st.preview_progress = False, False, 0.0
        if isinstance(error, CancelledError):
            self.report({"WARNING"}, f"ScanTalk: preview {error}")
            self.status = {"CANCELLED"}
        elif isinstance(error, ScanTalkError):
            self.report({"ERROR"}, f"ScanTalk: {error}")
            self.status = {"CANCELLED"}
        elif error is not None:
            raise error
        else:
            for w in self.warnings:
                self.report({"WARNING"}, f"ScanTalk: {w}")
            cam = " (camera created)" if self.camera_created else ""
            self.report({"INFO"}, f"ScanTalk: preview of '{self.ob_name}' written to {self.path}: {len(self.frames)} "
                                  f"frames {self.frame_start}-{self.frame_end}, {self.width}x{self.height}{cam}, "
                                  f"{time.perf_counter() - self.t0:.1f} s")
            self.status = {"FINISHED"}
        return self.status


_PREVIEW: dict[str, PreviewRender] = {}  # the one modal preview, for Cancel and unregister


class SCANTALK_OT_render_preview(bpy.types.Operator):
    """Render the active object's ScanTalk animation from a front camera into an MP4 with the speech"""

    bl_idname = "scantalk.render_preview"
    bl_label = "Render Preview Movie"
    bl_options = {"REGISTER", "UNDO"}

    filepath: StringProperty(name="File", description="The .mp4 to write (empty: the object's Preview Movie setting, "
                             "else //scantalk/<object>_preview.mp4)", subtype="FILE_PATH")
    resolution: IntVectorProperty(name="Resolution", description="Width and height in pixels (not given: the "
                                  "object's setting)", size=2, default=(640, 480), min=16, max=8192)
    engine: EnumProperty(name="Render Engine", items=PREVIEW_ENGINE_ITEMS, default="WORKBENCH",
                         description="Render engine (not given: the object's setting)")

    _job = None
    _timer = None

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return request.poll_result(cls, object_reason(context))

    def _prepare(self, context: bpy.types.Context) -> PreviewRender | None:
        ob = context.active_object
        s = ob.scantalk if ob is not None and ob.type == "MESH" else None
        props = self.properties
        filepath = self.filepath if props.is_property_set("filepath") or s is None else s.preview_filepath
        resolution = tuple(self.resolution) if props.is_property_set("resolution") or s is None else \
            tuple(s.preview_resolution)
        engine = self.engine if props.is_property_set("engine") or s is None else s.preview_engine
        try:
            job = PreviewRender(context, ob, filepath, resolution, engine, self.report)
        except ScanTalkError as exc:
            self.report({"ERROR"}, f"ScanTalk: {exc}")
            return None
        try:
            job.start(context)
        except BaseException as exc:
            job.finish(context, exc)
            return None
        return job

    def execute(self, context: bpy.types.Context) -> set[str]:
        job = self._prepare(context)
        if job is None:
            return {"CANCELLED"}
        try:
            while not job.step():
                if context.window_manager.scantalk_job.preview_cancel_requested:
                    raise CancelledError("cancelled; no movie was written")
            job.encode()
        except BaseException as exc:
            return job.finish(context, exc)
        return job.finish(context, None)

    def invoke(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        if bpy.app.background:
            return self.execute(context)
        job = self._prepare(context)
        if job is None:
            return {"CANCELLED"}
        self._job = job
        _PREVIEW["job"] = job
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.01, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        job = self._job
        if job is None:
            return {"CANCELLED"}
        st = context.window_manager.scantalk_job
        if event.type == "ESC" and event.value == "PRESS":
            st.preview_cancel_requested = True
            return {"RUNNING_MODAL"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        try:
            if st.preview_cancel_requested:
                raise CancelledError("cancelled; no movie was written")
            if job.step():
                st.preview_progress = 1.0 - ENCODE_SHARE
                job.encode()
            else:
                st.preview_progress = job.fraction
                redraw_3d_views(context)
                return {"RUNNING_MODAL"}
        except BaseException as exc:
            self._end(context)
            return job.finish(context, exc)
        self._end(context)
        return job.finish(context, None)

    def cancel(self, context: bpy.types.Context) -> None:
        if self._job is not None:
            self._job.finish(context, CancelledError("stopped; no movie was written"))
        self._end(context)

    def _end(self, context: bpy.types.Context) -> None:
        if self._timer is not None:
            context.window_manager.event_timer_remove(self._timer)
            self._timer = None
        self._job = None
        _PREVIEW.pop("job", None)
        redraw_3d_views(context)


class SCANTALK_OT_cancel_preview(bpy.types.Operator):
    """Stop rendering the preview movie; no movie is written and the render settings are restored"""

    bl_idname = "scantalk.cancel_preview"
    bl_label = "Cancel Preview"
    bl_options = {"INTERNAL"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        running = context.window_manager.scantalk_job.preview_running
        return request.poll_result(cls, None if running else "No preview is rendering")

    def execute(self, context: bpy.types.Context) -> set[str]:
        context.window_manager.scantalk_job.preview_cancel_requested = True
        self.report({"INFO"}, "ScanTalk: cancelling the preview")
        return {"FINISHED"}


def abort_all(context: bpy.types.Context | None) -> None:
    """Stop a modal preview now (add-on disabled): settings restored, files removed."""
    job = _PREVIEW.pop("job", None)
    if job is not None and context is not None:
        job.finish(context, CancelledError("stopped; no movie was written"))


CLASSES = (SCANTALK_OT_render_preview, SCANTALK_OT_cancel_preview)

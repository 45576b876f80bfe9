# SPDX-License-Identifier: GPL-3.0-or-later
"""The ScanTalk tab in the 3D View sidebar."""

from __future__ import annotations

import json

import bpy

from ..operators import arkitkeys, audio_source, liveliness, mouth, request, results, rig, warm
from ..scantalk_addon.worker.jobs import STAGE_LABELS
from ..scantalk_addon.net.styles import style_fps
from ..settings import OUTPUT_DEFAULT, OUTPUT_LABELS, SHAPE_KEYS_FRAME_LIMIT, preferences


class SCANTALK_PT_animate(bpy.types.Panel):
    bl_label = "ScanTalk"
    bl_idname = "SCANTALK_PT_animate"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "ScanTalk"

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        ob = context.active_object
        job = context.window_manager.scantalk_job
        running = request.busy_object() is not None

        if ob is None or ob.type != "MESH":
            layout.label(text="Select a mesh object", icon="INFO")
        else:
            if not running:
                warm.prewarm_soon(context)  # the first click is then a warm one too
            s = ob.scantalk
            col = layout.column()
            col.enabled = not running
            from_strip = s.audio_source == "STRIP"
            col.row().prop(s, "audio_source", expand=True)
            if from_strip:
                col.prop(s, "sound_strip", icon="SOUND")
                using = audio_source.strip_label(context.scene, s)
                if using:
                    col.label(text=using)
            else:
                col.prop(s, "audio_path")
            col.prop(s, "style")
            col.prop(s, "output")
            if _output(context, s) == "RIG":  # Character's Shape Keys (issue 19)
                keys = col.column(align=True)
                keys.prop(s, "rig_keys")
                keys.prop(s, "rig_mapping")
                keys.prop(s, "rig_smoothing")
                keys.prop(s, "rig_symmetry")
                keys.prop(s, "keep_residual")
                if request.needs_keys(ob):  # issue 25
                    for i, line in enumerate(_wrap("No ARKit keys yet: Animate makes them first", 40)):
                        keys.label(text=line, icon="INFO" if i == 0 else "NONE")
            _draw_made_keys(col, ob)
            advice = _shape_keys_advice(context, s)
            if advice:
                box = col.box()
                for i, line in enumerate(_wrap(advice, 40)):
                    box.label(text=line, icon="INFO" if i == 0 else "NONE")
            col.prop(s, "align")
            if s.align == "EMPTY":
                col.prop_search(s, "align_empty", context.scene, "objects", icon="EMPTY_ARROWS")
            col.operator("scantalk.show_alignment", icon="EMPTY_ARROWS")
            col.prop_search(s, "vertex_group", ob, "vertex_groups")
            col.prop(s, "strength", slider=True)
            col.prop(s, "proxy_vertices")
            motion = col.column(align=True)
            motion.prop(s, "smoothing")
            motion.prop(s, "offset")
            motion.prop(s, "blend_frames")
            row = col.row(align=True)
            row.enabled = not from_strip  # a strip's animation starts at its first visible frame
            row.prop(s, "use_scene_start", text="Scene Start")
            sub = row.row(align=True)
            sub.enabled = not s.use_scene_start
            sub.prop(s, "frame_start", text="Start")
            if not from_strip:
                col.prop(s, "add_sound_strip")
            keys_made_first = _output(context, s) == "RIG" and request.needs_keys(ob)
            _draw_liveliness(col, ob, keys_made_first)
            _draw_mood(col, ob, keys_made_first)

            if mouth.lip_line(ob) is not None:
                box = layout.box()
                box.alert = True
                text = "Closed mouth: the lips have no opening, so the mouth cannot open. Cut a slit along the lip line"
                for i, line in enumerate(_wrap(text, 40)):
                    box.label(text=line, icon="ERROR" if i == 0 else "NONE")
                row = box.row(align=True)
                row.operator("scantalk.select_lip_line", icon="RESTRICT_SELECT_OFF")
                row.operator("scantalk.cut_lip_slit", icon="MOD_EDGESPLIT")

            problem = results.cache_mismatch(ob)
            if problem:
                box = layout.box()
                box.alert = True
                for i, line in enumerate(_wrap(problem, 40)):
                    box.label(text=line, icon="ERROR" if i == 0 else "NONE")
                box.operator("scantalk.check", icon="VIEWZOOM")

            layout.separator()
            layout.operator("scantalk.animate_from_audio", icon="PLAY_SOUND")
            reason = None if running else request.disabled_reason(context)
            if reason:
                for line in _wrap(reason, 40):
                    layout.label(text=line)

        if running:
            box = layout.box()
            label = STAGE_LABELS.get(job.stage, job.stage.capitalize() or "Working")
            text = f"{label}: {job.progress * 100:.0f}%"
            if hasattr(box, "progress"):
                box.progress(factor=job.progress, text=text)
            else:
                box.label(text=text)
            box.label(text=f"Animating '{job.object_name}'")
            box.operator("scantalk.cancel", icon="CANCEL")
        elif job.message:
            for i, line in enumerate(_wrap(job.message, 40)[:6]):
                layout.label(text=line, icon="INFO" if i == 0 else "NONE")

        if ob is not None and ob.type == "MESH" and ob.scantalk.last_frames:
            s = ob.scantalk
            box = layout.box()
            box.label(text="Last run", icon="CHECKMARK")
            out = OUTPUT_LABELS.get(s.result_output, "cleared")
            box.label(text=f"{s.last_frames} frames, {s.last_seconds:.2f} s at {s.last_fps} fps")
            box.label(text=f"Frames {s.last_frame_start}-{s.last_frame_end}, output: {out}")
            box.label(text=f"Engine {s.last_engine_s:.1f} s, Blender {s.last_write_s:.2f} s")
            if s.last_left_out:
                for i, line in enumerate(_wrap(s.last_left_out[0].upper() + s.last_left_out[1:], 40)):
                    box.label(text=line, icon="HIDE_ON" if i == 0 else "NONE")
            if s.result_output == "MESH_CACHE":
                box.label(text=s.result_cache_path)
            if s.result_output == "RIG":
                for line in _wrap(rig.summary_line(ob), 40):
                    box.label(text=line)
                no_effect = rig.no_effect(ob)
                if no_effect:
                    for line in _wrap(f"Without effect: {', '.join(no_effect)}", 40):
                        box.label(text=line)
            if s.result_output == "COMPACT_KEYS":
                box.label(text=f"{s.result_compact_k} keys, max error {s.result_compact_max_error_m * 1000:.3f} mm")
                box.label(text=f"RMS error {s.result_compact_rms_error:.3g}, max {s.result_compact_max_error:.3g} "
                               "(object units)")
                if s.result_compact_capped:
                    box.label(text="Key cap reached before 0.2 mm (preferences)", icon="ERROR")
            box.operator("scantalk.clear", icon="TRASH")
            if s.result_output:
                _draw_preview(layout, context, ob, job)


def _draw_made_keys(layout: bpy.types.UILayout, ob) -> None:
    """Issue 25: *Make ARKit Keys* where the object has none; what was made, once it was."""
    if not arkitkeys.has_arkit_keys(ob):
        layout.operator("scantalk.make_arkit_keys", icon="SHAPEKEY_DATA")
    elif ob.scantalk.made_keys:
        info = json.loads(ob.scantalk.made_keys)
        for i, line in enumerate(_wrap(arkitkeys.summary_line(info), 40)):
            layout.label(text=line, icon="SHAPEKEY_DATA" if i == 0 else "NONE")


def _draw_liveliness(layout: bpy.types.UILayout, ob, keys_made_first: bool = False) -> None:
    """The collapsible Liveliness box (issue 20): blinks and gaze greyed out, saying why, where the keys lack
    (not where the click makes the ARKit keys first: issue 25)."""
    s = ob.scantalk
    box = layout.box()
    box.prop(s, "show_liveliness", icon="TRIA_DOWN" if s.show_liveliness else "TRIA_RIGHT", emboss=False)
    if not s.show_liveliness:
        return
    for part, extra in (("blinks", "blink_interval"), ("gaze", None)):
        reason = liveliness.missing_reason(ob, part, made_first=keys_made_first)
        row = box.row()
        row.enabled = reason is None
        row.prop(s, part)
        if extra is not None:
            sub = row.row()
            sub.enabled = reason is None and s.blinks
            sub.prop(s, extra, text="Every")
        if reason is not None:
            box.label(text=f"No {'eyeBlink' if part == 'blinks' else 'eyeLook'} keys on this mesh", icon="INFO")
        if part == "gaze":
            eyes = box.row(align=True)
            eyes.prop_search(s, "gaze_eye_left", bpy.context.scene, "objects", text="")
            eyes.prop_search(s, "gaze_eye_right", bpy.context.scene, "objects", text="")
            box.prop_search(s, "gaze_armature", bpy.context.scene, "objects", text="Eye Armature")
            eye_arm = bpy.data.objects.get(s.gaze_armature)
            if eye_arm is not None and eye_arm.type == "ARMATURE":
                bones = box.row(align=True)
                bones.prop_search(s, "gaze_bone_left", eye_arm.data, "bones", text="")
                bones.prop_search(s, "gaze_bone_right", eye_arm.data, "bones", text="")
    box.prop(s, "head_motion")
    if s.head_motion:
        row = box.row(align=True)
        row.prop_search(s, "head_armature", bpy.context.scene, "objects", text="")
        arm = bpy.data.objects.get(s.head_armature)
        if arm is not None and arm.type == "ARMATURE":
            row.prop_search(s, "head_bone", arm.data, "bones", text="")
    _draw_prosody(box, ob, keys_made_first)
    box.prop(s, "jaw_follow")
    if s.jaw_follow == "GROUP":
        box.prop_search(s, "jaw_follow_group", ob, "vertex_groups")
    box.prop(s, "liveliness_seed")


def _draw_prosody(box: bpy.types.UILayout, ob, keys_made_first: bool = False) -> None:
    """Brows and Nods (issue 26): brows greyed out without brow keys (not where the click makes the ARKit keys
    first: they carry the brows), nods without Head Motion."""
    s = ob.scantalk
    reason = liveliness.missing_reason(ob, "brows", made_first=keys_made_first)
    row = box.row()
    row.enabled = reason is None
    row.prop(s, "brows")
    sub = row.row()
    sub.enabled = reason is None and s.brows
    sub.prop(s, "brow_strength", text="Strength")
    if reason is not None:
        box.label(text="No brow keys on this mesh", icon="INFO")
    row = box.row()
    row.enabled = s.head_motion
    row.prop(s, "nods")
    sub = row.row()
    sub.enabled = s.head_motion and s.nods
    sub.prop(s, "nod_strength", text="Strength")
class SCANTALK_UL_timed_moods(bpy.types.UIList):
    """The Mood box's timed changes: frame, mood, intensity per row."""

    bl_idname = "SCANTALK_UL_timed_moods"

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0):
        row = layout.row(align=True)
        row.prop(item, "frame", text="", emboss=False)
        row.prop(item, "mood", text="")
        row.prop(item, "intensity", text="", slider=True)


def _draw_mood(layout: bpy.types.UILayout, ob, keys_made_first: bool = False) -> None:
    """The collapsible Mood box (issue 26): mood, keyable intensity, transition and the timed changes; greyed out
    without ARKit keys, unless the click makes them first (issue 25: every head gets moods)."""
    s = ob.scantalk
    box = layout.box()
    box.prop(s, "show_mood", icon="TRIA_DOWN" if s.show_mood else "TRIA_RIGHT", emboss=False)
    if not s.show_mood:
        return
    reason = liveliness.mood_keys_reason(ob, made_first=keys_made_first)
    col = box.column()
    col.enabled = reason is None
    col.prop(s, "mood")
    col.prop(s, "mood_intensity", slider=True)  # keyable: the run reads it at every frame
    col.prop(s, "mood_transition")
    col.label(text="Changes of mood")
    row = col.row()
    row.template_list("SCANTALK_UL_timed_moods", "", s, "timed_moods", s, "timed_moods_index", rows=3)
    ops = row.column(align=True)
    ops.operator("scantalk.mood_add", icon="ADD", text="")
    ops.operator("scantalk.mood_remove", icon="REMOVE", text="")
    if reason is not None:
        box.label(text="No ARKit keys for a mood on this mesh", icon="INFO")


def _output(context: bpy.types.Context, s) -> str:
    """The output a run would use: the object's setting, or the preferences' default."""
    if s.output != "DEFAULT":
        return s.output
    prefs = preferences(context)
    return prefs.default_output if prefs is not None else OUTPUT_DEFAULT


def _shape_keys_advice(context: bpy.types.Context, s) -> str | None:
    """The recommendation shown before a long Shape Keys run (one key per frame plays slowly)."""
    output = s.output
    if output == "DEFAULT":
        prefs = preferences(context)
        output = prefs.default_output if prefs is not None else OUTPUT_DEFAULT
    if output != "SHAPE_KEYS":
        return None
    seconds = audio_source.duration_seconds(context.scene, s)
    if seconds is None:
        return None
    frames = int(round(seconds * style_fps(s.style)))
    if frames <= SHAPE_KEYS_FRAME_LIMIT:
        return None
    return (f"About {frames} frames: one shape key per frame plays slowly above {SHAPE_KEYS_FRAME_LIMIT}. "
            "Compact Shape Keys (real time, exports to glTF) or Mesh Cache are recommended")


def _draw_preview(layout: bpy.types.UILayout, context: bpy.types.Context, ob, job) -> None:
    """The preview movie: file, size, engine, the button; progress and Cancel while it renders."""
    s = ob.scantalk
    box = layout.box()
    box.label(text="Preview Movie", icon="RENDER_ANIMATION")
    if job.preview_running:
        text = f"Rendering '{job.preview_object}': {job.preview_progress * 100:.0f}%"
        if hasattr(box, "progress"):
            box.progress(factor=job.preview_progress, text=text)
        else:
            box.label(text=text)
        box.operator("scantalk.cancel_preview", icon="CANCEL")
        return
    col = box.column()
    col.prop(s, "preview_filepath", text="")
    col.prop(s, "preview_resolution")
    col.prop(s, "preview_engine")
    col.operator("scantalk.render_preview", icon="RENDER_ANIMATION")


def _wrap(text: str, width: int) -> list[str]:
    words, lines, cur = text.split(), [], ""
    for w in words:
        if cur and len(cur) + 1 + len(w) > width:
            lines.append(cur)
            cur = w
        else:
            cur = f"{cur} {w}" if cur else w
    if cur:
        lines.append(cur)
    return lines


CLASSES = (SCANTALK_UL_timed_moods, SCANTALK_PT_animate)


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister() -> None:
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)

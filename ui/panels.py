# SPDX-License-Identifier: GPL-3.0-or-later
"""The ScanTalk tab in the 3D View sidebar."""

from __future__ import annotations

import bpy

from ..scantalk_addon.jobs import STAGE_LABELS


class SCANTALK_PT_animate(bpy.types.Panel):
    bl_label = "ScanTalk"
    bl_idname = "SCANTALK_PT_animate"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "ScanTalk"

    def draw(self, context: bpy.types.Context) -> None:
        from ..operators import audio_source, mouth, request, results, warm  # operators import ui.properties; keep the cycle lazy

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
            col.prop(s, "align")
            if s.align == "EMPTY":
                col.prop_search(s, "align_empty", context.scene, "objects", icon="EMPTY_ARROWS")
            col.operator("scantalk.show_alignment", icon="EMPTY_ARROWS")
            col.prop_search(s, "vertex_group", ob, "vertex_groups")
            col.prop(s, "strength", slider=True)
            col.prop(s, "proxy_vertices")
            row = col.row(align=True)
            row.enabled = not from_strip  # a strip's animation starts at its first visible frame
            row.prop(s, "use_scene_start", text="Scene Start")
            sub = row.row(align=True)
            sub.enabled = not s.use_scene_start
            sub.prop(s, "frame_start", text="Start")
            if not from_strip:
                col.prop(s, "add_sound_strip")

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
            out = {"SHAPE_KEYS": "Shape Keys", "MESH_CACHE": "Mesh Cache"}.get(s.result_output, "cleared")
            box.label(text=f"{s.last_frames} frames, {s.last_seconds:.2f} s at {s.last_fps} fps")
            box.label(text=f"Frames {s.last_frame_start}-{s.last_frame_end}, output: {out}")
            box.label(text=f"Engine {s.last_engine_s:.1f} s, Blender {s.last_write_s:.2f} s")
            if s.result_output == "MESH_CACHE":
                box.label(text=s.result_cache_path)
            box.operator("scantalk.clear", icon="TRASH")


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


CLASSES = (SCANTALK_PT_animate,)


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister() -> None:
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)

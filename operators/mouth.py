# SPDX-License-Identifier: GPL-3.0-or-later
"""A closed mouth: Select Lip Line shows where the last run found the lips closed; Cut Lip Slit opens it.

The network cannot open a mouth that has no opening between the lips (ScanTalk paper, §4.4);
the engine reports the lip-line vertices. Select Lip Line only selects them (Edit Mode) so the
artist sees where a slit would have to be cut; Cut Lip Slit, the artist's choice after a
confirmation and undoable, splits the edges between them (like Rip) and changes the mesh.
"""

from __future__ import annotations

import json

import bmesh
import bpy

from . import request


def lip_line(ob: bpy.types.Object | None) -> list[int] | None:
    """The lip-line vertex indices the last run recorded on `ob`, or None."""
    if ob is None or ob.type != "MESH" or not ob.scantalk.lip_line:
        return None
    try:
        data = json.loads(ob.scantalk.lip_line)
        return [int(i) for i in data["indices"]] if int(data["vertices"]) == len(ob.data.vertices) else None
    except (ValueError, KeyError, TypeError):
        return None


def lip_line_reason(context: bpy.types.Context) -> str | None:
    """Why there is no lip line to select or cut on the active object, or None."""
    ob = context.active_object
    reason = None
    if ob is None or ob.type != "MESH":
        reason = "No active mesh object"
    elif ob.library is not None or ob.data.library is not None:
        reason = f"'{ob.name}' is linked from a library: make it local to edit it"
    elif not ob.scantalk.lip_line:
        reason = f"The last ScanTalk run found no closed lips on '{ob.name}'"
    elif lip_line(ob) is None:
        reason = f"'{ob.name}' has another vertex count than at the last run: run Animate from Audio again"
    return reason


class SCANTALK_OT_select_lip_line(bpy.types.Operator):
    """Select, in Edit Mode, the closed lip line found by the last run: the mouth cannot open until a slit is cut there"""

    bl_idname = "scantalk.select_lip_line"
    bl_label = "Select Lip Line"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return request.poll_result(cls, lip_line_reason(context))

    def execute(self, context: bpy.types.Context) -> set[str]:
        ob = context.active_object
        indices = lip_line(ob)
        if indices is None:
            self.report({"ERROR"}, "ScanTalk: no lip line recorded for this mesh")
            return {"CANCELLED"}
        if ob.mode != "EDIT":
            bpy.ops.object.mode_set(mode="EDIT")
        context.tool_settings.mesh_select_mode = (True, False, False)
        bm = bmesh.from_edit_mesh(ob.data)
        bpy.ops.mesh.select_all(action="DESELECT")
        bm.verts.ensure_lookup_table()
        for i in indices:  # the lip line only: tens to hundreds of vertices
            bm.verts[i].select = True
        bm.select_flush_mode()
        bmesh.update_edit_mesh(ob.data)
        self.report({"INFO"}, f"ScanTalk: selected the {len(indices)} vertices of the closed lip line on '{ob.name}'; "
                              "cut a slit between the lips there (e.g. Rip V) so the mouth can open")
        return {"FINISHED"}


class SCANTALK_OT_cut_lip_slit(bpy.types.Operator):
    """Cut the mouth open along the closed lip line found by the last run (splits the lip-line edges, like Rip): the network can then open the mouth. Changes the mesh (vertex count); undoable"""

    bl_idname = "scantalk.cut_lip_slit"
    bl_label = "Cut Lip Slit"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return request.poll_result(cls, lip_line_reason(context))

    def invoke(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        return context.window_manager.invoke_confirm(self, event)

    def execute(self, context: bpy.types.Context) -> set[str]:
        ob = context.active_object
        indices = lip_line(ob)
        if indices is None:
            self.report({"ERROR"}, "ScanTalk: no lip line recorded for this mesh")
            return {"CANCELLED"}
        was_edit = ob.mode == "EDIT"
        if was_edit:
            bpy.ops.object.mode_set(mode="OBJECT")
        bm = bmesh.new()
        try:
            bm.from_mesh(ob.data)
            bm.verts.ensure_lookup_table()
            lips = {bm.verts[i] for i in indices}
            edges = [e for v in lips for e in v.link_edges if e.other_vert(v) in lips and len(e.link_faces) == 2]
            edges = list(set(edges))
            if not edges:
                self.report({"ERROR"}, "ScanTalk: the lip line has no inner edges to split; cut the slit by hand")
                return {"CANCELLED"}
            before = len(bm.verts)
            bmesh.ops.split_edges(bm, edges=edges)
            added = len(bm.verts) - before
            bm.to_mesh(ob.data)
        finally:
            bm.free()
        ob.data.update()
        ob.scantalk.lip_line = ""  # the indices no longer describe this mesh; the next run checks again
        if was_edit:
            bpy.ops.object.mode_set(mode="EDIT")
        self.report({"INFO"}, f"ScanTalk: cut a slit along {len(edges)} lip-line edges of '{ob.name}' "
                              f"({added} vertices added); animate again to use it")
        return {"FINISHED"}


CLASSES = (SCANTALK_OT_select_lip_line, SCANTALK_OT_cut_lip_slit)

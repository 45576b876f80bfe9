# SPDX-License-Identifier: GPL-3.0-or-later
"""Select Lip Line: shows, in Edit Mode, where the last run found the lips closed.

The network cannot open a mouth that has no opening between the lips (ScanTalk paper, §4.4);
the engine reports the lip-line vertices and this selects them so the artist sees where a slit
would have to be cut. Nothing but the selection and the mode changes.
"""

from __future__ import annotations

import json

import bmesh
import bpy


def lip_line(ob: bpy.types.Object | None) -> list[int] | None:
    """The lip-line vertex indices the last run recorded on `ob`, or None."""
    if ob is None or ob.type != "MESH" or not ob.scantalk.lip_line:
        return None
    try:
        data = json.loads(ob.scantalk.lip_line)
        return [int(i) for i in data["indices"]] if int(data["vertices"]) == len(ob.data.vertices) else None
    except (ValueError, KeyError, TypeError):
        return None


class SCANTALK_OT_select_lip_line(bpy.types.Operator):
    """Select, in Edit Mode, the closed lip line found by the last run: the mouth cannot open until a slit is cut there"""

    bl_idname = "scantalk.select_lip_line"
    bl_label = "Select Lip Line"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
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
        if reason:
            cls.poll_message_set(reason)
            return False
        return True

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


CLASSES = (SCANTALK_OT_select_lip_line,)

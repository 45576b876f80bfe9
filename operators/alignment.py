# SPDX-License-Identifier: GPL-3.0-or-later
"""Show Alignment: an Empty where Auto puts the network's space, so the artist sees the fit first.

The fit is the engine's `head.place_head`, the one placement every entry point uses (inner shells out of
the fit), numpy and scipy only, so it runs here in Blender's process (torch stays in the worker). The
Empty is what Alignment 'EMPTY' reads: the artist can move it and switch to 'EMPTY' when Auto is not
quite right.
"""

from __future__ import annotations

import bpy
from mathutils import Matrix

from ..scantalk_addon.align import placement
from ..scantalk_addon.align.head import place_head
from ..scantalk_addon.errors import ScanTalkError
from . import request

#: Size of the Empty's arrows in the network's metres (about a face).
EMPTY_SIZE_M = 0.12


def _alignment_empty(ob: bpy.types.Object) -> bpy.types.Object:
    """The Empty this object's Show Alignment made before, else a new one linked beside the object."""
    s = ob.scantalk
    em = bpy.data.objects.get(s.alignment_empty) if s.alignment_empty else None
    if em is not None and em.type == "EMPTY" and em.library is None:
        return em
    em = bpy.data.objects.new(f"{ob.name} ScanTalk Space", None)
    for coll in ob.users_collection or (bpy.context.scene.collection,):
        coll.objects.link(em)
    em.empty_display_type = "ARROWS"
    s.alignment_empty = em.name
    return em


class SCANTALK_OT_show_alignment(bpy.types.Operator):
    """Place an Empty where Auto alignment puts the network's space (Y up, +Z forward, metres) for the active mesh; switch Alignment to Empty to use it as you adjust it"""

    bl_idname = "scantalk.show_alignment"
    bl_label = "Show Alignment"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return request.poll_result(cls, request.object_reason(context))

    def execute(self, context: bpy.types.Context) -> set[str]:
        ob = context.active_object
        s = ob.scantalk
        st = context.window_manager.scantalk_job
        try:
            if len(ob.data.polygons) == 0:
                raise ScanTalkError(f"the mesh '{ob.name}' has no faces: ScanTalk needs a surface")
            region = request.region_of(ob, s.vertex_group)
            vertices, triangles = request.mesh_arrays(ob)
            fit = place_head(vertices, triangles, region)
            context.view_layer.update()
            world = placement.empty_for_fit(fit.transform, ob.matrix_world, ob.name)
        except ScanTalkError as exc:
            self.report({"ERROR"}, f"ScanTalk: {exc}")
            st.message = str(exc)
            return {"CANCELLED"}
        em = _alignment_empty(ob)
        em.matrix_world = Matrix(world.tolist())
        em.empty_display_size = EMPTY_SIZE_M
        if not s.align_empty:
            s.align_empty = em.name
        st.message = ""
        for w in fit.warnings:
            self.report({"WARNING"}, f"ScanTalk: {w}")
        self.report({"INFO"}, f"ScanTalk: '{em.name}' marks where Auto puts the network's space for '{ob.name}' "
                              f"(confidence {fit.confidence:.2f}, scale {fit.transform.scale:.4g}); move it and set "
                              "Alignment to Empty to adjust the fit")
        return {"FINISHED"}


CLASSES = (SCANTALK_OT_show_alignment,)

# SPDX-License-Identifier: GPL-3.0-or-later
"""Check Checkpoint: what the configured checkpoint file holds and whether ScanTalk can use it.

The report is the engine's `inspect-checkpoint` (format, top-level entries, parameter count,
HuBERT size, extra entries, sha256), run in a child process under the worker's interpreter so
that torch never loads into Blender; nothing from the file is run either way.
"""

from __future__ import annotations

import sys

import bpy

from ..scantalk_addon.worker.probe import inspect_in_subprocess
from ..scantalk_addon.errors import ScanTalkError
from . import request


class SCANTALK_OT_check_checkpoint(bpy.types.Operator):
    """Check the configured ScanTalk checkpoint: what the file holds and whether ScanTalk can use it (read in a separate process, nothing in it is run)"""

    bl_idname = "scantalk.check_checkpoint"
    bl_label = "Check Checkpoint"
    bl_options = {"REGISTER"}  # reads a file and changes no Blender data: nothing to undo

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        try:
            request.configured_checkpoint("", context)
        except ScanTalkError as exc:
            cls.poll_message_set(str(exc))
            return False
        return True

    def execute(self, context: bpy.types.Context) -> set[str]:
        try:
            path = request.configured_checkpoint("", context)
            engine = request.configured_engine(context)
            report = inspect_in_subprocess(path, python=engine.executable, isolated=engine.isolated)
        except ScanTalkError as exc:
            self.report({"ERROR"}, f"ScanTalk: {exc}")
            return {"CANCELLED"}
        lines = [str(line) for line in report.get("lines", [])]
        print("[ScanTalk] checkpoint report:\n  " + "\n  ".join(lines), file=sys.stderr)
        for line in lines:  # the whole report in the Info log, for copying into a bug report
            self.report({"INFO"}, line)
        if not bpy.app.background:
            def draw(menu: bpy.types.Menu, _context: bpy.types.Context) -> None:
                for line in lines:
                    menu.layout.label(text=line)

            context.window_manager.popup_menu(draw, title="ScanTalk checkpoint", icon="INFO")
        if not report.get("usable"):
            self.report({"ERROR"}, f"ScanTalk: {report.get('problem') or 'the checkpoint cannot be used'}")
            return {"CANCELLED"}
        self.report({"INFO"}, f"ScanTalk: the checkpoint is usable ({report.get('parameters', 0):,} parameters, "
                              f"sha256 {str(report.get('sha256', ''))[:12]}...)")
        return {"FINISHED"}


CLASSES = (SCANTALK_OT_check_checkpoint,)

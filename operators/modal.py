# SPDX-License-Identifier: GPL-3.0-or-later
"""The modal loop the worker-backed operators share (Animate from Audio, Make ARKit Keys).

Each of them hands its work to a run object (`tick(context)` -> None while it runs, else the operator's status;
`abort(context)` stops the worker and leaves the object as it was). The loop around it is the same: headless, the
run is ticked to its end; in the UI a timer ticks it, Esc asks it to stop, the 3D views redraw, and Blender's
own teardown (file load, window closed) aborts it. The one running run of each kind is kept in `RUNNING`, where
the Cancel button and unregister find it.
"""

from __future__ import annotations

import time
from typing import Any

import bpy

#: the one running run of each kind ("animate", "make_keys"), for Cancel and unregister
RUNNING: dict[str, Any] = {}


def redraw_3d_views(context: bpy.types.Context) -> None:
    """Tag every 3D View of every window for redraw (the sidebar shows the run's progress)."""
    for window in getattr(context.window_manager, "windows", ()):
        for area in window.screen.areas:
            if area.type == "VIEW_3D":
                area.tag_redraw()


class WorkerModal:
    """Mixin for a bpy Operator whose work is a run; the operator says what its run is in `_start`."""

    run_kind = ""  # its key in RUNNING
    _run = None
    _timer = None

    def _start(self, context: bpy.types.Context):
        """The started run, or None after reporting why it could not start."""
        raise NotImplementedError

    def execute(self, context: bpy.types.Context) -> set[str]:
        run = self._start(context)
        if run is None:
            return {"CANCELLED"}
        try:
            while (status := run.tick(context)) is None:
                time.sleep(0.05)
        except BaseException:  # KeyboardInterrupt in a terminal: stop the worker, leave the object
            run.abort(context)
            raise
        return status

    def invoke(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        if bpy.app.background:
            return self.execute(context)
        run = self._start(context)
        if run is None:
            return {"CANCELLED"}
        self._run = run
        RUNNING[self.run_kind] = run
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.modal_handler_add(self)
        redraw_3d_views(context)
        return {"RUNNING_MODAL"}

    def modal(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        run = self._run
        if run is None:
            return {"CANCELLED"}
        if event.type == "ESC" and event.value == "PRESS":
            context.window_manager.scantalk_job.cancel_requested = True
            return {"RUNNING_MODAL"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        status = run.tick(context)
        redraw_3d_views(context)
        if status is None:
            return {"RUNNING_MODAL"}
        self._end(context)
        return status

    def cancel(self, context: bpy.types.Context) -> None:
        # Blender calls this when the modal operator is torn down (file load, window closed).
        if self._run is not None:
            self._run.abort(context)
        self._end(context)

    def _end(self, context: bpy.types.Context) -> None:
        if self._timer is not None:
            context.window_manager.event_timer_remove(self._timer)
            self._timer = None
        self._run = None
        RUNNING.pop(self.run_kind, None)

# SPDX-License-Identifier: GPL-3.0-or-later
"""bpy operators: thin; they gather inputs, call the engine's worker, write results."""

import bpy

from ..scantalk_addon.worker import jobs
from . import alignment, animate, arkitkeys, autorig, checkpoint, liveliness, mouth, preview, request, results, rig, warm

CLASSES = (animate.CLASSES + alignment.CLASSES + mouth.CLASSES + checkpoint.CLASSES + preview.CLASSES + rig.CLASSES
           + liveliness.CLASSES + autorig.CLASSES)


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister() -> None:
    run = animate.active_run()
    if run is not None:
        run.abort(None)
    making = autorig.active_run()  # issue 25: a Make ARKit Keys in flight
    if making is not None:
        making.abort(None)
    warm.unwatch()
    preview.abort_all(bpy.context)  # a modal preview: render settings restored, its files removed
    jobs.kill_all()  # never leave a worker running behind a disabled add-on, the warm one included
    request.set_busy(None)
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)


__all__ = ["alignment", "animate", "arkitkeys", "autorig", "checkpoint", "liveliness", "mouth", "preview", "request", "results", "rig", "warm", "register",
           "unregister"]

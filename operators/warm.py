# SPDX-License-Identifier: GPL-3.0-or-later
"""Blender's side of the warm worker (scantalk_addon.worker.jobs.WarmWorker): its idle timer, and
starting it when the ScanTalk tab is shown, so that the first click is a warm one as well.

The worker ends by itself after the Keep Engine Loaded time (it is told with every job) and when
Blender goes away (its stdin closes); this timer also stops it from Blender's side, at the
preference's current value, so a shortened time or 0 takes effect without another run. The
add-on's unregister stops the timer and the worker (operators.unregister → jobs.kill_all), and
jobs registers an atexit hook for Blender's quit.
"""

from __future__ import annotations

import bpy

from ..scantalk_addon.worker import jobs
from ..scantalk_addon.errors import ScanTalkError
from ..settings import keep_loaded_seconds, preferences
from . import request

#: Seconds between two looks at the warm worker's idle time.
POLL_S = 10.0
_prewarmed = {"done": False}  # the tab starts a worker once per session: one that ended by its
#                               idle time is not restarted just because the tab is still shown


def _tick() -> float | None:
    try:
        timeout = keep_loaded_seconds(preferences())
    except (AttributeError, RuntimeError):  # no context (quitting, add-on half unregistered)
        timeout = jobs.WARM_IDLE_TIMEOUT_S
    return POLL_S if jobs.stop_idle_warm(timeout) else None  # None: no warm worker left, the timer ends


def watch() -> None:
    """Start the idle timer unless it runs (after a job started on the warm worker)."""
    if not bpy.app.timers.is_registered(_tick):
        bpy.app.timers.register(_tick, first_interval=POLL_S, persistent=True)


def unwatch() -> None:
    if bpy.app.timers.is_registered(_tick):
        bpy.app.timers.unregister(_tick)


def prewarm_soon(context: bpy.types.Context) -> None:
    """The ScanTalk tab is shown (its draw()): start the engine in the background, once per
    session, unless Keep Engine Loaded is 0 or a worker is warm already."""
    if _prewarmed["done"] or jobs.current_warm() is not None or keep_loaded_seconds(preferences(context)) <= 0:
        return
    _prewarmed["done"] = True
    bpy.app.timers.register(prewarm, first_interval=0.1)  # not from draw(): it runs a process


def prewarm() -> None:
    """Start the warm worker with the interpreter and checkpoint a click would use (a timer
    function: returns None, runs once). Whatever is wrong is left for the click to report."""
    try:
        engine = request.configured_engine()
    except ScanTalkError:
        return None
    try:
        checkpoint: str | None = request.configured_checkpoint()
    except ScanTalkError:
        checkpoint = None  # still worth importing torch
    try:
        jobs.prewarm(engine.executable, engine.isolated, keep_loaded_seconds(preferences()), checkpoint)
    except ScanTalkError:
        return None
    watch()
    return None

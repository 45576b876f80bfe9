# SPDX-License-Identifier: GPL-3.0-or-later
"""Keyframes written in bulk: every ScanTalk F-curve (shape-key weights, the rig solve, liveliness) is
filled the same way, LINEAR with handles on the points, through foreach_set (fast for long clips)."""

from __future__ import annotations

import bpy
import numpy as np


def set_linear_keys(fc: bpy.types.FCurve, co: np.ndarray, linear: int) -> None:
    """Append the (N, 2) (frame, value) points `co` to `fc` as LINEAR keys (`linear`: the enum's value)."""
    pts = fc.keyframe_points
    pts.add(len(co))
    flat = np.ascontiguousarray(co, dtype=np.float32).ravel()
    pts.foreach_set("co", flat)
    pts.foreach_set("handle_left", flat)
    pts.foreach_set("handle_right", flat)
    pts.foreach_set("interpolation", [linear] * len(co))
    fc.update()

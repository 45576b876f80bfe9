"""Liveliness for a worker job (the Blender add-on's run): the curves as plain lists, and the jaw follow.

The worker has the audio and the result; Blender's process may not import scipy or torch, so the curves
are made here and sent back with the result (`"liveliness"` in the done message), and Blender only keys
them (operators/liveliness.py). The job says {"blinks", "blink_interval", "gaze", "head_motion", "seed",
"brows", "brow_strength", "nods", "nod_strength"}.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import LivelinessError
from .blinks import BlinkSettings
from .brows import BrowSettings
from .layer import LivelinessSettings, make_liveliness
from .nods import NodSettings
from .options import jaw_followed

__all__ = ["curves_for_job", "jaw_followed"]


def settings_of(spec: dict[str, Any]) -> LivelinessSettings:
    try:
        return LivelinessSettings(blinks=bool(spec.get("blinks", False)), gaze=bool(spec.get("gaze", False)),
                                  head_motion=bool(spec.get("head_motion", False)), seed=int(spec.get("seed", 0)),
                                  blink=BlinkSettings(interval_s=float(spec.get("blink_interval", 3.5))),
                                  # issue 26: brow raises and nods on the pitch accents
                                  brows=bool(spec.get("brows", False)), nods=bool(spec.get("nods", False)),
                                  brow=BrowSettings(strength=float(spec.get("brow_strength", 1.0))),
                                  nod=NodSettings(strength=float(spec.get("nod_strength", 1.0))))
    except (TypeError, ValueError) as exc:
        raise LivelinessError(f"the job's liveliness settings are unusable: {exc}") from None


def curves_for_job(spec: dict[str, Any], n_frames: int, fps: float, samples: np.ndarray | None,
                   rate: int = 16_000) -> dict[str, Any]:
    """{"fps", "channels": {ARKit name: [T floats]}, "head": [[pitch, yaw, roll] degrees x T] or None,
    "gaze": [[yaw, pitch] degrees x T] or None, "blinks": number of blinks, "accents", "brow_raises",
    "nods": how many (the nods are in "head")}: JSON-able."""
    live = make_liveliness(settings_of(spec), n_frames, fps, samples, rate)
    return {"fps": float(fps), "channels": {k: [float(x) for x in v] for k, v in live.channels.items()},
            "head": None if live.head is None else live.head.tolist(), "blinks": int(len(live.blink_starts)),
            "gaze": None if live.gaze is None else live.gaze.tolist(),
            "accents": 0 if live.accents is None else len(live.accents), "brow_raises": int(len(live.brow_peaks)),
            "nods": int(len(live.nod_peaks))}

"""Liveliness for a worker job (the Blender add-on's run): the curves as plain lists, and the jaw follow.

The worker has the audio and the result; Blender's process may not import scipy or torch, so the curves
are made here and sent back with the result (`"liveliness"` in the done message), and Blender only keys
them (operators/liveliness.py). The job says {"blinks", "blink_interval", "gaze", "head_motion", "seed",
"brows", "brow_strength", "nods", "nod_strength"} and,
for a mood (issue 26), "mood": {"mood", "intensity", "transition", "timed": [{"frame", "mood", "intensity"}],
"intensity_keys": [[frame, value], ...] (the keyed Intensity read per scene frame), "frame_start", "scene_fps"}:
Blender's frames, turned into the clip's seconds here.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import LivelinessError
from .blinks import BlinkSettings
from .brows import BrowSettings
from .layer import LivelinessSettings, make_liveliness
from .mood_timeline import MoodChange, MoodSettings, combine
from .moods import check_intensity, check_mood
from .nods import NodSettings
from .options import jaw_followed

__all__ = ["curves_for_job", "jaw_followed"]


def mood_of(spec: dict[str, Any] | None) -> MoodSettings | None:
    """The job's mood in the clip's seconds (frame f of the scene at (f - frame_start) / scene_fps), checked."""
    if not spec:
        return None
    start, fps = float(spec.get("frame_start", 1)), float(spec.get("scene_fps", 30.0))
    if not fps > 0:
        raise LivelinessError(f"the scene's frame rate must be positive, got {fps!r}")
    first = MoodChange(0.0, check_mood(spec.get("mood", "neutral")), check_intensity(spec.get("intensity", 1.0)))
    timed = tuple(MoodChange((float(e["frame"]) - start) / fps, check_mood(e["mood"]),
                             check_intensity(e["intensity"], f"the timed mood at frame {e['frame']}'s intensity"))
                  for e in sorted(spec.get("timed") or (), key=lambda e: float(e["frame"])))
    if any(c.time_s < 0 for c in timed):
        raise LivelinessError("a timed mood lies before the animation's first frame; move it to the start frame or later")
    keys = tuple(((float(f) - start) / fps, float(x)) for f, x in spec.get("intensity_keys") or ())
    return MoodSettings(combine(first, timed), float(spec.get("transition", 0.5)), keys).checked()


def settings_of(spec: dict[str, Any]) -> LivelinessSettings:
    try:
        return LivelinessSettings(blinks=bool(spec.get("blinks", False)), gaze=bool(spec.get("gaze", False)),
                                  head_motion=bool(spec.get("head_motion", False)), seed=int(spec.get("seed", 0)),
                                  blink=BlinkSettings(interval_s=float(spec.get("blink_interval", 3.5))),
                                  mood=mood_of(spec.get("mood")),
                                  # issue 26: brow raises and nods on the pitch accents
                                  brows=bool(spec.get("brows", False)), nods=bool(spec.get("nods", False)),
                                  brow=BrowSettings(strength=float(spec.get("brow_strength", 1.0))),
                                  nod=NodSettings(strength=float(spec.get("nod_strength", 1.0))))
    except (TypeError, ValueError, KeyError) as exc:
        raise LivelinessError(f"the job's liveliness settings are unusable: {exc}") from None


def curves_for_job(spec: dict[str, Any], n_frames: int, fps: float, samples: np.ndarray | None,
                   rate: int = 16_000) -> dict[str, Any]:
    """{"fps", "channels": {ARKit name: [T floats]}, "head": [[pitch, yaw, roll] degrees x T] or None,
    "gaze": [[yaw, pitch] degrees x T] or None, "blinks": number of blinks, "moods": {ARKit name: [T floats]}
    (added on top of the keys, where channels are the larger), "accents", "brow_raises", "nods": how many (the
    nods are in "head")}: JSON-able."""
    live = make_liveliness(settings_of(spec), n_frames, fps, samples, rate)
    return {"fps": float(fps), "channels": {k: [float(x) for x in v] for k, v in live.channels.items()},
            "head": None if live.head is None else live.head.tolist(), "blinks": int(len(live.blink_starts)),
            "gaze": None if live.gaze is None else live.gaze.tolist(),
            "moods": {k: [float(x) for x in v] for k, v in live.added.items()},
            "accents": 0 if live.accents is None else len(live.accents), "brow_raises": int(len(live.brow_peaks)),
            "nods": int(len(live.nod_peaks))}

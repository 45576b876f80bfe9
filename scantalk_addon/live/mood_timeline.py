"""Moods over a clip: one mood, or timed changes, sampled per frame into ARKit weights (numpy only).

Three rules shape the curve:
* **No pops.** Every weight of the layer moves at most `MAX_RATE` (1.4 per second: 0.047 per frame at
  30 fps, under the 0.05 the issue allows). A change eases from wherever the face is to the new mood with a
  smoothstep over the transition time, whose steepest slope is 1.5 x (largest weight change) / time; a
  change too large for the time asked is stretched to 1.5 x change / MAX_RATE (at most 1.07 s, for a weight
  going all the way from 0 to 1), never cut short. An intensity curve (Blender's keyed Intensity) steeper
  than MAX_RATE is eased too: the mean of a forward and a backward slew limit, which has no lag.
* **Speech stays readable.** While the voice speaks (not in a pause of audio/pauses.py), a mood's
  lower-face keys are capped (`SPEECH_CAPS`): the lip-corner pullers (smile, dimple) at 0.3 and the
  depressor (frown) at 0.2, which move the corners and keep closed lips closed; every other lower-face key
  (jaw, lips up or down, stretch, press, funnel, roll, shrug, nose sneer: on the ICT rig each parts or
  squeezes closed lips by more than 10 % even at 0.1) at 0. The upper face
  (moods.is_upper_face) keeps its full strength, and in a pause the whole mood comes back. The cap is the
  lower Lipschitz envelope of that on/off ceiling (a forward and a backward pass at MAX_RATE), so it comes
  down before the first syllable, never after it, and never moves faster than the rule above.
* **Checked before any compute**: unknown mood, intensity outside 0-1.5, a transition outside 0.1-2 s, a
  file that is not a list of {time, mood, intensity} in time order -- one LivelinessError each.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass

import numpy as np

from ..errors import LivelinessError
from .moods import check_intensity, check_mood, is_upper_face, signature

#: the fastest any mood weight moves, per second (0.0467 per frame at 30 fps)
MAX_RATE = 1.4
#: transition time limits (s) and default
TRANSITION_RANGE = (0.1, 2.0)
TRANSITION_DEFAULT_S = 0.5
#: while speaking, a mood's lip-corner keys are capped at these weights (measured on the ICT rig: beyond them
#: a closed mouth opens by more than 10 %; bench_moods.py); every other lower-face key at 0
SPEECH_CAPS = {"mouthSmile": 0.3, "mouthDimple": 0.3, "mouthFrown": 0.2}


@dataclass(frozen=True)
class MoodChange:
    """From `time_s` on, `mood` at `intensity` (reached after the transition)."""

    time_s: float
    mood: str
    intensity: float = 1.0


@dataclass(frozen=True)
class MoodSettings:
    """The clip's moods: `changes` in time order (the first holds from the clip's start), the transition time
    and, optionally, the first mood's intensity per time ((time_s, intensity) samples: a keyed curve)."""

    changes: tuple[MoodChange, ...]
    transition_s: float = TRANSITION_DEFAULT_S
    first_intensity: tuple[tuple[float, float], ...] = ()

    def checked(self) -> MoodSettings:
        check_transition(self.transition_s)
        if not self.changes:
            raise LivelinessError("a mood layer needs at least one mood; give --mood NAME[:INTENSITY] or --moods FILE")
        last = -np.inf
        for i, c in enumerate(self.changes):
            check_mood(c.mood)
            check_intensity(c.intensity, f"the intensity of mood {i + 1} ({c.mood})")
            if not (np.isfinite(c.time_s) and c.time_s >= 0):
                raise LivelinessError(f"mood {i + 1} ({c.mood}): its time must be 0 s or later, got {c.time_s!r}")
            if c.time_s <= last:
                raise LivelinessError(f"mood {i + 1} ({c.mood}) at {c.time_s:g} s is not after the one before "
                                      f"({last:g} s); list the moods in time order, one per time")
            last = c.time_s
        for t, x in self.first_intensity:
            check_intensity(x, f"the keyed intensity at {t:g} s")
        return self


def check_transition(seconds: object) -> float:
    lo, hi = TRANSITION_RANGE
    try:
        x = float(seconds)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise LivelinessError(f"the mood transition must be a number of seconds ({lo:g} to {hi:g}), "
                              f"got {seconds!r}") from None
    if not (np.isfinite(x) and lo <= x <= hi):
        raise LivelinessError(f"the mood transition must be from {lo:g} to {hi:g} s (how long a change of mood "
                              f"takes), got {seconds!r}")
    return x


def parse_mood(text: str) -> MoodChange:
    """`happy` or `happy:0.8` (the --mood flag) as the clip's first mood."""
    name, _, level = str(text).partition(":")
    return MoodChange(0.0, check_mood(name), check_intensity(level, f"--mood {text}: the intensity") if level else 1.0)


def load_moods(path: str | os.PathLike[str]) -> tuple[MoodChange, ...]:
    """A moods file: a JSON list of {"time": s, "mood": name, "intensity": 0-1.5}, times in order."""
    hint = 'write a JSON list like [{"time": 0, "mood": "happy", "intensity": 0.8}, {"time": 2.5, ...}]'
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except FileNotFoundError:
        raise LivelinessError(f"moods file not found: {path}; check the path") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise LivelinessError(f"cannot read the moods file {path} ({exc}); {hint}") from None
    if not isinstance(data, list) or not data:
        raise LivelinessError(f"the moods file {path} is not a non-empty list; {hint}")
    changes = []
    for i, item in enumerate(data):
        if not isinstance(item, dict) or set(item) != {"time", "mood", "intensity"}:
            got = sorted(item) if isinstance(item, dict) else type(item).__name__
            raise LivelinessError(f"the moods file {path}: entry {i + 1} must have exactly time, mood and "
                                  f"intensity (got {got}); {hint}")
        t = item["time"]
        if isinstance(t, bool) or not isinstance(t, (int, float)):
            raise LivelinessError(f"the moods file {path}: entry {i + 1}'s time must be a number of seconds, "
                                  f"got {t!r}")
        changes.append(MoodChange(float(t), check_mood(item["mood"]),
                                  check_intensity(item["intensity"], f"{path}: entry {i + 1}'s intensity")))
    MoodSettings(tuple(changes)).checked()  # the order, with the file named
    return tuple(changes)


def combine(first: MoodChange | None, timed: tuple[MoodChange, ...]) -> tuple[MoodChange, ...]:
    """--mood (from the start) then the timed changes; a timed change at 0 s replaces the first mood."""
    if first is None:
        return timed if timed and timed[0].time_s == 0 else (MoodChange(0.0, "neutral", 0.0), *timed)
    return timed if timed and timed[0].time_s == 0 else (first, *timed)


def _ease(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _slew(x: np.ndarray, step: float) -> np.ndarray:
    out = x.copy()
    for i in range(1, len(out)):
        out[i] = min(max(out[i], out[i - 1] - step), out[i - 1] + step)
    return out


def _eased_curve(samples: tuple[tuple[float, float], ...], t: np.ndarray, step: float) -> np.ndarray:
    """The keyed intensity at the frame times, no steeper than `step` per frame (forward and backward slew)."""
    times = np.array([s for s, _ in samples], dtype=np.float64)
    values = np.array([x for _, x in samples], dtype=np.float64)
    order = np.argsort(times, kind="stable")
    x = np.interp(t, times[order], values[order])
    return 0.5 * (_slew(x, step) + _slew(x[::-1], step)[::-1])


def lower_envelope(ceiling: np.ndarray, step: float) -> np.ndarray:
    """The largest curve under `ceiling` (T,) that moves at most `step` per frame (forward and backward pass)."""
    c = np.array(ceiling, dtype=np.float64, copy=True)
    for i in range(1, len(c)):
        c[i] = min(c[i], c[i - 1] + step)
    for i in range(len(c) - 2, -1, -1):
        c[i] = min(c[i], c[i + 1] + step)
    return c


def speech_cap(arkit: str) -> float:
    """The most a mood may put on `arkit` while the voice speaks."""
    if is_upper_face(arkit):
        return 1.0
    return next((cap for prefix, cap in SPEECH_CAPS.items() if arkit.startswith(prefix)), 0.0)


def mood_layer(settings: MoodSettings, n_frames: int, fps: float,
               speaking: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """ARKit name -> (T,) mood weight in [0, 1] per frame (frame i at i / fps). `speaking` (T,) bool: where the
    voice speaks (None: everywhere, the safe side); there the lower-face keys are capped (module docstring)."""
    s = settings.checked()
    t = np.arange(n_frames) / fps
    step = MAX_RATE / fps
    poses = [signature(c.mood, c.intensity) for c in s.changes]
    names = sorted({k for c in s.changes for k in signature(c.mood, 1.0)})  # a keyed curve may start at 0
    if not names:
        return {}
    targets = np.array([[p.get(k, 0.0) for k in names] for p in poses])  # (C, K)
    sig0 = np.array([signature(s.changes[0].mood, 1.0).get(k, 0.0) for k in names])
    if s.first_intensity:
        level = _eased_curve(s.first_intensity, t, step)
        first = np.minimum(1.0, level[:, None] * sig0[None])  # (T, K)

        def first_at(time: float) -> np.ndarray:
            return np.minimum(1.0, float(np.interp(time, t, level)) * sig0)
    else:
        first = np.broadcast_to(targets[0], (n_frames, len(names)))

        def first_at(time: float) -> np.ndarray:
            return targets[0]
    out = np.array(first, dtype=np.float64)
    segments: list[tuple[float, np.ndarray, np.ndarray, float]] = []  # (start s, from pose, to pose, span s)

    def pose_at(time: float) -> np.ndarray:
        if not segments:
            return first_at(time)
        t0, a, b, span = segments[-1]
        return a + (b - a) * float(_ease(np.array((time - t0) / span)))

    for k in range(1, len(s.changes)):
        t_k = s.changes[k].time_s
        now = pose_at(t_k)
        span = max(s.transition_s, 1.5 * float(np.abs(targets[k] - now).max(initial=0.0)) / MAX_RATE)
        segments.append((t_k, now, targets[k], span))
    bounds = [c.time_s for c in s.changes[1:]] + [np.inf]
    for (t0, a, b, span), t1 in zip(segments, bounds[1:]):
        on = (t >= t0) & (t < t1)
        out[on] = a + (b - a) * _ease((t[on] - t0) / span)[:, None]
    if speaking is not None and len(speaking) != n_frames:
        raise LivelinessError(f"the speech mask has {len(speaking)} frames, the clip {n_frames}")
    talking = np.ones(n_frames, dtype=bool) if speaking is None else np.asarray(speaking, dtype=bool)
    layer: dict[str, np.ndarray] = {}
    for j, name in enumerate(names):
        cap = speech_cap(name)
        w = out[:, j]
        if cap < 1.0:
            w = np.minimum(w, lower_envelope(np.where(talking, cap, 1.0), step))
        w = np.clip(w, 0.0, 1.0)
        if w.max(initial=0.0) > 0:
            layer[name] = w
    return layer


def largest_step(layer: dict[str, np.ndarray]) -> float:
    """The largest change of any weight between two frames."""
    return max((float(np.abs(np.diff(w)).max(initial=0.0)) for w in layer.values()), default=0.0)

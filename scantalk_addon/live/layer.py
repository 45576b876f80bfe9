"""The liveliness layer: blinks, gaze and head motion for a clip, and where they go on a rig (numpy only).

One seed drives everything, split (numpy's SeedSequence.spawn) into one stream per part, so turning gaze
on or off never changes the blinks. The result is curves, not geometry: ARKit channel weights for the keys
a rig already has (found by name through solve/names.py), head and eye angles for the object, a bone or
the Live Link columns. Nothing here touches the network's motion: the blink and eyeLook keys are the
rig's own, and head rotation is the object's transform, not its vertices.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..audio.pauses import Speech, find_speech, pause_runs
from ..errors import LivelinessError
from ..solve.names import match_rig
from .blinks import BlinkSettings, blink_curve, blink_starts
from .gaze import LOOK_KEYS, GazeSettings, gaze_angles, gaze_key_weights
from .head_motion import HeadSettings, head_rotation
from .mood_timeline import MoodSettings, mood_layer

BLINK_KEYS: tuple[str, ...] = ("eyeBlinkLeft", "eyeBlinkRight")


@dataclass(frozen=True)
class LivelinessSettings:
    """What to add (all off by default) and how; `seed` makes every curve reproducible."""

    blinks: bool = False
    gaze: bool = False
    head_motion: bool = False
    seed: int = 0
    blink: BlinkSettings = field(default_factory=BlinkSettings)
    eyes: GazeSettings = field(default_factory=GazeSettings)
    head: HeadSettings = field(default_factory=HeadSettings)
    mood: MoodSettings | None = None  # issue 26: moods over the clip (live/mood_timeline.py)

    @property
    def anything(self) -> bool:
        return self.blinks or self.gaze or self.head_motion or self.mood is not None


@dataclass(frozen=True)
class Liveliness:
    """The curves of one clip at `fps` (frame i at i / fps)."""

    fps: float
    n_frames: int
    channels: dict[str, np.ndarray]  # ARKit name -> (T,) weight in [0, 1] (blinks, eyeLook keys)
    head: np.ndarray | None  # (T, 3) pitch, yaw, roll in degrees, or None
    gaze: np.ndarray | None  # (T, 2) yaw, pitch in degrees, or None
    blink_starts: np.ndarray  # (B,) seconds
    pauses: tuple[tuple[float, float], ...]  # speech pauses found, [start, end) seconds
    added: dict[str, np.ndarray] = field(default_factory=dict)  # ARKit name -> (T,) mood weight, added on top

    def live_link_columns(self) -> dict[str, np.ndarray]:
        """The Live Link Face head and eye columns this layer fills, in radians (T,) each."""
        out: dict[str, np.ndarray] = {}
        if self.head is not None:
            pitch, yaw, roll = np.radians(self.head).T
            out.update(HeadYaw=yaw, HeadPitch=pitch, HeadRoll=roll)
        if self.gaze is not None:
            yaw, pitch = np.radians(self.gaze).T
            out.update(LeftEyeYaw=yaw, LeftEyePitch=pitch, RightEyeYaw=yaw, RightEyePitch=pitch)
        return out

    def key_weights(self, key_names: list[str] | tuple[str, ...],
                    mapping: dict[str, str | None] | None = None) -> dict[int, np.ndarray]:
        """Key index -> (T,) weight for the rig's keys that feed this layer's channels (by ARKit name)."""
        channels = match_rig(list(key_names), mapping).channel_keys()
        return {k: self.channels[name] for name, keys in channels.items() if name in self.channels for k in keys}

    def added_weights(self, key_names: list[str] | tuple[str, ...],
                      mapping: dict[str, str | None] | None = None) -> dict[int, np.ndarray]:
        """Key index -> (T,) mood weight for the rig's keys that feed the mood's ARKit channels."""
        channels = match_rig(list(key_names), mapping).channel_keys()
        return {k: self.added[name] for name, keys in channels.items() if name in self.added for k in keys}

    def onto_weights(self, weights: np.ndarray, key_names: list[str] | tuple[str, ...],
                     mapping: dict[str, str | None] | None = None) -> np.ndarray:
        """A copy of solved weights (T, K) with this layer's channels laid over their keys: the larger of the
        solved weight and the layer's (a blink closes the eye whatever the solve read there); then the mood,
        added and clipped to [0, 1] (as Blender's Add strip does: a smile on top of what the speech does)."""
        w = np.array(weights, dtype=np.float64, copy=True)
        if w.ndim != 2 or w.shape != (self.n_frames, len(key_names)):
            raise LivelinessError(f"liveliness for {self.n_frames} frames cannot go onto weights of shape {w.shape} "
                                  f"for {len(key_names)} keys")
        for k, curve in self.key_weights(key_names, mapping).items():
            w[:, k] = np.maximum(w[:, k], curve)
        for k, curve in self.added_weights(key_names, mapping).items():
            w[:, k] = np.clip(w[:, k] + curve, 0.0, 1.0)
        return w


def keys_for(key_names: list[str] | tuple[str, ...], mapping: dict[str, str | None] | None = None) -> dict[str, bool]:
    """Which parts a rig has keys for: {"blinks": both blink keys found, "gaze": any eyeLook key found}."""
    found = match_rig(list(key_names), mapping).channel_keys()
    return {"blinks": all(n in found for n in BLINK_KEYS), "gaze": any(n in found for n in LOOK_KEYS)}


def make_liveliness(settings: LivelinessSettings, n_frames: int, fps: float, samples: np.ndarray | None = None,
                    rate: int = 16_000) -> Liveliness:
    """The curves for a clip of `n_frames` at `fps`; `samples` (the mono waveform) places blinks in pauses
    and drives the head (head motion needs it)."""
    if n_frames < 1 or not (np.isfinite(fps) and fps > 0):
        raise LivelinessError(f"liveliness needs at least one frame at a positive frame rate, got {n_frames} at {fps!r}")
    if isinstance(settings.seed, bool) or not isinstance(settings.seed, (int, np.integer)) or settings.seed < 0:
        raise LivelinessError(f"the liveliness seed must be a whole number 0 or more, got {settings.seed!r}")
    blink_rng, gaze_rng, head_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(int(settings.seed)).spawn(3))
    speech: Speech | None = None if samples is None else find_speech(samples, fps, n_frames, rate)
    pauses = () if speech is None else tuple((a / fps, b / fps) for a, b in pause_runs(speech.pause))
    channels: dict[str, np.ndarray] = {}
    starts = np.zeros(0)
    if settings.blinks:
        starts = blink_starts(n_frames / fps, settings.blink, blink_rng, list(pauses))
        curve = blink_curve(starts, n_frames, fps, settings.blink)
        channels.update({name: curve for name in BLINK_KEYS})
    gaze = None
    if settings.gaze:
        gaze = gaze_angles(n_frames, fps, settings.eyes, gaze_rng)
        channels.update(gaze_key_weights(gaze, settings.eyes))
    head = None
    if settings.head_motion:
        if speech is None:
            raise LivelinessError("head motion follows the speech: give the audio (the clip's waveform)")
        head = head_rotation(speech.energy, fps, settings.head, head_rng)
    added = {} if settings.mood is None else \
        mood_layer(settings.mood, n_frames, fps, None if speech is None else ~speech.pause)
    return Liveliness(fps=float(fps), n_frames=int(n_frames), channels=channels, head=head, gaze=gaze,
                      blink_starts=starts, pauses=pauses, added=added)

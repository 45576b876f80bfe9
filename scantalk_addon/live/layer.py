"""The liveliness layer: blinks, gaze, head motion, brow raises and nods for a clip, and where they go on a rig.

One seed drives everything, split (numpy's SeedSequence.spawn) into one stream per part, so turning gaze
on or off never changes the blinks. The result is curves, not geometry: ARKit channel weights for the keys
a rig already has (found by name through solve/names.py), head and eye angles for the object, a bone or
the Live Link columns. Nothing here touches the network's motion: the blink and eyeLook keys are the
rig's own, and head rotation is the object's transform, not its vertices. numpy only, but for the pitch
under the brows and nods (audio/prosody.track_pitch: Praat, loaded only when they are on, in the worker).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..audio.pauses import Speech, find_speech, pause_runs
from ..audio.prosody import Accents, find_accents, track_pitch
from ..errors import LivelinessError
from ..solve.names import match_rig
from .blinks import BlinkSettings, blink_curve, blink_starts
from .brows import BROW_KEYS, BrowSettings, brow_channels, place_raises
from .gaze import LOOK_KEYS, GazeSettings, gaze_angles, gaze_key_weights
from .head_motion import HeadSettings, head_rotation, turn_about_neck
from .mood_timeline import MoodSettings, mood_layer
from .nods import NodSettings, nod_pitch, place_nods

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
    # --- prosody (issue 26): brow raises and nods on the pitch accents ---
    brows: bool = False
    nods: bool = False
    brow: BrowSettings = field(default_factory=BrowSettings)
    nod: NodSettings = field(default_factory=NodSettings)

    @property
    def anything(self) -> bool:
        return self.blinks or self.gaze or self.head_motion or self.mood is not None or self.brows or self.nods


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
    accents: Accents | None = None  # the pitch accents found (issue 26), when brows or nods were asked
    brow_peaks: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (R,) seconds: the brow raises' peaks
    nod_peaks: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (N,) seconds: the nods' deepest points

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

    def head_turn(self, network_matrix: np.ndarray | None) -> tuple[np.ndarray, np.ndarray] | None:
        """(pivot (3,), rotations (T, 3, 3)) of the head's turn in the mesh's own coordinates, for a .glb's
        node rotation (live/head_motion.turn_about_neck), or None without head motion or an alignment."""
        if self.head is None or network_matrix is None:
            return None
        return turn_about_neck(self.head, network_matrix)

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

    def laid_over(self, result, mapping: dict[str, str | None] | None = None, network_matrix=None):
        """(a rig solve's result (`solve.solver.RigSolve`) with this layer laid over its weights, the Live Link
        head and eye columns, the .glb's head turn about the neck): the one way `animate --rig` and the batch's
        rig rows write liveliness (a method, so that `solve/command.py` needs no import of this room)."""
        import dataclasses

        weights = self.onto_weights(result.weights, result.names, mapping).astype(result.weights.dtype)
        return (dataclasses.replace(result, weights=weights), self.live_link_columns(), self.head_turn(network_matrix))


def keys_for(key_names: list[str] | tuple[str, ...], mapping: dict[str, str | None] | None = None) -> dict[str, bool]:
    """Which parts a rig has keys for: {"blinks": both blink keys found, "gaze": any eyeLook key found}."""
    found = match_rig(list(key_names), mapping).channel_keys()
    return {"blinks": all(n in found for n in BLINK_KEYS), "gaze": any(n in found for n in LOOK_KEYS),
            "brows": any(n in found for n in BROW_KEYS)}


def make_liveliness(settings: LivelinessSettings, n_frames: int, fps: float, samples: np.ndarray | None = None,
                    rate: int = 16_000) -> Liveliness:
    """The curves for a clip of `n_frames` at `fps`; `samples` (the mono waveform) places blinks in pauses
    and drives the head (head motion needs it), the brows and the nods (they follow its pitch accents)."""
    if n_frames < 1 or not (np.isfinite(fps) and fps > 0):
        raise LivelinessError(f"liveliness needs at least one frame at a positive frame rate, got {n_frames} at {fps!r}")
    if isinstance(settings.seed, bool) or not isinstance(settings.seed, (int, np.integer)) or settings.seed < 0:
        raise LivelinessError(f"the liveliness seed must be a whole number 0 or more, got {settings.seed!r}")
    # one stream per part; spawn(n)'s first children do not depend on n, so adding parts keeps the old curves
    blink_rng, gaze_rng, head_rng, brow_rng, nod_rng = (
        np.random.default_rng(s) for s in np.random.SeedSequence(int(settings.seed)).spawn(5))
    if settings.nods and not settings.head_motion:
        raise LivelinessError("nods go on the head motion's pitch: turn head motion on too (--head-motion)")
    if settings.brows:
        settings.brow.checked()
    if settings.nods:
        settings.nod.checked()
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
    accents, brow_peaks, nod_peaks = None, np.zeros(0), np.zeros(0)
    if settings.brows or settings.nods:
        if samples is None or speech is None:
            raise LivelinessError("brows and nods follow the voice's pitch: give the audio (the clip's waveform)")
        accents = find_accents(track_pitch(samples, rate))
    if settings.brows and accents is not None:
        raises = place_raises(accents, brow_rng, settings.brow, speech.pause if speech is not None else None, fps)
        brow_peaks = raises.peaks
        channels.update(brow_channels(raises, n_frames, fps))
    if settings.nods and accents is not None and head is not None:
        nods = place_nods(accents, nod_rng, settings.nod)
        nod_peaks = nods.peaks
        head = head.copy()
        head[:, 0] += nod_pitch(nods, n_frames, fps)
    return Liveliness(fps=float(fps), n_frames=int(n_frames), channels=channels, head=head, gaze=gaze,
                      blink_starts=starts, pauses=pauses, added=added, accents=accents, brow_peaks=brow_peaks,
                      nod_peaks=nod_peaks)

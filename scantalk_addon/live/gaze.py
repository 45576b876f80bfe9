"""Seeded gaze saccades: where the eyes look per frame, and the eyeLook key weights that turn them (numpy only).

Eyes at rest fixate, then jump (a saccade, 30-50 ms) to the next target; in conversation they come back
to the listener most of the time. So: fixations of exponential length (mean 1 / rate, at least
MIN_FIXATION_S), each target drawn around straight ahead, a share `ahead` of them close to it (a quarter
of the amplitude), the rest at the full amplitude (pitch at PITCH_SHARE of it), never beyond LIMIT x the
amplitude; the jump is a ramp of `saccade_s`. Both eyes look the same way (no vergence at speaking distance).

Angles are degrees, yaw > 0 to the character's own left, pitch > 0 up. An ARKit eyeLook key at weight 1
turns the eye `key_range_deg` (the ARKit docs' captures reach about 30 degrees): looking left is the left
eye's eyeLookOut and the right eye's eyeLookIn.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import LivelinessError

MIN_FIXATION_S = 0.2
PITCH_SHARE = 0.6
LIMIT = 2.5


@dataclass(frozen=True)
class GazeSettings:
    amplitude_deg: float = 4.0
    rate_hz: float = 1.2
    ahead: float = 0.6
    saccade_s: float = 0.04
    key_range_deg: float = 30.0

    def checked(self) -> GazeSettings:
        if not (np.isfinite(self.amplitude_deg) and 0 <= self.amplitude_deg <= 20):
            raise LivelinessError(f"gaze amplitude must be from 0 to 20 degrees, got {self.amplitude_deg!r}")
        if not (np.isfinite(self.rate_hz) and 0 < self.rate_hz <= 5):
            raise LivelinessError(f"saccade rate must be above 0 and at most 5 per second, got {self.rate_hz!r}")
        if not 0 <= self.ahead <= 1:
            raise LivelinessError(f"the share of saccades back to straight ahead must be from 0 to 1, got {self.ahead!r}")
        if not (np.isfinite(self.saccade_s) and self.saccade_s > 0):
            raise LivelinessError(f"saccade time must be a positive number of seconds, got {self.saccade_s!r}")
        if not (np.isfinite(self.key_range_deg) and self.key_range_deg > 0):
            raise LivelinessError(f"the eyeLook keys' range must be a positive angle, got {self.key_range_deg!r}")
        return self


def gaze_angles(n_frames: int, fps: float, settings: GazeSettings, rng: np.random.Generator) -> np.ndarray:
    """(T, 2) float64 (yaw, pitch) in degrees per frame (frame i at i / fps)."""
    s = settings.checked()
    duration = n_frames / fps
    times, targets = [0.0], [np.zeros(2)]
    t = 0.0
    scale = np.array([1.0, PITCH_SHARE]) * s.amplitude_deg
    while True:
        t += max(MIN_FIXATION_S, rng.exponential(1.0 / s.rate_hz))
        near = rng.uniform() < s.ahead
        target = np.clip(rng.standard_normal(2) * scale * (0.25 if near else 1.0), -LIMIT * scale, LIMIT * scale)
        if t >= duration:
            break
        times.append(t)
        targets.append(target)
    frame_t = np.arange(n_frames) / fps
    out = np.zeros((n_frames, 2))
    for k in range(1, len(times)):
        step = np.clip((frame_t - times[k]) / s.saccade_s, 0.0, 1.0)[:, None]
        out += step * (targets[k] - targets[k - 1])
    return out


#: ARKit eyeLook name -> (angle column, sign): the key's weight is max(0, sign x angle) / key range
_LOOK_KEYS: dict[str, tuple[int, float]] = {
    "eyeLookOutLeft": (0, 1.0), "eyeLookInRight": (0, 1.0),
    "eyeLookInLeft": (0, -1.0), "eyeLookOutRight": (0, -1.0),
    "eyeLookUpLeft": (1, 1.0), "eyeLookUpRight": (1, 1.0),
    "eyeLookDownLeft": (1, -1.0), "eyeLookDownRight": (1, -1.0),
}
LOOK_KEYS: tuple[str, ...] = tuple(_LOOK_KEYS)


def gaze_key_weights(angles: np.ndarray, settings: GazeSettings) -> dict[str, np.ndarray]:
    """ARKit eyeLook name -> (T,) weight in [0, 1] that turns the eyes by `angles` (gaze_angles)."""
    s = settings.checked()
    a = np.asarray(angles, dtype=np.float64)
    return {name: np.clip(sign * a[:, col] / s.key_range_deg, 0.0, 1.0) for name, (col, sign) in _LOOK_KEYS.items()}


def eye_frame(face_world: np.ndarray, network_matrix: np.ndarray, parent_world: np.ndarray | None) -> np.ndarray:
    """(3, 3) the network's axes in an eye's parent's frame: the face object's world rotation (3, 3), the run's
    alignment (the face's local coordinates -> the network, 4 x 4) and the eye's parent's world rotation (None:
    no parent, the world). Scales are divided out."""
    def unit(m: np.ndarray) -> np.ndarray:
        m = np.asarray(m, dtype=np.float64)[:3, :3]
        return m / np.linalg.norm(m, axis=0, keepdims=True)

    r_net = unit(network_matrix).T  # network -> the face's local axes
    parent = np.eye(3) if parent_world is None else unit(parent_world)
    return parent.T @ unit(face_world) @ r_net


def eye_deltas(angles: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """(T, 3) XYZ Euler angles (radians) for an eye object's delta rotation that turns it by `angles` (T, 2: yaw,
    pitch in degrees, gaze_angles) about its own origin. `frame` (3, 3): the network's axes in the eye's parent's
    frame (Blender applies the delta rotation after the object's own, in its parent's frame). Looking left is
    +yaw about the up axis; looking up turns the gaze (+z) towards +y, a negative turn about x."""
    from .head_motion import euler_xyz, turn_in_frame

    a = np.asarray(angles, dtype=np.float64)
    about = np.stack([-a[:, 1], a[:, 0], np.zeros(len(a))], axis=1)
    return euler_xyz(turn_in_frame(about, frame))

"""Speech-following head motion: slow pitch, yaw and roll that nod and turn with the voice (numpy only).

MetaHuman's audio solve moves the head by default; a head bolted still looks dead. Per axis a seeded
white noise is low-passed (a Gaussian of SMOOTH_S), then gated by the speech energy (audio/pauses.py:
0 in silence, up to 1 at the loud level): angle = energy x (noise - k), where k = sum(energy x noise) /
sum(energy) makes the clip's mean exactly zero without moving the silent frames (a plain mean subtraction
would tilt the head in every pause). The curve is then scaled so its largest excursion is the axis's
cap: never beyond it, and the head rests where the voice does. Degrees, about the network's axes (x to the
character's left, y up, z out of the face): pitch about x (> 0 nods down), yaw about y (> 0 turns to the
character's left), roll about z (> 0 tilts it towards its right shoulder).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import LivelinessError

#: standard deviation of the Gaussian low-pass, seconds: a nod lasts about a second
SMOOTH_S = 0.35


@dataclass(frozen=True)
class HeadSettings:
    """Caps (largest rotation, degrees) per axis."""

    pitch_deg: float = 3.0
    yaw_deg: float = 4.0
    roll_deg: float = 2.0

    def caps(self) -> np.ndarray:
        caps = np.array([self.pitch_deg, self.yaw_deg, self.roll_deg], dtype=np.float64)
        if not (np.isfinite(caps).all() and (caps >= 0).all() and (caps <= 30).all()):
            raise LivelinessError(f"head motion caps must be from 0 to 30 degrees, got pitch {self.pitch_deg!r}, "
                                  f"yaw {self.yaw_deg!r}, roll {self.roll_deg!r}")
        return caps


def _low_pass(noise: np.ndarray, sigma_frames: float) -> np.ndarray:
    """Each column convolved with a Gaussian (reflecting at the ends, so the clip's edges are not damped)."""
    radius = max(1, int(np.ceil(3 * sigma_frames)))
    kernel = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma_frames) ** 2)
    kernel /= kernel.sum()
    padded = np.pad(noise, ((radius, radius), (0, 0)), mode="reflect" if len(noise) > radius else "edge")
    return np.stack([np.convolve(padded[:, c], kernel, mode="valid") for c in range(noise.shape[1])], axis=1)


def head_rotation(energy: np.ndarray, fps: float, settings: HeadSettings, rng: np.random.Generator) -> np.ndarray:
    """(T, 3) float64 (pitch, yaw, roll) degrees per frame from the per-frame speech energy (T,) in [0, 1]."""
    caps = settings.caps()
    e = np.asarray(energy, dtype=np.float64)
    if e.ndim != 1 or not np.isfinite(e).all() or (e < 0).any():
        raise LivelinessError("head motion needs a finite, non-negative energy per frame (audio/pauses.find_speech)")
    noise = _low_pass(rng.standard_normal((len(e), 3)), SMOOTH_S * fps)
    total = e.sum()
    if total <= 0:
        return np.zeros((len(e), 3))  # no speech: the head rests
    angle = e[:, None] * (noise - (e[:, None] * noise).sum(axis=0) / total)
    peak = np.abs(angle).max(axis=0)
    return angle * np.where(peak > 0, caps / np.where(peak > 0, peak, 1.0), 0.0)


#: the head turns about this point in the network's space (metres): the top of the spine, below and behind
#: the jaw's hinge (live/jaw_follow.JAW_PIVOT_M), where FLAME's neck meets the skull
HEAD_PIVOT_M = np.array([0.0, -0.07, -0.045])


def _axis_rotations(angles_deg: np.ndarray) -> np.ndarray:
    """(T, 3, 3) rotations in the network's space: pitch about x, then yaw about y, then roll about z."""
    a = np.radians(np.asarray(angles_deg, dtype=np.float64))
    c, s = np.cos(a), np.sin(a)
    one, zero = np.ones(len(a)), np.zeros(len(a))
    rx = np.stack([one, zero, zero, zero, c[:, 0], -s[:, 0], zero, s[:, 0], c[:, 0]], axis=1).reshape(-1, 3, 3)
    ry = np.stack([c[:, 1], zero, s[:, 1], zero, one, zero, -s[:, 1], zero, c[:, 1]], axis=1).reshape(-1, 3, 3)
    rz = np.stack([c[:, 2], -s[:, 2], zero, s[:, 2], c[:, 2], zero, zero, zero, one], axis=1).reshape(-1, 3, 3)
    return rz @ ry @ rx


def object_deltas(angles_deg: np.ndarray, network_matrix: np.ndarray, rotation: np.ndarray,
                  scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Per frame (T, 3) XYZ Euler angles (radians) and (T, 3) offsets for an object's delta rotation and
    delta location that turn its head by `angles_deg` (pitch, yaw, roll about the network's axes) about
    HEAD_PIVOT_M. `network_matrix` (4, 4): the object's local coordinates -> the network's space (the
    run's alignment); `rotation` (3, 3) and uniform `scale`: the object's own (Blender applies the delta
    rotation after its rotation, in the parent's frame, and adds the delta location to its location)."""
    m = np.asarray(network_matrix, dtype=np.float64)
    s_net = np.cbrt(np.linalg.det(m[:3, :3]))
    r_net = m[:3, :3] / s_net  # local -> network rotation
    pivot_local = np.linalg.solve(m[:3, :3], HEAD_PIVOT_M - m[:3, 3])
    rot = np.asarray(rotation, dtype=np.float64)
    frame = rot @ r_net.T  # network axes -> the parent's frame
    d = frame[None] @ _axis_rotations(angles_deg) @ frame.T[None]
    pivot = rot @ (float(scale) * pivot_local)
    return euler_xyz(d), pivot[None] - d @ pivot


def euler_xyz(d: np.ndarray) -> np.ndarray:
    """(T, 3) Blender XYZ Euler angles (radians; R = Rz Ry Rx) of rotation matrices (T, 3, 3)."""
    return np.stack([np.arctan2(d[:, 2, 1], d[:, 2, 2]), np.arcsin(np.clip(-d[:, 2, 0], -1.0, 1.0)),
                     np.arctan2(d[:, 1, 0], d[:, 0, 0])], axis=1)


def turn_in_frame(angles_deg: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """(T, 3, 3): the network-axes rotations of `angles_deg` (T, 3: about x, y, z) written in another frame,
    `frame` (3, 3) taking network axes to it."""
    m = np.asarray(frame, dtype=np.float64)
    return m[None] @ _axis_rotations(angles_deg) @ m.T[None]


def turn_about_neck(angles_deg: np.ndarray, network_matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(pivot (3,), rotations (T, 3, 3)) of the head's turn in a mesh's own coordinates: HEAD_PIVOT_M (the top of
    the neck in the network's space) carried back by the run's alignment (`network_matrix` (4, 4): the mesh's
    coordinates -> the network's space, the head fit), and `angles_deg` (T, 3: pitch, yaw, roll about the
    network's axes) written in the mesh's axes. What a glTF node that parents the mesh needs."""
    m = np.asarray(network_matrix, dtype=np.float64)
    s_net = np.cbrt(np.linalg.det(m[:3, :3]))
    r_net = m[:3, :3] / s_net  # mesh -> network rotation
    pivot = np.linalg.solve(m[:3, :3], HEAD_PIVOT_M - m[:3, 3])
    return pivot, turn_in_frame(angles_deg, r_net.T)

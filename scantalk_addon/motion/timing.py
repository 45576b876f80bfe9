"""Frame mapping between the network's rate and the Blender scene's rate (pure numpy, no bpy).

The network produces frames at the style's rate (`model_fps`: 30 or 25). The scene plays at
`scene_fps = fps / fps_base`, which ScanTalk never changes. Output frame i lands at scene time

    t_i = frame_start + i * scene_fps / model_fps          (in scene frames, may be fractional)

Both outputs reproduce exactly that mapping without resampling the animation:

* Mesh Cache (time_mode 'FRAME', play_mode 'SCENE'): Blender reads sample
  `frame_scale * scene_frame - frame_start`, so `frame_scale = model_fps / scene_fps` and
  `frame_start = frame_start_scene * frame_scale` put sample i at t_i.
* Compact shape keys: basis key k is keyed with its weight w[i, k] at t_i (LINEAR), so between
  t_i and t_{i+1} every weight, and hence the mix, is the linear interpolation of frames i and
  i+1 (the mix is linear in the weights); at t_i it is frame i.
* Shape keys: key i is keyed 0 at t_{i-1}, 1 at t_i and 0 at t_{i+1} (LINEAR). Between t_i and
  t_{i+1} exactly two keys are non-zero and their values sum to 1, so the mix is the linear
  interpolation of frames i and i+1; at t_i it is frame i. Constant extrapolation holds the
  first frame before the clip and the last frame after it, like the Mesh Cache's clamping.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def scene_rate(fps: int, fps_base: float) -> float:
    """The scene's frames per second, `fps / fps_base` (e.g. 30 / 1.001 for 29.97)."""
    if fps <= 0 or not fps_base > 0:
        raise ValueError(f"scene frame rate must be positive, got fps={fps}, fps_base={fps_base}")
    return float(fps) / float(fps_base)


def strip_audio_window(trim_start_frames: float, visible_frames: float, scene_fps: float,
                       sound_offset_s: float = 0.0) -> tuple[float, float]:
    """(start, end) seconds of a sound file heard through a Sequencer sound strip.

    Blender plays the strip's sound from `trim_start / scene_fps + sound_offset` seconds in (the
    left handle's trim plus the strip's sub-frame sound offset), for `visible_frames / scene_fps`
    seconds: the stretch between its handles. Volume, fades and muting are not part of it.
    """
    if not scene_fps > 0:
        raise ValueError(f"scene frame rate must be positive, got {scene_fps}")
    start = max(0.0, float(trim_start_frames) / float(scene_fps) + float(sound_offset_s))
    end = start + max(0.0, float(visible_frames)) / float(scene_fps)
    return start, end


def sample_range(start_s: float, end_s: float, rate: float) -> tuple[int, int]:
    """Sample indices [i0, i1) of the seconds [start_s, end_s) at `rate` Hz: the first sample at or
    after each time (floor, with 1e-6 of a sample absorbing float noise such as 0.4 * 16000)."""
    return int(math.floor(start_s * rate + 1e-6)), int(math.floor(end_s * rate + 1e-6))


def frame_step(scene_fps: float, model_fps: float) -> float:
    """Scene frames between two consecutive output frames (`scene_fps / model_fps`)."""
    if not scene_fps > 0 or not model_fps > 0:
        raise ValueError(f"frame rates must be positive, got scene {scene_fps}, model {model_fps}")
    return float(scene_fps) / float(model_fps)


def output_frame_times(n_frames: int, frame_start: float, scene_fps: float, model_fps: float) -> np.ndarray:
    """(T,) float64 scene time (in frames) of each output frame: `frame_start + i * scene_fps / model_fps`."""
    if n_frames < 1:
        raise ValueError(f"need at least one output frame, got {n_frames}")
    return float(frame_start) + np.arange(n_frames, dtype=np.float64) * frame_step(scene_fps, model_fps)


def last_scene_frame(n_frames: int, frame_start: int, scene_fps: float, model_fps: float) -> int:
    """The first whole scene frame at or after the last output frame's time (for `frame_end`)."""
    t_last = output_frame_times(n_frames, frame_start, scene_fps, model_fps)[-1]
    # 1e-6 absorbs float noise such as 1 + 114 * 0.8 = 92.2000000001 -> 93, not 94.
    return int(math.ceil(t_last - 1e-6))


def extended_frame_end(current_end: int, n_frames: int, frame_start: int, scene_fps: float, model_fps: float) -> int:
    """`frame_end` to use: the current one, extended to cover the clip; never shortened."""
    return max(int(current_end), last_scene_frame(n_frames, frame_start, scene_fps, model_fps))


@dataclass(frozen=True)
class MeshCacheTiming:
    """Mesh Cache modifier settings that put PC2 sample i at scene time t_i."""

    frame_start: float
    frame_scale: float


def mesh_cache_timing(frame_start: float, scene_fps: float, model_fps: float) -> MeshCacheTiming:
    """Settings for time_mode 'FRAME', play_mode 'SCENE' (sample = frame_scale * frame - frame_start)."""
    scale = float(model_fps) / float(scene_fps)
    if not scale > 0:
        raise ValueError(f"frame rates must be positive, got scene {scene_fps}, model {model_fps}")
    return MeshCacheTiming(frame_start=float(frame_start) * scale, frame_scale=scale)


def mesh_cache_sample(scene_frame: float, timing: MeshCacheTiming) -> float:
    """The (fractional) sample Blender's Mesh Cache reads at `scene_frame`, before clamping."""
    return timing.frame_scale * float(scene_frame) - timing.frame_start


@dataclass(frozen=True)
class KeyframeTable:
    """LINEAR keyframes for T relative shape keys, packed for `keyframe_points.foreach_set`.

    Key i owns the rows `offsets[i] : offsets[i] + counts[i]` of `co` ((N, 2) float32: frame, value).
    """

    co: np.ndarray  # (N, 2) float32
    counts: np.ndarray  # (T,) int64
    offsets: np.ndarray  # (T,) int64

    def key(self, i: int) -> np.ndarray:
        """(n_i, 2) keyframes of shape key i."""
        start = int(self.offsets[i])
        return self.co[start : start + int(self.counts[i])]


def shape_key_keyframes(n_frames: int, frame_start: float, scene_fps: float, model_fps: float) -> KeyframeTable:
    """Keyframes (0 at t_{i-1}, 1 at t_i, 0 at t_{i+1}) for each of `n_frames` cross-faded keys.

    The first key has no keyframe before t_0 and the last none after t_{T-1}; a single-frame
    clip gets one keyframe at value 1.
    """
    times = output_frame_times(n_frames, frame_start, scene_fps, model_fps)
    prev_t = np.concatenate([[np.nan], times[:-1]])
    next_t = np.concatenate([times[1:], [np.nan]])
    t3 = np.stack([prev_t, times, next_t], axis=1)  # (T, 3)
    v3 = np.broadcast_to(np.array([0.0, 1.0, 0.0]), (n_frames, 3))
    keep = ~np.isnan(t3)
    co = np.stack([t3[keep], v3[keep]], axis=1).astype(np.float32)
    counts = keep.sum(axis=1).astype(np.int64)
    offsets = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    return KeyframeTable(co=co, counts=counts, offsets=offsets)


def weight_keyframes(weights: np.ndarray, frame_start: float, scene_fps: float, model_fps: float) -> KeyframeTable:
    """Keyframes of K keyed weights: key k gets (t_i, weights[i, k]) for every output frame i.

    `weights` is (T, K); the table holds K keys of T keyframes each (T * K rows).
    """
    w = np.asarray(weights)
    if w.ndim != 2:
        raise ValueError(f"weights must be (T, K), got {w.shape}")
    n_frames, k = w.shape
    times = output_frame_times(n_frames, frame_start, scene_fps, model_fps)
    co = np.empty((k, n_frames, 2), dtype=np.float32)
    co[:, :, 0] = times[None, :]
    co[:, :, 1] = w.T
    counts = np.full(k, n_frames, dtype=np.int64)
    return KeyframeTable(co=co.reshape(-1, 2), counts=counts, offsets=np.arange(k, dtype=np.int64) * n_frames)


def shape_key_weights(scene_frame: float, n_frames: int, frame_start: float, scene_fps: float, model_fps: float) -> np.ndarray:
    """(T,) values the keyed shape keys take at `scene_frame` (what Blender's LINEAR F-curves give).

    A reference for tests and for the expected pose: `rest + sum_i w_i (frame_i - rest)`.
    """
    times = output_frame_times(n_frames, frame_start, scene_fps, model_fps)
    pos = np.interp(float(scene_frame), times, np.arange(n_frames, dtype=np.float64))
    w = np.zeros(n_frames, dtype=np.float64)
    lo = int(math.floor(pos))
    frac = pos - lo
    w[lo] = 1.0 - frac
    if frac > 0 and lo + 1 < n_frames:
        w[lo + 1] = frac
    return w


def expected_pose(frames: np.ndarray, scene_frame: float, frame_start: float, scene_fps: float, model_fps: float) -> np.ndarray:
    """(V, 3) the pose at `scene_frame`: linear interpolation of `frames` (T, V, 3), clamped at both ends."""
    frames = np.asarray(frames)
    if frames.ndim != 3 or frames.shape[2] != 3:
        raise ValueError(f"frames must be (T, V, 3), got {frames.shape}")
    w = shape_key_weights(scene_frame, frames.shape[0], frame_start, scene_fps, model_fps)
    nz = np.nonzero(w)[0]
    return np.tensordot(w[nz], frames[nz].astype(np.float64), axes=1)

"""The whole animation job: checkpoint, audio, operators, network — with timings, progress, cancel.

Callers (the CLI, the Blender worker, batch scripts) hand over plain arrays in their own vertex
order and space; this module maps them into the network's space, runs the network on the
animated sub-mesh only (region.py: the region's vertices that are in a face; every other vertex
stays exactly where it was), scales the displacements, and maps the result back.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Protocol

import numpy as np
import scipy.sparse
import torch

from .align.alignment import HeadFit, Similarity, closed_mouth_lip_line
from .align.head import head_parts, resolve_placement
from .audio.waveform import MODEL_RATE, Waveform, load_audio
from .net.diffusion_net import SpectralOperators
from .errors import AudioError, CancelledError, allocation_failures
from .mesh.headroom import check_room, take_blas_buffers
from .mesh.meshio import validate_mesh
from .net.model import ScanTalk
from .net.threads import ONE_TORCH_THREAD_EACH
from .motion.controls import MotionControls, MotionStream, apply_motion
from .mesh.opcache import load_or_compute
from .mesh.proxy import Proxy, proxy_size, small_pages
from .mesh.proxy import load_or_build as load_or_build_proxy
from .mesh.region import check_strength, submesh
from .net.styles import canonical_style, style_fps

ProgressFn = Callable[[str, float], None]
CancelFn = Callable[[], bool]


class FrameSink(Protocol):
    """Where `animate(..., sink=)` puts the frames instead of returning them (formats.FrameStream)."""

    def begin(self, n_frames: int, n_vertices: int) -> None: ...

    def write(self, start: int, frames: np.ndarray) -> None: ...


K_EIG = 128
MIN_SAMPLES = 400  # HuBERT's conv stack needs 25 ms for a single 50 Hz feature

#: Bytes of output frames handed to a sink at once (a 1.28M-vertex mesh: 4 frames).
SINK_RUN_BYTES = 64 << 20

# Share of the job each stage reports, so a progress bar moves evenly.
_STAGE_SPAN = {"audio": (0.0, 0.02), "load": (0.02, 0.12), "operators": (0.12, 0.25), "network": (0.25, 1.0)}


@dataclass
class Animation:
    """Result of one run: absolute positions per frame, in the caller's vertex order and space."""

    frames: np.ndarray | None  # (T, V, 3) float32; None when they went to a sink (animate's `sink=`)
    fps: int
    timings: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    alignment: HeadFit | None = None  # the fit, when align was "auto"
    lip_line: np.ndarray | None = None  # closed mouth: indices of the lip-line vertices (caller's order)
    proxy_vertices: int | None = None  # the network ran on a proxy of this many vertices (proxy.py)
    scale: float = 1.0  # network metres per caller unit (the alignment's scale): caller error * scale = metres
    n_frames: int = 0  # T, whether the frames are held or went to a sink
    n_vertices: int = 0  # V
    left_out: str | None = None  # the inner shells left out of the fit and the network (mesh/shells.py)
    transform: Similarity | None = None  # the alignment applied (mesh -> network): jaw follow reads it
    network_region: np.ndarray | None = None  # (V,) the region the network ran on (inner shells out), None: all


@contextlib.contextmanager
def _single_threaded_torch() -> Iterator[None]:
    """Run torch ops one thread each while our own threads provide the parallelism.

    Two OpenMP threads per op on two cores collapse when anything else wants a core (measured on
    the FLAME decoder: 0.8 s idle, 6–9 s with one busy core; a single thread: 1.4 s either way).
    Independent chunks on independent threads have no barriers to wait at, so they degrade
    gracefully, and HuBERT can run beside the operator computation.
    """
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(old)


_model_cache: dict[tuple[str, int, int], ScanTalk] = {}


def load_model(checkpoint_path: str | Path) -> ScanTalk:
    """Load a checkpoint, reusing the last one loaded in this process if the file is unchanged."""
    path = Path(checkpoint_path).expanduser().resolve()
    try:
        st = path.stat()
        key = (str(path), st.st_mtime_ns, st.st_size)
    except OSError:
        key = None
    if key is not None and key in _model_cache:
        return _model_cache[key]
    model = ScanTalk.from_checkpoint(path)
    if key is not None:
        _model_cache.clear()
        _model_cache[key] = model
    return model


class _Reporter:
    def __init__(self, progress: ProgressFn | None, should_cancel: CancelFn | None) -> None:
        self.progress = progress
        self.should_cancel = should_cancel
        self.current = "set-up"

    def stage(self, name: str, within: float = 0.0) -> None:
        self.current = f"the {name} stage"
        if self.should_cancel is not None and self.should_cancel():
            raise CancelledError("cancelled by the user; nothing was written")
        if self.progress is not None:
            lo, hi = _STAGE_SPAN[name]
            self.progress(name, lo + (hi - lo) * within)


def animate(vertices: np.ndarray, triangles: np.ndarray, audio_path: str | Path | Waveform,
            checkpoint_path: str | Path,
            style: str = "vocaset", align: str | Similarity = "none", progress: ProgressFn | None = None,
            should_cancel: CancelFn | None = None, use_cache: bool = True,
            cache_dir: str | Path | None = None, threads: int | None = None,
            region: np.ndarray | None = None, strength: float = 1.0,
            proxy: str | int | None = "auto", motion: MotionControls | None = None,
            sink: FrameSink | None = None, inner_shells: bool = True) -> Animation:
    """Animate a mesh from speech.

    vertices (V, 3) and triangles (F, 3) in the caller's space (`align` says which); returns
    absolute positions (T, V, 3) float32 in that same space and order. `threads` (default:
    torch's thread count) is how many frame chunks are decoded at once. `region`: (V,) weights in
    [0, 1] or vertex indices (region.region_weights); only the sub-mesh of weight > 0 is animated
    (operators computed on it alone), others keep their input position exactly, and each
    displacement is scaled by its vertex's weight times `strength` (0..2). `proxy`: "auto",
    "off"/0 or N (proxy.py): a sub-mesh above the size runs the network on a proxy, whose motion is
    carried to every vertex. `motion` (motion.MotionControls: strength, smoothing, offset,
    blend_frames) is applied to the displacements in the network's space; its strength replaces
    `strength=` (give one of them).

    `sink` (e.g. formats.FrameStream): the frames are not returned (`Animation.frames` is None)
    but handed over as the decoder produces them — `sink.begin(T, V)`, then `sink.write(start,
    frames)` in order, runs of ≤ SINK_RUN_BYTES — so that memory does not grow with the clip. The
    values are bit for bit those of the returned array; smoothing, offset and blending included
    (motion.MotionStream). An exception (cancel, out of memory) stops it midway: the caller
    discards what the sink got.

    `inner_shells` (mesh/shells.py, align/head.py): on a mesh of several shells, the parts an outside viewer
    never sees (teeth, tongue, sockets, lashes, tear strips) are found and left out of the AUTO fit; out of
    the network (multiplied into the region) only on a production head, one with separate hidden shells
    (teeth, tongue, gums). Every other mesh, FLAME-like heads and scans, runs whole, as the reference runs
    it. `Animation.left_out` says what was left out of what.
    """
    # First, before any BLAS call (the shells pass, the fit): OpenBLAS's buffers while they fit; it hangs,
    # not fails, when one cannot be mapped later (mesh/headroom.py)
    take_blas_buffers()
    report = _Reporter(progress, should_cancel)
    timings: dict[str, float] = {}
    warnings: list[str] = []
    mesh = validate_mesh(vertices, triangles)
    vertices, triangles = mesh.vertices, mesh.triangles
    # inner shells out of the fit always, out of the network on a production head only (align/head.py)
    t0 = time.perf_counter()
    auto = isinstance(align, (str, os.PathLike)) and os.fspath(align).lower() == "auto"
    parts = head_parts(vertices, triangles, region, inner_shells, fitted=auto)
    if inner_shells:
        timings["shells"] = time.perf_counter() - t0
    weights = parts.network_weights
    if motion is None:
        motion = MotionControls(strength=check_strength(strength))
    elif check_strength(strength) != 1.0 and strength != motion.strength:
        raise ValueError("give the strength either as strength= or in motion=, not two different values")
    strength = motion.strength
    sub = submesh(triangles, len(vertices), weights)
    n_proxy = proxy_size(proxy, int(sub.moving.sum()))
    # "auto" fits the region only; a mesh it cannot place raises AlignmentError before any compute
    transform, fit = resolve_placement(align, vertices, triangles, parts=parts)
    left_out = parts.left_out(fitted=fit is not None)
    if fit is not None:
        warnings.extend(fit.warnings)
    style = canonical_style(style)
    fps = style_fps(style)

    report.stage("audio")
    t0 = time.perf_counter()
    wave = load_audio(audio_path)
    if wave.shape[0] < MIN_SAMPLES:
        raise AudioError(
            f"the audio is too short ({wave.shape[0] / MODEL_RATE:.3f} s) to give one frame; "
            "use a clip of at least 0.1 s"
        )
    timings["audio"] = time.perf_counter() - t0

    report.stage("load")
    t0 = time.perf_counter()
    held = list(_model_cache.values())
    model = load_model(checkpoint_path)
    warnings.extend(model.warnings)
    # 0 when this process already held the checkpoint: nothing was read (batch reports rely on it, not on a time)
    timings["load"] = 0.0 if any(m is model for m in held) else time.perf_counter() - t0

    report.stage("operators")
    net_vertices = transform.to_network(vertices).astype(np.float32)  # the reference rounds to float32
    if sub.loose:
        which = "vertices" if weights is None else "vertices of the region"
        inside = "" if weights is None else " wholly inside it"
        warnings.append(f"{sub.loose} {which} belong to no face{inside}; they are left unanimated")
    moving = sub.moving
    sub_vertices = net_vertices if sub.everything else net_vertices[moving]
    sub_triangles = sub.triangles
    lip_line = closed_mouth_lip_line(sub_vertices, sub_triangles)
    if lip_line is not None:
        if not sub.everything:
            lip_line = np.flatnonzero(moving)[lip_line]
        warnings.append(
            "the mouth looks closed (no opening between the lips), so the network cannot open it (paper §4.4); "
            f"cut a slit along the {len(lip_line)} lip-line vertices to let the mouth open"
        )

    workers = max(1, int(threads or torch.get_num_threads()))
    # Before HuBERT starts beside the operators: the arrays this job surely holds against what is left.
    need = _surely_held_bytes(wave.shape[0] / MODEL_RATE * fps, len(vertices), sink is None)
    check_room(need, "this clip's frames and HuBERT states")
    stop = threading.Event()  # set when this thread fails: HuBERT stops at its next chunk instead of finishing
    with allocation_failures(need, lambda: report.current), _single_threaded_torch(), \
            ThreadPoolExecutor(max_workers=workers, **ONE_TORCH_THREAD_EACH) as pool, _stop_on_error(stop):
        # HuBERT runs on a pool thread while this thread computes the mesh operators.
        t0 = time.perf_counter()
        latent_future = pool.submit(model.audio_latent, torch.from_numpy(wave), fps, stop=stop)
        del wave  # the task holds it until HuBERT is done (60 min: 230 MB no longer held while decoding)
        px = None
        if n_proxy is not None:  # operators and network on the proxy; its motion is carried back below
            px, _ = load_or_build_proxy(sub_vertices, sub_triangles, n_proxy, cache_dir=cache_dir,
                                        use_cache=use_cache)
            timings["proxy"] = time.perf_counter() - t0
            sub_vertices, sub_triangles = px.vertices.astype(np.float32), px.triangles
        ops_np, _hit = load_or_compute(sub_vertices, sub_triangles, k=min(K_EIG, len(sub_vertices) - 1),
                                       cache_dir=cache_dir, use_cache=use_cache)
        ops = SpectralOperators.from_numpy(ops_np.mass, ops_np.evals, ops_np.evecs, ops_np.grad_x, ops_np.grad_y)
        timings["operators"] = time.perf_counter() - t0
        report.stage("network")
        latent = latent_future.result()  # re-raises HuBERT's error (e.g. audio too short)
        report.stage("network", 0.1)

        def on_chunk(done: int, total: int) -> None:
            report.stage("network", 0.1 + 0.9 * done / total)

        if sink is None:
            disp = model.displacements(torch.from_numpy(sub_vertices), latent, ops, on_chunk=on_chunk,
                                       pool=pool, workers=workers).numpy()  # (T, V', 3)
        else:
            n_frames = int(latent.shape[0])
            sink.begin(n_frames, len(vertices))
            finish = (_direct_finish(vertices, sub_vertices, sub, transform) if px is None
                      else _ProxyCarry(px, vertices, sub.moving, transform, strength, weights))
            stream = _Streamer(sink, finish, n_frames, sub_vertices.shape, motion.timing_only(),
                               None if px is not None else _scale(strength, weights, moving), len(vertices))
            model.displacements(torch.from_numpy(sub_vertices), latent, ops, on_chunk=on_chunk,
                                pool=pool, workers=workers, sink=stream)
            stream.close()
            if px is not None:  # carried run by run while the network ran: part of "network"'s wall time
                timings["transfer"] = stream.finish_s
    # HuBERT overlapped the operators: "network" is the time the network added beyond them, so
    # operators + network is the wall time of the two stages together.
    timings["network"] = time.perf_counter() - t0 - timings["operators"]
    info = dict(timings=timings, warnings=warnings, alignment=fit, lip_line=lip_line, scale=float(transform.scale),
                proxy_vertices=None if px is None else len(px.vertices), n_vertices=len(vertices), left_out=left_out,
                transform=transform, network_region=weights)
    if sink is not None:  # (with a proxy, "network" includes carrying the motion to every vertex)
        return Animation(frames=None, fps=fps, n_frames=n_frames, **info)
    if px is not None:
        t0 = time.perf_counter()
        # smoothing, offset and blending act on each vertex's track linearly, so on the proxy's as well
        disp = apply_motion(disp, motion.timing_only())
        frames = _through_proxy(px, disp, vertices, sub.moving, transform, strength, weights, workers)
        timings["transfer"] = time.perf_counter() - t0
        return Animation(frames=frames, fps=fps, n_frames=len(frames), **info)

    scale = _scale(strength, weights, moving)
    if scale is not None:
        disp *= scale
    moved = apply_motion(disp, motion.timing_only())  # the defaults return disp itself
    frames = _direct_finish(vertices, sub_vertices, sub, transform)(moved)
    return Animation(frames=np.ascontiguousarray(frames, dtype=np.float32), fps=fps, n_frames=len(frames), **info)


def _surely_held_bytes(n_frames: float, n_vertices: int, frames_held: bool) -> int:
    """Bytes a job holds at once at the least: HuBERT's hidden states (T, 768) float32, and the (T, V, 3)
    float32 frames when they are returned rather than streamed (more goes on top: a lower bound)."""
    t = int(n_frames) + 1
    return 4 * t * (768 + (3 * n_vertices if frames_held else 0))


@contextlib.contextmanager
def _stop_on_error(stop: threading.Event) -> Iterator[None]:
    try:
        yield
    except BaseException:
        stop.set()
        raise


def _scale(strength: float, weights: np.ndarray | None, moving: np.ndarray) -> np.float32 | np.ndarray | None:
    """What the sub-mesh's displacements are multiplied by; None for 1 (x * 1 is exact: the pass is skipped)."""
    if weights is None and strength == 1.0:
        return None
    return np.float32(strength) if weights is None else (strength * weights[moving]).astype(np.float32)[:, None]


def _direct_finish(vertices: np.ndarray, sub_vertices: np.ndarray, sub, transform: Similarity
                   ) -> Callable[[np.ndarray], np.ndarray]:
    """Displacements (N, V', 3) of the sub-mesh in the network's space (modified) → (N, V, 3) positions
    in the caller's space, frame by frame."""
    def finish(moved: np.ndarray) -> np.ndarray:
        moved += sub_vertices[None]
        if not transform.is_identity:
            moved = transform.from_network(moved).astype(np.float32)
        if sub.everything:
            return moved
        # the still vertices keep the caller's own coordinates, not a round trip through the network's space
        frames = np.broadcast_to(vertices.astype(np.float32), (moved.shape[0],) + vertices.shape).copy()
        frames[:, sub.moving] = moved
        return frames

    return finish


class _Streamer:
    """The decoder's chunks (any order, any thread) → scaled, in order → motion controls → positions → sink.

    Chunks are put in order under a lock (two decoder threads finish out of order by a chunk or so);
    only the chunks that arrived ahead of their turn, and MotionStream's window, are held.
    """

    def __init__(self, sink: FrameSink, finish: Callable[[np.ndarray], np.ndarray], n_frames: int,
                 frame_shape: tuple[int, ...], controls: MotionControls, scale, n_vertices: int) -> None:
        self.sink = sink
        self.finish = finish
        self.scale = scale
        self.run = max(1, SINK_RUN_BYTES // (12 * max(1, n_vertices)))
        self.motion = MotionStream(controls, n_frames, frame_shape, self._emit, min_run=min(64, self.run))
        self.lock = threading.Lock()
        self.pending: dict[int, np.ndarray] = {}
        self.next = 0
        self.finish_s = 0.0  # seconds spent in `finish`

    def __call__(self, start: int, part: torch.Tensor) -> None:
        disp = part.numpy()
        if self.scale is not None:
            disp *= self.scale
        with self.lock:
            self.pending[start] = disp
            while self.next in self.pending:
                chunk = self.pending.pop(self.next)
                self.next += len(chunk)
                self.motion.push(chunk)

    def _emit(self, start: int, disp: np.ndarray) -> None:
        for a in range(0, len(disp), self.run):
            t0 = time.perf_counter()
            frames = self.finish(disp[a:a + self.run])
            self.finish_s += time.perf_counter() - t0
            self.sink.write(start + a, frames)

    def close(self) -> None:
        self.motion.close()


class _ProxyCarry:
    """The proxy's displacements (N, P, 3) in the network's space → (N, V, 3) positions in the caller's
    space, frame by frame: each vertex plus the proxy's motion carried to it (the transfer matrix
    scaled by strength and region weights). A similarity maps a displacement by its linear part
    alone. Still vertices (outside the sub-mesh, far from the proxy) keep the caller's own
    coordinates exactly."""

    def __init__(self, px: Proxy, vertices: np.ndarray, moving: np.ndarray, transform: Similarity,
                 strength: float, weights: np.ndarray | None) -> None:
        scale = np.full(len(px.transfer.indptr) - 1, strength) if weights is None else strength * weights[moving]
        transfer = (scipy.sparse.diags(scale) @ px.transfer).tocsr()
        if not moving.all():  # rows of the sub-mesh → rows of the whole mesh; the others stay empty
            embed = scipy.sparse.csr_matrix((np.ones(int(moving.sum())), (np.flatnonzero(moving),
                                             np.arange(int(moving.sum())))), shape=(len(moving), int(moving.sum())))
            transfer = (embed @ transfer).tocsr()
        self.transfer = transfer.astype(np.float32)
        self.rest = vertices.astype(np.float32)
        self.transform = transform

    def linear(self, disp: np.ndarray) -> np.ndarray:
        """Displacements in the network's space → in the caller's (the identity: `disp` itself)."""
        if self.transform.is_identity:
            return disp
        t = self.transform
        return (t.from_network(disp) - t.from_network(np.zeros((1, 3)))).astype(np.float32)

    def fill(self, disp: np.ndarray, frames: np.ndarray, lo: int, hi: int) -> None:
        """frames[t] = rest + carried disp[t] for t in [lo, hi); `disp` from `linear`."""
        for t in range(lo, hi):
            np.add(self.rest, self.transfer @ disp[t], out=frames[t])

    def __call__(self, disp: np.ndarray) -> np.ndarray:
        disp = self.linear(disp)
        frames = np.empty((disp.shape[0],) + self.rest.shape, dtype=np.float32)
        self.fill(disp, frames, 0, len(disp))
        return frames


def _through_proxy(px: Proxy, disp: np.ndarray, vertices: np.ndarray, moving: np.ndarray, transform: Similarity,
                   strength: float, weights: np.ndarray | None, workers: int) -> np.ndarray:
    """(T, V, 3) float32 positions in the caller's space from the proxy's displacements (T, P, 3)
    (`_ProxyCarry`). Frames are filled in place, a chunk per thread, in ordinary pages
    (proxy.small_pages: 1.28M vertices × 149 frames is 2.3 GB touched once).
    """
    carry = _ProxyCarry(px, vertices, moving, transform, strength, weights)
    disp = carry.linear(disp)
    bounds = np.linspace(0, disp.shape[0], max(1, min(workers, disp.shape[0])) + 1).astype(int)
    with small_pages(), ThreadPoolExecutor(max_workers=len(bounds) - 1) as pool:
        frames = np.empty((disp.shape[0],) + carry.rest.shape, dtype=np.float32)  # the only (T, V, 3) array
        for f in [pool.submit(carry.fill, disp, frames, lo, hi) for lo, hi in zip(bounds[:-1], bounds[1:])]:
            f.result()
    return frames

"""The whole animation job: checkpoint, audio, operators, network — with timings, progress, cancel.

Callers (the CLI, the Blender worker, batch scripts) hand over plain arrays in their own vertex
order and space; this module maps them into the network's space, runs the network on the
animated sub-mesh only (region.py: the region's vertices that are in a face; every other vertex
stays exactly where it was), scales the displacements, and maps the result back.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import scipy.sparse
import torch

from .alignment import HeadFit, Similarity, closed_mouth_lip_line, resolve_alignment
from .audio import MODEL_RATE, Waveform, load_audio
from .diffusion_net import SpectralOperators
from .errors import AudioError, CancelledError
from .meshio import validate_mesh
from .model import ScanTalk
from .motion import MotionControls, apply_motion
from .opcache import load_or_compute
from .proxy import Proxy, proxy_size, small_pages
from .proxy import load_or_build as load_or_build_proxy
from .region import check_strength, region_weights, submesh
from .styles import canonical_style, style_fps

ProgressFn = Callable[[str, float], None]
CancelFn = Callable[[], bool]

K_EIG = 128
MIN_SAMPLES = 400  # HuBERT's conv stack needs 25 ms for a single 50 Hz feature

# Share of the job each stage reports, so a progress bar moves evenly.
_STAGE_SPAN = {"audio": (0.0, 0.02), "load": (0.02, 0.12), "operators": (0.12, 0.25), "network": (0.25, 1.0)}


@dataclass
class Animation:
    """Result of one run: absolute positions per frame, in the caller's vertex order and space."""

    frames: np.ndarray  # (T, V, 3) float32
    fps: int
    timings: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    alignment: HeadFit | None = None  # the fit, when align was "auto"
    lip_line: np.ndarray | None = None  # closed mouth: indices of the lip-line vertices (caller's order)
    proxy_vertices: int | None = None  # the network ran on a proxy of this many vertices (proxy.py)
    scale: float = 1.0  # network metres per caller unit (the alignment's scale): caller error * scale = metres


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

    def stage(self, name: str, within: float = 0.0) -> None:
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
            proxy: str | int | None = "auto", motion: MotionControls | None = None) -> Animation:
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
    """
    report = _Reporter(progress, should_cancel)
    timings: dict[str, float] = {}
    warnings: list[str] = []
    mesh = validate_mesh(vertices, triangles)
    vertices, triangles = mesh.vertices, mesh.triangles
    weights = None if region is None else region_weights(region, len(vertices))
    if motion is None:
        motion = MotionControls(strength=check_strength(strength))
    elif check_strength(strength) != 1.0 and strength != motion.strength:
        raise ValueError("give the strength either as strength= or in motion=, not two different values")
    strength = motion.strength
    sub = submesh(triangles, len(vertices), weights)
    n_proxy = proxy_size(proxy, int(sub.moving.sum()))
    # "auto" fits the region only; a mesh it cannot place raises AlignmentError before any compute
    transform, fit = resolve_alignment(align, vertices, triangles, weights)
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
    model = load_model(checkpoint_path)
    warnings.extend(model.warnings)
    timings["load"] = time.perf_counter() - t0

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
    with _single_threaded_torch(), ThreadPoolExecutor(max_workers=workers) as pool:
        # HuBERT runs on a pool thread while this thread computes the mesh operators.
        t0 = time.perf_counter()
        latent_future = pool.submit(model.audio_latent, torch.from_numpy(wave), fps)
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

        disp = model.displacements(torch.from_numpy(sub_vertices), latent, ops, on_chunk=on_chunk,
                                   pool=pool, workers=workers).numpy()  # (T, V', 3)
    # HuBERT overlapped the operators: "network" is the time the network added beyond them, so
    # operators + network is the wall time of the two stages together.
    timings["network"] = time.perf_counter() - t0 - timings["operators"]
    if px is not None:
        t0 = time.perf_counter()
        # smoothing, offset and blending act on each vertex's track linearly, so on the proxy's as well
        disp = apply_motion(disp, motion.timing_only())
        frames = _through_proxy(px, disp, vertices, sub.moving, transform, strength, weights, workers)
        timings["transfer"] = time.perf_counter() - t0
        return Animation(frames=frames, fps=fps, timings=timings, warnings=warnings, alignment=fit,
                         lip_line=lip_line, proxy_vertices=len(px.vertices), scale=float(transform.scale))

    scale = np.float32(strength) if weights is None else (strength * weights[moving]).astype(np.float32)[:, None]
    if weights is not None or strength != 1.0:  # x * 1 is exact; skip the pass in the common case
        disp *= scale
    moved = apply_motion(disp, motion.timing_only())  # the defaults return disp itself
    moved += sub_vertices[None]
    if not transform.is_identity:
        moved = transform.from_network(moved).astype(np.float32)
    if sub.everything:
        frames = moved
    else:  # the still vertices keep the caller's own coordinates, not a round trip through the network's space
        frames = np.broadcast_to(vertices.astype(np.float32), (disp.shape[0],) + vertices.shape).copy()
        frames[:, moving] = moved
    return Animation(frames=np.ascontiguousarray(frames, dtype=np.float32), fps=fps,
                     timings=timings, warnings=warnings, alignment=fit, lip_line=lip_line,
                     scale=float(transform.scale))


def _through_proxy(px: Proxy, disp: np.ndarray, vertices: np.ndarray, moving: np.ndarray, transform: Similarity,
                   strength: float, weights: np.ndarray | None, workers: int) -> np.ndarray:
    """(T, V, 3) float32 positions in the caller's space: each vertex plus the proxy's motion carried to it.

    disp (T, P, 3) float32 is the proxy's displacement in the network's space; a similarity maps a
    displacement by its linear part alone. Still vertices (outside the sub-mesh, far from the proxy)
    keep the caller's own coordinates exactly. Frames are filled in place, a chunk per thread, in
    ordinary pages (proxy.small_pages: 1.28M vertices × 149 frames is 2.3 GB touched once).
    """
    if not transform.is_identity:
        disp = (transform.from_network(disp) - transform.from_network(np.zeros((1, 3)))).astype(np.float32)
    scale = np.full(len(px.transfer.indptr) - 1, strength) if weights is None else strength * weights[moving]
    transfer = (scipy.sparse.diags(scale) @ px.transfer).tocsr()
    if not moving.all():  # rows of the sub-mesh → rows of the whole mesh; the others stay empty
        embed = scipy.sparse.csr_matrix((np.ones(int(moving.sum())), (np.flatnonzero(moving),
                                         np.arange(int(moving.sum())))), shape=(len(moving), int(moving.sum())))
        transfer = (embed @ transfer).tocsr()
    transfer = transfer.astype(np.float32)
    rest = vertices.astype(np.float32)

    def fill(lo: int, hi: int) -> None:
        for t in range(lo, hi):
            np.add(rest, transfer @ disp[t], out=frames[t])

    bounds = np.linspace(0, disp.shape[0], max(1, min(workers, disp.shape[0])) + 1).astype(int)
    with small_pages(), ThreadPoolExecutor(max_workers=len(bounds) - 1) as pool:
        frames = np.empty((disp.shape[0],) + rest.shape, dtype=np.float32)  # the only (T, V, 3) array
        for f in [pool.submit(fill, lo, hi) for lo, hi in zip(bounds[:-1], bounds[1:])]:
            f.result()
    return frames

"""Child-process entry used by the Blender add-on: `python -m scantalk_addon.worker JOB.json`.

Blender starts this with its own interpreter (`sys.executable`) so that torch is loaded here and
never in Blender's process: a crash or out-of-memory here cannot take down Blender and the
artist's unsaved work, and the memory is given back when the process exits.

Job file (JSON object; paths absolute):
    protocol       1
    vertices       .npy (V, 3) float32, the object's local coordinates
    triangles      .npy (F, 3) int, from `mesh.loop_triangles`
    audio, checkpoint, output (.pc2)
    audio_samples  .npy float32 (N,) or (N, C) decoded by Blender (`aud`), with audio_rate (Hz): used
                   instead of the "audio" file when present (then "audio" only names it in messages)
    style          "vocaset" | "multiface" | "biwi"
    align          "none" | "blender" | "auto", or {"matrix": [[4 floats] x 4]} (row-major, the vertices'
                   coordinates -> the network's space: a manual alignment, e.g. from an Empty in Blender)
    region         .npy (V,) float32 per-vertex weights in [0, 1] (optional: only these vertices move)
    strength       0..2, scales the whole motion (optional, default 1)
    proxy_vertices N: above N animated vertices the network runs on a proxy (proxy.py); 0 = off (optional,
                   default "auto" = 30000)
    smoothing, offset, blend_frames
                   motion controls (optional, default 0; motion.MotionControls): temporal smoothing
                   width in frames, shift in whole frames (negative = earlier), ease in/out frames
    output_format  "pc2" (default) or "compact": write "output" as an .npz of K basis shapes and
                   weights (formats.compact_files.save_npz: basis (K,V,3), weights (T,K) in [0, 1], offset (V,3)
                   (weight 1), fps, k, max_error, rms_error, max_error_m; no pickle) instead of the PC2
    compact_max_k, compact_max_error
                   the compact output's key cap (default 64) and max error in network metres (2e-4)
    cache_dir      operator cache directory or null (engine default)
    threads        CPU threads the engine uses (pipeline.animate threads=), 0 = torch's default
    cancel_file    path; when it exists the run stops at the next check (optional)
    output_format "rig", task "solve", rig_*, keep_residual
                   the character's own shape keys (issue 19): worker/rig.py says what they hold
    task "make_rig", rig_auto, made_keys
                   the ARKit keys made for the mesh (issue 25): task "make_rig" makes them only (vertices,
                   triangles, align, region, output); "rig_auto": true with output_format "rig" makes them
                   first and solves onto them; either writes them to "made_keys" / "output" as
                   worker/madekeys.py's .npz and says so in the "done" message's "made_keys"

Protocol: one JSON object per line on stdout (anything else the libraries print goes to stderr):
    {"type": "progress", "stage": "network", "fraction": 0.42}
    {"type": "done", "frames": T, "vertices": V, "fps": 30, "output": path, "timings": {...}, "warnings": [...],
     "alignment": HeadFit.to_json() for "auto" else null, "lip_line": [vertex indices] of a closed mouth or null,
     "compact": {"k", "max_error", "rms_error" (local units), "max_error_m", "target_m", "capped"} or null}
    {"type": "cancelled"}                                        exit code 3
    {"type": "error", "kind": "AudioError", "message": "..."}     exit code 2 (ScanTalkError, message verbatim)
    {"type": "error", "kind": "InternalError", "message": "..."}  exit code 1 (a bug; traceback on stderr)
    {"type": "error", "kind": "OutOfMemoryError", "message": "out of memory ..."}  exit code 1 (errors.user_error:
                   a failed allocation in any library; the one-line message says how much and what to change)

Warm mode, `python -m scantalk_addon.worker --serve [--idle-timeout S]` (jobs.WarmWorker): one
process serves many jobs, one at a time, so torch stays imported, the checkpoint stays loaded
(pipeline.load_model) and the operators of recent meshes stay in memory (opcache.keep_in_memory).
It writes {"type": "ready", "pid": P}, then reads one JSON object per line on stdin:
    {"type": "job", "file": JOB.json, "idle_timeout": S}   run it: "started", progress, then one
                                                          terminal line ("done" / "cancelled" / "error")
    {"type": "preload", "checkpoint": path or null}       import the engine (torch) and load the
                                                          checkpoint ahead of a job: {"type": "preloaded"}
    {"type": "quit"}                                      exit 0
A cancelled job or a ScanTalkError leaves the process serving; after an InternalError or an
OutOfMemoryError it exits with that code (its state is not to be trusted), and the next job starts a
fresh one. It also exits, with {"type": "bye", "reason": ...}, when stdin closes, when its parent
goes away, or after `idle_timeout` seconds without a job (0: no limit).
"""

from __future__ import annotations

import json
import os
import queue
import sys
import threading
import time
import traceback
import warnings
from pathlib import Path
from typing import IO, Any

from ..errors import CancelledError, OutOfMemoryError, ScanTalkError, user_error

PROTOCOL = 1
EXIT_OK, EXIT_INTERNAL, EXIT_USER_ERROR, EXIT_CANCELLED = 0, 1, 2, 3
_REQUIRED = ("vertices", "triangles", "audio", "checkpoint", "output", "style", "align")


class JobFileError(ScanTalkError):
    """The job file is missing or malformed (a bug in the caller, reported like a user error)."""


def _protocol_stream() -> IO[str]:
    """A private copy of stdout for protocol lines; fd 1 is pointed at stderr.

    torch and friends may print to stdout; that must not be mistaken for protocol lines.
    """
    sys.stdout.flush()
    proto_fd = os.dup(1)
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    return os.fdopen(proto_fd, "w", buffering=1, encoding="utf-8")


class Emitter:
    """Writes protocol lines; one JSON object per line, flushed at once."""

    def __init__(self, stream: IO[str]) -> None:
        self._stream = stream
        self._last_progress = (None, -1.0, 0.0)

    def send(self, **msg: Any) -> None:
        self._stream.write(json.dumps(msg) + "\n")
        self._stream.flush()

    def progress(self, stage: str, fraction: float) -> None:
        # Throttle: at most ~20 lines a second unless the stage changes.
        now = time.monotonic()
        last_stage, last_frac, last_t = self._last_progress
        if stage == last_stage and now - last_t < 0.05 and fraction < 1.0:
            return
        self._last_progress = (stage, fraction, now)
        self.send(type="progress", stage=stage, fraction=round(float(fraction), 4))

    def reset(self) -> None:
        """Forget the progress throttle's state (a warm worker's next job)."""
        self._last_progress = (None, -1.0, 0.0)


def read_job(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Load and check a job file; raises JobFileError naming what is wrong."""
    p = Path(path)
    try:
        job = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise JobFileError(f"job file not found: {p}") from None
    except (OSError, ValueError) as exc:
        raise JobFileError(f"cannot read the job file {p}: {exc}") from exc
    if not isinstance(job, dict):
        raise JobFileError(f"job file {p} must hold a JSON object, not {type(job).__name__}")
    if job.get("protocol", PROTOCOL) != PROTOCOL:
        raise JobFileError(f"job file protocol {job.get('protocol')!r} is not supported (this worker speaks {PROTOCOL})")
    required = {"solve": ("vertices", "triangles", "motion", "output", "fps"),
                "make_rig": ("vertices", "triangles", "output", "align")}.get(job.get("task"), _REQUIRED)
    missing = [k for k in required if k not in job]
    if missing:
        raise JobFileError(f"job file {p} lacks {', '.join(missing)}")
    return job


def make_cancel_check(cancel_file: str | None):
    """should_cancel(): the cancel file exists, or the parent (Blender) has gone away."""
    parent = os.getppid()

    def should_cancel() -> bool:
        if cancel_file and os.path.exists(cancel_file):
            return True
        return os.getppid() != parent  # re-parented: Blender died, stop wasting the CPU

    return should_cancel


def job_alignment(align: Any) -> Any:
    """The job's "align" as pipeline.animate takes it: a mode name, or a Similarity for {"matrix": ...}."""
    if isinstance(align, str):
        return align
    if isinstance(align, dict) and "matrix" in align:
        from ..align.alignment import Similarity

        return Similarity.from_matrix(align["matrix"])
    raise JobFileError(f"the job's align must be a mode name or {{\"matrix\": [[4 floats] x 4]}}, not {align!r}")


def run_job(job: dict[str, Any], emit: Emitter) -> dict[str, Any]:
    """Run one job; returns the "done" message fields. Raises ScanTalkError on user errors."""
    t_imports = time.perf_counter()
    import numpy as np

    from ..formats.compact_files import save_npz
    from ..motion.compact import DEFAULT_MAX_ERROR_M, DEFAULT_MAX_K, check_settings, compact_animation
    from ..formats.frames import write_pc2
    from ..motion.controls import MotionControls
    from ..pipeline import animate  # torch, scipy: the bulk of the worker's start-up
    from ..mesh.region import load_region

    t_imports = time.perf_counter() - t_imports

    try:
        vertices = np.load(job["vertices"], allow_pickle=False)
        triangles = np.load(job["triangles"], allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise JobFileError(f"cannot read the mesh arrays of the job: {exc}") from exc
    region = load_region(job["region"], len(vertices)) if job.get("region") else None
    if job.get("task") == "solve":  # the rig solve of a given motion: no network (worker/rig.py)
        from .rig import run_solve_job

        return run_solve_job(job, region, job_alignment(job.get("align", "auto")))
    if job.get("task") == "make_rig":  # the ARKit keys only, no network (issue 25: worker/rig.py)
        from .rig import run_make_rig_job

        return run_make_rig_job(job, vertices, triangles, region, job_alignment(job["align"]), emit.progress,
                                make_cancel_check(job.get("cancel_file")))
    audio = job["audio"]
    if job.get("audio_samples"):
        from ..audio.waveform import Waveform

        try:
            audio = Waveform(np.load(job["audio_samples"], allow_pickle=False), int(job["audio_rate"]))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise JobFileError(f"cannot read the decoded audio of the job: {exc}") from exc
    output_format = job.get("output_format", "pc2")
    if output_format not in ("pc2", "compact", "rig"):
        raise JobFileError(f"the job's output_format must be \"pc2\", \"compact\" or \"rig\", not {output_format!r}")
    max_error, max_k = check_settings(job.get("compact_max_error", DEFAULT_MAX_ERROR_M),
                                      job.get("compact_max_k", DEFAULT_MAX_K))  # before minutes of compute
    motion = MotionControls(strength=job.get("strength", 1.0), smoothing=job.get("smoothing", 0.0),
                            offset=job.get("offset", 0), blend_frames=job.get("blend_frames", 0))
    should_cancel = make_cancel_check(job.get("cancel_file"))
    progress, align, made = emit.progress, job_alignment(job["align"]), None
    if output_format == "rig" and job.get("rig_auto"):  # issue 25: the object's ARKit keys made first
        from .rig import make_keys_first

        made, align, progress = make_keys_first(job, vertices, triangles, region, align, emit.progress, should_cancel)
    anim = animate(
        vertices,
        triangles,
        audio,
        job["checkpoint"],
        style=job["style"],
        align=align,
        region=region,
        motion=motion,
        proxy=job.get("proxy_vertices", "auto"),
        progress=progress,
        should_cancel=should_cancel,
        use_cache=bool(job.get("use_cache", True)),
        cache_dir=job.get("cache_dir"),
        threads=int(job.get("threads") or 0) or None,
    )
    if should_cancel():
        raise CancelledError("cancelled; nothing was written")
    liveliness = _liveliness(job, anim, vertices, audio)  # issue 20: jaw follow and the curves
    t0 = time.perf_counter()
    summary = None
    if output_format == "compact":
        with warnings.catch_warnings(record=True) as caught:  # the cap warning goes to the artist
            warnings.simplefilter("always", UserWarning)
            result = compact_animation(anim.frames, vertices, max_error=max_error, max_k=max_k, scale=anim.scale)
        anim.warnings.extend(str(w.message) for w in caught)
        timings_compact = time.perf_counter() - t0
        save_npz(job["output"], result, anim.fps)
        summary = result.summary()
    elif output_format == "rig":  # solved onto the object's own shape keys (worker/rig.py)
        from .rig import write_rig_output

        solve_region = anim.network_region if anim.network_region is not None else region  # inner shells out (issue 20)
        rig_out = write_rig_output(job, vertices, solve_region, anim.frames, anim.fps, anim.scale,
                                   made.rig if made is not None else None)
        anim.warnings.extend(rig_out["warnings"])
    else:
        write_pc2(job["output"], anim.frames)
    timings = dict(anim.timings)
    if summary is not None:
        timings["compact"] = timings_compact
    timings["write"] = time.perf_counter() - t0
    timings["imports"] = t_imports
    return {
        "frames": int(anim.frames.shape[0]),
        "vertices": int(anim.frames.shape[1]),
        "fps": int(anim.fps),
        "output": str(job["output"]),
        "timings": timings,
        "warnings": list(anim.warnings),
        "alignment": anim.alignment.to_json() if anim.alignment is not None else (
            made.alignment if made is not None else None),
        "lip_line": [int(i) for i in anim.lip_line] if anim.lip_line is not None else None,
        "compact": summary,
        "liveliness": liveliness,
        "left_out": anim.left_out,
        "rig": rig_out["summary"] if output_format == "rig" else None,
        "made_keys": made.summary if made is not None else None,
    }


def _liveliness(job: dict[str, Any], anim: Any, vertices: Any, audio: Any) -> dict[str, Any] | None:
    """Issue 20: the job's "jaw_follow" (.npy of vertex indices) carried by the jaw fitted from the result's chin,
    in place; the blink, gaze and head curves for the job's "liveliness" settings (None when none is asked)."""
    import numpy as np

    from ..live.job import curves_for_job, jaw_followed

    if job.get("jaw_follow"):
        try:
            followed = np.load(job["jaw_follow"], allow_pickle=False).astype(np.int64)
        except (OSError, ValueError) as exc:
            raise JobFileError(f"cannot read the jaw-follow vertices of the job: {exc}") from exc
        anim.frames = jaw_followed(anim.frames, vertices, followed, anim.transform)
    spec = job.get("liveliness")
    if not spec:
        return None
    from ..audio.waveform import MODEL_RATE, load_audio

    return curves_for_job(spec, int(anim.frames.shape[0]), float(anim.fps), load_audio(audio), MODEL_RATE)


def _run_one(job_file: str, emit: Emitter, t_start: float, **started: Any) -> int:
    """Read, run and answer one job file; the exit code the one-shot worker would return."""
    try:
        job = read_job(job_file)
        emit.send(type="started", pid=os.getpid(), **started)
        from ..mesh.headroom import take_blas_buffers  # before the job's first BLAS call (the rig solve too)

        take_blas_buffers()
        result = run_job(job, emit)
        result["timings"]["worker_total"] = time.perf_counter() - t_start
        emit.send(type="done", **result)
        return EXIT_OK
    except CancelledError as exc:
        emit.send(type="cancelled", message=str(exc))
        return EXIT_CANCELLED
    except Exception as exc:  # a user error, a failed allocation (any library, any thread), or a bug
        shown = user_error(exc)
        if isinstance(shown, OutOfMemoryError):  # Blender shows it; this process exits (its memory goes back)
            emit.send(type="error", kind="OutOfMemoryError", message=str(shown))
            return EXIT_INTERNAL
        if shown is not None:
            emit.send(type="error", kind=type(shown).__name__, message=str(shown))
            return EXIT_USER_ERROR
        traceback.print_exc(file=sys.stderr)
        emit.send(type="error", kind="InternalError",
                  message=f"internal error in the ScanTalk worker: {type(exc).__name__}: {exc} "
                          "(the traceback is in Blender's system console)")
        return EXIT_INTERNAL


#: Operator sets a warm worker keeps in memory (bytes, most recently used first; disk cache as well).
WARM_OPERATOR_MEMORY = 512 * 2**20
_PARENT_POLL_S = 1.0


def _stdin_lines(stream: IO[str]) -> "queue.Queue[str | None]":
    """Lines of `stream` on a queue (None at end of file), read on a daemon thread: a timed get()
    works on every platform, unlike select() on a pipe."""
    q: "queue.Queue[str | None]" = queue.Queue()

    def pump() -> None:
        try:
            for line in stream:
                q.put(line)
        except (OSError, ValueError):
            pass
        q.put(None)

    threading.Thread(target=pump, name="scantalk-worker-stdin", daemon=True).start()
    return q


def serve(emit: Emitter, stdin: IO[str], idle_timeout: float = 0.0) -> int:
    """Serve jobs from `stdin` until it closes, the parent goes away, "quit" or the idle timeout."""
    from ..mesh.opcache import keep_in_memory

    keep_in_memory(WARM_OPERATOR_MEMORY)
    parent = os.getppid()
    lines = _stdin_lines(stdin)
    emit.send(type="ready", pid=os.getpid(), protocol=PROTOCOL)
    served = 0
    idle_since = time.monotonic()
    while True:
        wait = _PARENT_POLL_S
        if idle_timeout > 0:
            left = idle_since + idle_timeout - time.monotonic()
            if left <= 0:
                emit.send(type="bye", reason="idle", jobs=served)
                return EXIT_OK
            wait = min(wait, left)
        try:
            line = lines.get(timeout=wait)
        except queue.Empty:
            if os.getppid() != parent:
                return EXIT_OK  # re-parented: Blender died; nobody reads what we would write
            continue
        if line is None:
            return EXIT_OK  # stdin closed: the parent let go of us (or died)
        if not line.strip():
            continue
        try:
            msg = json.loads(line)
            if not isinstance(msg, dict):
                raise ValueError("not a JSON object")
        except ValueError as exc:
            emit.send(type="error", kind="JobFileError", message=f"bad request to the warm worker: {exc}")
            continue
        if msg.get("type") == "quit":
            emit.send(type="bye", reason="quit", jobs=served)
            return EXIT_OK
        if msg.get("type") == "preload":
            emit.send(type="preloaded", **_preload(msg.get("checkpoint")))
            idle_since = time.monotonic()
            continue
        if msg.get("type") != "job" or not isinstance(msg.get("file"), str):
            emit.send(type="error", kind="JobFileError",
                      message=f"bad request to the warm worker: {msg!r} (expected type job with a file)")
            continue
        if isinstance(msg.get("idle_timeout"), (int, float)):
            idle_timeout = max(0.0, float(msg["idle_timeout"]))
        served += 1
        emit.reset()
        code = _run_one(msg["file"], emit, time.perf_counter(), warm=served > 1, jobs=served)
        if code == EXIT_INTERNAL:
            return code  # a bug or out of memory: this process's state is not to be trusted
        idle_since = time.monotonic()


def _preload(checkpoint: Any) -> dict[str, Any]:
    """Import what a job needs and load `checkpoint` (cached by pipeline.load_model); a checkpoint
    that fails to load is left for the job to report."""
    t0 = time.perf_counter()
    import scipy.io.wavfile  # noqa: F401 - audio.py imports these at first use (resampling: ~0.9 s)
    import scipy.signal  # noqa: F401

    from ..pipeline import load_model  # torch, scipy: the bulk of the start-up

    out: dict[str, Any] = {"imports": time.perf_counter() - t0, "checkpoint": None}
    if isinstance(checkpoint, str) and checkpoint:
        try:
            load_model(checkpoint)
            out["checkpoint"] = checkpoint
        except Exception as exc:  # noqa: BLE001 - the job that uses it gets the real error
            print(f"ScanTalk warm worker: the checkpoint was not preloaded: {exc}", file=sys.stderr)
    out["seconds"] = time.perf_counter() - t0
    return out


def _parse_serve(args: list[str]) -> float:
    """The --idle-timeout of `--serve [--idle-timeout S]`; raises JobFileError on anything else."""
    usage = "usage: python -m scantalk_addon.worker JOB.json | --serve [--idle-timeout SECONDS]"
    rest = args[1:]
    if not rest:
        return 0.0
    if len(rest) == 2 and rest[0] == "--idle-timeout":
        try:
            return max(0.0, float(rest[1]))
        except ValueError:
            pass
    raise JobFileError(usage)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    emit = Emitter(_protocol_stream())
    t_start = time.perf_counter()
    if args[:1] == ["--serve"]:
        try:
            idle_timeout = _parse_serve(args)
        except JobFileError as exc:
            emit.send(type="error", kind=type(exc).__name__, message=str(exc))
            return EXIT_USER_ERROR
        code = serve(emit, sys.stdin, idle_timeout)
        sys.stderr.flush()
        os._exit(code)  # nothing left to tidy (outputs are complete files); tearing torch down takes ~1 s
    if len(args) != 1:
        emit.send(type="error", kind="JobFileError",
                  message="usage: python -m scantalk_addon.worker JOB.json | --serve [--idle-timeout SECONDS]")
        return EXIT_USER_ERROR
    return _run_one(args[0], emit, t_start)


if __name__ == "__main__":
    sys.exit(main())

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
    cache_dir      operator cache directory or null (engine default)
    threads        CPU threads the engine uses (pipeline.animate threads=), 0 = torch's default
    cancel_file    path; when it exists the run stops at the next check (optional)

Protocol: one JSON object per line on stdout (anything else the libraries print goes to stderr):
    {"type": "progress", "stage": "network", "fraction": 0.42}
    {"type": "done", "frames": T, "vertices": V, "fps": 30, "output": path, "timings": {...}, "warnings": [...],
     "alignment": HeadFit.to_json() for "auto" else null, "lip_line": [vertex indices] of a closed mouth or null}
    {"type": "cancelled"}                                        exit code 3
    {"type": "error", "kind": "AudioError", "message": "..."}     exit code 2 (ScanTalkError, message verbatim)
    {"type": "error", "kind": "InternalError", "message": "..."}  exit code 1 (a bug; traceback on stderr)
"""

from __future__ import annotations

import json
import os
import sys
import time
import traceback
from pathlib import Path
from typing import IO, Any

from .errors import CancelledError, ScanTalkError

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
    missing = [k for k in _REQUIRED if k not in job]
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
        from .alignment import Similarity

        return Similarity.from_matrix(align["matrix"])
    raise JobFileError(f"the job's align must be a mode name or {{\"matrix\": [[4 floats] x 4]}}, not {align!r}")


def run_job(job: dict[str, Any], emit: Emitter) -> dict[str, Any]:
    """Run one job; returns the "done" message fields. Raises ScanTalkError on user errors."""
    t_imports = time.perf_counter()
    import numpy as np

    from .formats import write_pc2
    from .pipeline import animate  # torch, scipy: the bulk of the worker's start-up
    from .region import load_region

    t_imports = time.perf_counter() - t_imports

    try:
        vertices = np.load(job["vertices"], allow_pickle=False)
        triangles = np.load(job["triangles"], allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise JobFileError(f"cannot read the mesh arrays of the job: {exc}") from exc
    region = load_region(job["region"], len(vertices)) if job.get("region") else None
    audio = job["audio"]
    if job.get("audio_samples"):
        from .audio import Waveform

        try:
            audio = Waveform(np.load(job["audio_samples"], allow_pickle=False), int(job["audio_rate"]))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise JobFileError(f"cannot read the decoded audio of the job: {exc}") from exc
    should_cancel = make_cancel_check(job.get("cancel_file"))
    anim = animate(
        vertices,
        triangles,
        audio,
        job["checkpoint"],
        style=job["style"],
        align=job_alignment(job["align"]),
        region=region,
        strength=job.get("strength", 1.0),
        proxy=job.get("proxy_vertices", "auto"),
        progress=emit.progress,
        should_cancel=should_cancel,
        use_cache=bool(job.get("use_cache", True)),
        cache_dir=job.get("cache_dir"),
        threads=int(job.get("threads") or 0) or None,
    )
    if should_cancel():
        raise CancelledError("cancelled; nothing was written")
    t0 = time.perf_counter()
    write_pc2(job["output"], anim.frames)
    timings = dict(anim.timings)
    timings["write"] = time.perf_counter() - t0
    timings["imports"] = t_imports
    return {
        "frames": int(anim.frames.shape[0]),
        "vertices": int(anim.frames.shape[1]),
        "fps": int(anim.fps),
        "output": str(job["output"]),
        "timings": timings,
        "warnings": list(anim.warnings),
        "alignment": anim.alignment.to_json() if anim.alignment is not None else None,
        "lip_line": [int(i) for i in anim.lip_line] if anim.lip_line is not None else None,
    }


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    emit = Emitter(_protocol_stream())
    t_start = time.perf_counter()
    try:
        if len(args) != 1:
            raise JobFileError("usage: python -m scantalk_addon.worker JOB.json")
        job = read_job(args[0])
        emit.send(type="started", pid=os.getpid())
        result = run_job(job, emit)
        result["timings"]["worker_total"] = time.perf_counter() - t_start
        emit.send(type="done", **result)
        return EXIT_OK
    except CancelledError as exc:
        emit.send(type="cancelled", message=str(exc))
        return EXIT_CANCELLED
    except ScanTalkError as exc:
        emit.send(type="error", kind=type(exc).__name__, message=str(exc))
        return EXIT_USER_ERROR
    except MemoryError:
        emit.send(type="error", kind="MemoryError",
                  message="the ScanTalk worker ran out of memory; close other programs or use a lighter mesh")
        return EXIT_INTERNAL
    except Exception as exc:  # a bug: keep the traceback for the console, send a summary
        traceback.print_exc(file=sys.stderr)
        emit.send(type="error", kind="InternalError",
                  message=f"internal error in the ScanTalk worker: {type(exc).__name__}: {exc} "
                          "(the traceback is in Blender's system console)")
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())

"""One batch row on a Dask worker: animate it exactly as `animate` would, write the output, record it.

Runs in the worker's long-lived process, so the checkpoint is loaded once per process
(`pipeline.load_model` keeps it) and a mesh's operators come from the on-disk cache (`opcache`,
keyed by content hash; the workers of one machine share the user cache, a cluster's share the
folder $SCANTALK_CACHE_DIR names on them) after the first row on that mesh. A user error (missing or
corrupt file, a mesh `--align auto` cannot place) or an out-of-memory comes back as a failed `Result`,
not as an exception: it would fail the same way on any worker, so Dask must not retry it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from .allocator import keep_freed_memory
from .plan import Task, write_record
from ..errors import user_error


@dataclass
class Result:
    """What the client learns about one row (small: the frames stay on disk)."""

    id: str
    status: str  # "done" | "skipped" (done by an earlier run) | "failed" | "pending" (interrupted)
    error: str | None = None
    output: str = ""
    frames: int = 0
    fps: int = 0
    seconds: dict[str, float] = field(default_factory=dict)  # wall, audio, load, operators, network, write
    worker: str = ""
    warnings: list[str] = field(default_factory=list)


def _worker_address() -> str:
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except (ImportError, ValueError):
        return "local"


def one_line(msg: object) -> str:
    return " ".join(str(msg).split())


def run_task(task: Task) -> Result:
    """Animate one row and write its output and record (both atomically)."""
    from ..formats.frames import write_output
    from ..mesh.meshio import load_mesh
    from ..pipeline import animate  # imports torch: once per worker process

    t0 = time.perf_counter()
    keep_freed_memory()  # a Dask worker's allocator unmaps every freed buffer (allocator.py)
    worker = _worker_address()
    try:
        mesh = load_mesh(task.mesh)
        followed = None
        if task.live.get("jaw_follow"):  # the one liveliness part a vertex cache carries (plan.py checked)
            from ..live.options import jaw_followed, load_followed

            followed = load_followed(task.live["jaw_follow"], len(mesh.vertices))
        anim = animate(mesh.vertices, mesh.triangles, task.audio, task.checkpoint, style=task.style,
                       align=task.align, strength=task.strength)
        if followed is not None:
            anim.frames = jaw_followed(anim.frames, mesh.vertices, followed, anim.transform)
        t1 = time.perf_counter()
        write_output(task.output, anim.frames, mesh.triangles)
        t_write = time.perf_counter() - t1
        seconds = {k: round(float(v), 4) for k, v in anim.timings.items()}
        seconds.update(write=round(t_write, 4), wall=round(time.perf_counter() - t0, 4))
        result = Result(id=task.id, status="done", output=task.output_name, frames=int(anim.frames.shape[0]),
                        fps=int(anim.fps), seconds=seconds, worker=worker,
                        warnings=[one_line(w) for w in anim.warnings])
        write_record(task, {"id": task.id, "frames": result.frames, "fps": result.fps, "seconds": seconds,
                            "worker": worker, "warnings": result.warnings, "finished": time.time()})
        return result
    except Exception as exc:  # a user error or a failed allocation (errors.user_error) fails the row; a bug raises
        shown = user_error(exc)
        if shown is None:
            raise
        return Result(id=task.id, status="failed", error=one_line(shown) or type(shown).__name__,
                      output=task.output_name, seconds={"wall": round(time.perf_counter() - t0, 4)}, worker=worker)

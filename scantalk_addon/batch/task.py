"""One batch row on a Dask worker: animate it exactly as `animate` would, write the output, record it.

Runs in the worker's long-lived process, so the checkpoint is loaded once per process
(`pipeline.load_model` keeps it) and a mesh's operators come from the on-disk cache (`opcache`,
keyed by content hash; the workers of one machine share the user cache, a cluster's share the
folder $SCANTALK_CACHE_DIR names on them) after the first row on that mesh. A user error (missing or
corrupt file, a mesh `--align auto` cannot place) or an out-of-memory comes back as a failed `Result`,
not as an exception: it would fail the same way on any worker, so Dask must not retry it.

A row with a rig (issue 25, manifest.py's `rig` column) runs as `animate --rig` does: `auto` makes the
mesh's ARKit keys first (kept in the process for the next rows of the same mesh, which run after the first:
run.py's groups), a rig file is read; the motion is solved onto the keys and written as .json/.csv/.glb.
"""

from __future__ import annotations

import time
from collections import OrderedDict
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
        if task.rig:
            return _run_rig_task(task, t0, worker)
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


#: the rigs made for `auto` rows in this process, by mesh group (most recent last)
_MADE: "OrderedDict[str, tuple]" = OrderedDict()
_MADE_KEPT = 2


def _made_rig(task: Task):
    """(RigFile, the alignment the network uses, warnings) of the row's mesh, made once per mesh group."""
    from pathlib import Path

    from ..align.alignment import Similarity
    from ..autorig.build import make_rig
    from ..mesh.meshio import load_mesh
    from ..solve.rigfile import RigFile
    from ..solve.solver import Rig

    if task.group not in _MADE:
        mesh = load_mesh(task.mesh)
        made = make_rig(mesh.vertices, mesh.triangles, align=task.align)
        placement = made.report.get("placement")
        align = Similarity.from_matrix(placement["matrix"]) if placement is not None else task.align
        rig_file = RigFile(Rig.from_arrays(made.neutral, made.deltas, list(made.names)), mesh.triangles,
                           Path(task.mesh))
        notes = [f"{name} not made: {why}" for name, why in made.not_made.items()]
        _MADE[task.group] = (rig_file, align, list(made.warnings) + notes)
        while len(_MADE) > _MADE_KEPT:
            _MADE.popitem(last=False)
    _MADE.move_to_end(task.group)
    return _MADE[task.group]


def _run_rig_task(task: Task, t0: float, worker: str) -> Result:
    """A rig row: the network on the rig's mesh, solved onto its keys, the weights written by the output's suffix."""
    from ..errors import RigError
    from ..pipeline import animate
    from ..solve.exports import write_weights
    from ..solve.rigfile import load_rig
    from ..solve.solver import solve

    warnings: list[str] = []
    if task.rig == "auto":
        rig_file, align, warnings = _made_rig(task)
        warnings = list(warnings)
    else:
        rig_file, align = load_rig(task.rig), task.align
        if rig_file.triangles is None or not len(rig_file.triangles):
            raise RigError(f"the rig {task.rig} has no faces, and the network needs a mesh; give a rig with its faces")
    settings = None
    if task.live:  # the liveliness and moods laid over the solved weights, as `animate --rig` lays them
        from ..live.options import check_rig_keys, settings_from
        from .liveliness import namespace

        settings = settings_from(namespace(task.live), rig_output=True)
        check_rig_keys(settings, rig_file.rig.names, None)  # before the network: the rig has the keys
    t_rig = time.perf_counter() - t0
    anim = animate(rig_file.rig.neutral, rig_file.triangles, task.audio, task.checkpoint, style=task.style,
                   align=align, strength=task.strength)
    t1 = time.perf_counter()
    region = anim.network_region  # inner shells the network left still are no data for the keys
    result = solve(rig_file.rig, anim.frames, float(anim.fps), region=region, mm_per_unit=1000.0 * anim.scale)
    head_and_eyes = head_turn = None
    if settings is not None and settings.anything:
        from ..audio.waveform import load_audio
        from ..live.options import for_rig

        live = for_rig(settings, result.names, len(result.weights), float(anim.fps), load_audio(task.audio))
        network_matrix = None if anim.transform is None else anim.transform.matrix
        result, head_and_eyes, head_turn = live.laid_over(result, None, network_matrix)
    _written, more = write_weights(task.output, result, rig_file, head_and_eyes, head_turn)
    seconds = {k: round(float(v), 4) for k, v in anim.timings.items()}
    seconds.update(rig=round(t_rig, 4), solve_and_write=round(time.perf_counter() - t1, 4),
                   wall=round(time.perf_counter() - t0, 4))
    warnings = [one_line(w) for w in [*warnings, *anim.warnings, *rig_file.warnings, *result.warnings, *more]]
    out = Result(id=task.id, status="done", output=task.output_name, frames=int(result.weights.shape[0]),
                 fps=int(anim.fps), seconds=seconds, worker=worker, warnings=warnings)
    write_record(task, {"id": task.id, "frames": out.frames, "fps": out.fps, "seconds": seconds, "worker": worker,
                        "warnings": warnings, "keys": list(result.names), "finished": time.time()})
    return out

"""Run a batch plan on Dask: an embedded LocalCluster, or any scheduler given by its address.

Why Dask (dask.distributed): the same code runs on one machine (LocalCluster: one process per
core, one torch thread each, which on 2 cores beats one process with two threads on our many
small independent jobs) and on a cluster (`dask scheduler` / `dask worker`, or its Kubernetes,
SLURM and cloud deployments), and it already reschedules the tasks of a lost worker and retries
failures; the dashboard shows the cluster at work.

Order: the first row of each mesh group runs first; when it succeeds, the rest of its group is
released. That row computes the mesh's operators into the on-disk cache, so the others only read
them (many lines on few meshes pay the mesh work once, not once per worker). A first row that
fails hands the lead to the next row of its group.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import time
from collections import OrderedDict, deque
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from .manifest import Row
from .plan import RECORDS, Task, output_name, plan, read_record, sweep_partial
from .report import Progress, write_report
from .task import Result, one_line, run_task
from ..errors import ScanTalkError


class BatchError(ScanTalkError):
    """The batch cannot start (Dask missing, scheduler unreachable, output folder busy)."""


def _distributed() -> Any:
    try:
        import distributed
    except ImportError:
        raise BatchError("the batch command needs Dask: pip install -r requirements-batch.txt "
                         "(tools/setup.sh installs it into .venv)") from None
    return distributed


@contextlib.contextmanager
def connect(scheduler: str, workers: int | None, threads: int | None) -> Iterator[Any]:
    """A dask Client: on a new LocalCluster ("local") or on the scheduler at `scheduler`."""
    distributed = _distributed()
    if scheduler == "local":
        threads = threads or 1
        n = workers or max(1, (os.cpu_count() or 1) // threads)
        with distributed.LocalCluster(n_workers=n, threads_per_worker=threads, processes=True,
                                      silence_logs=logging.ERROR) as cluster, distributed.Client(cluster) as client:
            yield client
        return
    if workers is not None or threads is not None:
        raise BatchError("--workers and --threads-per-worker size a --scheduler local cluster; with a scheduler "
                         "address, size the cluster where its workers start (`dask worker --nworkers N --nthreads M`)")
    try:
        client = distributed.Client(scheduler, timeout="20s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise BatchError(f"cannot reach the Dask scheduler at {scheduler}: {one_line(exc)}; start one with "
                         "`.venv/bin/dask scheduler` (and workers with `.venv/bin/dask worker ADDRESS`) "
                         "or use --scheduler local") from None
    with client:
        try:
            client.wait_for_workers(1, timeout=60)
        except TimeoutError:
            raise BatchError(f"no Dask worker joined the scheduler at {scheduler} within 60 s; start workers "
                             f"with `.venv/bin/dask worker {scheduler}` where `import scantalk_addon` works") from None
        yield client


@contextlib.contextmanager
def _locked(out_dir: Path) -> Iterator[None]:
    """One batch per output folder at a time (the lock dies with its process, even on SIGKILL)."""
    try:
        import fcntl
    except ImportError:  # Windows: no advisory locks; run one batch per folder by hand
        yield
        return
    (out_dir / RECORDS).mkdir(parents=True, exist_ok=True)
    with open(out_dir / RECORDS / "lock", "w") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise BatchError(f"another batch is writing into {out_dir}; wait for it or give another --out") from None
        yield


def _key(task: Task) -> str:
    """Dask key: the same row with the same inputs gets the same key (a rerun on one scheduler joins it)."""
    return f"scantalk-{task.input_hash[:16]}-{hashlib.sha256(task.id.encode()).hexdigest()[:8]}"


def run_batch(rows: list[Row], out_dir: Path, checkpoint: Path, *, engine_version: str, align: str = "none",
              scheduler: str = "local", workers: int | None = None, threads: int | None = None,
              retries: int = 0) -> dict[str, Any]:
    """Run every row not already done; write DIR/report.json + .csv; return the report's summary.

    Interrupted (Ctrl-C), the report still lists what finished, the rest as "pending", and the
    exception propagates.
    """
    t_start = time.perf_counter()
    out_dir.mkdir(parents=True, exist_ok=True)
    with _locked(out_dir):
        tasks, errors = plan(rows, out_dir, checkpoint, align, engine_version)
        results: dict[str, Result] = {}
        todo: list[Task] = []
        for task in tasks:
            rec = read_record(task)
            if rec is None:
                todo.append(task)
            else:
                results[task.id] = Result(id=task.id, status="skipped", output=task.output_name,
                                          frames=int(rec.get("frames", 0)), fps=int(rec.get("fps", 0)),
                                          seconds=dict(rec.get("seconds", {})), worker=str(rec.get("worker", "")),
                                          warnings=list(rec.get("warnings", [])))
        summary: dict[str, Any] = {"out": str(out_dir), "checkpoint": str(checkpoint), "scheduler": scheduler,
                                   "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        progress = Progress(total=len(rows), initial=len(results))
        label = {r.id: r.label for r in rows}
        row_of = {r.id: r for r in rows}
        for rid, err in errors.items():
            results[rid] = Result(id=rid, status="failed", error=one_line(err), output=output_name(row_of[rid]))
            progress.add(results[rid], label[rid])

        def finish() -> dict[str, Any]:
            progress.close()
            ordered = [(r.line, results.get(r.id) or Result(id=r.id, status="pending", output=output_name(r)))
                       for r in rows]
            summary.update(wall_s=round(time.perf_counter() - t_start, 3), rows=len(rows))
            summary["report"] = str(write_report(out_dir, summary, ordered))
            summary["counts"] = {s: sum(1 for _, r in ordered if r.status == s)
                                 for s in ("done", "skipped", "failed", "pending")}
            return summary

        try:
            if todo:
                removed = sweep_partial(todo, out_dir)
                if removed:
                    progress.say(f"removed {removed} partial file(s) left by an interrupted run")
                _run_on_dask(todo, results, progress, label, summary, scheduler=scheduler, workers=workers,
                             threads=threads, retries=retries)
        finally:
            summary = finish()
    return summary


def _run_on_dask(todo: list[Task], results: dict[str, Result], progress: Progress, label: dict[str, str],
                 summary: dict[str, Any], *, scheduler: str, workers: int | None, threads: int | None,
                 retries: int) -> None:
    distributed = _distributed()
    groups: OrderedDict[str, deque[Task]] = OrderedDict()
    for task in todo:
        groups.setdefault(task.group, deque()).append(task)
    with connect(scheduler, workers, threads) as client:
        summary["scheduler_address"] = client.scheduler.address
        summary["workers"] = len(client.scheduler_info().get("workers", {}))
        link = getattr(client, "dashboard_link", None)
        if link:
            summary["dashboard"] = link
            progress.say(f"Dask dashboard: {link}")
        progress.say(f"{len(todo)} row(s) to run on {summary['workers']} worker(s) at {summary['scheduler_address']}")
        pending: dict[str, Task] = {}
        queue = distributed.as_completed()

        def submit(task: Task) -> None:
            future = client.submit(run_task, task, key=_key(task), pure=False, retries=retries)
            pending[future.key] = task
            queue.add(future)

        for group in groups.values():
            submit(group.popleft())
        for future in queue:
            task = pending.pop(future.key)
            if future.status == "finished":
                result = future.result()
            else:  # an unexpected exception (after --retries), or the worker died too often (KilledWorker)
                try:
                    exc = future.exception()
                except Exception as cancelled:  # noqa: BLE001 - a cancelled future has no exception to give
                    exc = cancelled
                result = Result(id=task.id, status="failed", output=task.output_name,
                                error=f"{type(exc).__name__}: {one_line(exc)}")
            future.release()
            results[task.id] = result
            progress.add(result, label[task.id])
            rest = groups[task.group]
            if result.status == "done":
                while rest:
                    submit(rest.popleft())
            elif rest:
                submit(rest.popleft())

"""The worker process seen from Blender: start, follow, cancel, kill, clean up (no bpy, no torch).

`WorkerJob` runs `python -m scantalk_addon.worker JOB.json` with Blender's own interpreter (or the
Engine Python preference, see enginepy.py) in a private temp directory, reads the worker's JSON
lines on a reader thread and turns them into events on a queue. The Blender side polls `events()`
from a modal timer (UI) or blocks in `wait()` (scripts, `--background`). Whatever happens —
success, a ScanTalkError, Cancel, a crash or a kill — `cleanup()` removes the temp directory; the
caller only touches Blender data after a `Done` event, so nothing else has to be undone.

`WorkerJob(..., warm=True)` runs the job on a `WarmWorker` instead: one long-lived
`python -m scantalk_addon.worker.child --serve` process (torch imported, checkpoint and recent operators
in memory) that serves one job at a time over its stdin and stays after the job. There is at most
one; it is replaced when the interpreter or the environment changes, when it died or was killed
(the job that was on it fails as a crash; the next one starts a fresh worker), and a job sent to a
worker that went away before taking it is sent once more to a fresh one. It ends after its idle
timeout (its own, and `stop_idle_warm()` from Blender's timer), on `kill_all()` (unregister), at
interpreter exit, and when its stdin closes (Blender died).

The warm worker itself lives in warm.py and the process plumbing in process.py; the names callers
use from either are re-exported here, so `jobs` stays the one module Blender's side talks to.

Importing this module is cheap: stdlib only.
"""

from __future__ import annotations

import json
import os
import queue
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from ..errors import CancelledError, ScanTalkError
from .process import (PACKAGE_PARENT, WorkerCrashedError, crash_error, error_from, popen, process_environment,
                      protocol_messages, worker_environment)
from .warm import (WARM_IDLE_TIMEOUT_S, WarmWorker, current_warm, prewarm, stop_idle_warm, stop_warm,
                   warm_worker)

__all__ = ["PACKAGE_PARENT", "WARM_IDLE_TIMEOUT_S", "Done", "Failed", "Progress", "WarmWorker", "WorkerCrashedError",
           "WorkerJob", "active_jobs", "current_warm", "kill_all", "prewarm", "stop_idle_warm", "stop_warm",
           "warm_worker", "worker_environment"]


# ----------------------------------------------------------------------------- events


@dataclass(frozen=True)
class Progress:
    stage: str
    fraction: float  # of the whole job, 0..1


@dataclass(frozen=True)
class Done:
    frames: int
    vertices: int
    fps: int
    output: str
    timings: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    alignment: dict[str, Any] | None = None  # HeadFit.to_json() of an "auto" run: matrix, scale, confidence, warnings
    lip_line: list[int] | None = None  # vertex indices of a closed mouth's lip line (the mouth cannot open)
    compact: dict[str, Any] | None = None  # output_format "compact": compact.Compact.summary() (k, errors)
    liveliness: dict[str, Any] | None = None  # the job's "liveliness": live/job.curves_for_job (channels, head)
    left_out: str | None = None  # the inner shells left out of the fit and the network (mesh/shells.py)
    rig: dict[str, Any] | None = None  # output_format "rig" / task "solve": the solve's summary (worker/rig.py)
    made_keys: dict[str, Any] | None = None  # task "make_rig" / "rig_auto": the keys made (worker/madekeys.py)


@dataclass(frozen=True)
class Failed:
    error: ScanTalkError  # CancelledError when cancelled


Event = Progress | Done | Failed

STAGE_LABELS = {
    "starting": "Starting worker",
    "load": "Loading checkpoint",
    "audio": "Reading audio",
    "operators": "Mesh operators",
    "network": "Running network",
    "write": "Writing result",
    # issue 25: making the ARKit keys (autorig.build's stages)
    "shells": "Keys: finding shells",
    "head fit": "Keys: fitting the head",
    "registration": "Keys: fitting the template",
    "transfer": "Keys: carrying the expressions",
}


_ACTIVE: "set[WorkerJob]" = set()
_ACTIVE_LOCK = threading.Lock()


def active_jobs() -> list["WorkerJob"]:
    """Jobs started in this process and not cleaned up yet (for tests and shutdown)."""
    with _ACTIVE_LOCK:
        return list(_ACTIVE)


def kill_all() -> None:
    """Kill every running worker, the warm one too, and remove their files (add-on unregister, Blender exit)."""
    for job in active_jobs():
        job.cleanup()
    stop_warm()


class WorkerJob:
    """One worker run. Not thread-safe for callers: use it from one thread (Blender's main one).

    `job` is the job-file dict without its bookkeeping keys; `vertices`/`triangles` are written
    by `stage_arrays()` or given as paths. `python` runs the worker (default: this interpreter,
    Blender's own); `isolated` for a foreign one (enginepy.EnginePython). `argv` overrides the
    command (tests use fake workers). `warm`: run on the warm worker (see WarmWorker), which
    then waits `idle_timeout` seconds for the next job (0: no limit); a fresh process when the
    warm one is busy.
    """

    def __init__(
        self,
        job: dict[str, Any],
        *,
        python: str | None = None,
        isolated: bool = False,
        sys_path: Sequence[str] | None = None,
        argv: Sequence[str] | None = None,
        workdir: str | os.PathLike[str] | None = None,
        stderr_sink: Callable[[str], None] | None = None,
        warm: bool = False,
        idle_timeout: float = WARM_IDLE_TIMEOUT_S,
    ) -> None:
        self.dir = Path(workdir) if workdir is not None else Path(tempfile.mkdtemp(prefix="scantalk-job-"))
        self.dir.mkdir(parents=True, exist_ok=True)
        self.job = dict(job)
        self.job.setdefault("protocol", 1)
        self.job.setdefault("output", str(self.dir / "result.pc2"))
        self.job["cancel_file"] = str(self.dir / "cancel")
        self.job_file = self.dir / "job.json"
        self._python = python or sys.executable
        self._isolated = isolated  # a foreign Engine Python: see worker_environment()
        self._sys_path = sys_path
        self._argv = list(argv) if argv is not None else None
        self._stderr_sink = stderr_sink
        self._queue: "queue.Queue[Event]" = queue.Queue()
        self._stderr_tail: deque[str] = deque(maxlen=40)
        self._proc: subprocess.Popen[str] | None = None
        self._warm_wanted = warm
        self._idle_timeout = float(idle_timeout)
        self._warm: WarmWorker | None = None  # the warm worker this job runs on
        self._acknowledged = False  # the warm worker sent "started" for it
        self._resent = False
        self._threads: list[threading.Thread] = []
        self._terminal: Event | None = None
        self._cancel_requested = False
        self._cancel_deadline: float | None = None
        self.started_at: float | None = None
        self.stage = "starting"
        self.fraction = 0.0
        self.result: Done | None = None
        self.error: ScanTalkError | None = None

    # -- set-up -------------------------------------------------------------------------

    def stage_arrays(self, vertices: Any, triangles: Any, region: Any = None) -> None:
        """Save the mesh arrays (and the region's per-vertex weights, if any) next to the job file
        (numpy is imported here only)."""
        import numpy as np

        vpath, tpath = self.dir / "vertices.npy", self.dir / "triangles.npy"
        np.save(vpath, np.ascontiguousarray(vertices, dtype=np.float32))
        np.save(tpath, np.ascontiguousarray(triangles, dtype=np.int64))
        self.job["vertices"], self.job["triangles"] = str(vpath), str(tpath)
        if region is not None:
            rpath = self.dir / "region.npy"
            np.save(rpath, np.ascontiguousarray(region, dtype=np.float32))
            self.job["region"] = str(rpath)

    def stage_audio(self, samples: Any, rate: int) -> None:
        """Save audio decoded on Blender's side (float32 (N,) or (N, C) at `rate` Hz) next to the job
        file; the worker then reads it instead of the "audio" file."""
        import numpy as np

        apath = self.dir / "audio.npy"
        np.save(apath, np.ascontiguousarray(samples, dtype=np.float32))
        self.job["audio_samples"], self.job["audio_rate"] = str(apath), int(rate)

    @property
    def command(self) -> list[str]:
        if self._argv is not None:
            return self._argv + [str(self.job_file)]
        return [self._python, "-m", "scantalk_addon.worker", str(self.job_file)]

    @property
    def warm(self) -> bool:
        """This job runs on the warm worker (known after start())."""
        return self._warm is not None

    def start(self) -> "WorkerJob":
        if self._proc is not None or self._warm is not None:
            raise RuntimeError("job already started")
        self.job_file.write_text(json.dumps(self.job, indent=1), encoding="utf-8")
        env = process_environment(self._sys_path, self._isolated)
        try:
            if not (self._warm_wanted and self._start_warm(env)):
                self._start_cold(env)
        except WorkerCrashedError:
            self._remove_dir()
            raise
        self.started_at = time.monotonic()
        with _ACTIVE_LOCK:
            _ACTIVE.add(self)
        return self

    def _start_cold(self, env: dict[str, str]) -> None:
        try:
            self._proc = popen(self.command, env, str(self.dir), subprocess.DEVNULL)
        except OSError as exc:
            raise WorkerCrashedError(
                f"cannot start the ScanTalk worker ({self._python}): {exc.strerror or exc}"
            ) from exc
        out = threading.Thread(target=self._read_stdout, name="scantalk-worker-stdout", daemon=True)
        err = threading.Thread(target=self._read_stderr, name="scantalk-worker-stderr", daemon=True)
        self._threads = [out, err]
        err.start()
        out.start()

    def _start_warm(self, env: dict[str, str]) -> bool:
        """Run on the warm worker (started if needed); False when it is busy with another job."""
        for _attempt in range(2):  # a worker that went away just now (idle timeout) is replaced once
            worker = warm_worker(self._python, env, self._idle_timeout, self._argv)
            if worker is None:
                return False
            self._warm = worker
            if worker.submit(self):
                return True
            self._warm = None
        return False

    # -- the warm worker's side (its reader threads call these) -------------------------

    def _on_message(self, msg: dict[str, Any]) -> Event | None:
        """One protocol line: progress goes on the queue, a terminal event is returned."""
        if msg.get("type") == "started":
            self._acknowledged = True
        return self._event(msg)

    def _on_worker_exit(self, rc: int) -> None:
        """The warm worker ended while serving this job."""
        if not self._acknowledged and not self._resent and not self._cancel_requested:
            # It went away before taking the job (its idle timeout raced our request): once more.
            self._resent = True
            try:
                worker = warm_worker(self._python, process_environment(self._sys_path, self._isolated),
                                     self._idle_timeout, self._argv)
            except WorkerCrashedError as exc:
                self._queue.put(Failed(exc))
                return
            if worker is not None:
                self._warm = worker
                if worker.submit(self):
                    return
        self._finish(None, rc)

    def _finish(self, terminal: Event | None, rc: int | None) -> None:
        """Queue the final event; `rc` None: the worker is still running (warm, after a reply)."""
        if self._cancel_requested and not isinstance(terminal, Done):
            terminal = Failed(CancelledError("cancelled; the object was left as it was"))
        elif terminal is None or (isinstance(terminal, Done) and rc not in (0, None)):
            terminal = Failed(crash_error(rc if rc is not None else 0, self._stderr_tail))
        self._queue.put(terminal)

    # -- reader threads (no bpy here, only the queue) -----------------------------------

    def _read_stderr(self) -> None:
        assert self._proc is not None and self._proc.stderr is not None
        for line in self._proc.stderr:
            line = line.rstrip("\n")
            self._stderr_tail.append(line)
            if self._stderr_sink is not None:
                self._stderr_sink(line)

    def _event(self, msg: dict[str, Any]) -> Event | None:
        """Progress onto the queue; the Done / Failed of a terminal line returned; None otherwise."""
        kind = msg.get("type")
        if kind == "progress":
            self._queue.put(Progress(str(msg.get("stage", "")), float(msg.get("fraction", 0.0))))
        elif kind == "done":
            return Done(
                frames=int(msg["frames"]),
                vertices=int(msg["vertices"]),
                fps=int(msg["fps"]),
                output=str(msg["output"]),
                timings={k: float(v) for k, v in dict(msg.get("timings", {})).items()},
                warnings=[str(w) for w in msg.get("warnings", [])],
                alignment=msg.get("alignment"),
                lip_line=[int(i) for i in msg["lip_line"]] if msg.get("lip_line") is not None else None,
                compact=msg.get("compact"),
                liveliness=msg.get("liveliness"),
                left_out=msg.get("left_out"),
                rig=msg.get("rig"),
                made_keys=msg.get("made_keys"),
            )
        elif kind == "cancelled":
            return Failed(CancelledError("cancelled; the object was left as it was"))
        elif kind == "error":
            return Failed(error_from(str(msg.get("kind", "")), str(msg.get("message", ""))))
        return None

    def _read_stdout(self) -> None:
        assert self._proc is not None and self._proc.stdout is not None
        terminal: Event | None = None
        for msg in protocol_messages(self._proc.stdout, self._stderr_tail.append):
            terminal = self._event(msg) or terminal
        rc = self._proc.wait()
        for t in self._threads:
            if t is not threading.current_thread():
                t.join(timeout=5)
        self._finish(terminal, rc)

    def crash_error(self, rc: int) -> WorkerCrashedError:
        return crash_error(rc, self._stderr_tail)

    # -- polling --------------------------------------------------------------------------

    @property
    def pid(self) -> int | None:
        if self._warm is not None:
            return self._warm.pid
        return self._proc.pid if self._proc is not None else None

    @property
    def finished(self) -> bool:
        return self._terminal is not None

    def events(self) -> list[Event]:
        """Drain the events that arrived since the last call; updates stage/fraction/result/error.

        Also enforces a requested cancel: the worker gets a grace period to stop by itself
        (it checks between stages and frame chunks), then it is killed.
        """
        out: list[Event] = []
        while True:
            try:
                ev = self._queue.get_nowait()
            except queue.Empty:
                break
            out.append(ev)
            if isinstance(ev, Progress):
                self.stage, self.fraction = ev.stage, max(self.fraction, ev.fraction)
            elif isinstance(ev, Done):
                self._terminal, self.result, self.stage, self.fraction = ev, ev, "write", 1.0
            elif isinstance(ev, Failed):
                self._terminal, self.error = ev, ev.error
        if (self._cancel_deadline is not None and self._terminal is None
                and time.monotonic() > self._cancel_deadline):
            self.kill()
            self._cancel_deadline = None
        return out

    def wait(self, timeout: float | None = None, on_progress: Callable[[Progress], None] | None = None,
             should_cancel: Callable[[], bool] | None = None, poll_s: float = 0.05) -> Done:
        """Block until the worker ends; returns Done or raises its ScanTalkError."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            for ev in self.events():
                if isinstance(ev, Progress) and on_progress is not None:
                    on_progress(ev)
            if self._terminal is not None:
                break
            if should_cancel is not None and should_cancel() and not self._cancel_requested:
                self.cancel()
            if deadline is not None and time.monotonic() > deadline:
                self.kill()
                raise WorkerCrashedError(f"the ScanTalk worker took longer than {timeout:.0f} s and was stopped")
            time.sleep(poll_s)
        if self.error is not None:
            raise self.error
        assert self.result is not None
        return self.result

    # -- stopping -----------------------------------------------------------------------

    def cancel(self, grace_s: float = 3.0) -> None:
        """Ask the worker to stop; it is killed if still running `grace_s` later (see events())."""
        if (self._proc is None and self._warm is None) or self._terminal is not None:
            self._cancel_requested = True
            return
        self._cancel_requested = True
        try:
            Path(self.job["cancel_file"]).touch()
        except OSError:
            pass
        self._cancel_deadline = time.monotonic() + grace_s

    def kill(self) -> None:
        """Stop the worker now (SIGKILL / TerminateProcess); a warm one only while it runs this job
        (the next job starts a fresh one)."""
        if self._warm is not None:
            if self._warm.serving(self):
                self._warm.kill()
            return
        if self._proc is not None and self._proc.poll() is None:
            try:
                self._proc.kill()
            except OSError:
                pass

    def cleanup(self) -> None:
        """Kill if needed, wait for the reader threads, remove the temp directory.

        A warm worker that has finished this job stays; one still running it is killed."""
        if self._warm is not None and self._warm.serving(self):
            self._warm.kill()
            self._warm.stop(timeout=10)
        self.kill()
        if self._proc is not None:
            try:
                self._proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass
            for t in self._threads:
                t.join(timeout=5)
            for stream in (self._proc.stdout, self._proc.stderr):
                try:
                    if stream is not None:
                        stream.close()
                except OSError:
                    pass
        with _ACTIVE_LOCK:
            _ACTIVE.discard(self)
        self._remove_dir()

    def _remove_dir(self) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)

    def __enter__(self) -> "WorkerJob":
        return self

    def __exit__(self, *exc: object) -> None:
        self.cleanup()

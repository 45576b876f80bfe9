"""The worker process seen from Blender: start, follow, cancel, kill, clean up (no bpy, no torch).

`WorkerJob` runs `python -m scantalk_addon.worker JOB.json` with Blender's own interpreter (or the
Engine Python preference, see enginepy.py) in a private temp directory, reads the worker's JSON
lines on a reader thread and turns them into events on a queue. The Blender side polls `events()`
from a modal timer (UI) or blocks in `wait()` (scripts, `--background`). Whatever happens —
success, a ScanTalkError, Cancel, a crash or a kill — `cleanup()` removes the temp directory; the
caller only touches Blender data after a `Done` event, so nothing else has to be undone.

Importing this module is cheap: stdlib only.
"""

from __future__ import annotations

import json
import os
import queue
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from . import errors
from .errors import CancelledError, ScanTalkError

#: The directory that holds the `scantalk_addon` package (the extension's root when installed).
PACKAGE_PARENT = str(Path(__file__).resolve().parent.parent)


class WorkerCrashedError(ScanTalkError):
    """The worker process ended without a result (killed, out of memory, crashed)."""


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
}


def _error_from(kind: str, message: str) -> ScanTalkError:
    """Rebuild the engine's exception class by name, so callers can tell errors apart."""
    cls = getattr(errors, kind, None)
    if isinstance(cls, type) and issubclass(cls, ScanTalkError):
        return cls(message)
    if kind == "MemoryError":
        return WorkerCrashedError(message)
    return ScanTalkError(message)


def worker_environment(sys_path: Sequence[str] | None = None, package_parent: str = PACKAGE_PARENT,
                       *, isolated: bool = False) -> dict[str, str]:
    """Environment for the child.

    Blender's own interpreter (default): the parent's `sys.path` (Blender's modules and the
    extension wheels' site-packages) as PYTHONPATH, with the extension's root first so
    `scantalk_addon` imports. `isolated` (a foreign Engine Python, see enginepy.py): ONLY the
    extension's root, and no PYTHONHOME — Blender's site-packages and the extension's wheels are
    built for Blender's CPython and must not shadow that interpreter's own torch/numpy/scipy.
    Both: no user site-packages, which could shadow the bundled wheels.
    """
    if isolated:
        paths = [package_parent]
    else:
        paths = [package_parent] + [p for p in (sys.path if sys_path is None else sys_path) if p and os.path.isdir(p)]
    seen: set[str] = set()
    ordered = [p for p in paths if not (p in seen or seen.add(p))]
    env = dict(os.environ)
    if isolated:
        env.pop("PYTHONHOME", None)
    env["PYTHONPATH"] = os.pathsep.join(ordered)
    env["PYTHONNOUSERSITE"] = "1"
    env["PYTHONUNBUFFERED"] = "1"
    return env


_ACTIVE: "set[WorkerJob]" = set()
_ACTIVE_LOCK = threading.Lock()


def active_jobs() -> list["WorkerJob"]:
    """Jobs started in this process and not cleaned up yet (for tests and shutdown)."""
    with _ACTIVE_LOCK:
        return list(_ACTIVE)


def kill_all() -> None:
    """Kill every running worker and remove its files (add-on unregister, Blender exit)."""
    for job in active_jobs():
        job.cleanup()


class WorkerJob:
    """One worker run. Not thread-safe for callers: use it from one thread (Blender's main one).

    `job` is the job-file dict without its bookkeeping keys; `vertices`/`triangles` are written
    by `stage_arrays()` or given as paths. `python` runs the worker (default: this interpreter,
    Blender's own); `isolated` for a foreign one (enginepy.EnginePython). `argv` overrides the
    command (tests use fake workers).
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

    def start(self) -> "WorkerJob":
        if self._proc is not None:
            raise RuntimeError("job already started")
        self.job_file.write_text(json.dumps(self.job, indent=1), encoding="utf-8")
        popen_kw: dict[str, Any] = {}
        if sys.platform.startswith("win"):
            popen_kw["creationflags"] = getattr(subprocess, "CREATE_NO_WINDOW", 0)
        else:
            popen_kw["start_new_session"] = True  # Ctrl-C in Blender's terminal is ours to handle
        try:
            self._proc = subprocess.Popen(
                self.command,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
                encoding="utf-8",
                errors="replace",
                bufsize=1,
                env=worker_environment(self._sys_path, isolated=self._isolated),
                cwd=str(self.dir),
                **popen_kw,
            )
        except OSError as exc:
            self._remove_dir()
            raise WorkerCrashedError(
                f"cannot start the ScanTalk worker ({self._python}): {exc.strerror or exc}"
            ) from exc
        self.started_at = time.monotonic()
        with _ACTIVE_LOCK:
            _ACTIVE.add(self)
        out = threading.Thread(target=self._read_stdout, name="scantalk-worker-stdout", daemon=True)
        err = threading.Thread(target=self._read_stderr, name="scantalk-worker-stderr", daemon=True)
        self._threads = [out, err]
        err.start()
        out.start()
        return self

    # -- reader threads (no bpy here, only the queue) -----------------------------------

    def _read_stderr(self) -> None:
        assert self._proc is not None and self._proc.stderr is not None
        for line in self._proc.stderr:
            line = line.rstrip("\n")
            self._stderr_tail.append(line)
            if self._stderr_sink is not None:
                self._stderr_sink(line)

    def _read_stdout(self) -> None:
        assert self._proc is not None and self._proc.stdout is not None
        terminal: Event | None = None
        for line in self._proc.stdout:
            try:
                msg = json.loads(line)
            except ValueError:
                self._stderr_tail.append(line.rstrip("\n"))
                continue
            if not isinstance(msg, dict):
                continue
            kind = msg.get("type")
            if kind == "progress":
                self._queue.put(Progress(str(msg.get("stage", "")), float(msg.get("fraction", 0.0))))
            elif kind == "done":
                terminal = Done(
                    frames=int(msg["frames"]),
                    vertices=int(msg["vertices"]),
                    fps=int(msg["fps"]),
                    output=str(msg["output"]),
                    timings={k: float(v) for k, v in dict(msg.get("timings", {})).items()},
                    warnings=[str(w) for w in msg.get("warnings", [])],
                    alignment=msg.get("alignment"),
                    lip_line=[int(i) for i in msg["lip_line"]] if msg.get("lip_line") is not None else None,
                )
            elif kind == "cancelled":
                terminal = Failed(CancelledError("cancelled; the object was left as it was"))
            elif kind == "error":
                terminal = Failed(_error_from(str(msg.get("kind", "")), str(msg.get("message", ""))))
        rc = self._proc.wait()
        for t in self._threads:
            if t is not threading.current_thread():
                t.join(timeout=5)
        if self._cancel_requested and not isinstance(terminal, Done):
            terminal = Failed(CancelledError("cancelled; the object was left as it was"))
        elif terminal is None or (isinstance(terminal, Done) and rc != 0):
            terminal = Failed(self._crash_error(rc))
        self._queue.put(terminal)

    def _crash_error(self, rc: int) -> WorkerCrashedError:
        if rc < 0:
            try:
                how = f"killed by signal {signal.Signals(-rc).name}"
            except ValueError:
                how = f"killed by signal {-rc}"
            hint = " (out of memory?)" if rc == -getattr(signal, "SIGKILL", 9) else ""
        else:
            how, hint = f"exited with code {rc}", ""
        tail = [ln for ln in self._stderr_tail if ln.strip()][-3:]
        last = (" Last output: " + " | ".join(tail)) if tail else ""
        return WorkerCrashedError(
            f"the ScanTalk worker stopped unexpectedly ({how}{hint}); nothing was changed.{last}"
        )

    # -- polling --------------------------------------------------------------------------

    @property
    def pid(self) -> int | None:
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
        if self._proc is None or self._terminal is not None:
            self._cancel_requested = True
            return
        self._cancel_requested = True
        try:
            Path(self.job["cancel_file"]).touch()
        except OSError:
            pass
        self._cancel_deadline = time.monotonic() + grace_s

    def kill(self) -> None:
        """Stop the worker now (SIGKILL / TerminateProcess)."""
        if self._proc is not None and self._proc.poll() is None:
            try:
                self._proc.kill()
            except OSError:
                pass

    def cleanup(self) -> None:
        """Kill if needed, wait for the reader threads, remove the temp directory."""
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

"""The warm worker: one long-lived `python -m scantalk_addon.worker --serve` process (torch imported, the
checkpoint and recent operators in memory) that serves one WorkerJob at a time over its stdin and stays
after the job, so a second click skips torch's start-up and the checkpoint load. There is at most one;
see jobs.py for how a job uses it and when it is replaced or stopped.

Importing this module is cheap: stdlib only.
"""

from __future__ import annotations

import atexit
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any, Callable, Protocol, Sequence

from .process import WorkerCrashedError, popen, process_environment, protocol_messages


class ServedJob(Protocol):
    """What the warm worker needs of the job it serves (jobs.WorkerJob): said here, not imported, so
    that jobs.py imports warm.py and never the other way round."""

    job_file: Path
    _stderr_sink: Callable[[str], None] | None
    _stderr_tail: deque[str]

    def _on_message(self, msg: dict[str, Any]) -> Any: ...

    def _finish(self, terminal: Any, rc: int | None) -> None: ...

    def _on_worker_exit(self, rc: int) -> None: ...


#: Default of the Blender preference "Keep Engine Loaded" (seconds a warm worker waits for a job).
WARM_IDLE_TIMEOUT_S = 600.0


class WarmWorker:
    """One `python -m scantalk_addon.worker --serve` process; serves one WorkerJob at a time.

    Its reader threads hand each protocol line to the job it is serving (WorkerJob._on_message)
    and the end of the process to that job (WorkerJob._on_worker_exit). `key` names what it was
    started with (interpreter, environment); a different key means a different worker.
    """

    def __init__(self, python: str, env: dict[str, str], key: tuple, idle_timeout: float,
                 argv: Sequence[str] | None = None) -> None:
        self.key = key
        self.python = python
        self.idle_timeout = float(idle_timeout)
        cmd = list(argv) if argv is not None else [python, "-m", "scantalk_addon.worker", "--serve"]
        cmd += ["--idle-timeout", f"{self.idle_timeout:g}"]
        self.command = cmd
        self._lock = threading.Lock()
        self._job: ServedJob | None = None
        self._ended = threading.Event()
        self.preloaded = threading.Event()  # set when a preload() has been done
        self.stderr_tail: deque[str] = deque(maxlen=40)
        self.stderr_sink: Callable[[str], None] | None = None
        self.jobs_served = 0
        self.started_at = time.monotonic()
        self.idle_since = self.started_at
        try:
            self._proc = popen(cmd, env, tempfile.gettempdir(), subprocess.PIPE)
        except OSError as exc:
            raise WorkerCrashedError(
                f"cannot start the ScanTalk worker ({python}): {exc.strerror or exc}") from exc
        self.pid = self._proc.pid
        self._err = threading.Thread(target=self._read_stderr, name="scantalk-warm-stderr", daemon=True)
        self._out = threading.Thread(target=self._read_stdout, name="scantalk-warm-stdout", daemon=True)
        self._err.start()
        self._out.start()

    # -- state ------------------------------------------------------------------------------

    @property
    def alive(self) -> bool:
        return not self._ended.is_set() and self._proc.poll() is None

    @property
    def busy(self) -> bool:
        with self._lock:
            return self._job is not None

    def serving(self, job: ServedJob) -> bool:
        with self._lock:
            return self._job is job

    def idle_for(self) -> float:
        """Seconds since the last job ended (or since start); 0 while a job runs."""
        return 0.0 if self.busy else time.monotonic() - self.idle_since

    # -- jobs -------------------------------------------------------------------------------

    def submit(self, job: ServedJob) -> bool:
        """Hand `job` (its job file already written) to the process; False if it cannot take it."""
        with self._lock:
            if self._job is not None or not self.alive:
                return False
            self._job = job
            if job._stderr_sink is not None:
                self.stderr_sink = job._stderr_sink
        line = json.dumps({"type": "job", "file": str(job.job_file), "idle_timeout": self.idle_timeout})
        try:
            assert self._proc.stdin is not None
            self._proc.stdin.write(line + "\n")
            self._proc.stdin.flush()
        except (OSError, ValueError):  # it went away (idle timeout, killed): the caller starts a fresh one
            with self._lock:
                self._job = None
            return False
        return True

    def preload(self, checkpoint: str | None) -> bool:
        """Have it import the engine and load `checkpoint` now, ahead of the first job."""
        line = json.dumps({"type": "preload", "checkpoint": checkpoint})
        try:
            assert self._proc.stdin is not None
            self._proc.stdin.write(line + "\n")
            self._proc.stdin.flush()
        except (OSError, ValueError):
            return False
        return True

    def _read_stderr(self) -> None:
        assert self._proc.stderr is not None
        for line in self._proc.stderr:
            line = line.rstrip("\n")
            self.stderr_tail.append(line)
            with self._lock:
                job = self._job
            if job is not None:
                job._stderr_tail.append(line)
            sink = self.stderr_sink
            if sink is not None:
                sink(line)

    def _read_stdout(self) -> None:
        assert self._proc.stdout is not None
        for msg in protocol_messages(self._proc.stdout, self.stderr_tail.append):
            if msg.get("type") in ("ready", "bye"):
                continue
            if msg.get("type") == "preloaded":
                self.preloaded.set()
                continue
            with self._lock:
                job = self._job
            if job is None:
                continue
            terminal = job._on_message(msg)
            if terminal is not None:
                with self._lock:
                    self._job = None
                    self.jobs_served += 1
                    self.idle_since = time.monotonic()
                job._finish(terminal, None)
        rc = self._proc.wait()
        self._err.join(timeout=5)
        with self._lock:
            job, self._job = self._job, None
            self._ended.set()
        for stream in (self._proc.stdout, self._proc.stderr, self._proc.stdin):
            try:
                if stream is not None:
                    stream.close()
            except OSError:
                pass
        if job is not None:
            job._on_worker_exit(rc)

    # -- stopping ---------------------------------------------------------------------------

    def kill(self) -> None:
        if self._proc.poll() is None:
            try:
                self._proc.kill()
            except OSError:
                pass

    def stop(self, timeout: float = 1.0) -> None:
        """Ask it to quit (stdin closed), kill it if it has not within `timeout`; reap it."""
        try:
            if self._proc.stdin is not None:
                self._proc.stdin.close()
        except OSError:
            pass
        try:
            self._proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            try:
                self._proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass
        if threading.current_thread() is not self._out:
            self._out.join(timeout=5)


_WARM: dict[str, WarmWorker] = {}  # "worker": the one warm worker
_WARM_LOCK = threading.Lock()
_ATEXIT: list[bool] = []


def _warm_key(python: str, env: dict[str, str], argv: Sequence[str] | None) -> tuple:
    try:
        st = os.stat(python)
        stamp: tuple = (st.st_mtime_ns, st.st_size)
    except OSError:
        stamp = ()
    return (python, stamp, tuple(argv or ()), tuple(sorted(env.items())))


def warm_worker(python: str, env: dict[str, str], idle_timeout: float,
                argv: Sequence[str] | None = None) -> WarmWorker | None:
    """The warm worker for this interpreter and environment, started if needed; None if it is busy.

    A worker started with another interpreter or environment, or whose idle time is (almost)
    over, is stopped and replaced.
    """
    key = _warm_key(python, env, argv)
    with _WARM_LOCK:
        w = _WARM.get("worker")
        if w is not None and w.busy and w.alive:
            return None  # a job is running on it (scripts may run two at once): this one goes cold
        if w is not None and (w.key != key or not w.alive
                              or (w.idle_timeout > 0 and w.idle_for() > w.idle_timeout - 2.0)):
            w.stop()
            w = None
        if w is not None:
            w.idle_timeout = float(idle_timeout)
            return w
        w = WarmWorker(python, env, key, idle_timeout, argv)
        _WARM["worker"] = w
        if not _ATEXIT:
            atexit.register(stop_warm)
            _ATEXIT.append(True)
        return w


def prewarm(python: str | None = None, isolated: bool = False, idle_timeout: float = WARM_IDLE_TIMEOUT_S,
            checkpoint: str | None = None, sys_path: Sequence[str] | None = None) -> WarmWorker | None:
    """Start the warm worker ahead of a job (torch imported, `checkpoint` loaded), as a
    WorkerJob(warm=True) with the same interpreter would; None if one is busy. Raises
    WorkerCrashedError if the interpreter cannot be started."""
    py = python or sys.executable
    env = process_environment(sys_path, isolated)
    key = _warm_key(py, env, None)
    w = current_warm()
    if w is not None and w.key == key:
        return w
    w = warm_worker(py, env, idle_timeout)
    if w is not None:
        w.preload(checkpoint)
    return w


def current_warm() -> WarmWorker | None:
    """The warm worker if one is alive (for tests, the idle timer and the panel)."""
    w = _WARM.get("worker")
    return w if w is not None and w.alive else None


def stop_warm() -> None:
    """Stop the warm worker, if any (unregister, Blender quit, preference changes)."""
    with _WARM_LOCK:
        w = _WARM.pop("worker", None)
    if w is not None:
        w.stop()


def stop_idle_warm(idle_timeout: float) -> bool:
    """Stop the warm worker if it has been idle longer than `idle_timeout` s (0: stop it when idle);
    True while a warm worker is left (Blender's timer keeps polling)."""
    with _WARM_LOCK:
        w = _WARM.get("worker")
        if w is None:
            return False
        if not w.alive:
            _WARM.pop("worker", None)
            return False
        if w.busy or w.idle_for() < idle_timeout:
            return True
        _WARM.pop("worker", None)
    w.stop()
    return False

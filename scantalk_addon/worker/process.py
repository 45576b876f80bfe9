"""Starting the engine's child process, shared by the one-shot job (jobs.py) and the warm worker (warm.py):
its environment, the Popen call, and what a crash or an error line turns into.

Importing this module is cheap: stdlib only.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Sequence

from .. import errors
from ..errors import ScanTalkError

#: The directory that holds the `scantalk_addon` package (the extension's root when installed).
PACKAGE_PARENT = str(Path(__file__).resolve().parents[2])


class WorkerCrashedError(ScanTalkError):
    """The worker process ended without a result (killed, out of memory, crashed)."""


def error_from(kind: str, message: str) -> ScanTalkError:
    """Rebuild the engine's exception class by name, so callers can tell errors apart."""
    cls = getattr(errors, kind, None)
    if isinstance(cls, type) and issubclass(cls, ScanTalkError):
        return cls(message)
    if kind == "MemoryError":  # a worker from before OutOfMemoryError (an Engine Python with an older engine)
        return errors.OutOfMemoryError(message)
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


def process_environment(sys_path: Sequence[str] | None, isolated: bool) -> dict[str, str]:
    return worker_environment(sys_path, isolated=isolated)


def popen(argv: list[str], env: dict[str, str], cwd: str, stdin: Any) -> "subprocess.Popen[str]":
    popen_kw: dict[str, Any] = {}
    if sys.platform.startswith("win"):
        popen_kw["creationflags"] = getattr(subprocess, "CREATE_NO_WINDOW", 0)
    else:
        popen_kw["start_new_session"] = True  # Ctrl-C in Blender's terminal is ours to handle
    return subprocess.Popen(argv, stdin=stdin, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            encoding="utf-8", errors="replace", bufsize=1, env=env, cwd=cwd, **popen_kw)


def crash_error(rc: int, stderr_tail: Sequence[str]) -> "WorkerCrashedError":
    if rc < 0:
        try:
            how = f"killed by signal {signal.Signals(-rc).name}"
        except ValueError:
            how = f"killed by signal {-rc}"
        hint = " (out of memory?)" if rc == -getattr(signal, "SIGKILL", 9) else ""
    else:
        how, hint = f"exited with code {rc}", ""
    tail = [ln for ln in stderr_tail if ln.strip()][-3:]
    last = (" Last output: " + " | ".join(tail)) if tail else ""
    return WorkerCrashedError(f"the ScanTalk worker stopped unexpectedly ({how}{hint}); nothing was changed.{last}")


def protocol_messages(lines: Iterable[str], noise: Callable[[str], None]) -> Iterator[dict[str, Any]]:
    """The worker's protocol messages (one JSON object a line) as dicts; any other line (a library's
    print that reached stdout before the worker moved fd 1) goes to `noise`, so it can be shown in a
    crash report instead of breaking the protocol."""
    for line in lines:
        try:
            msg = json.loads(line)
        except ValueError:
            noise(line.rstrip("\n"))
            continue
        if isinstance(msg, dict):
            yield msg

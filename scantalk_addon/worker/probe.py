"""`inspect-checkpoint --json` in a child process, for the add-on's Check Checkpoint button.

Reading a checkpoint needs torch, which never loads into Blender's process (a crash or its
memory would take Blender down with it). So the check runs the CLI under the same interpreter
and environment as the worker (`enginepy` picks it, `jobs.worker_environment` sets its path),
which also means the check sees exactly the torch/numpy the worker will load the file with.

Stdlib only: imported by operators/.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from typing import Any

from ..errors import CheckpointError
from .jobs import WorkerCrashedError, worker_environment


def inspect_in_subprocess(checkpoint: str, python: str | None = None, isolated: bool = False,
                          timeout: float = 300.0) -> dict[str, Any]:
    """The report of `python -m scantalk_addon inspect-checkpoint CHECKPOINT --json`.

    Its `usable`, `problem` and `lines` (the text report) are what callers show. Raises
    `CheckpointError` when there is no file to report on, `WorkerCrashedError` when the child
    could not start, timed out or died without a report.
    """
    exe = python or sys.executable
    kw: dict[str, Any] = {}
    if sys.platform.startswith("win"):
        kw["creationflags"] = getattr(subprocess, "CREATE_NO_WINDOW", 0)
    try:
        proc = subprocess.run([exe, "-m", "scantalk_addon", "inspect-checkpoint", checkpoint, "--json"],
                              stdin=subprocess.DEVNULL, capture_output=True, text=True, encoding="utf-8",
                              errors="replace", timeout=timeout, env=worker_environment(isolated=isolated),
                              cwd=tempfile.gettempdir(), **kw)
    except subprocess.TimeoutExpired:
        raise WorkerCrashedError(f"checking the checkpoint took longer than {timeout:.0f} s and was stopped") from None
    except OSError as exc:
        raise WorkerCrashedError(f"cannot start the checkpoint check ({exe}): {exc.strerror or exc}") from exc
    start = proc.stdout.find("{")
    if start >= 0:
        try:
            report = json.loads(proc.stdout[start:])
            if isinstance(report, dict) and "usable" in report:
                return report
        except ValueError:
            pass
    stderr = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    errors = [ln for ln in stderr if ln.startswith("error: ")]
    if proc.returncode == 2 and errors:
        raise CheckpointError(errors[-1][len("error: "):])
    tail = " | ".join(stderr[-3:])
    raise WorkerCrashedError(f"the checkpoint check stopped unexpectedly (exit code {proc.returncode})"
                             + (f". Last output: {tail}" if tail else ""))

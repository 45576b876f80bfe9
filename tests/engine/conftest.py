"""Fixtures for the engine's tests: the CLI run in this process."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest


@pytest.fixture
def run_cli(capsys, monkeypatch):
    """run(args, cache_dir) -> CompletedProcess: `python -m scantalk_addon ARGS` as cli.main in this process, with
    its exit status, stdout and stderr as a subprocess would give them, SCANTALK_CACHE_DIR=cache_dir and no
    SCANTALK_CHECKPOINT.

    Why: a subprocess pays Python's start and torch's import (2-3 CPU seconds) before the CLI's first check, and
    loads the checkpoint again; the contract the tests read (exit status, one `error:` line, no traceback,
    nothing written, the messages) is main()'s. A bug's exception is not caught: it fails the test with its
    traceback. tests/engine/test_cli_bad_input.py keeps the real process end to end."""
    from scantalk_addon.cli import main

    def run(args: list[str], cache_dir: Path) -> subprocess.CompletedProcess:
        monkeypatch.setenv("SCANTALK_CACHE_DIR", str(cache_dir))
        monkeypatch.delenv("SCANTALK_CHECKPOINT", raising=False)
        capsys.readouterr()
        try:
            code = main(list(args))
        except SystemExit as exc:  # argparse's errors exit 2 with their one line
            code = exc.code
        captured = capsys.readouterr()
        return subprocess.CompletedProcess(list(args), code, captured.out, captured.err)

    return run

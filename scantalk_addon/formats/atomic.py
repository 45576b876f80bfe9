"""Every output file is written under a temporary name beside its destination and renamed into place, so
a failed or cancelled run never leaves a half-written file (and never replaces a good one).

One job: the temp-file-and-rename, the parent-folder check it needs, and the error that names the path.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import BinaryIO, Callable

from ..errors import OutputError


def output_error(path: Path, exc: OSError) -> OutputError:
    reason = exc.strerror or str(exc)
    return OutputError(
        f"cannot write output {path}: {reason}; choose a writable location with enough free space"
    )


def check_parent(path: Path, create: bool = True) -> Path:
    """The folder `path` goes in, created (with its parents) when `create` — as `mkdir -p` would.

    With `create=False` (the pre-flight check) nothing is made and the nearest existing ancestor
    is returned, so its writability can be checked before any work is done.
    """
    parent = path.parent if str(path.parent) else Path(".")
    existing = parent
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise OutputError(f"cannot write output {path}: {existing} is not a folder; choose another --output")
    if existing == parent or not create:
        return existing
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise output_error(path, exc) from None
    return parent


def _nearest_existing(path: Path) -> Path:
    existing = path
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    return existing


def check_writable(path: Path, flag: str, folder: bool = False) -> None:
    """Fail before any work if `path` (a file, or a folder when `folder`) could not be written; creates nothing.

    The refusals a command must give up front rather than as a traceback after minutes of compute (or with an
    empty folder left behind): the path is the wrong kind (a folder for a file, a file for a folder), one of its
    parents is a file, or the nearest existing folder is not writable.
    """
    if folder and path.exists() and not path.is_dir():
        raise OutputError(f"{flag} {path} is a file, not a folder; give a folder path (it is made if missing)")
    if not folder and path.is_dir():
        raise OutputError(f"{flag} {path} is a folder; give a file path")
    existing = _nearest_existing(path if folder else (path.parent if str(path.parent) else Path(".")))
    if not existing.is_dir():
        raise OutputError(f"{flag} {path}: {existing} is a file, not a folder; choose another {flag}")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise OutputError(f"{flag} {path}: the folder {existing} is not writable; choose another {flag}")


def atomic_write(path: Path, write: Callable[[BinaryIO], None]) -> Path:
    """Write via `write(fileobj)` into a temp file next to `path`, then `os.replace` it into place."""
    parent = check_parent(path)
    if path.is_dir():
        raise OutputError(f"cannot write output {path}: a folder of that name exists; choose another --output")
    tmp_name: str | None = None
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=parent)
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp_name, path)
        tmp_name = None
    except OSError as exc:
        raise output_error(path, exc) from exc
    finally:
        if tmp_name is not None:
            try:
                os.unlink(tmp_name)
            except OSError:
                pass
    return path

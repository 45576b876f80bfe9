"""`install-weights`: check a checkpoint, then copy it where `paths.find_checkpoint` looks.

Here rather than in paths.py because the check loads the file with torch (checkpoint.py), and paths.py
must stay instant to import for the add-on and the CLI's argument checks.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from ..errors import CheckpointError
from ..paths import existing_file, weights_dir
from .checkpoint import load_checkpoint


def install_weights(src: str | os.PathLike[str]) -> Path:
    """Validate a checkpoint and copy it into `weights_dir()`; return the installed path.

    Validation happens *before* copying so a wrong or unsafe file never lands in the cache
    (where `find_checkpoint` would pick it up). The copy goes to a temp name in the same
    directory and is renamed with `os.replace`, so an interrupted copy leaves no half file.
    """
    src_path = existing_file(Path(src).expanduser(), "to install")
    load_checkpoint(src_path)  # raises CheckpointError for anything that is not a ScanTalk checkpoint
    dest_dir = weights_dir()
    dest = dest_dir / src_path.name
    try:
        dest_dir.mkdir(parents=True, exist_ok=True)
        if dest.exists() and os.path.samefile(src_path, dest):
            return dest
        fd, tmp_name = tempfile.mkstemp(prefix=".installing-", suffix=".tmp", dir=dest_dir)
        try:
            with os.fdopen(fd, "wb") as out, open(src_path, "rb") as inp:
                shutil.copyfileobj(inp, out, length=1 << 20)
            os.replace(tmp_name, dest)
        except BaseException:
            try:
                os.unlink(tmp_name)
            except OSError:
                pass
            raise
    except OSError as exc:
        raise CheckpointError(
            f"cannot install the checkpoint into {dest_dir}: {exc.strerror or exc}; "
            "free some disk space or set SCANTALK_CACHE_DIR to a writable directory"
        ) from exc
    return dest

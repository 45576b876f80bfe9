"""Where ScanTalk keeps things on disk: the user cache, operator cache and installed weights.

Kept free of heavy imports (no torch, no numpy) so the CLI and the Blender add-on can ask
"where are the weights?" instantly. The official weights are not redistributable with the
extension (CC BY-NC 4.0), so the user installs them once into `weights_dir()`; the lookup
order is documented in `find_checkpoint` and never falls back to random weights.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from .errors import CheckpointError, WeightsNotFoundError

#: File names of the official release, in order of preference (masked-velocity is the better model).
OFFICIAL_CHECKPOINT_NAMES: tuple[str, ...] = (
    "scantalk_mse_masked_velocity.pth.tar",
    "scantalk_mse.pth.tar",
)

WEIGHTS_URL = "https://github.com/miccunifi/ScanTalk"


def user_cache_dir() -> Path:
    """The per-user cache root (not created here).

    `$SCANTALK_CACHE_DIR` wins, so tests and CI never touch the real user cache; otherwise the
    platform's conventional cache location.
    """
    override = os.environ.get("SCANTALK_CACHE_DIR")
    if override:
        return Path(override).expanduser()
    if sys.platform == "win32":
        base = os.environ.get("LOCALAPPDATA")
        root = Path(base) if base else Path.home() / "AppData" / "Local"
        return root / "ScanTalk" / "Cache"
    if sys.platform == "darwin":
        return Path.home() / "Library" / "Caches" / "ScanTalk"
    xdg = os.environ.get("XDG_CACHE_HOME")
    root = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return root / "scantalk"


def operator_cache_dir() -> Path:
    """Directory of the on-disk DiffusionNet operator cache (see opcache.py)."""
    return user_cache_dir() / "operators"


def weights_dir() -> Path:
    """Directory where `install-weights` puts checkpoints and `find_checkpoint` looks for them."""
    return user_cache_dir() / "weights"


def weights_help() -> str:
    """How to get and install the official weights; shared by every 'no weights' message."""
    return (
        "the official ScanTalk weights (CC BY-NC 4.0) are published by the authors on Google Drive, "
        f"linked from the README of {WEIGHTS_URL}; download {OFFICIAL_CHECKPOINT_NAMES[0]} "
        f"(or {OFFICIAL_CHECKPOINT_NAMES[1]}), then run "
        "`python -m scantalk_addon install-weights FILE`, or pass `--checkpoint FILE`, "
        f"or set SCANTALK_CHECKPOINT=FILE (installed weights are looked up in {weights_dir()})"
    )


def existing_file(path: Path, origin: str) -> Path:
    if not path.exists():
        raise CheckpointError(
            f"checkpoint not found: {path} ({origin}); check the path, or " + weights_help()
        )
    if not path.is_file():
        raise CheckpointError(
            f"checkpoint is not a file: {path} ({origin}); give the .pth.tar file itself"
        )
    return path


def find_checkpoint(explicit: str | os.PathLike[str] | None = None) -> Path:
    """Resolve which checkpoint to use, in this order.

    1. `explicit` (e.g. `--checkpoint`); it must exist, a wrong path is an error, not a fallback.
    2. `$SCANTALK_CHECKPOINT` (same rule).
    3. In `weights_dir()`: the official names in order of preference, then any `*.pth.tar` (sorted).
    Otherwise `WeightsNotFoundError` explaining where to get the weights. Never random weights.
    """
    if explicit is not None and str(explicit) != "":
        return existing_file(Path(explicit).expanduser(), "given explicitly")
    env = os.environ.get("SCANTALK_CHECKPOINT")
    if env:
        return existing_file(Path(env).expanduser(), "from $SCANTALK_CHECKPOINT")
    wdir = weights_dir()
    for name in OFFICIAL_CHECKPOINT_NAMES:
        candidate = wdir / name
        if candidate.is_file():
            return candidate
    if wdir.is_dir():
        others = sorted(p for p in wdir.glob("*.pth.tar") if p.is_file())
        if others:
            return others[0]
    raise WeightsNotFoundError("no ScanTalk checkpoint found: " + weights_help())

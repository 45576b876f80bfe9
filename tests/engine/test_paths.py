"""paths: cache locations, checkpoint discovery order, the 'no weights' message, install-weights.

Every test points SCANTALK_CACHE_DIR at a tmp dir: the real user cache is never read or written.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from scantalk_addon import paths
from scantalk_addon.net import install
from scantalk_addon.errors import CheckpointError, WeightsNotFoundError


@pytest.fixture
def cache(tmp_path, monkeypatch) -> Path:
    root = tmp_path / "cache"
    monkeypatch.setenv("SCANTALK_CACHE_DIR", str(root))
    monkeypatch.delenv("SCANTALK_CHECKPOINT", raising=False)
    return root


def _touch(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"x")
    return path


def test_cache_dir_env_override_wins(cache):
    assert paths.user_cache_dir() == cache
    assert paths.operator_cache_dir() == cache / "operators"
    assert paths.weights_dir() == cache / "weights"


def test_linux_cache_dir_follows_xdg(monkeypatch, tmp_path):
    monkeypatch.delenv("SCANTALK_CACHE_DIR", raising=False)
    monkeypatch.setattr(paths.sys, "platform", "linux")
    monkeypatch.setattr(paths.Path, "home", classmethod(lambda cls: tmp_path / "home"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert paths.user_cache_dir() == tmp_path / "xdg" / "scantalk"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert paths.user_cache_dir() == tmp_path / "home" / ".cache" / "scantalk"


@pytest.mark.parametrize("platform, expected", [
    ("win32", ("LocalApp", "ScanTalk", "Cache")),
    ("darwin", ("Library", "Caches", "ScanTalk")),
])
def test_other_platform_cache_dirs(monkeypatch, tmp_path, platform, expected):
    monkeypatch.delenv("SCANTALK_CACHE_DIR", raising=False)
    monkeypatch.setattr(paths.sys, "platform", platform)
    monkeypatch.setenv("LOCALAPPDATA", str(tmp_path / "LocalApp"))
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setattr(paths.Path, "home", classmethod(lambda cls: tmp_path))
    assert paths.user_cache_dir().parts[-3:] == expected


def test_explicit_checkpoint_comes_first(cache, tmp_path, monkeypatch):
    explicit = _touch(tmp_path / "mine.pth.tar")
    monkeypatch.setenv("SCANTALK_CHECKPOINT", str(_touch(tmp_path / "env.pth.tar")))
    _touch(cache / "weights" / "scantalk_mse.pth.tar")
    assert paths.find_checkpoint(str(explicit)) == explicit


def test_missing_explicit_checkpoint_is_an_error_not_a_fallback(cache, tmp_path):
    _touch(cache / "weights" / "scantalk_mse.pth.tar")
    with pytest.raises(CheckpointError, match="not found") as info:
        paths.find_checkpoint(str(tmp_path / "typo.pth.tar"))
    assert not isinstance(info.value, WeightsNotFoundError)


def test_env_checkpoint_beats_installed_weights(cache, tmp_path, monkeypatch):
    env = _touch(tmp_path / "env.pth.tar")
    monkeypatch.setenv("SCANTALK_CHECKPOINT", str(env))
    _touch(cache / "weights" / "scantalk_mse_masked_velocity.pth.tar")
    assert paths.find_checkpoint(None) == env


def test_missing_env_checkpoint_is_an_error(cache, tmp_path, monkeypatch):
    monkeypatch.setenv("SCANTALK_CHECKPOINT", str(tmp_path / "gone.pth.tar"))
    _touch(cache / "weights" / "scantalk_mse.pth.tar")
    with pytest.raises(CheckpointError, match="SCANTALK_CHECKPOINT"):
        paths.find_checkpoint(None)


def test_installed_weights_discovery_order(cache):
    w = cache / "weights"
    _touch(w / "aaa.pth.tar")
    _touch(w / "zzz.pth.tar")
    assert paths.find_checkpoint(None) == w / "aaa.pth.tar"  # any *.pth.tar, sorted
    _touch(w / "scantalk_mse.pth.tar")
    assert paths.find_checkpoint(None) == w / "scantalk_mse.pth.tar"
    _touch(w / "scantalk_mse_masked_velocity.pth.tar")
    assert paths.find_checkpoint(None) == w / "scantalk_mse_masked_velocity.pth.tar"


def test_no_weights_message_says_where_and_how(cache):
    (cache / "weights").mkdir(parents=True)
    _touch(cache / "weights" / "notes.txt")  # not a checkpoint
    with pytest.raises(WeightsNotFoundError) as info:
        paths.find_checkpoint(None)
    msg = str(info.value)
    for needle in ("CC BY-NC 4.0", "Google Drive", "https://github.com/miccunifi/ScanTalk",
                   "scantalk_mse_masked_velocity.pth.tar", "scantalk_mse.pth.tar",
                   "install-weights", "--checkpoint", "SCANTALK_CHECKPOINT", str(cache / "weights")):
        assert needle in msg, needle


def test_paths_module_does_not_import_torch():
    import subprocess

    code = "import sys, scantalk_addon.paths; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=Path(__file__).resolve().parents[2], check=True)
    assert out.stdout.strip() == "False"


def test_install_weights_validates_and_copies_atomically(cache, oracle_dir):
    src = oracle_dir / "scantalk_random.pth.tar"
    dest = install.install_weights(src)
    assert dest == cache / "weights" / "scantalk_random.pth.tar"
    assert dest.read_bytes() == src.read_bytes()
    assert sorted(os.listdir(cache / "weights")) == ["scantalk_random.pth.tar"]  # no temp left
    assert paths.find_checkpoint(None) == dest


def test_install_weights_refuses_a_non_checkpoint_and_installs_nothing(cache, tmp_path):
    bad = tmp_path / "scantalk_mse.pth.tar"
    bad.write_bytes(b"this is not a checkpoint")
    with pytest.raises(CheckpointError):
        install.install_weights(bad)
    assert not (cache / "weights" / "scantalk_mse.pth.tar").exists()
    with pytest.raises(WeightsNotFoundError):
        paths.find_checkpoint(None)


def test_install_weights_missing_source(cache, tmp_path):
    with pytest.raises(CheckpointError, match="not found"):
        install.install_weights(tmp_path / "nothing.pth.tar")

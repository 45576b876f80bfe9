"""Fixtures of the training tests: tiny checkpoints and a studio folder made by a teacher network
(train_tiny.py), built once per session in a temporary folder; the operator cache goes there too."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from train_tiny import save_checkpoint, studio_folder, tiny_model


@pytest.fixture(scope="session", autouse=True)
def _private_cache(tmp_path_factory: pytest.TempPathFactory):
    """Keep the operator cache of these tests out of the user's cache."""
    old = os.environ.get("SCANTALK_CACHE_DIR")
    os.environ["SCANTALK_CACHE_DIR"] = str(tmp_path_factory.mktemp("cache"))
    yield
    if old is None:
        os.environ.pop("SCANTALK_CACHE_DIR", None)
    else:
        os.environ["SCANTALK_CACHE_DIR"] = old


@pytest.fixture(scope="session")
def tiny_dir(tmp_path_factory: pytest.TempPathFactory, oracle_dir: Path) -> Path:
    """teacher.pth.tar, student.pth.tar and data/ (3 training clips + 1 validation clip by the teacher)."""
    root = tmp_path_factory.mktemp("tiny")
    teacher = tiny_model(1)
    save_checkpoint(teacher, root / "teacher.pth.tar")
    save_checkpoint(tiny_model(2), root / "student.pth.tar")
    studio_folder(root / "data", oracle_dir / "speech_a_16k.wav", teacher)
    return root

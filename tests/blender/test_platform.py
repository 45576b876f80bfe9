"""The Blender line and the worker's interpreter (issue 10): the compatibility module on this line,
and the Engine Python preference."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def test_compat_module_on_this_line(blender, params):
    info = blender.run("compat", **params)
    v = tuple(info["version"])
    assert info["slotted_actions"] == (v >= (4, 4, 0))
    assert info["strip_api"] == ("strips" if v >= (4, 4, 0) else "sequences")
    assert (info["path_options"] == ["PATH_SUPPORTS_BLEND_RELATIVE"]) == (v >= (4, 5, 0))


@pytest.fixture(scope="session")
def bad_pythons(session_dir):
    d = session_dir / "bad-pythons"
    d.mkdir(exist_ok=True)
    not_python = d / "not-python"
    not_python.write_text("#!/bin/sh\necho 'this is not python' >&2\nexit 3\n")
    old = d / "python3.8"  # answers the probe as an old interpreter would
    old.write_text("#!/bin/sh\necho 'SCANTALK_PROBE {\"version\": [3, 8, 18], \"missing\": []}'\n")
    for f in (not_python, old):
        f.chmod(0o755)
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(d / "bare")], check=True)
    return {"not_python": str(not_python), "old_python": str(old), "bare_python": str(d / "bare" / "bin" / "python")}


def test_a_wrong_engine_python_is_refused_and_changes_nothing(blender, params, bad_pythons, python_line, extension_zip):
    info = blender.run("engine_python_refusals", **params, **bad_pythons)
    m, polls = info["messages"], info["polls"]
    for name in ("missing", "folder", "not_python", "old_python", "no_torch"):
        assert "Engine Python" in m[name], m[name]
    # What is visible without starting a process greys the button out (poll never runs the interpreter);
    # the rest is found when the button is pressed, by running it once.
    assert "does not exist" in polls["missing"] and "Engine Python" in polls["missing"]
    assert "is a folder" in polls["folder"]
    assert polls["not_python"] == polls["old_python"] == polls["no_torch"] == ""
    # The preferences row under Engine Python shows the same file-level problem.
    assert any("does not exist" in t for t in info["labels"]["missing"]), info["labels"]
    assert any("is a folder" in t for t in info["labels"]["folder"]), info["labels"]
    assert "-m pip install torch numpy scipy" in m["no_torch"]
    assert "$SCANTALK_ENGINE_PYTHON" in m["env_missing"] and "unset it" in m["env_missing"]
    # Blender's own Python lacks torch exactly where the zip carries none (linux py313 without the wheel).
    assert info["own_has_torch"] == (not extension_zip.endswith("-notorch.zip"))
    if not info["own_has_torch"]:
        assert "has no torch" in m["own_no_torch"] and "Engine Python" in m["own_no_torch"], m["own_no_torch"]
        assert "has no torch" in polls["own_no_torch"]
    assert info["job_dirs_left"] == []


def test_the_engine_python_runs_the_worker_isolated(blender, params):
    engine = sys.executable  # the interpreter running pytest: .venv, Python 3.11 with torch
    info = blender.run("engine_python_runs", engine_python=engine, **params)
    assert info["argv0"] == os.path.abspath(engine)
    # Only the extension's root: neither Blender's site-packages nor the extension's cp3xx wheels.
    assert info["pythonpath"] == info["ext_root"] and not info["pythonhome"], info
    assert info["frames"] > 10 and info["moved"] > 1e-4 and info["torch_loaded"] is False

"""The Engine Python preference: which interpreter runs the worker, and every way it can be wrong
(each refused with a message naming the problem and the fix, before anything starts)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from scantalk_addon.worker import enginepy, jobs
from scantalk_addon.worker.enginepy import EnginePythonError


def test_nothing_configured_means_blenders_own_python_with_its_path():
    assert enginepy.configured("", {}) is None
    eng = enginepy.resolve("", {})
    assert eng.executable == sys.executable and not eng.isolated  # this venv has torch, numpy, scipy


def test_the_preference_wins_over_the_environment_variable(tmp_path):
    env = {enginepy.ENV: str(tmp_path / "from-env")}
    assert enginepy.configured(str(tmp_path / "pref"), env) == (str(tmp_path / "pref"), "the Engine Python preference")
    assert enginepy.configured("  ", env) == (str(tmp_path / "from-env"), "$SCANTALK_ENGINE_PYTHON")


def test_a_working_foreign_python_is_isolated():
    eng = enginepy.resolve(sys.executable, {})
    assert eng.isolated and eng.executable == os.path.abspath(sys.executable)


@pytest.mark.parametrize("make, fragment", [
    (lambda d: d / "missing" / "python", "does not exist"),
    (lambda d: d, "is a folder, not a Python executable"),
    (lambda d: (d / "python").write_text("") or (d / "python"), "is not executable"),
])
def test_a_missing_folder_or_non_executable_path_is_refused_before_any_process(tmp_path, make, fragment):
    path = make(tmp_path)
    msg = enginepy.quick_problem(str(path), {})
    assert msg is not None and fragment in msg and "Engine Python" in msg and "clear it" in msg
    with pytest.raises(EnginePythonError, match=fragment):
        enginepy.resolve(str(path), {})


def test_the_environment_variable_is_named_in_its_fix(tmp_path):
    with pytest.raises(EnginePythonError, match=r"from \$SCANTALK_ENGINE_PYTHON\).*unset it"):
        enginepy.resolve("", {enginepy.ENV: str(tmp_path / "nope")})


def _script(tmp_path: Path, body: str) -> str:
    p = tmp_path / "python"
    p.write_text("#!/bin/sh\n" + body + "\n")
    p.chmod(0o755)
    return str(p)


def test_an_executable_that_is_not_python_is_refused(tmp_path):
    with pytest.raises(EnginePythonError, match=r"not a working Python \(exit code 3: no such thing\)"):
        enginepy.resolve(_script(tmp_path, "echo 'no such thing' >&2; exit 3"), {})


def test_a_python_older_than_3_11_is_refused(tmp_path):
    fake = _script(tmp_path, """echo 'SCANTALK_PROBE {"version": [3, 8, 18], "missing": []}'""")
    with pytest.raises(EnginePythonError, match=r"is Python 3\.8\.18, but ScanTalk's engine needs Python 3\.11"):
        enginepy.resolve(fake, {})


def test_a_real_python_without_torch_is_refused_naming_what_to_install(tmp_path):
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(tmp_path / "bare")], check=True)
    bare = str(tmp_path / "bare" / "bin" / "python")
    with pytest.raises(EnginePythonError, match=r"has no torch, numpy, scipy: install them into it") as exc:
        enginepy.resolve(bare, {})
    assert f"{bare} -m pip install torch numpy scipy" in str(exc.value)


def test_blenders_own_python_without_torch_says_to_set_the_preference(monkeypatch):
    monkeypatch.setattr(enginepy, "REQUIRED", ("torch", "no_such_module_scantalk"))
    msg = enginepy.quick_problem("", {})
    assert msg.startswith(f"Blender's own Python {sys.version_info[0]}.{sys.version_info[1]} has no no_such_module")
    assert "Engine Python" in msg and "$SCANTALK_ENGINE_PYTHON" in msg
    with pytest.raises(EnginePythonError, match="has no no_such_module_scantalk"):
        enginepy.resolve("", {})


def test_an_isolated_worker_gets_only_the_package_on_its_path(monkeypatch, tmp_path):
    monkeypatch.setenv("PYTHONHOME", "/blender/python")
    env = jobs.worker_environment([str(tmp_path)], isolated=True)
    assert env["PYTHONPATH"] == jobs.PACKAGE_PARENT and "PYTHONHOME" not in env
    own = jobs.worker_environment([str(tmp_path)])
    assert own["PYTHONPATH"].split(os.pathsep) == [jobs.PACKAGE_PARENT, str(tmp_path)]
    assert own["PYTHONHOME"] == "/blender/python"


def test_an_isolated_worker_really_sees_only_its_own_site_packages(tmp_path):
    """The child of an isolated job imports scantalk_addon, but not a module from the parent's path."""
    (tmp_path / "blender_only_mod.py").write_text("")
    code = ("import importlib.util, sys; import scantalk_addon; "
            "print(importlib.util.find_spec('blender_only_mod') is None)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env=jobs.worker_environment([str(tmp_path)], isolated=True), cwd=tmp_path.parent)
    assert r.returncode == 0 and r.stdout.strip() == "True", r.stdout + r.stderr

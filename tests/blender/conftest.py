"""Blender integration tests: the BUILT extension zip, installed for real into the bpy module.

Every scenario runs in its own subprocess of the bpy interpreter chosen with
`--bpy-python=PATH` or `$SCANTALK_BPY_PYTHON` (default: the repository's .venv, bpy 5.0.1), with
the zip of that interpreter's Python line (dist/scantalk-*-py311-linux_x64.zip for 4.2-5.0,
…-py313-linux_x64*.zip for 5.1+) unless `--extension-zip` names one:

    .venv/bin/python tools/build_extension.py                                   # both lines into dist/
    .venv/bin/python -m pytest tests/blender                                    # bpy 5.0.1
    .venv/bin/python -m pytest tests/blender --bpy-python=.venv-bpy42/bin/python  # bpy 4.2 LTS (`=`: see tools/test.sh)
    .venv/bin/python -m pytest tests/blender --bpy-python=.venv-bpy52/bin/python \
        --engine-python=.venv/bin/python                                        # bpy 5.2 LTS, worker on .venv's torch

`--engine-python=PATH` (or `$SCANTALK_ENGINE_PYTHON`) sets the Engine Python the scenarios' worker
runs under; needed where the line's zip carries no torch (linux py313 built without the wheel).

`--blender-line-role=primary|secondary` (or `$SCANTALK_BLENDER_LINE_ROLE`; default primary): what a line
runs. The primary line runs every test. A secondary line leaves out (deselects, so they are not collected
there: never skipped) the tests marked `primary_line`: engine and worker behaviour reached through
Blender whose Blender side another test covers on every line (docs/blender.md, *Tests*, says which and why).
tools/test.sh runs 5.0.1 as primary and 4.2, 4.5 and 5.2 as secondary.

The zip is installed once per session (torch's wheel is extracted then) into a session temp
BLENDER_USER_RESOURCES, which every scenario process reuses. A missing interpreter or zip FAILS
the tests; nothing is skipped.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
LINE_ROLES = ("primary", "secondary")


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("scantalk-blender")
    group.addoption("--bpy-python", default=None,
                    help="python interpreter with the bpy module (default: $SCANTALK_BPY_PYTHON or .venv/bin/python)")
    group.addoption("--extension-zip", default=None,
                    help="built extension zip (default: $SCANTALK_EXTENSION_ZIP or dist/'s linux zip of the bpy's "
                         "Python line)")
    group.addoption("--engine-python", default=None,
                    help="Engine Python for the worker (default: $SCANTALK_ENGINE_PYTHON, else Blender's own)")
    group.addoption("--blender-line-role", default=None, choices=LINE_ROLES,
                    help="primary: every test; secondary: without the tests marked primary_line (deselected) "
                         "(default: $SCANTALK_BLENDER_LINE_ROLE or primary)")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "primary_line: runs on the primary Blender line only; a secondary line "
                                       "(--blender-line-role=secondary) deselects it (see docs/blender.md)")


def line_role(config: pytest.Config) -> str:
    role = _option(config, "--blender-line-role", "SCANTALK_BLENDER_LINE_ROLE") or "primary"
    if role not in LINE_ROLES:
        raise pytest.UsageError(f"--blender-line-role / $SCANTALK_BLENDER_LINE_ROLE must be one of {LINE_ROLES}, "
                                f"not {role!r}")
    return role


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """A secondary line deselects the primary_line tests (they are not collected there, not skipped)."""
    if line_role(config) != "secondary":
        return
    left = [it for it in items if it.get_closest_marker("primary_line") is not None]
    if left:
        config.hook.pytest_deselected(items=left)
        items[:] = [it for it in items if it.get_closest_marker("primary_line") is None]


def pytest_report_header(config: pytest.Config) -> str:
    role = line_role(config)
    what = "every test" if role == "primary" else "without the primary_line tests (deselected, see docs/blender.md)"
    return f"scantalk blender line role: {role} ({what})"


def _option(config: pytest.Config, name: str, env: str):
    try:
        value = config.getoption(name)
    except ValueError:  # option not registered (conftest not loaded at start-up)
        value = None
    return value or os.environ.get(env)


@pytest.fixture(scope="session")
def bpy_python(pytestconfig: pytest.Config) -> str:
    py = _option(pytestconfig, "--bpy-python", "SCANTALK_BPY_PYTHON") or str(REPO / ".venv" / "bin" / "python")
    py = os.path.abspath(py)  # scenarios run in temp dirs; abspath, not resolve(): keep the venv's symlink
    if not Path(py).is_file():
        pytest.fail(f"bpy interpreter not found: {py} (create it, see docs/blender.md, or pass --bpy-python)",
                    pytrace=False)
    r = subprocess.run([py, "-c", "import importlib.util,sys; sys.exit(importlib.util.find_spec('bpy') is None)"],
                       capture_output=True, text=True)
    if r.returncode != 0:
        pytest.fail(f"{py} has no bpy module: {r.stderr.strip()}", pytrace=False)
    return py


@pytest.fixture(scope="session")
def python_line(bpy_python: str) -> str:
    """`py311` / `py313`: the Python line of the bpy interpreter (which zip it takes)."""
    out = subprocess.run([bpy_python, "-c", "import sys; print('py%d%d' % sys.version_info[:2])"],
                         capture_output=True, text=True, check=True).stdout.strip()
    return out


def line_zip(line: str) -> Path | None:
    found = sorted((REPO / "dist").glob(f"scantalk-*-{line}-linux_x64*.zip"), key=lambda p: p.stat().st_mtime)
    return found[-1] if found else None


@pytest.fixture(scope="session")
def extension_zip(pytestconfig: pytest.Config, python_line: str) -> str:
    z = _option(pytestconfig, "--extension-zip", "SCANTALK_EXTENSION_ZIP")
    if z is None:
        found = line_zip(python_line)
        if found is None:
            pytest.fail(f"no built {python_line} extension in dist/: run `.venv/bin/python tools/build_extension.py` "
                        "first", pytrace=False)
        z = str(found)
    if not Path(z).is_file():
        pytest.fail(f"extension zip not found: {z}", pytrace=False)
    return os.path.abspath(z)


@pytest.fixture(scope="session")
def oracle(oracle_dir: Path) -> dict:
    files = {"flame_ply": oracle_dir / "FLAME_sample.ply", "audio": oracle_dir / "speech_b_16k.wav",
             "checkpoint": oracle_dir / "scantalk_random.pth.tar", "expected": oracle_dir / "flame_speech_b_expected.npy"}
    missing = [str(p) for p in files.values() if not p.is_file()]
    if missing:
        pytest.fail(f"oracle files missing: {missing}", pytrace=False)
    return {k: str(v) for k, v in files.items()}


@pytest.fixture(scope="session")
def session_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("scantalk-blender")


@pytest.fixture(scope="session")
def short_audio(session_dir: Path, oracle: dict, cut_wav) -> str:
    """The first 0.7 s of the oracle speech: for tests that need a run but not the oracle."""
    return cut_wav(oracle["audio"], 0.7, out=session_dir / "short.wav")


class Blender:
    """Runs scenarios (tests/blender/scenarios.py) in fresh bpy processes sharing one install."""

    def __init__(self, python: str, user_resources: Path, work: Path, engine_python: str | None = None) -> None:
        self.python = python
        self.user_resources = user_resources
        self.work = work
        self.engine_python = engine_python
        self.calls = 0
        self.last_output = ""

    def env(self) -> dict[str, str]:
        env = dict(os.environ)
        env["BLENDER_USER_RESOURCES"] = str(self.user_resources)
        env["SCANTALK_CACHE_DIR"] = str(self.work / "engine-cache")  # no real user cache, no installed weights
        env.pop("SCANTALK_CHECKPOINT", None)
        env.pop("SCANTALK_ENGINE_PYTHON", None)
        if self.engine_python:
            env["SCANTALK_ENGINE_PYTHON"] = self.engine_python
        env["PYTHONNOUSERSITE"] = "1"
        # A private temp folder: the "no scantalk-job-* folder left" checks must not see the job
        # folders of other test sessions running on the same machine.
        tmp = self.work / "tmp"
        tmp.mkdir(parents=True, exist_ok=True)
        env["TMPDIR"] = str(tmp)
        # Bytecode kept, in the session's own folder: Blender extracts the extension's wheels without .pyc,
        # and with PYTHONDONTWRITEBYTECODE (tools/test.sh) every worker compiled torch from source again
        # (import torch 11 s instead of 3.6 s, dozens of workers per line). An artist's Blender writes the
        # .pyc on the first run just the same; the prefix writes nothing into the repository or the venvs.
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        env["PYTHONPYCACHEPREFIX"] = str(self.work / "pycache")
        return env

    def run(self, scenario: str, timeout: float = 900, **params) -> dict:
        self.calls += 1
        tmp = self.work / f"{scenario}-{self.calls}"
        tmp.mkdir(parents=True, exist_ok=True)
        params.setdefault("tmp", str(tmp))
        pfile = tmp / "params.json"
        pfile.write_text(json.dumps(params))
        r = subprocess.run([self.python, str(HERE / "driver.py"), scenario, str(pfile)], cwd=tmp, env=self.env(),
                           capture_output=True, text=True, timeout=timeout)
        self.last_output = r.stdout + r.stderr
        result = None
        for line in r.stdout.splitlines():
            if line.startswith("SCANTALK_RESULT "):
                result = json.loads(line[len("SCANTALK_RESULT "):])
        if r.returncode != 0 or result is None:
            pytest.fail(f"scenario {scenario!r} failed (exit {r.returncode}) under {self.python}\n"
                        f"--- stdout ---\n{r.stdout[-6000:]}\n--- stderr ---\n{r.stderr[-6000:]}", pytrace=False)
        return result


@pytest.fixture(scope="session")
def engine_python(pytestconfig: pytest.Config) -> str | None:
    py = _option(pytestconfig, "--engine-python", "SCANTALK_ENGINE_PYTHON")
    return os.path.abspath(py) if py else None


@pytest.fixture(scope="session")
def blender(bpy_python: str, extension_zip: str, session_dir: Path, engine_python: str | None) -> Blender:
    b = Blender(bpy_python, session_dir / "userres", session_dir, engine_python)
    info = b.run("install", zip=extension_zip, timeout=900)
    assert info["installed"] and not info["torch_loaded"]
    b.version = tuple(info["version"])
    worker = engine_python or "Blender's own Python"
    print(f"\n[scantalk] bpy {b.version} from {bpy_python}; installed {extension_zip}; worker under {worker}",
          file=sys.stderr)
    return b


@pytest.fixture(scope="session")
def other_line_zip(python_line: str) -> str:
    """The linux zip built for the OTHER Python line (Blender must refuse it)."""
    other = {"py311": "py313", "py313": "py311"}[python_line]
    z = line_zip(other)
    if z is None:
        pytest.fail(f"no {other} zip in dist/: tools/build_extension.py builds both lines", pytrace=False)
    return str(z)


@pytest.fixture
def bare_blender(bpy_python: str, session_dir: Path) -> Blender:
    """A runner whose user resources hold no ScanTalk install (for install-time tests)."""
    d = session_dir / f"userres-bare-{len(list(session_dir.glob('userres-bare-*')))}"
    return Blender(bpy_python, d, session_dir)


@pytest.fixture
def params(oracle: dict, short_audio: str) -> dict:
    return dict(oracle, short_audio=short_audio)

"""Which Python runs the worker: the Engine Python preference, checked before anything starts.

Default: Blender's own interpreter with Blender's `sys.path`, so the worker uses the extension's
bundled wheels. A studio can point the worker at a managed environment that has torch (the
*Engine Python* preference, else `$SCANTALK_ENGINE_PYTHON`). Such a "foreign" interpreter is
*isolated*: it gets only the extension's root on its path (to import `scantalk_addon`), never
Blender's site-packages or the extension's wheels, which are built for Blender's CPython and
would shadow or break its own torch/numpy/scipy.

`quick_problem()` is cheap (no subprocess) for `poll()`; `resolve()` also probes a foreign
interpreter in a subprocess (version, and that torch/numpy/scipy/scantalk_addon are findable —
found, not imported, so it takes ~50 ms). Stdlib only, no bpy.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from dataclasses import dataclass
from typing import Mapping

from ..errors import ScanTalkError
from .jobs import worker_environment

ENV = "SCANTALK_ENGINE_PYTHON"
MIN_VERSION = (3, 11)
#: What the worker imports besides the standard library and `scantalk_addon` itself.
REQUIRED = ("torch", "numpy", "scipy")
WHERE = "Edit > Preferences > Add-ons > ScanTalk > Engine Python"

# Runs under ANY interpreter the user names (even Python 2): keep it to syntax they all accept.
_PROBE = (
    "import sys, json\n"
    "out = {'version': list(sys.version_info[:3]), 'missing': None}\n"
    "try:\n"
    "    import importlib.util as u\n"
    "    out['missing'] = [m for m in sys.argv[1:] if u.find_spec(m) is None]\n"
    "except Exception as e:\n"
    "    out['error'] = repr(e)\n"
    "sys.stdout.write('SCANTALK_PROBE ' + json.dumps(out) + '\\n')\n"
)


class EnginePythonError(ScanTalkError):
    """The interpreter configured to run the worker cannot run it (missing, not Python, no torch)."""


@dataclass(frozen=True)
class EnginePython:
    executable: str
    isolated: bool  # True: only the extension's root on its path (a foreign interpreter)
    source: str  # "Blender's own Python", "the Engine Python preference" or "$SCANTALK_ENGINE_PYTHON"


def configured(preference: str = "", environ: Mapping[str, str] | None = None) -> tuple[str, str] | None:
    """(path, where it was set) of a foreign interpreter, or None for Blender's own."""
    env = os.environ if environ is None else environ
    if preference.strip():
        return os.path.abspath(os.path.expanduser(preference.strip())), "the Engine Python preference"
    if env.get(ENV, "").strip():
        return os.path.abspath(os.path.expanduser(env[ENV].strip())), f"${ENV}"
    return None


def _fix(source: str) -> str:
    if source == f"${ENV}":
        return f"set ${ENV} to a Python {MIN_VERSION[0]}.{MIN_VERSION[1]}+ with torch, numpy and scipy, or unset it"
    return (f"set {WHERE} to a Python {MIN_VERSION[0]}.{MIN_VERSION[1]}+ with torch, numpy and scipy, "
            "or clear it to use Blender's own Python")


def _file_problem(path: str, source: str) -> str | None:
    if not os.path.exists(path):
        return f"the Engine Python {path} (from {source}) does not exist: {_fix(source)}"
    if os.path.isdir(path):
        return (f"the Engine Python {path} (from {source}) is a folder, not a Python executable "
                f"(e.g. …/bin/python or python.exe): {_fix(source)}")
    if not os.access(path, os.X_OK):
        return f"the Engine Python {path} (from {source}) is not executable: {_fix(source)}"
    return None


def _own_missing() -> list[str]:
    return [m for m in REQUIRED if importlib.util.find_spec(m) is None]


def _own_problem() -> str | None:
    missing = _own_missing()
    if not missing:
        return None
    v = f"{sys.version_info[0]}.{sys.version_info[1]}"
    return (f"Blender's own Python {v} has no {', '.join(missing)}: this ScanTalk zip carries none for it "
            "(the Linux zip for Python 3.13 is built without torch unless PyTorch's CPU wheel is supplied). "
            f"Set {WHERE} (or ${ENV}) to a Python {MIN_VERSION[0]}.{MIN_VERSION[1]}+ with torch, numpy and "
            "scipy, or install a ScanTalk zip that bundles torch for this Blender")


def quick_problem(preference: str = "", environ: Mapping[str, str] | None = None) -> str | None:
    """Why the worker cannot start, from what is visible without starting a process; or None."""
    where = configured(preference, environ)
    if where is None:
        return _own_problem()
    return _file_problem(*where)


_PROBED_OK: dict[tuple[str, int, int], list[int]] = {}


def probe(path: str, environ: Mapping[str, str], timeout: float = 30.0) -> dict:
    """Run the probe under `path` with the worker's environment; the parsed report."""
    try:
        r = subprocess.run([path, "-c", _PROBE, *REQUIRED, "scantalk_addon"], capture_output=True, text=True,
                           timeout=timeout, env=dict(environ), stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        return {"error": f"it did not answer within {timeout:.0f} s"}
    except OSError as exc:
        return {"error": f"it cannot be started ({exc.strerror or exc})"}
    for line in r.stdout.splitlines():
        if line.startswith("SCANTALK_PROBE "):
            try:
                return json.loads(line[len("SCANTALK_PROBE "):])
            except ValueError:
                break
    tail = " | ".join(ln for ln in r.stderr.strip().splitlines()[-2:] if ln.strip())
    return {"error": f"it is not a working Python (exit code {r.returncode}{': ' + tail if tail else ''})"}


def resolve(preference: str = "", environ: Mapping[str, str] | None = None,
            worker_env: Mapping[str, str] | None = None) -> EnginePython:
    """The interpreter to run the worker with, checked; raises EnginePythonError naming the fix.

    `worker_env`: the environment the worker will get (the probe runs in the same one, so it sees
    what the worker will see); default: an isolated one with only `scantalk_addon` importable.
    """
    where = configured(preference, environ)
    if where is None:
        problem = _own_problem()
        if problem:
            raise EnginePythonError(problem)
        return EnginePython(sys.executable, False, "Blender's own Python")
    path, source = where
    problem = _file_problem(path, source)
    if problem:
        raise EnginePythonError(problem)
    st = os.stat(path)
    key = (path, st.st_mtime_ns, st.st_size)
    if key not in _PROBED_OK:
        rep = probe(path, worker_env if worker_env is not None else worker_environment(isolated=True))
        if "version" not in rep:
            raise EnginePythonError(f"the Engine Python {path} (from {source}): {rep.get('error')}: {_fix(source)}")
        version = tuple(rep["version"])
        if version[:2] < MIN_VERSION:
            raise EnginePythonError(
                f"the Engine Python {path} (from {source}) is Python {'.'.join(map(str, version))}, but ScanTalk's "
                f"engine needs Python {MIN_VERSION[0]}.{MIN_VERSION[1]} or newer: {_fix(source)}")
        missing = rep.get("missing")
        if missing is None:
            raise EnginePythonError(f"the Engine Python {path} (from {source}) could not be checked "
                                    f"({rep.get('error', 'no report')}): {_fix(source)}")
        if "scantalk_addon" in missing:
            raise EnginePythonError(f"the Engine Python {path} (from {source}) cannot find ScanTalk's engine on "
                                    "PYTHONPATH (its site customisation may reset the path): use a plain venv or "
                                    "conda Python")
        if missing:
            raise EnginePythonError(
                f"the Engine Python {path} (from {source}) has no {', '.join(missing)}: install them into it "
                f"(e.g. `{path} -m pip install torch numpy scipy`), or {_fix(source)}")
        _PROBED_OK[key] = list(version)
    return EnginePython(path, True, source)

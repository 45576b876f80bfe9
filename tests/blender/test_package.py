"""The built zip itself: what it holds, what it leaves out, and that Blender's tool validates it."""

import glob
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def _manifest(zf: zipfile.ZipFile) -> dict:
    return tomllib.loads(zf.read("blender_manifest.toml").decode("utf-8"))


def test_manifest_and_contents(extension_zip):
    with zipfile.ZipFile(extension_zip) as zf:
        names = zf.namelist()
        m = _manifest(zf)
    assert m["schema_version"] == "1.0.0" and m["id"] == "scantalk" and m["type"] == "add-on"
    assert m["license"] == ["SPDX:GPL-3.0-or-later"] and m["blender_version_min"] == "4.2.0"
    assert set(m["permissions"]) == {"files"} and len(m["permissions"]["files"]) <= 64
    assert m["build"]["generated"]["platforms"] == ["linux-x64"]
    wheels = m["build"]["generated"]["wheels"]
    assert sorted(w[2:] for w in wheels) == sorted(n for n in names if n.startswith("wheels/"))
    base = {Path(w).name.split("-")[0].lower() for w in wheels}
    assert {"torch", "scipy", "trimesh", "libigl", "sympy", "networkx", "jinja2", "markupsafe"} <= base
    assert "numpy" not in base, "numpy must come from Blender"
    assert any("+cpu" in w for w in wheels if "torch-" in w), "linux torch must be the CPU build"
    assert {"__init__.py", "blender_manifest.toml", "scantalk_addon/worker.py", "scantalk_addon/jobs.py",
            "scantalk_addon/timing.py", "operators/animate.py", "ui/panels.py"} <= set(names)
    top = {n.split("/")[0] for n in names}
    assert not top & {"tests", "tools", "bench", "docs", "samples", "dist", ".venv", ".venv-bpy42", ".git", ".ci"}, top
    assert not [n for n in names if "__pycache__" in n]


def test_blender_validates_the_zip(extension_zip, bpy_python):
    out = subprocess.run([bpy_python, "-c", "import importlib.util,os;"
                          "print(os.path.dirname(importlib.util.find_spec('bpy').origin))"],
                         capture_output=True, text=True, check=True).stdout.strip()
    cli = sorted(glob.glob(f"{out}/*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))[-1]
    r = subprocess.run([sys.executable, cli, "validate", extension_zip], capture_output=True, text=True)
    assert r.returncode == 0 and "Success" in r.stdout, r.stdout + r.stderr

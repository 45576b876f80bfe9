"""The built zip of the line under test: what it holds, what it leaves out, that this line's own
Blender tool validates it, and that the OTHER line's zip is refused at install time."""

import glob
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
LINE_RANGE = {"py311": ("4.2.0", "5.1.0"), "py313": ("5.1.0", None)}  # Blender's Python 3.11 / 3.13 releases


def _manifest(zf: zipfile.ZipFile) -> dict:
    return tomllib.loads(zf.read("blender_manifest.toml").decode("utf-8"))


def _bpy_version(bpy_python: str) -> tuple[int, ...]:
    out = subprocess.run([bpy_python, "-c", "import bpy; print(*bpy.app.version)"], capture_output=True,
                         text=True, check=True).stdout.split()
    return tuple(int(x) for x in out)


def _v(s: str) -> tuple[int, ...]:
    return tuple(int(x) for x in s.split("."))


def test_manifest_and_contents(extension_zip, python_line, bpy_python):
    with zipfile.ZipFile(extension_zip) as zf:
        names = zf.namelist()
        m = _manifest(zf)
    assert m["schema_version"] == "1.0.0" and m["id"] == "scantalk" and m["type"] == "add-on"
    assert m["license"] == ["SPDX:GPL-3.0-or-later"]
    assert set(m["permissions"]) == {"files"} and len(m["permissions"]["files"]) <= 64
    assert m["build"]["generated"]["platforms"] == ["linux-x64"]
    # The zip declares exactly its line's Blender range, and the Blender under test lies in it.
    lo, hi = LINE_RANGE[python_line]
    assert (m["blender_version_min"], m.get("blender_version_max")) == (lo, hi)
    version = _bpy_version(bpy_python)
    assert _v(lo) <= version and (hi is None or version < _v(hi)), (version, lo, hi)
    wheels = m["build"]["generated"]["wheels"]
    assert sorted(w[2:] for w in wheels) == sorted(n for n in names if n.startswith("wheels/"))
    # Every compiled wheel is for this line's CPython (or a stable-ABI one it loads).
    py = f"cp{python_line[2:]}"
    for w in wheels:
        tag, abi = Path(w).name[:-4].split("-")[-3:-1]
        assert tag.startswith("py3") or tag == py or ("abi3" in abi and int(tag[3:]) <= int(py[3:])), w
    base = {Path(w).name.split("-")[0].lower() for w in wheels}
    assert {"scipy", "trimesh", "libigl", "praat_parselmouth", "sympy", "networkx", "jinja2", "markupsafe"} <= base
    assert "numpy" not in base, "numpy must come from Blender"
    torch = [w for w in wheels if Path(w).name.startswith("torch-")]
    if extension_zip.endswith("-notorch.zip"):  # linux py313 built without PyTorch's CPU wheel
        assert torch == [] and python_line == "py313"
    else:
        assert len(torch) == 1 and "+cpu" in torch[0], "linux torch must be the CPU build"
    assert {"__init__.py", "blender_manifest.toml", "compat.py", "scantalk_addon/worker/__main__.py", "scantalk_addon/worker/child.py", "scantalk_addon/worker/jobs.py",
            "scantalk_addon/worker/enginepy.py", "scantalk_addon/motion/timing.py", "scantalk_addon/net/model.py", "operators/animate.py",
            "ui/panels.py"} <= set(names)
    top = {n.split("/")[0] for n in names}
    assert not top & {"tests", "tools", "bench", "docs", "samples", "dist", ".venv", ".venv-bpy42", ".venv-bpy45",
                      ".venv-bpy52", ".git", ".ci"}, top
    assert not [n for n in names if "__pycache__" in n]


def test_blender_validates_the_zip(extension_zip, bpy_python):
    """With the blender_ext.py of the line under test, run by that line's own interpreter."""
    out = subprocess.run([bpy_python, "-c", "import importlib.util,os;"
                          "print(os.path.dirname(importlib.util.find_spec('bpy').origin))"],
                         capture_output=True, text=True, check=True).stdout.strip()
    cli = sorted(glob.glob(f"{out}/*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))[-1]
    r = subprocess.run([bpy_python, cli, "validate", extension_zip], capture_output=True, text=True)
    assert r.returncode == 0 and "Success" in r.stdout, r.stdout + r.stderr


def test_the_other_lines_zip_is_refused_at_install(bare_blender, python_line, other_line_zip):
    b, z = bare_blender, other_line_zip
    other = {"py311": "py313", "py313": "py311"}[python_line]
    info = b.run("install_wrong_line", zip=z, timeout=600)
    assert not info["enabled"] and not info["unpacked"], info
    lo, hi = LINE_RANGE[other]
    reasons = [f"must be less than the maximum version ({hi})" if hi else None,
               f"doesn't meet the minimum supported version ({lo})",
               "isn't compatible with"]  # the Python-version check, where Blender makes it first
    assert any(r and r in b.last_output for r in reasons), b.last_output[-3000:]
    print(f"\n[scantalk] {Path(z).name} refused by bpy {info['version']}: "
          f"{[ln for ln in b.last_output.splitlines() if 'scantalk' in ln.lower()][:2]}", file=sys.stderr)

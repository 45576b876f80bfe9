"""tools/build_extension.py bundles every runtime requirement, Praat's praat-parselmouth included, for every
Python line and platform, and its closure check refuses a (line, platform) whose wheel is missing.

Network-free: the closure check runs on stand-in wheels (a zip with only METADATA, named as the real one).
The real wheels are checked where they are built (tests/blender/test_package.py on the built zip).
"""

from __future__ import annotations

import importlib.util
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("build_extension", REPO / "tools" / "build_extension.py")
build = sys.modules.setdefault("build_extension", importlib.util.module_from_spec(_spec))
_spec.loader.exec_module(build)  # registered first: its dataclasses look their module up

PLATFORM_TAG = {"linux-x64": "manylinux2014_x86_64", "windows-x64": "win_amd64", "macos-arm64": "macosx_11_0_arm64"}


def _canon(name: str) -> str:
    return name.lower().replace("_", "-").replace(".", "-")


def _pins(path: Path) -> dict[str, str]:
    pins = {}
    for line in path.read_text().splitlines():
        spec = line.split("#", 1)[0].strip()
        if spec:
            name, version = spec.split("==")
            pins[_canon(name)] = version
    return pins


def test_every_runtime_requirement_is_bundled_for_every_python_line():
    pins = _pins(REPO / "requirements.txt")
    assert pins["torch"] == build.TORCH_VERSION
    assert "praat-parselmouth" in pins
    for name, line in build.LINES.items():
        bundled = {_canon(k): v for k, v in (*line.binary.items(), *build.PURE.items())}
        missing = set(pins) - {"numpy", "torch"} - set(bundled)
        assert missing == set(), f"{name} bundles no wheel for {sorted(missing)}"
        # the zips ship the pitch tracker the engine tests run
        assert bundled["praat-parselmouth"] == pins["praat-parselmouth"], name


def _wheel(folder: Path, name: str, version: str, tags: str) -> Path:
    path = folder / f"{name.replace('-', '_')}-{version}-{tags}.whl"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr(f"{name.replace('-', '_')}-{version}.dist-info/METADATA",
                    f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n")
    return path


def _stand_ins(folder: Path, line_name: str, plat: str, leave_out: str = "", python_of: dict | None = None):
    line = build.LINES[line_name]
    wheels = [_wheel(folder, k, v, "py3-none-any") for k, v in build.PURE.items()]
    for k, v in {**line.binary, "torch": build.TORCH_VERSION}.items():
        if k != leave_out:
            tag = (python_of or {}).get(k, line.tag)
            wheels.append(_wheel(folder, k, v, f"{tag}-{tag}-{PLATFORM_TAG[plat]}"))
    return wheels


@pytest.mark.parametrize("plat", sorted(PLATFORM_TAG))
@pytest.mark.parametrize("line_name", sorted(build.LINES))
def test_each_line_and_platform_needs_its_own_parselmouth_wheel(tmp_path, line_name, plat):
    assert "praat-parselmouth" in build.LINES[line_name].binary
    full = tmp_path / "full"
    full.mkdir()
    build.check_closure(_stand_ins(full, line_name, plat), line_name, plat, torch_required=True)  # passes

    without = tmp_path / "without"
    without.mkdir()
    with pytest.raises(SystemExit, match="no praat-parselmouth wheel"):
        build.check_closure(_stand_ins(without, line_name, plat, leave_out="praat-parselmouth"), line_name, plat,
                            torch_required=True)

    other = {"py311": "cp313", "py313": "cp311"}[line_name]  # another CPython's wheel does not count
    wrong = tmp_path / "wrong"
    wrong.mkdir()
    with pytest.raises(SystemExit, match="no praat-parselmouth wheel"):
        build.check_closure(_stand_ins(wrong, line_name, plat, python_of={"praat-parselmouth": other}), line_name,
                            plat, torch_required=True)

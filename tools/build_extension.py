#!/usr/bin/env python3
"""Build the ScanTalk Blender extension: gather wheels, write the manifest's wheel list, build, validate.

    python tools/build_extension.py [--platform linux-x64] [--output-dir dist] [--offline]

1. Gathers the runtime wheels into `wheels/` (emptied first): torch CPU, scipy, trimesh, libigl
   and everything they require, for CPython 3.11 (Blender 4.2 LTS - 5.0). numpy is NOT bundled:
   Blender ships it (4.2: 1.24.x, 5.0: 1.26.x) and its own copy always wins on sys.path, so the
   pins below are chosen to work with numpy >= 1.23.5 (scipy 1.15.3 is the newest scipy that does).
   torch for linux-x64 is the local CPU wheel (PyPI's linux torch is the multi-GB CUDA build).
2. Checks the closure: every `Requires-Dist` of every bundled wheel (markers evaluated for
   CPython 3.11 on the platform) is satisfied by a bundled wheel or by Blender's numpy.
3. Rewrites only the block between `# BEGIN wheels` and `# END wheels` in blender_manifest.toml
   (the rest is hand-edited) and re-reads the file with tomllib to check the result.
4. Builds per-platform zips with Blender's own extension tool from the bpy module
   (`<bpy>/<ver>/scripts/addons_core/bl_pkg/cli/blender_ext.py build --split-platforms`) and
   `validate`s each zip. Prints the zip sizes (also written to <output-dir>/sizes.json).

By default only linux-x64 is built: it is the platform CI runs the zip on. `--platform all` also
builds windows-x64 and macos-arm64 (torch from PyPI, which is the CPU build there); those zips are
validated but not run-tested (no such machine here).
"""

from __future__ import annotations

import argparse
import email.parser
import glob
import json
import os
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MANIFEST = REPO / "blender_manifest.toml"
WHEELS = REPO / "wheels"
BEGIN, END = "# BEGIN wheels", "# END wheels"

TORCH_VERSION = "2.13.0"
DEFAULT_TORCH_WHEEL = "/opt/wheels/torch-2.13.0+cpu-cp311-cp311-manylinux_2_28_x86_64.whl"

#: Pure-Python wheels (py3-none-any), shared by every platform zip.
PURE = {
    "trimesh": "5.2.4",
    "sympy": "1.14.0",
    "mpmath": "1.3.0",
    "networkx": "3.6.1",
    "jinja2": "3.1.6",
    "fsspec": "2026.9.0",
    "filelock": "4.4.2",
    "typing_extensions": "4.16.0",
    "setuptools": "84.2.1",
}
#: Compiled wheels, one per platform.
BINARY = {
    "scipy": "1.15.3",  # numpy >=1.23.5,<2.5: Blender 4.2's 1.24 and 5.0's 1.26
    "libigl": "2.6.3",
    "MarkupSafe": "3.0.4",
}
#: Provided by Blender itself, never bundled.
PROVIDED_BY_BLENDER = {"numpy"}

PLATFORMS = {
    # Blender platform -> (pip --platform tags, best first; environment markers)
    "linux-x64": (["manylinux_2_28_x86_64", "manylinux_2_17_x86_64", "manylinux2014_x86_64"],
                  {"sys_platform": "linux", "platform_system": "Linux", "platform_machine": "x86_64",
                   "os_name": "posix"}),
    # PyPI's torch for Windows and macOS is the CPU build. torch 2.13.0 for macOS needs macOS 14+.
    "windows-x64": (["win_amd64"],
                    {"sys_platform": "win32", "platform_system": "Windows", "platform_machine": "AMD64",
                     "os_name": "nt"}),
    "macos-arm64": (["macosx_12_0_arm64", "macosx_11_0_arm64", "macosx_14_0_arm64"],
                    {"sys_platform": "darwin", "platform_system": "Darwin", "platform_machine": "arm64",
                     "os_name": "posix"}),
}
#: Built and run-tested in CI (the default). The others are built and validated on request
#: (`--platform all`) but cannot be run here: no Windows or macOS machine.
TESTED_PLATFORMS = ["linux-x64"]
PYTHON = {"python_version": "3.11", "python_full_version": "3.11.9", "implementation_name": "cpython",
          "platform_python_implementation": "CPython"}


def log(msg: str) -> None:
    print(f"[build_extension] {msg}", flush=True)


def run(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    log(" ".join(cmd))
    return subprocess.run(cmd, check=True, **kw)


def pip_download(specs: list[str], dest: Path, platform_tags: list[str] | None) -> None:
    cmd = [sys.executable, "-m", "pip", "download", "--only-binary=:all:", "--no-deps", "-d", str(dest)]
    if platform_tags:
        for tag in platform_tags:
            cmd += ["--platform", tag]
        cmd += ["--python-version", "3.11", "--implementation", "cp", "--abi", "cp311"]
    run(cmd + specs)


def gather_wheels(platforms: list[str], torch_wheel: Path, offline: bool) -> list[Path]:
    if offline:
        found = sorted(WHEELS.glob("*.whl"))
        if not found:
            raise SystemExit("--offline: wheels/ is empty; run once without --offline")
        return found
    if WHEELS.exists():
        shutil.rmtree(WHEELS)
    WHEELS.mkdir()
    pip_download([f"{k}=={v}" for k, v in PURE.items()], WHEELS, None)
    for plat in platforms:
        tags, _markers = PLATFORMS[plat]
        pip_download([f"{k}=={v}" for k, v in BINARY.items()], WHEELS, tags)
        if plat == "linux-x64":  # PyPI's linux torch is the CUDA build: use the local CPU wheel
            if not torch_wheel.is_file():
                raise SystemExit(f"torch CPU wheel not found: {torch_wheel} (set --torch-wheel)")
            shutil.copy2(torch_wheel, WHEELS / torch_wheel.name)
        else:
            pip_download([f"torch=={TORCH_VERSION}"], WHEELS, tags)
    return sorted(WHEELS.glob("*.whl"))


def _metadata(wheel: Path):
    with zipfile.ZipFile(wheel) as zf:
        name = next(n for n in zf.namelist() if n.endswith(".dist-info/METADATA") and n.count("/") == 1)
        return email.parser.Parser().parsestr(zf.read(name).decode("utf-8"))


def wheel_platform(wheel: Path) -> str | None:
    """The Blender platform of a wheel file name, or None for a pure (any-platform) wheel."""
    tag = wheel.name[:-4].split("-")[-1]
    if tag == "any":
        return None
    if "linux" in tag and "x86_64" in tag:
        return "linux-x64"
    if tag == "win_amd64":
        return "windows-x64"
    if tag.startswith("macosx") and "arm64" in tag:
        return "macos-arm64"
    raise SystemExit(f"{wheel.name}: platform tag {tag!r} is not one ScanTalk builds for")


def check_closure(wheels: list[Path], platforms: list[str]) -> None:
    """For each platform: every requirement of its wheels is bundled for it (or is Blender's numpy)."""
    from pip._vendor.packaging.requirements import Requirement
    from pip._vendor.packaging.utils import canonicalize_name
    from pip._vendor.packaging.version import Version

    meta = {w: _metadata(w) for w in wheels}
    problems = []
    for plat in platforms:
        mine = [w for w in wheels if wheel_platform(w) in (None, plat)]
        have = {canonicalize_name(meta[w]["Name"]): Version(meta[w]["Version"]) for w in mine}
        if "torch" not in have:
            problems.append(f"{plat}: no torch wheel")
        env = dict(PYTHON, **PLATFORMS[plat][1], extra="")
        for w in mine:
            for req_s in meta[w].get_all("Requires-Dist") or []:
                req = Requirement(req_s)
                if req.marker is not None and not req.marker.evaluate(env):
                    continue
                name = canonicalize_name(req.name)
                if name in PROVIDED_BY_BLENDER:
                    for blender_numpy in ("1.24.3", "1.26.4"):
                        if req.specifier and not req.specifier.contains(blender_numpy, prereleases=True):
                            problems.append(f"{w.name} needs {req_s}, Blender ships numpy {blender_numpy}")
                    continue
                if name not in have:
                    problems.append(f"{plat}: {w.name} requires {req_s}, which is not bundled")
                elif req.specifier and not req.specifier.contains(have[name], prereleases=True):
                    problems.append(f"{plat}: {w.name} requires {req_s}, bundled {name} {have[name]}")
    stray = [w.name for w in wheels if wheel_platform(w) not in (None, *platforms)]
    if stray:
        problems.append(f"wheels for platforms not being built: {stray}")
    if problems:
        raise SystemExit("wheel closure check failed:\n  " + "\n  ".join(problems))
    log(f"closure ok: {len(wheels)} wheels for {', '.join(platforms)}; numpy left to Blender")


def write_manifest_wheels(wheels: list[Path], platforms: list[str]) -> None:
    text = MANIFEST.read_text(encoding="utf-8")
    if text.count(BEGIN) != 1 or text.count(END) != 1:
        raise SystemExit(f"{MANIFEST} must contain one '{BEGIN}' line and one '{END}' line")
    head, rest = text.split(BEGIN, 1)
    begin_line, rest = rest.split("\n", 1)
    _old, tail = rest.split(END, 1)
    entries = [f"./wheels/{w.name}" for w in wheels]
    block = (f"platforms = {json.dumps(platforms)}\n"
             "wheels = [\n" + "".join(f"  {json.dumps(e)},\n" for e in entries) + "]\n")
    new = head + BEGIN + begin_line + "\n" + block + END + tail
    parsed = tomllib.loads(new)
    if parsed.get("wheels") != entries or parsed.get("platforms") != platforms:
        raise SystemExit("generated manifest does not parse back to the wheel list")
    MANIFEST.write_text(new, encoding="utf-8")
    log(f"manifest: {len(entries)} wheels, platforms {platforms}")


def find_blender_ext(bpy_python: str | None) -> Path:
    if bpy_python:
        out = subprocess.run([bpy_python, "-c", "import importlib.util,os;"
                              "print(os.path.dirname(importlib.util.find_spec('bpy').origin))"],
                             check=True, capture_output=True, text=True).stdout.strip()
        bpy_dir = Path(out)
    else:
        import importlib.util

        spec = importlib.util.find_spec("bpy")
        if spec is None or spec.origin is None:
            raise SystemExit("bpy not found: run with the project's .venv python or pass --bpy-python")
        bpy_dir = Path(spec.origin).parent
    hits = sorted(glob.glob(str(bpy_dir / "*" / "scripts" / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py")))
    if not hits:
        raise SystemExit(f"blender_ext.py not found under {bpy_dir}")
    return Path(hits[-1])


def build(cli: Path, out_dir: Path) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)  # blender_ext.py does not create it
    for old in out_dir.glob("scantalk-*.zip"):
        old.unlink()
    run([sys.executable, str(cli), "validate", str(REPO)])
    run([sys.executable, str(cli), "build", "--split-platforms", "--source-dir", str(REPO),
         "--output-dir", str(out_dir)])
    zips = sorted(out_dir.glob("scantalk-*.zip"))
    if not zips:
        raise SystemExit(f"no zip was built in {out_dir}")
    for z in zips:
        run([sys.executable, str(cli), "validate", str(z)])
    return zips


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--platform", action="append", choices=sorted(PLATFORMS) + ["all"],
                    help=f"default: {', '.join(TESTED_PLATFORMS)} (the run-tested ones); 'all' adds Windows and macOS")
    ap.add_argument("--output-dir", default=str(REPO / "dist"))
    ap.add_argument("--torch-wheel", default=os.environ.get("SCANTALK_TORCH_WHEEL", DEFAULT_TORCH_WHEEL))
    ap.add_argument("--bpy-python", default=None, help="interpreter whose bpy provides blender_ext.py")
    ap.add_argument("--offline", action="store_true", help="reuse wheels/ as it is")
    args = ap.parse_args(argv)
    platforms = args.platform or list(TESTED_PLATFORMS)
    if "all" in platforms:
        platforms = list(PLATFORMS)

    wheels = gather_wheels(platforms, Path(args.torch_wheel), args.offline)
    check_closure(wheels, platforms)
    write_manifest_wheels(wheels, platforms)
    zips = build(find_blender_ext(args.bpy_python), Path(args.output_dir))
    sizes = {z.name: z.stat().st_size for z in zips}
    for name, size in sizes.items():
        log(f"{name}: {size / 2**20:.1f} MiB ({size} bytes)")
    (Path(args.output_dir) / "sizes.json").write_text(json.dumps(sizes, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

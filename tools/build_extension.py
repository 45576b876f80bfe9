#!/usr/bin/env python3
"""Build the ScanTalk Blender extension: gather wheels, write the manifest per Python line, build, validate.

    python tools/build_extension.py [--line py311|py313|all] [--platform linux-x64|windows-x64|macos-arm64|all]
        [--torch-wheel PATH]... [--torch-index URL] [--output-dir dist] [--offline]

Blender embeds one Python per release line, and compiled wheels (torch, scipy, libigl, praat-parselmouth)
are built for one CPython, so there is one zip per (Python line, platform):

| line  | Blender                 | Python | numpy Blender ships | zip                                  |
|-------|-------------------------|--------|---------------------|--------------------------------------|
| py311 | 4.2 LTS - 5.0 (4.5 LTS) | 3.11   | 1.24 (4.2), 1.26    | scantalk-<v>-py311-<platform>.zip    |
| py313 | 5.1+ (5.2 LTS)          | 3.13   | 2.x                 | scantalk-<v>-py313-<platform>.zip    |

Each zip's manifest carries its line's `blender_version_min`/`blender_version_max`, so Blender refuses
the wrong zip at install time. (Blender's extension tool would also accept ONE zip carrying both wheel
sets — `bl_pkg` installs only the wheels whose CPython tag matches the running Blender — but that zip
would hold two torch builds, ~430 MB for linux-x64; see docs/blender.md.)

1. Gathers the runtime wheels into `wheels/` (emptied first): torch CPU, scipy, trimesh, libigl,
   praat-parselmouth (Praat's pitch tracker, audio/prosody.py) and everything they require. numpy is
   NOT bundled: Blender ships it and its copy always wins on sys.path; the scipy pins below (and
   praat-parselmouth's numpy>=1.7) accept every numpy the line's Blenders ship.
   torch: Windows and macOS take PyPI's (CPU) build. PyPI's linux torch is the multi-GB CUDA build,
   so linux-x64 takes a CPU wheel given with `--torch-wheel PATH` (repeatable, one per Python line;
   default: the cp311 wheel on this machine's disk) or downloaded from `--torch-index URL`
   (PyTorch's own index, https://download.pytorch.org/whl/cpu).
   Without a linux cp313 CPU wheel the py313 linux zip is built WITHOUT torch, named `-notorch`,
   with a loud warning: its worker needs the Engine Python preference (an interpreter with torch).
2. Checks the closure per (line, platform): every `Requires-Dist` of every bundled wheel (markers
   evaluated for that CPython and platform) is bundled or is Blender's numpy.
3. Per line, rewrites only the block between `# BEGIN generated` and `# END generated` in
   blender_manifest.toml (the rest is hand-edited), re-reads it with tomllib, builds the zips with
   that line's own Blender tool (`<bpy>/<ver>/scripts/addons_core/bl_pkg/cli/blender_ext.py build
   --split-platforms`, from the bpy module of `--bpy311`/`--bpy313`) and `validate`s each zip with it.
   Afterwards the manifest is restored as it was (committed: the py311 linux-x64 state).
4. Prints the zip sizes (also written to <output-dir>/sizes.json).

No arguments: both lines for linux-x64, the platform CI runs. `--platform all` adds windows-x64 and
macos-arm64 (validated, not run-tested: no such machine here).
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
import tempfile
import tomllib
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MANIFEST = REPO / "blender_manifest.toml"
WHEELS = REPO / "wheels"
BEGIN, END = "# BEGIN generated", "# END generated"

TORCH_VERSION = "2.13.0"
DEFAULT_TORCH_WHEELS = ["/opt/wheels/torch-2.13.0+cpu-cp311-cp311-manylinux_2_28_x86_64.whl"]


@dataclass(frozen=True)
class Line:
    """One Blender Python line: which Blenders, which CPython, which numpy they ship."""

    python: str  # "3.11"
    blender_min: str
    blender_max: str | None  # exclusive, as Blender reads it
    numpy: tuple[str, ...]  # numpy versions the line's Blenders ship (oldest, newest)
    binary: dict[str, str] = field(default_factory=dict)  # compiled wheels, one per platform
    venv: str = ""  # the repository venv whose bpy provides this line's blender_ext.py

    @property
    def tag(self) -> str:
        return "cp" + self.python.replace(".", "")


LINES = {
    # 4.2 ships numpy 1.24.3, 4.5/5.0 1.26.4; scipy 1.15.3 is the newest scipy that accepts numpy 1.24.
    "py311": Line("3.11", "4.2.0", "5.1.0", ("1.24.3", "1.26.4"),
                  {"scipy": "1.15.3", "libigl": "2.6.3", "MarkupSafe": "3.0.4", "praat-parselmouth": "0.4.7"}, ".venv"),
    # 5.1+ require numpy >= 2.2 (bpy 5.2.3: numpy<3.0,>=2.2).
    "py313": Line("3.13", "5.1.0", None, ("2.2.0", "2.3.4", "2.5.5"),
                  {"scipy": "1.17.1", "libigl": "2.6.3", "MarkupSafe": "3.0.4", "praat-parselmouth": "0.4.7"},
                  ".venv-bpy52"),
}

#: Pure-Python wheels (py3-none-any), shared by every zip.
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
#: Built and run-tested in CI (the default). The others are built and validated on request.
TESTED_PLATFORMS = ["linux-x64"]


def log(msg: str) -> None:
    print(f"[build_extension] {msg}", flush=True)


def warn_loudly(msg: str) -> None:
    bar = "!" * 100
    print(f"\n{bar}\n[build_extension] WARNING: {msg}\n{bar}\n", file=sys.stderr, flush=True)


def run(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    log(" ".join(cmd))
    return subprocess.run(cmd, check=True, **kw)


def pip_download(specs: list[str], dest: Path, platform_tags: list[str] | None = None, line: Line | None = None,
                 index_url: str | None = None) -> None:
    cmd = [sys.executable, "-m", "pip", "download", "--only-binary=:all:", "--no-deps", "-d", str(dest)]
    if platform_tags:
        assert line is not None
        for tag in platform_tags:
            cmd += ["--platform", tag]
        cmd += ["--python-version", line.python, "--implementation", "cp", "--abi", line.tag]
    if index_url:
        cmd += ["--index-url", index_url]
    run(cmd + specs)


# ----------------------------------------------------------------------------- wheel names


def _tags(wheel: Path) -> tuple[str, str, str]:
    parts = wheel.name[:-4].split("-")
    return parts[-3], parts[-2], parts[-1]


def wheel_platform(wheel: Path) -> str | None:
    """The Blender platform of a wheel file name, or None for a pure (any-platform) wheel."""
    tag = _tags(wheel)[2]
    if tag == "any":
        return None
    if "linux" in tag and "x86_64" in tag:
        return "linux-x64"
    if tag == "win_amd64":
        return "windows-x64"
    if tag.startswith("macosx") and "arm64" in tag:
        return "macos-arm64"
    raise SystemExit(f"{wheel.name}: platform tag {tag!r} is not one ScanTalk builds for")


def wheel_python(wheel: Path) -> str | None:
    """`cp311`-style tag of a compiled wheel, None for a pure `py3` one."""
    tag = _tags(wheel)[0]
    if tag.startswith("cp"):
        return tag
    if tag.startswith("py3"):
        return None
    raise SystemExit(f"{wheel.name}: python tag {tag!r} is not one ScanTalk builds for")


def wheel_fits(wheel: Path, line: Line) -> bool:
    """Whether `line`'s CPython loads the wheel: pure, its own tag, or a stable-ABI (abi3) wheel for
    an older CPython (libigl ships `cp312-abi3`), as Blender's own wheel filter decides."""
    tag = wheel_python(wheel)
    if tag is None or tag == line.tag:
        return True
    return "abi3" in _tags(wheel)[1].split(".") and int(tag[3:]) <= int(line.tag[3:])


def wheels_for(wheels: list[Path], line: Line, plat: str) -> list[Path]:
    return [w for w in wheels if wheel_platform(w) in (None, plat) and wheel_fits(w, line)]


def zip_name(version: str, line_name: str, plat: str, has_torch: bool) -> str:
    return f"scantalk-{version}-{line_name}-{plat.replace('-', '_')}{'' if has_torch else '-notorch'}.zip"


# ----------------------------------------------------------------------------- gathering


def _torch_wheel_line(path: Path) -> str:
    tag = wheel_python(path)
    for name, line in LINES.items():
        if line.tag == tag:
            return name
    raise SystemExit(f"--torch-wheel {path}: {tag} is not a Python line ScanTalk builds ({', '.join(LINES)})")


def gather_wheels(lines: list[str], platforms: list[str], torch_wheels: list[Path], torch_index: str | None,
                  offline: bool) -> list[Path]:
    """Everything into wheels/; returns the wheels found there afterwards."""
    if offline:
        found = sorted(WHEELS.glob("*.whl"))
        if not found:
            raise SystemExit("--offline: wheels/ is empty; run once without --offline")
        return found
    local: dict[str, Path] = {}
    for p in torch_wheels:
        if not p.is_file():
            raise SystemExit(f"torch CPU wheel not found: {p} (give an existing file with --torch-wheel)")
        if wheel_platform(p) != "linux-x64" or "+cpu" not in p.name:
            raise SystemExit(f"--torch-wheel {p.name}: expected a linux x86_64 CPU build (torch-…+cpu-…manylinux…)")
        local[_torch_wheel_line(p)] = p
    if WHEELS.exists():
        shutil.rmtree(WHEELS)
    WHEELS.mkdir()
    pip_download([f"{k}=={v}" for k, v in PURE.items()], WHEELS)
    for name in lines:
        line = LINES[name]
        for plat in platforms:
            tags, _markers = PLATFORMS[plat]
            pip_download([f"{k}=={v}" for k, v in line.binary.items()], WHEELS, tags, line)
            if plat != "linux-x64":
                pip_download([f"torch=={TORCH_VERSION}"], WHEELS, tags, line)  # PyPI's is the CPU build there
            elif name in local:
                shutil.copy2(local[name], WHEELS / local[name].name)
            elif torch_index:
                pip_download([f"torch=={TORCH_VERSION}+cpu"], WHEELS, tags, line, index_url=torch_index)
            else:
                warn_loudly(
                    f"no linux-x64 CPU torch wheel for Python {line.python} ({line.tag}): the {name} linux zip is built "
                    "WITHOUT torch (named '-notorch'). Its worker runs only with the Engine Python preference "
                    "(or $SCANTALK_ENGINE_PYTHON) pointing at an interpreter that has torch; Blender's own Python "
                    f"says so at run time. For a release, pass --torch-wheel torch-{TORCH_VERSION}+cpu-{line.tag}-"
                    f"{line.tag}-manylinux_2_28_x86_64.whl or --torch-index https://download.pytorch.org/whl/cpu."
                )
    return sorted(WHEELS.glob("*.whl"))


# ----------------------------------------------------------------------------- closure


def _metadata(wheel: Path):
    with zipfile.ZipFile(wheel) as zf:
        name = next(n for n in zf.namelist() if n.endswith(".dist-info/METADATA") and n.count("/") == 1)
        return email.parser.Parser().parsestr(zf.read(name).decode("utf-8"))


def check_closure(wheels: list[Path], line_name: str, plat: str, torch_required: bool) -> None:
    """Every requirement of the (line, platform) wheels is bundled for it, or is Blender's numpy."""
    from pip._vendor.packaging.requirements import Requirement
    from pip._vendor.packaging.utils import canonicalize_name
    from pip._vendor.packaging.version import Version

    line = LINES[line_name]
    mine = wheels_for(wheels, line, plat)
    meta = {w: _metadata(w) for w in mine}
    have = {canonicalize_name(meta[w]["Name"]): Version(meta[w]["Version"]) for w in mine}
    problems = []
    if torch_required and "torch" not in have:
        problems.append("no torch wheel")
    for need in line.binary:
        if canonicalize_name(need) not in have:
            problems.append(f"no {need} wheel")
    env = dict(PLATFORMS[plat][1], python_version=line.python, python_full_version=f"{line.python}.0",
               implementation_name="cpython", platform_python_implementation="CPython", extra="")
    for w in mine:
        for req_s in meta[w].get_all("Requires-Dist") or []:
            req = Requirement(req_s)
            if req.marker is not None and not req.marker.evaluate(env):
                continue
            name = canonicalize_name(req.name)
            if name in PROVIDED_BY_BLENDER:
                for blender_numpy in line.numpy:
                    if req.specifier and not req.specifier.contains(blender_numpy, prereleases=True):
                        problems.append(f"{w.name} needs {req_s}, a Blender of this line ships numpy {blender_numpy}")
                continue
            if name not in have:
                problems.append(f"{w.name} requires {req_s}, which is not bundled")
            elif req.specifier and not req.specifier.contains(have[name], prereleases=True):
                problems.append(f"{w.name} requires {req_s}, bundled {name} {have[name]}")
    if problems:
        raise SystemExit(f"wheel closure check failed for {line_name} {plat}:\n  " + "\n  ".join(problems))
    log(f"closure ok: {line_name} {plat}: {len(mine)} wheels; numpy left to Blender ({', '.join(line.numpy)})")


# ----------------------------------------------------------------------------- manifest


def generated_block(line: Line, platforms: list[str], wheels: list[Path]) -> tuple[str, dict]:
    entries = [f"./wheels/{w.name}" for w in wheels]
    want = {"blender_version_min": line.blender_min, "platforms": platforms, "wheels": entries}
    text = f"blender_version_min = {json.dumps(line.blender_min)}\n"
    if line.blender_max:
        want["blender_version_max"] = line.blender_max
        text += f"blender_version_max = {json.dumps(line.blender_max)}\n"
    text += (f"platforms = {json.dumps(platforms)}\n"
             "wheels = [\n" + "".join(f"  {json.dumps(e)},\n" for e in entries) + "]\n")
    return text, want


def write_manifest(original: str, line: Line, platforms: list[str], wheels: list[Path]) -> None:
    if original.count(BEGIN) != 1 or original.count(END) != 1:
        raise SystemExit(f"{MANIFEST} must contain one '{BEGIN}' line and one '{END}' line")
    head, rest = original.split(BEGIN, 1)
    begin_line, rest = rest.split("\n", 1)
    _old, tail = rest.split(END, 1)
    block, want = generated_block(line, platforms, wheels)
    new = head + BEGIN + begin_line + "\n" + block + END + tail
    parsed = tomllib.loads(new)
    if {k: parsed.get(k) for k in want} != want or ("blender_version_max" in parsed) != bool(line.blender_max):
        raise SystemExit("generated manifest does not parse back to the generated fields")
    MANIFEST.write_text(new, encoding="utf-8")
    log(f"manifest: Blender {line.blender_min}..{line.blender_max or ''}, {len(wheels)} wheels, platforms {platforms}")


# ----------------------------------------------------------------------------- Blender's tool


def find_blender_ext(bpy_python: str) -> Path:
    if not Path(bpy_python).is_file():
        raise SystemExit(f"bpy interpreter not found: {bpy_python} (run tools/setup.sh, or pass --bpy311/--bpy313)")
    out = subprocess.run([bpy_python, "-c", "import importlib.util,os;"
                          "print(os.path.dirname(importlib.util.find_spec('bpy').origin))"],
                         check=True, capture_output=True, text=True).stdout.strip()
    hits = sorted(glob.glob(str(Path(out) / "*" / "scripts" / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py")))
    if not hits:
        raise SystemExit(f"blender_ext.py not found under {out}")
    return Path(hits[-1])


def build_line(py: str, cli: Path, tmp: Path) -> list[Path]:
    tmp.mkdir(parents=True, exist_ok=True)  # blender_ext.py does not create it
    run([py, str(cli), "validate", str(REPO)])
    run([py, str(cli), "build", "--split-platforms", "--source-dir", str(REPO), "--output-dir", str(tmp)])
    zips = sorted(tmp.glob("scantalk-*.zip"))
    if not zips:
        raise SystemExit(f"no zip was built in {tmp}")
    return zips


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--line", action="append", choices=sorted(LINES) + ["all"], help="default: all")
    ap.add_argument("--platform", action="append", choices=sorted(PLATFORMS) + ["all"],
                    help=f"default: {', '.join(TESTED_PLATFORMS)} (the run-tested one); 'all' adds Windows and macOS")
    ap.add_argument("--output-dir", default=str(REPO / "dist"))
    env_wheels = [p for p in os.environ.get("SCANTALK_TORCH_WHEEL", "").split(os.pathsep) if p]
    ap.add_argument("--torch-wheel", action="append", default=None,
                    help="linux-x64 CPU torch wheel, one per Python line (repeatable; default: $SCANTALK_TORCH_WHEEL, "
                         f"else {DEFAULT_TORCH_WHEELS[0]})")
    ap.add_argument("--torch-index", default=os.environ.get("SCANTALK_TORCH_INDEX"),
                    help="index to download linux CPU torch from for lines without --torch-wheel "
                         "(e.g. https://download.pytorch.org/whl/cpu; default: $SCANTALK_TORCH_INDEX)")
    for name, line in LINES.items():
        ap.add_argument(f"--bpy{line.tag[2:]}", dest=f"bpy_{name}", default=str(REPO / line.venv / "bin" / "python"),
                        help=f"interpreter whose bpy (Python {line.python}) builds and validates the {name} zips")
    ap.add_argument("--offline", action="store_true", help="reuse wheels/ as it is")
    args = ap.parse_args(argv)
    lines = args.line or ["all"]
    lines = list(LINES) if "all" in lines else lines
    platforms = args.platform or list(TESTED_PLATFORMS)
    platforms = list(PLATFORMS) if "all" in platforms else platforms
    torch_wheels = [Path(p) for p in (args.torch_wheel or env_wheels or
                                      [p for p in DEFAULT_TORCH_WHEELS if Path(p).is_file()])]

    tools = {name: (getattr(args, f"bpy_{name}"), find_blender_ext(getattr(args, f"bpy_{name}"))) for name in lines}
    wheels = gather_wheels(lines, platforms, torch_wheels, args.torch_index, args.offline)
    stray = [w.name for w in wheels if wheel_platform(w) not in (None, *platforms)
             or not any(wheel_fits(w, LINES[n]) for n in lines)]
    if stray:
        raise SystemExit(f"wheels/ holds wheels for lines or platforms not being built: {stray}")

    out_dir = Path(args.output_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    for old in out_dir.glob("scantalk-*.zip"):
        old.unlink()
    original = MANIFEST.read_text(encoding="utf-8")
    version = tomllib.loads(original)["version"]
    built: list[Path] = []
    notorch: list[str] = []
    try:
        for name in lines:
            line = LINES[name]
            py, cli = tools[name]
            # One blender_ext build per torch status: a platform without torch gets its own zip name.
            for plat in platforms:
                mine = wheels_for(wheels, line, plat)
                has_torch = any(w.name.startswith("torch-") for w in mine)
                check_closure(wheels, name, plat, torch_required=has_torch or plat != "linux-x64")
                if not has_torch:
                    notorch.append(f"{name} {plat}")
                write_manifest(original, line, [plat], mine)
                with tempfile.TemporaryDirectory(prefix="scantalk-build-") as tmp:
                    (z,) = build_line(py, cli, Path(tmp))
                    dest = out_dir / zip_name(version, name, plat, has_torch)
                    shutil.move(str(z), dest)
                run([py, str(cli), "validate", str(dest)])
                built.append(dest)
    finally:  # the committed manifest (the py311 linux-x64 state) stays as it was
        MANIFEST.write_text(original, encoding="utf-8")
    sizes = {z.name: z.stat().st_size for z in built}
    for zname, size in sizes.items():
        log(f"{zname}: {size / 2**20:.1f} MiB ({size} bytes)")
    (out_dir / "sizes.json").write_text(json.dumps(sizes, indent=1) + "\n")
    for what in notorch:
        warn_loudly(f"{what}: built WITHOUT torch; its worker needs the Engine Python preference (see above)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

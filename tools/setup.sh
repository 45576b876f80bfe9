#!/usr/bin/env bash
# Set up everything this repository needs, from nothing, in virtual environments at its root:
#   .venv        engine + tests: torch (CPU), scipy, trimesh, libigl, pytest, bpy 5.0.1, transformers (Python 3.11),
#                and the CLI batch's Dask + tqdm (requirements-batch.txt: .venv/bin/dask scheduler|worker)
#   .venv-bpy42  Blender 4.2 LTS as a Python module (Python 3.11)  }
#   .venv-bpy45  Blender 4.5 LTS (Python 3.11)                     } with --blender-lines (or --bpy42, its
#   .venv-bpy52  Blender 5.2 LTS (Python 3.13)                     }   old name): the integration tests' lines
#   ffprobe (--blender-lines) Debian's ffmpeg (apt-get, as root; for tests/blender/test_outputs.py's preview-movie checks)
#   tools/node/node_modules (--blender-lines) the Khronos glTF validator (npm ci from tools/node/package-lock.json; needs node >= 18)
# Idempotent: re-running only installs what is missing. Prints the seconds each step took.
set -euo pipefail
cd "$(dirname "$0")/.."

pick() {  # pick VERSION CANDIDATE...: the first interpreter that is Python VERSION
    local want=$1; shift
    for py in "$@"; do
        [ -n "$py" ] || continue
        command -v "$py" >/dev/null 2>&1 || [ -x "$py" ] || continue
        if "$py" -c "import sys; sys.exit(sys.version_info[:2] != tuple(map(int, '$want'.split('.'))))" 2>/dev/null; then
            echo "$py"; return 0
        fi
    done
    return 1
}
STEP_LABEL=setup
# shellcheck source=tools/steps.sh
source tools/steps.sh
venv() {  # venv DIR PYTHON REQUIREMENTS...
    local dir=$1 py=$2; shift 2
    [ -x "$dir/bin/python" ] || "$py" -m venv "$dir"
    local reqs=(); for r in "$@"; do reqs+=(-r "$r"); done
    "$dir/bin/python" -m pip install -q --disable-pip-version-check "${reqs[@]}"
}

PY311=$(pick 3.11 "${PYTHON:-}" python3.11 python3) || {
    echo "error: Python 3.11 is required (bpy 4.2-5.0 are built for it); set PYTHON=/path/to/python3.11" >&2; exit 2; }
MAIN_VENV=(".venv" venv .venv "$PY311" requirements.txt requirements-test.txt requirements-batch.txt)

gltf_validator() {  # the version pinned in tools/node/package-lock.json, for tests/engine/test_gltf.py
    command -v npm >/dev/null 2>&1 || {
        echo "error: npm (Node.js >= 18) is required for the glTF validator; apt-get install nodejs npm" >&2; exit 2; }
    [ -f tools/node/node_modules/gltf-validator/package.json ] ||
        npm ci --prefix tools/node --no-audit --no-fund --loglevel=error
}

ffprobe_tool() {  # Debian's ffmpeg package: ffprobe checks the preview movie (frames, fps, duration, audio)
    command -v ffprobe >/dev/null 2>&1 && return 0
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
        apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends ffmpeg >/dev/null
    else
        echo "error: ffprobe is required for the preview-movie tests: sudo apt-get install ffmpeg" >&2; exit 2
    fi
}

case "${1:-}" in
    --blender-lines|--bpy42)
        PY313=$(pick 3.13 "${PYTHON313:-}" python3.13 "${PYENV_ROOT:-$HOME/.pyenv}/versions/3.13.0/bin/python3.13") || {
            echo "error: Python 3.13 is required for bpy 5.2 (.venv-bpy52); set PYTHON313=/path/to/python3.13" >&2; exit 2; }
        # .venv, the three Blender lines and the test-only tools (the main job needs neither npm nor root) are
        # independent downloads and unpacks, mostly waiting on the disk and the network: run them side by
        # side, each logged to its own file, and fail if any fails.
        together "${MAIN_VENV[@]}" -- \
            ".venv-bpy42" venv .venv-bpy42 "$PY311" requirements-bpy42.txt -- \
            ".venv-bpy45" venv .venv-bpy45 "$PY311" requirements-bpy45.txt -- \
            ".venv-bpy52" venv .venv-bpy52 "$PY313" requirements-bpy52.txt -- \
            "gltf-validator" gltf_validator -- \
            "ffprobe" ffprobe_tool
        ;;
    "") step "${MAIN_VENV[@]}" ;;
    *) echo "error: unknown option $1 (use --blender-lines)" >&2; exit 2 ;;
esac
echo "setup done: $(.venv/bin/python -c 'import torch, bpy; print("torch", torch.__version__, "| bpy", bpy.app.version_string)')"
for v in .venv-bpy42 .venv-bpy45 .venv-bpy52; do
    [ -x "$v/bin/python" ] && echo "  $v: $($v/bin/python -c 'import sys, bpy; print("bpy", bpy.app.version_string, "| Python", sys.version.split()[0])')"
done
true

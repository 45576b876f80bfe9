#!/usr/bin/env bash
# Set up everything this repository needs, from nothing, in virtual environments at its root:
#   .venv        engine + tests: torch (CPU), scipy, trimesh, libigl, pytest, bpy 5.0.1, transformers
#   .venv-bpy42  Blender 4.2 LTS as a Python module, for the integration tests (with --bpy42)
# Idempotent: re-running only installs what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3
if ! "$PY" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
    echo "error: Python 3.11 is required (bpy 5.0.1 and 4.2 LTS are built for it); set PYTHON=/path/to/python3.11" >&2
    exit 2
fi

[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --disable-pip-version-check -r requirements.txt -r requirements-test.txt

if [ "${1:-}" = "--bpy42" ]; then
    [ -x .venv-bpy42/bin/python ] || "$PY" -m venv .venv-bpy42
    .venv-bpy42/bin/python -m pip install -q --disable-pip-version-check -r requirements-bpy42.txt
fi
echo "setup done: $(.venv/bin/python -c 'import torch, bpy; print("torch", torch.__version__, "| bpy", bpy.app.version_string)')"

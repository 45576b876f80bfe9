#!/usr/bin/env bash
# The whole test suite (after tools/setup.sh --bpy42):
#   0. lint (ruff, configured in pyproject.toml);
#   1. engine tests, plain Python, no Blender;
#   2. the extension built into dist/ and installed for real into bpy 5.0.1 and bpy 4.2 LTS.
set -euo pipefail
cd "$(dirname "$0")/.."
export PYTHONDONTWRITEBYTECODE=1

.venv/bin/ruff check .
.venv/bin/python -m pytest tests/engine -q -p no:cacheprovider
.venv/bin/python tools/build_extension.py
.venv/bin/python -m pytest tests/blender -q -p no:cacheprovider --bpy-python .venv/bin/python
.venv/bin/python -m pytest tests/blender -q -p no:cacheprovider --bpy-python .venv-bpy42/bin/python

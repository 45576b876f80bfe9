#!/usr/bin/env bash
# The whole test suite (after tools/setup.sh --bpy42):
#   0. lint (ruff, configured in pyproject.toml);
#   1. engine tests, plain Python, no Blender;
#   2. the extension built into dist/ and installed for real into bpy 5.0.1 and bpy 4.2 LTS.
set -euo pipefail
cd "$(dirname "$0")/.."
export PYTHONDONTWRITEBYTECODE=1

.venv/bin/ruff check .
# --rootdir=tests and the `--opt=value` spelling: pytest takes any existing path among its
# arguments (even an option's value) into its rootdir search, and a rootdir at the repository
# root would make it import the add-on's __init__.py as a test package.
PYTEST=(.venv/bin/python -m pytest -q -p no:cacheprovider --rootdir=tests)
"${PYTEST[@]}" tests/engine
.venv/bin/python tools/build_extension.py
"${PYTEST[@]}" tests/blender --bpy-python="$PWD/.venv/bin/python"
"${PYTEST[@]}" tests/blender --bpy-python="$PWD/.venv-bpy42/bin/python"

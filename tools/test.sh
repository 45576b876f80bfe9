#!/usr/bin/env bash
# The whole test suite (after tools/setup.sh --blender-lines):
#   0. lint (ruff, configured in pyproject.toml);
#   1. engine tests, plain Python, no Blender;
#   2. both Python lines' extension zips built into dist/ (tools/build_extension.py);
#   3. the integration tests in each Blender line, its own zip installed for real:
#      bpy 5.0.1 (.venv) and 4.2 LTS, 4.5 LTS (py311 zip), 5.2 LTS (py313 zip, Python 3.13).
#      5.2: this machine has no CPU torch for Python 3.13, so its worker runs under the Engine Python
#      .venv/bin/python ($SCANTALK_ENGINE_PYTHON; see docs/blender.md).
#      5.0.1 is the primary line (every test); 4.2, 4.5 and 5.2 are secondary (--blender-line-role=secondary:
#      the tests marked primary_line, engine behaviour reached through Blender whose Blender side other tests
#      cover on every line, are deselected there, not skipped). Which tests and why: docs/blender.md, Tests.
#      The lines run in two lanes side by side (5.0.1 then 4.5; 4.2 then 5.2): a line's tests run one Blender
#      (or one worker) at a time, about one core, and the lines share nothing but the built zips.
# Prints the seconds each stage took.
set -euo pipefail
cd "$(dirname "$0")/.."
export PYTHONDONTWRITEBYTECODE=1

STEP_LABEL=test.sh
# shellcheck source=tools/steps.sh
source tools/steps.sh
# --rootdir=tests and the `--opt=value` spelling: pytest takes any existing path among its
# arguments (even an option's value) into its rootdir search, and a rootdir at the repository
# root would make it import the add-on's __init__.py as a test package.
PYTEST=(.venv/bin/python -m pytest -q -p no:cacheprovider --rootdir=tests)

step lint .venv/bin/ruff check .
# The engine tests on two pytest-xdist workers: most of a test's seconds are a process starting, torch
# importing or a worker waiting, so two at once finish in ~0.55x the time even on 2 cores (the tests share
# no paths, ports or files; each has its own tmp_path and cache dir).
step engine "${PYTEST[@]}" -n 2 tests/engine
step build .venv/bin/python tools/build_extension.py
blender_line() {  # blender_line VENV ROLE [PYTEST ARGS...]: the integration tests in one Blender line
    "${PYTEST[@]}" tests/blender --bpy-python="$PWD/$1/bin/python" --blender-line-role="$2" "${@:3}"
}
lane_a() {
    step "blender 5.0.1" blender_line .venv primary
    step "blender 4.5" blender_line .venv-bpy45 secondary
}
lane_b() {
    step "blender 4.2" blender_line .venv-bpy42 secondary
    step "blender 5.2" blender_line .venv-bpy52 secondary --engine-python="$PWD/.venv/bin/python"
}
together "blender 5.0.1, 4.5" lane_a -- "blender 4.2, 5.2" lane_b

"""House rules that keep the engine usable outside Blender and Blender free of torch.

1. `scantalk_addon/` never imports bpy (or any Blender-only module), not even inside a function.
2. What `operators/` and `ui/` import from the engine does not pull in torch, scipy or trimesh,
   so enabling the add-on stays instant and the network only ever runs in the worker process.
3. Data flows one way in the add-on: settings.py -> operators/ -> ui/. Nothing imports against it,
   so no import has to be made lazy to dodge a cycle.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
ENGINE = REPO / "scantalk_addon"
BLENDER_ONLY = {"bpy", "bpy_extras", "bmesh", "mathutils", "gpu", "aud", "bl_ui", "addon_utils"}
HEAVY = ("torch", "scipy", "trimesh", "igl")


def imported_modules(path: Path) -> set[str]:
    """Top-level names of every import statement in a file, wherever it sits."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def engine_modules_used_by_the_addon() -> set[str]:
    """`scantalk_addon.X` modules that operators/, ui/ and the root __init__ import."""
    used: set[str] = set()
    files = [REPO / "__init__.py", REPO / "settings.py", *(REPO / "operators").rglob("*.py"), *(REPO / "ui").rglob("*.py")]
    for path in files:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and "scantalk_addon" in node.module:
                tail = node.module.split("scantalk_addon", 1)[1].strip(".")
                used |= {tail} if tail else {alias.name for alias in node.names}
    return used


def test_no_engine_module_imports_a_blender_module_anywhere() -> None:
    offenders = {p.name: sorted(imported_modules(p) & BLENDER_ONLY) for p in ENGINE.rglob("*.py")}
    assert {k: v for k, v in offenders.items() if v} == {}


def test_every_engine_module_imports_in_a_fresh_interpreter_where_bpy_cannot_be_imported() -> None:
    modules = sorted(f"scantalk_addon.{p.stem}" for p in ENGINE.glob("*.py") if p.stem != "__main__")
    code = ("import sys; sys.modules.update({m: None for m in %r}); import importlib; "
            "[importlib.import_module(m) for m in %r]; print('ok')" % (sorted(BLENDER_ONLY), modules))
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr


def test_engine_modules_the_addon_imports_do_not_load_torch_scipy_or_trimesh() -> None:
    used = engine_modules_used_by_the_addon()
    # the add-on really goes through these (alignment: Show Alignment runs fit_head in Blender's process)
    assert {"jobs", "errors", "alignment", "placement", "region"} <= used
    code = ("import sys, importlib; [importlib.import_module('scantalk_addon.' + m) for m in %r]; "
            "print([m for m in %r if m in sys.modules])" % (sorted(used), HEAVY))
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]", f"{sorted(used)} pulled in {proc.stdout.strip()}"


def test_fitting_a_head_in_blenders_process_loads_no_torch() -> None:
    """Show Alignment calls alignment.fit_head inside Blender: the call itself must not pull torch in."""
    code = ("import sys; from scantalk_addon.alignment import fit_head; from scantalk_addon.meshio import _read_trimesh; "
            "import numpy as np; from pathlib import Path; "
            "fit_head(*_read_trimesh(Path(%r))); print('torch' in sys.modules)"
            % str(REPO.parent / "shared" / "oracle" / "FLAME_sample.ply"))
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "False"


def _addon_imports(path: Path) -> set[str]:
    """The add-on's own top-level parts (settings, operators, ui, ...) a file imports, wherever it sits."""
    depth = len(path.relative_to(REPO).parts) - 1  # 0 for a file at the extension root
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.ImportFrom) and node.level == depth + 1:
            names |= {node.module.split(".")[0]} if node.module else {alias.name for alias in node.names}
    return names


def test_add_on_data_flows_one_way_settings_then_operators_then_ui() -> None:
    offenders = {str(p.relative_to(REPO)): sorted(_addon_imports(p) & {"ui"}) for p in (REPO / "operators").rglob("*.py")}
    offenders[str(Path("settings.py"))] = sorted(_addon_imports(REPO / "settings.py") & {"operators", "ui"})
    assert {k: v for k, v in offenders.items() if v} == {}
    # and ui/ reads the settings and the operators at the top of the module, not lazily inside a function
    assert {"settings", "operators"} <= _addon_imports(REPO / "ui" / "panels.py")

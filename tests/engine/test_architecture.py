"""House rules that keep the engine usable outside Blender and Blender free of torch.

1. `scantalk_addon/` never imports bpy (or any Blender-only module), not even inside a function.
2. What `operators/` and `ui/` import from the engine does not pull in torch, scipy, trimesh, libigl or
   parselmouth (Praat), so enabling the add-on stays instant and the network and the pitch tracker only
   ever run in the worker process.
3. Data flows one way in the add-on: settings.py -> operators/ -> ui/. Nothing imports against it,
   so no import has to be made lazy to dodge a cycle.
4. The engine is a house of rooms (sub-packages, docs/architecture.md): each room imports only the rooms
   listed for it in ROOMS_MAY_IMPORT, so imports run one way, and no module imports itself round a circle
   (lazy imports inside functions count too).
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
ENGINE = REPO / "scantalk_addon"
BLENDER_ONLY = {"bpy", "bpy_extras", "bmesh", "mathutils", "gpu", "aud", "bl_ui", "addon_utils"}
HEAVY = ("torch", "scipy", "trimesh", "igl", "parselmouth")


def imported_modules(path: Path) -> set[str]:
    """Top-level names of every import statement in a file, wherever it sits."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def _dotted(tail: str, names: list[str], root: Path = ENGINE) -> set[str]:
    """Engine modules (dotted, under scantalk_addon) that `from scantalk_addon.<tail> import <names>` loads."""
    package = root.joinpath(*tail.split(".")) if tail else root
    if package.is_dir():  # `from scantalk_addon.room import module, ...`
        return {f"{tail}.{n}".strip(".") for n in names if (package / f"{n}.py").exists()} | ({tail} if tail else set())
    return {tail}


def engine_modules_used_by_the_addon() -> set[str]:
    """`scantalk_addon.X.Y` modules that operators/, ui/, settings.py and the root __init__ import."""
    used: set[str] = set()
    files = [REPO / "__init__.py", REPO / "settings.py", *(REPO / "operators").rglob("*.py"), *(REPO / "ui").rglob("*.py")]
    for path in files:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and "scantalk_addon" in node.module:
                tail = node.module.split("scantalk_addon", 1)[1].strip(".")
                used |= _dotted(tail, [alias.name for alias in node.names])
    return used


def engine_module_names(root: Path = ENGINE) -> list[str]:
    """Every engine module, dotted under scantalk_addon (`net.model`, `cli`, `worker`, ...)."""
    names = []
    for path in sorted(root.rglob("*.py")):
        parts = path.relative_to(root).with_suffix("").parts
        if parts[-1] == "__main__":
            continue
        names.append(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return [n for n in names if n]


def test_no_engine_module_imports_a_blender_module_anywhere() -> None:
    offenders = {p.name: sorted(imported_modules(p) & BLENDER_ONLY) for p in ENGINE.rglob("*.py")}
    assert {k: v for k, v in offenders.items() if v} == {}


def test_every_engine_module_imports_in_a_fresh_interpreter_where_bpy_cannot_be_imported() -> None:
    modules = sorted(f"scantalk_addon.{m}" for m in engine_module_names())
    code = ("import sys; sys.modules.update({m: None for m in %r}); import importlib; "
            "[importlib.import_module(m) for m in %r]; print('ok')" % (sorted(BLENDER_ONLY), modules))
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr


def test_engine_modules_the_addon_imports_do_not_load_torch_scipy_trimesh_igl_or_parselmouth() -> None:
    used = engine_modules_used_by_the_addon()
    # the add-on really goes through these (alignment: Show Alignment runs fit_head in Blender's process)
    assert {"worker.jobs", "errors", "align.alignment", "align.placement", "mesh.region"} <= used
    code = ("import sys, importlib; [importlib.import_module('scantalk_addon.' + m) for m in %r]; "
            "print([m for m in %r if m in sys.modules])" % (sorted(used), HEAVY))
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]", f"{sorted(used)} pulled in {proc.stdout.strip()}"


def test_fitting_a_head_in_blenders_process_loads_no_torch(oracle_dir) -> None:
    """Show Alignment calls alignment.fit_head inside Blender: the call itself must not pull torch in."""
    code = ("import sys; from scantalk_addon.align.alignment import fit_head; from scantalk_addon.mesh.meshio import _read_trimesh; "
            "import numpy as np; from pathlib import Path; "
            "fit_head(*_read_trimesh(Path(%r))); print('torch' in sys.modules)"
            % str(oracle_dir / "FLAME_sample.ply"))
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


#: The rooms of the engine and what each may import (docs/architecture.md says why). A room always may
#: import itself; `errors` and `paths` sit below every room. Top-level modules are rooms of their own.
ROOMS_MAY_IMPORT: dict[str, set[str]] = {
    "errors": set(),
    "paths": {"errors"},
    "audio": {"errors"},
    "net": {"errors", "paths"},
    "mesh": {"errors", "paths"},
    "align": {"errors", "mesh"},
    "motion": {"errors", "mesh"},
    "formats": {"errors", "motion"},
    "solve": {"errors", "mesh", "motion", "formats"},  # issue 19
    "pipeline": {"errors", "paths", "audio", "net", "mesh", "align", "motion", "formats", "solve"},
    "batch": {"errors", "paths", "audio", "net", "mesh", "align", "motion", "formats", "pipeline", "solve"},
    "worker": {"errors", "paths", "audio", "net", "mesh", "align", "motion", "formats", "pipeline", "solve"},
    "train": {"errors", "paths", "audio", "net", "mesh", "motion", "formats", "pipeline"},
    "cli": {"errors", "paths", "audio", "net", "mesh", "align", "motion", "formats", "pipeline", "batch", "worker",
            "solve", "train"},
}
# issue 20's room (and issue 19's, which it builds on), in a block of their own for the merge
ROOMS_MAY_IMPORT.setdefault("solve", {"errors", "mesh", "motion", "formats"})
ROOMS_MAY_IMPORT["live"] = {"errors", "audio", "mesh", "align", "motion", "solve"}
for _room in ("pipeline", "batch", "worker", "cli"):
    ROOMS_MAY_IMPORT[_room] |= {"solve", "live"}
# the command line's rooms: `console` (the options and messages the commands share, below them, since a room
# may not import cli), `animate` (the pipeline's own command); each room's command.py may import console
ROOMS_MAY_IMPORT["console"] = {"errors", "net", "mesh", "align"}
ROOMS_MAY_IMPORT["animate"] = {"errors", "paths", "audio", "net", "mesh", "align", "motion", "formats", "solve",
                               "live", "pipeline", "console"}
ROOMS_MAY_IMPORT["solve"] |= {"align", "console"}  # solve/command.py: `solve --align auto` fits the rig's head
for _room in ("align", "batch", "train", "cli"):
    ROOMS_MAY_IMPORT[_room] |= {"console"}
ROOMS_MAY_IMPORT["cli"] |= {"animate"}
# issue 25's room: the auto-rig (numpy, scipy, libigl; no torch)
ROOMS_MAY_IMPORT["autorig"] = {"errors", "paths", "mesh", "align", "motion", "solve"}
for _room in ("pipeline", "batch", "worker", "cli"):
    ROOMS_MAY_IMPORT[_room] |= {"autorig"}
ROOMS_MAY_IMPORT["animate"] |= {"autorig"}  # animate --rig auto makes the rig first
ROOMS_MAY_IMPORT["autorig"] |= {"console", "formats"}  # autorig/command.py and its rig files


def engine_imports(module: str, root: Path = ENGINE) -> set[str]:
    """Engine modules (dotted) that `module` imports anywhere in its file, relative or absolute."""
    parts = module.split(".")
    path = root.joinpath(*parts).with_suffix(".py")
    if not path.exists():
        path = root.joinpath(*parts, "__init__.py")
    package = parts if path.name == "__init__.py" else parts[:-1]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)]
                tail = ".".join(base + (node.module.split(".") if node.module else []))
            elif node.module and node.module.split(".")[0] == "scantalk_addon":
                tail = node.module.partition(".")[2]
            else:
                continue
            found |= _dotted(tail, [alias.name for alias in node.names], root)
        elif isinstance(node, ast.Import):
            found |= {a.name.partition(".")[2] for a in node.names if a.name.startswith("scantalk_addon.")}
    return found - {module, ""}


def room_of(module: str) -> str:
    return module.split(".")[0]


def test_every_module_of_the_engine_lives_in_a_known_room() -> None:
    """A new sub-package is added to ROOMS_MAY_IMPORT (and docs/architecture.md) before it is used."""
    assert {room_of(m) for m in engine_module_names()} <= set(ROOMS_MAY_IMPORT)


def test_the_top_level_holds_only_the_entry_points_and_the_shared_leaves() -> None:
    top = sorted(p.stem for p in ENGINE.glob("*.py"))
    assert top == ["__init__", "__main__", "cli", "errors", "paths", "pipeline"]


def wrong_way_imports(root: Path = ENGINE) -> dict[str, list[str]]:
    """{module: [what it imports from a room it may not import]} for the engine under `root`."""
    offenders = {}
    for module in engine_module_names(root):
        room = room_of(module)
        wrong = sorted(m for m in engine_imports(module, root) if room_of(m) not in ROOMS_MAY_IMPORT[room] | {room})
        if wrong:
            offenders[module] = wrong
    return offenders


def import_circles(root: Path = ENGINE) -> list[list[str]]:
    """Every circle of imports found by a depth-first walk of the engine's import graph."""
    names = set(engine_module_names(root))
    graph = {m: engine_imports(m, root) & names for m in names}
    cycles: list[list[str]] = []

    def visit(node: str, stack: list[str], state: dict[str, int]) -> None:
        state[node] = 1
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                cycles.append(stack[stack.index(nxt):] + [nxt] if nxt in stack else [node, nxt])
            elif nxt not in state:
                visit(nxt, stack + [nxt], state)
        state[node] = 2

    state: dict[str, int] = {}
    for m in sorted(graph):
        if m not in state:
            visit(m, [m], state)
    return cycles


def test_rooms_import_only_the_rooms_below_them() -> None:
    assert wrong_way_imports() == {}


def test_no_engine_module_imports_itself_round_a_circle() -> None:
    assert import_circles() == []


def test_the_checks_see_a_wrong_way_import_and_a_circle(tmp_path) -> None:
    """The checkers themselves, on a small engine made for it: `net` importing `pipeline` lazily is a
    wrong-way import (and, as pipeline imports net, a circle), and two motion modules importing each
    other are a circle."""
    for rel, text in {"pipeline.py": "from .net import model\n",
                      "net/__init__.py": "", "net/model.py": "def f():\n    from ..pipeline import animate\n",
                      "motion/__init__.py": "", "motion/a.py": "from . import b\n", "motion/b.py": "from .a import x\n"}.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    assert wrong_way_imports(tmp_path) == {"net.model": ["pipeline"]}
    # pipeline -> net.model -> pipeline is a circle too, as well as a wrong-way import
    assert {frozenset(c) for c in import_circles(tmp_path)} == {frozenset({"motion.a", "motion.b"}),
                                                                 frozenset({"net.model", "pipeline"})}

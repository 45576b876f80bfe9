"""Batch manifests: one animation per row, read from CSV or JSON lines, checked before any compute.

A manifest names its inputs relative to its own folder, so a folder of meshes, clips and one
manifest can move between machines (or be mounted on a cluster) as a whole:

    mesh,audio,style,align,output,strength,id
    faces/anna.ply,lines/0001.wav,vocaset,auto,anna_0001.pc2,1.0,anna_0001

A mesh manifest may add a `rig` column (issue 25): `auto` makes the row's mesh its ARKit keys first and
solves the motion onto them (as `animate --mesh MESH --rig auto`), a rig file (.npz/.glb/.gltf, relative to
the manifest) is animated as `animate --rig RIG` (its mesh cell then stays empty); either way the row's
output is the solved weights: .json, .csv (Live Link Face) or .glb (default `<id>.json`).

Liveliness columns (blinks, blink_interval, gaze, head_motion, seed, jaw_follow, brows, brow_strength, nods,
nod_strength) are batch/liveliness.py's.

`.jsonl` / `.ndjson` files hold one JSON object per line with the same keys; any other suffix is
read as CSV (header row first; `#` lines are comments). The Blender batch (tools/batch_animate.py)
reads the same files with `blend, object` instead of `mesh`.

Two kinds of problems, two answers:
* the manifest as a whole is unusable (unreadable, no `audio` column, unknown columns, two rows
  with one id or one output) → `ManifestError`: nothing runs, the message names line and fix;
* one row is wrong (empty path, unknown style, strength out of range, bad output name) → that
  row carries its `error` and is reported as failed; the other rows run.
"""

from __future__ import annotations

import csv
import json
import os
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath, PureWindowsPath

from ..errors import ScanTalkError
from ..net.styles import canonical_style
from .liveliness import LIVELINESS_COLUMNS, parse_cells

#: The columns of a mesh manifest; `mesh` is replaced by `blend, object` in a Blender one.
#: moods (issue 26) drive a rig's own keys: a Blender manifest's objects (the mesh batch writes vertex outputs)
MOOD_COLUMNS = ("mood", "moods", "mood_transition")
COMMON_COLUMNS = ("audio", "style", "align", "output", "strength", "id", *MOOD_COLUMNS)
SOURCES = {"mesh": ("mesh",), "blend": ("blend", "object")}
#: Columns only a mesh manifest takes (the Blender batch animates objects, whose keys it has).
MESH_COLUMNS = ("rig",)
RIG_FILES = (".npz", ".glb", ".gltf")
WEIGHT_OUTPUTS = (".json", ".csv", ".glb")
#: Names under the output folder the batch itself writes (a row may not take them).
RESERVED_OUTPUTS = ("report.json", "report.csv", ".batch")


class ManifestError(ScanTalkError):
    """The manifest cannot be used at all (as opposed to one bad row)."""


@dataclass(frozen=True)
class Row:
    """One animation to make. Paths are absolute; `error` is set when the row itself is invalid."""

    line: int  # line of the manifest (1-based), for messages
    id: str
    audio: Path | None
    mesh: Path | None = None  # mesh manifests
    blend: Path | None = None  # Blender manifests
    object: str = ""
    style: str = "vocaset"  # canonical name (styles.canonical_style)
    align: str = ""  # as written: a mode name, or a .json path made absolute; "" = the caller's default
    output: str = ""  # as written (relative to the output folder); "" = the caller's default
    strength: float | None = None  # None = the caller's default
    mood: str = ""  # "happy" or "happy:0.8" (live/mood_timeline.parse_mood), "" = none
    moods: tuple = ()  # timed changes (live/mood_timeline.MoodChange), read from the row's moods file
    mood_transition: float | None = None  # seconds, None = the default
    rig: str = ""  # "" = vertices out; "auto" = the mesh's ARKit keys made first; else a rig file's absolute path
    error: str | None = None
    live: dict = field(default_factory=dict)  # the liveliness cells given (batch/liveliness.py), checked

    @property
    def label(self) -> str:
        return f"row {self.id!r} (line {self.line})"


def _records(path: Path) -> list[tuple[int, dict[str, str]]]:
    """(line number, {column: text}) per data row of a CSV or JSON-lines file."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise ManifestError(f"manifest not found: {path}; check the path") from None
    except IsADirectoryError:
        raise ManifestError(f"the manifest {path} is a folder; give a .csv or .jsonl file") from None
    except UnicodeDecodeError:
        raise ManifestError(f"the manifest {path} is not UTF-8 text; save it as UTF-8 CSV or JSON lines") from None
    except OSError as exc:
        raise ManifestError(f"cannot read the manifest {path}: {exc.strerror or exc}") from None
    out: list[tuple[int, dict[str, str]]] = []
    if path.suffix.lower() in (".jsonl", ".ndjson"):
        for n, line in enumerate(text.splitlines(), 1):
            if not line.strip() or line.lstrip().startswith("#"):
                continue
            try:
                obj = json.loads(line)
            except json.JSONDecodeError as exc:
                raise ManifestError(f"{path} line {n} is not JSON ({exc.msg}); write one JSON object per line") from None
            if not isinstance(obj, dict):
                raise ManifestError(f"{path} line {n} is not a JSON object; write one {{\"audio\": ...}} per line")
            out.append((n, {str(k).strip().lower(): "" if v is None else str(v).strip() for k, v in obj.items()}))
        return out
    lines = [(n, ln) for n, ln in enumerate(text.splitlines(), 1) if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        return out
    reader = csv.reader([ln for _, ln in lines])
    header = [h.strip().lower() for h in next(reader)]
    for (n, _), cells in zip(lines[1:], reader):
        if len(cells) > len(header):
            raise ManifestError(f"{path} line {n} has {len(cells)} cells but the header has {len(header)} columns; "
                                "quote cells that contain commas")
        out.append((n, {h: c.strip() for h, c in zip(header, cells)}))
    return out


def _path(base: Path, text: str) -> Path:
    p = Path(os.path.expanduser(text))
    return p if p.is_absolute() else (base / p).resolve()


def _output_error(text: str) -> str | None:
    """Why `text` cannot be an output name under the output folder, or None."""
    for flavour in (PurePosixPath, PureWindowsPath):
        p = flavour(text)
        if p.is_absolute() or p.anchor or ".." in p.parts:
            return f"output {text!r} must be a file name inside the output folder (no absolute path, no '..')"
    first = PurePosixPath(text.replace("\\", "/")).parts[0] if text.strip("/\\") else ""
    if first.lower() in RESERVED_OUTPUTS:
        return f"output {text!r} is a name the batch writes itself ({', '.join(RESERVED_OUTPUTS)}); choose another"
    return None


def _strength(text: str) -> float:
    from ..mesh.region import STRENGTH_RANGE

    lo, hi = STRENGTH_RANGE
    try:
        x = float(text)
    except ValueError:
        raise ValueError(f"strength {text!r} is not a number") from None
    if not lo <= x <= hi:
        raise ValueError(f"strength {text} is outside {lo:g}..{hi:g} (1 = the network's own motion)")
    return x


def _moods(rec: dict[str, str], base: Path, source: str, problems: list[str], rig: str = "") -> dict[str, object]:
    """The row's mood columns, checked by the liveliness room's own checks; a problem is the row's error. A mesh
    manifest's rig row carries them with its liveliness cells (batch/liveliness.py), as `animate --rig` does."""
    from ..live.mood_timeline import check_transition, load_moods, parse_mood

    cells = {c: rec.get(c, "") for c in MOOD_COLUMNS}
    if not any(cells.values()):
        return {}
    if source == "mesh":
        if not rig:
            problems.append("the mood columns drive a rig's own keys, and a row without a rig writes vertex outputs; "
                            "give the row a rig (auto or a rig file), or the moods in a Blender manifest")
        return {}
    out: dict[str, object] = {}
    try:
        if cells["mood"]:
            parse_mood(cells["mood"])
            out["mood"] = cells["mood"]
        if cells["moods"]:
            out["moods"] = load_moods(_path(base, cells["moods"]))
        if cells["mood_transition"]:
            out["mood_transition"] = check_transition(cells["mood_transition"])
    except ScanTalkError as exc:
        problems.append(str(exc))
    return out


def _row(n: int, rec: dict[str, str], base: Path, source: str) -> Row:
    problems: list[str] = []
    rid = rec.get("id", "")
    rig = rec.get("rig", "")
    if rig.lower() == "auto":
        rig = "auto"
    elif rig:
        if Path(rig).suffix.lower() not in RIG_FILES:
            problems.append(f"rig {rig!r} is neither auto nor a rig file ({', '.join(RIG_FILES)})")
        rig = str(_path(base, rig))
        if rec.get("mesh", ""):
            problems.append("give the mesh or a rig file, not both (rig auto makes the mesh's keys)")
    rig_file = rig not in ("", "auto")  # the rig holds the mesh
    audio_text = rec.get("audio", "")
    if not audio_text:
        problems.append("the audio cell is empty; give the path of a speech clip")
    fields: dict[str, object] = {}
    for col in SOURCES[source]:
        text = rec.get(col, "")
        if col == "mesh" and rig_file:
            continue
        if not text:
            problems.append(f"the {col} cell is empty; give " +
                            ("the name of an object in the .blend" if col == "object" else f"the path of a {col} file"))
        elif col == "object":
            fields["object"] = text
        else:
            fields[col] = _path(base, text)
    if not rid:  # the output name without its suffix, else <mesh or object>_<audio stem>
        stem = Path(rig if rig_file else rec.get(SOURCES[source][-1], "") or "row").stem
        out_path = PurePosixPath(rec.get("output", "").replace("\\", "/").rstrip("/"))
        rid = (str(out_path.with_suffix("")) if out_path.name else
               f"{stem}_{Path(audio_text).stem}" if audio_text else f"line{n}")
    style = rec.get("style", "") or "vocaset"
    try:
        style = canonical_style(style)
    except ValueError as exc:
        problems.append(str(exc))
    align = rec.get("align", "")
    if align.lower().endswith(".json"):
        align = str(_path(base, align))
    strength = None
    if rec.get("strength", ""):
        try:
            strength = _strength(rec["strength"])
        except ValueError as exc:
            problems.append(str(exc))
    mood_fields = _moods(rec, base, source, problems, rig)
    live, live_problems = parse_cells(rec, base, source, with_moods=source == "mesh" and bool(rig))
    problems += live_problems
    output = rec.get("output", "")
    if output and source == "mesh":
        problem = _output_error(output)
        if problem:
            problems.append(problem)
        elif rig and Path(output).suffix.lower() not in WEIGHT_OUTPUTS:
            problems.append(f"output {output!r}: a row with a rig writes the solved weights, "
                            f"{', '.join(WEIGHT_OUTPUTS)}")
    return Row(line=n, id=rid, audio=_path(base, audio_text) if audio_text else None, style=style, align=align,
               output=output, strength=strength, rig=rig, error="; ".join(problems) or None, live=live,
               **fields, **mood_fields)  # type: ignore[arg-type]


def read_manifest(path: str | os.PathLike[str], source: str = "mesh") -> list[Row]:
    """The rows of the manifest at `path`; `source` is "mesh" (the CLI) or "blend" (Blender files).

    Raises ManifestError when the file as a whole is unusable; a row's own problem is its `error`.
    """
    p = Path(path).expanduser().resolve()
    records = _records(p)
    if not records:
        raise ManifestError(f"the manifest {p} has no rows; write a header line "
                            f"({', '.join(SOURCES[source] + ('audio',))}, ...) and one line per animation")
    known = set(SOURCES[source]) | set(COMMON_COLUMNS) | set(LIVELINESS_COLUMNS) \
        | (set(MESH_COLUMNS) if source == "mesh" else set())
    columns = {c for _, rec in records for c in rec}
    unknown = sorted(columns - known)
    if unknown:
        other = "mesh" if source == "blend" else "blend"
        hint = (f"; this batch takes `{', '.join(SOURCES[source])}`, not `{', '.join(SOURCES[other])}`"
                if set(unknown) & set(SOURCES[other]) else "")
        raise ManifestError(f"the manifest {p} has unknown column(s) {', '.join(unknown)}{hint}; "
                            f"valid columns: {', '.join(SOURCES[source] + COMMON_COLUMNS + LIVELINESS_COLUMNS + (MESH_COLUMNS if source == 'mesh' else ()))}")
    needed = ("audio",) if source == "mesh" and "rig" in columns else SOURCES[source] + ("audio",)  # rig files
    missing = [c for c in needed if c not in columns]
    if missing:
        raise ManifestError(f"the manifest {p} has no {', '.join(missing)} column; "
                            f"required columns: {', '.join(SOURCES[source] + ('audio',))}")
    rows = [_row(n, rec, p.parent, source) for n, rec in records]
    seen: dict[str, Row] = {}
    for row in rows:
        if row.id in seen:
            raise ManifestError(f"{p}: lines {seen[row.id].line} and {row.line} have the same id {row.id!r}; "
                                "give each row its own id (the id column) so results and outputs stay apart")
        seen[row.id] = row
    return rows

"""What a batch still has to do: each manifest row as a task, with the hash of everything it reads.

A row is *done* when its output exists and its record (`DIR/.batch/<key>.json`, written after the
output) holds the same input hash — the sha256 of the mesh, audio and alignment files' bytes, the
style, strength, the liveliness cells (and the jaw-follow file's bytes), the checkpoint's bytes, the
output format, the rig (issue 25: `auto`, or the rig file's bytes) and the engine version. Changing any of
them (a re-exported mesh, a re-recorded line) makes the row run again; nothing else does.

Records and outputs are both written atomically (temp file + `os.replace`), so a batch killed at
any moment leaves, per row, either nothing, or a complete output without a record (recomputed on
the rerun, the same bytes replace it), or both; `sweep_partial` removes the temp files a killed
writer leaves behind.
"""

from __future__ import annotations

import glob
import hashlib
import json
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from .manifest import ManifestError, Row
from ..errors import AudioError, MeshError, OutputError, ScanTalkError

RECORDS = ".batch"  # under the output folder


@dataclass(frozen=True)
class Task:
    """One row, ready for a worker (picklable): absolute paths, canonical settings, its input hash."""

    id: str
    line: int
    mesh: str
    audio: str
    style: str
    align: str
    strength: float
    checkpoint: str
    output: str  # absolute
    output_name: str  # as in the report: relative to the output folder
    record: str  # absolute path of its record
    input_hash: str
    group: str  # rows of one group share their mesh operators (same mesh bytes and alignment)
    rig: str = ""  # issue 25: "" = vertices out; "auto" = the mesh's keys made first; else a rig file's path
    live: dict = field(default_factory=dict)  # the row's liveliness cells (batch/liveliness.py)


def file_sha256(path: Path, what: str) -> str:
    """sha256 hex of a file's bytes; a missing file is the engine's own "not found" error."""
    error = {"mesh": MeshError, "audio": AudioError}.get(what, ScanTalkError)
    try:
        with open(path, "rb") as fh:
            return hashlib.file_digest(fh, "sha256").hexdigest()
    except FileNotFoundError:
        raise error(f"{what} file not found: {path}; check the path") from None
    except IsADirectoryError:
        raise error(f"{what} path is a folder: {path}; give a file") from None
    except OSError as exc:
        raise error(f"cannot read the {what} file {path}: {exc.strerror or exc}") from None


class _Hasher:
    """File hashes, each file read once per batch (many rows share a mesh)."""

    def __init__(self) -> None:
        self._seen: dict[tuple[Path, str], str] = {}

    def __call__(self, path: Path, what: str) -> str:
        key = (path, what)
        if key not in self._seen:
            self._seen[key] = file_sha256(path, what)
        return self._seen[key]


def record_path(out_dir: Path, row_id: str) -> Path:
    """Where a row's record goes: named by a hash of its id (ids may hold any character)."""
    return out_dir / RECORDS / (hashlib.sha256(row_id.encode("utf-8")).hexdigest()[:24] + ".json")


def _output_format(name: str) -> str:
    from ..formats.frames import is_directory_output

    return "ply-folder" if is_directory_output(name) else Path(name).suffix.lower()


def output_name(row: Row) -> str:
    """The row's output, relative to the output folder: its output cell, else `<id>.pc2` (`<id>.json`: a rig row)."""
    return row.output or f"{row.id}.{'json' if row.rig else 'pc2'}"


def plan(rows: list[Row], out_dir: Path, checkpoint: Path, align: str,
         engine_version: str) -> tuple[list[Task], dict[str, str]]:
    """Tasks for the valid rows, and {row id: error} for the others (nothing is run or written).

    Two rows writing one output is a ManifestError (the manifest is wrong as a whole).
    """
    from ..formats.frames import check_output_path
    from ..solve.exports import check_weights_output

    errors: dict[str, str] = {}
    owners: dict[str, Row] = {}
    tasks: list[Task] = []
    hasher = _Hasher()
    ckpt_hash = file_sha256(checkpoint, "checkpoint")
    for row in rows:
        name = output_name(row)
        key = os.path.normcase(os.path.normpath(name))
        if key in owners:
            raise ManifestError(f"lines {owners[key].line} and {row.line} both write {name!r}; "
                                "give each row its own output (or leave output empty: <id>.pc2)")
        owners[key] = row
        if row.error:
            errors[row.id] = row.error
            continue
        assert (row.mesh is not None or row.rig) and row.audio is not None
        row_align = row.align or align
        from .liveliness import vertex_output_problem

        problem = vertex_output_problem(row.live) if row.live and not row.rig else None
        if row.rig and row.live.get("jaw_follow"):  # as `animate --rig --jaw-follow` is refused
            problem = "jaw_follow is for vertex outputs: with a rig the rig's own jawOpen moves the teeth"
        if problem:
            errors[row.id] = problem
            continue
        try:
            output = os.path.join(out_dir, name)  # keeps a trailing slash: "take.v2/" is a folder
            if row.rig:
                check_weights_output(output)
            else:
                check_output_path(output)
            rig_part = row.rig if row.rig in ("", "auto") else "file:" + hasher(Path(row.rig), "rig")
            parts = {"mesh": hasher(row.mesh, "mesh") if row.mesh is not None else "",
                     "audio": hasher(row.audio, "audio"), "style": row.style,
                     "align": (row_align if not row_align.lower().endswith(".json")
                               else "json:" + hasher(Path(row_align), "alignment")),
                     "strength": repr(float(1.0 if row.strength is None else row.strength)),
                     "checkpoint": ckpt_hash, "format": _output_format(name), "engine": engine_version}
            if row.rig:  # only rig rows hash it, so the records of the batches before issue 25 stay valid
                parts["rig"] = rig_part
            if row.live:  # the liveliness changes the output: its cells (and the jaw-follow file's bytes) count
                parts["live"] = json.dumps(row.live, sort_keys=True)
                if row.live.get("jaw_follow"):
                    parts["jaw_follow"] = hasher(Path(row.live["jaw_follow"]), "jaw-follow")
                if row.live.get("moods"):
                    parts["moods"] = hasher(Path(row.live["moods"]), "moods")
        except ScanTalkError as exc:
            errors[row.id] = str(exc)
            continue
        digest = hashlib.sha256(json.dumps(parts, sort_keys=True).encode("utf-8")).hexdigest()
        group = hashlib.sha256(f"{parts['mesh']};{parts['align']}{';' + rig_part if row.rig else ''}".encode()
                               ).hexdigest()[:16]
        tasks.append(Task(id=row.id, line=row.line, mesh=str(row.mesh or ""), audio=str(row.audio), style=row.style,
                          align=row_align, strength=float(1.0 if row.strength is None else row.strength),
                          checkpoint=str(checkpoint), output=output, output_name=name,
                          record=str(record_path(out_dir, row.id)), input_hash=digest, group=group, rig=row.rig,
                          live=dict(row.live)))
    return tasks, errors


def _output_size(path: Path) -> int:
    """Bytes of a file output, or the number of frame files of a folder output (-1 if absent)."""
    if path.is_dir():
        return sum(1 for p in path.iterdir() if p.name.startswith("frame_") and p.suffix == ".ply")
    try:
        return path.stat().st_size
    except OSError:
        return -1


def read_record(task: Task) -> dict | None:
    """The row's record if it proves the output is done for exactly these inputs, else None."""
    try:
        rec = json.loads(Path(task.record).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if (not isinstance(rec, dict) or rec.get("input_hash") != task.input_hash
            or rec.get("output") != task.output_name or rec.get("size") != _output_size(Path(task.output))):
        return None
    return rec


def write_record(task: Task, result: dict) -> None:
    """Record a finished row (after its output is in place), atomically."""
    path = Path(task.record)
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = dict(result, input_hash=task.input_hash, output=task.output_name, size=_output_size(Path(task.output)))
    fd, tmp = tempfile.mkstemp(prefix=".writing-", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(rec, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise OutputError(f"cannot write the batch record {path}: {exc.strerror or exc}; "
                          "check the output folder is writable") from None


def sweep_partial(tasks: list[Task], out_dir: Path) -> int:
    """Remove what killed writers left: formats.py's `.<name>.*.tmp` temp files/folders, record temps."""
    removed = 0
    candidates: list[Path] = []
    for task in tasks:
        out = Path(task.output.rstrip("/" + os.sep))
        candidates += out.parent.glob(f".{glob.escape(out.name)}.*.tmp")
    candidates += (out_dir / RECORDS).glob(".writing-*.tmp")
    for p in candidates:
        if p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)
        removed += 1
    return removed

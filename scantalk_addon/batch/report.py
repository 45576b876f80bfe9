"""What a batch tells: a progress bar on the terminal and DIR/report.json + DIR/report.csv.

The progress bar is tqdm's (rows done / failed / skipped, rate, ETA); it is an optional
dependency of the CLI batch, like Dask (requirements-batch.txt). The report lists every manifest
row, in manifest order, with its status, error, output, frame count and stage timings; both files
are written atomically, so a reader never sees half a report.
"""

from __future__ import annotations

import csv
import io
import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

from .task import Result

STAGES = ("wall", "audio", "load", "operators", "network", "write")
CSV_COLUMNS = ("id", "line", "status", "error", "output", "frames", "fps") + tuple(f"{s}_s" for s in STAGES) + (
    "worker",)


class Progress:
    """tqdm bar over the rows: one tick per row finished; failures printed above the bar."""

    def __init__(self, total: int, initial: int = 0) -> None:
        from tqdm import tqdm

        self.counts = {"done": 0, "skipped": initial, "failed": 0}
        self.bar = tqdm(total=total, initial=initial, unit="row", file=sys.stderr, dynamic_ncols=True,
                        mininterval=0.5, desc="batch")
        self._postfix()

    def _postfix(self) -> None:
        self.bar.set_postfix(done=self.counts["done"], failed=self.counts["failed"],
                             skipped=self.counts["skipped"], refresh=False)

    def say(self, msg: str) -> None:
        self.bar.write(msg, file=sys.stderr)

    def add(self, result: Result, label: str) -> None:
        self.counts[result.status] = self.counts.get(result.status, 0) + 1
        if result.status == "failed":
            self.say(f"failed: {label}: {result.error}")
        self._postfix()
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()


def _atomic_text(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_report(out_dir: Path, summary: dict[str, Any], rows: list[tuple[int, Result]]) -> Path:
    """Write report.json ({summary..., "rows": [...]}) and report.csv; returns report.json's path."""
    entries = []
    for line, r in rows:
        entries.append({"id": r.id, "line": line, "status": r.status, "error": r.error, "output": r.output,
                        "frames": r.frames, "fps": r.fps, "seconds": r.seconds, "worker": r.worker,
                        "warnings": r.warnings})
    counts = {s: sum(1 for _, r in rows if r.status == s) for s in ("done", "skipped", "failed", "pending")}
    report = dict(summary, counts=counts, ok=counts["failed"] == 0 and counts["pending"] == 0, rows=entries)
    path = out_dir / "report.json"
    _atomic_text(path, json.dumps(report, indent=1) + "\n")
    buf = io.StringIO()
    writer = csv.writer(buf)
    writer.writerow(CSV_COLUMNS)
    for e in entries:
        writer.writerow([e["id"], e["line"], e["status"], e["error"] or "", e["output"], e["frames"], e["fps"]]
                        + [e["seconds"].get(s, "") for s in STAGES] + [e["worker"]])
    _atomic_text(out_dir / "report.csv", buf.getvalue())
    return path

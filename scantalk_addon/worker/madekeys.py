"""The made ARKit keys between the worker and Blender (issue 25): one .npz the worker writes, Blender reads.

Holds `names` (K,), `deltas` (K, V, 3) float32 (offsets from the rest shape, the object's local units),
`not_made` and `warnings` (JSON text) and `report` (JSON text: placement, timings). numpy and json only, so
Blender's side (operators/autorig.py) reads it without scipy; no pickle.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import OutputError


@dataclass
class MadeKeys:
    names: list[str]
    deltas: np.ndarray  # (K, V, 3) float32
    not_made: dict[str, str] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    report: dict = field(default_factory=dict)

    def summary(self) -> dict:
        """What the "done" message carries (no arrays)."""
        timings = self.report.get("timings") or {}
        return {"keys": len(self.names), "names": list(self.names), "not_made": dict(self.not_made),
                "warnings": list(self.warnings), "seconds": float(self.report.get("total_s") or sum(timings.values()))}


def _jsonable(value):
    """The report's figures as plain JSON (numpy scalars and arrays turned into numbers and lists)."""
    return json.loads(json.dumps(value, default=lambda x: x.tolist() if hasattr(x, "tolist") else str(x)))


def save_made_keys(path: str | Path, made) -> MadeKeys:
    """Write a MadeRig (autorig.build) as the exchange .npz; returns what was written (no neutral: Blender has it)."""
    keys = MadeKeys(list(made.names), np.ascontiguousarray(made.deltas, dtype=np.float32), dict(made.not_made),
                    [str(w) for w in made.warnings], _jsonable(made.report))
    buf = io.BytesIO()
    np.savez(buf, names=np.array(keys.names, dtype=np.str_), deltas=keys.deltas,
             not_made=np.array(json.dumps(keys.not_made)), warnings=np.array(json.dumps(keys.warnings)),
             report=np.array(json.dumps(keys.report)))
    Path(path).write_bytes(buf.getvalue())
    return keys


def read_made_keys(path: str | Path, n_vertices: int) -> MadeKeys:
    """The worker's made keys, checked against the object's vertex count; OutputError when unreadable."""
    try:
        with np.load(path, allow_pickle=False) as z:
            names = [str(n) for n in z["names"]]
            deltas = np.asarray(z["deltas"], dtype=np.float32)
            not_made = json.loads(str(z["not_made"]))
            warnings = json.loads(str(z["warnings"]))
            report = json.loads(str(z["report"]))
    except (OSError, KeyError, ValueError) as exc:
        raise OutputError(f"cannot read the worker's made keys {path}: {exc}; nothing was changed") from exc
    if deltas.shape != (len(names), n_vertices, 3) or not np.isfinite(deltas).all():
        raise OutputError(f"the worker's made keys have shape {deltas.shape} for {len(names)} names and "
                          f"{n_vertices} vertices (or values that are not finite); nothing was changed")
    return MadeKeys(names, deltas, not_made, warnings, report)

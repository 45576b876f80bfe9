"""The worker's side of the rig solve (issue 19): Blender has no scipy, so the solve runs here.

Two entries, both writing the job's "output" as solve/rigresult.py's .npz:
* `write_rig_output`: after the network (job "output_format": "rig"), solve its frames onto the object's keys;
* `run_solve_job`: job "task": "solve", no network: solve the frames of job "motion" (.npy/.pc2).
Job keys: "rig_deltas" (.npy (K, V, 3), offsets from the rest shape), "rig_names" [K], "rig_mapping"
{key: ARKit name or null} or null, "rig_keys" [names] or null (all), "rig_settings" (solver.SolveSettings
fields, or null), "keep_residual" (bool: also factor what the rig cannot express into compact corrective
keys), "fps" (task "solve"), "align" (task "solve": for the residual in mm of the network's space).

Issue 25 adds the ARKit keys made for the object (autorig.build.make_rig, numpy/scipy only, here too):
* `run_make_rig_job`: job "task": "make_rig": the keys only, written to "output" (worker/madekeys.py);
* `make_keys_first`: job "rig_auto" with output_format "rig": the keys made before the network, written to
  "made_keys", and the solve onto them (Character's Shape Keys on an object without ARKit keys).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import AlignmentError, RigError
from ..motion.compact import DEFAULT_MAX_ERROR_M, DEFAULT_MAX_K, compact_animation
from ..solve.rigfile import load_motion
from ..solve.rigresult import save_rig_result
from ..solve.solver import Rig, SolveSettings, residual_frames, solve


def _rig(job: dict[str, Any], vertices: np.ndarray) -> Rig:
    try:
        deltas = np.load(job["rig_deltas"], allow_pickle=False)
    except (KeyError, OSError, ValueError) as exc:
        raise RigError(f"cannot read the shape keys staged for the solve: {exc}") from None
    return Rig.from_arrays(vertices, deltas, list(job.get("rig_names") or []))


def _solve_and_save(job: dict[str, Any], rig: Rig, frames: np.ndarray, fps: float, region, scale: float | None
                    ) -> dict[str, Any]:
    t0 = time.perf_counter()
    chosen = dict(job.get("rig_settings") or {})
    unknown = sorted(set(chosen) - {"smooth_acceleration", "symmetry", "sparsity", "ridge", "smooth_velocity",
                                 "smooth_residual"})
    if unknown:
        raise RigError(f"the solve job names unknown settings: {', '.join(unknown)}")
    result = solve(rig, frames, fps, settings=SolveSettings(**chosen), region=region, keys=job.get("rig_keys"), mapping=job.get("rig_mapping"),
                   mm_per_unit=1000.0 * scale if scale else None)
    corrective = None
    if job.get("keep_residual"):
        rest = rig.neutral
        corrective = compact_animation(rest + residual_frames(rig, frames, result.weights), rest,
                                       max_error=float(job.get("compact_max_error", DEFAULT_MAX_ERROR_M)),
                                       max_k=int(job.get("compact_max_k", DEFAULT_MAX_K)), scale=scale or 1.0)
    save_rig_result(job["output"], result, corrective)
    summary = {"keys": len(result.names), "arkit": sum(a is not None for a in result.match.arkit),
               "no_effect": list(result.no_effect), "residual_max": result.residual.max,
               "residual_rms": result.residual.rms,
               "residual_max_mm": result.residual_mm.max if result.residual_mm is not None else None,
               "residual_rms_mm": result.residual_mm.rms if result.residual_mm is not None else None,
               "corrective_keys": 0 if corrective is None else int(corrective.k + corrective.has_offset),
               "solve_s": time.perf_counter() - t0}
    return {"summary": summary, "warnings": list(result.warnings)}


def write_rig_output(job: dict[str, Any], vertices: np.ndarray, region, frames: np.ndarray, fps: float,
                     scale: float, rig: Rig | None = None) -> dict[str, Any]:
    """Solve the network's frames onto the staged keys (or `rig`, the keys made first); {"summary", "warnings"}
    for the "done" message."""
    return _solve_and_save(job, rig if rig is not None else _rig(job, vertices), frames, fps, region, scale)


#: share of the whole job's progress bar the making of the keys takes before the network (rig_auto)
MAKE_KEYS_SHARE = 0.3


def _make(vertices, triangles, region, align, progress, should_cancel):
    from ..autorig.build import make_rig

    def stage_progress(fraction: float, stage: str) -> None:
        if stage != "done":  # make_rig's last call; the job's own stages follow (or its "done" message)
            progress(stage, fraction)

    return make_rig(vertices, triangles, align=align, region=region, should_stop=should_cancel,
                    progress=stage_progress)


def run_make_rig_job(job: dict[str, Any], vertices, triangles, region, align, progress, should_cancel
                     ) -> dict[str, Any]:
    """Task "make_rig": the "done" message's fields; the keys in job "output" (madekeys.py)."""
    from .madekeys import save_made_keys

    t0 = time.perf_counter()
    made = _make(vertices, triangles, region, align, progress, should_cancel)
    keys = save_made_keys(job["output"], made)
    return {"frames": 0, "vertices": int(len(vertices)), "fps": 0, "output": str(job["output"]),
            "timings": {"make_keys": time.perf_counter() - t0}, "warnings": list(made.warnings),
            "alignment": _alignment(made), "lip_line": None, "compact": None, "rig": None,
            "made_keys": keys.summary()}


def _alignment(made) -> dict[str, Any] | None:
    """The made rig's placement as HeadFit.to_json() writes it (None unless the head was fitted)."""
    placement = made.report.get("placement")
    if placement is None:
        return None
    return {"matrix": [[float(x) for x in row] for row in placement["matrix"]], "scale": float(made.report["scale"]),
            "confidence": float(placement["confidence"]), "warnings": []}


@dataclass
class MadeFirst:
    rig: Rig  # the made keys, for the solve
    summary: dict[str, Any]  # for the "done" message's "made_keys"
    alignment: dict[str, Any] | None  # the placement the keys (and then the network) used


def make_keys_first(job: dict[str, Any], vertices, triangles, region, align, progress, should_cancel):
    """Job "rig_auto": make the keys (the first MAKE_KEYS_SHARE of the progress), write them to "made_keys";
    returns (MadeFirst, the alignment the network uses: the keys' own placement, its progress callback)."""
    from ..align.alignment import Similarity
    from .madekeys import save_made_keys

    if not job.get("made_keys"):
        raise RigError("the job asks for rig_auto but names no made_keys file")
    made = _make(vertices, triangles, region, align, lambda stage, f: progress(stage, MAKE_KEYS_SHARE * f),
                 should_cancel)
    keys = save_made_keys(job["made_keys"], made)
    rig = Rig.from_arrays(vertices, made.deltas, list(made.names))
    alignment = _alignment(made)
    network_align = Similarity.from_matrix(alignment["matrix"]) if alignment is not None else align

    def rest(stage: str, fraction: float) -> None:
        progress(stage, MAKE_KEYS_SHARE + (1.0 - MAKE_KEYS_SHARE) * fraction)

    summary = dict(keys.summary(), file=str(job["made_keys"]))
    return MadeFirst(rig, summary, alignment), network_align, rest


def run_solve_job(job: dict[str, Any], region, align) -> dict[str, Any]:
    """Task "solve": the "done" message's fields (no network ran). `align`: child.job_alignment's."""
    from ..align.head import resolve_placement

    vertices = np.load(job["vertices"], allow_pickle=False)
    triangles = np.load(job["triangles"], allow_pickle=False)
    rig = _rig(job, vertices)
    frames = load_motion(job["motion"])
    fps = float(job.get("fps") or 0)
    if not fps > 0:
        raise RigError(f"the solve job's fps must be positive, got {job.get('fps')!r}")
    warnings: list[str] = []
    scale = None
    try:
        transform, _fit = resolve_placement(align, vertices, triangles, region)
        scale = float(transform.scale)
    except AlignmentError as exc:
        warnings.append(f"the residual is in the object's units only ({exc})")
    out = _solve_and_save(job, rig, frames, fps, region, scale)
    return {"frames": int(frames.shape[0]), "vertices": int(frames.shape[1]), "fps": round(fps),
            "output": str(job["output"]), "timings": {"solve": out["summary"]["solve_s"]},
            "warnings": warnings + out["warnings"], "alignment": None, "lip_line": None, "compact": None,
            "rig": out["summary"]}

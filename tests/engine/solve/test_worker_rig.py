"""The worker's rig solve (worker/rig.py): the job Blender sends, the .npz it reads back (solve/rigresult.py)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from rig_motion import known_weights, load_ict, motion_of

from scantalk_addon.solve.rigresult import read_rig_result

REPO = Path(__file__).resolve().parents[3]
FACE = 9409


def _run(job: dict, tmp: Path) -> list[dict]:
    path = tmp / "job.json"
    path.write_text(json.dumps(job))
    proc = subprocess.run([sys.executable, "-m", "scantalk_addon.worker", str(path)], cwd=REPO, capture_output=True,
                          text=True, timeout=300)
    lines = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]
    assert lines, proc.stderr
    return lines


def _stage(tmp: Path, testdata: Path) -> tuple[dict, np.ndarray, list[str]]:
    neutral, deltas, names, tris = load_ict(testdata)
    keep = (tris < FACE).all(axis=1)
    np.save(tmp / "vertices.npy", neutral[:FACE])
    np.save(tmp / "triangles.npy", tris[keep])
    np.save(tmp / "deltas.npy", deltas[:, :FACE])
    weights = known_weights(20, names, (), seed=9, lengths=(10, 20))
    np.save(tmp / "motion.npy", motion_of(neutral[:FACE], deltas[:, :FACE], weights))
    job = {"task": "solve", "vertices": str(tmp / "vertices.npy"), "triangles": str(tmp / "triangles.npy"),
           "motion": str(tmp / "motion.npy"), "output": str(tmp / "out.npz"), "fps": 24, "align": "none",
           "rig_deltas": str(tmp / "deltas.npy"), "rig_names": names}
    return job, weights, names


def test_a_solve_task_runs_without_the_network_and_hands_back_the_weights(tmp_path, testdata_dir) -> None:
    job, weights, names = _stage(tmp_path, testdata_dir)
    *_, done = _run(job, tmp_path)
    assert done["type"] == "done", done
    assert done["rig"]["keys"] == 53 and done["rig"]["arkit"] == 53 and done["fps"] == 24
    result = read_rig_result(tmp_path / "out.npz")
    assert result.names == names and np.abs(result.weights - weights).max() < 0.1
    assert result.corrective_basis is None and np.isfinite(result.residual_max_mm)


def test_keep_residual_factors_what_the_keys_cannot_express(tmp_path, testdata_dir) -> None:
    job, _, names = _stage(tmp_path, testdata_dir)
    job |= {"rig_keys": ["jawOpen", "mouthClose"], "keep_residual": True}  # two keys cannot say it all
    *_, done = _run(job, tmp_path)
    assert done["type"] == "done", done
    result = read_rig_result(tmp_path / "out.npz")
    assert result.corrective_basis is not None and done["rig"]["corrective_keys"] >= 1
    motion = np.load(tmp_path / "motion.npy")
    rest = np.load(tmp_path / "vertices.npy")
    deltas = np.load(tmp_path / "deltas.npy")
    rebuilt = (rest + np.einsum("tk,kvc->tvc", result.weights, deltas)
               + np.einsum("tk,kvc->tvc", result.corrective_weights, result.corrective_basis)
               + result.corrective_offset)
    assert np.abs(rebuilt - motion).max() < np.abs(motion - rest).max() * 0.05


def test_a_solve_task_with_a_bad_motion_is_a_user_error(tmp_path, testdata_dir) -> None:
    job, _, _ = _stage(tmp_path, testdata_dir)
    np.save(tmp_path / "motion.npy", np.zeros((3, 7, 3), np.float32))
    *_, last = _run(job, tmp_path)
    assert last["type"] == "error" and last["kind"] == "RigError" and "moves 7 vertices" in last["message"]


def test_the_jobs_solve_settings_reach_the_solver(tmp_path, testdata_dir) -> None:
    job, weights, _ = _stage(tmp_path, testdata_dir)
    job |= {"rig_settings": {"smooth_residual": 0.0}}  # full-strength smoothing on every frame, rig-exact or not
    *_, smooth = _run(job, tmp_path)
    job |= {"rig_settings": {"smooth_acceleration": 0.0, "symmetry": 0.0}}
    *_, exact = _run(job, tmp_path)
    assert exact["type"] == "done" and exact["rig"]["residual_max"] < smooth["rig"]["residual_max"]
    assert exact["rig"]["residual_max"] < 0.01  # cm: under the 0.1 mm
    job |= {"rig_settings": {"smoothness": 1.0}}
    *_, bad = _run(job, tmp_path)
    assert bad["type"] == "error" and "unknown settings: smoothness" in bad["message"]

"""The worker's make-keys jobs (worker/rig.py, issue 25): the job Blender sends, the keys it reads back.

Task "make_rig" makes the keys only; "rig_auto" with output_format "rig" makes them first, then runs the
network and solves onto them, in one job. Both run the real make_rig on the oracle's decimated FLAME head.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from scantalk_addon.mesh.meshio import load_mesh
from scantalk_addon.solve.names import ARKIT_NAMES
from scantalk_addon.solve.rigresult import read_rig_result
from scantalk_addon.worker.madekeys import read_made_keys

REPO = Path(__file__).resolve().parents[3]


def _run(job: dict, tmp: Path) -> list[dict]:
    path = tmp / "job.json"
    path.write_text(json.dumps(job))
    proc = subprocess.run([sys.executable, "-m", "scantalk_addon.worker", str(path)], cwd=REPO, capture_output=True,
                          text=True, timeout=600)
    lines = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]
    assert lines, proc.stderr
    return lines


@pytest.fixture
def staged(tmp_path, oracle_dir):
    mesh = load_mesh(oracle_dir / "flame_decimated.ply")
    np.save(tmp_path / "vertices.npy", mesh.vertices.astype(np.float32))
    np.save(tmp_path / "triangles.npy", mesh.triangles)
    return {"vertices": str(tmp_path / "vertices.npy"), "triangles": str(tmp_path / "triangles.npy"),
            "align": "auto", "cancel_file": str(tmp_path / "cancel")}, mesh


def test_a_make_rig_job_hands_back_the_keys_with_progress_and_its_placement(tmp_path, staged) -> None:
    job, mesh = staged
    job |= {"task": "make_rig", "output": str(tmp_path / "made.npz")}
    *progress, done = _run(job, tmp_path)
    assert done["type"] == "done", done
    stages = [m["stage"] for m in progress if m["type"] == "progress"]
    assert {"head fit", "registration", "transfer"} <= set(stages), stages
    made = done["made_keys"]
    keys = read_made_keys(tmp_path / "made.npz", len(mesh.vertices))
    assert keys.names == made["names"] and set(keys.names) <= set(ARKIT_NAMES) and len(keys.names) >= 51
    assert {"eyeBlinkLeft", "eyeBlinkRight", "jawOpen", "eyeLookInLeft"} <= set(keys.names)
    assert "tongueOut" in made["not_made"] and made["not_made"]["tongueOut"]
    jaw = keys.deltas[keys.names.index("jawOpen")]
    assert np.linalg.norm(jaw, axis=1).max() > 0.003, "jawOpen does not move the FLAME head (metres) by 3 mm"
    assert done["alignment"]["confidence"] > 0 and len(done["alignment"]["matrix"]) == 4


def test_a_cancelled_make_rig_job_writes_no_keys(tmp_path, staged) -> None:
    job, _ = staged
    job |= {"task": "make_rig", "output": str(tmp_path / "made.npz")}
    Path(job["cancel_file"]).touch()  # cancelled before the first stage: make_rig's first check stops it
    *_, last = _run(job, tmp_path)
    assert last["type"] == "cancelled", last
    assert not (tmp_path / "made.npz").exists()


def test_a_make_rig_job_refuses_a_mesh_that_is_no_head(tmp_path) -> None:
    import trimesh

    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    np.save(tmp_path / "vertices.npy", ball.vertices.astype(np.float32))
    np.save(tmp_path / "triangles.npy", ball.faces.astype(np.int64))
    job = {"task": "make_rig", "vertices": str(tmp_path / "vertices.npy"), "triangles": str(tmp_path / "triangles.npy"),
           "align": "auto", "output": str(tmp_path / "made.npz")}
    *_, last = _run(job, tmp_path)
    assert last["type"] == "error" and last["kind"] == "AlignmentError", last
    assert not (tmp_path / "made.npz").exists()


def test_rig_auto_makes_the_keys_then_solves_the_network_onto_them(tmp_path, staged, oracle_dir, short_wav) -> None:
    job, mesh = staged
    job |= {"audio": short_wav, "checkpoint": str(oracle_dir / "scantalk_random.pth.tar"), "style": "vocaset",
            "output": str(tmp_path / "solve.npz"), "output_format": "rig", "rig_auto": True,
            "made_keys": str(tmp_path / "made.npz"), "rig_names": [], "rig_mapping": None,
            "use_cache": False}
    *progress, done = _run(job, tmp_path)
    assert done["type"] == "done", done
    fractions = [m["fraction"] for m in progress if m["type"] == "progress"]
    keys = read_made_keys(done["made_keys"]["file"], len(mesh.vertices))
    result = read_rig_result(tmp_path / "solve.npz")
    assert result.names == keys.names and result.weights.shape == (done["frames"], len(keys.names))
    assert done["rig"]["keys"] == len(keys.names) == done["rig"]["arkit"]
    assert result.weights[:, keys.names.index("jawOpen")].max() > 0.05, "the solved jaw does not move"
    assert done["alignment"] is not None  # the keys' placement, which the network used too
    # the making of the keys is the first part of the job's progress, the network the rest
    stages = [m["stage"] for m in progress if m["type"] == "progress"]
    assert stages.index("registration") < stages.index("network") and max(fractions) <= 1.0

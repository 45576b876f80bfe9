"""The real worker (`python -m scantalk_addon.worker JOB.json`) through scantalk_addon.worker.jobs."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from scantalk_addon.worker import jobs
from scantalk_addon.errors import AudioError, CancelledError, CheckpointError
from scantalk_addon.formats.frames import read_pc2
from scantalk_addon.mesh.meshio import load_mesh

REPO = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def flame(oracle_dir):
    m = load_mesh(oracle_dir / "FLAME_sample.ply")
    return m.vertices.astype(np.float32), m.triangles


def _job(oracle_dir: Path, tmp_path, flame, **over):
    v, t = flame
    spec = {
        "audio": str(oracle_dir / "speech_b_16k.wav"),
        "checkpoint": str(oracle_dir / "scantalk_random.pth.tar"),
        "style": "vocaset",
        "align": "none",
        "cache_dir": str(tmp_path / "opcache"),
        "threads": 2,
    }
    spec.update(over)
    job = jobs.WorkerJob(spec, workdir=tmp_path / "job")
    job.stage_arrays(v, t)
    return job


def test_flame_case_matches_the_oracle(oracle_dir, tmp_path, flame):
    job = _job(oracle_dir, tmp_path, flame).start()
    stages = []
    try:
        done = job.wait(timeout=600, on_progress=lambda p: stages.append(p.stage))
        frames, start, rate = read_pc2(done.output)
    finally:
        job.cleanup()
    expected = np.load(oracle_dir / "flame_speech_b_expected.npy")
    assert frames.shape == expected.shape == (done.frames, done.vertices, 3)
    assert done.fps == 30 and (start, rate) == (0.0, 1.0)
    d = frames.astype(np.float64) - expected
    assert np.abs(d).max() <= 1e-5 and np.sqrt((d**2).mean()) <= 1e-6
    assert {"load", "audio", "operators", "network", "write", "imports", "worker_total"} <= set(done.timings)
    assert {"load", "audio", "operators", "network"} <= set(stages) <= set(jobs.STAGE_LABELS)
    assert not job.dir.exists()


def test_user_error_passes_through_verbatim(oracle_dir, tmp_path, flame):
    with _job(oracle_dir, tmp_path, flame, audio=str(tmp_path / "missing.wav")).start() as job:
        with pytest.raises(AudioError) as info:
            job.wait(timeout=300)
    assert "missing.wav" in str(info.value)


def test_invalid_checkpoint_is_a_checkpoint_error(oracle_dir, tmp_path, flame):
    bad = tmp_path / "bad.pth.tar"
    bad.write_bytes(b"not a checkpoint at all")
    with _job(oracle_dir, tmp_path, flame, checkpoint=str(bad)).start() as job:
        with pytest.raises(CheckpointError):
            job.wait(timeout=300)


def test_cancel_file_present_stops_before_any_output(oracle_dir, tmp_path, flame):
    job = _job(oracle_dir, tmp_path, flame)
    Path(job.job["cancel_file"]).touch()
    job.start()
    out = Path(job.job["output"])
    with pytest.raises(CancelledError):
        job.wait(timeout=300)
    assert not out.exists()
    job.cleanup()


def test_malformed_job_file_is_exit_2_with_a_json_error(tmp_path):
    jf = tmp_path / "job.json"
    jf.write_text(json.dumps({"audio": "x"}))
    r = subprocess.run([sys.executable, "-m", "scantalk_addon.worker", str(jf)], cwd=REPO,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    msg = json.loads(r.stdout.strip().splitlines()[-1])
    assert msg["type"] == "error" and msg["kind"] == "JobFileError" and "lacks" in msg["message"]


def test_protocol_stdout_carries_only_json(tmp_path):
    # A library printing to stdout must not break the protocol: the worker moves fd 1 to stderr.
    code = (
        "import sys; from scantalk_addon.worker import child as worker; "
        "e = worker.Emitter(worker._protocol_stream()); print('noise'); "
        "import os; os.write(1, b'raw noise\\n'); e.send(type='done')"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.stdout.strip().splitlines() == ['{"type": "done"}']
    assert "noise" in r.stderr and "raw noise" in r.stderr


def test_matrix_alignment_region_and_strength_equal_the_engine_run(oracle_dir, tmp_path, flame, short_wav):
    """The job's {"matrix"} align, region .npy and strength reach pipeline.animate unchanged."""
    from scantalk_addon.align.alignment import Similarity
    from scantalk_addon.pipeline import animate

    v, t = flame
    rot = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # a Z-up mesh in centimetres, 2 m away
    sim = Similarity.from_parts(0.01, rot, [0.3, -2.0, 0.1])
    mesh_v = sim.from_network(v.astype(np.float64)).astype(np.float32)
    weights = np.where(v[:, 1] > np.median(v[:, 1]), 1.0, 0.0).astype(np.float32)
    weights[weights > 0] *= np.linspace(0.2, 1.0, int((weights > 0).sum()), dtype=np.float32)
    job = _job(oracle_dir, tmp_path, (mesh_v, t), audio=short_wav, align={"matrix": sim.matrix.tolist()}, strength=0.5)
    job.stage_arrays(mesh_v, t, weights)
    with job.start():
        done = job.wait(timeout=600)
        frames, _start, _rate = read_pc2(done.output)
    assert done.alignment is None  # only "auto" reports a fit
    ref = animate(mesh_v, t, short_wav, oracle_dir / "scantalk_random.pth.tar", align=sim, region=weights,
                  strength=0.5, cache_dir=tmp_path / "opcache")
    np.testing.assert_array_equal(frames, ref.frames)
    still = weights == 0
    np.testing.assert_array_equal(frames[:, still], np.broadcast_to(mesh_v[still], frames[:, still].shape))
    assert np.abs(frames[:, ~still] - mesh_v[~still]).max() > 1e-4  # centimetres: the region moves


def test_auto_job_reports_its_fit_and_a_bad_align_is_a_job_error(oracle_dir, tmp_path, flame, short_wav):
    with _job(oracle_dir, tmp_path, flame, audio=short_wav, align="auto").start() as job:
        done = job.wait(timeout=600)
    assert set(done.alignment) >= {"matrix", "scale", "confidence", "warnings"}
    assert np.asarray(done.alignment["matrix"]).shape == (4, 4)
    assert done.lip_line is None or all(0 <= i < len(flame[0]) for i in done.lip_line)
    with _job(oracle_dir, tmp_path / "bad", flame, audio=short_wav, align={"rows": 4}).start() as job:
        with pytest.raises(jobs.ScanTalkError, match="the job's align must be a mode name"):
            job.wait(timeout=300)

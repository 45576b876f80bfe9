"""The worker's issue-8 job keys: motion controls and output_format "compact" (an .npz for Blender)."""

from pathlib import Path

import numpy as np
import pytest

from scantalk_addon.worker import jobs
from scantalk_addon.errors import MotionError
from scantalk_addon.mesh.meshio import load_mesh
from scantalk_addon.motion.controls import MotionControls, apply_motion



def _job(oracle_dir: Path, tmp_path, mesh, **over):
    spec = {"audio": str(oracle_dir / "speech_a_16k.wav"), "checkpoint": str(oracle_dir / "scantalk_random.pth.tar"),
            "style": "biwi", "align": "none", "cache_dir": str(tmp_path / "opcache"), "threads": 2}
    spec.update(over)
    job = jobs.WorkerJob(spec, workdir=tmp_path / "job")
    job.stage_arrays(mesh.vertices.astype(np.float32), mesh.triangles)
    return job


def test_compact_job_writes_the_npz_blender_reads_with_the_motion_applied(oracle_dir, tmp_path):
    mesh = load_mesh(oracle_dir / "flame_decimated.ply")
    out = tmp_path / "anim.npz"
    job = _job(oracle_dir, tmp_path, mesh, output=str(out), output_format="compact", smoothing=2, offset=-1, blend_frames=3,
               compact_max_k=128, compact_max_error=2e-4).start()
    try:
        done = job.wait(timeout=600)
    finally:
        job.cleanup()
    rest = mesh.vertices.astype(np.float32)
    want = apply_motion(np.load(oracle_dir / "decimated_speech_a_expected.npy") - rest[None],
                        MotionControls(smoothing=2, offset=-1, blend_frames=3))
    with np.load(out, allow_pickle=False) as z:
        basis, weights, offset, k = z["basis"], z["weights"], z["offset"], int(z["k"])
        assert int(z["fps"]) == done.fps == 25 and float(z["max_error"]) == done.compact["max_error"]
    assert done.output == str(out) and done.frames == len(want) and done.vertices == len(rest)
    assert basis.shape == (k, len(rest), 3) and weights.shape == (len(want), k) and k == done.compact["k"]
    assert weights.min() >= 0.0 and weights.max() <= 1.0 and offset.shape == rest.shape  # Blender's 0..1 sliders
    rec = np.einsum("tk,kvc->tvc", weights, basis) + offset[None]
    err = np.linalg.norm(rec - want, axis=2).max()
    assert err <= 2e-4 + 1e-5 and not done.compact["capped"]  # the engine's own error plus the oracle tolerance
    assert done.compact["target_m"] == pytest.approx(2e-4) and "compact" in done.timings


def test_bad_job_keys_fail_before_the_network_runs(oracle_dir, tmp_path):
    """worker.run_job in this process: each bad key is refused before any progress is reported."""
    import io

    from scantalk_addon.errors import ScanTalkError
    from scantalk_addon.worker.child import Emitter, run_job

    mesh = load_mesh(oracle_dir / "flame_decimated.ply")
    np.save(tmp_path / "v.npy", mesh.vertices.astype(np.float32))
    np.save(tmp_path / "t.npy", mesh.triangles)
    base = {"vertices": str(tmp_path / "v.npy"), "triangles": str(tmp_path / "t.npy"),
            "audio": str(oracle_dir / "speech_a_16k.wav"), "checkpoint": str(oracle_dir / "scantalk_random.pth.tar"),
            "style": "biwi", "align": "none", "output": str(tmp_path / "x.npz")}
    for over, error, words in [({"offset": 0.5}, MotionError, "offset"),
                               ({"smoothing": -2}, MotionError, "smoothing"),
                               ({"compact_max_k": 0}, MotionError, "1 to 256"),
                               ({"compact_max_error": -1.0}, MotionError, "above 0"),
                               ({"output_format": "fbx"}, ScanTalkError, "output_format")]:
        stream = io.StringIO()
        with pytest.raises(error, match=words):
            run_job({**base, **over}, Emitter(stream))
        assert stream.getvalue() == "" and not (tmp_path / "x.npz").exists()

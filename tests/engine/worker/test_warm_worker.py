"""The warm worker (`python -m scantalk_addon.worker --serve` through jobs.WorkerJob(warm=True))."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from scantalk_addon.worker import jobs
from scantalk_addon.errors import CancelledError
from scantalk_addon.formats.frames import read_pc2
from scantalk_addon.mesh.meshio import load_mesh

REPO = Path(__file__).resolve().parents[3]

pytestmark = pytest.mark.skipif(sys.platform.startswith("win"), reason="POSIX signals and process checks")


@pytest.fixture(scope="module")
def flame(oracle_dir):
    m = load_mesh(oracle_dir / "FLAME_sample.ply")
    return m.vertices.astype(np.float32), m.triangles


@pytest.fixture(scope="module")
def long_wav(oracle_dir, cut_wav):
    """12 s (the oracle speech three times): a job that is surely still running when cancelled."""
    return cut_wav(oracle_dir / "speech_b_16k.wav", repeat=3)


@pytest.fixture(autouse=True)
def no_warm_worker_left():
    jobs.stop_warm()
    yield
    jobs.stop_warm()
    assert jobs.current_warm() is None


def _job(oracle_dir: Path, tmp_path, flame, audio, name, idle_timeout=60.0, **over):
    v, t = flame
    spec = {"audio": audio, "checkpoint": str(oracle_dir / "scantalk_random.pth.tar"), "style": "vocaset",
            "align": "none", "cache_dir": str(tmp_path / "opcache"), "threads": 2}
    spec.update(over)
    job = jobs.WorkerJob(spec, workdir=tmp_path / name, warm=True, idle_timeout=idle_timeout)
    job.stage_arrays(v, t)
    return job


def _run(job, **kw):
    job.start()
    try:
        return job.wait(timeout=300, **kw), job.pid
    finally:
        job.cleanup()


def _gone(pid: int, within: float) -> bool:
    """The process `pid` has ended and been reaped within `within` seconds."""
    deadline = time.monotonic() + within
    while time.monotonic() < deadline:
        if not Path(f"/proc/{pid}").exists():
            return True
        time.sleep(0.05)
    return False


def _no_warm_worker(within: float = 5.0) -> bool:
    deadline = time.monotonic() + within
    while jobs.current_warm() is not None and time.monotonic() < deadline:
        time.sleep(0.05)
    return jobs.current_warm() is None


def test_two_jobs_run_on_one_process_skip_the_start_up_and_equal_a_one_shot_worker(oracle_dir, tmp_path, flame, short_wav):
    done1, pid1 = _run(_job(oracle_dir, tmp_path, flame, short_wav, "j1", output=str(tmp_path / "warm1.pc2")))
    assert jobs.current_warm() is not None and jobs.current_warm().pid == pid1
    # The same mesh again: operators from memory, torch and the checkpoint already loaded.
    done2, pid2 = _run(_job(oracle_dir, tmp_path, flame, short_wav, "j2", output=str(tmp_path / "warm2.pc2")))
    assert pid2 == pid1 and jobs.current_warm().jobs_served == 2
    # one process (no second start-up: torch stays imported) and the checkpoint not read again ("load" is 0
    # exactly when the process held it); how much faster that is, is bench/'s to say, not a timed assert
    assert done2.timings["load"] == 0 < done1.timings["load"]
    assert not (tmp_path / "j1").exists() and not (tmp_path / "j2").exists()  # files cleaned, worker kept
    assert jobs.active_jobs() == []
    v, t = flame
    cold = jobs.WorkerJob({"audio": short_wav, "checkpoint": str(oracle_dir / "scantalk_random.pth.tar"),
                           "style": "vocaset", "align": "none", "cache_dir": str(tmp_path / "cold-cache"),
                           "threads": 2, "output": str(tmp_path / "cold.pc2")}, workdir=tmp_path / "cold")
    cold.stage_arrays(v, t)
    _run(cold)
    assert cold.pid != pid1
    ref = read_pc2(tmp_path / "cold.pc2")[0]
    for name in ("warm1.pc2", "warm2.pc2"):
        out = read_pc2(tmp_path / name)[0]
        assert out.shape == ref.shape and np.array_equal(out, ref), name


def test_a_killed_warm_worker_fails_its_job_and_is_replaced(oracle_dir, tmp_path, flame, short_wav):
    _done, pid1 = _run(_job(oracle_dir, tmp_path, flame, short_wav, "a"))
    job = _job(oracle_dir, tmp_path, flame, str(oracle_dir / "speech_b_16k.wav"), "b")  # long enough to be caught running
    job.start()
    assert job.pid == pid1
    deadline = time.monotonic() + 60
    while job.stage == "starting" and time.monotonic() < deadline:
        job.events()
        time.sleep(0.005)
    os.kill(pid1, signal.SIGKILL)
    with pytest.raises(jobs.WorkerCrashedError, match="killed by signal SIGKILL"):
        job.wait(timeout=60)
    job.cleanup()
    assert not job.dir.exists()
    done, pid2 = _run(_job(oracle_dir, tmp_path, flame, short_wav, "c"))  # transparently a fresh worker
    assert pid2 != pid1 and done.frames > 0
    # Killed while idle: the next job does not notice.
    os.kill(pid2, signal.SIGKILL)
    assert _gone(pid2, 10)
    done, pid3 = _run(_job(oracle_dir, tmp_path, flame, short_wav, "d"))
    assert pid3 not in (pid1, pid2) and done.frames > 0


def test_cancel_stops_the_job_and_the_worker_stays_usable(oracle_dir, tmp_path, flame, short_wav, long_wav):
    _done, pid = _run(_job(oracle_dir, tmp_path, flame, short_wav, "first"))
    job = _job(oracle_dir, tmp_path, flame, short_wav, "cancelled")
    Path(job.job["cancel_file"]).touch()  # cancelled before its first stage
    job.start()
    with pytest.raises(CancelledError):
        job.wait(timeout=60)
    out = Path(job.job["output"])
    job.cleanup()
    assert not out.exists() and jobs.current_warm().pid == pid
    # Cancelled mid-run (the sidebar's Cancel): the worker stops at its next check and stays.
    job = _job(oracle_dir, tmp_path, flame, long_wav, "mid")
    job.start()
    deadline = time.monotonic() + 60
    while job.stage != "network" and time.monotonic() < deadline:
        job.events()
        time.sleep(0.005)
    assert job.stage == "network" and not job.finished
    job.cancel(grace_s=3600)  # never killed within the wait: it stopped at its own check, and stays
    with pytest.raises(CancelledError):
        job.wait(timeout=300)
    job.cleanup()
    assert jobs.current_warm() is not None and jobs.current_warm().pid == pid
    done, pid_after = _run(_job(oracle_dir, tmp_path, flame, short_wav, "after"))
    assert pid_after == pid and done.frames > 0


def test_idle_timeout_ends_the_worker_by_itself(oracle_dir, tmp_path, flame, short_wav):
    _done, pid = _run(_job(oracle_dir, tmp_path, flame, short_wav, "x", idle_timeout=1.0))
    assert _gone(pid, 15), "the warm worker outlived its idle timeout"
    assert _no_warm_worker()
    # Blender's timer side: stop_idle_warm() stops a worker idle for longer than asked (one that
    # never got a job: nothing imported, so it starts in a blink).
    pid = jobs.warm_worker(sys.executable, jobs.worker_environment(), 60.0).pid
    assert jobs.stop_idle_warm(3600) and jobs.current_warm() is not None
    assert not jobs.stop_idle_warm(0) and _gone(pid, 10)


def _serve(*args):
    proc = subprocess.Popen([sys.executable, "-m", "scantalk_addon.worker", "--serve", *args], cwd=REPO,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ready = json.loads(proc.stdout.readline())
    assert ready["type"] == "ready" and ready["pid"] == proc.pid
    return proc


def test_prewarm_starts_the_worker_that_the_next_job_uses(oracle_dir, tmp_path, flame, short_wav):
    w = jobs.prewarm(idle_timeout=60, checkpoint=str(oracle_dir / "scantalk_random.pth.tar"))
    assert w is not None and jobs.prewarm(idle_timeout=60) is w  # once
    assert w.preloaded.wait(120), "no preloaded answer"
    done, pid = _run(_job(oracle_dir, tmp_path, flame, short_wav, "after-prewarm"))
    assert pid == w.pid and done.timings["load"] == 0, done.timings  # the preloaded checkpoint, not read again


def test_closing_stdin_ends_the_worker_and_bad_requests_are_answered():
    proc = _serve()
    proc.stdin.write("not json\n")
    proc.stdin.write(json.dumps({"type": "job"}) + "\n")
    proc.stdin.flush()
    for _ in range(2):
        msg = json.loads(proc.stdout.readline())
        assert msg["type"] == "error" and msg["kind"] == "JobFileError" and "bad request" in msg["message"]
    proc.stdin.write(json.dumps({"type": "job", "file": "/no/such/job.json"}) + "\n")
    proc.stdin.flush()
    msg = json.loads(proc.stdout.readline())
    assert msg["type"] == "error" and "job file not found" in msg["message"]
    assert proc.poll() is None  # a bad job leaves it serving
    proc.stdin.close()
    assert proc.wait(timeout=15) == 0
    assert "torch" not in proc.stderr.read()  # nothing imported it: no job ran


def test_idle_timeout_argument_and_quit():
    proc = _serve("--idle-timeout", "0.5")
    bye = json.loads(proc.stdout.readline())
    assert bye == {"type": "bye", "reason": "idle", "jobs": 0}  # it left because it was idle, not killed
    assert proc.wait(timeout=120) == 0
    proc = _serve()
    proc.stdin.write(json.dumps({"type": "quit"}) + "\n")
    proc.stdin.flush()
    assert json.loads(proc.stdout.readline())["reason"] == "quit" and proc.wait(timeout=15) == 0

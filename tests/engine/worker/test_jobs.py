"""The worker process wrapper (scantalk_addon.worker.jobs), driven with small fake workers (no torch)."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from scantalk_addon.worker import jobs
from scantalk_addon.errors import AudioError, CancelledError

REPO = Path(__file__).resolve().parents[3]

FAKE = textwrap.dedent(
    """
    import json, os, sys, time
    job = json.load(open(sys.argv[1]))
    mode = job["mode"]
    def send(**m):
        sys.stdout.write(json.dumps(m) + "\\n"); sys.stdout.flush()
    if mode == "ok":
        print("library chatter that is not JSON")
        for i in range(5):
            send(type="progress", stage="network", fraction=i / 5)
        open(job["output"], "wb").write(b"x")
        send(type="done", frames=3, vertices=4, fps=30, output=job["output"], timings={"network": 0.1}, warnings=["w"])
    elif mode == "error":
        send(type="error", kind="AudioError", message="cannot read audio: x.wav; give a WAV file")
        sys.exit(2)
    elif mode == "crash":
        print("Segmentation fault in libfoo", file=sys.stderr)
        sys.exit(1)
    elif mode == "sleep":
        send(type="progress", stage="load", fraction=0.0)
        time.sleep(60)
    elif mode == "cooperative":
        send(type="progress", stage="network", fraction=0.5)
        while not os.path.exists(job["cancel_file"]):
            time.sleep(0.02)
        send(type="cancelled")
        sys.exit(3)
    elif mode == "deaf":
        send(type="progress", stage="network", fraction=0.5)
        import signal; signal.signal(signal.SIGTERM, signal.SIG_IGN)
        time.sleep(60)
    """
)


@pytest.fixture
def fake(tmp_path):
    script = tmp_path / "fake_worker.py"
    script.write_text(FAKE)

    def make(mode, **kw):
        return jobs.WorkerJob({"mode": mode}, argv=[sys.executable, str(script)], workdir=tmp_path / f"job-{mode}", **kw)

    return make


def test_success_streams_progress_and_result(fake):
    job = fake("ok").start()
    seen = []
    done = job.wait(timeout=30, on_progress=seen.append)
    assert isinstance(done, jobs.Done)
    assert (done.frames, done.vertices, done.fps) == (3, 4, 30)
    assert done.timings == {"network": 0.1} and done.warnings == ["w"]
    assert [p.fraction for p in seen] == [0.0, 0.2, 0.4, 0.6, 0.8]
    assert Path(done.output).read_bytes() == b"x"
    assert job in jobs.active_jobs()
    job.cleanup()
    assert not job.dir.exists() and job not in jobs.active_jobs()


def test_engine_error_comes_back_as_its_class_with_the_message_verbatim(fake):
    with fake("error").start() as job:
        with pytest.raises(AudioError, match=r"^cannot read audio: x.wav; give a WAV file$"):
            job.wait(timeout=30)
    assert not job.dir.exists()


def test_crash_without_result_is_reported_with_the_last_stderr_line(fake):
    with fake("crash").start() as job:
        with pytest.raises(jobs.WorkerCrashedError, match=r"exited with code 1.*Segmentation fault in libfoo"):
            job.wait(timeout=30)


@pytest.mark.skipif(sys.platform.startswith("win"), reason="POSIX signals")
def test_killed_mid_run_is_reported_and_cleaned(fake):
    job = fake("sleep").start()
    deadline = time.monotonic() + 20
    while job.stage != "load" and time.monotonic() < deadline:
        job.events()
        time.sleep(0.02)
    assert job.stage == "load"
    os.kill(job.pid, signal.SIGKILL)
    with pytest.raises(jobs.WorkerCrashedError, match="killed by signal SIGKILL"):
        job.wait(timeout=30)
    job.cleanup()
    assert not job.dir.exists()


def test_cancel_is_cooperative_first(fake):
    job = fake("cooperative").start()
    while job.stage != "network":
        job.events()
        time.sleep(0.02)
    job.cancel(grace_s=3600)  # never killed within the wait: a CancelledError means it stopped by itself
    with pytest.raises(CancelledError):
        job.wait(timeout=300)
    job.cleanup()
    assert not job.dir.exists()


def test_cancel_kills_a_worker_that_does_not_listen(fake):
    job = fake("deaf").start()
    while job.stage != "network":
        job.events()
        time.sleep(0.02)
    job.cancel(grace_s=0.3)
    with pytest.raises(CancelledError):
        job.wait(timeout=30)
    assert job._proc.poll() is not None
    job.cleanup()


def test_wait_honours_should_cancel(fake):
    with fake("cooperative").start() as job:
        with pytest.raises(CancelledError):
            job.wait(timeout=30, should_cancel=lambda: job.stage == "network")


def test_start_failure_is_a_clear_error(tmp_path):
    job = jobs.WorkerJob({}, argv=[str(tmp_path / "no-such-python")], workdir=tmp_path / "j")
    with pytest.raises(jobs.WorkerCrashedError, match="cannot start the ScanTalk worker"):
        job.start()
    assert not (tmp_path / "j").exists()


def test_stage_arrays_writes_npy(tmp_path):
    import numpy as np

    job = jobs.WorkerJob({}, workdir=tmp_path / "j")
    job.stage_arrays(np.zeros((4, 3)), [[0, 1, 2]])
    v = np.load(job.job["vertices"])
    t = np.load(job.job["triangles"])
    assert v.dtype == np.float32 and v.shape == (4, 3) and t.dtype == np.int64
    job.cleanup()


def test_worker_environment_puts_the_package_first_and_drops_user_site(tmp_path):
    env = jobs.worker_environment([str(tmp_path), "/does/not/exist", str(tmp_path)])
    parts = env["PYTHONPATH"].split(os.pathsep)
    assert parts == [jobs.PACKAGE_PARENT, str(tmp_path)]
    assert env["PYTHONNOUSERSITE"] == "1"
    assert Path(jobs.PACKAGE_PARENT, "scantalk_addon", "worker", "jobs.py").is_file()


def test_importing_jobs_and_timing_pulls_no_heavy_module():
    code = (
        "import sys; import scantalk_addon.worker.jobs, scantalk_addon.errors, scantalk_addon.motion.timing; "
        "bad = [m for m in ('torch', 'bpy', 'scipy', 'trimesh') if m in sys.modules]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr

"""torchrun on CPU (gloo): 2 ranks give one process's parameters; a killed rank leaves a resumable run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path


from scantalk_addon.net.checkpoint import read_checkpoint
from scantalk_addon.train.log import read_csv
from scantalk_addon.train.loop import CHECKPOINT, Options, train

REPO = Path(__file__).resolve().parents[3]


def _torchrun(opts: dict, nproc: int = 2) -> subprocess.Popen:
    """`torchrun --standalone --nproc_per_node N -m scantalk_addon train ...` (the README's command)."""
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={nproc}",
           "-m", "scantalk_addon", "train", *_flags(opts)]
    return subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})


def _flags(opts: dict) -> list[str]:
    out = []
    for k, v in opts.items():
        if k == "audio_dropout":
            out += [] if v else ["--no-audio-dropout"]
        elif k == "progress":
            out += [] if v else ["--no-progress"]
        elif v is True:
            out.append("--" + k.replace("_", "-"))
        elif v is not False and v is not None:
            out += ["--" + k.replace("_", "-"), str(v)]
    return out


def _base(tiny_dir: Path, out: Path, **kw) -> dict:
    return {"data": str(tiny_dir / "data"), "out": str(out), "init": str(tiny_dir / "student.pth.tar"),
            "audio_dropout": False, "progress": False, "save_every": 0, "loss": "masked", **kw}


def _max_diff(a: Path, b: Path) -> float:
    wa = read_checkpoint(a / CHECKPOINT)["autoencoder_state_dict"]
    wb = read_checkpoint(b / CHECKPOINT)["autoencoder_state_dict"]
    return max(float((wa[k] - wb[k]).abs().max()) for k in wa)


def test_two_ranks_equal_one_process_over_the_same_samples(tiny_dir, tmp_path):
    proc = _torchrun(_base(tiny_dir, tmp_path / "ddp", steps=5))
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out.decode()[-3000:]
    train(Options(**_base(tiny_dir, tmp_path / "one", steps=5, batch=2, threads=1)))  # the workers' 1 thread
    assert _max_diff(tmp_path / "ddp", tmp_path / "one") <= 1e-6
    rows = [r for r in read_csv(tmp_path / "ddp" / "log.csv") if r["sample"] != "val"]
    assert len(rows) == 5


def _workers(parent: int) -> dict[int, int]:
    """rank → pid of torchrun's worker processes (children of `parent` with RANK in their environment)."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            if ppid != parent:
                continue
            env = dict(kv.split("=", 1) for kv in (entry / "environ").read_text().split("\0") if "=" in kv)
        except (OSError, ValueError, IndexError):
            continue
        if "RANK" in env:
            found[int(env["RANK"])] = int(entry.name)
    return found


def test_a_killed_rank_leaves_a_run_that_resumes(tiny_dir, tmp_path):
    run = tmp_path / "run"
    proc = _torchrun(_base(tiny_dir, run, steps=60, save_every=2))
    log = run / "log.csv"
    deadline = time.monotonic() + 900  # a hang guard only: on a loaded machine four steps can take minutes
    while time.monotonic() < deadline and proc.poll() is None and (not log.exists() or len(read_csv(log)) < 4):
        time.sleep(0.2)
    assert proc.poll() is None and len(read_csv(log)) >= 4, "training did not log four steps"
    workers = _workers(proc.pid)
    assert 1 in workers, "torchrun's rank 1 was not found"
    os.kill(workers[1], signal.SIGKILL)
    proc.communicate(timeout=240)
    assert proc.returncode != 0
    info = read_checkpoint(run / CHECKPOINT)["scantalk_train"]
    assert info["step"] >= 2 and not info["done"]
    end = info["step"] + 2
    proc = _torchrun(_base(tiny_dir, run, steps=end, save_every=2, resume=True))
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out.decode()[-3000:]
    train(Options(**_base(tiny_dir, tmp_path / "one", steps=end, batch=2, threads=1)))
    assert _max_diff(run, tmp_path / "one") <= 1e-6
    steps = [int(r["step"]) for r in read_csv(log) if r["sample"] != "val"]
    assert steps == list(range(1, end + 1))

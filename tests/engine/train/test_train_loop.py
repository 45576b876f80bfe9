"""train/loop.py: checkpoints in the official format, resume with nothing lost, the log, the options."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from scantalk_addon.errors import DataError
from scantalk_addon.net.checkpoint import load_checkpoint, read_checkpoint
from scantalk_addon.train.log import read_csv
from scantalk_addon.train.loop import CHECKPOINT, Options, TrainingError, train

REPO = Path(__file__).resolve().parents[3]


def _opts(tiny_dir: Path, out: Path, **kw) -> Options:
    base = dict(data=str(tiny_dir / "data"), out=str(out), init=str(tiny_dir / "student.pth.tar"),
                audio_dropout=False, progress=False, steps=4, save_every=0)
    base.update(kw)
    return Options(**base)


def _weights(run: Path) -> dict[str, torch.Tensor]:
    return read_checkpoint(run / CHECKPOINT)["autoencoder_state_dict"]


def test_checkpoint_is_the_official_format_and_loads_everywhere(tiny_dir, tmp_path):
    from scantalk_addon.net.model import ScanTalk

    pos = train(_opts(tiny_dir, tmp_path / "run", steps=3, loss="masked"))
    ck = read_checkpoint(tmp_path / "run" / CHECKPOINT)
    assert {"epoch", "autoencoder_state_dict", "optimizer_state_dict"} <= set(ck)
    assert list(ck["autoencoder_state_dict"]) == list(load_checkpoint(tiny_dir / "student.pth.tar").state)
    assert ck["optimizer_state_dict"]["param_groups"][0]["lr"] == 1e-4
    assert ck["scantalk_train"]["step"] == pos.step == 3
    load_checkpoint(tmp_path / "run" / CHECKPOINT)
    ScanTalk.from_checkpoint(tmp_path / "run" / CHECKPOINT)
    rows = read_csv(tmp_path / "run" / "log.csv")
    assert list(rows[0]) == ["step", "epoch", "sample", "loss", "rec", "mouth", "vel"]
    train_rows = [r for r in rows if r["sample"] != "val"]
    assert [int(r["step"]) for r in train_rows] == [1, 2, 3]
    for r in train_rows:
        assert float(r["loss"]) == pytest.approx(float(r["rec"]) + float(r["mouth"]) + float(r["vel"]), rel=1e-9)
    assert [r["sample"] for r in rows].count("val") == 1  # the epoch's end (3 training clips) is the run's end
    assert list((tmp_path / "run" / "tensorboard").glob("events.out.tfevents.*"))


def test_inspect_checkpoint_reports_a_trained_checkpoint_usable(tiny_dir, tmp_path):
    from scantalk_addon.net.checkpoint_report import inspect_checkpoint

    train(_opts(tiny_dir, tmp_path / "run", steps=1))
    report = inspect_checkpoint(tmp_path / "run" / CHECKPOINT)
    assert report.usable, report.problem
    assert "scantalk_train" in report.extras


def test_resumed_run_equals_the_uninterrupted_one(tiny_dir, tmp_path):
    """3 steps, then --resume to 7 (crossing an epoch end) == 7 steps at once, bit for bit."""
    straight = tmp_path / "straight"
    train(_opts(tiny_dir, straight, steps=7, loss="masked"))
    split = tmp_path / "split"
    train(_opts(tiny_dir, split, steps=3, loss="masked"))
    train(_opts(tiny_dir, split, steps=7, loss="masked", resume=True))
    a, b = _weights(straight), _weights(split)
    assert all(torch.equal(a[k], b[k]) for k in a)
    rows_a = [(r["step"], r["sample"], r["loss"]) for r in read_csv(straight / "log.csv")]
    rows_b = [(r["step"], r["sample"], r["loss"]) for r in read_csv(split / "log.csv")]
    assert rows_a == rows_b


def test_an_existing_run_is_not_overwritten_without_resume(tiny_dir, tmp_path):
    train(_opts(tiny_dir, tmp_path / "run", steps=1))
    with pytest.raises(TrainingError, match="--resume"):
        train(_opts(tiny_dir, tmp_path / "run", steps=1))


def test_decoder_only_training_leaves_hubert_unchanged(tiny_dir, tmp_path):
    train(_opts(tiny_dir, tmp_path / "run", steps=2, train="decoder"))
    before, after = load_checkpoint(tiny_dir / "student.pth.tar").state, _weights(tmp_path / "run")
    changed = {k for k in after if not torch.equal(after[k], before[k])}
    assert changed and not any(k.startswith("audio_encoder.") for k in changed)
    assert any(k.startswith("lstm.") for k in changed) and any(k.startswith("encoder.") for k in changed)


def test_full_training_fine_tunes_hubert_but_not_its_cnn(tiny_dir, tmp_path):
    train(_opts(tiny_dir, tmp_path / "run", steps=2))
    before, after = load_checkpoint(tiny_dir / "student.pth.tar").state, _weights(tmp_path / "run")
    changed = {k for k in after if not torch.equal(after[k], before[k])}
    assert any(k.startswith("audio_encoder.encoder.layers.") for k in changed)
    assert not any(k.startswith("audio_encoder.feature_extractor.") for k in changed)


def test_bad_data_stops_the_run_before_any_checkpoint(tiny_dir, tmp_path):
    import shutil

    import numpy as np

    data = tmp_path / "data"
    shutil.copytree(tiny_dir / "data", data)
    np.save(data / "clip_1.npy", np.zeros((5, 7, 3), np.float32))
    with pytest.raises(DataError, match="clip_1.npy"):
        train(_opts(tiny_dir, tmp_path / "run", data=str(data)))
    assert not (tmp_path / "run" / CHECKPOINT).exists()


def test_validation_loss_falls_as_the_student_learns_the_teacher(tiny_dir, tmp_path):
    train(_opts(tiny_dir, tmp_path / "run", steps=9, lr=1e-3, loss="mse"))
    vals = [float(r["loss"]) for r in read_csv(tmp_path / "run" / "log.csv") if r["sample"] == "val"]
    assert len(vals) == 3 and vals[-1] < vals[0]


def test_sigterm_saves_a_checkpoint_that_resumes_to_the_same_run(tiny_dir, tmp_path):
    """Stopped by a signal mid-run, resumed: the same weights as the run that was never stopped."""
    run = tmp_path / "run"
    opts = dict(data=str(tiny_dir / "data"), out=str(run), init=str(tiny_dir / "student.pth.tar"),
                audio_dropout=False, progress=False, steps=30, save_every=0)
    proc = subprocess.Popen([sys.executable, "-m", "scantalk_addon", "train", "--data", opts["data"], "--out", str(run),
                             "--init", opts["init"], "--no-audio-dropout", "--no-progress", "--steps", "30",
                             "--save-every", "0"], cwd=REPO, stderr=subprocess.PIPE,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})
    log = run / "log.csv"
    deadline = time.monotonic() + 900  # a hang guard only: on a loaded machine two steps can take minutes
    while time.monotonic() < deadline and proc.poll() is None and (not log.exists() or len(read_csv(log)) < 2):
        time.sleep(0.2)
    assert proc.poll() is None and len(read_csv(log)) >= 2, "training did not log two steps"
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130
    assert err.decode().strip().splitlines()[-1].startswith("error: interrupted;")
    stopped = read_checkpoint(run / CHECKPOINT)["scantalk_train"]
    assert 2 <= stopped["step"] < 30 and not stopped["done"]
    end = stopped["step"] + 3
    # one thread as in the stopped process: the same float summation order (Adam's eps-sized steps on
    # rounding-noise gradients, e.g. HuBERT's key bias, would otherwise differ), while a lost or repeated
    # Adam step would move weights by ~lr = 1e-4
    train(Options(**{**opts, "steps": end, "resume": True, "threads": 1}))
    straight = tmp_path / "straight"
    train(Options(**{**opts, "out": str(straight), "steps": end, "threads": 1}))
    a, b = _weights(run), _weights(straight)
    assert max(float((a[k] - b[k]).abs().max()) for k in a) <= 1e-6


def test_no_shuffle_is_sorted_file_order_and_shuffle_covers_every_clip_each_epoch(tiny_dir, tmp_path):
    train(_opts(tiny_dir, tmp_path / "sorted", steps=6, shuffle=False))
    names = [r["sample"] for r in read_csv(tmp_path / "sorted" / "log.csv") if r["sample"] != "val"]
    assert names == ["studio/clip_0", "studio/clip_1", "studio/clip_2"] * 2
    train(_opts(tiny_dir, tmp_path / "shuffled", steps=9, seed=3))
    names = [r["sample"] for r in read_csv(tmp_path / "shuffled" / "log.csv") if r["sample"] != "val"]
    epochs = [names[i:i + 3] for i in range(0, 9, 3)]
    assert all(sorted(e) == ["studio/clip_0", "studio/clip_1", "studio/clip_2"] for e in epochs)
    assert len({tuple(e) for e in epochs}) > 1  # a new permutation each epoch


def test_audio_dropout_on_trains_masked_spec_embed_and_is_seeded(tiny_dir, tmp_path):
    """HuBERT's train mode (dropouts, LayerDrop, SpecAugment) as the official: SpecAugment fires on a
    30-frame clip (2 spans of 10), so masked_spec_embed learns; the same seed gives the same run."""
    for name in ("a", "b"):
        train(_opts(tiny_dir, tmp_path / name, steps=2, audio_dropout=True))
    before = load_checkpoint(tiny_dir / "student.pth.tar").state["audio_encoder.masked_spec_embed"]
    a, b = _weights(tmp_path / "a"), _weights(tmp_path / "b")
    assert not torch.equal(a["audio_encoder.masked_spec_embed"], before)
    assert all(torch.equal(a[k], b[k]) for k in a)
    plain = tmp_path / "plain"
    train(_opts(tiny_dir, plain, steps=2, audio_dropout=False))
    assert torch.equal(_weights(plain)["audio_encoder.masked_spec_embed"], before)

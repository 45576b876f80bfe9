"""`python -m scantalk_addon train|evaluate`: the commands end to end, their outputs and their errors."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
import trimesh

from scantalk_addon.cli import main
from scantalk_addon.train.log import read_csv
from train_tiny import cut_wav, teacher_motion, tiny_mesh, tiny_model


def test_train_command_writes_checkpoint_log_and_events(tiny_dir, tmp_path, capsys):
    run = tmp_path / "run"
    rc = main(["train", "--data", str(tiny_dir / "data"), "--out", str(run), "--init", str(tiny_dir / "student.pth.tar"),
               "--steps", "2", "--loss", "masked", "--no-audio-dropout", "--no-progress", "--as-released"])
    assert rc == 0
    assert (run / "checkpoint.pth.tar").is_file() and list((run / "tensorboard").iterdir())
    rows = read_csv(run / "log.csv")
    assert [r["sample"] for r in rows][-1] == "val"
    assert main(["inspect-checkpoint", str(run / "checkpoint.pth.tar")]) == 0


def test_train_command_bad_data_is_one_error_line(tiny_dir, tmp_path, capsys):
    rc = main(["train", "--data", str(tmp_path / "nowhere"), "--out", str(tmp_path / "run"),
               "--init", str(tiny_dir / "student.pth.tar")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("error: data folder not found")


@pytest.fixture(scope="module")
def voca(tmp_path_factory, oracle_dir):
    """DIR/vocaset with two test subjects whose 60 fps ground truth a teacher made (frames doubled)."""
    root = tmp_path_factory.mktemp("voca")
    teacher = tiny_model(1)
    save_to = root / "teacher.pth.tar"
    from train_tiny import save_checkpoint

    save_checkpoint(teacher, save_to)
    v, f = tiny_mesh()
    base = root / "vocaset"
    for d in ("wav", "vertices_npy", "flame_model"):
        (base / d).mkdir(parents=True)
    trimesh.Trimesh(v, f, process=False).export(base / "flame_model" / "FLAME_sample.ply")
    subjects = ["FaceTalk_170809_00138_TA", "FaceTalk_170731_00024_TA"]
    with open(base / "templates.pkl", "wb") as fh:
        pickle.dump({s: v for s in subjects}, fh)
    import scipy.io

    scipy.io.savemat(base / "FLAME_lips_idx.mat", {"lips_idx": np.arange(1, 30)[:, None]})
    np.save(base / "upper_mask.npy", np.arange(90, 150))
    for i, s in enumerate(subjects):
        wav = cut_wav(oracle_dir / "speech_b_16k.wav", base / "wav" / f"{s}_sentence01.wav", 0.6 * i, 0.8)
        m30 = teacher_motion(teacher, wav, v, f)
        m60 = np.repeat(m30, 2, axis=0) + 1e-4  # 60 fps, flat as VOCA stores it; not the teacher's exactly
        np.save(base / "vertices_npy" / f"{s}_sentence01.npy", m60.reshape(m60.shape[0], -1))
    return root


def test_evaluate_checkpoint_on_the_test_split(voca, tmp_path, capsys):
    out = tmp_path / "metrics.json"
    rc = main(["evaluate", "--checkpoint", str(voca / "teacher.pth.tar"), "--data", str(voca), "--out", str(out)])
    assert rc == 0
    m = json.loads(out.read_text())
    assert {"LVE", "MVE", "FDD", "ABS_FDD", "frames", "sequences"} <= set(m)
    assert len(m["sequences"]) == 2 and m["frames"] == 2 * 24
    assert m["MVE"] == pytest.approx(np.sqrt(3) * 1e-4, rel=1e-2)  # the teacher's own motion, offset by 1e-4
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert printed["MVE"] == m["MVE"]
    released = tmp_path / "released.json"
    assert main(["evaluate", "--checkpoint", str(voca / "teacher.pth.tar"), "--data", str(voca), "--out",
                 str(released), "--as-released"]) == 0
    r = json.loads(released.read_text())
    assert r["frames"] == m["frames"] and r["MVE"] > 2 * m["MVE"]  # 30 fps against the 60 fps clip's first half


def test_evaluate_files_needs_all_five_paths(tmp_path, capsys):
    rc = main(["evaluate", "--pred", str(tmp_path), "--out", str(tmp_path / "m.json")])
    assert rc == 2 and "--template" in capsys.readouterr().err

"""train/data.py: the official processed layout, the studio layout, and validation before training."""

from __future__ import annotations

import json
import pickle
import shutil

import numpy as np
import pytest
import trimesh

from scantalk_addon.errors import DataError
from scantalk_addon.formats.frames import write_pc2
from scantalk_addon.train.data import ground_truth, open_data, read_templates_pkl, validate
from train_tiny import cut_wav, tiny_mesh


@pytest.fixture()
def official(tmp_path, oracle_dir):
    """DIR/vocaset (60 fps flat npy, templates.pkl) and DIR/Biwi_6 on the tiny mesh."""
    v, f = tiny_mesh()
    speech = oracle_dir / "speech_a_16k.wav"
    voca = tmp_path / "vocaset"
    for d in ("wav", "vertices_npy", "flame_model"):
        (voca / d).mkdir(parents=True)
    trimesh.Trimesh(v, f, process=False).export(voca / "flame_model" / "FLAME_sample.ply")
    subjects = ["FaceTalk_170728_03272_TA", "FaceTalk_170811_03275_TA", "FaceTalk_170809_00138_TA"]
    with open(voca / "templates.pkl", "wb") as fh:
        pickle.dump({s: v + 0.001 * i for i, s in enumerate(subjects)}, fh)
    np.save(voca / "upper_mask.npy", np.arange(60, 100))
    import scipy.io

    scipy.io.savemat(voca / "FLAME_lips_idx.mat", {"lips_idx": np.arange(1, 21)[:, None]})
    for i, s in enumerate(subjects):
        cut_wav(speech, voca / "wav" / f"{s}_sentence01.wav", 0.2 * i, 0.5)
        np.save(voca / "vertices_npy" / f"{s}_sentence01.npy", np.tile(v.reshape(1, -1), (30, 1)).astype(np.float32))
    cut_wav(speech, voca / "wav" / f"{subjects[0]}_sentence02.wav", 0, 0.5)  # no ground truth: dropped
    biwi = tmp_path / "Biwi_6"
    for d in ("wav", "vertices", "templates"):
        (biwi / d).mkdir(parents=True)
    for name in ("F1", "F7"):
        trimesh.Trimesh(v, f, process=False).export(biwi / "templates" / f"{name}.obj")
    np.save(biwi / "mouth_indices.npy", np.arange(5))
    np.save(biwi / "upper_indices.npy", np.arange(70, 90))
    for stem in ("F1_01", "F1_e01", "F7_03"):
        cut_wav(speech, biwi / "wav" / f"{stem}.wav", 0, 0.4)
        np.save(biwi / "vertices" / f"{stem}.npy", np.tile(v, (10, 1, 1)).astype(np.float32))
    return tmp_path


def test_official_layout_subjects_splits_and_rates(official):
    data = open_data(official)
    by = {s.key: s for s in data.samples}
    assert "Biwi_6/F1_e01" not in by  # emotional BIWI sentences are skipped
    assert by["Biwi_6/F1_01"].split == "train" and by["Biwi_6/F7_03"].split == "val"
    assert by["vocaset/FaceTalk_170728_03272_TA_sentence01"].split == "train"
    assert by["vocaset/FaceTalk_170811_03275_TA_sentence01"].split == "val"
    assert by["vocaset/FaceTalk_170809_00138_TA_sentence01"].split == "test"
    assert any(p.endswith("FaceTalk_170728_03272_TA_sentence02.wav") for p in data.dropped)
    voca = by["vocaset/FaceTalk_170728_03272_TA_sentence01"]
    assert (voca.fps, voca.style) == (30, "vocaset") and by["Biwi_6/F1_01"].fps == 25
    gt = ground_truth(voca)
    assert gt.shape == (15, 162, 3)  # 30 stored frames at 60 fps, flat (T, 3V), taken [::2]
    subj = data.subjects[voca.subject]
    assert list(subj.lips) == list(range(20))  # the .mat is 1-based
    validate(data, data.samples, need_lips=True)


def test_no_official_subject_means_every_subject_trains(tmp_path, oracle_dir):
    v, f = tiny_mesh()
    biwi = tmp_path / "Biwi_6"
    for d in ("wav", "vertices", "templates"):
        (biwi / d).mkdir(parents=True)
    trimesh.Trimesh(v, f, process=False).export(biwi / "templates" / "F1.obj")
    trimesh.Trimesh(v, f, process=False).export(biwi / "templates" / "Z9.obj")
    cut_wav(oracle_dir / "speech_a_16k.wav", biwi / "wav" / "Z9_01.wav", 0, 0.4)
    np.save(biwi / "vertices" / "Z9_01.npy", np.tile(v, (10, 1, 1)))
    data = open_data(tmp_path)
    assert [s.split for s in data.samples] == ["train"]
    assert open_data(tmp_path, val_subjects=["Z9"]).samples[0].split == "val"


def test_validation_names_every_bad_file_before_training(official):
    voca = official / "vocaset"
    np.save(voca / "vertices_npy" / "FaceTalk_170809_00138_TA_sentence01.npy", np.zeros((30, 100 * 3), np.float32))
    nan = np.tile(tiny_mesh()[0], (10, 1, 1)).astype(np.float32)
    nan[4, 3] = np.nan
    np.save(official / "Biwi_6" / "vertices" / "F1_01.npy", nan)
    np.save(official / "Biwi_6" / "vertices" / "F7_03.npy", np.zeros((0, 162, 3), np.float32))
    data = open_data(official)
    with pytest.raises(DataError) as err:
        validate(data, data.samples)
    msg = str(err.value)
    assert "\n" not in msg  # the CLI's one `error:` line
    assert "3 problem(s)" in msg
    for name in ("FaceTalk_170809_00138_TA_sentence01.npy", "F1_01.npy", "F7_03.npy"):
        assert name in msg
    assert "100 vertices" in msg and "NaN" in msg and "shorter than one frame" in msg


def test_a_missing_wav_is_reported_with_its_name(tmp_path, oracle_dir):
    """(The official layout walks the WAVs, so there a sentence is only ever missing its ground truth.)"""
    root = _studio(tmp_path, oracle_dir)
    m = json.loads((root / "manifest.json").read_text())
    m["clips"].append({"motion": "a.npy", "audio": "gone.wav"})
    (root / "manifest.json").write_text(json.dumps(m))
    data = open_data(root)
    with pytest.raises(DataError, match="gone.wav"):
        validate(data, data.samples)


def test_templates_pickle_that_would_run_code_is_refused(tmp_path):
    marker = tmp_path / "ran"

    class Evil:
        def __reduce__(self):
            return (shutil.copy, (__file__, str(marker)))

    with open(tmp_path / "templates.pkl", "wb") as fh:
        pickle.dump({"s": Evil()}, fh)
    with pytest.raises(DataError, match="not allowed"):
        read_templates_pkl(tmp_path / "templates.pkl")
    assert not marker.exists()


def _studio(root, oracle_dir):
    v, f = tiny_mesh()
    trimesh.Trimesh(v, f, process=False).export(root / "neutral.ply")
    cut_wav(oracle_dir / "speech_a_16k.wav", root / "a.wav", 0, 0.5)
    cut_wav(oracle_dir / "speech_a_16k.wav", root / "b.wav", 0.5, 0.5)
    cut_wav(oracle_dir / "speech_a_16k.wav", root / "c.wav", 1.0, 0.5)
    frames = np.tile(v, (30, 1, 1)).astype(np.float32)
    np.save(root / "a.npy", frames)
    write_pc2(root / "b.pc2", frames)
    (root / "c_frames").mkdir()
    for i in range(4):
        trimesh.Trimesh(frames[i], f, process=False).export(root / "c_frames" / f"{i:04d}.ply")
    (root / "manifest.json").write_text(json.dumps({
        "template": "neutral.ply", "fps": 60,
        "clips": [{"motion": "a.npy", "audio": "a.wav"}, {"motion": "b.pc2", "audio": "b.wav", "split": "val"},
                  {"motion": "c_frames", "audio": "c.wav"}]}))
    return root


def test_studio_layout_reads_npy_pc2_and_ply_folders(tmp_path, oracle_dir):
    data = open_data(_studio(tmp_path, oracle_dir))
    assert data.layout == "studio"
    assert [s.split for s in data.samples] == ["train", "val", "train"]
    shapes = [ground_truth(s).shape for s in data.samples]
    assert shapes == [(15, 162, 3), (15, 162, 3), (2, 162, 3)]  # 60 fps taken [::2]
    validate(data, data.samples)
    with pytest.raises(DataError, match="lip"):
        validate(data, data.samples, need_lips=True)

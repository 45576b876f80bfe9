"""`python -m scantalk_addon solve` and `animate --rig`: the rig solve from the command line."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from rig_motion import known_weights, load_ict, motion_of

from scantalk_addon import cli
from scantalk_addon.mesh.meshio import load_mesh
from scantalk_addon.solve.names import match_rig

FACE = 9409


@pytest.fixture(scope="module")
def files(tmp_path_factory, testdata_dir):
    """The ICT face shell as an .npz rig, known weights and their motion as .npy."""
    tmp = tmp_path_factory.mktemp("cli")
    neutral, deltas, names, tris = load_ict(testdata_dir)
    keep = (tris < FACE).all(axis=1)
    np.savez(tmp / "face.npz", neutral=neutral[:FACE], deltas=deltas[:, :FACE], names=np.array(names),
             triangles=tris[keep])
    weights = known_weights(30, names, match_rig(names).exclusive, seed=4, lengths=(15, 30))
    np.save(tmp / "motion.npy", motion_of(neutral[:FACE], deltas[:, :FACE], weights))
    return tmp, weights, names


def test_solve_writes_json_with_the_weights_back(files, capsys) -> None:
    tmp, weights, names = files
    status = cli.main(["solve", "--rig", str(tmp / "face.npz"), "--motion", str(tmp / "motion.npy"),
                       "--output", str(tmp / "w.json"), "--fps", "25"])
    assert status == 0, capsys.readouterr().err
    doc = json.loads((tmp / "w.json").read_text())
    assert doc["fps"] == 25 and doc["names"] == names
    assert np.abs(np.array(doc["weights"]) - weights).max() < 0.1
    err = capsys.readouterr().err
    assert "solve: 53 keys (53 with ARKit names" in err and "wrote 30 frames" in err


def test_solve_smoothing_off_fits_every_frame_exactly(files, capsys) -> None:
    tmp, weights, _ = files
    status = cli.main(["solve", "--rig", str(tmp / "face.npz"), "--motion", str(tmp / "motion.npy"),
                       "--output", str(tmp / "exact.json"), "--solve-smoothing", "0", "--solve-symmetry", "0"])
    assert status == 0, capsys.readouterr().err
    exact = json.loads((tmp / "exact.json").read_text())
    assert np.abs(np.array(exact["weights"]) - weights).max() < 0.01
    assert exact["residual_units"]["max"] < 0.01  # cm: the 0.1 mm


def test_solve_writes_live_link_csv_and_narrows_keys_and_maps_names(files, capsys) -> None:
    tmp, _, names = files
    (tmp / "map.json").write_text(json.dumps({"mouthClose": None}))
    status = cli.main(["solve", "--rig", str(tmp / "face.npz"), "--motion", str(tmp / "motion.npy"),
                       "--output", str(tmp / "w.csv"), "--keys", "jawOpen,mouthClose", "--map", str(tmp / "map.json")])
    assert status == 0, capsys.readouterr().err
    rows = list(csv.reader(open(tmp / "w.csv", newline="")))
    assert len(rows[0]) == 63 and len(rows) == 31
    assert "mouthClose" in capsys.readouterr().err  # no ARKit column: named in a warning


@pytest.mark.parametrize("change, message", [
    ({"--output": "o.txt"}, "a solve writes .json, .csv"),
    ({"--rig": "missing.glb"}, "rig file missing.glb not found"),
    ({"--motion": "short.npy"}, "the motion moves 10 vertices but the rig has 9409"),
    ({"--keys": "nope"}, "does not have: nope"),
])
def test_solve_refuses_bad_input_with_one_error_line(files, capsys, monkeypatch, change, message) -> None:
    tmp, _, _ = files
    monkeypatch.chdir(tmp)
    np.save(tmp / "short.npy", np.zeros((2, 10, 3), np.float32))
    args = {"--rig": "face.npz", "--motion": "motion.npy", "--output": "o.json"} | change
    status = cli.main(["solve", *(x for kv in args.items() for x in kv)])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and err[-1].startswith("error: ") and message in err[-1]
    assert not (tmp / "o.json").exists() and not (tmp / "o.txt").exists()


def test_animate_rig_runs_the_network_on_the_rigs_neutral_and_solves(oracle_dir, tmp_path, capsys, monkeypatch) -> None:
    """A small rig: the oracle's decimated FLAME with six keys (local pushes), the random checkpoint."""
    monkeypatch.setenv("SCANTALK_CACHE_DIR", str(tmp_path / "cache"))
    mesh = load_mesh(oracle_dir / "flame_decimated.ply")
    v = mesh.vertices.astype(np.float32)
    rng = np.random.default_rng(0)
    centres = v[rng.choice(len(v), 6, replace=False)]
    falloff = np.exp(-((v[None] - centres[:, None]) ** 2).sum(axis=2) / 0.02 ** 2)
    deltas = falloff[:, :, None] * rng.normal(scale=0.005, size=(6, 1, 3))
    names = ["jawOpen", "mouthSmile_L", "mouthSmile_R", "eyeBlink_L", "eyeBlink_R", "Custom"]
    np.savez(tmp_path / "flame_rig.npz", neutral=v, deltas=deltas.astype(np.float32), names=np.array(names),
             triangles=mesh.triangles)
    status = cli.main(["animate", "--rig", str(tmp_path / "flame_rig.npz"), "--audio",
                       str(oracle_dir / "speech_a_16k.wav"), "--checkpoint", str(oracle_dir / "scantalk_random.pth.tar"),
                       "--output", str(tmp_path / "w.json")])
    err = capsys.readouterr().err
    assert status == 0, err
    doc = json.loads((tmp_path / "w.json").read_text())
    expected_frames = len(np.load(oracle_dir / "decimated_speech_a_expected.npy")) * 30 // 25  # vocaset: 30 fps
    assert doc["fps"] == 30 and abs(len(doc["weights"]) - expected_frames) <= 1
    w = np.array(doc["weights"])
    assert w.shape[1] == 6 and w.min() >= 0 and w.max() <= 1
    assert doc["residual_mm"]["max"] > 0 and doc["arkit"][-1] is None


def test_animate_needs_a_mesh_or_a_rig_not_both(oracle_dir, tmp_path, capsys) -> None:
    status = cli.main(["animate", "--audio", str(oracle_dir / "speech_a_16k.wav"), "--output", str(tmp_path / "o.json")])
    assert status == 2 and "give the face as --mesh MESH, or a character's rig as --rig RIG" in capsys.readouterr().err

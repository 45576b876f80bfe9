"""`align` and `animate --align auto|T.json` through the CLI (cli.main in this process: the engine conftest's
run_cli), against the official reference output."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import scipy.io.wavfile
import trimesh
from scipy.spatial.transform import Rotation

from scantalk_addon.mesh.meshio import load_mesh


def _rot(axis: int, deg: float) -> np.ndarray:
    """Right-handed rotation by `deg` degrees about one axis (0, 1, 2)."""
    return Rotation.from_euler("xyz"[axis], deg, degrees=True).as_matrix()


#: FLAME in millimetres, Z up, turned 130 degrees, its centre ~1.7 m from the origin (the issue's case)
R_MOVE = _rot(0, 90) @ _rot(1, 130)
T_MOVE = np.array([1.2, -0.8, 0.9])


def write_ply(path: Path, v: np.ndarray, f: np.ndarray) -> Path:
    trimesh.Trimesh(v, f, process=False).export(path)
    return path


@pytest.fixture(scope="module")
def moved_flame(oracle_dir, tmp_path_factory) -> Path:
    mesh = load_mesh(oracle_dir / "FLAME_sample.ply")
    moved = (mesh.vertices @ R_MOVE.T + T_MOVE) * 1000.0
    return write_ply(tmp_path_factory.mktemp("moved") / "flame_mm_zup.ply", moved, mesh.triangles)


def test_align_writes_the_transform_as_json(moved_flame, tmp_path, run_cli):
    out = tmp_path / "T.json"
    proc = run_cli(["align", "--mesh", str(moved_flame), "--output", str(out)], tmp_path / "cache")
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    assert set(data) == {"matrix", "scale", "confidence", "warnings"}
    assert data["scale"] == pytest.approx(0.001, rel=1e-12)
    m = np.asarray(data["matrix"])
    truth = np.eye(4)
    truth[:3, :3] = R_MOVE.T * 0.001
    truth[:3, 3] = -R_MOVE.T @ T_MOVE
    flame = load_mesh(moved_flame).vertices
    placed, true = flame @ m[:3, :3].T + m[:3, 3], flame @ truth[:3, :3].T + truth[:3, 3]
    assert np.linalg.norm(placed - true, axis=1).mean() < 0.003
    assert "confidence" in proc.stderr and str(out) in proc.stderr


def test_align_refuses_a_non_head_with_one_error_line_and_writes_nothing(tmp_path, run_cli):
    sphere = trimesh.creation.icosphere(4, radius=100.0)
    mesh = write_ply(tmp_path / "ball.ply", np.asarray(sphere.vertices), np.asarray(sphere.faces))
    out = tmp_path / "T.json"
    proc = run_cli(["align", "--mesh", str(mesh), "--output", str(out)], tmp_path / "cache")
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: cannot place the mesh as a head")
    assert "--align blender" in lines[0] and not out.exists()


def test_align_into_a_missing_folder_is_an_output_error(moved_flame, tmp_path, run_cli):
    proc = run_cli(["align", "--mesh", str(moved_flame), "--output", str(tmp_path / "no" / "T.json")], tmp_path)
    assert proc.returncode == 2 and "does not exist" in proc.stderr


def test_animate_auto_on_moved_flame_reproduces_the_reference(moved_flame, oracle_dir, tmp_path, run_cli):
    """issue 6: FLAME in mm, Z up, turned, far away, with --align auto gives the oracle's output mapped back
    to within 2 mm at every vertex of every frame.

    The fit lands FLAME 1.5 mm (mean over the face) from its true place, so the network sees a slightly
    different input: the frames agree to 0.11 mm on average, 1.47 mm at worst (where the lips move most)."""
    out = tmp_path / "auto.npy"
    proc = run_cli(["animate", "--mesh", str(moved_flame), "--audio", str(oracle_dir / "speech_b_16k.wav"),
                    "--checkpoint", str(oracle_dir / "scantalk_random.pth.tar"), "--align", "auto",
                    "--output", str(out)], tmp_path / "cache")
    assert proc.returncode == 0, proc.stderr
    assert "alignment: scale 0.001" in proc.stderr and "--align auto" not in proc.stderr
    frames = np.load(out).astype(np.float64)
    back = (frames / 1000.0 - T_MOVE) @ R_MOVE  # mesh millimetres -> training space
    expected = np.load(oracle_dir / "flame_speech_b_expected.npy").astype(np.float64)
    dist = np.linalg.norm(back - expected, axis=2)
    assert dist.mean() <= 0.002, f"mean {dist.mean() * 1000:.2f} mm"
    assert dist.max() <= 0.002, f"max {dist.max() * 1000:.2f} mm"


def test_animate_with_a_json_alignment_uses_exactly_that_transform(oracle_dir, tmp_path, run_cli):
    """A hand-written T.json with the true transform gives the oracle output exactly (mapped back)."""
    mesh = load_mesh(oracle_dir / "flame_decimated.ply")
    moved = write_ply(tmp_path / "moved.ply", (mesh.vertices @ R_MOVE.T + T_MOVE) * 1000.0, mesh.triangles)
    truth = np.eye(4)
    truth[:3, :3] = R_MOVE.T * 0.001
    truth[:3, 3] = -R_MOVE.T @ T_MOVE
    (tmp_path / "T.json").write_text(json.dumps({"matrix": truth.tolist()}))
    out = tmp_path / "json.npy"
    proc = run_cli(["animate", "--mesh", str(moved), "--audio", str(oracle_dir / "speech_a_16k.wav"),
                    "--checkpoint", str(oracle_dir / "scantalk_random.pth.tar"), "--style", "BIWI",
                    "--align", str(tmp_path / "T.json"), "--output", str(out)], tmp_path / "cache")
    assert proc.returncode == 0, proc.stderr
    back = (np.load(out).astype(np.float64) / 1000.0 - T_MOVE) @ R_MOVE
    expected = np.load(oracle_dir / "decimated_speech_a_expected.npy").astype(np.float64)
    assert np.abs(back - expected).max() < 1e-5  # float32 rounding of mm coordinates, not a fitting error


def _short_wav(path: Path) -> Path:
    rate = 16000
    t = np.arange(int(0.3 * rate)) / rate
    scipy.io.wavfile.write(path, rate, (0.3 * np.sin(2 * np.pi * 220 * t) * 32767).astype(np.int16))
    return path


def test_closed_mouth_is_warned_about_by_animate(oracle_dir, tmp_path, run_cli):
    from test_headfit import _fill_mouth

    mesh = load_mesh(oracle_dir / "FLAME_sample.ply")
    closed = write_ply(tmp_path / "closed.ply", *_fill_mouth(mesh.vertices, mesh.triangles))
    proc = run_cli(["animate", "--mesh", str(closed), "--audio", str(_short_wav(tmp_path / "a.wav")),
                    "--checkpoint", str(oracle_dir / "scantalk_random.pth.tar"), "--output",
                    str(tmp_path / "o.npy")], tmp_path / "cache")
    assert proc.returncode == 0, proc.stderr
    warning = [line for line in proc.stderr.splitlines() if "mouth looks closed" in line]
    assert len(warning) == 1 and warning[0].startswith("warning: ") and "lip-line vertices" in warning[0]
    open_proc = run_cli(["animate", "--mesh", str(oracle_dir / "FLAME_sample.ply"), "--audio",
                         str(tmp_path / "a.wav"), "--checkpoint", str(oracle_dir / "scantalk_random.pth.tar"),
                         "--output", str(tmp_path / "p.npy")], tmp_path / "cache")
    assert open_proc.returncode == 0 and "mouth looks closed" not in open_proc.stderr


def test_default_none_warns_to_use_align_auto(moved_flame, oracle_dir, tmp_path, run_cli):
    wav = _short_wav(tmp_path / "short.wav")
    proc = run_cli(["animate", "--mesh", str(moved_flame), "--audio", str(wav),
                    "--checkpoint", str(oracle_dir / "scantalk_random.pth.tar"), "--output",
                    str(tmp_path / "o.npy")], tmp_path / "cache")
    assert proc.returncode == 0, proc.stderr
    assert "--align auto" in proc.stderr

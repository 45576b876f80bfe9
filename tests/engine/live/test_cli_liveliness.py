"""The CLI's liveliness flags: checked before any compute, refused where nothing could carry them, and the
jaw follow end to end on the ICT head (its lower teeth and tongue follow the fitted jaw, rigidly).

The jaw follow runs the CLI in a subprocess (the process's exit status and stderr); the rest call cli.main in this
process (conftest's animate_cli), which is the same contract without Python's start and torch's import each time."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ict_runs import ICT_PROXY

REPO = Path(__file__).resolve().parents[3]


def _cli(args: list[str], tmp_path: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, SCANTALK_CACHE_DIR=str(tmp_path / "cache"))
    env.pop("SCANTALK_CHECKPOINT", None)
    return subprocess.run([sys.executable, "-m", "scantalk_addon", "animate", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=600, env=env)


@pytest.fixture(scope="module")
def short_audio(oracle_dir, tmp_path_factory, cut_wav) -> str:
    return cut_wav(oracle_dir / "speech_a_16k.wav", 0.4, out=tmp_path_factory.mktemp("a") / "short.wav")


@pytest.mark.parametrize("flags, fragment", [
    (["--blinks"], "--blinks drive a rig's own keys"),
    (["--gaze", "--head-motion"], "--gaze, --head-motion drive a rig's own keys"),
    (["--blinks", "--blink-interval", "0.2"], "blink interval of 0.2 s"),
    (["--jaw-follow", "missing.npy"], "--jaw-follow file not found"),
    (["--seed", "-3"], "--seed must be 0 or more"),
])
def test_liveliness_flags_that_cannot_work_are_one_error_line_and_write_nothing(flags, fragment, tmp_path, oracle_dir,
                                                                               short_audio, animate_cli):
    out = tmp_path / "out.npy"
    proc = animate_cli(["--mesh", str(oracle_dir / "flame_decimated.ply"), "--audio", short_audio, "--checkpoint",
                        str(oracle_dir / "scantalk_random.pth.tar"), "--output", str(out), *flags])
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and fragment in lines[0] and "Traceback" not in proc.stderr
    assert not out.exists()


def test_jaw_follow_moves_the_ict_heads_lower_teeth_and_tongue_with_the_chin(ict_head, tmp_path, oracle_dir,
                                                                            short_audio):
    v, f, d, parts = ict_head["neutral"], ict_head["triangles"], ict_head["deltas"], ict_head["parts"]
    mesh = tmp_path / "ict.obj"
    with open(mesh, "w") as fh:
        fh.write("".join(f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in v))
        fh.write("".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f))
    inner = np.zeros(len(v), dtype=bool)
    for p in ("teeth", "gums_and_tongue"):
        inner[slice(*parts[p])] = True
    followed = np.flatnonzero(inner & (np.linalg.norm(d[ict_head["names"].index("jawOpen")], axis=1) > 1e-3))
    np.save(tmp_path / "lower.npy", followed)
    out = tmp_path / "out.npy"
    proc = _cli(["--mesh", str(mesh), "--audio", short_audio, "--checkpoint", str(oracle_dir / "scantalk_random.pth.tar"),
                 "--align", "auto", "--jaw-follow", str(tmp_path / "lower.npy"), "--output", str(out)], tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "shells: left out" in proc.stderr and f"jaw follow: {len(followed)} vertices" in proc.stderr
    frames = np.load(out)
    moved = frames[:, followed] - v[followed].astype(np.float32)
    assert np.abs(moved).max() > 0  # they follow the (random-weight) network's chin
    # rigidly: pairwise distances inside the followed set are kept at every frame
    pick = followed[:: max(1, len(followed) // 50)]
    rest_d = np.linalg.norm(v[pick][:, None] - v[pick][None], axis=2)
    for frame in frames:
        np.testing.assert_allclose(np.linalg.norm(frame[pick][:, None] - frame[pick][None], axis=2), rest_d, atol=1e-3)
    upper = np.flatnonzero(inner & ~np.isin(np.arange(len(v)), followed))
    assert (frames[:, upper] == frames[:1, upper]).all()  # the upper teeth stay with the head: still
    np.testing.assert_allclose(frames[0, upper], v[upper], atol=1e-5)


def test_animate_rig_lays_blinks_and_gaze_over_the_solve_and_fills_the_live_link_head_columns(testdata_dir, oracle_dir,
                                                                                             tmp_path, cut_wav,
                                                                                             animate_cli):
    """`animate --rig ICT.npz --blinks --gaze --head-motion`: the CSV's blink columns close the eyes, its
    head columns move within the caps; the JSON's weights carry the same blinks on the rig's own keys, and its
    head_and_eyes the same head columns."""
    import csv
    import json

    audio = cut_wav(oracle_dir / "speech_b_16k.wav", 2.5, out=tmp_path / "speech.wav")
    rig = str(testdata_dir / "ict_facekit" / "ict_face_arkit.npz")
    common = ["--rig", rig, "--audio", audio, "--checkpoint", str(oracle_dir / "scantalk_random.pth.tar"),
              "--align", "auto", "--blinks", "--blink-interval", "1.2", "--gaze", "--head-motion", "--seed", "2", *ICT_PROXY]
    proc = animate_cli([*common, "--output", str(tmp_path / "out.csv")])
    assert proc.returncode == 0, proc.stderr
    assert "shells: left out" in proc.stderr and "liveliness:" in proc.stderr
    with open(tmp_path / "out.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    blink = np.array([float(r["EyeBlinkLeft"]) for r in rows])
    yaw = np.array([float(r["HeadYaw"]) for r in rows])
    pitch = np.array([float(r["HeadPitch"]) for r in rows])
    right = np.array([float(r["EyeBlinkRight"]) for r in rows])
    assert blink.max() > 0.99 and right[np.argmax(blink)] > 0.99  # both eyes close together
    assert 0 < np.abs(yaw).max() <= np.radians(4.0) + 1e-6 and np.abs(pitch).max() <= np.radians(3.0) + 1e-6
    assert abs(yaw.mean()) <= np.radians(0.2)
    assert any(float(r["EyeLookInLeft"]) > 0 or float(r["EyeLookOutLeft"]) > 0 for r in rows)
    proc = animate_cli([*common, "--output", str(tmp_path / "out.json")])
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((tmp_path / "out.json").read_text())
    w = np.array(doc["weights"])
    np.testing.assert_allclose(w[:, doc["names"].index("eyeBlink_L")], blink, atol=1e-5)
    # the JSON carries the head and eye columns the CSV has (radians, per frame)
    np.testing.assert_allclose(doc["head_and_eyes"]["HeadYaw"], yaw, atol=1e-6)
    np.testing.assert_allclose(doc["head_and_eyes"]["HeadPitch"], pitch, atol=1e-6)


def test_animate_rig_refuses_jaw_follow_and_blinks_on_a_rig_without_blink_keys(testdata_dir, oracle_dir, tmp_path,
                                                                             short_audio, animate_cli):
    data = np.load(testdata_dir / "ict_facekit" / "ict_face_arkit.npz")
    keep = [i for i, n in enumerate(data["names"]) if not str(n).startswith("eyeBlink")]
    np.savez(tmp_path / "noblink.npz", neutral=data["neutral"], names=data["names"][keep], deltas=data["deltas"][keep],
             poly_counts=data["poly_counts"], poly_indices=data["poly_indices"])
    base = ["--audio", short_audio, "--checkpoint", str(oracle_dir / "scantalk_random.pth.tar"),
            "--output", str(tmp_path / "o.json")]
    for extra, fragment in ((["--rig", str(tmp_path / "noblink.npz"), "--blinks"], "no eyeBlink keys"),
                            (["--rig", str(tmp_path / "noblink.npz"), "--jaw-follow", "x.npy"], "--jaw-follow is for")):
        proc = animate_cli([*base, *extra])
        lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
        assert proc.returncode == 2 and len(lines) == 1 and fragment in lines[0], proc.stderr
        assert not (tmp_path / "o.json").exists()

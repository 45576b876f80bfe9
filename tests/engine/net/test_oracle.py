"""The engine reproduces the official ScanTalk output (../shared/oracle) through the CLI, with its defaults.

Tolerance from oracle/README.md: max |Δ| ≤ 1e-5 m and RMS ≤ 1e-6 m, with operators computed by
the engine itself from the mesh file. Every run here uses `animate`'s default options, the inner-shell pass
included (issue 24: on a FLAME scan with a strip it had cut the network's input and moved it 8.6 mm). Besides
../shared/oracle's cases, scan-like FLAME heads (scanlike.py: holes, noise, a lash-like strip, specks, a loose
piece) are built here and compared with the official code's displacements in tests/engine/data/.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

import scanlike

MAX_TOL = 1e-5
RMS_TOL = 1e-6

REPO_ROOT = Path(__file__).resolve().parents[3]
DATA = REPO_ROOT / "tests" / "engine" / "data"


def _cases() -> list[dict]:
    meta = Path(os.environ.get("SCANTALK_SHARED_DIR", REPO_ROOT.parent / "shared")) / "oracle" / "meta.json"
    if not meta.is_file():  # collected before fixtures run: fail loudly in the test instead
        return [{"name": "missing-oracle"}]
    return json.loads(meta.read_text())["cases"]


def run_process(args: list[str], cache_dir: Path) -> subprocess.CompletedProcess:
    """The CLI as its own process: the official cases run so, end to end; the other tests call cli.main in this
    process (the engine conftest's run_cli fixture), which skips Python's start and torch's import."""
    env = dict(os.environ, SCANTALK_CACHE_DIR=str(cache_dir))
    env.pop("SCANTALK_CHECKPOINT", None)
    return subprocess.run([sys.executable, "-m", "scantalk_addon", *args], cwd=REPO_ROOT, env=env,
                          capture_output=True, text=True, timeout=600)


def timings_of(proc: subprocess.CompletedProcess) -> dict[str, float]:
    return json.loads(proc.stderr.strip().splitlines()[-1])


def assert_close(actual: np.ndarray, expected: np.ndarray) -> None:
    assert actual.shape == expected.shape
    diff = actual.astype(np.float64) - expected.astype(np.float64)
    max_err = float(np.abs(diff).max())
    rms = float(np.sqrt(np.mean(diff**2)))
    assert max_err <= MAX_TOL and rms <= RMS_TOL, f"max |Δ| {max_err:.3g} m, RMS {rms:.3g} m"


@pytest.mark.parametrize("case", _cases(), ids=lambda c: c["name"])
def test_cli_output_matches_the_official_reference(case: dict, oracle_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "out.npy"
    proc = run_process(["animate", "--mesh", str(oracle_dir / case["mesh"]), "--audio",
                        str(oracle_dir / case["audio"]), "--checkpoint", str(oracle_dir / "scantalk_random.pth.tar"),
                        "--style", case["style"], "--align", "none", "--output", str(out), "--timings"],
                       tmp_path / "cache")
    assert proc.returncode == 0, proc.stderr
    frames = np.load(out)
    assert frames.dtype == np.float32
    assert frames.shape == (case["frames"], case["vertices"], 3)
    assert_close(frames, np.load(oracle_dir / f"{case['name']}_expected.npy"))
    assert set(timings_of(proc)) == {"load", "audio", "operators", "network", "write"}


def test_second_run_on_the_same_mesh_hits_the_operator_cache(oracle_dir: Path, tmp_path: Path, short_wav,
                                                              run_cli) -> None:
    # half a second of speech: the operators are the mesh's alone (the official output is checked above)
    args = ["animate", "--mesh", str(oracle_dir / "flame_decimated.ply"), "--audio", short_wav,
            "--checkpoint", str(oracle_dir / "scantalk_random.pth.tar"), "--style", "BIWI", "--timings"]
    first = run_cli([*args, "--output", str(tmp_path / "a.npy")], tmp_path / "cache")
    assert first.returncode == 0, first.stderr
    cached = sorted((tmp_path / "cache").rglob("*.npz"))
    assert len(cached) == 1, cached
    written = cached[0].stat().st_mtime_ns
    second = run_cli([*args, "--output", str(tmp_path / "b.npy")], tmp_path / "cache")
    assert second.returncode == 0, second.stderr
    # a hit reads the file and writes nothing (no wall-clock bound: this machine is shared)
    assert sorted((tmp_path / "cache").rglob("*.npz")) == cached
    assert cached[0].stat().st_mtime_ns == written
    np.testing.assert_array_equal(np.load(tmp_path / "a.npy"), np.load(tmp_path / "b.npy"))


def test_no_cache_flag_leaves_the_cache_empty(oracle_dir: Path, tmp_path: Path, short_wav, run_cli) -> None:
    proc = run_cli(["animate", "--mesh", str(oracle_dir / "flame_decimated.ply"), "--audio",
                    short_wav, "--checkpoint", str(oracle_dir / "scantalk_random.pth.tar"),
                    "--no-cache", "--output", str(tmp_path / "a.npy")], tmp_path / "cache")
    assert proc.returncode == 0, proc.stderr
    assert not any((tmp_path / "cache").rglob("*.npz"))


def test_shuffled_vertex_order_permutes_the_output_the_same_way(oracle_dir: Path, tmp_path: Path, run_cli) -> None:
    mesh = trimesh.load(oracle_dir / "flame_decimated.ply", process=False)
    perm = np.random.default_rng(7).permutation(len(mesh.vertices))
    inverse = np.argsort(perm)
    shuffled = trimesh.Trimesh(np.asarray(mesh.vertices)[perm], inverse[np.asarray(mesh.faces)], process=False)
    shuffled.export(tmp_path / "shuffled.ply")
    proc = run_cli(["animate", "--mesh", str(tmp_path / "shuffled.ply"), "--audio", str(oracle_dir / "speech_a_16k.wav"),
                    "--checkpoint", str(oracle_dir / "scantalk_random.pth.tar"), "--style", "biwi",
                    "--output", str(tmp_path / "out.npy")], tmp_path / "cache")
    assert proc.returncode == 0, proc.stderr
    expected = np.load(oracle_dir / "decimated_speech_a_expected.npy")[:, perm]
    assert_close(np.load(tmp_path / "out.npy"), expected)


def test_pc2_output_holds_the_same_frames_as_npy(oracle_dir: Path, tmp_path: Path, run_cli) -> None:
    from scantalk_addon.formats.frames import read_pc2

    common = ["animate", "--mesh", str(oracle_dir / "flame_decimated.ply"), "--audio", str(oracle_dir / "speech_a_16k.wav"),
              "--checkpoint", str(oracle_dir / "scantalk_random.pth.tar"), "--style", "BIWI"]
    assert run_cli([*common, "--output", str(tmp_path / "a.pc2")], tmp_path / "cache").returncode == 0
    frames, start, rate = read_pc2(tmp_path / "a.pc2")
    assert (start, rate) == (0.0, 1.0)
    assert_close(frames, np.load(oracle_dir / "decimated_speech_a_expected.npy"))


@pytest.mark.parametrize("name", sorted(scanlike.CASES))
def test_default_animate_on_a_scan_like_flame_gives_the_official_output(name: str, oracle_dir: Path, cut_wav,
                                                                        tmp_path: Path, run_cli) -> None:
    """Holes, noise, a lash-like strip, specks and a loose piece around FLAME's skin and eyeballs: the network's
    own kind of mesh, so the defaults (inner-shell pass on) feed it whole, as the official code does."""
    mesh_name, subdivided, audio, seconds, style, seed = scanlike.CASES[name]
    flame = trimesh.load(oracle_dir / mesh_name, process=False)
    v, f = scanlike.scan_like(np.asarray(flame.vertices), np.asarray(flame.faces), subdivided, seed)
    trimesh.Trimesh(v, f, process=False).export(tmp_path / "scan.ply")
    wav = cut_wav(oracle_dir / audio, seconds, out=tmp_path / "clip.wav")
    out = tmp_path / "out.npy"
    proc = run_cli(["animate", "--mesh", str(tmp_path / "scan.ply"), "--audio", wav, "--checkpoint",
                    str(oracle_dir / "scantalk_random.pth.tar"), "--style", style, "--output", str(out)],
                   tmp_path / "cache")
    assert proc.returncode == 0, proc.stderr
    disp = np.load(DATA / f"{name}_official_displacements.npz")["displacements"]
    rest = v.astype(np.float32)  # the official code feeds float32 vertices
    assert_close(np.load(out), rest[None] + disp)
    # the shells were looked into (a strip and specks beside the eyeballs) and nothing was cut for the network
    assert "shells:" not in proc.stderr

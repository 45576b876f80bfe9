"""The CLI end to end: every bad input is one `error:` line and exit 2, with no traceback and no
output file; the awkward-but-valid inputs (degenerate faces, unreferenced vertices, silent / 8-bit /
24-bit / float64 / 6-channel WAVs) work and give finite frames.

A real subprocess (run_process) where the process itself is the point: missing files, the checkpoint
that would run code, no checkpoint anywhere, argparse's errors, install-weights, the --timings last
line, batch. The other cases call cli.main in this process (the engine conftest's run_cli: the same
exit status and stderr, without Python's start and torch's import for each of them).

Uses the small oracle checkpoint, a 642-vertex icosphere head-sized at 0.1 m and ~1 s of audio to
keep each run to a few seconds. SCANTALK_CACHE_DIR points at a tmp dir (never the user cache).
"""

from __future__ import annotations

import os
import subprocess
import sys
import wave
from pathlib import Path

import numpy as np
import pytest
import scipy.io.wavfile
import torch
import trimesh

REPO = Path(__file__).resolve().parents[2]
RATE = 16000


# ---------------------------------------------------------------- helpers


def write_ply(path: Path, vertices: np.ndarray, faces: np.ndarray | None) -> Path:
    """Binary PLY written by hand, so NaN/inf and point clouds are stored exactly as given."""
    v = np.asarray(vertices, dtype="<f4")
    head = ["ply", "format binary_little_endian 1.0", f"element vertex {len(v)}",
            "property float x", "property float y", "property float z"]
    body = v.tobytes()
    if faces is not None:
        f = np.asarray(faces, dtype="<i4")
        head += [f"element face {len(f)}", "property list uchar int vertex_indices"]
        body += b"".join(b"\x03" + row.tobytes() for row in f)
    path.write_bytes(("\n".join(head + ["end_header"]) + "\n").encode() + body)
    return path


def write_pcm(path: Path, data: np.ndarray, width: int, rate: int = RATE) -> Path:
    """Integer PCM WAV of any sample width (8-bit is unsigned), data in [-1, 1], (N,) or (N, C)."""
    data = np.atleast_2d(np.asarray(data, dtype=np.float64).T).T
    full = 2 ** (8 * width - 1) - 1
    ints = np.round(np.clip(data, -1, 1) * full).astype(np.int64)
    with wave.open(str(path), "wb") as w:
        w.setnchannels(data.shape[1])
        w.setsampwidth(width)
        w.setframerate(rate)
        if width == 1:
            w.writeframes((ints + 128).astype(np.uint8).tobytes())
        else:
            raw = ints.astype("<i4").reshape(-1, 1).view(np.uint8).reshape(-1, 4)[:, :width]
            w.writeframes(raw.tobytes())
    return path


@pytest.fixture(scope="session")
def speech(oracle_dir) -> np.ndarray:
    rate, data = scipy.io.wavfile.read(oracle_dir / "speech_a_16k.wav")
    assert rate == RATE
    return data[: RATE].astype(np.float64) / 32768.0  # 1 s


@pytest.fixture(scope="session")
def inputs(tmp_path_factory, speech, oracle_dir) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("inputs")
    ico = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    v, f = np.asarray(ico.vertices), np.asarray(ico.faces)
    p: dict[str, Path] = {"oracle_ckpt": oracle_dir / "scantalk_random.pth.tar"}
    p["mesh"] = write_ply(d / "ico.ply", v, f)
    p["audio"] = write_pcm(d / "speech.wav", speech, 2)

    # must fail
    p["pointcloud"] = write_ply(d / "points.ply", v, None)
    nan_v = v.copy()
    nan_v[[3, 10, 11], 0] = np.nan
    p["nan"] = write_ply(d / "nan.ply", nan_v, f)
    inf_v = v.copy()
    inf_v[5, 2] = np.inf
    inf_v[6, 1] = -np.inf
    p["inf"] = write_ply(d / "inf.ply", inf_v, f)
    (d / "garbage.ply").write_bytes(b"\x00\xffnot a mesh" * 100)
    p["garbage_mesh"] = d / "garbage.ply"
    p["short_audio"] = write_pcm(d / "short.wav", speech[: RATE // 100], 2)  # 10 ms
    good = (d / "speech.wav").read_bytes()
    (d / "corrupt.wav").write_bytes(b"RIFF" + b"\xff\xff\xff\x7f" + b"WAVEjunk" + np.random.default_rng(5).bytes(64) + good[44:4000])
    p["corrupt_audio"] = d / "corrupt.wav"
    (d / "not_audio.wav").write_bytes(b"this is not audio at all\n" * 40)
    p["garbage_audio"] = d / "not_audio.wav"
    gen = torch.Generator().manual_seed(0)
    torch.save({"epoch": 3, "model_state_dict": {"conv1.weight": torch.randn(8, 3, 3, 3, generator=gen),
                                                  "fc.bias": torch.randn(10, generator=gen)}},
               d / "other_model.pth.tar")
    p["other_ckpt"] = d / "other_model.pth.tar"
    torch.save({"epoch": 3, "autoencoder_state_dict": {"encoder.first_lin.weight": torch.randn(4, 3, generator=gen)}},
               d / "other_autoencoder.pth.tar")
    p["other_ae_ckpt"] = d / "other_autoencoder.pth.tar"
    blob = p["oracle_ckpt"].read_bytes()
    (d / "truncated.pth.tar").write_bytes(blob[: len(blob) // 2])
    p["truncated_ckpt"] = d / "truncated.pth.tar"
    (d / "garbage.pth.tar").write_bytes(b"this is not a checkpoint\n" * 10)
    p["garbage_ckpt"] = d / "garbage.pth.tar"
    p["marker"] = d / "PWNED"
    torch.save({"epoch": 1, "autoencoder_state_dict": _Evil(str(p["marker"]))}, d / "evil.pth.tar")
    assert not p["marker"].exists()
    p["evil_ckpt"] = d / "evil.pth.tar"

    # must work
    extra = np.array([[0.3, 0.3, 0.3], [0.31, 0.3, 0.3], [-0.5, 0.2, 0.1]])  # referenced by no face
    n = len(v)
    degenerate = np.array([[0, 0, 1], [f[0, 0], f[0, 1], f[0, 1]], [f[1, 0], f[1, 1], n + 3]])
    mid = 0.5 * (v[f[1, 0]] + v[f[1, 1]])  # vertex n+3 on the edge: the third face has zero area
    p["degenerate"] = write_ply(d / "degenerate.ply", np.vstack([v, extra, mid]),
                                np.vstack([f, degenerate]))
    p["silent"] = write_pcm(d / "silent.wav", np.zeros(RATE), 2)
    p["pcm8"] = write_pcm(d / "pcm8.wav", speech, 1)
    p["pcm24"] = write_pcm(d / "pcm24.wav", speech, 3)
    scipy.io.wavfile.write(d / "float64.wav", RATE, (0.5 * speech).astype(np.float64))
    p["float64"] = d / "float64.wav"
    six = np.stack([speech * g for g in (1.0, 0.8, 0.5, 0.2, 0.1, 0.0)], axis=1)
    p["six_channels"] = write_pcm(d / "six.wav", six, 2)
    p["stereo_44k"] = write_pcm(d / "stereo44k.wav",
                                np.stack([np.interp(np.arange(44100) / 44100, np.arange(RATE) / RATE, speech)] * 2, 1),
                                2, rate=44100)
    return p


class _Evil:
    """Pickles as `open(marker, 'w')`: loading it without weights_only would create the marker."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.fixture(scope="session")
def cache_dir(tmp_path_factory) -> Path:
    """An empty user cache shared by the runs (the operator cache speeds up repeated meshes)."""
    return tmp_path_factory.mktemp("cache")


def run_process(args: list[str], cache: Path, **env_extra: str) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k != "SCANTALK_CHECKPOINT"}
    env["SCANTALK_CACHE_DIR"] = str(cache)
    env.update(env_extra)
    return subprocess.run([sys.executable, "-m", "scantalk_addon", *args], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=600)


def animate_args(inputs, out: Path, mesh: str | Path = "mesh", audio: str | Path = "audio",
                 ckpt: str | Path | None = "oracle_ckpt", *extra: str) -> list[str]:
    def resolve(x):
        return str(inputs[x]) if isinstance(x, str) and x in inputs else str(x)

    args = ["animate", "--mesh", resolve(mesh), "--audio", resolve(audio), "--output", str(out)]
    if ckpt is not None:
        args += ["--checkpoint", resolve(ckpt)]
    return args + list(extra)


def assert_user_error(proc: subprocess.CompletedProcess[str], out_dir: Path, *needles: str) -> str:
    """exit 2, exactly one `error:` line and it is the last line, no traceback, nothing written."""
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    errors = [line for line in lines if line.startswith("error:")]
    assert len(errors) == 1 and lines[-1] == errors[0], proc.stderr
    low = errors[0].lower()
    assert any(n.lower() in low for n in needles), f"none of {needles} in: {errors[0]}"
    assert sorted(os.listdir(out_dir)) == [], "a failed run must leave no output or temp file"
    return errors[0]


# ---------------------------------------------------------------- must fail


@pytest.mark.parametrize("case, key, needles", [
    ("missing mesh", "mesh", ("mesh file not found",)),
    ("missing audio", "audio", ("audio", "not found")),
    ("missing checkpoint", "ckpt", ("checkpoint not found",)),
])
def test_missing_file_is_a_one_line_error(inputs, cache_dir, tmp_path, case, key, needles):
    kw = {"mesh": "mesh", "audio": "audio", "ckpt": "oracle_ckpt"}
    kw[key] = tmp_path / "does_not_exist.bin"
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    proc = run_process(animate_args(inputs, out_dir / "a.npy", kw["mesh"], kw["audio"], kw["ckpt"]), cache_dir)
    msg = assert_user_error(proc, out_dir, *needles)
    assert "does_not_exist.bin" in msg


@pytest.mark.parametrize("mesh_key, needles", [
    ("garbage_mesh", ("cannot read mesh",)),
    ("pointcloud", ("surface mesh with faces",)),
    ("nan", ("3 of 642",)),
    ("inf", ("2 of 642",)),
])
def test_bad_mesh_is_a_one_line_error(inputs, cache_dir, tmp_path, mesh_key, needles, run_cli):
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    msg = assert_user_error(run_cli(animate_args(inputs, out_dir / "a.npy", mesh_key), cache_dir), out_dir, *needles)
    if mesh_key == "nan":
        assert "NaN" in msg
    if mesh_key == "inf":
        assert "infinite" in msg


@pytest.mark.parametrize("audio_key, needles", [
    ("short_audio", ("too short",)),
    ("corrupt_audio", ("wav", "audio")),
    ("garbage_audio", ("wav", "audio")),
])
def test_bad_audio_is_a_one_line_error(inputs, cache_dir, tmp_path, audio_key, needles, run_cli):
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    msg = assert_user_error(run_cli(animate_args(inputs, out_dir / "a.npy", audio=audio_key), cache_dir),
                            out_dir, *needles)
    assert inputs[audio_key].name in msg or audio_key == "short_audio"


@pytest.mark.parametrize("ckpt_key, needles", [
    ("other_ckpt", ("not a scantalk", "autoencoder_state_dict", "scantalk checkpoint")),
    ("other_ae_ckpt", ("missing", "does not match", "not a scantalk")),
    ("truncated_ckpt", ("truncated", "corrupt")),
    ("garbage_ckpt", ("truncated", "corrupt", "not a readable")),
])
def test_wrong_checkpoint_is_a_one_line_error(inputs, cache_dir, tmp_path, ckpt_key, needles, run_cli):
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    assert_user_error(run_cli(animate_args(inputs, out_dir / "a.npy", ckpt=ckpt_key), cache_dir), out_dir, *needles)


def test_checkpoint_that_would_run_code_is_refused_without_running_it(inputs, cache_dir, tmp_path):
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    proc = run_process(animate_args(inputs, out_dir / "a.npy", ckpt="evil_ckpt"), cache_dir)
    assert_user_error(proc, out_dir, "refused", "would import or run code", "unsafe")
    assert not inputs["marker"].exists(), "the checkpoint's pickle ran code"


def test_no_checkpoint_anywhere_says_how_to_install_weights(inputs, tmp_path):
    empty_cache = tmp_path / "cache"
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    proc = run_process(animate_args(inputs, out_dir / "a.npy", ckpt=None), empty_cache)
    msg = assert_user_error(proc, out_dir, "install-weights")
    assert "github.com/miccunifi/ScanTalk" in msg and str(empty_cache / "weights") in msg


def test_unsupported_output_suffix_fails_before_computing(inputs, cache_dir, tmp_path, run_cli):
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    proc = run_cli(animate_args(inputs, out_dir / "a.fbx"), cache_dir)
    assert_user_error(proc, out_dir, ".npy")


def test_bad_arguments_exit_2_with_one_error_line(inputs, cache_dir):
    proc = run_process(["animate", "--mesh", str(inputs["mesh"]), "--audio", str(inputs["audio"]), "--style", "opera"],
                       cache_dir)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines()[-1].startswith("error:") and "opera" in proc.stderr


def test_install_weights_refuses_a_bad_file(inputs, tmp_path):
    proc = run_process(["install-weights", str(inputs["other_ckpt"])], tmp_path / "cache")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines()[-1].startswith("error:")
    assert not (tmp_path / "cache" / "weights" / "other_model.pth.tar").exists()


# ---------------------------------------------------------------- must work


def _run_ok(run_cli, inputs, cache, out: Path, *args) -> tuple[np.ndarray, subprocess.CompletedProcess[str]]:
    proc = run_cli(animate_args(inputs, out, *args), cache)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    frames = np.load(out)
    assert frames.dtype == np.float32 and frames.ndim == 3 and frames.shape[2] == 3
    assert frames.shape[0] >= 1 and np.isfinite(frames).all()
    return frames, proc


def test_degenerate_faces_and_unreferenced_vertices_work(inputs, cache_dir, tmp_path, run_cli):
    from scantalk_addon.mesh.meshio import load_mesh

    mesh = load_mesh(inputs["degenerate"])
    frames, _ = _run_ok(run_cli, inputs, cache_dir, tmp_path / "a.npy", "degenerate")
    assert frames.shape[1] == len(mesh.vertices) == 646
    unref = ~mesh.referenced
    assert unref.sum() == 3
    # unreferenced vertices keep exactly zero displacement
    np.testing.assert_array_equal(frames[:, unref], np.broadcast_to(mesh.vertices[unref].astype(np.float32),
                                                                    frames[:, unref].shape))
    assert np.abs(frames[:, mesh.referenced] - mesh.vertices[mesh.referenced]).max() > 0  # the rest moves


@pytest.mark.parametrize("audio_key", ["silent", "pcm8", "pcm24", "float64", "six_channels", "stereo_44k"])
def test_unusual_but_valid_wavs_work(inputs, cache_dir, tmp_path, audio_key, run_cli):
    frames, _ = _run_ok(run_cli, inputs, cache_dir, tmp_path / "a.npy", "mesh", audio_key)
    # 1 s = 16,000 samples -> 49 HuBERT frames at 50 Hz -> int(49 / 50 * 30) = 29 frames at 30 fps
    assert frames.shape == (29, 642, 3)


def test_timings_json_is_the_last_stderr_line_and_pc2_output(inputs, cache_dir, tmp_path):
    import json

    from scantalk_addon.formats.frames import read_pc2

    out = tmp_path / "a.pc2"
    proc = run_process(animate_args(inputs, out, "mesh", "audio", "oracle_ckpt", "--timings", "--style", "biwi",
                                    "--no-cache"), cache_dir)
    assert proc.returncode == 0, proc.stderr
    timings = json.loads(proc.stderr.strip().splitlines()[-1])
    assert set(timings) == {"load", "audio", "operators", "network", "write"}
    assert all(isinstance(t, (int, float)) and t >= 0 for t in timings.values())
    frames, start, rate = read_pc2(out)
    assert frames.shape == (24, 642, 3) and (start, rate) == (0.0, 1.0)  # BIWI: int(49 / 50 * 25) = 24
    assert "25 fps" in proc.stderr


def test_blender_alignment_maps_back_to_the_callers_space(inputs, cache_dir, tmp_path, run_cli):
    from scantalk_addon.align.alignment import from_network
    from scantalk_addon.mesh.meshio import load_mesh

    net, _ = _run_ok(run_cli, inputs, cache_dir, tmp_path / "net.npy")
    mesh = load_mesh(inputs["mesh"])
    blender_mesh = write_ply(tmp_path / "blender.ply", from_network(mesh.vertices, "blender"), mesh.triangles)
    bl, _ = _run_ok(run_cli, inputs, cache_dir, tmp_path / "bl.npy", blender_mesh, "audio", "oracle_ckpt", "--align",
                    "blender")
    np.testing.assert_allclose(bl, from_network(net, "blender"), atol=1e-6)


def test_install_weights_then_animate_finds_them_without_checkpoint(inputs, tmp_path):
    cache = tmp_path / "cache"
    proc = run_process(["install-weights", str(inputs["oracle_ckpt"])], cache)
    assert proc.returncode == 0, proc.stderr
    assert (cache / "weights" / "scantalk_random.pth.tar").read_bytes() == inputs["oracle_ckpt"].read_bytes()
    out = tmp_path / "frames"  # no suffix: one PLY per frame
    proc = run_process(animate_args(inputs, out, "mesh", "audio", None), cache)
    assert proc.returncode == 0, proc.stderr
    assert str(cache / "weights" / "scantalk_random.pth.tar") in proc.stderr
    names = sorted(os.listdir(out))
    assert names[0] == "frame_0000.ply" and len(names) == 29
    first = trimesh.load(str(out / names[0]), process=False)
    assert len(first.vertices) == 642 and len(first.faces) == 1280


# ---------------------------------------------------------------- the newer surfaces (issue 24 part 4)


def _broken_glb(path: Path) -> Path:
    """A rig .glb whose morph target's accessor reaches past its bufferView (numpy's frombuffer crashed on it)."""
    sys.path.insert(0, str(REPO / "tests" / "engine" / "solve"))
    from gltf_rig import join_glb, rig_glb, split_glb

    doc, binary = split_glb(rig_glb())
    doc["accessors"][2]["byteOffset"] = 48
    path.write_bytes(join_glb(doc, binary))
    return path


def test_solve_with_a_broken_glb_rig_is_one_error_line_naming_the_accessor(tmp_path, cache_dir, run_cli):
    rig = _broken_glb(tmp_path / "rig.glb")
    np.save(tmp_path / "motion.npy", np.zeros((3, 5, 3), dtype=np.float32))
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    proc = run_cli(["solve", "--rig", str(rig), "--motion", str(tmp_path / "motion.npy"),
                    "--output", str(out_dir / "w.json")], cache_dir)
    assert "accessor 2" in assert_user_error(proc, out_dir, "bufferView 2")


def test_animate_rig_with_a_broken_glb_is_one_error_line(inputs, tmp_path, cache_dir, run_cli):
    rig = _broken_glb(tmp_path / "rig.glb")
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    proc = run_cli(["animate", "--rig", str(rig), "--audio", str(inputs["audio"]), "--output",
                    str(out_dir / "w.json"), "--checkpoint", str(inputs["oracle_ckpt"])], cache_dir)
    assert_user_error(proc, out_dir, "accessor 2")


def test_solve_with_a_nan_motion_names_the_file_and_frame(tmp_path, cache_dir, run_cli):
    sys.path.insert(0, str(REPO / "tests" / "engine" / "solve"))
    from gltf_rig import rig_glb

    (tmp_path / "rig.glb").write_bytes(rig_glb())
    motion = np.zeros((6, 5, 3), dtype=np.float32)
    motion[4, 1, 2] = np.inf
    np.save(tmp_path / "motion.npy", motion)
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    proc = run_cli(["solve", "--rig", str(tmp_path / "rig.glb"), "--motion", str(tmp_path / "motion.npy"),
                    "--output", str(out_dir / "w.json")], cache_dir)
    assert "motion.npy" in assert_user_error(proc, out_dir, "frame 4")


def test_batch_out_under_a_file_is_one_error_line(inputs, tmp_path, cache_dir):
    (tmp_path / "m.csv").write_text(f"mesh,audio\n{inputs['mesh']},{inputs['audio']}\n")
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    (out_dir / "afile").write_text("x")
    proc = run_process(["batch", str(tmp_path / "m.csv"), "--out", str(out_dir / "afile" / "run"),
                        "--checkpoint", str(inputs["oracle_ckpt"])], cache_dir)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert lines[-1].startswith("error: --out") and "not a folder" in lines[-1]
    assert sorted(os.listdir(out_dir)) == ["afile"]

"""The CLI's `--output anim.glb`: valid for the Khronos validator, readable by others, the engine's motion.

The .glb is written once (module fixture) by the real CLI on the oracle's decimated-FLAME case,
whose engine output is the oracle's expected array (test_oracle holds it to 1e-5 m).
"""

import json
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest

from scantalk_addon import cli
from scantalk_addon.mesh.meshio import load_mesh

REPO = Path(__file__).resolve().parents[3]
VALIDATOR = REPO / "tools" / "node" / "validate_gltf.js"


@pytest.fixture(scope="module")
def glb(oracle_dir, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("glb")
    out = tmp / "anim.glb"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("SCANTALK_CACHE_DIR", str(tmp / "cache"))
        status = cli.main(["animate", "--mesh", str(oracle_dir / "flame_decimated.ply"),
                           "--audio", str(oracle_dir / "speech_a_16k.wav"),
                           "--checkpoint", str(oracle_dir / "scantalk_random.pth.tar"), "--style", "biwi",
                           "--output", str(out), "--max-keys", "128"])
    assert status == 0
    return out


def read_glb(path: Path) -> tuple[dict, bytes]:
    """The JSON and BIN chunks, read from the spec's container layout (not with scantalk_addon.formats.gltf)."""
    data = path.read_bytes()
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    assert (magic, version, length) == (b"glTF", 2, len(data))
    json_len, json_type = struct.unpack_from("<I4s", data, 12)
    assert json_type == b"JSON"
    doc = json.loads(data[20:20 + json_len])
    bin_len, bin_type = struct.unpack_from("<I4s", data, 20 + json_len)
    assert bin_type == b"BIN\0"
    return doc, data[28 + json_len:28 + json_len + bin_len]


def accessor(doc: dict, blob: bytes, index: int) -> np.ndarray:
    acc = doc["accessors"][index]
    view = doc["bufferViews"][acc["bufferView"]]
    dtype = {5126: "<f4", 5125: "<u4", 5123: "<u2"}[acc["componentType"]]
    width = {"SCALAR": 1, "VEC3": 3}[acc["type"]]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    arr = np.frombuffer(blob, dtype=dtype, count=acc["count"] * width, offset=start)
    return arr.reshape(acc["count"], width) if width > 1 else arr


def test_the_khronos_validator_finds_no_errors(glb):
    node = shutil.which("node")
    assert node and (REPO / "tools" / "node" / "node_modules" / "gltf-validator").is_dir(), \
        "the glTF validator is not installed: run tools/setup.sh (needs node and npm)"
    proc = subprocess.run([node, str(VALIDATOR), str(glb)], capture_output=True, text=True, timeout=120)
    report = json.loads(proc.stdout)
    assert report["issues"]["numErrors"] == 0, report["issues"]["messages"]
    assert proc.returncode == 0
    info = report["info"]
    assert info["hasMorphTargets"] and info["animationCount"] == 1 and info["totalVertexCount"] == 2533


def test_trimesh_reads_exactly_the_inputs_vertices_in_their_order(oracle_dir, glb):
    import trimesh

    scene = trimesh.load(glb, process=False, maintain_order=True)
    (mesh,) = scene.geometry.values()
    source = load_mesh(oracle_dir / "flame_decimated.ply")
    assert np.array_equal(mesh.vertices, source.vertices.astype(np.float32))
    assert np.array_equal(mesh.faces, source.triangles)


def test_positions_at_sampled_frames_are_the_engines_within_half_a_millimetre(oracle_dir, glb):
    doc, blob = read_glb(glb)
    (prim,) = doc["meshes"][0]["primitives"]
    base = accessor(doc, blob, prim["attributes"]["POSITION"]).astype(np.float64)
    targets = np.stack([accessor(doc, blob, t["POSITION"]) for t in prim["targets"]]).astype(np.float64)
    (anim,) = doc["animations"]
    (sampler,) = anim["samplers"]
    assert sampler["interpolation"] == "LINEAR" and anim["channels"][0]["target"] == {"node": 0, "path": "weights"}
    times = accessor(doc, blob, sampler["input"])
    weights = accessor(doc, blob, sampler["output"]).reshape(len(times), len(targets)).astype(np.float64)
    expected = np.load(oracle_dir / "decimated_speech_a_expected.npy")
    assert len(times) == len(expected) and np.allclose(times, np.arange(len(expected)) / 25.0, atol=1e-6)
    names = doc["meshes"][0]["extras"]["targetNames"]
    assert names == [f"ScanTalk_B{k:02d}" for k in range(len(targets) - 1)] + ["ScanTalk_Offset"], names
    # every weight in [0, 1] (importers' default slider range, engines' blend-shape range); the offset's is 1
    assert weights.min() >= 0.0 and weights.max() <= 1.0 and np.all(weights[:, -1] == 1.0)
    assert doc["meshes"][0]["weights"] == [0.0] * len(targets)  # no animation playing: the rest mesh
    frames = [0, 1, 40, 77, len(expected) - 1]
    for i in frames:
        pos = base + np.tensordot(weights[i], targets, axes=1)
        assert np.linalg.norm(pos - expected[i], axis=1).max() <= 5e-4, f"frame {i}"
    # between two keys a player interpolates the weights linearly: still the motion between the frames
    mid = base + np.tensordot(0.5 * (weights[40] + weights[41]), targets, axes=1)
    assert np.linalg.norm(mid - 0.5 * (expected[40] + expected[41]), axis=1).max() <= 5e-4


@pytest.mark.parametrize(("flag", "words"), [
    (["--offset", "1.5"], "invalid int value"), (["--smoothing", "-1"], "smoothing"),
    (["--blend-frames", "-3"], "blend_frames"), (["--max-error-mm", "0"], "above 0"),
    (["--max-keys", "0"], "1 to 256"), (["--output", "x.gltf"], "unsupported output format"),
])
def test_bad_motion_and_compact_flags_fail_before_any_compute(oracle_dir, flag, words, tmp_path, capsys):
    args = ["animate", "--mesh", str(oracle_dir / "flame_decimated.ply"), "--audio", str(oracle_dir / "speech_a_16k.wav"),
            "--checkpoint", str(oracle_dir / "scantalk_random.pth.tar"), "--output", str(tmp_path / "a.glb"), *flag]
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(tmp_path)
        try:
            status = cli.main(args)
        except SystemExit as exc:  # argparse's own type errors
            status = exc.code
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1 and err[0].startswith("error:") and words in err[0], err
    assert not (tmp_path / "a.glb").exists()

"""`python -m scantalk_addon rig` and `animate --mesh MESH --rig auto`: the made rig from the command line.

Every test runs the real make_rig (the oracle's decimated FLAME head, 2,533 vertices). A rig for a mesh takes
tens of seconds on this machine, so the module keeps each one it made: a later call of make_rig with the very
same vertices, faces, alignment and no region gets the rig the real call made for them (`_reuse`); any other
call (another mesh, a region) runs for real.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from scantalk_addon import cli
from scantalk_addon.autorig import build
from scantalk_addon.mesh.meshio import load_mesh
from scantalk_addon.solve.names import ARKIT_NAMES, match_rig
from scantalk_addon.solve.rigfile import load_rig

REPO = Path(__file__).resolve().parents[3]
VALIDATOR = REPO / "tools" / "node" / "validate_gltf.js"


@pytest.fixture(scope="module", autouse=True)
def _reuse():
    """make_rig, but a second call on identical inputs (no region) returns the first call's real result."""
    real, made = build.make_rig, {}

    def make_rig(vertices, triangles, *, align="auto", region=None, **kw):
        if region is not None or not isinstance(align, str):
            return real(vertices, triangles, align=align, region=region, **kw)
        key = (hashlib.sha1(np.ascontiguousarray(vertices).tobytes()).hexdigest(),
               hashlib.sha1(np.ascontiguousarray(triangles).tobytes()).hexdigest(), align)
        if key not in made:
            made[key] = real(vertices, triangles, align=align, region=region, **kw)
        return made[key]

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(build, "make_rig", make_rig)
        yield made


def _cli(*argv: str) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        status = cli.main(list(argv))
    return status, err.getvalue()


@pytest.fixture(scope="module")
def head(oracle_dir):
    return oracle_dir / "flame_decimated.ply", load_mesh(oracle_dir / "flame_decimated.ply")


@pytest.fixture(scope="module")
def npz_rig(tmp_path_factory, head):
    path, _ = head
    out = tmp_path_factory.mktemp("rig") / "flame.npz"
    status, err = _cli("rig", "--mesh", str(path), "--output", str(out))
    assert status == 0, err
    return out, err


@pytest.fixture(scope="module")
def glb_rig(npz_rig, head):
    path, _ = head
    out = npz_rig[0].with_suffix(".glb")
    status, err = _cli("rig", "--mesh", str(path), "--output", str(out))
    assert status == 0, err
    return out


def _known_motion(neutral, deltas, names, frames: int = 24, seed: int = 3) -> np.ndarray:
    """Weights of 2-4 keys per frame (never two exclusive ones), in [0.2, 0.9]."""
    rng = np.random.default_rng(seed)
    exclusive = {frozenset(p) for p in match_rig(list(names)).exclusive}
    weights = np.zeros((frames, len(names)))
    for t in range(frames):
        chosen: list[int] = []
        for k in rng.permutation(len(names)):
            if len(chosen) == rng.integers(2, 5):
                break
            if not any(frozenset((k, c)) in exclusive for c in chosen):
                chosen.append(int(k))
        weights[t, chosen] = rng.uniform(0.2, 0.9, len(chosen))
    return weights


def test_rig_writes_an_npz_of_the_meshs_own_vertices_that_solve_reads_back(npz_rig, head, tmp_path) -> None:
    out, err = npz_rig
    _, mesh = head
    with np.load(out, allow_pickle=False) as z:
        neutral, names, deltas, triangles = z["neutral"], [str(n) for n in z["names"]], z["deltas"], z["triangles"]
    assert np.array_equal(neutral, mesh.vertices.astype(np.float32)) and np.array_equal(triangles, mesh.triangles)
    assert set(names) <= set(ARKIT_NAMES) and len(names) >= 51 and "tongueOut" not in names
    assert deltas.dtype == np.float32 and deltas.shape == (len(names), len(neutral), 3)
    assert np.linalg.norm(deltas[names.index("jawOpen")], axis=1).max() > 0.003  # metres: FLAME's own units
    assert f"rig: made {len(names)} ARKit keys" in err and "rig: not made: tongueOut" in err
    assert f"wrote {len(names)} keys on {len(neutral)} vertices" in err and "alignment: scale" in err
    weights = _known_motion(neutral, deltas, names)
    np.save(tmp_path / "motion.npy", (neutral + np.einsum("tk,kvc->tvc", weights, deltas)).astype(np.float32))
    status, err = _cli("solve", "--rig", str(out), "--motion", str(tmp_path / "motion.npy"), "--output",
                       str(tmp_path / "w.json"), "--solve-smoothing", "0", "--solve-symmetry", "0")
    assert status == 0, err
    doc = json.loads((tmp_path / "w.json").read_text())
    assert doc["names"] == names and np.abs(np.array(doc["weights"]) - weights).mean() < 0.01


def test_rig_writes_a_glb_the_khronos_validator_accepts_with_the_same_keys(glb_rig, npz_rig, head) -> None:
    node = shutil.which("node")
    assert node and (REPO / "tools" / "node" / "node_modules" / "gltf-validator").is_dir(), \
        "the glTF validator is not installed: run tools/setup.sh (needs node and npm)"
    proc = subprocess.run([node, str(VALIDATOR), str(glb_rig)], capture_output=True, text=True, timeout=120)
    report = json.loads(proc.stdout)
    assert report["issues"]["numErrors"] == 0, report["issues"]["messages"]
    _, mesh = head
    info = report["info"]
    assert info["hasMorphTargets"] and info["animationCount"] == 0 and info["totalVertexCount"] == len(mesh.vertices)
    rig = load_rig(glb_rig)
    with np.load(npz_rig[0], allow_pickle=False) as z:
        assert list(rig.rig.names) == [str(n) for n in z["names"]]
        assert np.array_equal(rig.rig.deltas.astype(np.float32), z["deltas"])
    assert np.array_equal(rig.rig.neutral.astype(np.float32), mesh.vertices.astype(np.float32))
    assert np.array_equal(rig.triangles, mesh.triangles)


def test_solve_and_animate_read_both_rig_files(glb_rig, npz_rig, oracle_dir, short_wav, tmp_path) -> None:
    rig = load_rig(glb_rig).rig
    weights = _known_motion(rig.neutral, rig.deltas, rig.names, frames=12, seed=5)
    np.save(tmp_path / "motion.npy", (rig.neutral + np.einsum("tk,kvc->tvc", weights, rig.deltas)).astype(np.float32))
    status, err = _cli("solve", "--rig", str(glb_rig), "--motion", str(tmp_path / "motion.npy"),
                       "--output", str(tmp_path / "w.glb"))
    assert status == 0, err
    assert load_rig(tmp_path / "w.glb").rig.names == rig.names
    checkpoint = str(oracle_dir / "scantalk_random.pth.tar")
    for source, output in ((npz_rig[0], "a.csv"), (glb_rig, "a.json")):
        status, err = _cli("animate", "--rig", str(source), "--audio", short_wav, "--checkpoint", checkpoint,
                           "--output", str(tmp_path / output), "--no-cache")
        assert status == 0, err
        assert f"{len(rig.names)} shape keys" in err and "wrote" in err
    doc = json.loads((tmp_path / "a.json").read_text())
    assert doc["names"] == list(rig.names) and len(doc["weights"]) > 5
    header = next(csv.reader(open(tmp_path / "a.csv", newline="")))
    assert "JawOpen" in header and "EyeBlinkLeft" in header


@pytest.fixture(scope="module")
def raw_scan(tmp_path_factory, head) -> Path:
    """The head as a raw scan: millimetres, Z up (turned 90 degrees about X), 40 cm off the origin."""
    import trimesh

    _, mesh = head
    turn = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], dtype=np.float64)
    v = mesh.vertices.astype(np.float64) @ turn.T * 1000.0 + np.array([400.0, 120.0, -35.0])
    path = tmp_path_factory.mktemp("scan") / "scan.ply"
    trimesh.Trimesh(v, mesh.triangles, process=False).export(path)
    return path


def test_animate_rig_auto_makes_the_keys_of_a_raw_scan_then_blinks_and_gazes_on_them(raw_scan, oracle_dir,
                                                                                    tmp_path, short_wav) -> None:
    checkpoint = str(oracle_dir / "scantalk_random.pth.tar")
    audio = str(oracle_dir / "speech_a_16k.wav")
    status, err = _cli("animate", "--mesh", str(raw_scan), "--rig", "auto", "--audio", audio, "--checkpoint",
                       checkpoint, "--output", str(tmp_path / "w.json"), "--blinks", "--blink-interval", "1.5",
                       "--gaze", "--no-cache")
    assert status == 0, err
    assert "alignment: scale 0.001" in err, "--rig auto did not place the millimetre scan by its head fit"
    assert "rig: made" in err and "rig: not made: tongueOut" in err
    doc = json.loads((tmp_path / "w.json").read_text())
    names = doc["names"]
    assert set(names) <= set(ARKIT_NAMES) and len(names) >= 51
    w = np.array(doc["weights"])
    assert w[:, names.index("eyeBlinkLeft")].max() > 0.9 and w[:, names.index("eyeBlinkRight")].max() > 0.9
    assert max(w[:, names.index(n)].max() for n in names if n.startswith("eyeLook")) > 0.01
    assert np.ptp(w[:, names.index("jawOpen")]) > 0.05
    assert "liveliness:" in err and "gaze on" in err
    # the same one step to a .glb: the scan with its made keys as morph targets and the solved weights (half a
    # second of speech: what is checked here is the file, not the motion)
    status, err = _cli("animate", "--mesh", str(raw_scan), "--rig", "auto", "--audio", short_wav, "--checkpoint",
                       checkpoint, "--output", str(tmp_path / "w.glb"), "--no-cache")
    assert status == 0, err
    glb = load_rig(tmp_path / "w.glb")
    assert list(glb.rig.names) == names and len(glb.gltf.doc["animations"]) == 1
    assert np.array_equal(glb.rig.neutral.astype(np.float32), load_mesh(raw_scan).vertices.astype(np.float32))


# ----------------------------------------------------------------------------- refusals


def _ball(tmp_path: Path) -> Path:
    import trimesh

    path = tmp_path / "ball.ply"
    trimesh.creation.icosphere(subdivisions=3, radius=0.1).export(path)
    return path


def _one_error(err: str) -> str:
    errors = [line for line in err.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "Traceback" not in err, err
    return errors[0]


def test_rig_refuses_a_mesh_that_is_no_head_with_the_head_fits_reason_and_writes_nothing(tmp_path, oracle_dir) -> None:
    ball = _ball(tmp_path)
    status, err = _cli("rig", "--mesh", str(ball), "--output", str(tmp_path / "ball.npz"))
    assert status == 2 and "cannot place the mesh as a head" in _one_error(err)
    status, err = _cli("animate", "--mesh", str(ball), "--rig", "auto", "--audio", str(oracle_dir / "speech_b_16k.wav"),
                       "--checkpoint", str(oracle_dir / "scantalk_random.pth.tar"), "--output", str(tmp_path / "b.json"))
    assert status == 2 and "cannot place the mesh as a head" in _one_error(err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ball.ply"]


def test_rig_refuses_a_region_of_the_back_of_the_skull_that_holds_no_face_and_writes_nothing(tmp_path, head) -> None:
    path, mesh = head
    _, y, z = mesh.vertices.T  # FLAME: Y up, facing +Z
    np.save(tmp_path / "back.npy", np.flatnonzero((y > np.quantile(y, 0.7)) & (z < np.quantile(z, 0.3))))
    status, err = _cli("rig", "--mesh", str(path), "--output", str(tmp_path / "r.glb"), "--region",
                       str(tmp_path / "back.npy"))
    assert status == 2 and "the region holds no part of the face" in _one_error(err)
    assert not (tmp_path / "r.glb").exists()


def test_rig_refuses_a_region_whose_weights_move_no_face_and_writes_nothing(tmp_path, head) -> None:
    path, mesh = head
    np.save(tmp_path / "faint.npy", np.full(len(mesh.vertices), 1e-4, dtype=np.float32))
    status, err = _cli("rig", "--mesh", str(path), "--align", "none", "--output", str(tmp_path / "r.npz"),
                       "--region", str(tmp_path / "faint.npy"))
    assert status == 2 and "the region holds no part of the face" in _one_error(err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["faint.npy"]


def test_rig_and_animate_refuse_a_bad_output_before_making_any_key(tmp_path, head, monkeypatch) -> None:
    def never(*_a, **_k):
        raise AssertionError("the keys were made before the output was checked")

    monkeypatch.setattr(build, "make_rig", never)
    path, _ = head
    status, err = _cli("rig", "--mesh", str(path), "--output", str(tmp_path / "rig.json"))
    assert status == 2 and "a rig is written as .npz or .glb" in _one_error(err)
    (tmp_path / "file").write_text("")
    status, err = _cli("rig", "--mesh", str(path), "--output", str(tmp_path / "file" / "rig.npz"))
    assert status == 2 and "is not a folder" in _one_error(err)
    status, err = _cli("animate", "--mesh", str(path), "--rig", "auto", "--audio", "x.wav", "--output",
                       str(tmp_path / "w.npy"))
    assert status == 2 and "a solve writes .json, .csv" in _one_error(err)
    status, err = _cli("animate", "--rig", "auto", "--audio", "x.wav", "--output", str(tmp_path / "w.json"))
    assert status == 2 and "--rig auto makes the ARKit keys for a mesh" in _one_error(err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]

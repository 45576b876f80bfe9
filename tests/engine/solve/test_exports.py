"""The solve's files: rigs read from .npz and .glb, weights written as JSON, Live Link Face CSV and .glb."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from rig_motion import known_weights, load_ict, motion_of

from scantalk_addon.errors import OutputError, RigError
from scantalk_addon.solve.exports import live_link_csv, timecode, write_weights
from scantalk_addon.solve.names import ARKIT_NAMES, HEAD_AND_EYE_COLUMNS, LIVE_LINK_NAMES
from scantalk_addon.solve.rigfile import load_motion, load_rig, parse_gltf, read_accessor
from scantalk_addon.solve.solver import solve

REPO = Path(__file__).resolve().parents[3]
VALIDATOR = REPO / "tools" / "node" / "validate_gltf.js"
FACE = 9409  # the ICT face shell: vertices [0, 9409)


def validate(path: Path) -> dict:
    """The Khronos glTF validator's report (tools/node, as tests/engine/test_gltf.py runs it)."""
    node = shutil.which("node")
    assert node and (REPO / "tools" / "node" / "node_modules" / "gltf-validator").is_dir(), \
        "the glTF validator is not installed: run tools/setup.sh (needs node and npm)"
    proc = subprocess.run([node, str(VALIDATOR), str(path)], capture_output=True, text=True, timeout=120)
    report = json.loads(proc.stdout)
    assert report["issues"]["numErrors"] == 0, report["issues"]["messages"]
    return report


@pytest.fixture(scope="module")
def face_rig(tmp_path_factory, testdata_dir):
    """The ICT rig's face shell as an .npz rig with faces, and a solve of known weights on it."""
    neutral, deltas, names, tris = load_ict(testdata_dir)
    keep = (tris < FACE).all(axis=1)
    path = tmp_path_factory.mktemp("rig") / "face.npz"
    np.savez(path, neutral=neutral[:FACE], deltas=deltas[:, :FACE], names=np.array(names), triangles=tris[keep])
    rig_file = load_rig(path)
    weights = known_weights(40, names, (), seed=2, lengths=(15, 30))
    motion = motion_of(rig_file.rig.neutral, rig_file.rig.deltas, weights)
    return rig_file, motion, solve(rig_file.rig, motion, fps=30, mm_per_unit=10.0)


def test_an_npz_rig_reads_neutral_names_deltas_and_fans_polygons(testdata_dir) -> None:
    rig_file = load_rig(testdata_dir / "ict_facekit" / "ict_face_arkit.npz")
    assert len(rig_file.rig.names) == 53 and rig_file.rig.deltas.shape == (53, 26719, 3)
    assert rig_file.triangles.shape[1] == 3 and rig_file.triangles.max() < 26719
    counts = np.load(testdata_dir / "ict_facekit" / "ict_face_arkit.npz")["poly_counts"]
    assert len(rig_file.triangles) == int((counts - 2).sum())


def test_json_holds_fps_names_arkit_weights_and_the_residual(face_rig, tmp_path) -> None:
    rig_file, _, result = face_rig
    path, warnings = write_weights(tmp_path / "w.json", result, rig_file)
    doc = json.loads(path.read_text())
    assert doc["fps"] == 30 and doc["names"] == list(rig_file.rig.names)
    assert doc["arkit"][doc["names"].index("eyeBlink_L")] == "eyeBlinkLeft"
    assert np.allclose(np.array(doc["weights"]), result.weights, atol=1e-6)
    assert doc["residual_mm"]["max"] == pytest.approx(result.residual_mm.max, rel=1e-6) and warnings == []
    frames = doc["residual_frames"]
    assert frames["units"] == "mm" and len(frames["max"]) == len(result.weights)
    assert max(frames["max"]) == pytest.approx(doc["residual_mm"]["max"], rel=1e-5)


def test_the_live_link_csv_has_61_columns_in_order_and_one_row_per_frame(face_rig, tmp_path) -> None:
    rig_file, _, result = face_rig
    path, _ = write_weights(tmp_path / "w.csv", result, rig_file)
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["Timecode", "BlendShapeCount", *LIVE_LINK_NAMES, *HEAD_AND_EYE_COLUMNS]
    assert len(rows[0]) - 2 == 61 and len(rows) - 1 == len(result.weights)
    assert rows[1][:2] == ["00:00:00:00.000", "61"] and rows[31][0] == "00:00:01:00.000"
    names = list(rig_file.rig.names)
    values = np.array([[float(v) for v in row[2:]] for row in rows[1:]])
    jaw = ARKIT_NAMES.index("jawOpen")
    assert np.allclose(values[:, jaw], result.weights[:, names.index("jawOpen")], atol=1e-5)
    brow = ARKIT_NAMES.index("browInnerUp")
    halves = result.weights[:, [names.index("browInnerUp_L"), names.index("browInnerUp_R")]].mean(axis=1)
    assert np.allclose(values[:, brow], halves, atol=1e-5)
    assert (values[:, ARKIT_NAMES.index("tongueOut")] == 0).all() and (values[:, 52:] == 0).all()


def test_keys_without_an_arkit_name_are_named_in_a_warning(face_rig) -> None:
    rig_file, motion, _ = face_rig
    from scantalk_addon.solve.solver import Rig

    renamed = Rig.from_arrays(rig_file.rig.neutral, rig_file.rig.deltas,
                              ["Custom_A" if n == "jawOpen" else n for n in rig_file.rig.names])
    _, warnings = live_link_csv(solve(renamed, motion, fps=30))
    assert warnings and "Custom_A" in warnings[0]


def test_timecodes_count_frames_within_each_second() -> None:
    assert [timecode(i, 30) for i in (0, 29, 30, 3600 * 30 + 61)] == \
        ["00:00:00:00.000", "00:00:00:29.000", "00:00:01:00.000", "01:00:02:01.000"]


def test_the_glb_of_an_npz_rig_validates_and_carries_names_keys_and_weights(face_rig, tmp_path) -> None:
    rig_file, _, result = face_rig
    path, _ = write_weights(tmp_path / "w.glb", result, rig_file)
    report = validate(path)
    assert report["info"]["hasMorphTargets"] and report["info"]["animationCount"] == 1
    back = load_rig(path)  # read back through the glTF reader: the same rig
    assert back.rig.names == rig_file.rig.names
    assert np.array_equal(back.rig.neutral, rig_file.rig.neutral)
    assert np.array_equal(back.rig.deltas, rig_file.rig.deltas)
    doc, buffers = parse_gltf(path)
    sampler = doc["animations"][0]["samplers"][0]
    times = read_accessor(doc, buffers, sampler["input"])[:, 0]
    weights = read_accessor(doc, buffers, sampler["output"]).reshape(len(times), -1)
    assert np.allclose(times, np.arange(len(result.weights)) / 30.0) and np.allclose(weights, result.weights)


def test_a_glb_rig_is_written_back_as_itself_with_the_animation_added(face_rig, tmp_path) -> None:
    rig_file, motion, result = face_rig
    first, _ = write_weights(tmp_path / "rig.glb", result, rig_file)
    rig_glb = load_rig(first)
    again = solve(rig_glb.rig, motion, fps=25)
    second, _ = write_weights(tmp_path / "again.glb", again, rig_glb)
    report = validate(second)
    assert report["info"]["animationCount"] == 2  # the rig's own animation stays
    doc, buffers = parse_gltf(second)
    assert doc["meshes"] == parse_gltf(first)[0]["meshes"]
    sampler = doc["animations"][1]["samplers"][0]
    times = read_accessor(doc, buffers, sampler["input"])[:, 0]
    assert np.allclose(times, np.arange(len(motion)) / 25.0)
    assert np.allclose(read_accessor(doc, buffers, sampler["output"]).reshape(len(times), -1), again.weights)


def test_motions_read_from_npy_and_pc2(face_rig, tmp_path) -> None:
    from scantalk_addon.formats.frames import write_pc2

    _, motion, _ = face_rig
    np.save(tmp_path / "m.npy", motion)
    write_pc2(tmp_path / "m.pc2", motion)
    assert np.array_equal(load_motion(tmp_path / "m.npy"), motion)
    assert np.array_equal(load_motion(tmp_path / "m.pc2"), motion)


def test_bad_rig_and_output_files_are_refused(tmp_path) -> None:
    with pytest.raises(RigError, match="not found"):
        load_rig(tmp_path / "none.glb")
    (tmp_path / "rig.obj").write_text("v 0 0 0\n")
    with pytest.raises(RigError, match="a rig is a .glb, .gltf or .npz"):
        load_rig(tmp_path / "rig.obj")
    np.savez(tmp_path / "bad.npz", neutral=np.zeros((3, 3)))
    with pytest.raises(RigError, match="lacks names, deltas"):
        load_rig(tmp_path / "bad.npz")
    with pytest.raises(OutputError, match="not .txt"):
        write_weights(tmp_path / "w.txt", None)  # type: ignore[arg-type]

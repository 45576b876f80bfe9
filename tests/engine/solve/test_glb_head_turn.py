"""The .glb rig output carries the head's turn: a node rotation about the neck's pivot that parents the mesh,
valid for the Khronos validator, on both .glb writers (an .npz rig and a glTF rig written back as itself)."""

from __future__ import annotations

import numpy as np
import pytest
from rig_motion import known_weights, load_ict, motion_of
from test_exports import FACE, validate

from scantalk_addon.formats.gltf import quaternions_xyzw
from scantalk_addon.live.head_motion import HEAD_PIVOT_M, turn_about_neck
from scantalk_addon.solve.exports import write_weights
from scantalk_addon.solve.rigfile import load_rig, parse_gltf, read_accessor
from scantalk_addon.solve.solver import solve


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


@pytest.fixture(scope="module")
def rig_and_turn(tmp_path_factory, testdata_dir):
    neutral, deltas, names, tris = load_ict(testdata_dir)
    keep = (tris < FACE).all(axis=1)
    path = tmp_path_factory.mktemp("rig") / "face.npz"
    np.savez(path, neutral=neutral[:FACE], deltas=deltas[:, :FACE], names=np.array(names), triangles=tris[keep])
    rig_file = load_rig(path)
    weights = known_weights(20, names, (), seed=3, lengths=(10, 20))
    result = solve(rig_file.rig, motion_of(rig_file.rig.neutral, rig_file.rig.deltas, weights), fps=30)
    # a turned, scaled, moved head: network = 0.01 R x + t (ICT is in cm)
    a = np.radians(20.0)
    rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    matrix = np.eye(4)
    matrix[:3, :3], matrix[:3, 3] = 0.01 * rot, (0.01, -0.02, 0.03)
    t = np.arange(20) / 30.0
    angles = np.stack([3 * np.sin(2 * np.pi * t), 4 * np.cos(2 * np.pi * t), 2 * np.sin(4 * np.pi * t)], axis=1)
    return rig_file, result, matrix, angles


def _check(path, matrix, angles, result):
    report = validate(path)
    assert report["info"]["animationCount"] >= 1
    doc, buffers = parse_gltf(path)
    anim = doc["animations"][-1]
    rot_channels = [c for c in anim["channels"] if c["target"]["path"] == "rotation"]
    assert len(rot_channels) == 1
    head = doc["nodes"][rot_channels[0]["target"]["node"]]
    assert head["name"] == "ScanTalk_head"
    offset = doc["nodes"][head["children"][0]]
    mesh_node = offset["children"][0]
    assert "mesh" in doc["nodes"][mesh_node]
    # the weights now play on the node that holds the mesh
    weights_targets = [c["target"]["node"] for c in anim["channels"] if c["target"]["path"] == "weights"]
    assert weights_targets == [mesh_node]
    sampler = anim["samplers"][rot_channels[0]["sampler"]]
    quats = read_accessor(doc, buffers, sampler["output"])
    times = read_accessor(doc, buffers, sampler["input"])[:, 0]
    assert np.allclose(times, np.arange(len(result.weights)) / 30.0)
    # the pivot is the top of the neck carried back by the alignment, and it stays still
    pivot = np.array(head["translation"])
    assert np.allclose(offset["translation"], -pivot)
    assert np.allclose(matrix[:3, :3] @ pivot + matrix[:3, 3], HEAD_PIVOT_M, atol=1e-9)
    _, rotations = turn_about_neck(angles, matrix)
    r_net = matrix[:3, :3] / 0.01
    for k in (0, 7, 19):
        r = _quat_matrix(quats[k])
        assert np.allclose(r, rotations[k], atol=1e-5)
        # in the network's space this is the head motion's own turn: pitch about x, yaw about y, roll about z
        back = r_net @ r @ r_net.T
        assert np.degrees(np.arcsin(-back[2, 0])) == pytest.approx(angles[k, 1], abs=1e-3)
        assert np.degrees(np.arctan2(back[2, 1], back[2, 2])) == pytest.approx(angles[k, 0], abs=1e-3)
        assert np.degrees(np.arctan2(back[1, 0], back[0, 0])) == pytest.approx(angles[k, 2], abs=1e-3)


def test_the_glb_of_an_npz_rig_turns_its_head_about_the_neck(rig_and_turn, tmp_path):
    rig_file, result, matrix, angles = rig_and_turn
    path, warnings = write_weights(tmp_path / "turn.glb", result, rig_file, head_turn=turn_about_neck(angles, matrix))
    assert warnings == []
    _check(path, matrix, angles, result)
    back = load_rig(path)  # still the same rig for the reader
    assert back.rig.names == rig_file.rig.names and np.array_equal(back.rig.neutral, rig_file.rig.neutral)


def test_a_glb_rig_written_back_keeps_its_nodes_and_turns_its_head(rig_and_turn, tmp_path):
    rig_file, result, matrix, angles = rig_and_turn
    first, _ = write_weights(tmp_path / "rig.glb", result, rig_file)
    rig_glb = load_rig(first)
    path, _ = write_weights(tmp_path / "again.glb", result, rig_glb, head_turn=turn_about_neck(angles, matrix))
    _check(path, matrix, angles, result)
    doc, _ = parse_gltf(path)
    assert doc["nodes"][0]["name"] == parse_gltf(first)[0]["nodes"][0]["name"]  # the rig's own node, kept


def test_quaternions_take_the_short_way_and_are_unit():
    t = np.linspace(0, np.pi * 1.9, 50)
    rots = np.stack([np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]) for a in t])
    q = quaternions_xyzw(rots)
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)
    assert (np.einsum("ij,ij->i", q[1:], q[:-1]) > 0).all()
    assert all(np.allclose(_quat_matrix(qi), r, atol=1e-9) for qi, r in zip(q, rots))

"""meshio: vertex order and count exactly as stored; clear MeshErrors; degenerate meshes accepted."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from scantalk_addon.errors import MeshError
from scantalk_addon.mesh.meshio import MeshData, load_mesh, validate_mesh


def _obj_v_lines(path: Path) -> np.ndarray:
    rows = [line.split()[1:4] for line in path.read_text().splitlines() if line.startswith("v ")]
    return np.asarray(rows, dtype=np.float64)


@pytest.mark.parametrize("name, count", [("igl_face.obj", 25905), ("decimated-max.obj", 5272)])
def test_obj_keeps_every_v_line_in_file_order(testdata_dir, name, count):
    path = testdata_dir / name
    mesh = load_mesh(path)
    expected = _obj_v_lines(path)
    assert len(expected) == count
    assert mesh.vertices.shape == (count, 3)
    np.testing.assert_array_equal(mesh.vertices, expected)
    assert mesh.vertices.dtype == np.float64 and mesh.triangles.dtype == np.int64


@pytest.mark.parametrize(
    "where, name, count",
    [("testdata", "thanos.ply", 10229), ("oracle", "FLAME_sample.ply", 5023), ("oracle", "flame_decimated.ply", 2533)],
)
def test_ply_keeps_vertices_as_stored(shared_dir, where, name, count):
    path = shared_dir / where / name
    mesh = load_mesh(path)
    raw = trimesh.load(str(path), process=False, force="mesh")
    assert mesh.vertices.shape == (count, 3)
    np.testing.assert_array_equal(mesh.vertices, np.asarray(raw.vertices, dtype=np.float64))
    np.testing.assert_array_equal(mesh.triangles, np.asarray(raw.faces))


def test_obj_with_uv_seams_and_normals_is_not_split(tmp_path):
    # trimesh would split these at the UV seam (10 vertices) and reorder them
    (tmp_path / "uv.obj").write_text(
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 2 0 0\nv 9 9 9\n"
        "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvt .5 .5\nvn 0 0 1\n"
        "usemtl a\nf 1/1/1 2/2/1 3/3/1 4/4/1\nusemtl b\nf 2/5/1 5/2/1 3/1/1\nf -6 -5 -4\n"
    )
    mesh = load_mesh(tmp_path / "uv.obj")
    assert mesh.vertices.shape == (6, 3)
    np.testing.assert_array_equal(mesh.vertices[5], [9, 9, 9])
    # quad fan-triangulated, negative indices resolved, the unused vertex 6 kept but unreferenced
    assert mesh.triangles.tolist() == [[0, 1, 2], [0, 2, 3], [1, 4, 2], [0, 1, 2]]
    assert mesh.referenced.tolist() == [True] * 5 + [False]


def test_ply_polygons_are_triangulated(tmp_path):
    (tmp_path / "poly.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nproperty float y\nproperty float z\n"
        "element face 2\nproperty list uchar int vertex_indices\nend_header\n"
        "0 0 0\n1 0 0\n1 1 0\n0 1 0\n2 0 0\n4 0 1 2 3\n5 1 4 2 3 0\n"
    )
    mesh = load_mesh(tmp_path / "poly.ply")
    assert mesh.vertices.shape == (5, 3)
    assert mesh.triangles.shape == (2 + 3, 3)


def test_degenerate_faces_and_unreferenced_vertices_are_kept():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0], [5, 5, 5]], dtype=float)
    # (0, 0, 1) repeats an index, (0, 1, 3) is collinear: both zero-area; vertex 4 is unused
    f = np.array([[0, 1, 2], [0, 0, 1], [0, 1, 3]])
    mesh = validate_mesh(v, f)
    assert isinstance(mesh, MeshData)
    assert mesh.triangles.shape == (3, 3)
    assert mesh.referenced.tolist() == [True, True, True, True, False]


def test_point_cloud_ply_is_refused_with_a_message_about_faces(tmp_path):
    trimesh.PointCloud(np.random.default_rng(0).random((20, 3))).export(str(tmp_path / "pc.ply"))
    with pytest.raises(MeshError, match="surface mesh with faces"):
        load_mesh(tmp_path / "pc.ply")


@pytest.mark.parametrize("bad, word", [(np.nan, "NaN"), (np.inf, "infinite")])
def test_non_finite_coordinates_are_refused_with_a_count(bad, word):
    v = np.zeros((10, 3))
    v[[2, 7], 1] = bad
    with pytest.raises(MeshError, match=rf"2 of 10 vertices .*{word}"):
        validate_mesh(v, np.array([[0, 1, 3]]))


def test_face_index_out_of_range_is_refused():
    with pytest.raises(MeshError, match="out of range"):
        validate_mesh(np.zeros((3, 3)), np.array([[0, 1, 3]]))
    with pytest.raises(MeshError, match="out of range"):
        validate_mesh(np.zeros((3, 3)), np.array([[0, -1, 2]]))


def test_missing_file_says_not_found(tmp_path):
    with pytest.raises(MeshError, match="not found"):
        load_mesh(tmp_path / "nope.ply")


def test_unsupported_suffix_lists_the_supported_ones(tmp_path):
    (tmp_path / "m.fbx").write_bytes(b"x")
    with pytest.raises(MeshError, match=r"\.ply.*\.obj"):
        load_mesh(tmp_path / "m.fbx")


@pytest.mark.parametrize("name, content", [
    ("garbage.ply", b"\x00\x01hello" * 50),
    ("empty.obj", b""),
    ("text.obj", b"hello world\n"),
    ("badnum.obj", b"v 0 0 zero\nf 1 1 1\n"),
])
def test_unreadable_files_raise_mesh_error(tmp_path, name, content):
    (tmp_path / name).write_bytes(content)
    with pytest.raises(MeshError, match="cannot read mesh"):
        load_mesh(tmp_path / name)


def test_truncated_binary_ply_raises_mesh_error(tmp_path, oracle_dir):
    data = (oracle_dir / "flame_decimated.ply").read_bytes()
    (tmp_path / "half.ply").write_bytes(data[: len(data) // 2])
    with pytest.raises(MeshError, match="cannot read mesh"):
        load_mesh(tmp_path / "half.ply")


def test_bundled_samples_are_head_sized_in_network_space(repo_root):
    for name in ("suzanne.ply", "head.ply"):
        v = load_mesh(repo_root / "samples" / name).vertices
        assert 1000 < len(v) < 10000, name
        width = v[:, 0].max() - v[:, 0].min()
        assert 0.14 < width < 0.21, name
        assert abs(v[:, 0].mean()) < 0.01, name
        # the face looks along +Z: the frontmost point is near FLAME's nose tip (z ~ 0.075)
        assert 0.06 < v[:, 2].max() < 0.09, name


def test_off_keeps_vertex_order(tmp_path):
    (tmp_path / "m.off").write_text("OFF\n5 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n7 7 7\n4 0 1 2 3\n3 1 2 3\n")
    mesh = load_mesh(tmp_path / "m.off")
    np.testing.assert_array_equal(mesh.vertices[4], [7, 7, 7])
    assert mesh.vertices.shape == (5, 3) and mesh.triangles.shape == (3, 3)
    assert mesh.referenced.tolist() == [True, True, True, True, False]

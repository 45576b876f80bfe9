"""alignment: the Blender ↔ network axis mapping and its exact inverse."""

from __future__ import annotations

import numpy as np
import pytest

from scantalk_addon.align.alignment import FIXED_MODES, from_network, to_network
from scantalk_addon.errors import ScanTalkError


def test_none_is_identity_and_returns_a_copy():
    v = np.random.default_rng(0).normal(size=(5, 3))
    out = to_network(v, "none")
    np.testing.assert_array_equal(out, v)
    assert out is not v
    out[0, 0] = 99.0
    assert v[0, 0] != 99.0


def test_blender_maps_up_and_forward_axes():
    # Blender: Z up, a face looks along -Y. Network: Y up, the face looks along +Z.
    up_b, forward_b, right = np.array([0, 0, 1.0]), np.array([0, -1.0, 0]), np.array([1.0, 0, 0])
    np.testing.assert_array_equal(to_network(up_b[None], "blender")[0], [0, 1, 0])
    np.testing.assert_array_equal(to_network(forward_b[None], "blender")[0], [0, 0, 1])
    np.testing.assert_array_equal(to_network(right[None], "blender")[0], [1, 0, 0])
    np.testing.assert_array_equal(to_network(np.array([[1.0, 2.0, 3.0]]), "blender"), [[1.0, 3.0, -2.0]])


def test_blender_mapping_is_a_proper_rotation():
    basis = to_network(np.eye(3), "blender")
    assert np.linalg.det(basis) == pytest.approx(1.0)  # no mirroring: faces keep their winding


@pytest.mark.parametrize("mode", FIXED_MODES)
@pytest.mark.parametrize("shape", [(6, 3), (4, 6, 3)])
def test_from_network_inverts_to_network_exactly(mode, shape):
    x = np.random.default_rng(2).normal(size=shape).astype(np.float32)
    there = to_network(x, mode)
    assert there.shape == shape and there.dtype == np.float32
    np.testing.assert_array_equal(from_network(there, mode), x)
    np.testing.assert_array_equal(to_network(from_network(x, mode), mode), x)


def test_frames_are_mapped_per_vertex():
    frames = np.random.default_rng(3).normal(size=(3, 5, 3))
    mapped = from_network(frames, "blender")
    for t in range(3):
        np.testing.assert_array_equal(mapped[t], from_network(frames[t], "blender"))


def test_mode_names_are_case_insensitive():
    np.testing.assert_array_equal(to_network(np.eye(3), "Blender"), to_network(np.eye(3), "blender"))


def test_invalid_mode_lists_the_valid_ones():
    with pytest.raises(ScanTalkError, match="none, blender"):
        to_network(np.zeros((1, 3)), "maya")
    with pytest.raises(ScanTalkError, match="valid modes"):
        from_network(np.zeros((1, 3)), None)  # type: ignore[arg-type]


def test_wrong_shape_is_refused():
    with pytest.raises(ScanTalkError, match=r"\(V, 3\)"):
        to_network(np.zeros((4, 2)), "none")


def test_space_warnings_flag_centimetres_and_far_away_meshes(testdata_dir, oracle_dir):
    from scantalk_addon.align.alignment import space_warnings
    from scantalk_addon.mesh.meshio import load_mesh

    assert space_warnings(load_mesh(oracle_dir / "FLAME_sample.ply").vertices) == []
    cm = load_mesh(testdata_dir / "igl_face.obj").vertices  # centimetres, standing height
    warnings = space_warnings(cm)
    assert any("metres" in w and "0.01" in w for w in warnings)
    assert all("--align auto" in w for w in warnings)  # the fix that needs no arithmetic
    assert any("origin" in w for w in space_warnings(cm * 0.01))  # metres now, but 1.65 m up
    flame = load_mesh(oracle_dir / "FLAME_sample.ply").vertices
    assert any("origin" in w for w in space_warnings(flame + [0.0, 0.0, 1.0]))
    # the check happens in network space: a Blender-space FLAME is fine with mode 'blender'
    assert space_warnings(from_network(flame, "blender"), "blender") == []

"""The ground-truth characters (characters.py) the auto-rig is judged on are themselves right.

Unremeshed, the truth is the kit's own offsets; the closest-point transfer reproduces the source exactly at its
vertices and linearly inside its triangles; the pose and unit change the mesh and its truth by the same
similarity; the lower lip takes the jaw's offset, not the upper lip's; fused eyes are one surface; the sizes are
about what was asked for.
"""

from __future__ import annotations

import numpy as np
import pytest
from characters import CharacterSpec, arkit_deltas, build_character, closest_points, interpolate, make_source, vertex_normals


def test_unremeshed_generic_character_has_the_kits_own_offsets(kit, ict):
    ch = ict
    names, deltas = arkit_deltas(kit.names, kit.deltas)
    skin = np.isin(kit.part, [kit.part_id("face"), kit.part_id("head_and_neck")])
    assert ch.names == names and len(names) == 51 and "tongueOut" not in names
    np.testing.assert_array_equal(ch.vertices, kit.neutral[skin].astype(np.float32))
    np.testing.assert_array_equal(ch.true_deltas, deltas[:, skin])
    both = kit.deltas[kit.names.index("browInnerUp_L")] + kit.deltas[kit.names.index("browInnerUp_R")]
    np.testing.assert_allclose(ch.true_key("browInnerUp"), both[skin], atol=1e-7)


def test_closest_point_transfer_is_exact_at_source_vertices_and_linear_inside_triangles(kit):
    src = make_source(kit, np.zeros(10), "holes")
    normals = vertex_normals(src.vertices, src.triangles)
    rng = np.random.default_rng(0)
    at = rng.choice(len(src.vertices), 300, replace=False)
    face, bary = closest_points(src.vertices[at], normals[at], src.vertices, src.triangles)
    np.testing.assert_allclose(interpolate(src.deltas, src.triangles[face], bary), src.deltas[:, at], atol=1e-6)
    tri = rng.choice(len(src.triangles), 300, replace=False)
    w = rng.dirichlet(np.ones(3), 300)
    corners = src.vertices[src.triangles[tri]]
    points = (corners * w[:, :, None]).sum(1)
    fn = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    face, bary = closest_points(points, fn, src.vertices, src.triangles)
    expected = (src.deltas[:, src.triangles[tri]] * w[None, :, :, None]).sum(2)
    np.testing.assert_allclose(interpolate(src.deltas, src.triangles[face], bary), expected, atol=1e-5)


def test_unit_and_pose_move_the_mesh_and_its_truth_by_one_similarity(kit):
    base = CharacterSpec("cm", seed=5, target_vertices=5_000, eyes="holes")
    moved = CharacterSpec("mm", seed=5, target_vertices=5_000, eyes="holes", unit="mm", up="z", yaw_deg=35.0,
                          offset=(10.0, -20.0, 1500.0))
    a, b = build_character(kit, base), build_character(kit, moved)
    assert (b.mm_per_unit, a.mm_per_unit) == (1.0, 10.0)
    assert np.ptp(b.vertices[:, 2]) > np.ptp(b.vertices[:, 1])  # Z up: the head is tallest along z
    np.testing.assert_allclose(b.to_kit_frame(b.vertices), a.vertices, atol=1e-4)
    np.testing.assert_allclose(b.offsets_to_kit_frame(b.true_deltas), a.true_deltas, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(b.true_deltas, axis=2), 10 * np.linalg.norm(a.true_deltas, axis=2),
                               rtol=1e-4, atol=1e-5)


def test_lower_lip_takes_the_jaws_offset_not_the_upper_lips(remeshed):
    jaw = remeshed.offsets_to_kit_frame(remeshed.true_key("jawOpen"))
    lower, upper = jaw[remeshed.regions["lip_lower"], 1], jaw[remeshed.regions["lip_upper"], 1]
    assert np.median(lower) < np.median(upper) - 1.0  # cm: the lower lip drops with the jaw


def _boundary_loops(triangles: np.ndarray) -> int:
    import igl

    return len(igl.boundary_loop_all(triangles))


def _components(triangles: np.ndarray, n: int) -> int:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    a = coo_matrix((np.ones(triangles.size), (triangles.ravel(), np.roll(triangles, 1, axis=1).ravel())), (n, n))
    return connected_components(a, directed=False)[0]


def test_fused_eyes_are_one_surface_and_shells_stay_apart(remeshed, fused, shells):
    assert _boundary_loops(remeshed.triangles) == 4  # neck, mouth, two eye openings
    assert _boundary_loops(fused.triangles) == 2  # neck and mouth: the eyes are closed over
    assert _components(fused.triangles, len(fused.vertices)) == 1
    assert {"cap_left", "cap_right"} <= set(fused.label)
    assert {"eyeball_left", "eyeball_right", "teeth", "gums_and_tongue"} <= set(shells.label)
    assert _components(shells.triangles, len(shells.vertices)) >= 5


def test_remeshed_character_has_about_the_asked_size_and_a_new_topology(kit, remeshed):
    from scipy.spatial import cKDTree

    assert 4_750 <= len(remeshed.vertices) <= 5_250
    skin = make_source(kit, remeshed.spec.coefficients(10), "holes").vertices
    d, _ = cKDTree(skin).query(remeshed.to_kit_frame(remeshed.vertices))
    assert np.mean(d < 1e-5) < 0.05  # vertex positions do not give the correspondence away


def test_eye_look_truth_turns_a_separate_eyeball_about_its_centre_toward_the_nose(shells):
    from characters import EYE_LOOK_DEG, _sphere

    ball = np.flatnonzero(shells.label == "eyeball_left")
    rest = shells.to_kit_frame(shells.vertices)[ball]
    turned = rest + shells.offsets_to_kit_frame(shells.true_key("eyeLookInLeft"))[ball]
    centre, radius = _sphere(rest)
    np.testing.assert_allclose(np.linalg.norm(turned - centre, axis=1), np.linalg.norm(rest - centre, axis=1),
                               atol=1e-4)  # rigid about its centre
    front = np.argmax(rest[:, 2])
    direction = (turned[front] - centre) / np.linalg.norm(turned[front] - centre)
    assert direction[0] < 0  # the left eye (+x) looks in: toward the nose, -x
    assert np.degrees(np.arccos(np.clip(direction[2], -1, 1))) == pytest.approx(EYE_LOOK_DEG, abs=2.0)
    assert not shells.true_key("eyeLookInLeft")[shells.label == "eyeball_right"].any()

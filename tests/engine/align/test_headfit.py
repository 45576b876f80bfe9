"""Automatic alignment (`align='auto'`): Similarity, manual alignment files, fit_head, closed mouths.

The truth for the training-space heads is exact: they are moved by known similarity transforms
and the fit must undo the move. The real scans have no exact truth: their README facts (unit, up
axis, facing) and landmark positions are checked instead.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from scantalk_addon.align.alignment import (
    CONFIDENCE_THRESHOLD,
    Similarity,
    closed_mouth_lip_line,
    fit_head,
    read_alignment,
    resolve_alignment,
    write_alignment,
)
from scantalk_addon.errors import AlignmentError
from scantalk_addon.align.headfit import snap_scale
from scantalk_addon.align.reference import FACE_POINTS_M
from scantalk_addon.mesh.meshio import load_mesh
from scantalk_addon.align.mouth import _boundary_edges, _in_mouth_box

TARGET_MM = 3.0  # issue 6: mean face-region error on moved training heads
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254}


def _rot(axis: int, deg: float) -> np.ndarray:
    """Right-handed rotation by `deg` degrees about one axis (0, 1, 2)."""
    return Rotation.from_euler("xyz"[axis], deg, degrees=True).as_matrix()


UP = {"+Y": np.eye(3), "-Y": _rot(0, 180), "+Z": _rot(0, 90), "-Z": _rot(0, -90), "+X": _rot(2, -90), "-X": _rot(2, 90)}

#: one transform per up axis, cycling the units, with yaw/pitch/roll at and inside the issue's limits
#: and the head up to 2 m from the origin: (unit, up, yaw, pitch, roll, translation in metres)
GRID = [
    ("mm", "+Z", 130.0, -20.0, 10.0, (1.2, -0.8, 0.9)),
    ("cm", "-Z", 250.0, 20.0, -10.0, (0.0, 1.9, 0.3)),
    ("inch", "+X", 45.0, 12.0, 4.0, (-1.5, 0.2, 1.1)),
    ("m", "-X", 300.0, -8.0, -6.0, (0.5, 0.5, -1.6)),
    ("mm", "-Y", 180.0, 15.0, 0.0, (0.0, 0.0, 2.0)),
    ("cm", "+Y", 90.0, -15.0, 8.0, (1.0, -1.0, 0.0)),
]


def mesh_from_training(unit: str, up: str, yaw: float, pitch: float, roll: float, t) -> np.ndarray:
    """4x4, training space -> the moved mesh's coordinates."""
    m = np.eye(4)
    m[:3, :3] = UP[up] @ _rot(1, yaw) @ _rot(0, pitch) @ _rot(2, roll) / UNITS[unit]
    m[:3, 3] = np.asarray(t, dtype=np.float64) / UNITS[unit]
    return m


def apply(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    return v @ m[:3, :3].T + m[:3, 3]


def face_region(v: np.ndarray) -> np.ndarray:
    nose = v[np.argmax(v[:, 2] - 10 * np.abs(v[:, 0]))]
    return (np.linalg.norm(v - nose, axis=1) < 0.1) & (v[:, 2] > 0.0)


def head(shared_dir, name: str):
    return load_mesh(shared_dir / name)


# -- Similarity and the JSON form ------------------------------------------------------------------


def test_similarity_round_trip_is_exact_to_rounding():
    sim = Similarity.from_parts(0.01, _rot(1, 37) @ _rot(0, 12), [3.0, -2.0, 0.5])
    x = np.random.default_rng(0).normal(size=(4, 7, 3)) * 50
    np.testing.assert_allclose(sim.from_network(sim.to_network(x)), x, rtol=0, atol=1e-12)
    assert sim.scale == pytest.approx(0.01)
    np.testing.assert_allclose(sim.to_network(x[0, :1]), 0.01 * x[0, :1] @ sim.rotation.T + [3.0, -2.0, 0.5])


def test_identity_returns_an_exact_copy():
    x = np.random.default_rng(1).normal(size=(5, 3)).astype(np.float32)
    out = Similarity.identity().to_network(x)
    np.testing.assert_array_equal(out, x)
    assert out is not x and out.dtype == np.float32


@pytest.mark.parametrize("bad, why", [
    (np.diag([1.0, 1.0, -1.0, 1.0]), "mirrors"),
    (np.diag([1.0, 2.0, 1.0, 1.0]), "not a uniform scale"),
    ([[1, 0.3, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], "not a uniform scale"),
    ([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0.1, 1]], "last row"),
    ([[1, 0, 0, np.nan], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], "non-finite"),
    (np.eye(3), "4x4"),
    ([["a"] * 4] * 4, "not numeric"),
])
def test_similarity_refuses_what_is_not_a_similarity(bad, why):
    with pytest.raises(AlignmentError, match=why):
        Similarity.from_matrix(bad)


def test_alignment_json_round_trip_and_format(tmp_path, shared_dir):
    mesh = head(shared_dir, "oracle/flame_decimated.ply")
    fit = fit_head(apply(mesh_from_training(*GRID[0]), mesh.vertices), mesh.triangles)
    path = tmp_path / "T.json"
    write_alignment(path, fit)
    data = json.loads(path.read_text())
    assert set(data) == {"matrix", "scale", "confidence", "warnings"}
    assert np.asarray(data["matrix"]).shape == (4, 4)
    np.testing.assert_array_equal(read_alignment(path).matrix, fit.transform.matrix)
    assert list(tmp_path.iterdir()) == [path]  # the atomic write leaves no temp file


@pytest.mark.parametrize("text, why", [
    ("{", "not valid JSON"),
    ('{"scale": 1}', 'no "matrix"'),
    ('{"matrix": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}', "4x4"),
])
def test_bad_alignment_files_are_refused_with_the_file_named(tmp_path, text, why):
    path = tmp_path / "T.json"
    path.write_text(text)
    with pytest.raises(AlignmentError, match=why) as info:
        read_alignment(path)
    assert "T.json" in str(info.value)
    with pytest.raises(AlignmentError, match="not found"):
        read_alignment(tmp_path / "missing.json")


def test_resolve_alignment_accepts_every_form(tmp_path):
    v = np.random.default_rng(2).normal(size=(10, 3))
    f = np.array([[0, 1, 2]])
    assert resolve_alignment("none", v, f)[0].is_identity
    blender, fit = resolve_alignment("Blender", v, f)
    assert fit is None
    np.testing.assert_array_equal(blender.to_network(np.array([[1.0, 2.0, 3.0]])), [[1.0, 3.0, -2.0]])
    sim = Similarity.from_parts(2.0, np.eye(3), [1.0, 0, 0])
    assert resolve_alignment(sim, v, f) == (sim, None)
    write_alignment(tmp_path / "a.json", sim)
    np.testing.assert_array_equal(resolve_alignment(str(tmp_path / "a.json"), v, f)[0].matrix, sim.matrix)
    with pytest.raises(AlignmentError, match="none, blender, auto"):
        resolve_alignment("maya", v, f)


def test_snap_scale_snaps_only_near_a_unit():
    assert snap_scale(0.0112) == (0.01, "cm")
    assert snap_scale(0.00087) == (0.001, "mm")
    assert snap_scale(0.0254 * 1.1) == (0.0254, "inch")
    assert snap_scale(0.0165)[1] is None  # between cm and inch: kept as estimated


# -- fit_head on heads with exact truth ------------------------------------------------------------


def test_fit_is_equivariant_under_similarity_transforms(shared_dir):
    """The fit of a moved head is the fit of the head composed with the inverse move (the whole design)."""
    mesh = head(shared_dir, "oracle/flame_decimated.ply")
    first = mesh_from_training(*GRID[0])
    ref = fit_head(apply(first, mesh.vertices), mesh.triangles).transform.matrix @ first  # training -> training
    for g in GRID[1:3]:
        m = mesh_from_training(*g)
        est = fit_head(apply(m, mesh.vertices), mesh.triangles).transform.matrix @ m
        placed_ref, placed = apply(ref, mesh.vertices), apply(est, mesh.vertices)
        assert np.abs(placed - placed_ref).max() < 1e-6  # metres


_HEADS = ["oracle/FLAME_sample.ply", "oracle/flame_decimated.ply", "testdata/vocaset_FaceTalk_170725_00137_TA.ply",
          "testdata/biwi_F1.obj", "testdata/multiface_20180226.ply", "testdata/thanos.ply"]


#: whose placement each training head gets (chosen from its surface area: face mask, full head, shoulders;
#: the character's only where no dataset's reference places the head)
_DATASET = {"testdata/biwi_F1.obj": "biwi", "testdata/multiface_20180226.ply": "multiface",
            "testdata/thanos.ply": "character"}


@pytest.mark.parametrize("name", _HEADS)
def test_training_heads_moved_anywhere_come_back_within_3_mm(shared_dir, name):
    mesh = head(shared_dir, name)
    face = face_region(mesh.vertices)
    for g in GRID:
        moved = apply(mesh_from_training(*g), mesh.vertices)
        fit = fit_head(moved, mesh.triangles)
        assert fit.reference == _DATASET.get(name, "flame")
        assert fit.transform.scale == pytest.approx(UNITS[g[0]], rel=1e-12)  # snapped to the unit, not estimated
        err = np.linalg.norm(fit.transform.to_network(moved)[face] - mesh.vertices[face], axis=1).mean()
        assert err * 1000 <= TARGET_MM, f"{g}: {err * 1000:.2f} mm"
        assert CONFIDENCE_THRESHOLD <= fit.confidence <= 1.0


@pytest.mark.parametrize("name, wider", [("testdata/biwi_F1.obj", 1.05), ("testdata/multiface_20180226.ply", 0.95),
                                         ("testdata/thanos.ply", 1.05)])
def test_a_changed_identity_of_biwi_or_multiface_still_gets_its_dataset_placement(shared_dir, name, wider):
    """The BIWI, Multiface and character references are measured on these very heads (in-sample). Another
    identity, proportions changed by 5 % about the nose tip and the surface roughened by 0.5 mm, still gets
    its reference and comes back within the 3 mm target (bench_alignment.py --generalisation prints all six
    changes: BIWI 1.1-1.9 mm, Multiface 2.5-4.2 mm, its longer and shorter faces over 3; thanos 0.7-4.2 mm,
    its deeper and shallower faces refused)."""
    from scantalk_addon.align.surface import _face_geometry

    mesh = head(shared_dir, name)
    v, f = mesh.vertices, mesh.triangles
    nose = v[np.argmax(v[:, 2] - 10 * np.abs(v[:, 0]))]
    normals = _face_geometry(v, f)[1]
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
    changed = nose + (v - nose) * [wider, 1.0, 1.0]
    changed += normals * np.random.default_rng(5).normal(0.0, 0.0005, size=(len(v), 1))
    m = mesh_from_training(*GRID[2])
    fit = fit_head(apply(m, changed), f)
    assert fit.reference == _DATASET[name]
    face = face_region(changed)
    err = np.linalg.norm(fit.transform.to_network(apply(m, changed))[face] - changed[face], axis=1).mean()
    assert err * 1000 <= TARGET_MM


def test_an_unseen_flame_identity_keeps_flame_placement_leave_one_out(shared_dir, monkeypatch):
    """FLAME's reference measured on the FLAME sample alone (as tools/measure_face_points.py measures it), then
    VOCASET fitted: an identity the reference never saw must still get FLAME's placement, not the reference
    it happens to resemble (letting the references compete on residual picked Multiface's: 13.8 mm off), and
    land within the 5 mm the issue allows an unseen head (bench_alignment.py --generalisation: 3.85 mm)."""
    import sys
    from pathlib import Path

    from scantalk_addon.align import headfit

    sys.path.insert(0, str(Path(__file__).resolve().parents[3]))
    from tools.measure_face_points import measure

    loo = headfit.Reference.from_points("flame", measure({"oracle/FLAME_sample.ply": 1.0}, shared_dir))
    monkeypatch.setattr(headfit, "REFERENCES", (loo,) + headfit.REFERENCES[1:])
    mesh = head(shared_dir, "testdata/vocaset_FaceTalk_170725_00137_TA.ply")
    m = mesh_from_training(*GRID[3])
    fit = fit_head(apply(m, mesh.vertices), mesh.triangles)
    assert fit.reference == "flame"
    face = face_region(mesh.vertices)
    err = np.linalg.norm(fit.transform.to_network(apply(m, mesh.vertices))[face] - mesh.vertices[face], axis=1).mean()
    assert err * 1000 <= 5.0


@pytest.mark.parametrize("name", ["oracle/FLAME_sample.ply", "testdata/biwi_F1.obj"])
def test_the_mirror_stage_puts_the_face_own_mirror_plane_on_x_0(shared_dir, name):
    """A face turned 4 degrees (yaw), rolled 3 and shifted 6 mm sideways in the training space comes back to
    within 1.5 degrees and 1 mm in those three: the mirror plane, not the reference points, fixes them (the
    heads' own mirror planes lie 0.1-1.2 degrees off x = 0: BIWI comes back 0.5 / 1.1 degrees off)."""
    from scantalk_addon.align.surface import _face_geometry, _onto_mirror_plane

    mesh = head(shared_dir, name)
    v = mesh.vertices
    areas, normals = _face_geometry(v, mesh.triangles)
    used = (areas > 0) & (np.abs(v[:, 0]) < 0.12) & (v[:, 1] > -0.14) & (v[:, 1] < 0.12) & (v[:, 2] > -0.03)
    n = normals[used] / np.maximum(np.linalg.norm(normals[used], axis=1, keepdims=True), 1e-300)  # as fit_head
    r0, t0 = _rot(1, 4.0) @ _rot(2, 3.0), np.array([0.006, 0.002, -0.003])
    r, t = _onto_mirror_plane(v[used] @ r0.T + t0, n @ r0.T, r0, t0)
    placed = v[used] @ r.T + t  # training -> training: what is left of the move
    yaw, roll = np.degrees(np.arctan2(r[0, 2], r[2, 2])), np.degrees(np.arctan2(r[1, 0], r[1, 1]))
    assert abs(yaw) < 1.5 and abs(roll) < 1.5, (yaw, roll)
    assert abs(np.mean(placed[:, 0] - v[used, 0])) < 0.001


@pytest.mark.parametrize("name", ["testdata/vocaset_FaceTalk_170725_00137_TA.ply", "testdata/biwi_F1.obj",
                                  "testdata/multiface_20180226.ply"])
def test_other_training_heads_are_placed_the_right_way_up_with_the_right_unit(shared_dir, name):
    mesh = head(shared_dir, name)
    face = face_region(mesh.vertices)
    for g in GRID[:3]:
        m = mesh_from_training(*g)
        moved = apply(m, mesh.vertices)
        fit = fit_head(moved, mesh.triangles)
        assert fit.transform.scale == pytest.approx(UNITS[g[0]], rel=1e-12)
        residual = fit.transform.matrix @ m  # training -> training: the identity for a perfect fit
        r = residual[:3, :3]
        angle = np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1)))
        assert angle < 16.0, f"{g}: off by {angle:.1f} degrees"  # (Multiface was 10.8 off with FLAME's reference)
        err = np.linalg.norm(apply(residual, mesh.vertices)[face] - mesh.vertices[face], axis=1).mean()
        assert err < 0.025


@pytest.mark.parametrize("name", ["oracle/FLAME_sample.ply", "testdata/vocaset_FaceTalk_170725_00137_TA.ply",
                                  "testdata/biwi_F1.obj", "testdata/multiface_20180226.ply", "testdata/thanos.ply"])
def test_an_already_aligned_head_gets_exactly_the_identity(shared_dir, name):
    mesh = head(shared_dir, name)
    fit = fit_head(mesh.vertices, mesh.triangles)
    assert fit.transform.is_identity


def test_weights_fit_the_region_only_a_head_on_a_body(shared_dir):
    """With a region (a vertex group) the body, hat and hair around the head change nothing."""
    import trimesh

    mesh = head(shared_dir, "oracle/FLAME_sample.ply")
    v, f = mesh.vertices, mesh.triangles
    body = trimesh.creation.box(extents=[0.5, 0.7, 0.3])
    body.apply_translation([0, -0.55, 0])
    hat = trimesh.creation.cylinder(0.12, 0.1)
    hat.apply_translation([0, 0.2, 0])
    all_v = np.vstack([v, body.vertices, hat.vertices])
    all_f = np.vstack([f, body.faces + len(v), hat.faces + len(v) + len(body.vertices)])
    weights = np.concatenate([np.clip((v[:, 1] - v[:, 1].min()) / 0.06, 0.25, 1.0), np.zeros(len(all_v) - len(v))])
    m = mesh_from_training(*GRID[1])  # centimetres, Z down, far away
    with_body = fit_head(apply(m, all_v), all_f, weights)
    alone = fit_head(apply(m, v), f)
    np.testing.assert_allclose(with_body.transform.matrix, alone.transform.matrix, rtol=0, atol=1e-9)
    assert with_body.confidence == pytest.approx(alone.confidence)


# -- real scans: no exact truth ---------------------------------------------------------------------


def test_igl_face_scan_is_centimetres_y_up_facing_z_with_its_nose_on_the_reference_nose(shared_dir):
    """README facts: centimetres, Y up, facing +Z; so the scale must be 0.01 and the rotation near the identity.

    There is no exact truth for a scan (its head may be tilted a little in its own frame): the fit
    pitches it by 7.6 degrees, which this test allows (12); the nose must land on the reference nose."""
    mesh = head(shared_dir, "testdata/igl_face.obj")
    fit = fit_head(mesh.vertices, mesh.triangles)
    assert fit.transform.scale == pytest.approx(0.01, rel=1e-12)
    r = fit.transform.rotation
    assert r[1] @ [0, 1, 0] > np.cos(np.radians(12)) and r[2] @ [0, 0, 1] > np.cos(np.radians(12))
    net = fit.transform.to_network(mesh.vertices)
    tip = net[np.argmax(net[:, 2] - 10 * np.abs(net[:, 0]))]
    nose = FACE_POINTS_M[np.argmax(FACE_POINTS_M[:, 2])]
    assert np.linalg.norm(tip - nose) < 0.012  # the most forward point of the face is its nose tip


def _width(net: np.ndarray, y: float) -> float:
    """Left-right extent of the mesh in a 1 cm slab at height y of the training space."""
    slab = net[np.abs(net[:, 1] - y) < 0.005]
    return float(np.ptp(slab[:, 0])) if len(slab) else 0.0


@pytest.mark.parametrize("move", [None, 0, 2])
def test_the_max_planck_bust_is_placed_right_side_up_facing_forward(shared_dir, move):
    """decimated-max (millimetres, face towards -Z and crown towards +Y in its own coordinates, as read off
    renders of the mesh) was placed upside down and refused before the pose search tried tilted mirror
    planes. Checked in the fitted space with facts a person would check, not the fit's own residual:
    the nose tip is the most forward point and sits on the reference nose, the crown is above it and the
    neck below (the skull is wider 8 cm above the nose than the neck 12 cm below it)."""
    mesh = head(shared_dir, "testdata/decimated-max.obj")
    v, m = mesh.vertices, np.eye(4)
    if move is not None:  # moved by a known similarity; GRID moves are defined from the training space
        m = mesh_from_training(*GRID[move]) * UNITS[GRID[move][0]]  # the same turn, and the shift in mm
        m[:3, 3] *= 1000.0
        m[3, 3] = 1.0
        v = apply(m, v)
    fit = fit_head(v, mesh.triangles)
    assert fit.confidence >= CONFIDENCE_THRESHOLD
    assert fit.transform.scale == pytest.approx(0.001, rel=1e-12)
    r = fit.transform.rotation @ m[:3, :3]  # the bust's own frame -> training
    assert r[1] @ [0, 1, 0] > np.cos(np.radians(10)), "up"
    assert r[2] @ [0, 0, -1] > np.cos(np.radians(10)), "facing"
    net = fit.transform.to_network(v)
    tip = net[np.argmax(net[:, 2])]
    assert np.linalg.norm(tip - FACE_POINTS_M[np.argmax(FACE_POINTS_M[:, 2])]) < 0.012
    assert net[:, 1].max() > tip[1] + 0.08  # the crown above the nose
    assert _width(net, tip[1] + 0.08) > 1.3 * _width(net, tip[1] - 0.12)  # skull above, neck below


# -- refusals ----------------------------------------------------------------------------------------


def _non_heads() -> dict:
    import trimesh

    hand = [trimesh.creation.box(extents=[0.09, 0.1, 0.03])]
    for k, x in enumerate([-0.035, -0.012, 0.012, 0.035]):
        finger = trimesh.creation.cylinder(radius=0.009, height=0.08 - 0.01 * abs(k - 1.5))
        finger.apply_translation([x, 0.09, 0])
        hand.append(finger)
    thumb = trimesh.creation.cylinder(radius=0.011, height=0.06)
    thumb.apply_transform(trimesh.transformations.rotation_matrix(0.9, [0, 0, 1]))
    thumb.apply_translation([-0.065, 0.0, 0])
    hand.append(thumb)
    return {
        "sphere": trimesh.creation.icosphere(4, radius=0.1),
        "box": trimesh.creation.box(extents=[0.16, 0.22, 0.2]).subdivide().subdivide().subdivide().subdivide(),
        "torus": trimesh.creation.torus(0.08, 0.035),
        "cylinder": trimesh.creation.cylinder(0.09, 0.25, sections=64),
        "hand": trimesh.util.concatenate(hand),
    }


@pytest.mark.parametrize("name", ["sphere", "box", "torus", "cylinder", "hand"])
def test_non_heads_at_head_size_are_refused_with_how_to_align_by_hand(name):
    shape = _non_heads()[name]
    with pytest.raises(AlignmentError, match="cannot place the mesh as a head") as info:
        fit_head(np.asarray(shape.vertices) * 1000.0, np.asarray(shape.faces))  # millimetres, like a scan
    assert "EMPTY" in str(info.value) and "--align blender" in str(info.value) and "T.json" in str(info.value)


def test_the_character_placement_is_used_only_where_no_dataset_places_the_head_and_says_so(shared_dir):
    """thanos fits no dataset's face (the search with the datasets' references alone is not confident:
    upright it lands 17.9 mm off, upside down it scores about as well), so it gets the character's
    placement, with a warning that tells the artist to check it; the human heads never do (the test
    above asserts each one's reference)."""
    from scantalk_addon.align import headfit

    mesh = head(shared_dir, "testdata/thanos.ply")
    moved = apply(mesh_from_training(*GRID[1]), mesh.vertices)
    by_datasets, _ = headfit._place(headfit._Surface.of(moved, mesh.triangles, None))
    assert by_datasets.confidence < CONFIDENCE_THRESHOLD
    fit = fit_head(moved, mesh.triangles)
    assert fit.reference == "character"
    assert any("sculpted character" in w and "Show Alignment" in w for w in fit.warnings)


def test_a_head_that_fits_turned_over_as_well_as_upright_is_refused_saying_so(shared_dir, monkeypatch):
    """Where no reference places a head and it fits upside down about as well as upright, the refusal says
    that its up and down cannot be told apart. Here: thanos with the character search answered by the
    datasets' search (the case before the character reference existed: upside down 8 % from upright)."""
    from scantalk_addon.align import headfit

    mesh = head(shared_dir, "testdata/thanos.ply")
    moved = apply(mesh_from_training(*GRID[1]), mesh.vertices)
    datasets_only = headfit._place
    monkeypatch.setattr(headfit, "_place", lambda surface, fixed=None: datasets_only(surface))
    with pytest.raises(AlignmentError, match="cannot place the mesh as a head") as info:
        fit_head(moved, mesh.triangles)
    assert "up and down cannot be told" in str(info.value) and "EMPTY" in str(info.value)


def test_too_small_a_mesh_is_refused():
    with pytest.raises(AlignmentError, match="too little surface"):
        fit_head(np.eye(3), np.array([[0, 1, 2]]))


# -- closed mouths -----------------------------------------------------------------------------------


def _fill_mouth(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """FLAME with the hole between its lips closed by a fan around one new vertex (a closed-mouth head)."""
    boundary = {tuple(e) for e in _boundary_edges(f)}
    box = _in_mouth_box(v)
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    on_hole = np.array([tuple(sorted(e)) in boundary and box[e[0]] and box[e[1]] for e in directed])
    hole = directed[on_hole]
    centre = len(v)
    v2 = np.vstack([v, v[np.unique(hole)].mean(axis=0)])
    f2 = np.vstack([f, np.stack([hole[:, 1], hole[:, 0], np.full(len(hole), centre)], axis=1)])
    return v2, f2


def test_training_heads_have_an_open_mouth(shared_dir):
    for name in ["oracle/FLAME_sample.ply", "testdata/vocaset_FaceTalk_170725_00137_TA.ply", "testdata/biwi_F1.obj",
                 "testdata/multiface_20180226.ply"]:
        mesh = head(shared_dir, name)
        assert closed_mouth_lip_line(mesh.vertices, mesh.triangles) is None, name


def test_a_closed_mouth_is_found_and_its_lip_line_is_between_the_lips(shared_dir):
    mesh = head(shared_dir, "oracle/FLAME_sample.ply")
    v, f = _fill_mouth(mesh.vertices, mesh.triangles)
    line = closed_mouth_lip_line(v, f)
    assert line is not None and len(line) >= 8
    hole = np.unique(_boundary_edges(mesh.triangles)[:, 0])
    hole = hole[_in_mouth_box(mesh.vertices)[hole]]
    assert np.abs(v[line, 1] - v[hole, 1].mean()).max() < 0.008  # at the height of the former opening
    assert np.abs(v[line, 0]).max() < 0.03


def test_a_scan_with_closed_lips_is_reported(shared_dir):
    mesh = head(shared_dir, "testdata/igl_face.obj")
    net = fit_head(mesh.vertices, mesh.triangles).transform.to_network(mesh.vertices)
    line = closed_mouth_lip_line(net, mesh.triangles)
    assert line is not None
    assert -0.06 < net[line, 1].mean() < -0.03  # below the nose (y ~ -0.005), above the chin


def test_no_mouth_region_means_no_judgement():
    v = np.random.default_rng(3).normal(size=(30, 3)) + [0, 5.0, 0]
    assert closed_mouth_lip_line(v, np.array([[0, 1, 2]])) is None

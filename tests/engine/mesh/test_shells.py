"""Inner shells found from geometry alone: teeth, tongue, sockets, lashes and strips out; skin and eyeballs in.

The ICT head's part ranges are the ground truth here; `find_shells` never sees them.
"""

from __future__ import annotations

import numpy as np
import pytest

from scantalk_addon.errors import MeshError
from scantalk_addon.align.headfit import fit_head
from scantalk_addon.mesh.shells import find_shells

INNER_PARTS = ("mouth_socket", "eye_socket_left", "eye_socket_right", "gums_and_tongue", "teeth",
               "lacrimal_fluid_left", "lacrimal_fluid_right", "eye_blend_left", "eye_blend_right",
               "eye_occlusion_left", "eye_occlusion_right", "eyelashes_left", "eyelashes_right")


@pytest.fixture(scope="module")
def ict_shells(ict_head):
    return find_shells(ict_head["neutral"], ict_head["triangles"])


def _share(mask: np.ndarray, part: tuple[int, int]) -> float:
    return float(mask[part[0]:part[1]].mean())


def test_every_inner_part_of_the_ict_head_is_left_out(ict_head, ict_shells):
    shares = {name: _share(ict_shells.inner, ict_head["parts"][name]) for name in INNER_PARTS}
    assert min(shares.values()) >= 0.98, shares


def test_skin_and_eyeballs_of_the_ict_head_stay_in(ict_head, ict_shells):
    parts = ict_head["parts"]
    for name in ("head_and_neck", "eyeball_left", "eyeball_right"):
        assert _share(ict_shells.inner, parts[name]) == 0.0, name
    # the face part holds the lips' inner sides (hidden where the lips meet): a small share only
    assert _share(ict_shells.inner, parts["face"]) <= 0.2
    assert "eyeball" in ict_shells.kinds and ict_shells.kinds.count("skin") == 1


def test_network_weights_are_zero_on_inner_shells_one_on_the_skin_and_fall_off_into_the_mouth_bag(ict_head, ict_shells):
    w, parts = ict_shells.network_weights, ict_head["parts"]
    for name in ("teeth", "gums_and_tongue", "eyelashes_left", "eye_occlusion_right"):
        assert w[slice(*parts[name])].max() == 0.0, name
    assert w[slice(*parts["head_and_neck"])].min() == 1.0
    socket = w[slice(*parts["mouth_socket"])]
    assert (socket == 0).mean() > 0.5  # deep inside: still
    assert ((socket > 0) & (socket < 1)).mean() > 0.1 and (socket == 1).mean() < 0.05  # near the lips: follows them


def test_the_whole_ict_head_is_placed_like_its_skin_alone_once_inner_shells_are_left_out(ict_head, ict_shells):
    v, f = ict_head["neutral"], ict_head["triangles"]
    skin = np.zeros(len(v))
    skin[:ict_head["parts"]["head_and_neck"][1]] = 1.0
    alone = fit_head(v, f, skin)
    found = fit_head(v, f, ict_shells.fit_mask.astype(np.float64))
    a, b = alone.transform.matrix, found.transform.matrix
    pts = v[skin > 0]
    offset_mm = 1000 * np.linalg.norm((pts @ a[:3, :3].T + a[:3, 3]) - (pts @ b[:3, :3].T + b[:3, 3]), axis=1).mean()
    ra, rb = a[:3, :3] / alone.transform.scale, b[:3, :3] / found.transform.scale
    angle = np.degrees(np.arccos(np.clip((np.trace(ra.T @ rb) - 1) / 2, -1, 1)))
    assert offset_mm <= 1.0 and angle <= 0.5
    assert abs(found.confidence - alone.confidence) <= 0.05


def _sphere(n: int, radius: float, centre=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """A UV sphere (closed): vertices and triangles."""
    th, ph = np.meshgrid(np.linspace(0, np.pi, n)[1:-1], np.linspace(0, 2 * np.pi, 2 * n, endpoint=False), indexing="ij")
    ring = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1).reshape(-1, 3)
    v = np.concatenate([[[0, 0, 1.0]], ring, [[0, 0, -1.0]]]) * radius + centre
    m = 2 * n
    idx = 1 + np.arange((n - 2) * m).reshape(n - 2, m)
    quads = [(idx[i, j], idx[i, (j + 1) % m], idx[i + 1, (j + 1) % m], idx[i + 1, j]) for i in range(n - 3) for j in range(m)]
    tris = [(a, b, c) for a, b, c, d in quads] + [(a, c, d) for a, b, c, d in quads]
    tris += [(0, idx[0, (j + 1) % m], idx[0, j]) for j in range(m)]
    tris += [(len(v) - 1, idx[-1, j], idx[-1, (j + 1) % m]) for j in range(m)]
    return v, np.array(tris, dtype=np.int64)


def _box(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    v = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])], dtype=float)
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return v, f


def test_a_box_inside_a_closed_skin_is_hidden_and_a_thin_strip_outside_is_a_strip():
    parts = [_sphere(24, 1.0), _box((-0.3, -0.2, -0.1), (0.3, 0.2, 0.1))]
    strip_v = np.array([[x, 1.2, z] for x in np.linspace(-0.5, 0.5, 11) for z in (0.0, 0.02)])
    strip_f = np.array([[2 * i, 2 * i + 2, 2 * i + 1] for i in range(10)] + [[2 * i + 1, 2 * i + 2, 2 * i + 3] for i in range(10)])
    parts.append((strip_v, strip_f))
    v = np.concatenate([p[0] for p in parts])
    offsets = np.cumsum([0] + [len(p[0]) for p in parts])
    f = np.concatenate([p[1] + o for p, o in zip(parts, offsets)])
    shells = find_shells(v, f)
    assert shells.kinds == ("skin", "hidden", "strip")
    assert not shells.inner[:offsets[1]].any() and shells.inner[offsets[1]:].all()
    assert "1 hidden shells" in shells.describe() and "1 thin strips" in shells.describe()


def test_a_single_skin_has_nothing_inner():
    v, f = _sphere(16, 0.1)
    shells = find_shells(v, f)
    assert not shells.inner.any() and shells.describe() == "no inner shells found"
    assert (shells.network_weights == 1.0).all()


@pytest.mark.parametrize("bad", ["no faces", "out of range", "nan"])
def test_bad_meshes_are_refused_with_a_mesh_error(bad):
    v, f = _sphere(8, 1.0)
    if bad == "no faces":
        f = np.zeros((0, 3), dtype=np.int64)
    elif bad == "out of range":
        f = f.copy()
        f[0, 0] = len(v)
    else:
        v = v.copy()
        v[3] = np.nan
    with pytest.raises(MeshError):
        find_shells(v, f)


@pytest.mark.parametrize("name", ["oracle/FLAME_sample.ply", "testdata/vocaset_FaceTalk_170725_00137_TA.ply",
                                  "testdata/thanos.ply", "testdata/biwi_F1.obj"])
def test_the_networks_own_kind_of_heads_keep_every_vertex(shared_dir, name):
    """The pipeline's entry (find_inner_shells) leaves them as they are: one shell, or a skin with eyeballs only;
    and even looked into, their eyeballs are spheres and nothing but small folds is hidden."""
    from scantalk_addon.mesh.meshio import load_mesh
    from scantalk_addon.mesh.shells import find_inner_shells

    mesh = load_mesh(shared_dir / name)
    assert find_inner_shells(mesh.vertices, mesh.triangles) is None
    shells = find_shells(mesh.vertices, mesh.triangles)
    assert all(k in ("skin", "eyeball") for k in shells.kinds)
    assert shells.inner.mean() < 0.02  # at most a fold of the mouth corner or an eye rim


def test_the_pipelines_quick_check_skips_a_skin_with_eyeballs_and_looks_into_a_production_head(shared_dir, ict_head):
    """find_inner_shells: FLAME (skin + two eyeballs) and a one-shell scan need no visibility pass; ICT does."""
    from scantalk_addon.mesh.meshio import load_mesh
    from scantalk_addon.mesh.shells import find_inner_shells, shell_count

    flame = load_mesh(shared_dir / "oracle" / "FLAME_sample.ply")
    assert shell_count(flame.triangles, len(flame.vertices)) == 3
    assert find_inner_shells(flame.vertices, flame.triangles) is None
    scan = load_mesh(shared_dir / "testdata" / "igl_face.obj")
    assert find_inner_shells(scan.vertices, scan.triangles) is None
    found = find_inner_shells(ict_head["neutral"], ict_head["triangles"])
    assert found is not None and found.inner.any()


def test_the_same_shells_are_found_with_the_head_in_millimetres_turned_and_moved(ict_head):
    """The views and buffers follow the mesh's own extent: unit, pose and position do not matter."""
    rng = np.random.default_rng(1)
    q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    moved = ict_head["neutral"] @ (q * np.sign(np.linalg.det(q))).T * 10.0 + [100.0, -50.0, 3.0]
    shells = find_shells(moved, ict_head["triangles"])
    parts = ict_head["parts"]
    assert min(_share(shells.inner, parts[n]) for n in INNER_PARTS) >= 0.98
    assert max(_share(shells.inner, parts[n]) for n in ("head_and_neck", "eyeball_left", "eyeball_right")) == 0.0


def test_teeth_behind_open_lips_are_hidden_and_flame_with_teeth_and_lashes_is_placed_as_flame(shared_dir):
    """FLAME's lips are apart, so teeth placed in its mouth are seen, through the opening, from a view or two:
    still inner. With them and a lash strip added, in centimetres and turned, it is placed as FLAME alone."""
    from scantalk_addon.mesh.meshio import load_mesh
    from scantalk_addon.mesh.shells import find_inner_shells

    flame = load_mesh(shared_dir / "oracle" / "FLAME_sample.ply")
    parts = [(flame.vertices, flame.triangles)]
    for x in np.linspace(-0.018, 0.018, 8):  # an arch of eight teeth behind the lips
        depth = 0.01 * (1 - abs(x) / 0.02)
        parts.append(_box((x - 0.002, -0.052, 0.035 + depth), (x + 0.002, -0.040, 0.041 + depth)))
    xs = np.linspace(0.02, 0.05, 12)
    lash_v = np.concatenate([np.stack([xs, np.full(12, 0.035), np.full(12, 0.09)], 1),
                             np.stack([xs, np.full(12, 0.036), np.full(12, 0.091)], 1)])
    lash_f = np.array([[i, i + 1, 12 + i] for i in range(11)] + [[i + 1, 13 + i, 12 + i] for i in range(11)])
    parts.append((lash_v, lash_f))
    offsets = np.cumsum([0] + [len(p[0]) for p in parts])
    v = np.concatenate([p[0] for p in parts])
    f = np.concatenate([p[1] + o for p, o in zip(parts, offsets)])
    q, _ = np.linalg.qr(np.random.default_rng(0).standard_normal((3, 3)))
    v = v @ (q * np.sign(np.linalg.det(q))).T * 100.0
    shells = find_inner_shells(v, f)
    assert shells is not None and shells.kinds.count("hidden") == 8 and shells.kinds[-1] == "strip"
    assert shells.inner[offsets[1]:].all() and shells.inner[:offsets[1]].mean() < 0.02
    alone = fit_head(v[:offsets[1]], flame.triangles)
    found = fit_head(v, f, shells.fit_mask.astype(np.float64))
    pts = v[:offsets[1]]
    offset_mm = 1000 * np.linalg.norm(alone.transform.to_network(pts) - found.transform.to_network(pts), axis=1).mean()
    angle = np.degrees(np.arccos(np.clip((np.trace(alone.transform.rotation.T @ found.transform.rotation) - 1) / 2, -1, 1)))
    assert offset_mm <= 1.0 and angle <= 0.5 and abs(found.confidence - alone.confidence) <= 0.05


def _flame_with(shared_dir, teeth: bool) -> tuple[np.ndarray, np.ndarray, int]:
    """FLAME (skin, two eyeballs) with a lash strip, specks outside and one inside the skull; with `teeth`, eight
    teeth behind its lips too. Returns vertices, triangles and FLAME's vertex count (its vertices come first)."""
    from scantalk_addon.mesh.meshio import load_mesh

    flame = load_mesh(shared_dir / "oracle" / "FLAME_sample.ply")
    parts = [(flame.vertices, flame.triangles)]
    xs = np.linspace(0.02, 0.05, 12)
    parts.append((np.concatenate([np.stack([xs, np.full(12, 0.035), np.full(12, 0.09)], 1),
                                  np.stack([xs, np.full(12, 0.036), np.full(12, 0.091)], 1)]),
                  np.array([[i, i + 1, 12 + i] for i in range(11)] + [[i + 1, 13 + i, 12 + i] for i in range(11)])))
    for centre in ([0.03, 0.0, 0.1], [-0.04, 0.05, 0.09], [0.0, 0.02, -0.04]):  # two outside, one inside
        parts.append(_box(np.subtract(centre, 0.0008), np.add(centre, 0.0008)))
    if teeth:
        for x in np.linspace(-0.018, 0.018, 8):
            depth = 0.01 * (1 - abs(x) / 0.02)
            parts.append(_box((x - 0.002, -0.052, 0.035 + depth), (x + 0.002, -0.040, 0.041 + depth)))
    offsets = np.cumsum([0] + [len(p[0]) for p in parts])
    return (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] + o for p, o in zip(parts, offsets)]),
            len(flame.vertices))


def test_a_flame_scan_with_a_strip_and_specks_leaves_them_out_of_the_fit_only(shared_dir):
    """Issue 24: no separate hidden shells of any size (a speck inside the skull is hidden but tiny), so the
    network's region is every vertex, as the official code runs it, while the fit leaves the strip, the specks
    and FLAME's hidden folds out."""
    from scantalk_addon.mesh.shells import find_inner_shells, may_be_production

    v, f, n_flame = _flame_with(shared_dir, teeth=False)
    assert not may_be_production(v, f)  # the areas alone say so: `--align none` needs no visibility pass
    shells = find_inner_shells(v, f)
    assert shells is not None and "strip" in shells.kinds and "hidden" in shells.kinds
    assert not shells.production and not shells.cuts_network
    assert (shells.network_weights == 1.0).all()
    assert shells.inner[n_flame:n_flame + 24].all()  # the strip is out of the fit
    assert "fit only" in shells.describe()


def test_teeth_of_their_own_make_a_production_head_whose_inner_parts_leave_the_network(shared_dir):
    """The same FLAME with eight teeth behind its lips (1.3 % of its skin's area): now the teeth, the strip and
    the skin's hidden folds leave the network too, as on ICT."""
    from scantalk_addon.mesh.shells import HIDDEN_SHELLS_AREA, find_inner_shells, may_be_production

    v, f, n_flame = _flame_with(shared_dir, teeth=True)
    assert may_be_production(v, f)
    shells = find_inner_shells(v, f)
    assert shells.production and shells.cuts_network
    assert shells.network_weights[-64:].max() == 0.0 and shells.network_weights[n_flame:n_flame + 24].max() == 0.0
    assert "fit and the network" in shells.describe()
    # the rule's margin: the teeth cover twice the threshold's share of the skin's area
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    shell_area = np.bincount(shells.shell_of_vertex[f[:, 0]], weights=area)
    hidden = [s for s, k in enumerate(shells.kinds) if k == "hidden"]
    assert shell_area[hidden].sum() >= 2 * HIDDEN_SHELLS_AREA * shell_area[shells.kinds.index("skin")]

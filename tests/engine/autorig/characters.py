"""Ground-truth characters for the auto-rig: ICT identities remeshed, posed and scaled, with every key's TRUE offset.

Why it is exact: the ICT Face Model is additive, so neutral + Σ cᵢ·identityᵢ is another person whose 53
expression offsets are the kit's own. A character is such a person (seeded coefficients) cut to a part set
(the skin only; the skin with the eye openings closed onto the eyeballs — a scan's fused eyes; or the skin
with eyeballs, teeth and gums/tongue as separate shells), remeshed to another topology (Loop subdivision, then
edge-collapse decimation: no vertex index means anything any more), and put in another unit and pose. The true
offset of each key at each new vertex is the source offset interpolated at the vertex's closest point on the
source surface (triangle + barycentrics, the closest triangle facing the same way as the vertex, so a lower-lip
vertex never takes the upper lip's offset), then scaled and turned with the character.

Names: the truth is in Apple's ARKit spelling; ICT's browInnerUp_L/_R and cheekPuff_L/_R are summed into
browInnerUp and cheekPuff (51 keys: the kit has no tongueOut).

Shared by the tests and bench/bench_autorig.py (which puts this folder on sys.path).

    kit = load_kit(testdata_dir)
    ch = build_character(kit, CharacterSpec("demo", seed=3, target_vertices=30_000, eyes="fused", unit="mm"))
    ch.vertices, ch.triangles, ch.names, ch.true_deltas   # the mesh a method sees, and its answer
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

_REPO = Path(__file__).resolve().parents[3]
if str(_REPO) not in sys.path:
    sys.path.insert(0, str(_REPO))

from scantalk_addon.solve.names import ARKIT_NAMES, arkit_name  # noqa: E402

KIT = Path("ict_facekit")  # under the shared testdata folder (conftest's testdata_dir)
#: centimetres per unit of each character unit (the kit is in cm)
UNITS_PER_CM = {"cm": 1.0, "mm": 10.0, "m": 0.01, "inch": 1.0 / 2.54}
MM_PER_UNIT = {"cm": 10.0, "mm": 1.0, "m": 1000.0, "inch": 25.4}
SKIN_PARTS = ("face", "head_and_neck")
SHELL_PARTS = ("eyeball_left", "eyeball_right", "teeth", "gums_and_tongue")
EYES_MODES = ("holes", "fused", "shells")
#: the eyeLook keys turn a separate eyeball this far at weight 1: the engine's gaze layer's convention
#: (scantalk_addon/live/gaze.py key_range_deg; ARKit's captures reach about 30 degrees). The kit's own eyeLook
#: keys move the lids only, so the eyeballs' turn is a convention, not the kit's data.
EYE_LOOK_DEG = 30.0
#: eyeLook key -> (eye, axis in the kit's frame, sign): a right-handed turn by sign × EYE_LOOK_DEG
EYE_LOOKS = {
    "eyeLookUpLeft": ("left", (1, 0, 0), -1), "eyeLookDownLeft": ("left", (1, 0, 0), 1),
    "eyeLookInLeft": ("left", (0, 1, 0), -1), "eyeLookOutLeft": ("left", (0, 1, 0), 1),
    "eyeLookUpRight": ("right", (1, 0, 0), -1), "eyeLookDownRight": ("right", (1, 0, 0), 1),
    "eyeLookInRight": ("right", (0, 1, 0), 1), "eyeLookOutRight": ("right", (0, 1, 0), -1),
}
#: bump when the truth or the meshes change: the bench's on-disk cache of characters is keyed by it
VERSION = 2
#: a vertex whose closest triangle faces away from its own normal by more than this (cos) looks further
_FACING_COS = 0.2


@dataclass(frozen=True)
class Kit:
    """The ICT Face Model as loaded once: generic neutral (V, 3) cm, Y up, facing +Z; triangles (F, 3); the 53
    expression offsets; the 10 identity components; each vertex's part."""

    neutral: np.ndarray
    triangles: np.ndarray
    names: tuple[str, ...]
    deltas: np.ndarray
    identities: np.ndarray
    part: np.ndarray  # (V,) index into part_names
    part_names: tuple[str, ...]

    def part_id(self, name: str) -> int:
        return self.part_names.index(name)


@lru_cache(maxsize=2)
def load_kit(testdata: Path | str) -> Kit:
    z = np.load(Path(testdata) / KIT / "ict_face_arkit.npz", allow_pickle=False)
    ids = np.load(Path(testdata) / KIT / "ict_identities.npz", allow_pickle=False)
    counts, flat = z["poly_counts"], z["poly_indices"]
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    tris = np.concatenate([np.stack([flat[s] * np.ones(c - 2, int), flat[s + 1:s + c - 1], flat[s + 2:s + c]], 1)
                           for s, c in zip(starts, counts)]).astype(np.int64)
    part = np.zeros(len(z["neutral"]), np.int64)
    for i, (a, b) in enumerate(z["part_ranges"]):
        part[a:b] = i
    return Kit(z["neutral"].astype(np.float64), tris, tuple(str(n) for n in z["names"]),
               z["deltas"].astype(np.float32), ids["deltas"].astype(np.float32), part,
               tuple(str(n) for n in z["part_names"]))


def arkit_deltas(names: tuple[str, ...], deltas: np.ndarray) -> tuple[tuple[str, ...], np.ndarray]:
    """ICT's 53 offsets as ARKit's keys (ARKit order): the halves of browInnerUp and cheekPuff summed."""
    by_arkit: dict[str, list[int]] = {}
    for i, n in enumerate(names):
        a = arkit_name(n)
        if a is not None:
            by_arkit.setdefault(a, []).append(i)
    out_names = tuple(a for a in ARKIT_NAMES if a in by_arkit)
    return out_names, np.stack([deltas[by_arkit[a]].sum(axis=0) for a in out_names]).astype(np.float32)


@dataclass(frozen=True)
class CharacterSpec:
    """How one character is made.

    target_vertices: None keeps the kit's own topology (no remesh); else about this many vertices.
    eyes: "holes" (skin only, eye openings open), "fused" (openings closed onto the eyeballs: one surface),
          "shells" (skin + eyeballs, teeth, gums/tongue as separate shells).
    identity: 10 coefficients, or None to draw them from `seed` (N(0, 1), clipped to ±2.5).
    """

    name: str
    seed: int = 0
    target_vertices: int | None = 30_000
    eyes: str = "holes"
    unit: str = "cm"
    up: str = "y"  # "y" (the kit's) or "z" (Blender's: facing -Y)
    yaw_deg: float = 0.0
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)  # in the character's units
    identity: tuple[float, ...] | None = None

    def coefficients(self, n: int) -> np.ndarray:
        if self.identity is not None:
            return np.asarray(self.identity, np.float64)
        return np.clip(np.random.default_rng(self.seed).normal(0.0, 1.0, n), -2.5, 2.5)


@dataclass
class Character:
    """A head a method sees (vertices, triangles in the character's own units and pose) and its answer.

    true_deltas (K, V, 3) float32: each ARKit key's true offset in the character's units and coordinates.
    x_char = scale · R · x_ict + translation (x_ict in the kit's cm frame); mm_per_unit: mm of real size per unit.
    generic (V, 3): each vertex's place on the GENERIC kit head (cm, the kit's frame): regions are drawn there.
    label (V,): the part each vertex lies on ("skin", "cap_left", "cap_right", "eyeball_left", "teeth", ...).
    src_vertex (V,): the source vertex nearest each vertex's closest point (a kit vertex id, -1 on the caps).
    """

    spec: CharacterSpec
    vertices: np.ndarray
    triangles: np.ndarray
    names: tuple[str, ...]
    true_deltas: np.ndarray
    scale: float
    rotation: np.ndarray
    translation: np.ndarray
    mm_per_unit: float
    generic: np.ndarray
    label: np.ndarray
    src_vertex: np.ndarray
    regions: dict[str, np.ndarray] = field(default_factory=dict)
    eye_centre: dict[str, np.ndarray] = field(default_factory=dict)  # "left"/"right": eyeball centre, kit frame
    mouth: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the mouth's corners' x and its y, kit frame (cm)

    @property
    def name(self) -> str:
        return self.spec.name

    def to_kit_frame(self, points: np.ndarray) -> np.ndarray:
        """Positions in the character's frame -> the kit's cm frame (front view = x, y)."""
        return ((np.asarray(points, np.float64) - self.translation) @ self.rotation) / self.scale

    def offsets_to_kit_frame(self, offsets: np.ndarray) -> np.ndarray:
        """Offsets (…, 3) in the character's frame -> the kit's cm frame."""
        return (np.asarray(offsets, np.float64) @ self.rotation) / self.scale

    def true_key(self, name: str) -> np.ndarray:
        return self.true_deltas[self.names.index(name)]


# ---------------------------------------------------------------------------------------------------------------
# the source surface: a part set of one identity, with per-vertex offsets


@dataclass(frozen=True)
class Source:
    """The surface a character is cut from, before remeshing: (Vs, 3) cm, (Fs, 3), offsets (K, Vs, 3) (ARKit)."""

    vertices: np.ndarray
    triangles: np.ndarray
    generic: np.ndarray  # the same vertices on the generic head
    deltas: np.ndarray
    names: tuple[str, ...]
    label: np.ndarray  # (Vs,) str
    kit_vertex: np.ndarray  # (Vs,) kit vertex id, -1 for cap vertices
    identity: np.ndarray  # (V_kit, 3) every kit vertex of this identity (cm)


def eye_openings(kit: Kit) -> dict[str, np.ndarray]:
    """The skin's eye-opening boundary loops ("left": +x, the character's left; "right"), kit vertex ids."""
    import igl

    skin = _faces_in(kit, SKIN_PARTS)
    loops = [np.asarray(loop) for loop in igl.boundary_loop_all(skin.astype(np.int64))]
    out = {}
    eye_y = kit.neutral[kit.part == kit.part_id("eyeball_left"), 1].mean()
    for loop in loops:
        c = kit.neutral[loop].mean(axis=0)
        if abs(c[1] - eye_y) < 2.0 and abs(c[0]) > 1.0:
            out["left" if c[0] > 0 else "right"] = loop
    return out


def mouth_opening(kit: Kit) -> np.ndarray:
    """The skin's inner lip boundary loop (kit vertex ids)."""
    import igl

    skin = _faces_in(kit, SKIN_PARTS)
    loops = [np.asarray(loop) for loop in igl.boundary_loop_all(skin.astype(np.int64))]
    eye_y = kit.neutral[kit.part == kit.part_id("eyeball_left"), 1].mean()
    front = [lp for lp in loops if abs(kit.neutral[lp, 0].mean()) < 1.0 and kit.neutral[lp, 1].mean() < eye_y - 3
             and kit.neutral[lp, 2].mean() > 5.0]
    return front[0]


def split_arcs(points_xy: np.ndarray, loop: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A closed loop split at its leftmost and rightmost points: (upper arc ids, lower arc ids)."""
    x = points_xy[loop, 0]
    a, b = int(np.argmin(x)), int(np.argmax(x))
    lo, hi = min(a, b), max(a, b)
    one = loop[lo:hi + 1]
    two = np.concatenate([loop[hi:], loop[:lo + 1]])
    if points_xy[one, 1].mean() >= points_xy[two, 1].mean():
        return one, two
    return two, one


def _faces_in(kit: Kit, parts: tuple[str, ...]) -> np.ndarray:
    ids = [kit.part_id(p) for p in parts]
    return kit.triangles[np.isin(kit.part[kit.triangles], ids).all(axis=1)]


def _sphere(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares sphere (centre, radius)."""
    a = np.c_[2 * points, np.ones(len(points))]
    sol = np.linalg.lstsq(a, (points ** 2).sum(1), rcond=None)[0]
    c = sol[:3]
    return c, float(np.sqrt(sol[3] + c @ c))


def _eye_cap(kit: Kit, x: np.ndarray, loop: np.ndarray, eyeball: str, rings: int = 6
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A surface closing an eye opening onto its eyeball: rings shrinking the lid loop to its centre, pushed
    onto the eyeball's sphere along the view axis (+z). (new vertices (N, 3), triangles over [kit ids | new],
    the new vertices' generic positions)."""
    ball = kit.part == kit.part_id(eyeball)
    centre, radius = _sphere(x[ball])
    centre_g, radius_g = _sphere(kit.neutral[ball])
    n = len(loop)
    new, new_g, tris = [], [], []

    def onto_sphere(p, c, r):
        d2 = (p[:, 0] - c[0]) ** 2 + (p[:, 1] - c[1]) ** 2
        q = p.copy()
        q[:, 2] = c[2] + np.sqrt(np.maximum(r * r - d2, 0.0))
        return q

    ring_ids = [loop.astype(np.int64)]
    lc, lcg = x[loop].mean(axis=0), kit.neutral[loop].mean(axis=0)
    for j in range(1, rings):
        f = 1.0 - j / rings
        new.append(onto_sphere(lc + f * (x[loop] - lc), centre, radius))
        new_g.append(onto_sphere(lcg + f * (kit.neutral[loop] - lcg), centre_g, radius_g))
        ring_ids.append(-(1 + (j - 1) * n + np.arange(n)))  # negative: new vertex -(1 + k)
    new.append(onto_sphere(lc[None], centre, radius))
    new_g.append(onto_sphere(lcg[None], centre_g, radius_g))
    tip = -(1 + (rings - 1) * n)
    for j in range(rings - 1):
        a, b = ring_ids[j], ring_ids[j + 1]
        a1, b1 = np.roll(a, -1), np.roll(b, -1)
        tris += [np.stack([a, a1, b1], 1), np.stack([a, b1, b], 1)]
    last = ring_ids[-1]
    tris.append(np.stack([last, np.roll(last, -1), np.full(n, tip)], 1))
    new_v, tris_all = np.concatenate(new), np.concatenate(tris)
    pos = np.where(tris_all[..., None] >= 0, x[np.maximum(tris_all, 0)], new_v[np.maximum(-tris_all - 1, 0)])
    normal_z = np.cross(pos[:, 1] - pos[:, 0], pos[:, 2] - pos[:, 0])[:, 2].sum()
    if normal_z < 0:  # face the cap forward (+z), as the lids around it do
        tris_all = tris_all[:, ::-1]
    return new_v, tris_all, np.concatenate(new_g)


def make_source(kit: Kit, coefficients: np.ndarray, eyes: str) -> Source:
    """One identity cut to a part set (see CharacterSpec.eyes), with its ARKit offsets per vertex."""
    if eyes not in EYES_MODES:
        raise ValueError(f"eyes must be one of {EYES_MODES}, got {eyes!r}")
    x = kit.neutral + np.tensordot(coefficients, kit.identities[:len(coefficients)].astype(np.float64), axes=1)
    names, deltas = arkit_deltas(kit.names, kit.deltas)
    parts = SKIN_PARTS + (SHELL_PARTS if eyes == "shells" else ())
    tris = _faces_in(kit, parts)
    used = np.unique(tris)
    extra_v, extra_g, extra_t = [], [], []
    labels: list[np.ndarray] = []
    if eyes == "fused":
        # the caps' faces refer to kit ids (>= 0) or new vertices (-(1 + k)); new ids are appended after `used`
        n_new = 0
        for side, loop in eye_openings(kit).items():
            v, t, g = _eye_cap(kit, x, loop, f"eyeball_{side}")
            t = np.where(t < 0, -(t + 1) + n_new + 10 ** 9, t)  # mark new ids by a large offset for now
            extra_v.append(v)
            extra_g.append(g)
            extra_t.append(t)
            labels.append(np.full(len(v), f"cap_{side}"))
            n_new += len(v)
    remap = -np.ones(len(kit.neutral), np.int64)
    remap[used] = np.arange(len(used))
    tris = remap[tris]
    verts, gen = x[used], kit.neutral[used]
    dsrc = deltas[:, used]
    label = np.array(["skin" if kit.part_names[p] in SKIN_PARTS else kit.part_names[p] for p in kit.part[used]],
                     dtype=object)
    kit_vertex = used.copy()
    if extra_v:
        ev = np.concatenate(extra_v)
        et = np.concatenate(extra_t)
        et = np.where(et >= 10 ** 9, et - 10 ** 9 + len(used), remap[np.minimum(et, len(remap) - 1)])
        verts = np.concatenate([verts, ev])
        gen = np.concatenate([gen, np.concatenate(extra_g)])
        # the caps lie on the eyeballs, which no ICT key moves (the kit's eyeLook keys move the lids only)
        dsrc = np.concatenate([dsrc, np.zeros((len(names), len(ev), 3), np.float32)], axis=1)
        label = np.concatenate([label, np.concatenate(labels).astype(object)])
        kit_vertex = np.concatenate([kit_vertex, -np.ones(len(ev), np.int64)])
        tris = np.concatenate([tris, et])
    return Source(verts, tris, gen, dsrc, names, label.astype(str), kit_vertex, x)


# ---------------------------------------------------------------------------------------------------------------
# remeshing and the closest-point truth


def remesh(vertices: np.ndarray, triangles: np.ndarray, target_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Another topology of the same surface: Loop subdivision (at least once, to ≥ 1.5× the target), then edge collapses
    (libigl's qslim: quadric error, optimal placement) to about `target_vertices`. Quadric placement keeps
    the lids' shape: ICT's own blink leaves 8–12 % of the lid gap on these heads (shortest-edge collapse: 16–40 %)."""
    import igl

    v, f = np.asarray(vertices, np.float64), np.asarray(triangles, np.int64)
    levels = 1  # at least one: decimation alone keeps half the source vertices where they were
    while len(v) * 4 ** levels < 1.5 * target_vertices:
        levels += 1
    v, f = igl.loop(v, f, levels)
    ratio = len(f) / max(len(v), 1)
    u, g, _, _ = igl.qslim(v, f, int(round(target_vertices * ratio)))
    used = np.unique(g)
    remap = -np.ones(len(u), np.int64)
    remap[used] = np.arange(len(used))
    g = remap[g]
    area = 0.5 * np.linalg.norm(np.cross(u[used][g[:, 1]] - u[used][g[:, 0]], u[used][g[:, 2]] - u[used][g[:, 0]]),
                                axis=1)
    return u[used], g[area > 0]


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (V, 3)."""
    v = np.asarray(vertices, np.float64)
    fn = np.cross(v[triangles[:, 1]] - v[triangles[:, 0]], v[triangles[:, 2]] - v[triangles[:, 0]])
    vn = np.zeros_like(v)
    for c in range(3):
        np.add.at(vn, triangles[:, c], fn)
    return vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-30)


def closest_points(points: np.ndarray, normals: np.ndarray, vertices: np.ndarray, triangles: np.ndarray,
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(face (N,), barycentrics (N, 3)) of each point's closest point on the mesh, on a triangle facing the same
    way as the point's normal (cos > 0.2) where one lies within 2 cm: a lower-lip point never lands on the upper
    lip, nor a lid point on the eyeball behind it."""
    import igl
    from scipy.spatial import cKDTree

    p = np.ascontiguousarray(points, np.float64)
    v = np.ascontiguousarray(vertices, np.float64)
    f = np.ascontiguousarray(triangles, np.int64)
    _, face, closest = igl.point_mesh_squared_distance(p, v, f)
    face = np.asarray(face, np.int64).copy()
    closest = np.asarray(closest, np.float64).copy()
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-30)
    bad = np.flatnonzero((fn[face] * normals).sum(1) < _FACING_COS)
    if len(bad):
        tree = cKDTree(v[f].mean(axis=1))
        for i, cand in zip(bad, tree.query_ball_point(p[bad], r=2.0)):
            cand = np.asarray(cand, np.int64)
            cand = cand[(fn[cand] @ normals[i]) >= _FACING_COS]
            if len(cand):
                _, j, c = igl.point_mesh_squared_distance(p[i:i + 1], v, f[cand])
                face[i] = cand[int(np.asarray(j).reshape(-1)[0])]
                closest[i] = np.asarray(c).reshape(3)
    bary = barycentrics_on(closest, v, f[face])
    return face, bary


def barycentrics_on(points: np.ndarray, vertices: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Barycentrics (N, 3) of points lying on their triangles tri (N, 3 vertex ids), clamped into the triangle."""
    import igl

    v = np.ascontiguousarray(vertices, np.float64)
    w = igl.barycentric_coordinates(np.ascontiguousarray(points, np.float64), np.ascontiguousarray(v[tri[:, 0]]),
                                    np.ascontiguousarray(v[tri[:, 1]]), np.ascontiguousarray(v[tri[:, 2]]))
    w = np.clip(np.nan_to_num(np.asarray(w, np.float64), nan=1.0 / 3.0), 0.0, 1.0)
    return w / np.maximum(w.sum(axis=1, keepdims=True), 1e-30)


def interpolate(values: np.ndarray, tri: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """values (…, Vs, C) at points given by (triangle vertex ids (N, 3), barycentrics (N, 3)) -> (…, N, C)."""
    return (values[..., tri[:, 0], :] * bary[:, 0, None] + values[..., tri[:, 1], :] * bary[:, 1, None]
            + values[..., tri[:, 2], :] * bary[:, 2, None])


# ---------------------------------------------------------------------------------------------------------------
# the pose and the character


def pose(spec: CharacterSpec) -> tuple[float, np.ndarray, np.ndarray]:
    """(units per cm, rotation (3, 3), translation (3,)): x_char = s R x_kit + t."""
    if spec.unit not in UNITS_PER_CM:
        raise ValueError(f"unit must be one of {sorted(UNITS_PER_CM)}, got {spec.unit!r}")
    yaw = np.radians(spec.yaw_deg)
    r_yaw = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
    if spec.up == "y":
        r_up = np.eye(3)
    elif spec.up == "z":
        r_up = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # (x, y, z) -> (x, -z, y): Z up, facing -Y
    else:
        raise ValueError(f"up must be 'y' or 'z', got {spec.up!r}")
    return UNITS_PER_CM[spec.unit], r_up @ r_yaw, np.asarray(spec.offset, np.float64)


_REMESHED: dict[tuple, tuple] = {}


def build_character(kit: Kit, spec: CharacterSpec) -> Character:
    """The character `spec` describes, with the true offset of each ARKit key the kit has at each vertex."""
    src = make_source(kit, spec.coefficients(len(kit.identities)), spec.eyes)
    if spec.target_vertices is None:
        verts, tris = src.vertices, src.triangles
        face = np.zeros(len(verts), np.int64)
        tri = np.stack([np.arange(len(verts))] * 3, 1)
        bary = np.tile([1.0, 0.0, 0.0], (len(verts), 1))
    else:
        key = (spec.coefficients(len(kit.identities)).tobytes(), spec.eyes, spec.target_vertices)
        if key not in _REMESHED:  # the same person and topology in another unit or pose: remeshed once
            verts, tris = remesh(src.vertices, src.triangles, spec.target_vertices)
            face, bary = closest_points(verts, vertex_normals(verts, tris), src.vertices, src.triangles)
            if len(_REMESHED) >= 8:
                _REMESHED.pop(next(iter(_REMESHED)))
            _REMESHED[key] = verts, tris, face, bary
        verts, tris, face, bary = _REMESHED[key]
        tri = src.triangles[face]
    true_kit = interpolate(src.deltas, tri, bary)  # (K, V, 3) cm, kit frame
    generic = interpolate(src.generic[None], tri, bary)[0]
    nearest = tri[np.arange(len(tri)), np.argmax(bary, axis=1)]
    s, rot, t = pose(spec)
    ch = Character(
        spec=spec,
        vertices=(s * verts @ rot.T + t).astype(np.float32),
        triangles=tris.astype(np.int64),
        names=src.names,
        true_deltas=(s * true_kit @ rot.T).astype(np.float32),
        scale=s, rotation=rot, translation=t, mm_per_unit=MM_PER_UNIT[spec.unit],
        generic=generic, label=src.label[nearest], src_vertex=src.kit_vertex[nearest],
    )
    ch.regions = regions(kit, ch)
    ch.eye_centre, ch.mouth = landmarks(kit, src.identity)
    turn_eyeballs(ch)
    return ch


def _rotation(axis, degrees: float) -> np.ndarray:
    k = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    a = np.radians(degrees)
    return np.eye(3) + np.sin(a) * kx + (1 - np.cos(a)) * (kx @ kx)


def turn_eyeballs(ch: Character) -> None:
    """On separate eyeball shells, each eyeLook key's truth is the eyeball turned about its own centre (the
    shell's least-squares sphere) by EYE_LOOK_DEG: up, down, in (to the nose), out."""
    rest = ch.to_kit_frame(ch.vertices)
    for name, (side, axis, sign) in EYE_LOOKS.items():
        ball = np.flatnonzero(ch.label == f"eyeball_{side}")
        if name not in ch.names or len(ball) < 4:
            continue
        centre, _ = _sphere(rest[ball])
        p = rest[ball] - centre
        d_kit = p @ _rotation(axis, sign * EYE_LOOK_DEG).T - p
        ch.true_deltas[ch.names.index(name), ball] = (ch.scale * d_kit @ ch.rotation.T).astype(np.float32)


def landmarks(kit: Kit, x: np.ndarray) -> tuple[dict[str, np.ndarray], tuple[float, float, float]]:
    """The eyeballs' centres and the mouth's (left x, right x, y) of the kit's head with positions x (cm)."""
    eyes = {s: x[kit.part == kit.part_id(f"eyeball_{s}")].mean(axis=0) for s in ("left", "right")}
    lip = x[mouth_opening(kit)]
    return eyes, (float(lip[:, 0].min()), float(lip[:, 0].max()), float(lip[:, 1].mean()))


def regions(kit: Kit, ch: Character) -> dict[str, np.ndarray]:
    """Vertex ids of the regions the metrics read, drawn on the generic head (identity-free):

    lid_upper_left/right, lid_lower_left/right: the character vertices nearest the kit's lid-margin vertices,
      in margin order (left = +x, the character's own left);
    lip_upper/lip_lower: the same for the inner lip margin;
    forehead: skin 2.5–6 cm above the eyes' centres, within 5 cm of the mid-line, in front of the eyes;
    eye_left/eye_right: skin and caps within 2.5 cm of each eyeball's centre.
    """
    from scipy.spatial import cKDTree

    skinlike = np.isin(ch.label, ["skin"])
    ids = np.flatnonzero(skinlike)
    tree = cKDTree(ch.generic[ids])
    out: dict[str, np.ndarray] = {}
    for side, loop in eye_openings(kit).items():
        up, low = split_arcs(kit.neutral, loop)
        out[f"lid_upper_{side}"] = ids[tree.query(kit.neutral[up])[1]]
        out[f"lid_lower_{side}"] = ids[tree.query(kit.neutral[low])[1]]
    up, low = split_arcs(kit.neutral, mouth_opening(kit))
    out["lip_upper"] = ids[tree.query(kit.neutral[up])[1]]
    out["lip_lower"] = ids[tree.query(kit.neutral[low])[1]]
    g = ch.generic
    eyes = {s: kit.neutral[kit.part == kit.part_id(f"eyeball_{s}")].mean(axis=0) for s in ("left", "right")}
    eye_y = 0.5 * (eyes["left"][1] + eyes["right"][1])
    eye_z = 0.5 * (eyes["left"][2] + eyes["right"][2])
    out["forehead"] = np.flatnonzero(skinlike & (g[:, 1] > eye_y + 2.5) & (g[:, 1] < eye_y + 6.0)
                                     & (np.abs(g[:, 0]) < 5.0) & (g[:, 2] > eye_z))
    near = skinlike | np.char.startswith(ch.label.astype(str), "cap_")
    for s, c in eyes.items():
        out[f"eye_{s}"] = np.flatnonzero(near & (np.linalg.norm(g - c, axis=1) < 2.5))
    return out


# ---------------------------------------------------------------------------------------------------------------
# the standard set


_VARIANTS = (
    # (target vertices, eyes, unit, up, yaw°, offset in the unit)
    (30_000, "holes", "cm", "y", 0.0, (0.0, 0.0, 0.0)),
    (5_000, "fused", "mm", "z", 0.0, (0.0, 0.0, 1500.0)),
    (30_000, "shells", "m", "y", 25.0, (0.3, 1.6, -0.2)),
    (100_000, "fused", "inch", "z", -30.0, (2.0, -3.0, 60.0)),
    (5_000, "holes", "mm", "y", 40.0, (-120.0, 80.0, 0.0)),
    (30_000, "fused", "cm", "y", -15.0, (5.0, 160.0, 3.0)),
    (100_000, "shells", "mm", "z", 10.0, (0.0, 0.0, 0.0)),
    (5_000, "shells", "m", "z", -20.0, (0.0, 0.0, 1.7)),
)


def standard_specs(count: int, seed: int = 0) -> list[CharacterSpec]:
    """`count` characters cycling through sizes (5k/30k/100k), eyes (holes/fused/shells), units (cm, mm, m,
    inch) and poses (Y/Z up, turned, moved); identities drawn from seed + i."""
    out = []
    for i in range(count):
        n, eyes, unit, up, yaw, off = _VARIANTS[i % len(_VARIANTS)]
        out.append(CharacterSpec(f"c{i}_{n // 1000}k_{eyes}_{unit}_{up}up", seed=seed + i, target_vertices=n,
                                 eyes=eyes, unit=unit, up=up, yaw_deg=yaw, offset=off))
    return out

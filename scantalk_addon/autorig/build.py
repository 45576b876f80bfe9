"""`make_rig`: a mesh in, ARKit expression keys on its own vertices out (the room's one entry point).

Stages (docs/auto-rig.md): the inner shells (mesh/shells.py) and the head fit place the mesh in the network's
space, as `animate --align auto` does; the template's skin is registered onto the mesh's skin (register.py,
on a proxy above PROXY_ABOVE vertices); each expression is carried to every vertex (transfer.py); eyeballs
turn (eyes.py) and lower teeth follow the jaw (jaw.py); the offsets go back to the mesh's own frame and units,
times the region's weights, and a key's folded faces are hinged back (unfold.py). Nothing is returned half
made: a cancel or a refusal raises before the result.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from ..align.alignment import Similarity, closed_mouth_lip_line, resolve_alignment
from ..errors import AlignmentError, CancelledError, RegionError
from ..mesh.geometry import face_cross, vertex_normals
from ..mesh.meshio import validate_mesh
from ..mesh.proxy import build_proxy
from ..mesh.region import region_weights
from ..mesh.shells import find_inner_shells, find_shells, shell_count
from ..solve.names import ARKIT_NAMES
from . import eyes, fused, jaw
from .margins import boundary_segments
from .register import register
from .template import load_template
from .transfer import transfer_matrix
from .unfold import TemplateGate, Unfold

#: a mesh skin with more vertices than this is registered through a proxy of PROXY_SIZE vertices
PROXY_ABOVE = 60_000
PROXY_SIZE = 30_000
#: a key moves a vertex when it moves it by more than this share of the head's size (for "the region holds
#: no face": 1e-4 of the network's metres is 0.1 mm)
MOVES_M = 1e-4
#: the registration pulls the template onto the mesh's skin within this distance of the placed template
#: (metres): shoulders, hair and a body beyond it are left out
NEAR_TEMPLATE_M = 0.04
#: the face, for that check: what some key moves by more than this (metres; jawOpen moves the neck 1.6 mm)
FACE_MOVES_M = 0.002
#: a region vertex this near (metres, network space) the placed template's moving part counts as on the face
REGION_NEAR_M = 0.02


@dataclass
class MadeRig:
    neutral: np.ndarray  # (V, 3) float32: the input vertices exactly (order, units, coordinates)
    names: tuple[str, ...]  # ARKit-52 names made (Apple's spelling)
    deltas: np.ndarray  # (K, V, 3) float32 offsets in the mesh's own units and coordinates
    not_made: dict[str, str] = field(default_factory=dict)  # ARKit name -> why not made
    warnings: list[str] = field(default_factory=list)
    report: dict = field(default_factory=dict)  # placement, registration residual (mm), stage timings (s), ...


class _Stages:
    def __init__(self, progress: Callable[[float, str], None] | None, should_stop: Callable[[], bool] | None) -> None:
        self.progress, self.should_stop = progress, should_stop
        self.timings: dict[str, float] = {}
        self._t = time.perf_counter()
        self._name: str | None = None

    def check(self) -> None:
        if self.should_stop is not None and self.should_stop():
            raise CancelledError("making the rig was cancelled; no keys were made")

    def begin(self, name: str, at: float) -> None:
        self.check()
        now = time.perf_counter()
        if self._name is not None:
            self.timings[self._name] = now - self._t
        self._name, self._t = name, now
        if self.progress is not None:
            self.progress(at, name)

    def end(self) -> None:
        self.begin("done", 1.0)
        self.timings.pop("done", None)


def _inside_out(net: np.ndarray, f: np.ndarray) -> bool:
    """True when the skin's faces are wound so that their normals point into the head (area-weighted)."""
    cross = face_cross(net, f)
    centre = net[np.unique(f)].mean(axis=0)
    return float((cross * (net[f].mean(axis=1) - centre)).sum()) < 0.0


def _place(align, v: np.ndarray, f: np.ndarray, fit_mask: np.ndarray | None, weights: np.ndarray | None):
    """The head fit on the whole mesh (the region limits the keys, not the fit: a lower-face region alone is
    no head); where the whole mesh cannot be placed and a region is given (a head on a body), on the region."""
    try:
        return resolve_alignment(align, v, f, fit_mask)
    except AlignmentError as whole:
        if weights is None:
            raise
        refused = whole
    try:
        return resolve_alignment(align, v, f, weights if fit_mask is None else fit_mask * weights)
    except AlignmentError:
        raise refused from None


def _check_region_holds_face(net: np.ndarray, weights: np.ndarray, template) -> None:
    """RegionError before any registration when no vertex of the region lies near the part of the placed template
    that the keys move (the face: brows to chin)."""
    moving = np.flatnonzero(np.abs(template.deltas).max(axis=(0, 2)) > FACE_MOVES_M)
    distance, _ = cKDTree(template.vertices[moving]).query(net[weights > 0], distance_upper_bound=REGION_NEAR_M)
    if not np.isfinite(distance).any():
        raise RegionError("the region holds no part of the face the keys move (brows, eyes, cheeks, nose, mouth, "
                          "jaw); paint or select the face, or give no region")


def make_rig(vertices: np.ndarray, triangles: np.ndarray, *, align: str | Similarity = "auto",
             region: np.ndarray | None = None, progress: Callable[[float, str], None] | None = None,
             should_stop: Callable[[], bool] | None = None) -> MadeRig:
    """ARKit keys for the mesh (vertices (V, 3), triangles (F, 3)) in its own units and coordinates.

    `align`: what `resolve_alignment` takes ("auto", "none", "blender", a T.json path, a Similarity).
    `region`: (V,) weights in [0, 1] (or indices / a mask, as region_weights reads them): keys are scaled by
    them, zero outside. Raises AlignmentError for a mesh that is no head (the head fit's reason), RegionError
    for a region that holds no face, CancelledError when `should_stop()` turns True.
    """
    stages = _Stages(progress, should_stop)
    stages.begin("shells", 0.0)
    t_start = time.perf_counter()
    mesh = validate_mesh(vertices, triangles)
    v, f = mesh.vertices, mesh.triangles
    n_v = len(v)
    weights = None if region is None else region_weights(region, n_v)
    template = load_template()
    shells = find_inner_shells(v, f)
    if shells is None and shell_count(f, n_v) > 1:  # a skin with only eyeballs beside it (FLAME): name them
        shells = find_shells(v, f)
    if shells is None:
        shell_of_vertex = np.zeros(n_v, dtype=np.int64)
        kinds: tuple[str, ...] = ("skin",)
        inner = np.zeros(n_v, dtype=bool)
        fit_mask = None
    else:
        shell_of_vertex, kinds, inner = shells.shell_of_vertex, shells.kinds, shells.inner
        fit_mask = shells.fit_mask.astype(np.float64)
    eyeball_shells = [s for s, k in enumerate(kinds) if k == "eyeball"]
    hidden_shells = [s for s, k in enumerate(kinds) if k == "hidden"]
    used = np.zeros(n_v, dtype=bool)
    used[f.reshape(-1)] = True

    stages.begin("head fit", 0.05)
    transform, fit = _place(align, v, f, fit_mask, weights)
    warnings: list[str] = list(fit.warnings) if fit is not None else []
    net = transform.to_network(v)
    lip_line = closed_mouth_lip_line(net, f)
    if lip_line is not None:
        warnings.append(
            "the mouth looks closed (no opening between the lips, paper §4.4): the keys are made anyway, but "
            f"jawOpen stretches the lips instead of parting them; cut a slit along the {len(lip_line)} lip-line "
            "vertices to let the mouth open")

    if weights is not None:
        _check_region_holds_face(net, weights, template)

    stages.begin("registration", 0.15)
    eyeball = np.isin(shell_of_vertex, eyeball_shells)
    hidden = np.isin(shell_of_vertex, hidden_shells)
    # the skin with its hidden patches (the lips' inner sides: the template has them too); no inner shells
    inner_shell = np.isin(shell_of_vertex, [s for s, k in enumerate(kinds) if k in ("hidden", "strip")])
    on_skin = used & ~inner_shell & ~eyeball
    on_skin &= cKDTree(template.vertices).query(net, distance_upper_bound=NEAR_TEMPLATE_M)[0] < np.inf
    sf = f[on_skin[f].all(axis=1)]
    normals = vertex_normals(net, f)
    if _inside_out(net, sf):  # wound inwards: the pairs' normal checks need the skin's outward normals
        sf, normals = sf[:, ::-1], -normals
    reg_v, reg_f = net, sf
    skin_faces = f[np.isin(shell_of_vertex[f[:, 0]], [s for s, k in enumerate(kinds) if k == "skin"])]
    boundary = boundary_segments(skin_faces)  # the skin's own edges, not the cut round its inner patches
    boundary = boundary[on_skin[boundary].all(axis=1)]
    outer = ~inner
    proxy_vertices = None
    if len(np.unique(sf)) > PROXY_ABOVE:
        keep = np.unique(sf)
        remap = np.full(n_v, -1, dtype=np.int64)
        remap[keep] = np.arange(len(keep))
        px = build_proxy(net[keep], remap[sf], PROXY_SIZE)
        reg_v, reg_f = px.vertices, px.triangles
        boundary = None  # a proxy's boundary is its own (a scan that large rarely has clean open lids)
        outer = None
        proxy_vertices = len(px.vertices)
    reg = register(template, reg_v, reg_f, boundary, outer, should_stop=should_stop,
                   progress=None if progress is None else (lambda x: progress(0.15 + 0.6 * x, "registration")))

    stages.begin("transfer", 0.75)
    carried = used & ~eyeball & ~hidden  # the skin, its inner patches and the strips (lashes) take the skin keys
    idx = np.flatnonzero(carried)
    skin_shell = np.isin(shell_of_vertex[idx], [s for s, k in enumerate(kinds) if k == "skin"])
    facing = np.where(skin_shell[:, None], normals[idx], np.nan)  # strips: no facing check
    m, dist, carried_from = transfer_matrix(net[idx], reg.vertices, template.triangles, facing)
    scale_w = np.ones(n_v) if weights is None else weights
    to_mesh = transform.rotation / transform.scale  # network-frame offset d (row) -> mesh frame: d @ R / s

    cap = np.zeros(0, dtype=np.int64)
    if not eyeball_shells:  # eyeballs of their own: the opening shows them, no skin closes it
        eye_shift = np.stack([(reg.vertices - template.vertices)[loop].mean(axis=0) for loop in template.lid_loops])
        off = idx[skin_shell & (dist > fused.CAP_OFF_TEMPLATE_M)]  # a holes mesh's lids lie on the template
        cap = fused.cap_vertices(net, normals, off, template.lid_loops, reg.vertices,
                                 template.eye_centre + eye_shift)
    fill = fused.CapFill(f, n_v, cap) if len(cap) else None

    shift = (reg.vertices - template.vertices)[template.part == 2].mean(axis=0)  # the mouth's registration shift
    hidden_idx = np.flatnonzero(hidden & used)
    lower_idx = hidden_idx
    if len(hidden_idx):
        local = np.full(n_v, -1, dtype=np.int64)
        local[hidden_idx] = np.arange(len(hidden_idx))
        inner_faces = local[f[(local[f] >= 0).all(axis=1)]]
        lower_idx = hidden_idx[jaw.lower_vertices(net[hidden_idx], template, shift, inner_faces,
                                                  pieces=shell_of_vertex[hidden_idx])]
    jaw_k = set(jaw.jaw_keys(template))
    eye_groups = eyes.eyeball_groups(net, shell_of_vertex, eyeball_shells) if eyeball_shells else []

    # folded faces are hinged back key by key (unfold.py), where the template's own key does not turn them
    source = np.full(n_v, -1, dtype=np.int64)
    source[idx] = carried_from
    gate = TemplateGate(f, source, template.vertices, template.triangles)
    unfold = Unfold(v, f, movable=None if weights is None else weights > 0)

    names = [n for n in ARKIT_NAMES if n in template.names]
    not_made: dict[str, str] = {}
    if "tongueOut" not in template.names:
        not_made["tongueOut"] = ("the ICT template has no tongueOut shape, and no separate tongue shell is "
                                 "turned out by this version; the key is left for a sculpt")
    deltas = np.zeros((len(names), n_v, 3), dtype=np.float32)
    moves_any = False
    for out_k, name in enumerate(names):
        stages.check()
        k = template.names.index(name)
        d = np.zeros((n_v, 3))
        template_offsets = template.deltas[k].astype(np.float64)
        d[idx] = m @ template_offsets
        if fill is not None:
            fill(d)
        if k in jaw_k and len(lower_idx):
            d[lower_idx] = jaw.jaw_delta(template, k, net[lower_idx], shift)
        if name in eyes.LOOK_KEYS and eye_groups:
            eye_idx, centre = eye_groups[eyes.LOOK_KEYS[name][0]]
            if len(eye_idx):
                d[eye_idx] = eyes.look_delta(name, net[eye_idx], centre)
        d *= scale_w[:, None]
        d = unfold(d @ to_mesh, functools.partial(gate.limits, template_offsets))
        deltas[out_k] = d.astype(np.float32)
        moves_any = moves_any or bool(np.linalg.norm(d, axis=1).max(initial=0.0) * transform.scale > MOVES_M)
        if progress is not None:
            progress(0.75 + 0.25 * (out_k + 1) / len(names), "transfer")
    if weights is not None and not moves_any:
        raise RegionError("the region holds no part of the face the keys move (brows, eyes, cheeks, nose, mouth, "
                          "jaw); paint or select the face, or give no region")
    stages.end()

    report = dict(
        placement=None if fit is None else dict(confidence=float(fit.confidence), matrix=transform.matrix.tolist()),
        scale=float(transform.scale), registration_residual_mm=reg.residual_mm,
        registration_vertices=len(reg_v) if proxy_vertices is None else proxy_vertices, proxy_vertices=proxy_vertices,
        far_vertices=int((dist > 0.015).sum()), eyeballs=len(eye_groups) and sum(1 for g in eye_groups if len(g[0])),
        jaw_shells=len(np.unique(shell_of_vertex[lower_idx])), jaw_vertices=len(lower_idx),
        fused_eye_vertices=len(cap), folded_faces=dict(unfold.stats), timings=stages.timings,
        total_s=time.perf_counter() - t_start,
        left_out=None if shells is None else shells.describe(),
    )
    return MadeRig(neutral=np.asarray(vertices, dtype=np.float32).copy(), names=tuple(names), deltas=deltas,
                   not_made=not_made, warnings=warnings, report=report)

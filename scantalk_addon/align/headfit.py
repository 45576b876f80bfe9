"""Automatic alignment: estimate the similarity that puts a head mesh into the network's training space.

How (docs/alignment.md has the details, the measured accuracy and the failure cases):
1. Area-weighted centre and RMS radius give a coarse scale, so that everything after works in
   roughly metres; points are sampled by surface area, so mesh density does not bias anything.
2. Left/right symmetry planes: the best of many candidate normals (principal axes and directions
   around them) by how well the mirrored surface lands on itself, refined by pairing mirror points.
   Up to three are kept (a face-only mask is nearly as symmetric top/bottom).
3. Within each plane every facing (both normal signs x 16 angles) x 3 start scales starts an ICP
   of FACE_POINTS_M (51 points of the face measured on the training heads) onto the surface, with
   a free scale; positions and normals are matched together, so a face point never lands on the
   back of the head. Each plane is also tried tilted 12 degrees four ways (a mirror plane found off
   the face's, as on a bust, leaves no start the ICP can turn upright). The best starts go on.
4. The unit: rigid fits at each real unit's scale (m, dm, cm, mm, inch, ft) near the estimate
   compete; the best is exact. A mesh no unit fits keeps the estimated scale, with a warning.
   The training space holds three datasets' placements (VOCASET/FLAME, BIWI, Multiface, 1-2 cm and
   5-10 degrees apart): the mesh's surface area at each unit says whose kind it is (a face-only mask:
   BIWI; a head with shoulders: Multiface; else FLAME), and that dataset's reference is fitted.
5. The best three distinct poses are refined by point-to-plane ICP on the dense face; then the
   face's own mirror plane (a point-to-plane ICP of the surface onto its mirror image) is made
   exactly x = 0, which fixes yaw, roll and the sideways shift, and pitch with the shift in y and z
   is refitted alone to the dataset's reference. The poses are judged by the residual plus the reverse check (the surface's
   front against the reference's depth map); the winner's residuals, the symmetry and the margin
   to a rival pose turned far from it (upside down) give the confidence.
6. A fit in metres within IDENTITY_TOL_M of the identity is the identity (an aligned head stays put).
7. Where no dataset's reference places the mesh confidently, steps 3-6 run again with CHARACTER (the
   face of thanos, the sculpted character the ScanTalk examples place in the training space) in every
   stage; a confident fit there is used, with a warning. Human heads never reach this step.

Every step is equivariant under similarity transforms of the input (no absolute thresholds before
the unit is known, search directions in the mesh's own principal frame, random samples drawn by
vertex index with a fixed seed), so a moved copy of a head gets exactly the placement of the head
itself. Numpy only: the add-on calls this in Blender's own process.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import AlignmentError
from .similarity import Similarity
from .reference import _CELL_M, _CELLS_X, _CELLS_Y, CHARACTER, REFERENCES, Reference
from .surface import (_HAND_ALIGN, _REFINE_NORMAL_W, _Surface, _kabsch_batch, _nearest, _onto_mirror_plane, _tilts,
                      _trimmed_mean)

#: below this confidence fit_head refuses the mesh
CONFIDENCE_THRESHOLD: float = 0.3


#: metres per unit, for snapping an estimated scale to the unit the mesh was modelled in
UNITS_M: dict[str, float] = {"m": 1.0, "dm": 0.1, "cm": 0.01, "mm": 0.001, "inch": 0.0254, "ft": 0.3048}


#: an estimated scale within this relative distance of a unit is that unit (heads vary ~±10 % in size)
SNAP_REL_TOL = 0.3


#: a fit in metres that moves no point of its dataset's reference more than this is the identity: the
#: datasets' placements differ by that much (with FLAME's reference alone Multiface's points moved 24 mm),
#: so a head that close sits in one of them, already aligned, and is left exactly where it is (fitted as
#: they stand the points move 1.9 mm for FLAME, 2.5 VOCASET, 2.1 BIWI, 4.5 Multiface)
IDENTITY_TOL_M = 0.03


#: weight of a normal mismatch in the nearest-point search, metres per unit of normal difference: a
#: point on the back of the head (normal opposite to the face's) is 4 cm "further" than its position says
_NORMAL_W = 0.02




#: the confidence falls linearly to 0 as the best pose turned > 60 degrees from the winner scores within
#: this fraction of it
_AMBIGUOUS_MARGIN = 0.25


_N_DENSE = 30000  # vertices near the face for the final refinement




_TILT_ANGLES = 8  # in-plane orientations tried per sign of a tilted plane (a divisor of 180 degrees)


_ANGLES = 16  # in-plane orientations tried per normal sign


_START_SCALES = np.array([0.7, 1.0, 1.4])  # times the coarse scale from the RMS radius


@dataclass(frozen=True)
class HeadFit:
    """The result of fitting: the transform, how sure the fit is, and what the user should know."""

    transform: Similarity
    confidence: float
    warnings: tuple[str, ...] = ()
    #: whose placement won: "flame" (VOCASET/FLAME), "biwi", "multiface" (see REFERENCES) or "character" (CHARACTER); not in the JSON
    reference: str = "flame"

    def to_json(self) -> dict:
        return {
            "matrix": [[float(x) for x in row] for row in self.transform.matrix],
            "scale": self.transform.scale,
            "confidence": float(self.confidence),
            "warnings": list(self.warnings),
        }


def snap_scale(scale: float, rel_tol: float = SNAP_REL_TOL) -> tuple[float, str | None]:
    """The nearest real unit's scale when within rel_tol of it (then exact), else the estimate itself."""
    name, unit = min(UNITS_M.items(), key=lambda kv: abs(np.log(scale / kv[1])))
    if abs(np.log(scale / unit)) <= np.log1p(rel_tol):
        return unit, name
    return scale, None


def _hypotheses(x: np.ndarray, normal: np.ndarray, offset: float, ref_nose: np.ndarray,
                angles: int = _ANGLES) -> tuple[np.ndarray, np.ndarray]:
    """Initial (R, t) (H, 3, 3), (H, 3) for every facing within the symmetry plane: nose on the reference nose.

    The in-plane start direction is the principal axis most in the plane (its sign does not matter:
    the angles step by a divisor of 180 degrees), so the set of starts moves with the mesh."""
    rots, trans = [], []
    near = np.abs(x @ normal - offset) <= 0.01
    profile = x[near] if near.sum() >= 5 else x
    _, axes = np.linalg.eigh(x.T @ x)
    for sign in (1.0, -1.0):
        ex = sign * normal
        a0 = axes[:, int(np.argmin(np.abs(axes.T @ ex)))]
        e1 = a0 - (a0 @ ex) * ex
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(ex, e1)
        for a in np.arange(angles) * (2 * np.pi / angles):
            up = np.cos(a) * e1 + np.sin(a) * e2
            fwd = np.cross(ex, up)
            r = np.stack([ex, up, fwd])  # rows: where the training x, y, z axes point in the input
            nose = profile[np.argmax(profile @ fwd)]
            rots.append(r)
            trans.append(ref_nose - r @ nose)
    return np.array(rots), np.array(trans)


def _match(gx: np.ndarray, gn: np.ndarray, x: np.ndarray, xn: np.ndarray,
           weight: float = _NORMAL_W) -> tuple[np.ndarray, np.ndarray]:
    """Nearest surface point to each reference point, position and normal together (see _NORMAL_W)."""
    shape = gx.shape[:-1]
    aug_g = np.concatenate([gx, weight * gn], axis=-1).reshape(-1, 6)
    i, _ = _nearest(aug_g, np.concatenate([x, weight * xn], axis=1), np.float32 if gx.ndim == 3 else np.float64)
    i = i.reshape(shape)
    return i, np.linalg.norm(x[i] - gx, axis=-1)


def _icp_batch(x: np.ndarray, xn: np.ndarray, rots: np.ndarray, trans: np.ndarray, scales: np.ndarray, iters: int,
               with_scale: bool, ref: Reference | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Refine (s, R, t) so that s R x + t puts the surface points x (unit normals xn) on a reference's
    points (FLAME's by default)."""
    ref = ref or REFERENCES[0]
    g, g_normals = ref.points, ref.normals
    for _ in range(iters):
        # reference points in the input's frame: x = R^T (g - t) / s; their normals R^T n
        gx = np.einsum("hji,hkj->hki", rots, g[None] - trans[:, None]) / scales[:, None, None]
        gn = np.einsum("hji,kj->hki", rots, g_normals)
        i, d = _match(gx, gn, x, xn)
        q = x[i]  # (H, K, 3) matched surface points
        w = (d <= np.quantile(d, 0.8, axis=1, keepdims=True)).astype(np.float64)
        if with_scale:
            s, r, t = _kabsch_batch(q, np.broadcast_to(g, q.shape), w, True)
            scales = np.clip(s, 0.45, 2.2)
            t = t + (s - scales)[:, None] * np.einsum("hij,hj->hi", r, (w[..., None] * q).sum(1) / w.sum(1, keepdims=True))
        else:  # rigid: fit R, t to the points at their fixed scale
            _, r, t = _kabsch_batch(q * scales[:, None, None], np.broadcast_to(g, q.shape), w, False)
        rots, trans = r, t
    gx = np.einsum("hji,hkj->hki", rots, g[None] - trans[:, None]) / scales[:, None, None]
    gn = np.einsum("hji,kj->hki", rots, g_normals)
    i, d = _match(gx, gn, x, xn)
    bad = 1.0 - np.einsum("hki,hki->hk", xn[i], gn)  # 0 when the normals agree, 2 when opposite
    score = _trimmed_mean(d * scales[:, None] + _NORMAL_W * bad, 0.8)
    return scales, rots, trans, score


#: the unknowns of a point-to-plane step: rotation about x, y, z, then translation along x, y, z
_ALL_DOF = np.arange(6)


#: once the mirror plane is x = 0: only pitch (rotation about x) and the shift in y and z are left
_PROFILE_DOF = np.array([0, 4, 5])


def _refine_point_to_plane(p: np.ndarray, nrm: np.ndarray, r: np.ndarray, t: np.ndarray,
                           iters: int = 12, dof: np.ndarray = _ALL_DOF,
                           ref: Reference | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rigid ICP, a reference's points (FLAME's by default) onto the dense surface p (metres, unit normals
    nrm); returns R, t, distances.

    dof: which of the six unknowns may move (the training-space axes; see _PROFILE_DOF)."""
    ref = ref or REFERENCES[0]
    g, g_normals, g_w = ref.points, ref.normals, ref.weights
    d = np.zeros(len(g))
    for _ in range(iters):
        gx = (g - t) @ r  # R^T (g - t)
        i, d = _match(gx, g_normals @ r, p, nrm, _REFINE_NORMAL_W)
        q, m = p[i] @ r.T + t, nrm[i] @ r.T  # matched points and normals in the training space
        keep = np.isfinite(d)  # no trimming: measured best on the training heads (trimming 20 % or 40 %, or
        # beyond 3 medians, let the fit lean on the face's most typical parts and tilt the rest by 2-6 degrees)
        sw = np.sqrt(g_w[keep])
        res = ((q - g) * m).sum(1)[keep] * sw
        a = np.concatenate([np.cross(q[keep], m[keep]), m[keep]], axis=1) * sw[:, None]
        step = np.zeros(6)
        step[dof] = np.linalg.lstsq(a[:, dof], -res, rcond=None)[0]
        w, tau = step[:3], step[3:]
        angle = np.linalg.norm(w)
        if angle > 1e-12:
            k = w / angle
            kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
            dr = np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx
        else:
            dr = np.eye(3)
        r, t = dr @ r, dr @ t + tau
        if angle < 1e-6 and np.linalg.norm(tau) < 1e-7:
            break
    gx = (g - t) @ r
    i, d = _match(gx, g_normals @ r, p, nrm, _REFINE_NORMAL_W)
    q, m = p[i] @ r.T + t, nrm[i] @ r.T
    return r, t, np.abs(((q - g) * m).sum(1))


def fit_head(vertices: np.ndarray, triangles: np.ndarray, weights: np.ndarray | None = None) -> HeadFit:
    """Estimate mesh -> training space; AlignmentError (saying how to align by hand) when unsure."""
    head = _Surface.of(vertices, triangles, weights)
    placed, warnings = _place(head)
    if placed.confidence < CONFIDENCE_THRESHOLD:
        # no dataset's face places it: a non-human head (thanos) may still fit the character reference,
        # searched for from the start (the search with FLAME's reference may keep only its upside-down
        # poses: thanos 5 % longer)
        character, character_warnings = _place(head, CHARACTER)
        if character.confidence >= CONFIDENCE_THRESHOLD:
            placed = character
            warnings = character_warnings + [
                "no training dataset's face fits this head: it is placed the way the ScanTalk examples place "
                "their sculpted character (thanos); check it with Show Alignment"]
    if placed.confidence < CONFIDENCE_THRESHOLD:
        # say when up and down could not be told apart: the artist then knows what to check
        margin = placed.margin
        ambiguous = (f"; it fits turned over about as well as it does this way up ({(margin - 1) * 100:.0f} % apart), "
                     "so its up and down cannot be told from its shape") if margin < 1 + _AMBIGUOUS_MARGIN else ""
        raise AlignmentError(
            f"cannot place the mesh as a head: confidence {placed.confidence:.2f} is below {CONFIDENCE_THRESHOLD} "
            f"(face fit residual {min(placed.residual * 1000, 999.0):.3g} mm){ambiguous}; {_HAND_ALIGN}"
        )
    return HeadFit(placed.transform, placed.confidence, tuple(warnings), placed.reference)


def _place(head: _Surface, fixed: Reference | None = None) -> tuple[_Placement, list[str]]:
    """Steps 3-6: the pose search, the unit, the refinement and the choice. With `fixed` every stage fits
    that reference; without, the search fits FLAME's and the unit and profile stages the reference of
    the dataset whose kind the mesh's area says (_dataset_reference)."""
    search_ref = fixed or REFERENCES[0]
    fit_pts, fit_nrm, planes, s0, area = head.fit_pts, head.fit_nrm, head.planes, head.s0, head.area
    nose = search_ref.nose
    hyps = [_hypotheses(fit_pts, n, off, nose) for _, n, off in planes]
    plane_of = np.repeat(np.arange(len(planes)), [len(h[0]) for h in hyps])
    rots, trans = np.concatenate([h[0] for h in hyps]), np.concatenate([h[1] for h in hyps])
    # the coarse scale is off by up to ~1.5x (a face-only mask, a head with shoulders): start from three
    scales = np.repeat(_START_SCALES, len(rots))
    rots, trans = np.tile(rots, (len(_START_SCALES), 1, 1)), np.tile(trans, (len(_START_SCALES), 1))
    trans = nose + (trans - nose) * scales[:, None]  # scale about the reference nose
    plane_of = np.tile(plane_of, len(_START_SCALES))
    # each plane also tilted four ways (fewer angles, the coarse scale only): a bust whose mirror plane
    # is found ~10-15 degrees off (decimated-max) has no start the ICP can turn to its upright pose
    tilt = [(j, _hypotheses(fit_pts, nt, off, nose, _TILT_ANGLES)) for j, (_, n, off) in enumerate(planes)
            for nt in _tilts(fit_pts, n)]
    if tilt:
        rots = np.concatenate([rots] + [h[0] for _, h in tilt])
        trans = np.concatenate([trans] + [h[1] for _, h in tilt])
        scales = np.concatenate([scales, np.ones(sum(len(h[0]) for _, h in tilt))])
        plane_of = np.concatenate([plane_of] + [np.full(len(h[0]), j) for j, h in tilt])
    # sparse points rank the starts only roughly (the true pose of FLAME came 9th of 288): keep many
    scales, rots, trans, score = _icp_batch(fit_pts[:1000], fit_nrm[:1000], rots, trans, scales, 5, True, search_ref)
    top = np.argsort(score)[:16]
    sym_res = planes[int(plane_of[top[0]])][0]
    scales, rots, trans, score = _icp_batch(fit_pts, fit_nrm, rots[top], trans[top], scales[top], 10, True, search_ref)
    keep = np.argsort(score)[:4]
    scales, rots, trans, score = scales[keep], rots[keep], trans[keep], score[keep]
    free_best = int(np.argmin(score))
    free_score = float(score[free_best])
    # the unit: rigid fits at each real unit's scale near the coarse one compete on the same points (the
    # free scale above is loose: 35 points on one side of the head pin it to only ~+-30 %)
    units = np.array([u for u in UNITS_M.values() if abs(np.log(u / s0)) <= np.log(2.5)])
    warnings: list[str] = []
    if len(units):
        k = len(scales)
        rel = np.repeat(units / s0, k)
        t_u = nose + (np.tile(trans, (len(units), 1)) - nose) * (rel / np.tile(scales, len(units)))[:, None]
        # each unit against the reference of the dataset whose kind the mesh's area at that unit is
        per_unit = [_icp_batch(fit_pts, fit_nrm, rots, t_u[j * k:(j + 1) * k], rel[j * k:(j + 1) * k], 15, False,
                               fixed or _dataset_reference(area * u**2)) for j, u in enumerate(units)]
        u_rots, u_trans, u_score = (np.concatenate([p[n] for p in per_unit]) for n in (1, 2, 3))
        b = int(np.argmin(u_score))
    if len(units) and u_score[b] <= 1.5 * free_score:
        order = np.argsort(u_score)
        cands = [(float(units[j // k]), u_rots[j], u_trans[j]) for j in order]
    else:
        cands = [(float(scales[j] * s0), rots[j], trans[j]) for j in np.argsort(score)]
        warnings.append(f"the mesh's size fits no standard unit (m, cm, mm, inch, ...): scaled by {cands[0][0]:.4g} "
                        "from its shape, so the head's size is a guess; check it with Show Alignment")
    # the best few distinct orientations are refined on the dense face; the smallest residual wins
    distinct: list[tuple[float, np.ndarray, np.ndarray]] = []
    for cand in cands:
        if all(np.trace(cand[1] @ other[1].T) < 1 + 2 * np.cos(np.radians(20)) for other in distinct):
            distinct.append(cand)
        if len(distinct) == 3:
            break
    results = [_refine(head, cand, fixed) for cand in distinct]
    return _judge(results, sym_res / s0), warnings


@dataclass(frozen=True)
class _Placement:
    """The winner among the refined poses of one reference kind, with what the confidence is made of."""

    transform: Similarity
    confidence: float
    margin: float  # the best rival turned > 60 degrees away, over the winner's score (inf: none)
    residual: float  # median point residual, metres
    reference: str


def _judge(results: list[tuple], symmetry_residual_unit: float) -> _Placement:
    """Pick the refined pose with the smallest residual; its confidence, the identity rule (step 6)."""
    scores = [float(np.median(res[3]) + np.median(res[4])) for res in results]
    best = int(np.argmin(scores))
    scale, r, t, dist, depth, ref = results[best]
    # a pose turned far from the winner that scores nearly as well: the fit cannot tell up from down
    # (thanos against FLAME's reference: upside down 10.0 vs upright 11.0 mm; the heads placed right have
    # no rival within 1.5x)
    rivals = [sc for res, sc in zip(results, scores) if np.trace(res[1] @ r.T) < 1 + 2 * np.cos(np.radians(60))]
    margin = min(rivals) / scores[best] if rivals else np.inf
    transform = Similarity.from_parts(scale, r, t)
    moved = np.linalg.norm(ref.points @ (scale * r).T + t - ref.points, axis=1).max()
    if scale == 1.0 and moved <= IDENTITY_TOL_M:
        transform = Similarity.identity()
    confidence = _confidence(dist, depth, symmetry_residual_unit * scale) * min(1.0, (margin - 1.0) / _AMBIGUOUS_MARGIN)
    return _Placement(transform, confidence, margin, float(np.median(dist)), ref.name)


def _refine(head: _Surface, cand: tuple[float, np.ndarray, np.ndarray], ref: Reference | None = None) -> tuple:
    """Refinement of one candidate on the face's vertices: (scale, R, t, residuals, depth, reference). A
    rigid point-to-plane fit of the reference points (`ref`, else FLAME's), then the face's own mirror
    plane made x = 0 (yaw, roll and the sideways shift from the whole surface), then pitch and the shift
    in y and z alone refitted (to `ref`, else the dataset's reference by the mesh's area).

    (Points sampled uniformly on the triangles instead were tried: 1.3 mm worse on FLAME, whose
    vertices are densest on the face, and no help on the coarse decimated-max bust.)"""
    v, normals, idx, c = head.v, head.normals, head.idx, head.c
    scale, r, t0 = cand
    # input v -> training: (scale / s0) R ((v - c) s0) + t0  =  scale R v + (t0 - scale R c)
    t = t0 - scale * (r @ c)
    placed = scale * v[idx] @ r.T + t
    face = idx[(np.abs(placed[:, 0]) < 0.12) & (placed[:, 1] > -0.14) & (placed[:, 1] < 0.12)
               & (placed[:, 2] > -0.03)]
    if len(face) < 20:
        face = idx
    if len(face) > _N_DENSE:
        face = np.sort(np.random.default_rng(7).choice(face, _N_DENSE, replace=False))
    r, t, dist = _refine_point_to_plane(scale * v[face], normals[face], r, t, ref=ref)
    r, t = _onto_mirror_plane(scale * v[face] @ r.T + t, normals[face] @ r.T, r, t)
    ref = ref or _dataset_reference(head.area * scale**2)
    r, t, dist = _refine_point_to_plane(scale * v[face], normals[face], r, t, dof=_PROFILE_DOF, ref=ref)
    depth = _depth_residuals(scale * v[face] @ r.T + t, ref)
    return scale, r, t, dist, depth, ref


#: the datasets' heads by surface area in the training space (m^2): the BIWI mask (face only) 0.042,
#: thanos (face and ears) 0.093, FLAME 0.181, VOCASET 0.195, Multiface (neck and shoulders) 0.264; the
#: real scans igl_face 0.185, decimated-max 0.187. Below _MASK_AREA_M2 a mesh is a face-only mask (BIWI's
#: kind), above _SHOULDERS_AREA_M2 a head with neck and shoulders (Multiface's kind); the thresholds
#: sit near the geometric means of the neighbours (0.063, 0.227)
_MASK_AREA_M2 = 0.065


_SHOULDERS_AREA_M2 = 0.23


def _dataset_reference(area_m2: float) -> Reference:
    """The dataset whose placement to use, from the mesh's surface area at the fitted scale: a face-only
    mask -> BIWI, a head with shoulders -> Multiface, else VOCASET/FLAME.

    Chosen by structure, not by which reference fits best: every reference fits its own head exactly
    (it is measured on it), and that in-sample advantage decides a residual contest. Left out of
    FLAME's reference, FLAME and VOCASET each fitted Multiface's best and landed 14-15 mm off
    (bench_alignment.py --generalisation). The area is what a dataset's heads share (one template
    mesh per dataset) and does not depend on the pose, so every candidate pose of a mesh is judged
    against the same reference and their scores compare."""
    by_name = {ref.name: ref for ref in REFERENCES}
    if area_m2 < _MASK_AREA_M2 and "biwi" in by_name:
        return by_name["biwi"]
    if area_m2 > _SHOULDERS_AREA_M2 and "multiface" in by_name:
        return by_name["multiface"]
    return REFERENCES[0]


def _depth_residuals(p: np.ndarray, ref: Reference | None = None) -> np.ndarray:
    """Per 1 cm cell of the face's front view: |front-most z of the surface - the reference's z| (m).

    The other direction of the fit: the reference points only ask whether *they* lie on the surface;
    this asks whether the surface's front lies on the reference, which tells a face from one upside
    down (its front does not match where eyes and mouth should be) and from non-heads. Empty cells
    count as 2 cm."""
    ref = ref or REFERENCES[0]
    ix = np.floor((p[:, 0] - _CELLS_X[0] + _CELL_M / 2) / _CELL_M).astype(np.int64)
    iy = np.floor((p[:, 1] - _CELLS_Y[0] + _CELL_M / 2) / _CELL_M).astype(np.int64)
    ok = (ix >= 0) & (ix < len(_CELLS_X)) & (iy >= 0) & (iy < len(_CELLS_Y))
    front = np.full(len(_CELLS_X) * len(_CELLS_Y), -np.inf)
    np.maximum.at(front, ix[ok] * len(_CELLS_Y) + iy[ok], p[ok, 2])
    return np.where(np.isfinite(front), np.abs(front - ref.cell_depth), 0.02)


def _confidence(dist: np.ndarray, depth: np.ndarray, symmetry_residual: float) -> float:
    """In [0, 1]: how well the reference points lie on the surface, the surface's front on the reference
    face, and the mirror image on the mesh (medians, metres; scales set from the training heads vs.
    spheres, boxes, tori, cylinders and a hand: docs/alignment.md)."""
    fit = np.exp(-((np.median(dist) / 0.004) ** 2))
    front = np.exp(-((np.median(depth) / 0.010) ** 2))
    sym = np.exp(-((symmetry_residual / 0.010) ** 2))
    return float(np.clip(fit * front * (0.5 + 0.5 * sym), 0.0, 1.0))

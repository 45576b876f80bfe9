"""How right a made rig is on a ground-truth character (characters.py): each of issue 25's targets as a function.

A "rig" here is anything with `.neutral` (V, 3), `.names` (K,) ARKit names and `.deltas` (K, V, 3) in the
mesh's own units and coordinates — scantalk_addon.autorig.build.MadeRig or the bench's baseline.

- key_errors: per key ‖D − D_true‖ / ‖D_true‖ over the vertices the true key moves by more than 0.5 mm (of the
  character's real size); a key the rig lacks scores inf. A fused eye's closing cap is not judged (see judged()).
- summary: median over the keys ICT covers (≤ 10 %), how many ≤ 20 % (≥ 45), the six named keys (≤ 15 %).
- locality: jawOpen's largest forehead motion / its largest chin travel; eyeBlinkLeft's largest motion around
  the right eye / its largest around the left eye (≤ 1 % each).
- lid_gap: the front-view gap between the upper and lower lid margins (in the kit's frame, x-y), averaged over
  the middle 60 % of the eye's width, at weight 1 over the open gap; ICT's own (the true keys) beside it.
- flips: faces a key at weight 1 (or a random combination of up to 6 keys) turns past 90° where the true keys
  turn them less than 60°.
- round_trip: a motion made with the true keys (smooth random weights), solved onto the rig by the engine's
  solver with `solve`'s defaults; mean |Δw| over the true keys (≤ 0.01).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SUPPORT_MM = 0.5
NAMED_KEYS = ("jawOpen", "eyeBlinkLeft", "eyeBlinkRight", "mouthClose", "mouthFunnel", "mouthPucker")
TARGETS = {"median": 0.10, "good_share": 0.20, "good_count": 45, "named": 0.15, "locality": 0.01,
           "blink_gap": 0.10, "blink_vs_ict": 0.05, "round_trip": 0.01}


def rig_key(rig, name: str) -> np.ndarray | None:
    """The rig's offsets (V, 3) for an ARKit name, or None when it has no such key."""
    names = [str(n) for n in rig.names]
    return np.asarray(rig.deltas[names.index(name)], np.float64) if name in names else None


def check_rig(ch, rig) -> None:
    """ValueError unless the rig is on the character's own vertices."""
    neutral = np.asarray(rig.neutral)
    if neutral.shape != ch.vertices.shape or not np.allclose(neutral, ch.vertices, atol=1e-6 * ch.scale * 30):
        raise ValueError(f"the rig's neutral {neutral.shape} is not the character's vertices {ch.vertices.shape}")
    if np.asarray(rig.deltas).shape[1:] != ch.vertices.shape:
        raise ValueError(f"the rig's deltas {np.asarray(rig.deltas).shape} do not fit {ch.vertices.shape}")


def judged(ch) -> np.ndarray:
    """(V,) bool: the vertices whose truth is the kit's data. A fused eye's closing cap is not: its "truth" (a
    still cap the lid slides over) is a convention of the builder, and a method that closes the lid along the
    surface, as the issue asks, moves it; the blink closure judges the cap region instead."""
    return ~np.char.startswith(np.asarray(ch.label).astype(str), "cap_")


def key_errors(ch, rig) -> dict[str, float]:
    """ARKit name -> relative error over the true key's support (> 0.5 mm) among the judged vertices; keys with
    no support are left out."""
    out = {}
    keep = judged(ch)
    for k, name in enumerate(ch.names):
        true = ch.true_deltas[k].astype(np.float64)
        support = (np.linalg.norm(true, axis=1) * ch.mm_per_unit > SUPPORT_MM) & keep
        if not support.any():
            continue
        made = rig_key(rig, name)
        if made is None:
            out[name] = float("inf")
            continue
        out[name] = float(np.linalg.norm(made[support] - true[support]) / np.linalg.norm(true[support]))
    return out


def leaks(ch, rig, still_mm: float = 0.1) -> dict[str, float]:
    """ARKit name -> the largest motion (mm) the rig's key makes where the true key moves less than `still_mm`
    (judged vertices): what the per-key error, taken over the true key's support, cannot see (a jaw that drags
    the upper gums, a blink that moves the cheek)."""
    out = {}
    keep = judged(ch)
    for k, name in enumerate(ch.names):
        made = rig_key(rig, name)
        if made is None:
            continue
        still = (np.linalg.norm(ch.true_deltas[k], axis=1) * ch.mm_per_unit < still_mm) & keep
        out[name] = float(np.linalg.norm(made[still], axis=1).max() * ch.mm_per_unit) if still.any() else 0.0
    return out


def summary(errors: dict[str, float]) -> dict[str, float]:
    """median, count ≤ 20 %, and each named key's error."""
    values = np.array(list(errors.values()))
    out = {"keys": len(values), "median": float(np.median(values)),
           "good_count": int((values <= TARGETS["good_share"]).sum())}
    for name in NAMED_KEYS:
        out[name] = errors.get(name, float("nan"))
    return out


def locality(ch, rig) -> dict[str, float]:
    """jawOpen: forehead / chin travel; eyeBlinkLeft: right-eye region / left-eye region (largest motions)."""
    out = {}
    jaw = rig_key(rig, "jawOpen")
    if jaw is not None:
        true = np.linalg.norm(ch.true_key("jawOpen"), axis=1)
        chin = true >= 0.5 * true.max()
        travel = np.linalg.norm(jaw, axis=1)
        out["jawOpen_forehead"] = float(travel[ch.regions["forehead"]].max() / max(travel[chin].max(), 1e-30))
    blink = rig_key(rig, "eyeBlinkLeft")
    if blink is not None:
        travel = np.linalg.norm(blink, axis=1)
        out["eyeBlinkLeft_right_eye"] = float(travel[ch.regions["eye_right"]].max()
                                              / max(travel[ch.regions["eye_left"]].max(), 1e-30))
    return out


PIXEL_CM = 0.02  # the front view's resolution for the gap measures (0.2 mm)


def coverage(xy: np.ndarray, triangles: np.ndarray, box: tuple[float, float, float, float],
             pixel: float = PIXEL_CM) -> np.ndarray:
    """(rows, cols) bool, row 0 at the box's bottom: which pixels of the front view box (x0, x1, y0, y1) a
    FRONT-facing triangle covers (counter-clockwise in x-y: the kit's meshes face outward). A gap between lids or
    lips is what no front-facing surface covers: the inside of the head behind an opening faces away."""
    x0, x1, y0, y1 = box
    nx, ny = int(np.ceil((x1 - x0) / pixel)), int(np.ceil((y1 - y0) / pixel))
    grid = np.zeros((ny, nx), bool)
    p = (np.asarray(xy, np.float64) - (x0, y0)) / pixel - 0.5  # pixel centres at integers
    a, b, c = p[triangles[:, 0]], p[triangles[:, 1]], p[triangles[:, 2]]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    lo = np.floor(np.minimum(np.minimum(a, b), c)).astype(np.int64)
    hi = np.ceil(np.maximum(np.maximum(a, b), c)).astype(np.int64)
    keep = (area > 0) & (hi[:, 0] >= 0) & (lo[:, 0] < nx) & (hi[:, 1] >= 0) & (lo[:, 1] < ny)
    lo, hi = np.maximum(lo[keep], 0), np.minimum(hi[keep], (nx - 1, ny - 1))
    a, b, c, area = a[keep], b[keep], c[keep], area[keep]
    w, h = hi[:, 0] - lo[:, 0] + 1, hi[:, 1] - lo[:, 1] + 1
    ok = (w > 0) & (h > 0)
    for chunk in np.array_split(np.flatnonzero(ok), max(1, int((w[ok] * h[ok]).sum() // 4_000_000) + 1)):
        n = w[chunk] * h[chunk]
        t = np.repeat(chunk, n)
        local = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
        px = lo[t, 0] + local % w[t]
        py = lo[t, 1] + local // w[t]

        inside = np.ones(len(t), bool)
        for u, v in ((a, b), (b, c), (c, a)):
            inside &= (v[t, 0] - u[t, 0]) * (py - u[t, 1]) - (v[t, 1] - u[t, 1]) * (px - u[t, 0]) >= 0
        grid[py[inside], px[inside]] = True
    return grid


def opening_box(open_grid: np.ndarray, seed_rc: tuple[int, int]) -> tuple[int, int, int, int] | None:
    """(row0, row1, col0, col1) of the uncovered region holding the seed pixel (or the nearest uncovered one)."""
    from scipy import ndimage

    lab, n = ndimage.label(~open_grid)
    if n == 0:
        return None
    r, c = seed_rc
    if lab[r, c] == 0:
        rr, cc = np.nonzero(lab)
        k = int(np.argmin((rr - r) ** 2 + (cc - c) ** 2))
        r, c = rr[k], cc[k]
    rows, cols = np.nonzero(lab == lab[r, c])
    return int(rows.min()), int(rows.max()), int(cols.min()), int(cols.max())


def front_view(head, offsets: np.ndarray | None, weight: float = 1.0) -> np.ndarray:
    """(V, 2) the head's vertices, posed by weight × offsets, in the kit's front view (cm)."""
    rest = head.to_kit_frame(head.vertices)
    posed = rest if offsets is None else rest + weight * head.offsets_to_kit_frame(offsets)
    return posed[:, :2]


def skin_triangles(head) -> np.ndarray:
    """The triangles on the skin (ground-truth characters label their vertices; other heads: all of them)."""
    label = getattr(head, "label", None)
    if label is None:
        return head.triangles
    skin = np.asarray(label) == "skin"
    return head.triangles[skin[head.triangles].all(axis=1)]


def eye_gap(head, side: str, offsets: np.ndarray | None, middle: float = 0.6) -> tuple[float, float]:
    """(open gap cm, gap cm with the offsets at weight 1): the mean uncovered height, in the front view, of the
    eye opening's middle `middle` share of its width (the opening found at rest around the eyeball's centre)."""
    c = head.eye_centre[side]
    box = (c[0] - 2.0, c[0] + 2.0, c[1] - 1.5, c[1] + 1.5)
    tris = skin_triangles(head)
    rest = coverage(front_view(head, None), tris, box)
    seed = (int((c[1] - box[2]) / PIXEL_CM), int((c[0] - box[0]) / PIXEL_CM))
    found = opening_box(rest, seed)
    if found is None:
        return 0.0, 0.0
    r0, r1, c0, c1 = found
    pad = int(0.5 * (1 - middle) * (c1 - c0))
    cols = slice(c0 + pad, c1 - pad + 1)
    rows = slice(max(r0 - 15, 0), r1 + 16)
    open_gap = float((~rest[rows, cols]).sum(axis=0).mean() * PIXEL_CM)
    if offsets is None:
        return open_gap, open_gap
    posed = coverage(front_view(head, offsets), tris, box)
    return open_gap, float((~posed[rows, cols]).sum(axis=0).mean() * PIXEL_CM)


def lid_gaps(ch, rig) -> dict[str, dict[str, float]]:
    """Per eye: the open gap (cm), the share left open at weight 1 by the rig's key and by the true key, and
    whether it passes (≤ 10 % or ≤ 5 points more than ICT's own)."""
    out = {}
    for side, key in (("left", "eyeBlinkLeft"), ("right", "eyeBlinkRight")):
        made = rig_key(rig, key)
        open_gap, ict = eye_gap(ch, side, ch.true_key(key))
        got = float("inf") if made is None else eye_gap(ch, side, made)[1]
        out[key] = {"open_cm": open_gap, "made": got / open_gap, "ict": ict / open_gap}
        out[key]["pass"] = bool(out[key]["made"] <= TARGETS["blink_gap"]
                                or out[key]["made"] <= out[key]["ict"] + TARGETS["blink_vs_ict"])
    return out


def lip_gap(head, offsets: np.ndarray | None) -> float:
    """The mean uncovered height (mm of real size) in the front view between the lips, over the middle 60 % of
    the mouth's width."""
    left, right, y = head.mouth
    width = right - left
    box = (left + 0.2 * width, right - 0.2 * width, y - 3.0, y + 0.6)
    grid = coverage(front_view(head, offsets), skin_triangles(head), box)
    return float((~grid).sum(axis=0).mean() * PIXEL_CM * 10.0)


def lips_part(ch, rig) -> dict[str, float]:
    """The gap between the lips (mm) at rest, with the rig's jawOpen at 1 and with the true one."""
    made = rig_key(rig, "jawOpen")
    return {"rest_mm": lip_gap(ch, None), "made_mm": float("nan") if made is None else lip_gap(ch, made),
            "ict_mm": lip_gap(ch, ch.true_key("jawOpen"))}


def face_normals(vertices: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(unit normals (F, 3), areas (F,))."""
    v = np.asarray(vertices, np.float64)
    n = np.cross(v[triangles[:, 1]] - v[triangles[:, 0]], v[triangles[:, 2]] - v[triangles[:, 0]])
    area = np.linalg.norm(n, axis=1)
    return n / np.maximum(area, 1e-300)[:, None], 0.5 * area


class Turns:
    """How far each face of a mesh turns (degrees) under offsets; the rest normals computed once."""

    def __init__(self, vertices: np.ndarray, triangles: np.ndarray):
        self.v = np.asarray(vertices, np.float64)
        self.f = np.asarray(triangles, np.int64)
        self.n0, a0 = face_normals(self.v, self.f)
        self.tiny = max(float(np.median(a0)) * 1e-6, 1e-300)
        self.degenerate = a0 <= self.tiny

    def __call__(self, offsets: np.ndarray) -> np.ndarray:
        """(F,) degrees; 0 for faces of no area at rest, 180 for faces that collapse to nothing."""
        n1, a1 = face_normals(self.v + offsets, self.f)
        ang = np.degrees(np.arccos(np.clip((self.n0 * n1).sum(1), -1.0, 1.0)))
        ang[self.degenerate] = 0.0
        ang[(a1 <= self.tiny) & ~self.degenerate] = 180.0
        return ang


def turn_degrees(vertices: np.ndarray, triangles: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """(F,) how far each face turns (degrees) when `offsets` are added (see Turns)."""
    return Turns(vertices, triangles)(offsets)


@dataclass
class Flips:
    per_key: dict[str, int]  # faces flipped by the key at weight 1 where the truth turns them < 60°
    combos: int  # of the random combinations, how many flip any such face
    combo_faces: int  # faces flipped, summed over the combinations

    @property
    def total(self) -> int:
        return sum(self.per_key.values()) + self.combo_faces


def flips(rig, triangles: np.ndarray, ch=None, combinations: int = 200, max_keys: int = 6, seed: int = 0) -> Flips:
    """Faces turned past 90° by the rig's keys at weight 1 and by random combinations of up to `max_keys` keys
    (weights 0.5–1, never both keys of an exclusive pair) where ICT's own keys on the character `ch` turn them
    less than 60°; with no `ch` (a head without ground truth) every face past 90° counts."""
    from scantalk_addon.solve.names import match_rig

    v = np.asarray(rig.neutral, np.float64)
    turns = Turns(v, triangles)
    names = [str(n) for n in rig.names]
    deltas = np.asarray(rig.deltas, np.float64)

    def flipped(made: np.ndarray, keys: list[int], w: np.ndarray) -> np.ndarray:
        bad = turns(made) > 90.0
        if ch is not None and bad.any():
            idx = [(ch.names.index(names[k]), wk) for k, wk in zip(keys, w) if names[k] in ch.names]
            true = sum((wk * ch.true_deltas[i].astype(np.float64) for i, wk in idx), np.zeros_like(v))
            bad &= turns(true) < 60.0
        return bad

    per_key = {name: int(flipped(deltas[k], [k], np.ones(1)).sum()) for k, name in enumerate(names)}
    rng = np.random.default_rng(seed)
    exclusive = {frozenset((a, b)) for a, b in match_rig(names).exclusive}
    combos = faces = 0
    for _ in range(combinations):
        want = int(rng.integers(1, max_keys + 1))
        chosen: list[int] = []
        for k in rng.permutation(len(names)):
            if len(chosen) == want:
                break
            if not any(frozenset((int(k), c)) in exclusive for c in chosen):
                chosen.append(int(k))
        w = rng.uniform(0.5, 1.0, len(chosen))
        bad = flipped(np.tensordot(w, deltas[chosen], axes=1), chosen, w)
        combos += int(bad.any())
        faces += int(bad.sum())
    return Flips(per_key, combos, faces)


def round_trip(ch, rig, frames: int = 100, seed: int = 0) -> dict[str, float]:
    """Motion from the true keys (smooth random weights, rig_motion.known_weights' defaults: sin² bumps of 8–40
    frames, peaks 0.2–1, ≤ 8 keys at once; with 15–60-frame bumps the nearest-vertex baseline reads about 0.6×
    as much: docs/auto-rig-bench.md) solved onto `rig` with the
    engine's solver at `solve`'s defaults: mean and max |Δw| over the true keys (a key the rig lacks reads 0);
    mean_active: the mean over the entries where the true weight is above 0.05 (most entries are 0 and easy)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "solve"))
    from rig_motion import known_weights, motion_of

    from scantalk_addon.solve.names import match_rig
    from scantalk_addon.solve.solver import Rig, SolveSettings, solve

    truth = known_weights(frames, list(ch.names), match_rig(list(ch.names)).exclusive, seed=seed)
    motion = motion_of(ch.vertices, ch.true_deltas, truth)
    keep = judged(ch)
    region = None if keep.all() else keep.astype(np.float32)  # a fused eye's cap is left out of the data term
    got = solve(Rig.from_arrays(rig.neutral, rig.deltas, [str(n) for n in rig.names]), motion, 30.0, SolveSettings(),
                region=region)
    names = list(got.names)
    solved = np.zeros_like(truth)
    for k, name in enumerate(ch.names):
        if name in names:
            solved[:, k] = got.weights[:, names.index(name)]
    err = np.abs(solved - truth)
    on = truth > 0.05
    per_key = err.mean(axis=0)
    worst = {ch.names[k]: float(per_key[k]) for k in np.argsort(-per_key)[:5]}
    return {"mean": float(err.mean()), "max": float(err.max()), "mean_active": float(err[on].mean()), "worst": worst}


def evaluate(ch, rig, combinations: int = 200, frames: int = 100) -> dict:
    """Every figure of the issue's targets for one character and rig (see the module docstring)."""
    check_rig(ch, rig)
    errors = key_errors(ch, rig)
    fl = flips(rig, ch.triangles, ch, combinations=combinations)
    return {"errors": errors, "summary": summary(errors), "leaks": leaks(ch, rig), "locality": locality(ch, rig), "blink": lid_gaps(ch, rig),
            "lips": lips_part(ch, rig), "flips": fl, "round_trip": round_trip(ch, rig, frames=frames),
            "missing": sorted(set(ch.names) - {str(n) for n in rig.names}), "combinations": combinations}


def passes(result: dict) -> dict[str, bool]:
    """Each target met or not, from evaluate()'s result."""
    s, loc = result["summary"], result["locality"]
    return {
        "median <= 10 %": s["median"] <= TARGETS["median"],
        ">= 45 keys <= 20 %": s["good_count"] >= TARGETS["good_count"],
        "named keys <= 15 %": all(s[n] <= TARGETS["named"] for n in NAMED_KEYS),
        "locality <= 1 %": bool(loc) and all(v <= TARGETS["locality"] for v in loc.values()),
        "blink closes": all(b["pass"] for b in result["blink"].values()),
        "no flips": result["flips"].total == 0,
        "round trip <= 0.01": result["round_trip"]["mean"] <= TARGETS["round_trip"],
    }

"""Benchmark of the auto-rig (issue 25): every target, on ground-truth characters and on heads without truth.

Ground truth (tests/engine/autorig/characters.py): ICT identities (seeded), remeshed to another topology (Loop +
qslim), skin only / eyes fused into one surface / eyeballs, teeth and gums as separate shells, in cm, mm, m or
inch, Y or Z up, turned and moved; each key's true offset at each vertex is ICT's own interpolated at the vertex's
closest point. The figures (tests/engine/autorig/rig_metrics.py): per-key relative error over the vertices the
true key moves > 0.5 mm (median ≤ 10 %, ≥ 45 keys ≤ 20 %, jawOpen / eyeBlink* / mouthClose / mouthFunnel /
mouthPucker ≤ 15 %), locality (≤ 1 %), blink closure (front-view lid gap ≤ 10 % of the open gap or ≤ ICT's own
+ 5 points), flips (past 90° where ICT's own keys turn < 60°; keys at 1 and 200 random mixes of ≤ 6 keys), round
trip through the engine's solver (mean |Δw| ≤ 0.01).

Methods: `made` (scantalk_addon.autorig.build.make_rig), `baseline` (written here, not in the engine: the ICT
head placed on the character by the engine's head fit + a similarity ICP, then each vertex copies its nearest ICT
vertex's offsets — the issue's "nearest-vertex copy after a rigid fit"), `truth` (the true keys: the metrics'
floor).

    flock /tmp/scantalk-bench.lock .venv/bin/python bench/bench_autorig.py [--characters 8] [--seed 0]
        [--method made|baseline|truth] [--speed] [--wild] [--contact-sheet DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests" / "engine" / "autorig"))

import characters as chars  # noqa: E402
import rig_metrics as rm  # noqa: E402

SHARED = Path(os.environ.get("SCANTALK_SHARED_DIR", REPO.parent / "shared"))  # as tests/conftest.py reads it
TESTDATA = SHARED / "testdata"
WILD = {
    "flame": SHARED / "oracle" / "FLAME_sample.ply",
    "igl_face": TESTDATA / "igl_face.obj",
    "decimated-max": TESTDATA / "decimated-max.obj",
    "thanos": TESTDATA / "thanos.ply",
    "biwi_F1": TESTDATA / "biwi_F1.obj",
    "multiface": TESTDATA / "multiface_20180226.ply",
    "vocaset": TESTDATA / "vocaset_FaceTalk_170725_00137_TA.ply",
}
CACHE = Path(os.environ.get("SCANTALK_AUTORIG_CACHE", "/tmp/scantalk-autorig-characters"))
#: the kit's parts the baseline copies from (the skin and the shells a head may have; no sockets or lashes)
BASELINE_PARTS = chars.SKIN_PARTS + chars.SHELL_PARTS


@dataclass
class BaselineRig:
    neutral: np.ndarray
    names: tuple[str, ...]
    deltas: np.ndarray
    not_made: dict[str, str] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    report: dict = field(default_factory=dict)


def load(kit: chars.Kit, spec: chars.CharacterSpec) -> chars.Character:
    """A character, from the on-disk cache when it was built before with the same spec (remeshing is slow)."""
    import hashlib
    import pickle

    key = hashlib.sha1(f"{spec!r} {chars.VERSION}".encode()).hexdigest()[:16]
    path = CACHE / f"{spec.name}-{key}.pkl"
    if path.exists():
        with open(path, "rb") as fh:
            return pickle.load(fh)
    ch = chars.build_character(kit, spec)
    CACHE.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    with open(tmp, "wb") as fh:
        pickle.dump(ch, fh)
    os.replace(tmp, path)
    return ch


# ------------------------------------------------------------------------------------------------ the baseline

def _kit_head(kit: chars.Kit) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertices cm, skin triangles, ids of the kit vertices the baseline copies from)."""
    skin = chars._faces_in(kit, chars.SKIN_PARTS)
    ids = np.flatnonzero(np.isin(kit.part, [kit.part_id(p) for p in BASELINE_PARTS]))
    return kit.neutral, skin, ids


def umeyama(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """(4, 4) the similarity taking src (N, 3) closest to dst (N, 3) in least squares (Umeyama 1991)."""
    ms, md = src.mean(0), dst.mean(0)
    a, b = src - ms, dst - md
    u, d, vt = np.linalg.svd(b.T @ a / len(src))
    e = np.eye(3)
    e[2, 2] = np.sign(np.linalg.det(u @ vt))
    r = u @ e @ vt
    s = np.trace(np.diag(d) @ e) / (a ** 2).sum(1).mean()
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = s * r, md - s * r @ ms
    return m


def place_kit(kit: chars.Kit, vertices: np.ndarray, triangles: np.ndarray, iterations: int = 30) -> np.ndarray:
    """(4, 4) kit cm frame -> the mesh's frame: both placed in the network's space by the engine's head fit,
    then a similarity ICP (trimmed: pairs beyond 3x the median distance left out) of the front of the kit's
    face onto the mesh's surface. The head fit sees the outer surface only (inner shells masked, as `animate`
    does)."""
    import igl

    from scantalk_addon.align.headfit import fit_head
    from scantalk_addon.mesh.shells import find_inner_shells

    kv, skin, _ = _kit_head(kit)
    used = np.unique(skin)
    shells = find_inner_shells(np.asarray(vertices, np.float64), np.asarray(triangles))
    t_mesh = fit_head(vertices, triangles, None if shells is None else shells.fit_mask).transform.matrix
    t_kit = fit_head(kv[used], np.searchsorted(used, skin)).transform.matrix
    m = np.linalg.inv(t_mesh) @ t_kit
    face = kv[used][(kv[used, 2] > 3.0) & (kv[used, 1] > -8.0)]  # the front of the face: what every head has
    sample = face[np.random.default_rng(0).choice(len(face), min(4000, len(face)), replace=False)]
    v = np.ascontiguousarray(vertices, np.float64)
    f = np.ascontiguousarray(triangles, np.int64)
    for _ in range(iterations):
        moved = sample @ m[:3, :3].T + m[:3, 3]
        d2, _, closest = igl.point_mesh_squared_distance(moved, v, f)
        keep = d2 <= 9 * np.median(d2)
        m = umeyama(moved[keep], np.asarray(closest)[keep]) @ m
    return m


def baseline_rig(kit: chars.Kit, vertices: np.ndarray, triangles: np.ndarray) -> BaselineRig:
    """Nearest-vertex copy of ICT's offsets after a similarity fit (see the module docstring)."""
    from scipy.spatial import cKDTree

    t0 = time.perf_counter()
    m = place_kit(kit, vertices, triangles)
    sr = m[:3, :3]
    names, deltas = chars.arkit_deltas(kit.names, kit.deltas)
    _, _, ids = _kit_head(kit)
    local = (np.asarray(vertices, np.float64) - m[:3, 3]) @ np.linalg.inv(sr).T
    _, nearest = cKDTree(kit.neutral[ids]).query(local)
    made = deltas[:, ids[nearest]].astype(np.float64) @ sr.T
    return BaselineRig(np.asarray(vertices, np.float32).copy(), names, made.astype(np.float32),
                       not_made={"tongueOut": "ICT has no tongueOut"},
                       report={"placement": m.tolist(), "total_s": time.perf_counter() - t0})


def truth_rig(ch: chars.Character) -> BaselineRig:
    return BaselineRig(ch.vertices.copy(), ch.names, ch.true_deltas.copy())


def make(method: str, kit: chars.Kit, vertices: np.ndarray, triangles: np.ndarray, ch=None):
    if method == "baseline":
        return baseline_rig(kit, vertices, triangles)
    if method == "truth":
        return truth_rig(ch)
    from scantalk_addon.autorig.build import make_rig

    return make_rig(vertices, triangles, align="auto")


def load_avg() -> str:
    return Path("/proc/loadavg").read_text().split()[0]


# ------------------------------------------------------------------------------------------------ characters

def character_line(ch: chars.Character, rig, result: dict, seconds: float) -> list[str]:
    s, loc, b, lips, fl, rt = (result[k] for k in ("summary", "locality", "blink", "lips", "flips", "round_trip"))
    ok = rm.passes(result)
    worst = sorted(result["errors"].items(), key=lambda kv: -kv[1])[:5]
    lines = [
        f"{ch.name}: {len(ch.vertices)} vertices, {ch.spec.eyes}, {ch.spec.unit}, {ch.spec.up} up, "
        f"yaw {ch.spec.yaw_deg:g}°; made in {seconds:.1f} s (load {load_avg()})",
        f"  error: median {100 * s['median']:.1f} %, {s['good_count']}/{s['keys']} keys <= 20 %; "
        + ", ".join(f"{n} {100 * s[n]:.1f} %" for n in rm.NAMED_KEYS),
        "  worst: " + ", ".join(f"{n} {100 * e:.0f} %" for n, e in worst),
        "  leaks (largest motion where the true key moves < 0.1 mm): "
        + ", ".join(f"{n} {v:.1f} mm" for n, v in sorted(result["leaks"].items(), key=lambda kv: -kv[1])[:5]),
        f"  locality: jawOpen forehead {100 * loc.get('jawOpen_forehead', float('nan')):.2f} %, eyeBlinkLeft "
        f"right eye {100 * loc.get('eyeBlinkLeft_right_eye', float('nan')):.2f} %",
        "  blink: " + ", ".join(f"{k} leaves {100 * v['made']:.1f} % (ICT's own {100 * v['ict']:.1f} %, open "
                                f"{10 * v['open_cm']:.1f} mm)" for k, v in b.items()),
        f"  lips: {lips['rest_mm']:.1f} mm at rest, jawOpen {lips['made_mm']:.1f} mm (ICT's own {lips['ict_mm']:.1f})",
        f"  flips: {sum(fl.per_key.values())} faces over {sum(1 for v in fl.per_key.values() if v)} keys at 1 "
        + (f"({', '.join(f'{k} {v}' for k, v in fl.per_key.items() if v)}); " if any(fl.per_key.values()) else "; ")
        + f"{fl.combos}/{result['combinations']} mixes flip {fl.combo_faces} faces",
        f"  round trip: mean |dw| {rt['mean']:.4f} (over the frames a key is on: {rt['mean_active']:.4f}), "
        f"max {rt['max']:.3f}; worst keys " + ", ".join(f"{k} {v:.3f}" for k, v in rt["worst"].items()),
        f"  missing: {', '.join(result['missing']) or 'none'}; targets: "
        + ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in ok.items()),
    ]
    return lines


def run_characters(args, kit) -> list[dict]:
    specs = chars.standard_specs(args.characters, seed=args.seed)
    if args.only:
        specs = [specs[int(i)] for i in args.only.split(",")]
    rows = []
    for spec in specs:
        t0 = time.perf_counter()
        ch = load(kit, spec)
        built = time.perf_counter() - t0
        t0 = time.perf_counter()
        rig = make(args.method, kit, ch.vertices, ch.triangles, ch)
        seconds = time.perf_counter() - t0
        result = rm.evaluate(ch, rig, combinations=args.combinations, frames=args.frames)
        for line in character_line(ch, rig, result, seconds):
            print(line, flush=True)
        print(f"  (character built or read in {built:.1f} s)", flush=True)
        rows.append({"name": ch.name, "seconds": seconds, "result": result})
        if args.contact_sheet:
            sheet(args.contact_sheet / f"character_{ch.name}_{args.method}.png", ch, rig, ch.triangles, ch)
    if not rows:
        return rows
    meds = [r["result"]["summary"]["median"] for r in rows]
    goods = [r["result"]["summary"]["good_count"] for r in rows]
    rts = [r["result"]["round_trip"]["mean"] for r in rows]
    print(f"\nsummary over {len(rows)} characters ({args.method}):")
    print(f"  median key error: median {100 * statistics.median(meds):.1f} %, worst {100 * max(meds):.1f} % "
          f"(target <= 10 %)")
    print(f"  keys <= 20 %: median {statistics.median(goods):g}, worst {min(goods)} (target >= 45)")
    for n in rm.NAMED_KEYS:
        v = [r["result"]["summary"][n] for r in rows]
        print(f"  {n}: median {100 * statistics.median(v):.1f} %, worst {100 * max(v):.1f} % (target <= 15 %)")
    for k in ("jawOpen_forehead", "eyeBlinkLeft_right_eye"):
        v = [r["result"]["locality"].get(k, float("nan")) for r in rows]
        print(f"  locality {k}: worst {100 * max(v):.2f} % (target <= 1 %)")
    blinks = [(b["made"], b["ict"]) for r in rows for b in r["result"]["blink"].values()]
    print(f"  blink gap left: median {100 * statistics.median(m for m, _ in blinks):.1f} %, worst "
          f"{100 * max(m for m, _ in blinks):.1f} %; ICT's own median {100 * statistics.median(i for _, i in blinks):.1f}"
          f" %, range {100 * min(i for _, i in blinks):.1f}-{100 * max(i for _, i in blinks):.1f} %; "
          f"passes {sum(r['result']['blink'][k]['pass'] for r in rows for k in r['result']['blink'])}/{len(blinks)}")
    print(f"  flips: {sum(r['result']['flips'].total for r in rows)} faces in all (target 0)")
    print(f"  round trip mean |dw|: median {statistics.median(rts):.4f}, worst {max(rts):.4f} (target <= 0.01)")
    for target in rm.passes(rows[0]["result"]):
        n = sum(rm.passes(r["result"])[target] for r in rows)
        print(f"  {target}: {n}/{len(rows)} characters")
    return rows


# ------------------------------------------------------------------------------------------------ heads without truth

@dataclass
class Head:
    """A head with no ground truth, with the kit placed on it (for the front view and the eye/mouth places)."""

    name: str
    vertices: np.ndarray
    triangles: np.ndarray
    kit_to_mesh: np.ndarray
    eye_centre: dict
    mouth: tuple
    label: None = None

    def to_kit_frame(self, points):
        sr, t = self.kit_to_mesh[:3, :3], self.kit_to_mesh[:3, 3]
        return (np.asarray(points, np.float64) - t) @ np.linalg.inv(sr).T

    def offsets_to_kit_frame(self, offsets):
        return np.asarray(offsets, np.float64) @ np.linalg.inv(self.kit_to_mesh[:3, :3]).T


def run_wild(args, kit) -> None:
    from scantalk_addon.mesh.meshio import load_mesh
    from scantalk_addon.solve.names import ARKIT_NAMES

    eyes, mouth = chars.landmarks(kit, kit.neutral)
    print("\nheads without ground truth:")
    for name, path in WILD.items():
        mesh = load_mesh(path)
        v, f = mesh.vertices.astype(np.float32), mesh.triangles
        t0 = time.perf_counter()
        try:
            rig = make(args.method if args.method != "truth" else "baseline", kit, v, f)
        except Exception as exc:  # a refusal is a figure too
            print(f"{name}: {len(v)} vertices: NOT MADE: {type(exc).__name__}: {exc}")
            continue
        seconds = time.perf_counter() - t0
        try:
            place = place_kit(kit, v, f)
        except Exception as exc:
            print(f"{name}: the kit could not be placed for the measures: {exc}")
            continue
        head = Head(name, v, f, place, eyes, mouth)
        fl = rm.flips(rig, f, None, combinations=args.combinations)
        made = [str(n) for n in rig.names]
        moving = [n for n in made if np.abs(rm.rig_key(rig, n)).max() > 0]
        lips_rest = rm.lip_gap(head, None)
        jaw = rm.rig_key(rig, "jawOpen")
        lips_open = rm.lip_gap(head, jaw) if jaw is not None else float("nan")
        blink = {}
        for side, key in (("left", "eyeBlinkLeft"), ("right", "eyeBlinkRight")):
            d = rm.rig_key(rig, key)
            open_gap, closed = rm.eye_gap(head, side, d) if d is not None else (float("nan"),) * 2
            drop = float("nan")
            if d is not None:  # how far the lid above the eye's centre comes down (mm of the kit's size)
                local = head.offsets_to_kit_frame(d)
                near = np.linalg.norm(head.to_kit_frame(v)[:, :2] - eyes[side][:2], axis=1) < 1.5
                drop = float(-10 * local[near, 1].min()) if near.any() else float("nan")
            blink[key] = (open_gap, closed, drop)
        print(f"{name}: {len(v)} vertices, made in {seconds:.1f} s (load {load_avg()}); "
              f"{len(made)}/52 keys made, {len(moving)} move something; not made: "
              f"{', '.join(getattr(rig, 'not_made', {}) or []) or 'none'}")
        print(f"  flips: {sum(fl.per_key.values())} faces at weight 1 "
              + (f"({', '.join(f'{k} {n}' for k, n in fl.per_key.items() if n)})" if any(fl.per_key.values()) else "")
              + f"; {fl.combos}/{args.combinations} mixes flip {fl.combo_faces} faces")
        folded = getattr(rig, "report", {}).get("folded_faces")
        if folded:  # with no truth, the faces past 90° above include those ICT's own key turns that far
            print("  folds (make_rig's unfold pass, summed over the keys at weight 1): "
                  f"{folded['hinged']} hinged back, {folded['left_as_the_template_turns_them']} left where the template's own key turns the skin "
                  f"under them past 60°, {folded['left_folded']} left folded ({folded['keys_left_as_made']} keys "
                  "kept as made)")
        print(f"  lips: {lips_rest:.1f} mm apart at rest, {lips_open:.1f} mm with jawOpen "
              f"({'parts' if lips_open > lips_rest + 5 else 'DOES NOT part'})")
        print("  blink: " + "; ".join(
            f"{k}: open gap {10 * g:.1f} mm -> {10 * c:.1f} mm ({100 * c / g:.0f} %)" if g > 0.05 else
            f"{k}: no open gap in the front view (fused eyes?), the lid comes down {dr:.1f} mm"
            for k, (g, c, dr) in blink.items()))
        missing = [n for n in ARKIT_NAMES if n not in made]
        if missing:
            print(f"  missing: {', '.join(missing)}")
        for w in getattr(rig, "warnings", []) or []:
            print(f"  warning: {w}")
        if args.contact_sheet:
            sheet(args.contact_sheet / f"head_{name}_{args.method}.png", head, rig, f, None)


# ------------------------------------------------------------------------------------------------ speed

def speed_one(size: int, method: str) -> None:
    """In a child process: build (or read) the size's head, time make_rig, print one JSON line."""
    kit = chars.load_kit(TESTDATA)
    if size >= 500_000:
        v, f = speed_head(kit, size)
    else:
        ch = load(kit, chars.CharacterSpec(f"speed{size // 1000}k", seed=99, target_vertices=size, eyes="shells",
                                           unit="mm", up="z"))
        v, f = ch.vertices, ch.triangles
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    load_before = load_avg()
    t0 = time.perf_counter()
    rig = make(method, kit, v, f)
    seconds = time.perf_counter() - t0
    print(json.dumps({"vertices": len(v), "seconds": seconds, "rss_before_mb": rss_before,
                      "rss_peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                      "load": f"{load_before}-{load_avg()}", "keys": len(rig.names),
                      "timings": getattr(rig, "report", {}).get("timings")}))


def speed_head(kit: chars.Kit, size: int) -> tuple[np.ndarray, np.ndarray]:
    """A ~1M-vertex head for timing only (no truth): the skin and shells of an identity, Loop-subdivided three
    times (~1.4M) and qslim-decimated to `size`; cached on disk."""
    import igl

    path = CACHE / f"speed_{size}.npz"
    if path.exists():
        z = np.load(path)
        return z["vertices"], z["triangles"]
    src = chars.make_source(kit, chars.CharacterSpec("s", seed=98).coefficients(10), "shells")
    v, f = igl.loop(src.vertices, src.triangles, 3)
    u, g, _, _ = igl.qslim(v, f, int(len(f) * size / len(v)))
    used = np.unique(g)
    g = np.searchsorted(used, g)
    s, rot, t = chars.pose(chars.CharacterSpec("s", unit="mm", up="z"))
    verts = (s * u[used] @ rot.T + t).astype(np.float32)
    CACHE.mkdir(parents=True, exist_ok=True)
    np.savez(path, vertices=verts, triangles=g)
    return verts, g


def run_speed(args) -> None:
    print("\nspeed (each in its own process; peak RSS of that process):")
    for size in (30_000, 100_000, 1_000_000):
        runs = []
        for _ in range(args.repeat):
            out = subprocess.run([sys.executable, __file__, "--speed-one", str(size), "--method", args.method],
                                 capture_output=True, text=True, check=False)
            line = [x for x in out.stdout.splitlines() if x.startswith("{")]
            if out.returncode or not line:
                print(f"  {size}: failed: {out.stderr.strip().splitlines()[-1:]}")
                break
            runs.append(json.loads(line[-1]))
        if runs:
            sec = statistics.median(r["seconds"] for r in runs)
            r = runs[-1]
            print(f"  {r['vertices']} vertices: {sec:.1f} s (median of {len(runs)}: "
                  f"{', '.join('%.1f' % x['seconds'] for x in runs)}), peak RSS {max(x['rss_peak_mb'] for x in runs):.0f} MB"
                  f" (before make_rig {r['rss_before_mb']:.0f} MB), load {', '.join(x['load'] for x in runs)}; "
                  f"stages {r['timings']}", flush=True)


# ------------------------------------------------------------------------------------------------ contact sheets

def render(xy_z: np.ndarray, triangles: np.ndarray, box: tuple[float, float, float, float], size: tuple[int, int]
           ) -> np.ndarray:
    """(H, W) grey front view: flat Lambert shading, a z-buffer by drawing the nearest last."""
    x0, x1, y0, y1 = box
    w, h = size
    px = (xy_z[:, 0] - x0) / (x1 - x0) * w
    py = (y1 - xy_z[:, 1]) / (y1 - y0) * h
    p = np.stack([px, py], 1)
    a, b, c = p[triangles[:, 0]], p[triangles[:, 1]], p[triangles[:, 2]]
    v3 = np.stack([px, -py, xy_z[:, 2] * w / (x1 - x0)], 1)
    n = np.cross(v3[triangles[:, 1]] - v3[triangles[:, 0]], v3[triangles[:, 2]] - v3[triangles[:, 0]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    light = np.array([-0.35, 0.45, 0.82])
    shade = np.clip(n @ (light / np.linalg.norm(light)), 0, 1) * 0.8 + 0.15
    shade[n[:, 2] < 0] = 0.08  # back faces: dark
    depth = xy_z[triangles, 2].mean(1)
    img = np.full((h, w), 1.0)
    lo = np.floor(np.minimum(np.minimum(a, b), c)).astype(int)
    hi = np.ceil(np.maximum(np.maximum(a, b), c)).astype(int)
    lo, hi = np.maximum(lo, 0), np.minimum(hi, (w - 1, h - 1))
    ww, hh = hi[:, 0] - lo[:, 0] + 1, hi[:, 1] - lo[:, 1] + 1
    keep = np.flatnonzero((ww > 0) & (hh > 0) & (ww * hh < 4000))
    keep = keep[np.argsort(depth[keep])]  # far first: the nearest is written last
    cnt = ww[keep] * hh[keep]
    t = np.repeat(keep, cnt)
    local = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    qx = lo[t, 0] + local % ww[t] + 0.5
    qy = lo[t, 1] + local // ww[t] + 0.5
    area = (b[t, 0] - a[t, 0]) * (c[t, 1] - a[t, 1]) - (b[t, 1] - a[t, 1]) * (c[t, 0] - a[t, 0])
    inside = np.ones(len(t), bool)
    for u, v in ((a, b), (b, c), (c, a)):
        e = (v[t, 0] - u[t, 0]) * (qy - u[t, 1]) - (v[t, 1] - u[t, 1]) * (qx - u[t, 0])
        inside &= (e * np.sign(area)) >= 0
    img[qy[inside].astype(int), qx[inside].astype(int)] = shade[t[inside]]
    return img


#: the face in the kit's front view (cm): brows to chin, cheek to cheek
FACE_BOX = (-8.0, 8.0, -11.0, 9.0)


def sheet(path: Path, head, rig, triangles, ch=None) -> None:
    """A PNG grid: the neutral, then every key of the rig at weight 1, front view (the kit's frame), shaded."""
    from PIL import Image, ImageDraw

    rest = head.to_kit_frame(head.vertices)
    box = FACE_BOX
    size = (200, 250)
    names = ["neutral"] + [str(n) for n in rig.names]
    cols = 8
    rows = (len(names) + cols - 1) // cols
    canvas = Image.new("L", (cols * size[0], rows * (size[1] + 14)), 255)
    draw = ImageDraw.Draw(canvas)
    for i, name in enumerate(names):
        pose = rest if name == "neutral" else rest + head.offsets_to_kit_frame(rm.rig_key(rig, name))
        img = render(pose, np.asarray(triangles), box, size)
        r, c = divmod(i, cols)
        canvas.paste(Image.fromarray((img * 255).astype(np.uint8)), (c * size[0], r * (size[1] + 14) + 14))
        draw.text((c * size[0] + 4, r * (size[1] + 14) + 1), name, fill=0)
    path.parent.mkdir(parents=True, exist_ok=True)
    canvas.save(path)
    print(f"  contact sheet: {path}")


# ------------------------------------------------------------------------------------------------ main

def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--characters", type=int, default=8, help="ground-truth characters (0: none)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", default=None, metavar="I,J", help="only these of the characters (0-based)")
    ap.add_argument("--method", choices=("made", "baseline", "truth"), default="made")
    ap.add_argument("--combinations", type=int, default=200, help="random key mixes for the flip check")
    ap.add_argument("--frames", type=int, default=100, help="frames of the round-trip motion")
    ap.add_argument("--wild", action="store_true", help="also the heads without ground truth")
    ap.add_argument("--speed", action="store_true", help="time 30k, 100k and 1M-vertex heads")
    ap.add_argument("--repeat", type=int, default=1, help="runs per speed size (the median is quoted)")
    ap.add_argument("--contact-sheet", type=Path, default=None, metavar="DIR")
    ap.add_argument("--speed-one", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.speed_one:
        speed_one(args.speed_one, args.method)
        return
    kit = chars.load_kit(TESTDATA)
    print(f"method {args.method}; load {Path('/proc/loadavg').read_text().strip()}")
    if args.characters:
        run_characters(args, kit)
    if args.wild:
        run_wild(args, kit)
    if args.speed:
        run_speed(args)


if __name__ == "__main__":
    main()

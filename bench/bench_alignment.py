"""Benchmark of automatic alignment (`--align auto`): error per mesh and time.

For each training-space head in ../shared, the error of fit_head on the head as it is (truth: the
identity) and on N random copies moved by known similarity transforms (unit m/cm/mm/inch, any of
the six up axes, any yaw, pitch ±20°, roll ±10°, up to 2 m from the origin). The error is the mean
distance, in the training space, between the face-region vertices (within 0.1 m of the nose tip,
in front of z = 0) placed by the estimate and by the truth. The real scans have no exact truth: the
placement of their nose tip and their scale are printed instead. Timing: fit_head on a 25k-vertex
scan and on copies subdivided to 801k and 3.3M vertices.

    .venv/bin/python bench/bench_alignment.py [--copies 20] [--no-timing | --timing-only | --generalisation]
    .venv/bin/python bench/bench_alignment.py --candidates testdata/thanos.ply   # every refined pose of one head
    .venv/bin/python bench/bench_alignment.py --real-scans   # the real scans against a template fit (no truth)

--generalisation: the BIWI and Multiface references are measured on the very heads above (the one
template of each dataset that ../shared holds), so their figures are in-sample. This prints what
argues beyond that: (1) leave-one-out for the two FLAME-topology heads (the FLAME reference measured
on the other one alone, BIWI's and Multiface's still competing); (2) every dataset's head with its
proportions changed by 5 % (wider, narrower, longer, shorter, deeper, shallower about its nose tip:
another identity, placed as its dataset places faces) and its surface roughened by 0.5 mm of noise
along the normals, each moved by one random transform; truth: the changed head as it stands.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from scantalk_addon.errors import AlignmentError  # noqa: E402
from scantalk_addon.align.headfit import fit_head  # noqa: E402
from scantalk_addon.mesh.meshio import load_mesh  # noqa: E402

SHARED = Path(os.environ.get("SCANTALK_SHARED_DIR", REPO.parent / "shared"))
TRAINING_HEADS = ["oracle/FLAME_sample.ply", "oracle/flame_decimated.ply",
                  "testdata/vocaset_FaceTalk_170725_00137_TA.ply", "testdata/biwi_F1.obj",
                  "testdata/multiface_20180226.ply", "testdata/thanos.ply"]
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254}
UPS = [np.eye(3)]  # rotations taking the training +Y to each of the six axes


def _rot(axis: int, deg: float) -> np.ndarray:
    """Right-handed rotation by `deg` degrees about one axis (0, 1, 2)."""
    return Rotation.from_euler("xyz"[axis], deg, degrees=True).as_matrix()


UP_ROTATIONS = {"+Y": np.eye(3), "-Y": _rot(0, 180), "+Z": _rot(0, 90), "-Z": _rot(0, -90),
                "+X": _rot(2, -90), "-X": _rot(2, 90)}


def random_transform(rng: np.random.Generator) -> tuple[str, np.ndarray]:
    """(label, 4x4) training space -> mesh coordinates."""
    unit = rng.choice(list(UNITS))
    up = rng.choice(list(UP_ROTATIONS))
    yaw, pitch, roll = rng.uniform(0, 360), rng.uniform(-20, 20), rng.uniform(-10, 10)
    r = UP_ROTATIONS[up] @ _rot(1, yaw) @ _rot(0, pitch) @ _rot(2, roll)
    direction = rng.normal(size=3)
    t = direction / np.linalg.norm(direction) * rng.uniform(0, 2.0)
    m = np.eye(4)
    m[:3, :3] = r / UNITS[unit]
    m[:3, 3] = t / UNITS[unit]
    return f"{unit:>4} up {up} yaw {yaw:5.1f} pitch {pitch:+5.1f} roll {roll:+5.1f} |t| {np.linalg.norm(t):.2f} m", m


def face_region(v: np.ndarray) -> np.ndarray:
    nose = v[np.argmax(v[:, 2] - 10 * np.abs(v[:, 0]))]
    return (np.linalg.norm(v - nose, axis=1) < 0.1) & (v[:, 2] > 0.0)


def apply(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    return v @ m[:3, :3].T + m[:3, 3]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--copies", type=int, default=20)
    ap.add_argument("--no-timing", action="store_true")
    ap.add_argument("--timing-only", action="store_true")
    ap.add_argument("--generalisation", action="store_true")
    ap.add_argument("--candidates", metavar="HEAD", help="a head under ../shared: its refined poses, refused or not")
    ap.add_argument("--real-scans", action="store_true",
                    help="the real scans against a template fit (a stand-in for their missing truth)")
    args = ap.parse_args()
    if args.real_scans:
        real_scans()
        return
    if args.candidates:
        candidates(args.candidates)
        return
    if args.generalisation:
        generalisation(args.copies)
        return
    rng = np.random.default_rng(6)
    if args.timing_only:
        args.copies, heads, scans = 0, [], []
    else:
        heads, scans = TRAINING_HEADS, ["testdata/igl_face.obj", "testdata/decimated-max.obj"]
    print(f"{'mesh':48s} {'as is (mm)':>10s} {'moved: mean':>11s} {'max (mm)':>9s} {'conf':>5s} {'reference':>9s}")
    for name in heads:
        mesh = load_mesh(SHARED / name)
        v, f = mesh.vertices, mesh.triangles
        face = face_region(v)
        try:
            fit = fit_head(v, f)
            err0, confs = np.linalg.norm(fit.transform.to_network(v)[face] - v[face], axis=1).mean() * 1000, [fit.confidence]
        except AlignmentError:
            err0, confs = np.inf, []
        errs: list[float] = []
        refs = [fit.reference] if confs else []
        worst = ""
        for _ in range(args.copies):
            label, m = random_transform(rng)
            moved = apply(m, v)
            try:
                fit_m = fit_head(moved, f)
            except AlignmentError as exc:
                errs.append(np.inf)
                worst = f"refused: {label}: {exc}"
                continue
            e = np.linalg.norm(fit_m.transform.to_network(moved)[face] - v[face], axis=1).mean() * 1000
            if not errs or e > max(errs):
                worst = label
            errs.append(e)
            confs.append(fit_m.confidence)
            refs.append(fit_m.reference)
        conf = f"{min(confs):5.2f}" if confs else "  -  "
        refs = "/".join(sorted(set(refs))) or "-"
        print(f"{name:48s} {err0:10.2f} {np.mean(errs):11.2f} {np.max(errs):9.2f} {conf} {refs:>9s}   worst: {worst[:100]}")
    for name in scans:
        mesh = load_mesh(SHARED / name)
        try:
            fit = fit_head(mesh.vertices, mesh.triangles)
        except AlignmentError as exc:
            print(f"{name:48s} refused: {str(exc)[:90]}")
            continue
        net = fit.transform.to_network(mesh.vertices)
        nose = net[np.argmax(net[:, 2])]
        print(f"{name:48s} scale {fit.transform.scale:g}, confidence {fit.confidence:.2f}, reference {fit.reference}, "
              "most forward point at "
              f"{np.round(nose * 1000, 1)} mm (FLAME's nose tip: [-1, -9, 75])")
    if args.no_timing:
        return
    scan = load_mesh(SHARED / "testdata/igl_face.obj")
    v, f = scan.vertices, scan.triangles
    cases = [("25k-vertex scan (igl_face)", v, f)]
    for times in (2, 3):  # midpoint subdivision: 801k and 3.3M vertices (the 1M target lies between)
        sv, sf = _subdivide(v, f, times)
        cases.append((f"igl_face subdivided {times}x", sv, sf))
    for label, cv, cf in cases:
        fit_head(cv, cf)
        walls, cpus = [], []
        for _ in range(3):
            t0, c0 = time.perf_counter(), time.process_time()
            fit_head(cv, cf)
            walls.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - c0)
        print(f"fit_head on {label}, {len(cv)} vertices: median {np.median(walls):.3f} s wall, "
              f"{np.median(cpus):.3f} s CPU (all threads) of 3")


def _error(v: np.ndarray, f: np.ndarray, m: np.ndarray) -> tuple[float, str]:
    """(mean face error in mm, reference) of fit_head on v moved by m; (inf, "refused") when refused."""
    moved = apply(m, v)
    try:
        fit = fit_head(moved, f)
    except AlignmentError:
        return np.inf, "refused"
    face = face_region(v)
    return float(np.linalg.norm(fit.transform.to_network(moved)[face] - v[face], axis=1).mean() * 1000), fit.reference


def candidates(name: str) -> None:
    """The distinct poses fit_head refines for one head as it stands (truth: the identity), whether the fit
    places or refuses it: error, where the training up (+Y) ends, score (median point + depth residual),
    confidence before the up/down-ambiguity factor, and whether the mouth box holds an opening (docs: thanos)."""
    from scantalk_addon.align import headfit, mouth

    mesh = load_mesh(SHARED / name)
    v, f = mesh.vertices, mesh.triangles
    seen = []
    refine = headfit._refine

    def recording(*a, **k):
        seen.append(refine(*a, **k))
        return seen[-1]

    headfit._refine = recording
    try:
        fit = fit_head(v, f)
        print(f"{name}: placed, confidence {fit.confidence:.2f}, reference {fit.reference}")
    except AlignmentError as e:
        print(f"{name}: {str(e).split('; align it by hand')[0]}")
    finally:
        headfit._refine = refine
    face = face_region(v)
    edges = mouth._boundary_edges(f)
    for scale, r, t, dist, depth, ref in seen:
        placed = scale * v @ r.T + t
        box = mouth._in_mouth_box(placed)
        print(f"  pose: {np.linalg.norm(placed[face] - v[face], axis=1).mean() * 1000:6.1f} mm off, its +Y (true up) -> "
              f"{np.array2string(r[:, 1], precision=2, sign='+')}, score {(np.median(dist) + np.median(depth)) * 1000:5.2f} mm, "
              f"confidence at most {headfit._confidence(dist, depth, 0.0):.2f} (before the symmetry and up/down factors), "
              f"{ref.name}, mouth opening edges {int((box[edges[:, 0]] & box[edges[:, 1]]).sum())}")


def generalisation(copies: int) -> None:
    from scantalk_addon.align import headfit, surface
    from tools.measure_face_points import DATASETS, measure

    rng = np.random.default_rng(66)
    moves = [random_transform(rng)[1] for _ in range(max(1, min(copies, 3)))]
    shipped = headfit.REFERENCES
    print("leave-one-out: the FLAME reference measured on the other FLAME-topology head only")
    flame_heads = list(DATASETS["flame"])
    for name in flame_heads:
        others = {h: 1.0 for h in flame_heads if h != name}
        headfit.REFERENCES = (headfit.Reference.from_points("flame", measure(others, SHARED)),) + shipped[1:]
        try:
            mesh = load_mesh(SHARED / name)
            res = [_error(mesh.vertices, mesh.triangles, m) for m in moves]
        finally:
            headfit.REFERENCES = shipped
        print(f"  {name:46s} mean {np.mean([e for e, _ in res]):6.2f} mm, max {max(e for e, _ in res):6.2f} mm, "
              f"reference {'/'.join(sorted({r for _, r in res}))}")
    print("changed proportions (5 %, about the nose tip) + 0.5 mm normal noise, one random move each:")
    changes = [(1.05, 1, 1), (0.95, 1, 1), (1, 1.05, 1), (1, 0.95, 1), (1, 1, 1.05), (1, 1, 0.95)]
    for name in ["testdata/vocaset_FaceTalk_170725_00137_TA.ply", "testdata/biwi_F1.obj",
                 "testdata/multiface_20180226.ply", "testdata/thanos.ply"]:
        mesh = load_mesh(SHARED / name)
        v, f = mesh.vertices, mesh.triangles
        nose = v[np.argmax(v[:, 2] - 10 * np.abs(v[:, 0]))]
        _, normals = surface._face_geometry(v, f)
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
        errs, refs = [], []
        for k, sc in enumerate(changes):
            changed = nose + (v - nose) * np.array(sc, dtype=np.float64)
            changed = changed + normals * rng.normal(0.0, 0.0005, size=(len(v), 1))
            e, r = _error(changed, f, moves[k % len(moves)])
            errs.append(e)
            refs.append(r)
        print(f"  {name:46s} " + " ".join(f"{e:5.2f}" for e in errs) + f"  mm (mean {np.mean(errs):.2f}), "
              f"references {'/'.join(refs)}")


#: human heads in FLAME's placement whose surfaces stand in for the real scans' missing truth
TEMPLATES = ["oracle/FLAME_sample.ply", "testdata/vocaset_FaceTalk_170725_00137_TA.ply"]


def _onto_template(p: np.ndarray, template) -> np.ndarray:
    """4x4 rigid training -> training: point-to-plane ICP of the face points p onto a template head's surface
    (nearest vertex and its normal; the 20 % farthest pairs left out each step), from where p stands."""
    from scipy.spatial import cKDTree

    tv, tn = np.asarray(template.vertices), np.asarray(template.vertex_normals)
    tree = cKDTree(tv)
    m = np.eye(4)
    for _ in range(40):
        q = apply(m, p)
        d, j = tree.query(q)
        keep = d <= np.quantile(d, 0.8)
        q, n, g = q[keep], tn[j[keep]], tv[j[keep]]
        a = np.concatenate([np.cross(q, n), n], axis=1)
        x = np.linalg.lstsq(a, ((g - q) * n).sum(1), rcond=None)[0]
        step = np.eye(4)
        step[:3, :3] = Rotation.from_rotvec(x[:3]).as_matrix()
        step[:3, 3] = x[3:]
        m = step @ m
        if np.linalg.norm(x) < 1e-7:
            break
    return m


def real_scans() -> None:
    """The real scans have no exact truth. As a stand-in, each one's placed face is fitted rigidly (its
    unit kept) onto the surface of a human head in FLAME's placement, and the mean face distance between
    the two placements is printed. First the stand-in's own error: a FLAME-kind head with a known
    truth, placed by fit_head from a moved copy, then fitted onto the *other* template the same way
    (what the template fit adds or removes against the truth)."""
    import trimesh

    templates = {name: trimesh.load(SHARED / name, process=False) for name in TEMPLATES}
    rng = np.random.default_rng(11)
    print("the stand-in on heads with truth (mm: fit_head vs truth, template fit vs truth, fit_head vs template fit):")
    for name in ["oracle/FLAME_sample.ply", "oracle/flame_decimated.ply", "testdata/vocaset_FaceTalk_170725_00137_TA.ply"]:
        mesh = load_mesh(SHARED / name)
        v, f = mesh.vertices, mesh.triangles
        _, m = random_transform(rng)
        moved = apply(m, v)
        placed = fit_head(moved, f).transform.to_network(moved)
        face = face_region(v)
        fit_err = np.linalg.norm(placed[face] - v[face], axis=1).mean() * 1000
        for tname, template in templates.items():
            if Path(tname).name[:5].lower() == Path(name).name[:5].lower():
                continue  # never a head against itself (the decimated FLAME is the FLAME sample's)
            t = apply(_onto_template(placed[face], template), placed)
            print(f"  {name:46s} onto {Path(tname).name:38s} {fit_err:5.2f} "
                  f"{np.linalg.norm(t[face] - v[face], axis=1).mean() * 1000:5.2f} "
                  f"{np.linalg.norm(t[face] - placed[face], axis=1).mean() * 1000:5.2f}")
    print("real scans (mm: fit_head vs the template fit of its placement):")
    for name in ["testdata/igl_face.obj", "testdata/decimated-max.obj"]:
        mesh = load_mesh(SHARED / name)
        fit = fit_head(mesh.vertices, mesh.triangles)
        placed = fit.transform.to_network(mesh.vertices)
        face = face_region(placed)
        errs = []
        for template in templates.values():
            t = apply(_onto_template(placed[face], template), placed)
            errs.append(np.linalg.norm(t[face] - placed[face], axis=1).mean() * 1000)
        print(f"  {name:46s} " + "  ".join(f"{Path(t).name[:12]} {e:5.2f}" for t, e in zip(TEMPLATES, errs))
              + f"   mean {np.mean(errs):5.2f}  ({face.sum()} face vertices, confidence {fit.confidence:.2f})")


def _subdivide(v: np.ndarray, f: np.ndarray, times: int) -> tuple[np.ndarray, np.ndarray]:
    """Midpoint subdivision, `times` times (duplicate edge midpoints are fine for timing)."""
    for _ in range(times):
        a, b, c = f[:, 0], f[:, 1], f[:, 2]
        n = len(v)
        mids = np.concatenate([(v[a] + v[b]) / 2, (v[b] + v[c]) / 2, (v[c] + v[a]) / 2])
        ab, bc, ca = n + np.arange(len(f)), n + len(f) + np.arange(len(f)), n + 2 * len(f) + np.arange(len(f))
        v = np.concatenate([v, mids])
        f = np.concatenate([np.stack([a, ab, ca], 1), np.stack([ab, b, bc], 1), np.stack([ca, bc, c], 1),
                            np.stack([ab, bc, ca], 1)])
    return v, f


if __name__ == "__main__":
    main()

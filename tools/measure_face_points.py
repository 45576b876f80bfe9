"""Measure the face reference points that scantalk_addon/align/reference.py ships (run from the repo root).

The training space is the union of three datasets' placements (VOCASET/FLAME, BIWI, Multiface),
which differ by 1-2 cm and 5-10 degrees of pitch, so one reference per dataset ships. For each head
of a dataset (in the training space), the front-most surface point on a ray along -Z at each (x, y)
of a coarse grid (midline, cheeks, temples) is found; the printed numbers are the per-point means
over the dataset's heads, left and right averaged. A point is left out of a dataset's reference when
a ray misses one of its heads (the edge of a face-only mask) or passes through the open mouth (it
then lands > 15 mm behind the points above and below it on the column); its mirror twin goes too.
These are measured positions, not a mesh: no geometry ships beyond these averages.

    .venv/bin/python tools/measure_face_points.py [--dataset flame|biwi|multiface|character] [--heads a.ply ...]
    .venv/bin/python tools/measure_face_points.py --ears      # where each head's ears sit (docs: thanos)
    .venv/bin/python tools/measure_face_points.py --features  # nose, mouth, lips, eyes, ears: could they place thanos?

--heads measures one reference from other heads (a leave-one-out check: bench/bench_alignment.py
--leave-one-out uses measure() directly).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from scantalk_addon.mesh.meshio import load_mesh  # noqa: E402

SHARED = Path(os.environ.get("SCANTALK_SHARED_DIR", REPO.parent / "shared"))
#: the heads each shipped reference is measured on (weights of the mean). One template each for BIWI
#: and Multiface is all ../shared holds: those two references are measured on the very head the
#: benchmark moves (in-sample; docs/alignment.md says what argues for them beyond that)
DATASETS = {
    "flame": {"oracle/FLAME_sample.ply": 1.0, "testdata/vocaset_FaceTalk_170725_00137_TA.ply": 1.0},
    "biwi": {"testdata/biwi_F1.obj": 1.0},
    "multiface": {"testdata/multiface_20180226.ply": 1.0},
    # not a dataset: the sculpted character the ScanTalk examples place in the training space (the
    # fallback for heads no dataset's reference places; reference.CHARACTER_POINTS_M)
    "character": {"testdata/thanos.ply": 1.0},
}

GRID = ([(0.0, y) for y in np.arange(-0.09, 0.0701, 0.005)]
        + [(sx * 0.03, y) for sx in (-1, 1) for y in (-0.06, -0.04, -0.02, 0.0, 0.02, 0.06)]  # 0.04: eye sockets
        + [(sx * 0.055, y) for sx in (-1, 1) for y in (-0.04, 0.0, 0.04)])
GRID = [(round(float(x), 3), round(float(y), 3)) for x, y in GRID]

#: a grid point this far behind both its column neighbours looked through the open mouth
_MOUTH_GAP_M = 0.015


def front_z(v: np.ndarray, f: np.ndarray, x: float, y: float) -> float:
    """z of the front-most triangle hit by the ray through (x, y) along -Z (NaN when none)."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    d = (b[:, 1] - c[:, 1]) * (a[:, 0] - c[:, 0]) + (c[:, 0] - b[:, 0]) * (a[:, 1] - c[:, 1])
    ok = np.abs(d) > 1e-14
    with np.errstate(divide="ignore", invalid="ignore"):
        l1 = ((b[:, 1] - c[:, 1]) * (x - c[:, 0]) + (c[:, 0] - b[:, 0]) * (y - c[:, 1])) / d
        l2 = ((c[:, 1] - a[:, 1]) * (x - c[:, 0]) + (a[:, 0] - c[:, 0]) * (y - c[:, 1])) / d
    l3 = 1 - l1 - l2
    hit = ok & (l1 >= 0) & (l2 >= 0) & (l3 >= 0)
    if not hit.any():
        return float("nan")
    z = l1 * a[:, 2] + l2 * b[:, 2] + l3 * c[:, 2]
    return float(z[hit].max())


def _through_mouth(z: np.ndarray) -> np.ndarray:
    """(P,) True where a grid point lies > _MOUTH_GAP_M behind its neighbours above and below on its column."""
    bad = np.zeros(len(GRID), dtype=bool)
    for i, (x, _y) in enumerate(GRID):
        col = sorted((yy, j) for j, (xx, yy) in enumerate(GRID) if xx == x)
        k = [j for _, j in col].index(i)
        nb = [col[m][1] for m in (k - 1, k + 1) if 0 <= m < len(col)]
        bad[i] = bool(nb) and all(z[j] - z[i] > _MOUTH_GAP_M for j in nb)
    return bad


def measure(heads: dict[str, float], shared: Path = SHARED, verbose: bool = False) -> np.ndarray:
    """(K, 3) reference points, metres: the weighted mean over `heads` (paths under shared -> weight)."""
    rows = []
    for name in heads:
        m = load_mesh(shared / name)
        z = np.array([front_z(m.vertices, m.triangles, x, y) for x, y in GRID])
        rows.append(np.where(_through_mouth(z), np.nan, z))
    z = np.array(rows)
    if verbose:
        for name, r in zip(heads, z):  # (unweighted mean here: only a spread indicator)
            print(f"#   {name}: mean |dz| {np.nanmean(np.abs(r - np.nanmean(z, 0))) * 1000:.1f} mm")
    ok = np.isfinite(z).all(axis=0)
    mirror = [GRID.index((-x, y)) if x else i for i, (x, y) in enumerate(GRID)]
    ok &= ok[mirror]
    w = np.array(list(heads.values()))[:, None]
    mean = (np.where(np.isfinite(z), z, 0.0) * w).sum(axis=0) / w.sum()
    mean = 0.5 * (mean + mean[mirror])  # a face is symmetric: average each left point with its right twin
    grid = np.array(GRID)
    return np.column_stack([grid[ok], mean[ok]])


EAR_HEADS = ["oracle/FLAME_sample.ply", "testdata/vocaset_FaceTalk_170725_00137_TA.ply",
             "testdata/multiface_20180226.ply", "testdata/thanos.ply"]


def print_ears() -> None:
    """Per head and side: the outermost vertex at ear height behind the face, and the mean y, z of the
    vertices within 8 mm (in x) of it: the ear, in the training space."""
    for name in EAR_HEADS:
        v = load_mesh(SHARED / name).vertices
        sel = np.flatnonzero((v[:, 1] > -0.05) & (v[:, 1] < 0.04) & (v[:, 2] < 0.0) & (v[:, 2] > -0.12))
        out = []
        for side, label in ((1, "right"), (-1, "left")):
            x = side * v[sel, 0]
            ear = sel[x > x.max() - 0.008]
            tip = v[sel[np.argmax(x)]] * 1000
            out.append(f"{label}: tip ({tip[0]:+.0f}, {tip[1]:+.0f}, {tip[2]:+.0f}) mm, ear y {v[ear, 1].mean() * 1000:+.0f} "
                       f"z {v[ear, 2].mean() * 1000:+.0f} mm")
        print(f"{name:48s} " + "; ".join(out))


FEATURE_HEADS = {"flame": "oracle/FLAME_sample.ply", "vocaset": "testdata/vocaset_FaceTalk_170725_00137_TA.ply",
                 "biwi": "testdata/biwi_F1.obj", "multiface": "testdata/multiface_20180226.ply",
                 "thanos": "testdata/thanos.ply"}
#: feature sets tried as the thing a hand placement matched (docs/alignment.md, thanos)
FEATURE_SETS = (("nose tip",), ("eye sockets",), ("ears",), ("mouth corners", "lip line centre"),
                ("mouth corners", "lip line centre", "upper lip front", "lower lip front"),
                ("nose tip", "eye sockets", "ears"), ("nose tip", "upper lip front", "eye sockets", "ears"))


def features(v: np.ndarray, f: np.ndarray) -> dict[str, np.ndarray]:
    """Anatomical features of a head in the training space, (x, y, z) metres on the midline (x = 0; the
    paired ones are left and right averaged): the nose tip (front-most midline vertex, |y| < 3 cm), the
    mouth (every training head and thanos has an opening: its boundary in mouth.py's mouth box) -- the
    corners (its outermost boundary vertices), the lip-line centre (the middle of the opening on the
    midline), the upper and lower lips' front-most points within 15 mm of it; the eye sockets (deepest
    front point at x = +-33 mm, y -5..40 mm) and the ears (as print_ears)."""
    from scantalk_addon.align import mouth

    d = {}
    sel = np.flatnonzero((np.abs(v[:, 0]) < 0.005) & (np.abs(v[:, 1]) < 0.03))
    d["nose tip"] = v[sel[np.argmax(v[sel, 2])]]
    be = mouth._boundary_edges(f)
    box = mouth._in_mouth_box(v)
    hole = v[np.unique(be[box[be[:, 0]] & box[be[:, 1]]].ravel())]
    if len(hole):
        left, right = hole[np.argmin(hole[:, 0])], hole[np.argmax(hole[:, 0])]
        d["mouth corners"] = np.array([0.0, (left[1] + right[1]) / 2, (left[2] + right[2]) / 2])
        mid = hole[np.abs(hole[:, 0]) < 0.005]
        top, bottom = mid[:, 1].max(), mid[:, 1].min()
        d["lip line centre"] = np.array([0.0, (top + bottom) / 2, mid[:, 2].mean()])
        for name, ys in (("upper lip front", np.arange(top, top + 0.015, 0.001)),
                         ("lower lip front", np.arange(bottom - 0.015, bottom, 0.001))):
            z = np.array([front_z(v, f, 0.0, y) for y in ys])
            d[name] = np.array([0.0, ys[np.nanargmax(z)], np.nanmax(z)])
    ys = np.arange(-0.005, 0.0401, 0.001)
    z = np.array([0.5 * (front_z(v, f, 0.033, y) + front_z(v, f, -0.033, y)) for y in ys])
    if np.isfinite(z).any() and np.nanmin(z) > 0.0:  # (Multiface: the ray passes through an open eye)
        d["eye sockets"] = np.array([0.0, ys[np.nanargmin(z)], np.nanmin(z)])
    sel = np.flatnonzero((v[:, 1] > -0.05) & (v[:, 1] < 0.04) & (v[:, 2] < 0.0) & (v[:, 2] > -0.12))
    ears = [v[sel[s * v[sel, 0] > (s * v[sel, 0]).max() - 0.008]].mean(0) for s in (1, -1)] if len(sel) else []
    if ears and max(e[2] for e in ears) < -0.03:  # (the BIWI mask has no ears: its outermost points are its edge)
        d["ears"] = np.array([0.0, (ears[0][1] + ears[1][1]) / 2, (ears[0][2] + ears[1][2]) / 2])
    return d


def print_features() -> None:
    """Each head's features (y, z mm) and thanos's offset from the FLAME/VOCASET mean; then, per feature
    set, the error (bench_alignment.py's measure) of thanos placed by shifting its features onto
    FLAME's/VOCASET's (it sits at its true placement as stored: the offset is the error), and of each
    FLAME head shifted onto the other one's (leave-one-out: how well the feature holds FLAME's placement)."""
    sys.path.insert(0, str(REPO / "bench"))
    from bench_alignment import face_region

    meshes = {k: load_mesh(SHARED / p) for k, p in FEATURE_HEADS.items()}
    feats = {k: features(m.vertices, m.triangles) for k, m in meshes.items()}
    ref = {n: (feats["flame"][n] + feats["vocaset"][n]) / 2 for n in feats["flame"]}
    print("feature (y, z mm)  " + "".join(f"{k:>16s}" for k in FEATURE_HEADS) + "   thanos - FLAME/VOCASET mean")
    for n in ref:
        cells = "".join(f"  ({feats[k][n][1] * 1e3:+5.1f},{feats[k][n][2] * 1e3:+5.1f})" if n in feats[k]
                        else f"{'n/a':>16s}" for k in FEATURE_HEADS)
        d = (feats["thanos"][n] - ref[n]) * 1e3
        print(f"{n:18s}{cells}   dy {d[1]:+5.1f} dz {d[2]:+5.1f}  |{np.linalg.norm(d):4.1f}|")

    def err(k: str, shift: np.ndarray) -> float:  # a pure shift: every face vertex moves by it
        v = meshes[k].vertices
        return float(np.linalg.norm(np.broadcast_to(shift, v[face_region(v)].shape), axis=1).mean() * 1e3)

    print("placed by shifting the feature set onto the reference's (mm off, face region):")
    for names in FEATURE_SETS:
        def shift(k: str, onto: dict, names: tuple = names) -> np.ndarray:
            return np.mean([onto[n] - feats[k][n] for n in names], axis=0)
        print(f"  {' + '.join(names):66s} thanos {err('thanos', shift('thanos', ref)):5.1f}   "
              f"FLAME sample onto VOCASET {err('flame', shift('flame', feats['vocaset'])):4.1f}   "
              f"VOCASET onto FLAME sample {err('vocaset', shift('vocaset', feats['flame'])):4.1f}   thanos onto "
              + ", ".join(f"{k} {err('thanos', shift('thanos', feats[k])):4.1f}" if all(n in feats[k] for n in names)
                          else f"{k} n/a" for k in ("biwi", "multiface")))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", choices=list(DATASETS), action="append")
    ap.add_argument("--heads", nargs="+", help="measure one reference from these heads (paths under ../shared)")
    ap.add_argument("--ears", action="store_true")
    ap.add_argument("--features", action="store_true")
    args = ap.parse_args()
    if args.features:
        print_features()
        return
    if args.ears:
        print_ears()
        return
    jobs = {"custom": dict.fromkeys(args.heads, 1.0)} if args.heads else {k: DATASETS[k] for k in args.dataset or DATASETS}
    for key, heads in jobs.items():
        print(f"# {key}: {', '.join(heads)}")
        points = measure(heads, verbose=True)
        print(f"{key.upper()}_POINTS_M = np.array([")
        for x, y, z in points:
            print(f"    [{x:+.3f}, {y:+.3f}, {z:+.4f}],")
        print("])")


if __name__ == "__main__":
    main()

"""Benchmark of automatic alignment (`--align auto`): error per mesh and time.

For each training-space head in ../shared, the error of fit_head on the head as it is (truth: the
identity) and on N random copies moved by known similarity transforms (unit m/cm/mm/inch, any of
the six up axes, any yaw, pitch ±20°, roll ±10°, up to 2 m from the origin). The error is the mean
distance, in the training space, between the face-region vertices (within 0.1 m of the nose tip,
in front of z = 0) placed by the estimate and by the truth. The real scans have no exact truth: the
placement of their nose tip and their scale are printed instead. Timing: fit_head on a 25k-vertex
scan and on copies subdivided to 801k and 3.3M vertices.

    .venv/bin/python bench/bench_alignment.py [--copies 20] [--no-timing | --timing-only]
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
from scantalk_addon.headfit import fit_head  # noqa: E402
from scantalk_addon.meshio import load_mesh  # noqa: E402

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
    args = ap.parse_args()
    rng = np.random.default_rng(6)
    if args.timing_only:
        args.copies, heads, scans = 0, [], []
    else:
        heads, scans = TRAINING_HEADS, ["testdata/igl_face.obj", "testdata/decimated-max.obj"]
    print(f"{'mesh':48s} {'as is (mm)':>10s} {'moved: mean':>11s} {'max (mm)':>9s} {'conf':>5s}")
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
        conf = f"{min(confs):5.2f}" if confs else "  -  "
        print(f"{name:48s} {err0:10.2f} {np.mean(errs):11.2f} {np.max(errs):9.2f} {conf}   worst: {worst[:110]}")
    for name in scans:
        mesh = load_mesh(SHARED / name)
        try:
            fit = fit_head(mesh.vertices, mesh.triangles)
        except AlignmentError as exc:
            print(f"{name:48s} refused: {str(exc)[:90]}")
            continue
        net = fit.transform.to_network(mesh.vertices)
        nose = net[np.argmax(net[:, 2])]
        print(f"{name:48s} scale {fit.transform.scale:g}, confidence {fit.confidence:.2f}, most forward point at "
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

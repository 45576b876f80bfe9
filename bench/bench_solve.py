"""Benchmark of the rig solve (scantalk_addon/solve/solver.py) on the ICT Face Model's 53 keys × 26,719 vertices.

Prints, for the issue-19 targets:
- speed: a 3,600-frame (2-minute) clip of known weights solved with the default settings: wall seconds per
  stage (project = BᵀR(M − n), qp = the whole-clip bounded solve, residual = the per-vertex check), median of
  --repeat runs, and the load average;
- recovery: mean/max |Δw| and the mesh's max error (mm) with the defaults, with full-strength smoothing on every
  frame (smooth_residual=0, the first version's defaults) and with smoothing and symmetry off, on two draws of
  known weights, and on a copy of the rig in mm, Z up, vertices shuffled, keys renamed to Live Link's spelling;
- symmetry, max |w_L − w_R| over the pairs, three readings: (a) symmetric weights -> motion on ICT -> solve;
  (b) a rig whose right keys are mirror images of its left keys (rig_motion.mirror_rig) with a mirror-symmetric
  motion; (c) ICT's own keys with a mirror-symmetric motion (no symmetric exact solution: the keys are not mirrors);
- temporal: with --motion (a .npy of the network's output on the rig, e.g. from `animate --mesh ict.ply`),
  mean |Δ²w| and residual RMS with the default smoothing against none.

    flock /tmp/scantalk-bench.lock .venv/bin/python bench/bench_solve.py [--frames 3600] [--repeat 3]
        [--motion ict_network_output.npy]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests" / "engine" / "solve"))

from rig_motion import known_weights, load_ict, mirror_map, mirror_rig, mirrored, motion_of  # noqa: E402

from scantalk_addon.solve.names import match_rig  # noqa: E402
from scantalk_addon.solve.solver import Rig, SolveSettings, solve  # noqa: E402

EXACT = SolveSettings(symmetry=0.0, smooth_acceleration=0.0)
FULL_SMOOTHING = SolveSettings(smooth_residual=0.0)
DIRECTIONS = (("jawLeft", "jawRight"), ("mouthLeft", "mouthRight"))


def recovery(rig: Rig, motion: np.ndarray, truth: np.ndarray, settings: SolveSettings, mm: float) -> str:
    got = solve(rig, motion, 30, settings, mm_per_unit=mm)
    err = np.abs(got.weights - truth)
    return f"mean |dw| {err.mean():.4f}  max |dw| {err.max():.3f}  mesh max {got.residual_mm.max:.3f} mm"


def _draw(neutral, deltas, names, match, seed: int, frames: slice) -> tuple[np.ndarray, np.ndarray]:
    weights = known_weights(frames.stop, names, match.exclusive, seed=seed, lengths=(15, 60))
    return weights, motion_of(neutral, deltas, weights)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=3600)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--motion", type=Path, help="the network's output on the ICT rig (.npy, T×V×3, cm)")
    args = ap.parse_args()
    neutral, deltas, names, _ = load_ict(REPO.parent / "shared" / "testdata")
    rig = Rig.from_arrays(neutral, deltas, names)
    match = match_rig(names)
    print(f"rig: {len(names)} keys x {len(neutral)} vertices; load {os.getloadavg()[0]:.2f}")

    truth = known_weights(args.frames, names, match.exclusive, seed=11, lengths=(15, 60))
    motion = motion_of(neutral, deltas, truth)
    runs = []
    for _ in range(args.repeat):
        got = solve(rig, motion, 30, mm_per_unit=10.0)
        runs.append(got.timings)
    med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    print(f"speed, {args.frames} frames: " + "  ".join(f"{k} {v:.2f} s" for k, v in med.items())
          + f"  total {sum(med.values()):.2f} s  ({got.iterations} iterations)  load {os.getloadavg()[0]:.2f}")

    short = slice(0, min(600, args.frames))
    for seed, (w, m) in ((11, (truth[short], motion[short])), (7, _draw(neutral, deltas, names, match, 7, short))):
        print(f"recovery, draw {seed}, defaults:                 " + recovery(rig, m, w, SolveSettings(), 10.0))
        print(f"recovery, draw {seed}, full smoothing everywhere: " + recovery(rig, m, w, FULL_SMOOTHING, 10.0))
        print(f"recovery, draw {seed}, no smooth/symmetry:        " + recovery(rig, m, w, EXACT, 10.0))
    rng = np.random.default_rng(0)
    order = rng.permutation(len(neutral))
    rot = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    renamed = [n.replace("_L", "Left").replace("_R", "Right") for n in names]
    other = Rig.from_arrays((neutral @ rot.T * 10.0)[order], (deltas @ rot.T * 10.0)[:, order],
                            [n[0].upper() + n[1:] for n in renamed])
    moved = (motion[short] @ rot.T * 10.0)[:, order].astype(np.float32)
    print("recovery, mm/Z-up/shuffled/renamed, defaults: " + recovery(other, moved, truth[short], SolveSettings(), 1.0))

    sym = truth[short].copy()
    for a, b in match.pairs:
        sym[:, b] = sym[:, a]
    sym[:, [names.index(n) for pair in DIRECTIONS for n in pair]] = 0.0  # a symmetric face does not look aside
    mirror = mirror_map(neutral)

    def symmetric_motion(keys: np.ndarray) -> np.ndarray:
        disp = motion_of(neutral, keys, sym) - neutral
        return (neutral + 0.5 * (disp + mirrored(disp, mirror))).astype(np.float32)

    mirror_keys = mirror_rig(neutral, deltas, names, match.pairs, DIRECTIONS)
    worst = max(float(np.abs(deltas[b] - mirrored(deltas[a], mirror)).max() / np.abs(deltas[a]).max())
                for a, b in match.pairs)
    print(f"symmetry: ICT's right keys differ from their mirrored left keys by up to {100 * worst:.0f}% of the key")
    readings = (("(a) symmetric weights -> ICT motion", rig, motion_of(neutral, deltas, sym)),
                ("(b) mirror-image rig, mirror-symmetric motion", Rig.from_arrays(neutral, mirror_keys, names),
                 symmetric_motion(mirror_keys)),
                ("(c) ICT's keys, mirror-symmetric motion", rig, symmetric_motion(deltas)))
    for label, on, moving in readings:
        got = solve(on, moving, 30)
        gaps = {names[a]: float(np.abs(got.weights[:, a] - got.weights[:, b]).max()) for a, b in match.pairs}
        key = max(gaps, key=gaps.get)
        print(f"symmetry {label}: max |wL - wR| {gaps[key]:.4f} ({key})")

    if args.motion:
        net = np.load(args.motion, allow_pickle=False)
        rough = solve(rig, net, 30, SolveSettings(smooth_acceleration=0.0), mm_per_unit=10.0)
        smooth = solve(rig, net, 30, mm_per_unit=10.0)
        d2 = [np.abs(np.diff(s.weights.astype(np.float64), n=2, axis=0)).mean() for s in (rough, smooth)]
        print(f"temporal, network output ({len(net)} frames): mean |d2w| {d2[0]:.5f} -> {d2[1]:.5f} "
              f"({100 * (1 - d2[1] / d2[0]):.0f}% lower), residual rms {rough.residual_mm.rms:.3f} -> "
              f"{smooth.residual_mm.rms:.3f} mm ({100 * (smooth.residual_mm.rms / rough.residual_mm.rms - 1):+.2f}%)")


if __name__ == "__main__":
    main()

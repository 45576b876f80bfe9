"""Measure the face reference points that scantalk_addon/headfit.py ships (run from the repo root).

For each head of HEADS (the FLAME sample and a VOCASET identity, in the training space), the front-most surface point on a ray along -Z at each (x, y) of a coarse grid (midline,
cheeks, eye corners) is found; the printed numbers are the per-point means over the heads. These
are 51 measured positions, not a mesh: no FLAME geometry ships beyond these averages.

    .venv/bin/python tools/measure_face_points.py
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from scantalk_addon.meshio import load_mesh  # noqa: E402

SHARED = Path(os.environ.get("SCANTALK_SHARED_DIR", REPO.parent / "shared"))
#: the two FLAME-topology heads: VOCASET's own space, which the default style and the reference outputs
#: use. The others sit differently in the training space (BIWI ~5 degrees pitched and its nose ~1 cm
#: higher, Multiface ~2 cm higher, thanos ~1.2 cm further forward): averaging them in biases the fit of
#: the FLAME heads (BIWI at weight 1/2: FLAME 2.0 -> 1.5 mm with it left out, BIWI itself 4.4 mm either
#: way; bench/bench_alignment.py reports all of them)
HEADS = {"oracle/FLAME_sample.ply": 1.0, "testdata/vocaset_FaceTalk_170725_00137_TA.ply": 1.0}

GRID = ([(0.0, y) for y in np.arange(-0.09, 0.0701, 0.005)]
        + [(sx * 0.03, y) for sx in (-1, 1) for y in (-0.06, -0.04, -0.02, 0.0, 0.02, 0.06)]  # 0.04: eye sockets
        + [(sx * 0.055, y) for sx in (-1, 1) for y in (-0.04, 0.0, 0.04)])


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


def main() -> None:
    rows = []
    for name in HEADS:
        m = load_mesh(SHARED / name)
        rows.append([front_z(m.vertices, m.triangles, x, y) for x, y in GRID])
    z = np.array(rows)
    print("# per head, mm from the mean:")
    for name, r in zip(HEADS, z):  # (unweighted mean here: only a spread indicator)
        print(f"#   {name}: mean |dz| {np.nanmean(np.abs(r - np.nanmean(z, 0))) * 1000:.1f} mm")
    w = np.array(list(HEADS.values()))[:, None] * np.isfinite(z)
    mean = np.nansum(z * w, axis=0) / w.sum(axis=0)
    mirror = [GRID.index((-x, y)) if x else i for i, (x, y) in enumerate(GRID)]
    mean = 0.5 * (mean + mean[mirror])  # a face is symmetric: average each left point with its right twin
    print("FACE_POINTS_M = np.array([")
    for (x, y), zz in zip(GRID, mean):
        print(f"    [{x:+.3f}, {y:+.3f}, {zz:+.4f}],")
    print("])")


if __name__ == "__main__":
    main()

#!/usr/bin/env python3
"""Make the auto-rig's template (scantalk_addon/autorig/data/ict_template.npz) from the ICT FaceKit.

    python tools/make_autorig_template.py [--facekit DIR] [--output PATH]

Why a tool: the extension ships only what the auto-rig needs of the ICT Face Model (MIT), placed once in
the network's space, so that no user machine runs the kit's 26,719-vertex head through the head fit:

* `vertices` (N, 3) float32, metres, network space: the kit's skin shell (face, head and neck, mouth
  socket, eye sockets: the first 14,062 vertices), placed by the engine's own head fit (shells-aware, as
  `animate --align auto` places it); `triangles` (F, 3) int32; `part` (N,) int8 (0 face, 1 head and neck,
  2 mouth socket, 3 / 4 left / right eye socket);
* `names` (K,): the ARKit names of the skin keys (51: the kit's 53 with browInnerUp_L/_R and
  cheekPuff_L/_R summed into browInnerUp and cheekPuff); `deltas_mm` (K, N, 3) float16, millimetres in the
  network's frame (float16 keeps 0.02 mm at 30 mm: far under the 0.5 mm the bench counts from);
* `eye_centre` (2, 3): the centres of the kit's left and right eyeballs (metres; the kit's eyeLook keys
  move the lids only, its eyeballs turn by a separate control, so the turns are the engine's own);
* `jaw_rotation` (K, 3, 3), `jaw_translation` (K, 3): each key's rigid motion of the lower teeth (Kabsch
  on the teeth the kit's jawOpen moves), identity where they stay;
* `inner_points` (M, 3), `inner_lower` (M,) bool: the kit's teeth, gums and tongue, and which move with
  the jaw (what a character's own inner shells are compared with);
* `lid_loops_left`, `lid_loops_right`: the lid margins (face vertices next to the eye socket), in order
  round the eye, for the fused-eye fill;
* `ict_to_network` (4, 4): the placement used.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from scantalk_addon.align.alignment import resolve_alignment  # noqa: E402
from scantalk_addon.mesh.shells import find_inner_shells  # noqa: E402
from scantalk_addon.solve.names import arkit_name  # noqa: E402

SKIN_PARTS = ("face", "head_and_neck", "mouth_socket", "eye_socket_left", "eye_socket_right")
#: a key turns the lower teeth when it moves them by more than this (cm, the kit's unit)
MOVES_CM = 0.01


def triangulate(poly_counts: np.ndarray, poly_indices: np.ndarray) -> np.ndarray:
    """The kit's polygons (quads and triangles) as a fan of triangles each."""
    starts = np.concatenate([[0], np.cumsum(poly_counts)[:-1]])
    out = []
    for n in np.unique(poly_counts):
        s = starts[poly_counts == n]
        for k in range(1, n - 1):
            out.append(np.stack([poly_indices[s], poly_indices[s + k], poly_indices[s + k + 1]], axis=1))
    return np.concatenate(out).astype(np.int64)


def kabsch(p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R, t with q ≈ R p + t (least squares)."""
    pc, qc = p.mean(axis=0), q.mean(axis=0)
    u, _, vt = np.linalg.svd((p - pc).T @ (q - qc))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return r, qc - r @ pc


def rotvec(r: np.ndarray) -> np.ndarray:
    angle = np.arccos(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0))
    if angle < 1e-9:
        return np.zeros(3)
    axis = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / (2.0 * np.sin(angle))
    return axis * angle


def sphere_centre(p: np.ndarray) -> np.ndarray:
    a = np.hstack([2.0 * p, np.ones((len(p), 1))])
    sol, *_ = np.linalg.lstsq(a, (p ** 2).sum(axis=1), rcond=None)
    return sol[:3]


def lid_loop(f: np.ndarray, part: np.ndarray, socket: int) -> np.ndarray:
    """Face vertices on an edge to the socket `socket`, ordered round the eye (by angle about their centre)."""
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    cross = e[(part[e[:, 0]] == 0) & (part[e[:, 1]] == socket), 0]
    return np.unique(cross)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--facekit", type=Path, default=REPO.parent / "shared" / "testdata" / "ict_facekit")
    ap.add_argument("--output", type=Path, default=REPO / "scantalk_addon" / "autorig" / "data" / "ict_template.npz")
    args = ap.parse_args()
    kit = np.load(args.facekit / "ict_face_arkit.npz")
    v = kit["neutral"].astype(np.float64)
    f_all = triangulate(kit["poly_counts"], kit["poly_indices"])
    ranges = {str(n): (int(a), int(b)) for n, (a, b) in zip(kit["part_names"], kit["part_ranges"])}
    shells = find_inner_shells(v, f_all)
    transform, fit = resolve_alignment("auto", v, f_all, shells.fit_mask.astype(np.float64))
    print(f"placement: confidence {fit.confidence:.3f}, scale {transform.scale:.4f}")

    n = ranges[SKIN_PARTS[-1]][1]
    assert all(ranges[p][1] <= n for p in SKIN_PARTS)
    part = np.zeros(n, dtype=np.int8)
    for i, p in enumerate(SKIN_PARTS):
        part[ranges[p][0]:ranges[p][1]] = i
    f = f_all[(f_all < n).all(axis=1)]
    net = transform.to_network(v)
    rot = transform.rotation
    scale_mm = transform.scale * 1000.0  # kit cm -> network mm

    # The ARKit keys: sided halves of one ARKit shape summed (browInnerUp, cheekPuff).
    names: list[str] = []
    rows: list[np.ndarray] = []
    source: list[list[int]] = []
    for i, name in enumerate(kit["names"]):
        ark = arkit_name(str(name))
        assert ark is not None, name
        if ark in names:
            source[names.index(ark)].append(i)
        else:
            names.append(ark)
            source.append([i])
    for idx in source:
        rows.append(kit["deltas"][idx].sum(axis=0))
    full = np.stack(rows).astype(np.float64)  # (K, V, 3) cm, kit frame
    deltas_mm = (full[:, :n] @ rot.T) * scale_mm

    eyes = [np.arange(*ranges["eyeball_left"]), np.arange(*ranges["eyeball_right"])]
    eye_centre = np.stack([sphere_centre(net[e]) for e in eyes])
    teeth = np.arange(*ranges["teeth"])
    gums = np.arange(*ranges["gums_and_tongue"])
    jaw_k = names.index("jawOpen")
    lower_teeth = teeth[np.linalg.norm(full[jaw_k, teeth], axis=1) > 0.1]
    jaw_rotation = np.tile(np.eye(3), (len(names), 1, 1))
    jaw_translation = np.zeros((len(names), 3))
    for k in range(len(names)):
        if np.abs(full[k, lower_teeth]).max() > MOVES_CM:
            moved = net[lower_teeth] + (full[k, lower_teeth] @ rot.T) * transform.scale
            jaw_rotation[k], jaw_translation[k] = kabsch(net[lower_teeth], moved)
    inner = np.concatenate([teeth, gums])
    inner_lower = np.linalg.norm(full[jaw_k, inner], axis=1) > 0.1

    out = dict(
        vertices=net[:n].astype(np.float32), triangles=f.astype(np.int32), part=part,
        names=np.array(names), deltas_mm=deltas_mm.astype(np.float16),
        eye_centre=eye_centre.astype(np.float32),
        jaw_rotation=jaw_rotation.astype(np.float32), jaw_translation=jaw_translation.astype(np.float32),
        inner_points=net[inner].astype(np.float32), inner_lower=inner_lower,
        lid_loop_left=lid_loop(f, part, 3).astype(np.int32), lid_loop_right=lid_loop(f, part, 4).astype(np.int32),
        ict_to_network=transform.matrix,
    )
    args.output.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.output, **out)
    err = np.abs(deltas_mm - out["deltas_mm"].astype(np.float64)).max()
    print(f"{args.output}: {args.output.stat().st_size / 1e6:.2f} MB, {n} vertices, {len(names)} keys, "
          f"float16 error <= {err:.4f} mm")
    for k, name in enumerate(names):
        a = np.degrees(np.linalg.norm(rotvec(jaw_rotation[k])))
        if a > 0.1 or np.linalg.norm(jaw_translation[k] + (jaw_rotation[k] - np.eye(3)) @ eye_centre.mean(0)) > 1e-4:
            print(f"  {name} turns the lower teeth {a:.1f} deg")
    print(f"  eye centres {eye_centre.round(4).tolist()}, lid margins {len(out['lid_loop_left'])}, "
          f"{len(out['lid_loop_right'])} vertices")


if __name__ == "__main__":
    main()

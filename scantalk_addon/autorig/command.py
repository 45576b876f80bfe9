"""`python -m scantalk_addon rig --mesh MESH --output RIG.npz|.glb`: ARKit keys made on the mesh's own vertices.

`make_and_say` is also the first step of `animate --mesh MESH --rig auto` (animate/command.py): the rig is
made in memory, what was made, not made and warned is printed the same way, then the motion is solved onto it.
Only argparse at module level, so `--help` stays instant; the output path is checked before any compute and
written atomically, so a refusal (no head, a region without a face) writes nothing.
"""

from __future__ import annotations

import argparse

from ..console.options import align as align_option
from ..console.output import one_line, say


def add_command(sub: argparse._SubParsersAction) -> None:
    """Register `rig` on the CLI's subparsers."""
    ri = sub.add_parser(
        "rig", help="make ARKit expression keys (shape keys) for any head mesh, on its own topology",
        description="Make the ARKit-52 expression keys for MESH on its own vertices (order, units and coordinates "
                    "kept): the ICT Face Model's expressions carried onto the head the head fit finds "
                    "(docs/auto-rig.md). Write them as a rig `solve --rig` and `animate --rig` read.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=(
            "outputs (by --output):\n"
            "  *.npz   neutral (V,3) = the mesh's vertices, names (K,), deltas (K,V,3) float32 in the mesh's\n"
            "          units, triangles (F,3)\n"
            "  *.glb   the mesh with K morph targets named in mesh.extras.targetNames (no animation)\n"
            "a mesh that is no head is refused with the head fit's reason; nothing is written on a refusal.\n"
            "ARKit expression shapes from the ICT Face Model, (c) USC Institute for Creative Technologies, MIT licence."
        ),
    )
    ri.add_argument("--mesh", required=True, metavar="MESH", help="head mesh (.ply, .obj, .off)")
    ri.add_argument("--output", "-o", required=True, metavar="RIG", help="the rig to write: .npz or .glb")
    ri.add_argument("--align", type=align_option, default="auto", metavar="{auto,none,blender,T.json}",
                    help="where the head sits: 'auto' = found from its shape (any units, up axis, facing, "
                         "position; default); 'none' = already the network's space; 'blender' = Z up, facing -Y, "
                         "metres; T.json = a transform written by `align`")
    ri.add_argument("--region", metavar="FILE", default=None,
                    help="make the keys on part of the mesh only: a .npy of vertex indices or per-vertex weights "
                         "in [0, 1] (the head of a full character); the keys are zero outside, scaled inside")


def make_and_say(vertices, triangles, align, region):
    """make_rig with a progress line per stage; prints the placement, what was made, not made, and warnings."""
    from ..console.output import StageProgress
    from .build import make_rig

    stages = StageProgress()
    made = make_rig(vertices, triangles, align=align, region=region,
                    progress=lambda fraction, stage: stages(f"rig: {stage}", fraction))
    placement = made.report.get("placement")
    if placement is not None:
        say(f"alignment: scale {made.report.get('scale', 0.0):.6g}, confidence {placement['confidence']:.2f}")
    say(f"rig: made {len(made.names)} ARKit keys: {', '.join(made.names)}")
    for name, why in made.not_made.items():
        say(f"rig: not made: {name}: {one_line(why)}")
    if made.report.get("left_out"):
        say(f"rig: shells: {one_line(made.report['left_out'])}")
    for warning in made.warnings:
        say(f"warning: {one_line(warning)}")
    return made


def run(args: argparse.Namespace) -> int:
    from ..mesh.meshio import load_mesh
    from ..mesh.region import load_region
    from .rigfiles import check_rig_output, write_rig

    check_rig_output(args.output)  # before the compute, not after
    mesh = load_mesh(args.mesh)
    region = None if args.region is None else load_region(args.region, len(mesh.vertices))
    say(f"mesh {args.mesh}: {len(mesh.vertices)} vertices, {len(mesh.triangles)} triangles")
    made = make_and_say(mesh.vertices, mesh.triangles, args.align, region)
    written = write_rig(args.output, made, mesh.triangles)
    total = made.report.get("total_s")
    say(f"wrote {len(made.names)} keys on {len(made.neutral)} vertices to {written}"
        + (f" ({total:.1f} s)" if isinstance(total, (int, float)) else ""))
    return 0

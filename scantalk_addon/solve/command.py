"""`python -m scantalk_addon solve --rig RIG --motion MOTION --output OUT`: a motion onto a rig's own keys.

`solve_and_write` is also the end of `animate --rig` (animate/command.py): the network's motion solved and
written the same way, with the liveliness laid over the weights. Only argparse at module level, so `--help`
stays instant.
"""

from __future__ import annotations

import argparse

from ..console.options import add_rig_options
from ..console.options import align as align_option
from ..console.output import one_line, say


def add_command(sub: argparse._SubParsersAction) -> None:
    """Register `solve` on the CLI's subparsers."""
    so = sub.add_parser(
        "solve", help="solve a motion onto a rig's own shape keys (ARKit or any set)",
        description="Find per-frame weights in [0, 1] of RIG's shape keys that reproduce MOTION (the whole clip "
                    "at once: docs/rig-solve.md) and write them by --output's suffix.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=(
            "rigs: .glb/.gltf with morph targets (names from mesh.extras.targetNames) or .npz (neutral, names,\n"
            "      deltas). motions: .npy (frames, vertices, 3) absolute positions or .pc2, on the rig's vertices.\n"
            "outputs (by --output):\n"
            "  *.json  {fps, names, arkit, weights, residual_mm, residual_units, no_effect}\n"
            "  *.csv   Live Link Face: Timecode, BlendShapeCount, 52 ARKit columns, 9 head/eye columns\n"
            "  *.glb   the rig with a weights animation (frame i at i / fps)"
        ),
    )
    so.add_argument("--rig", required=True, metavar="RIG", help="the rig: .glb, .gltf or .npz")
    so.add_argument("--motion", required=True, metavar="MOTION", help="positions per frame: .npy or .pc2")
    so.add_argument("--output", "-o", required=True, metavar="OUT", help=".json, .csv or .glb")
    so.add_argument("--fps", type=float, default=30.0, metavar="F", help="the motion's frame rate (default: 30)")
    add_rig_options(so)
    so.add_argument("--align", type=align_option, default="auto", metavar="{none,blender,auto,T.json}",
                    help="how the rig sits in the network's space, for the residual in mm of that space "
                         "(default: auto = fitted; a rig that is no head gets its residual in its own units only)")


def solve_and_write(args: argparse.Namespace, rig_file, frames, fps: float, mm_per_unit: float | None,
                    region, lively=None, network_matrix=None) -> str:
    """Solve `frames` onto the rig's keys (liveliness laid over), write --output; the summary line to print.
    `network_matrix` (4, 4): the run's alignment (rig -> network space), where the head's turn pivots."""
    from .exports import write_weights
    from .names import load_mapping
    from .solver import SolveSettings, solve

    keys = [k.strip() for k in args.keys.split(",") if k.strip()] if getattr(args, "keys", None) else None
    mapping = load_mapping(args.map) if getattr(args, "map", None) else None
    chosen = {name: value for name, value in (("smooth_acceleration", getattr(args, "solve_smoothing", None)),
                                              ("symmetry", getattr(args, "solve_symmetry", None))) if value is not None}
    result = solve(rig_file.rig, frames, fps, settings=SolveSettings(**chosen), region=region, keys=keys,
                   mapping=mapping, mm_per_unit=mm_per_unit)
    head_and_eyes, head_turn = None, None
    if lively is not None:  # issue 20: blinks and gaze laid over the solved weights, head and eye columns
        live = lively(len(result.weights), fps, result.names, mapping)
        if live is not None:
            result, head_and_eyes, head_turn = live.laid_over(result, mapping, network_matrix)
            say(f"liveliness: {len(live.blink_starts)} blinks, gaze {'on' if live.gaze is not None else 'off'}, "
                 f"head motion {'on' if live.head is not None else 'off'} (seed {args.seed})"
                 + (f", mood on {len(live.added)} ARKit keys" if live.added else "")
                 + (f", {len(live.accents)} pitch accents: {len(live.brow_peaks)} brow raises, {len(live.nod_peaks)} "
                    "nods" if live.accents is not None else ""))
    written, warnings = write_weights(args.output, result, rig_file, head_and_eyes, head_turn)
    for warning in [*rig_file.warnings, *result.warnings, *warnings]:
        say(f"warning: {one_line(warning)}")
    found = sum(a is not None for a in result.match.arkit)
    res = result.residual_mm if result.residual_mm is not None else result.residual
    unit = "mm" if result.residual_mm is not None else "rig units"
    say(f"solve: {len(result.names)} keys ({found} with ARKit names, {len(result.no_effect)} without effect), "
         f"residual max {res.max:.4g} {unit}, rms {res.rms:.4g} {unit}; "
         f"{sum(result.timings.values()):.2f} s")
    return f"wrote {len(result.weights)} frames of {len(result.names)} weights at {fps:g} fps to {written}"


def run(args: argparse.Namespace) -> int:
    from ..align.head import resolve_placement
    from ..errors import AlignmentError
    from ..mesh.region import load_region
    from .exports import check_weights_output
    from .rigfile import load_motion, load_rig

    check_weights_output(args.output)
    if not args.fps > 0:
        from ..errors import RigError

        raise RigError(f"--fps must be positive, got {args.fps:g}")
    rig_file = load_rig(args.rig)
    frames = load_motion(args.motion)
    region = None if args.region is None else load_region(args.region, len(rig_file.rig.neutral))
    mm_per_unit = None
    if rig_file.triangles is not None and len(rig_file.triangles):
        try:
            transform, _ = resolve_placement(args.align, rig_file.rig.neutral, rig_file.triangles, region)
            mm_per_unit = 1000.0 * float(transform.scale)
        except AlignmentError as exc:
            say(f"warning: the residual is in the rig's units only: {one_line(str(exc))}")
    say(solve_and_write(args, rig_file, frames, args.fps, mm_per_unit, region))
    return 0

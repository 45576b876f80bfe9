"""`python -m scantalk_addon align --mesh MESH --output T.json`: fit the head and write the transform.

The transform a user checks, edits or saves with `animate --align T.json`. Only argparse at module level, so
`--help` stays instant.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..console.output import fit_summary, one_line, say


def add_command(sub: argparse._SubParsersAction) -> None:
    """Register `align` on the CLI's subparsers."""
    al = sub.add_parser(
        "align", help="estimate where a head mesh sits relative to the network's space; write T.json",
        description="Fit MESH as a head (units, up axis, facing, position) and write the similarity transform "
                    "mesh -> training space as JSON: {\"matrix\": 4x4 row-major, \"scale\", \"confidence\", "
                    "\"warnings\"}. Give it to `animate --align T.json` (edit it by hand if need be).")
    al.add_argument("--mesh", required=True, metavar="MESH", help="head mesh (.ply, .obj, .off)")
    al.add_argument("--output", "-o", required=True, metavar="T.json", help="where to write the transform")
    al.add_argument("--region", metavar="FILE", default=None,
                    help="fit only this part of the mesh: a .npy of vertex indices or per-vertex weights")


def run(args: argparse.Namespace) -> int:
    from ..errors import OutputError
    from ..mesh.meshio import load_mesh
    from .alignment import write_alignment
    from .head import place_head

    mesh = load_mesh(args.mesh)
    region = None
    if args.region is not None:
        from ..mesh.region import load_region

        region = load_region(args.region, len(mesh.vertices))
    out = Path(args.output)
    if out.is_dir() or not out.parent.is_dir():
        raise OutputError(f"cannot write {out}: " + ("it is a folder" if out.is_dir() else
                          f"the folder {out.parent} does not exist") + "; give a .json file path in an existing folder")
    fit = place_head(mesh.vertices, mesh.triangles, region)  # the placement animate uses (align/head.py)
    try:
        write_alignment(out, fit)
    except OSError as exc:
        raise OutputError(f"cannot write {out}: {exc.strerror or exc}; choose another path") from None
    say(f"mesh {args.mesh}: {len(mesh.vertices)} vertices; {fit_summary(fit)}")
    for warning in fit.warnings:
        say(f"warning: {one_line(warning)}")
    say(f"wrote {out}; use it with `animate --align {out}`")
    return 0

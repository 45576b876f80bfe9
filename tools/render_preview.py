"""Render the ScanTalk preview movie of an animated object in a .blend, headlessly.

With the bpy module (python with `import bpy`, the ScanTalk extension installed):
    python tools/render_preview.py scene.blend Face out/face_preview.mp4 [--resolution 640 480] [--engine WORKBENCH]

Inside Blender:
    blender --background scene.blend --python tools/render_preview.py -- scene.blend Face out.mp4

Runs `bpy.ops.scantalk.render_preview` on OBJECT: its last ScanTalk run's frame range, from the
"ScanTalk Preview Camera" (created and framed on the head when the file has none; the file is not
saved, so it is not kept), into an H.264 MP4 with the scene's speech as AAC audio. Exit code: 0 on
success, 1 when the render failed, 2 for bad arguments (e.g. no such object). The last line is
`SCANTALK_PREVIEW {json}` with the path, frames and seconds.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import bpy

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # blender_addon.py beside this script
from blender_addon import ensure_addon, script_args  # noqa: E402


def parse(argv: list[str]) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="render_preview.py", description="Render a ScanTalk preview movie")
    ap.add_argument("blend", help="the .blend with the animated object")
    ap.add_argument("object", help="the animated object's name")
    ap.add_argument("output", help="the .mp4 to write")
    ap.add_argument("--resolution", nargs=2, type=int, default=(640, 480), metavar=("WIDTH", "HEIGHT"))
    ap.add_argument("--engine", choices=["WORKBENCH", "EEVEE"], default="WORKBENCH")
    return ap.parse_args(argv)



def fail(code: int, message: str) -> int:
    print(f"render_preview: error: {message}", file=sys.stderr)
    return code


def main() -> int:
    try:
        args = parse(script_args())
    except SystemExit as exc:
        return 2 if exc.code else 0
    if not os.path.isfile(args.blend):
        return fail(2, f"no .blend file at {args.blend}")
    bpy.ops.wm.open_mainfile(filepath=os.path.abspath(args.blend))
    ensure_addon()
    ob = bpy.data.objects.get(args.object)
    if ob is None:
        names = ", ".join(f"'{o.name}'" for o in bpy.data.objects if o.type == "MESH") or "none"
        return fail(2, f"no object named '{args.object}' in {args.blend} (its meshes: {names})")
    view_layer = bpy.context.view_layer
    if view_layer.objects.get(ob.name) is None:
        return fail(2, f"'{ob.name}' is not in the view layer '{view_layer.name}' of the file's scene")
    view_layer.objects.active = ob
    t0 = time.perf_counter()
    try:
        result = bpy.ops.scantalk.render_preview(filepath=os.path.abspath(args.output),
                                                 resolution=tuple(args.resolution), engine=args.engine)
    except RuntimeError as exc:  # the operator's own report: no result, bad path, ...
        return fail(1, str(exc).strip())
    if result != {"FINISHED"}:
        return fail(1, f"the render stopped ({sorted(result)})")
    s = ob.scantalk
    print("SCANTALK_PREVIEW " + json.dumps({"output": os.path.abspath(args.output), "object": ob.name,
                                            "frames": [s.last_frame_start, s.last_frame_end],
                                            "seconds": round(time.perf_counter() - t0, 2)}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

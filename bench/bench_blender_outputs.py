"""Blender side of issue 8: Compact Shape Keys on a long clip (write, stepping, .blend size) and the preview movie.

Run with a bpy interpreter whose BLENDER_USER_RESOURCES holds the installed extension (e.g. a
tests/blender session's `userres`), on the machine's benchmark lock:

    BLENDER_USER_RESOURCES=/path/to/userres flock /tmp/scantalk-bench.lock \
        .venv/bin/python bench/bench_blender_outputs.py --disp DISP.npy [--preview-blend B --preview-object Face]

--disp: (T, V, 3) float32 displacements of FLAME (the oracle mesh), e.g. the 2-minute clip kept by
bench/bench_compact.py. They are factored with the engine's `compact` (as the worker does), then
written by the add-on's own `results.write_compact_keys`; 300 frames are stepped (frame_set + the
evaluated mesh read back) and the file is saved. --preview-blend: also time tools/render_preview.py's
operator on that file at 640x480 with Workbench. Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import bpy  # noqa: I001
import addon_utils
import numpy as np

REPO = Path(__file__).resolve().parents[1]
ADDON = "bl_ext.user_default.scantalk"


def flame() -> tuple[np.ndarray, np.ndarray]:
    sys.path.insert(0, str(REPO / "tests" / "blender"))
    from scenarios import read_ply

    return read_ply(str(REPO.parent / "shared" / "oracle" / "FLAME_sample.ply"))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--disp", required=True)
    ap.add_argument("--max-k", type=int, default=64)
    ap.add_argument("--preview-blend")
    ap.add_argument("--preview-object", default="Face")
    args = ap.parse_args(sys.argv[1:])
    addon_utils.enable(ADDON, default_set=True)
    import importlib

    results = importlib.import_module(f"{ADDON}.operators.results")
    timing = importlib.import_module(f"{ADDON}.scantalk_addon.motion.timing")
    compact = importlib.import_module(f"{ADDON}.scantalk_addon.motion.compact")
    out: dict = {"load": os.getloadavg()}

    disp = np.load(args.disp, mmap_mode="r")
    verts, tris = flame()
    t0 = time.perf_counter()
    c = compact.compact(np.asarray(disp, np.float32), max_k=args.max_k)
    out["factor_s"] = round(time.perf_counter() - t0, 3)
    out.update(k=c.k, offset_key=c.has_offset, max_error_mm=round(c.max_error * 1000, 4), capped=c.capped, frames=int(disp.shape[0]))

    bpy.ops.wm.read_homefile(use_empty=True)
    sc = bpy.context.scene
    sc.render.fps, sc.render.fps_base = 30, 1.0
    me = bpy.data.meshes.new("Face")
    me.from_pydata(verts.tolist(), [], tris.tolist())
    ob = bpy.data.objects.new("Face", me)
    sc.collection.objects.link(ob)
    t0 = time.perf_counter()
    names, shapes, weights = c.keys()
    kt = timing.weight_keyframes(weights, 1, 30.0, 30)
    results.write_compact_keys(ob, names, shapes, kt)
    out["write_s"] = round(time.perf_counter() - t0, 3)
    sc.frame_end = disp.shape[0]

    n = min(300, disp.shape[0])
    co = np.empty(len(verts) * 3, np.float32)
    t0 = time.perf_counter()
    for f in range(1, n + 1):
        sc.frame_set(f)
        ob.evaluated_get(bpy.context.evaluated_depsgraph_get()).data.vertices.foreach_get("co", co)
    out["step_300_s"] = round(time.perf_counter() - t0, 3)
    err = np.abs(co.reshape(-1, 3) - (verts + disp[n - 1])).max()
    out["frame_300_error_mm"] = round(float(err) * 1000, 4)
    blend = os.path.join(tempfile.mkdtemp(prefix="scantalk-bench-"), "compact.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    out["blend_mib"] = round(os.path.getsize(blend) / 2**20, 2)

    if args.preview_blend:
        bpy.ops.wm.open_mainfile(filepath=args.preview_blend)
        ob = bpy.data.objects[args.preview_object]
        bpy.context.view_layer.objects.active = ob
        movie = os.path.join(os.path.dirname(blend), "preview.mp4")
        t0 = time.perf_counter()
        bpy.ops.scantalk.render_preview(filepath=movie, resolution=(640, 480), engine="WORKBENCH")
        out["preview_s"] = round(time.perf_counter() - t0, 2)
        s = ob.scantalk
        out["preview_frames"] = s.last_frame_end - s.last_frame_start + 1
    out["load_after"] = os.getloadavg()
    print("SCANTALK_BENCH " + json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    os._exit(code)

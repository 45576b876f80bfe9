"""Animate many (object, audio) pairs headlessly with the ScanTalk extension.

Inside Blender (the extension installed and enabled):
    blender --background scene.blend --python tools/batch_animate.py -- \
        --pair FaceA a.wav --pair FaceB b.wav --output MESH_CACHE --save

With the bpy module (python with `import bpy`), open the file with --blend:
    python tools/batch_animate.py --blend scene.blend --pair FaceA a.wav --jobs more.csv --save-as out.blend

--jobs FILE: CSV lines `object,audio[,output[,style[,frame_start]]]` (# comments allowed).
Each pair runs `bpy.ops.scantalk.animate_from_audio` on that object; a failing pair is reported
and the others still run. With --save/--save-as the file is saved (--save-as happens BEFORE the
runs, so Mesh Cache files land in `//scantalk/` next to the new file). Exit code: 0 if every pair
worked, 1 otherwise, 2 for bad arguments. The last line is `SCANTALK_BATCH {json summary}`.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time

import bpy  # noqa: I001  (bpy first: it puts addon_utils on sys.path)
import addon_utils


def _argv() -> list[str]:
    argv = sys.argv
    if "--" in argv:
        return argv[argv.index("--") + 1:]
    if argv and argv[0].endswith(".py"):  # python tools/batch_animate.py ... (bpy module)
        return argv[1:]
    return []  # blender ... --python tools/batch_animate.py without "--": no options


def parse(argv: list[str]) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="batch_animate.py", description="Animate many (object, audio) pairs")
    ap.add_argument("--blend", help="open this .blend first (bpy module use; Blender opens its own argument)")
    ap.add_argument("--pair", nargs=2, action="append", default=[], metavar=("OBJECT", "AUDIO"))
    ap.add_argument("--jobs", help="CSV file: object,audio[,output[,style[,frame_start]]]")
    ap.add_argument("--output", choices=["SHAPE_KEYS", "MESH_CACHE"], default=None, help="default: the preference")
    ap.add_argument("--style", choices=["VOCASET", "MULTIFACE", "BIWI"], default="VOCASET")
    ap.add_argument("--align", choices=["AUTO", "NONE", "BLENDER", "EMPTY"], default="NONE",
                    help="EMPTY reads each object's Align Empty setting (default: NONE)")
    ap.add_argument("--strength", type=float, default=None, help="0..2 (default: each object's setting)")
    ap.add_argument("--checkpoint", default="", help="default: the add-on preference")
    ap.add_argument("--no-sound", action="store_true", help="do not add sound strips")
    save = ap.add_mutually_exclusive_group()
    save.add_argument("--save", action="store_true", help="save the .blend in place at the end")
    save.add_argument("--save-as", help="save to this .blend (before the runs) and again at the end")
    return ap.parse_args(argv)


def read_jobs(path: str) -> list[dict]:
    out = []
    with open(path, newline="", encoding="utf-8") as fh:
        for row in csv.reader(fh):
            if not row or row[0].strip().startswith("#"):
                continue
            row = [c.strip() for c in row]
            job = {"object": row[0], "audio": row[1]}
            if len(row) > 2 and row[2]:
                job["output"] = row[2].upper()
            if len(row) > 3 and row[3]:
                job["style"] = row[3].upper()
            if len(row) > 4 and row[4]:
                job["frame_start"] = int(row[4])
            out.append(job)
    return out


def ensure_addon() -> str:
    """Enable the ScanTalk extension if it is installed but not enabled; returns its module."""
    try:
        bpy.ops.scantalk.animate_from_audio.get_rna_type()
        return next(m for m in bpy.context.preferences.addons.keys() if m.endswith(".scantalk"))
    except KeyError:
        pass
    for repo in bpy.context.preferences.extensions.repos:
        name = f"bl_ext.{repo.module}.scantalk"
        if addon_utils.check(name)[0] is False and addon_utils.enable(name, default_set=True) is not None:
            return name
    raise SystemExit("the ScanTalk extension is not installed: install the zip (Edit > Preferences > Get Extensions > "
                     "Install from Disk, or `blender -c extension install-file -r user_default -e scantalk-*.zip`)")


def run_one(job: dict, args: argparse.Namespace) -> dict:
    ob = bpy.data.objects.get(job["object"])
    rec = {"object": job["object"], "audio": job["audio"], "ok": False}
    if ob is None:
        rec["error"] = f"no object named {job['object']!r} in {bpy.data.filepath or 'the file'}"
        return rec
    props = {"audio_path": job["audio"], "style": job.get("style", args.style), "align": args.align,
             "add_sound_strip": not args.no_sound}
    if args.strength is not None:
        props["strength"] = args.strength
    output = job.get("output", args.output)
    if output:
        props["output"] = output
    if args.checkpoint:
        props["checkpoint_path"] = args.checkpoint
    if "frame_start" in job:
        props["frame_start"] = job["frame_start"]
    view_layer = bpy.context.view_layer
    t0 = time.perf_counter()
    try:
        with bpy.context.temp_override(active_object=ob, object=ob, selected_objects=[ob]):
            previous = view_layer.objects.active
            view_layer.objects.active = ob
            try:
                bpy.ops.scantalk.animate_from_audio(**props)
            finally:
                view_layer.objects.active = previous
    except RuntimeError as exc:
        rec["error"] = str(exc).strip()
        return rec
    s = ob.scantalk
    rec.update(ok=True, output=s.result_output, frames=s.last_frames, seconds=round(time.perf_counter() - t0, 2),
               engine_s=round(s.last_engine_s, 2), write_s=round(s.last_write_s, 3))
    return rec


def main() -> int:
    try:
        args = parse(_argv())
    except SystemExit as exc:
        return 2 if exc.code else 0
    if args.blend:
        bpy.ops.wm.open_mainfile(filepath=args.blend)
    jobs = [{"object": o, "audio": a} for o, a in args.pair]
    if args.jobs:
        jobs += read_jobs(args.jobs)
    if not jobs:
        print("batch_animate: nothing to do (give --pair OBJECT AUDIO or --jobs FILE)", file=sys.stderr)
        return 2
    ensure_addon()
    if args.save_as:
        bpy.ops.wm.save_as_mainfile(filepath=args.save_as)
    results = []
    for job in jobs:
        rec = run_one(job, args)
        results.append(rec)
        status = "ok" if rec["ok"] else f"FAILED: {rec['error']}"
        print(f"batch_animate: {rec['object']} <- {rec['audio']}: {status}", flush=True)
    if args.save or args.save_as:
        if not bpy.data.filepath:
            print("batch_animate: the file was never saved; use --save-as PATH", file=sys.stderr)
        else:
            bpy.ops.wm.save_mainfile()
    ok = all(r["ok"] for r in results)
    print("SCANTALK_BATCH " + json.dumps({"ok": ok, "file": bpy.data.filepath, "results": results}), flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

"""Animate many (object, audio) pairs headlessly with the ScanTalk extension.

Inside Blender (the extension installed and enabled):
    blender --background scene.blend --python tools/batch_animate.py -- \
        --pair FaceA a.wav --pair FaceB b.wav --output MESH_CACHE --save

With the bpy module (python with `import bpy`), open the file with --blend:
    python tools/batch_animate.py --blend scene.blend --pair FaceA a.wav --jobs more.csv --save-as out.blend

With a manifest (the CLI batch's format, `blend, object` columns instead of `mesh`; see README):
    python tools/batch_animate.py --manifest shots.csv --out animated/ [--in-place]
    manifest columns: blend, object, audio [, style, align, output, strength, id, mood, moods, mood_transition,
    and the liveliness columns: blinks, blink_interval, gaze, head_motion, seed, jaw_follow (a vertex group),
    brows, brow_strength, nods, nod_strength]; paths relative to
    the manifest; `output` is the output mode (SHAPE_KEYS or MESH_CACHE, default: --output or the
    preference, Character's Shape Keys unless changed), `align` one of auto, none, blender, empty. Each .blend is opened once, its rows run,
    and it is saved as animated/<stem>/<name>.blend (Mesh Cache files in animated/<stem>/scantalk/),
    or over itself with --in-place. A bad row is reported and the others run; animated/report.json
    and report.csv list every row.

--jobs FILE: CSV lines `object,audio[,output[,style[,frame_start]]]` (# comments allowed).
Each pair runs `bpy.ops.scantalk.animate_from_audio` on that object; a failing pair is reported
and the others still run. With --save/--save-as the file is saved (--save-as happens BEFORE the
runs, so Mesh Cache files land in `//scantalk/` next to the new file). Exit code: 0 if every pair
worked, 1 otherwise, 2 for bad arguments. The last line is `SCANTALK_BATCH {json summary}`.
"""

from __future__ import annotations

import argparse
import csv
import importlib
import json
import os
import sys
import time
from pathlib import Path

import bpy

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # blender_addon.py beside this script
from blender_addon import ensure_addon, script_args  # noqa: E402


def parse(argv: list[str]) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="batch_animate.py", description="Animate many (object, audio) pairs")
    ap.add_argument("--blend", help="open this .blend first (bpy module use; Blender opens its own argument)")
    ap.add_argument("--pair", nargs=2, action="append", default=[], metavar=("OBJECT", "AUDIO"))
    ap.add_argument("--jobs", help="CSV file: object,audio[,output[,style[,frame_start]]]")
    ap.add_argument("--output", choices=["COMPACT_KEYS", "SHAPE_KEYS", "MESH_CACHE"], default=None,
                    help="default: the preference (Character's Shape Keys unless changed: ARKit weights, "
                         "the keys made first where an object has none)")
    ap.add_argument("--style", choices=["VOCASET", "MULTIFACE", "BIWI"], default="VOCASET")
    ap.add_argument("--align", choices=["AUTO", "NONE", "BLENDER", "EMPTY"], default="NONE",
                    help="EMPTY reads each object's Align Empty setting (default: NONE)")
    ap.add_argument("--strength", type=float, default=None, help="0..2 (default: each object's setting)")
    ap.add_argument("--checkpoint", default="", help="default: the add-on preference")
    ap.add_argument("--no-sound", action="store_true", help="do not add sound strips")
    ap.add_argument("--manifest", help="CSV or JSON-lines manifest: blend, object, audio[, style, align, output, "
                                       "strength, id] (the CLI batch's format with blend, object for mesh)")
    ap.add_argument("--out", help="with --manifest: folder for the saved copies and report.json")
    ap.add_argument("--in-place", action="store_true", help="with --manifest: save each .blend over itself")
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



def run_one(job: dict, args: argparse.Namespace) -> dict:
    ob = bpy.data.objects.get(job["object"])
    rec = {"object": job["object"], "audio": job["audio"], "ok": False}
    if ob is None:
        rec["error"] = f"no object named {job['object']!r} in {bpy.data.filepath or 'the file'}"
        return rec
    props = {"audio_path": job["audio"], "style": job.get("style", args.style), "align": job.get("align", args.align),
             "add_sound_strip": not args.no_sound}
    strength = job.get("strength", args.strength)
    if strength is not None:
        props["strength"] = strength
    output = job.get("output", args.output)
    if output:
        props["output"] = output
    if args.checkpoint:
        props["checkpoint_path"] = args.checkpoint
    if "frame_start" in job:
        props["frame_start"] = job["frame_start"]
    props.update(job.get("live", {}))
    if job.get("mood"):
        set_mood(ob, job["mood"], props.get("frame_start", bpy.context.scene.frame_start))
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


def set_mood(ob, mood: dict, frame_start: int) -> None:
    """The row's mood columns onto the object's Mood box: the mood from the start, the timed changes at the
    scene frames of their times (frame_start + time x the scene's frame rate), the transition."""
    s = ob.scantalk
    if mood.get("mood"):
        name, _, level = mood["mood"].partition(":")
        s.mood, s.mood_intensity = name.strip().upper(), float(level) if level else 1.0
    if mood.get("timed"):
        fps = bpy.context.scene.render.fps / bpy.context.scene.render.fps_base
        s.timed_moods.clear()
        for t, name, level in mood["timed"]:
            item = s.timed_moods.add()
            item.frame, item.mood, item.intensity = int(round(frame_start + t * fps)), name.upper(), level
    if mood.get("transition") is not None:
        s.mood_transition = mood["transition"]


def row_job(row) -> tuple[dict, str | None]:
    """A manifest row as a run_one job, or the reason the row cannot run in Blender."""
    job: dict = {"object": row.object, "audio": str(row.audio), "style": row.style.upper()}
    if row.error:
        return job, row.error
    if row.align:
        if row.align.upper() not in ("AUTO", "NONE", "BLENDER", "EMPTY"):
            return job, (f"align {row.align!r} is not a Blender alignment; use auto, none, blender or empty "
                         "(empty: the object's Align Empty; a T.json is for the command line)")
        job["align"] = row.align.upper()
    if row.output:
        if row.output.upper() not in ("SHAPE_KEYS", "MESH_CACHE"):
            return job, f"output {row.output!r} is not an output mode; use SHAPE_KEYS or MESH_CACHE"
        job["output"] = row.output.upper()
    if row.strength is not None:
        job["strength"] = row.strength
    if row.mood or row.moods or row.mood_transition is not None:  # issue 26: set on the object before the run
        job["mood"] = {"mood": row.mood, "timed": [(c.time_s, c.mood, c.intensity) for c in row.moods],
                       "transition": row.mood_transition}
    # the liveliness cells (scantalk_addon/batch/liveliness.py) as the operator's properties of the same names
    for cell, prop in (("blinks", "blinks"), ("blink_interval", "blink_interval"), ("gaze", "gaze"),
                       ("head_motion", "head_motion"), ("seed", "liveliness_seed"), ("brows", "brows"),
                       ("brow_strength", "brow_strength"), ("nods", "nods"), ("nod_strength", "nod_strength")):
        if cell in row.live:
            job.setdefault("live", {})[prop] = row.live[cell]
    if row.live.get("jaw_follow"):
        job.setdefault("live", {}).update(jaw_follow="GROUP", jaw_follow_group=row.live["jaw_follow"])
    return job, None


def run_manifest(args: argparse.Namespace) -> int:
    """Every row of a `blend, object, audio` manifest; each .blend opened once and saved (a copy by default)."""
    if not args.out and not args.in_place:
        print("batch_animate: --manifest needs --out DIR (saved copies) or --in-place", file=sys.stderr)
        return 2
    addon = ensure_addon()
    engine = addon + ".scantalk_addon"  # the extension's own engine: the same code path as the add-on
    manifest = importlib.import_module(engine + ".batch.manifest")
    task = importlib.import_module(engine + ".batch.task")
    try:
        rows = manifest.read_manifest(args.manifest, source="blend")
    except manifest.ManifestError as exc:
        print(f"batch_animate: error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out).resolve() if args.out else None
    by_blend: dict[Path, list] = {}
    for row in rows:
        by_blend.setdefault(row.blend, []).append(row)
    stems = [b.stem for b in by_blend]
    if not args.in_place and len(set(stems)) < len(stems):
        print("batch_animate: error: two .blend files share a name; --out keeps one folder per name: "
              "rename one, or use --in-place", file=sys.stderr)
        return 2
    done: dict[str, object] = {}
    results = []
    for blend, blend_rows in by_blend.items():
        target = blend if args.in_place else out / blend.stem / blend.name
        opened = None
        if not blend.is_file():
            opened = f"blend file not found: {blend}; check the blend cell"
        else:
            bpy.ops.wm.open_mainfile(filepath=str(blend))
            ensure_addon()
            if not args.in_place:  # first, so Mesh Cache files land next to the copy (//scantalk/)
                target.parent.mkdir(parents=True, exist_ok=True)
                bpy.ops.wm.save_as_mainfile(filepath=str(target))
        for row in blend_rows:
            job, problem = row_job(row)
            rec = ({"object": row.object, "audio": str(row.audio), "ok": False, "error": opened or problem}
                   if opened or problem else run_one(job, args))
            rec.update(id=row.id, blend=str(blend), saved=str(target))
            results.append(rec)
            status = "ok" if rec["ok"] else f"FAILED: {rec['error']}"
            print(f"batch_animate: {row.label} {blend.name}:{row.object} <- {row.audio}: {status}", flush=True)
            done[row.id] = task.Result(id=row.id, status="done" if rec["ok"] else "failed", error=rec.get("error"),
                                       output=str(target) if rec["ok"] else "", frames=int(rec.get("frames", 0)),
                                       seconds={"wall": rec.get("seconds", 0.0), "engine": rec.get("engine_s", 0.0),
                                                "write": rec.get("write_s", 0.0)})
        if opened is None:
            bpy.ops.wm.save_mainfile()
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        report = importlib.import_module(engine + ".batch.report")
        report.write_report(out, {"manifest": str(Path(args.manifest).resolve()), "in_place": args.in_place},
                            [(row.line, done[row.id]) for row in rows])
    ok = all(r["ok"] for r in results)
    print("SCANTALK_BATCH " + json.dumps({"ok": ok, "results": results}), flush=True)
    return 0 if ok else 1


def main() -> int:
    try:
        args = parse(script_args())
    except SystemExit as exc:
        return 2 if exc.code else 0
    if args.manifest:
        if args.pair or args.jobs or args.blend or args.save or args.save_as:
            print("batch_animate: --manifest names its .blend files itself; do not mix it with "
                  "--pair/--jobs/--blend/--save/--save-as", file=sys.stderr)
            return 2
        return run_manifest(args)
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

"""Blender click-to-result: the first click in a fresh Blender, and the clicks after it (warm worker).

Run (from the repository root, after `tools/build_extension.py`; one benchmark at a time):
    flock /tmp/scantalk-bench.lock .venv/bin/python bench/bench_blender_click.py [--repeat 3]
        [--bpy-python .venv/bin/python] [--engine-python PATH] [--checkpoints oracle hubert_base]

Inside the bpy module (5.0.1 by default) with the built extension installed (once, into a bench
folder), each repeat is a fresh Blender process that builds the FLAME head (oracle mesh), then
clicks Animate from Audio (bpy.ops.scantalk.animate_from_audio, Shape Keys, Alignment None) with
the 3.9 s clip ../shared/assets/speech_b_22k.wav (22.05 kHz: Blender's side resamples nothing,
the worker reads the file) three times on the same mesh:
  click 1: a fresh worker (torch import, checkpoint load) — with the operators already in the
           on-disk cache (the mesh was animated before) and, in a separate process, with none;
  clicks 2, 3: the warm worker (Keep Engine Loaded, default 10 min).
And, in another fresh process, the first click after what showing the ScanTalk tab does
(operators/warm.prewarm: the worker started, torch imported, the checkpoint loaded), timed from
the click once that prewarm has finished (its own duration is printed too).
`--cold` also times the previous behaviour (Keep Engine Loaded = 0: a fresh worker per click).
Checkpoints: the oracle's small random one and the full-size HuBERT-base random one that
bench/bench_engine.py writes. Then tools/batch_animate.py animates the head 4 times in one
process (the batch script is served by the same warm worker). Figures are medians.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("SCANTALK_SHARED_DIR", REPO.parent / "shared"))
ORACLE = SHARED / "oracle"
CLIP = SHARED / "assets" / "speech_b_22k.wav"
WORK = Path(os.environ.get("SCANTALK_BENCH_DIR", Path(tempfile.gettempdir()) / "scantalk-bench"))
ADDON = "bl_ext.user_default.scantalk"


# ----------------------------------------------------------------------------- inside bpy


def _inner(params: dict) -> dict:
    import bpy  # noqa: I001
    import addon_utils
    import numpy as np

    sys.path.insert(0, str(REPO / "tests" / "blender"))
    if params.get("install"):
        res = bpy.ops.extensions.package_install_files(filepath=params["install"], repo="user_default",
                                                       enable_on_install=True)
        assert res == {"FINISHED"}, res
        bpy.ops.wm.save_userpref()
        return {"installed": True}
    import scenarios  # the tests' helpers: the FLAME object from the oracle PLY

    addon_utils.enable(ADDON, default_set=True)
    prefs = bpy.context.preferences.addons[ADDON].preferences
    prefs.keep_engine_loaded = float(params["keep_minutes"])
    if params.get("clear_cache"):
        shutil.rmtree(bpy.utils.extension_path_user(ADDON, path="cache"), ignore_errors=True)
    if params.get("save_blend"):
        scenarios.fresh_scene(30)
        scenarios.flame({"flame_ply": str(ORACLE / "FLAME_sample.ply")}, name="FaceA")
        bpy.ops.wm.save_as_mainfile(filepath=params["save_blend"])
        return {"saved": params["save_blend"]}
    jobs = importlib_module(f"{ADDON}.scantalk_addon.worker.jobs")
    scenarios.fresh_scene(30)
    ob = scenarios.flame({"flame_ply": str(ORACLE / "FLAME_sample.ply")})
    clicks = []
    if params.get("prewarm"):  # what showing the ScanTalk tab does (its timer does not run in the bpy module)
        warm = importlib_module(f"{ADDON}.operators.warm")
        prefs.checkpoint_path = params["checkpoint"]
        t0 = time.perf_counter()
        warm.prewarm()
        w = jobs.current_warm()
        assert w is not None and w.preloaded.wait(300), "the prewarm did not finish"
        clicks.append({"prewarm_s": time.perf_counter() - t0})
    for _ in range(int(params["clicks"])):
        t0 = time.perf_counter()
        res = bpy.ops.scantalk.animate_from_audio(audio_path=str(CLIP), checkpoint_path=params["checkpoint"],
                                                  style="VOCASET", align="NONE", output="SHAPE_KEYS",
                                                  add_sound_strip=False)
        t = time.perf_counter() - t0
        assert res == {"FINISHED"}, res
        w = jobs.current_warm()
        s = ob.scantalk
        clicks.append({"s": t, "pid": w.pid if w is not None else None, "frames": s.last_frames,
                       "blender_write_s": s.last_write_s, "timings": json.loads(s.last_timings)})
    assert ob.data.shape_keys is not None and np.isfinite(clicks[-1]["s"])
    return {"clicks": clicks}


def importlib_module(name: str):
    import importlib

    return importlib.import_module(name)


# ----------------------------------------------------------------------------- outside


def _env(user_resources: Path, engine_python: str | None) -> dict[str, str]:
    env = dict(os.environ)
    env["BLENDER_USER_RESOURCES"] = str(user_resources)
    env["SCANTALK_CACHE_DIR"] = str(WORK / "blender-engine-cache")
    env.pop("SCANTALK_CHECKPOINT", None)
    env.pop("SCANTALK_ENGINE_PYTHON", None)
    if engine_python:
        env["SCANTALK_ENGINE_PYTHON"] = engine_python
    env["PYTHONNOUSERSITE"] = "1"
    return env


def _run_inner(bpy_python: str, env: dict[str, str], params: dict, timeout: float = 900) -> dict:
    pfile = Path(tempfile.mkstemp(prefix="scantalk-bench-", suffix=".json")[1])
    pfile.write_text(json.dumps(params))
    try:
        r = subprocess.run([bpy_python, __file__, "--inner", str(pfile)], env=env, capture_output=True, text=True,
                           timeout=timeout)
    finally:
        pfile.unlink(missing_ok=True)
    for line in r.stdout.splitlines():
        if line.startswith("SCANTALK_BENCH "):
            return json.loads(line[len("SCANTALK_BENCH "):])
    raise SystemExit(f"bench step failed (exit {r.returncode}):\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}")


def _zip_for(bpy_python: str) -> Path:
    line = subprocess.run([bpy_python, "-c", "import sys; print('py%d%d' % sys.version_info[:2])"],
                          capture_output=True, text=True, check=True).stdout.strip()
    found = sorted((REPO / "dist").glob(f"scantalk-*-{line}-linux_x64*.zip"), key=lambda p: p.stat().st_mtime)
    if not found:
        raise SystemExit(f"no {line} zip in dist/: run `.venv/bin/python tools/build_extension.py` first")
    return found[-1]


def _installed(bpy_python: str, engine_python: str | None) -> Path:
    z = _zip_for(bpy_python)
    st = z.stat()
    userres = WORK / f"userres-{z.stem}-{st.st_mtime_ns}"
    if not (userres / ".installed").exists():
        shutil.rmtree(userres, ignore_errors=True)
        _run_inner(bpy_python, _env(userres, engine_python), {"install": str(z)})
        (userres / ".installed").write_text(str(z))
    return userres


def _med(xs: list[float]) -> float:
    return statistics.median(xs) if xs else float("nan")


def _batch(bpy_python: str, env: dict[str, str], checkpoint: str, pairs: int) -> list[float]:
    blend = WORK / "bench-batch" / "faces.blend"
    blend.parent.mkdir(parents=True, exist_ok=True)
    _run_inner(bpy_python, env, {"save_blend": str(blend), "keep_minutes": 10})
    cmd = [bpy_python, str(REPO / "tools" / "batch_animate.py"), "--blend", str(blend), "--checkpoint", checkpoint,
           "--align", "NONE", "--no-sound"]
    for _ in range(pairs):
        cmd += ["--pair", "FaceA", str(CLIP)]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("SCANTALK_BATCH ")]
    if r.returncode != 0 or not lines:
        raise SystemExit(f"batch failed (exit {r.returncode}):\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}")
    return [float(rec["seconds"]) for rec in json.loads(lines[-1][len("SCANTALK_BATCH "):])["results"]]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=3, help="fresh Blender processes per case")
    ap.add_argument("--bpy-python", default=str(REPO / ".venv" / "bin" / "python"))
    ap.add_argument("--engine-python", default=None, help="Engine Python preference (bpy lines without torch)")
    ap.add_argument("--checkpoints", nargs="+", default=["oracle", "hubert_base"], choices=["oracle", "hubert_base"])
    ap.add_argument("--cold", action="store_true", help="also time Keep Engine Loaded = 0 (a worker per click)")
    ap.add_argument("--batch-pairs", type=int, default=4)
    ap.add_argument("--user-resources", default=None,
                    help="a BLENDER_USER_RESOURCES with the extension installed already (e.g. a test session's)")
    args = ap.parse_args()
    bpy_python = os.path.abspath(args.bpy_python)
    userres = Path(args.user_resources) if args.user_resources else _installed(bpy_python, args.engine_python)
    env = _env(userres, args.engine_python)
    ckpts = {"oracle": str(ORACLE / "scantalk_random.pth.tar")}
    if "hubert_base" in args.checkpoints:
        sys.path.insert(0, str(REPO / "bench"))
        from bench_engine import full_size_checkpoint

        ckpts["hubert_base"] = str(full_size_checkpoint())
    print(f"bpy {bpy_python}; load average at start {os.getloadavg()[0]:.2f}; clip {CLIP.name}", flush=True)
    report = {}
    for name in args.checkpoints:
        ckpt = ckpts[name]
        _run_inner(bpy_python, env, {"checkpoint": ckpt, "keep_minutes": 10, "clicks": 1})  # operators on disk
        first_cached, first_cold, later, pids_same = [], [], [], True
        breakdown, prewarm_s, first_prewarmed = [], [], []
        for _ in range(args.repeat):
            out = _run_inner(bpy_python, env, {"checkpoint": ckpt, "keep_minutes": 10, "clicks": 1, "prewarm": True})
            prewarm_s.append(out["clicks"][0]["prewarm_s"])
            first_prewarmed.append(out["clicks"][1]["s"])
            out = _run_inner(bpy_python, env, {"checkpoint": ckpt, "keep_minutes": 10, "clicks": 3})["clicks"]
            first_cached.append(out[0]["s"])
            later += [c["s"] for c in out[1:]]
            pids_same &= len({c["pid"] for c in out}) == 1
            breakdown.append(out)
            cold = _run_inner(bpy_python, env, {"checkpoint": ckpt, "keep_minutes": 10, "clicks": 1,
                                                "clear_cache": True})["clicks"]
            first_cold.append(cold[0]["s"])
        row = {"first_click_s": _med(first_cached), "first_click_no_operator_cache_s": _med(first_cold),
               "prewarm_s": _med(prewarm_s), "first_click_after_tab_s": _med(first_prewarmed),
               "later_click_s": _med(later), "one_worker": pids_same,
               "first_timings": breakdown[-1][0]["timings"], "later_timings": breakdown[-1][-1]["timings"],
               "later_blender_write_s": breakdown[-1][-1]["blender_write_s"]}
        if args.cold:
            per_click = []
            for _ in range(args.repeat):
                out = _run_inner(bpy_python, env, {"checkpoint": ckpt, "keep_minutes": 0, "clicks": 2})["clicks"]
                per_click.append(out[1]["s"])
            row["second_click_fresh_worker_s"] = _med(per_click)
        report[name] = row
        print(f"{name}: first click {row['first_click_s']:.2f} s (operators cached on disk), "
              f"{row['first_click_no_operator_cache_s']:.2f} s (no operator cache), "
              f"{row['first_click_after_tab_s']:.2f} s after the tab's prewarm ({row['prewarm_s']:.2f} s); "
              f"later clicks {row['later_click_s']:.2f} s on one worker: {pids_same}"
              + (f"; a fresh worker per click: {row['second_click_fresh_worker_s']:.2f} s" if args.cold else ""),
              flush=True)
        print(f"  first click worker stages: {json.dumps({k: round(v, 2) for k, v in row['first_timings'].items()})}")
        print(f"  later click worker stages: {json.dumps({k: round(v, 2) for k, v in row['later_timings'].items()})}"
              f", Blender write {row['later_blender_write_s']:.2f} s", flush=True)
    if args.batch_pairs:
        secs = _batch(bpy_python, env, ckpts[args.checkpoints[0]], args.batch_pairs)
        report["batch"] = secs
        print(f"batch_animate.py, {args.batch_pairs} pairs in one process ({args.checkpoints[0]}): "
              f"first {secs[0]:.2f} s, then median {_med(secs[1:]):.2f} s ({', '.join(f'{s:.2f}' for s in secs)})")
    print(f"load average at end {os.getloadavg()[0]:.2f}")
    print("SCANTALK_BENCH_REPORT " + json.dumps(report))


if __name__ == "__main__":
    if sys.argv[1:2] == ["--inner"]:
        p = json.loads(Path(sys.argv[2]).read_text())
        try:
            result = _inner(p)
        except BaseException:
            import traceback

            traceback.print_exc()
            sys.stdout.flush()
            os._exit(1)
        print("SCANTALK_BENCH " + json.dumps(result), flush=True)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)
    main()

"""Operators + network side by side with the official reference: same session, one job at a time.

Run (the machine is shared: take the benchmark lock, and read the load printed on every line):

    flock /tmp/scantalk-bench.lock .venv/bin/python bench/bench_vs_reference.py \\
        --reference-cmd 'OPENBLAS_NUM_THREADS=1 /tmp/ref/venv/bin/python /tmp/ref/run.py {mesh} {audio} {style} {checkpoint}'

The official code is not part of this repository, and neither is a script that runs it
(../shared/oracle/README.md says how to make one). `--reference-cmd` is a shell command template
(placeholders {mesh} {audio} {style} {checkpoint}) whose last line of output is JSON with the
reference's seconds for `t_ops` (its `compute_operators`) and `t_net` (its `predict`); without it
only our side runs.

Cases, all with the oracle's checkpoint (small HuBERT, so the mesh side dominates):
- `flame`: FLAME 5,023 v, speech_b, vocaset (115 frames);
- `thanos`: the sculpted head, 10,229 v, speech_a, BIWI (126 frames);
- `subdiv_20k`: FLAME subdivided once, 20,018 v, speech_b, vocaset (115 frames), standing in for
  the 18.8k-vertex scan of the engine issue (not in shared/).
Runs alternate (ours, reference, ours, ...) so that both sides see the same machine load; each
run is a fresh process with a cold operator cache. Figures are medians; ratios are reference ÷ ours.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from bench_engine import ORACLE, SHARED, subdivided  # noqa: E402

CHECKPOINT = ORACLE / "scantalk_random.pth.tar"


def case_inputs(name: str) -> dict[str, str]:
    if name == "flame":
        return {"mesh": str(ORACLE / "FLAME_sample.ply"), "audio": str(ORACLE / "speech_b_16k.wav"), "style": "vocaset"}
    if name == "thanos":
        return {"mesh": str(SHARED / "testdata" / "thanos.ply"), "audio": str(ORACLE / "speech_a_16k.wav"),
                "style": "BIWI"}
    if name == "subdiv_20k":
        return {"mesh": str(subdivided("subdiv_20k")), "audio": str(ORACLE / "speech_b_16k.wav"), "style": "vocaset"}
    raise SystemExit(f"error: unknown case {name!r}; use flame, thanos or subdiv_20k")


def run_child(name: str) -> dict:
    """Our engine on one case, in this process: operators and network seconds, cold cache."""
    from scantalk_addon.mesh.meshio import load_mesh
    from scantalk_addon.pipeline import animate

    inputs = case_inputs(name)
    mesh = load_mesh(inputs["mesh"])
    anim = animate(mesh.vertices, mesh.triangles, inputs["audio"], CHECKPOINT, style=inputs["style"],
                   use_cache=False)
    t = anim.timings
    return {"t_ops": t["operators"], "t_net": t["network"], "frames": int(anim.frames.shape[0]),
            "vertices": int(len(mesh.vertices))}


def timed(cmd: list[str] | str, shell: bool) -> dict:
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    out = subprocess.run(cmd, shell=shell, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if out.returncode != 0:
        return {"error": (out.stderr or out.stdout)[-1500:], "load": load}
    result = json.loads(out.stdout.strip().splitlines()[-1])
    return {**result, "ops_plus_net": result["t_ops"] + result["t_net"], "load": load, "wall": wall}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cases", nargs="*", default=["flame", "thanos", "subdiv_20k"])
    parser.add_argument("--repeat", type=int, default=3, help="runs of ours per case")
    parser.add_argument("--reference-repeat", type=int, default=2, help="runs of the reference per case")
    parser.add_argument("--reference-cmd", help="shell command template for the reference (see above)")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(run_child(args.child)))
        return
    summary = []
    for name in args.cases:
        inputs = case_inputs(name)  # builds the subdivided mesh once, outside the timed runs
        ours, ref = [], []
        n_ref = args.reference_repeat if args.reference_cmd else 0
        for i in range(max(args.repeat, n_ref)):
            if i < args.repeat:
                r = timed([sys.executable, __file__, "--child", name], shell=False)
                ours.append(r)
                print(f"{name:10s} ours      run {i + 1}: " + _line(r), flush=True)
            if i < n_ref:
                cmd = args.reference_cmd.format(**{k: shlex.quote(v) for k, v in inputs.items()},
                                                checkpoint=shlex.quote(str(CHECKPOINT)))
                r = timed(cmd, shell=True)
                ref.append(r)
                print(f"{name:10s} reference run {i + 1}: " + _line(r), flush=True)
        summary.append((name, _median(ours), _median(ref)))
    print("\ncase        V      T  | ours ops  net  ops+net | reference ops  net  ops+net | ratio ops  net  ops+net")
    for name, o, r in summary:
        if o is None:
            print(f"{name:10s} (our runs failed)")
            continue
        line = (f"{name:10s} {o['vertices']:6d} {o['frames']:4d} | {o['t_ops']:6.2f} {o['t_net']:6.2f} "
                f"{o['ops_plus_net']:6.2f} s")
        if r is not None:
            line += (f" | {r['t_ops']:7.2f} {r['t_net']:7.2f} {r['ops_plus_net']:7.2f} s | "
                     f"{r['t_ops'] / o['t_ops']:5.1f}× {r['t_net'] / o['t_net']:5.1f}× "
                     f"{r['ops_plus_net'] / o['ops_plus_net']:5.1f}×")
        print(line + f"  (medians of {o['n']} / {r['n'] if r else 0}; load {o['load']:.1f})")


def _line(r: dict) -> str:
    if "error" in r:
        return f"FAILED (load {r['load']:.1f}): {r['error']}"
    return (f"ops {r['t_ops']:.2f}  net {r['t_net']:.2f}  ops+net {r['ops_plus_net']:.2f} s  "
            f"(V={r['vertices']}, T={r['frames']}, load {r['load']:.1f})")


def _median(runs: list[dict]) -> dict | None:
    good = [r for r in runs if "error" not in r]
    if not good:
        return None
    med = {k: statistics.median(r[k] for r in good) for k in ("t_ops", "t_net", "ops_plus_net", "load")}
    return {**med, "vertices": good[0]["vertices"], "frames": good[0]["frames"], "n": len(good)}


if __name__ == "__main__":
    main()

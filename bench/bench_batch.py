"""Batch benchmark: N meshes × M clips as separate `animate` calls vs one `batch`, side by side.

Run:  flock /tmp/scantalk-bench.lock .venv/bin/python bench/bench_batch.py [--clips 20] [--seconds 4]
          [--meshes FLAME_sample.ply flame_decimated.ply] [--checkpoint CKPT] [--workers N]

Both sides use the same operator cache, warmed first with one untimed `animate` per mesh (an
artist's cache is warm too), and the same checkpoint (default: the oracle's small one). Each
`animate` call is its own process, as a shell loop would run it (torch import and checkpoint
load every time); the batch is one `python -m scantalk_addon batch` on a LocalCluster (default:
one worker per core). The outputs of both sides are compared byte for byte where the thread
count matches (the batch's workers run one torch thread; the loop runs torch's default, so the
last frame may differ by ~1e-7: the maximum difference is printed). The load average before and
after is printed: the figures only mean something next to it.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import scipy.io.wavfile

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("SCANTALK_SHARED_DIR", REPO.parent / "shared"))
ORACLE = SHARED / "oracle"
RATE = 16000
sys.path.insert(0, str(REPO))


def read_pc2(path: Path) -> np.ndarray:
    from scantalk_addon.formats.frames import read_pc2 as read

    return read(path)[0]


def clips(folder: Path, n: int, seconds: float) -> list[Path]:
    """`n` distinct clips of `seconds` cut from the oracle's speech (looped), 16 kHz mono."""
    speech = np.concatenate([scipy.io.wavfile.read(ORACLE / f"speech_{c}_16k.wav")[1] for c in "ab"])
    length = int(seconds * RATE)
    speech = np.tile(speech, 2 + (n * RATE) // len(speech) + length // len(speech))
    out = []
    for i in range(n):
        p = folder / f"clip{i:02d}.wav"
        start = (i * RATE * 7) // 10  # a new 0.7 s offset each time
        scipy.io.wavfile.write(p, RATE, speech[start:start + length])
        out.append(p)
    return out


def run(cmd: list[str], env: dict[str, str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=REPO, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", type=int, default=20)
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--meshes", nargs="+", default=["FLAME_sample.ply", "flame_decimated.ply"],
                    help="mesh files (relative: in the oracle folder)")
    ap.add_argument("--checkpoint", default=str(ORACLE / "scantalk_random.pth.tar"))
    ap.add_argument("--workers", type=int, default=None, help="batch workers (default: one per core)")
    args = ap.parse_args()

    work = Path(tempfile.mkdtemp(prefix="scantalk-bench-batch-"))
    env = {k: v for k, v in os.environ.items() if k != "SCANTALK_CHECKPOINT"}
    env.update(SCANTALK_CACHE_DIR=str(work / "cache"), PYTHONPATH=str(REPO))
    meshes = [p if p.is_absolute() else ORACLE / p for p in map(Path, args.meshes)]
    audio = clips(work, args.clips, args.seconds)
    rows = [(m, a) for m in meshes for a in audio]
    manifest = work / "manifest.csv"
    manifest.write_text("mesh,audio,output\n" + "".join(f"{m},{a},{m.stem}_{a.stem}.pc2\n" for m, a in rows))
    animate = [sys.executable, "-m", "scantalk_addon", "animate", "--checkpoint", args.checkpoint]
    for m in meshes:  # warm the operator cache (both sides read it)
        run(animate + ["--mesh", str(m), "--audio", str(audio[0]), "-o", str(work / "warm.pc2")], env)

    load_before = os.getloadavg()
    loop_dir = work / "loop"
    loop_dir.mkdir()
    t_loop = 0.0
    for m, a in rows:
        t_loop += run(animate + ["--mesh", str(m), "--audio", str(a), "-o", str(loop_dir / f"{m.stem}_{a.stem}.pc2")],
                      env)
    batch = [sys.executable, "-m", "scantalk_addon", "batch", str(manifest), "--out", str(work / "batch"),
             "--checkpoint", args.checkpoint] + (["--workers", str(args.workers)] if args.workers else [])
    t_batch = run(batch, env)
    load_after = os.getloadavg()

    same = diff = 0
    worst = 0.0
    for m, a in rows:
        name = f"{m.stem}_{a.stem}.pc2"
        x, y = (work / "loop" / name).read_bytes(), (work / "batch" / name).read_bytes()
        if x == y:
            same += 1
        else:
            diff += 1
            worst = max(worst, float(np.abs(read_pc2(work / "loop" / name) - read_pc2(work / "batch" / name)).max()))
    n = len(rows)
    print(f"rows: {n} ({len(meshes)} meshes × {args.clips} clips of {args.seconds:g} s); "
          f"meshes {', '.join(m.name for m in meshes)}; {os.cpu_count()} cores")
    print(f"{'':24}{'wall s':>10}{'s / row':>10}")
    print(f"{'separate animate calls':24}{t_loop:10.1f}{t_loop / n:10.2f}")
    print(f"{'one batch':24}{t_batch:10.1f}{t_batch / n:10.2f}")
    print(f"speed-up: {t_loop / t_batch:.2f}x")
    print(f"outputs byte-equal: {same}/{n}; differing: {diff} (max |diff| {worst:.2e} m)")
    print(f"load average (1, 5, 15 min) before: {', '.join(f'{x:.2f}' for x in load_before)}; "
          f"after: {', '.join(f'{x:.2f}' for x in load_after)}")
    print(f"work folder: {work}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

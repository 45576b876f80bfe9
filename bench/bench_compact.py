"""Benchmark of the compact output (compact.py) on a 2-minute clip: K, errors, time.

The clip: 120 s of the oracle's speech_a and speech_b repeated, on FLAME (5,023 vertices), run
through pipeline.animate with the oracle checkpoint (3,599 frames at 30 fps). The engine run takes
minutes, so its displacements are kept in --disp (reused when the file exists). Then
`compact(disp, max_k=K)` for each --max-k, --repeat times: K, max and RMS error (mm), frames within
the 0.2 mm target, wall and CPU seconds, the load average.

    flock /tmp/scantalk-bench.lock .venv/bin/python bench/bench_compact.py [--disp long_disp.npy]
        [--max-k 64 128] [--repeat 3] [--checkpoint official.pth.tar]

--disp is reused when it exists: give a new path with another --checkpoint.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
import warnings
import wave
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
ORACLE = REPO.parent / "shared" / "oracle"
sys.path.insert(0, str(REPO))

from scantalk_addon.audio.waveform import load_audio  # noqa: E402
from scantalk_addon.motion.compact import compact  # noqa: E402
from scantalk_addon.mesh.meshio import load_mesh  # noqa: E402


def long_displacements(path: Path, seconds: float = 120.0,
                       checkpoint: Path = ORACLE / "scantalk_random.pth.tar") -> np.ndarray:
    if path.is_file():
        return np.load(path, allow_pickle=False)
    from scantalk_addon.pipeline import animate

    parts, n = [], 0
    a, b = (load_audio(ORACLE / f"speech_{s}_16k.wav") for s in "ab")
    while n < 16000 * seconds:
        parts += [a, b]
        n += len(a) + len(b)
    samples = np.concatenate(parts)[: int(16000 * seconds) - 100]
    mesh = load_mesh(ORACLE / "FLAME_sample.ply")
    with tempfile.TemporaryDirectory() as tmp:
        wav = Path(tmp) / "long.wav"
        with wave.open(str(wav), "wb") as f:
            f.setnchannels(1)
            f.setsampwidth(2)
            f.setframerate(16000)
            f.writeframes((np.clip(samples, -1, 1) * 32767).astype("<i2").tobytes())
        t0 = time.perf_counter()
        anim = animate(mesh.vertices, mesh.triangles, wav, checkpoint)
    print(f"engine: {anim.frames.shape} in {time.perf_counter() - t0:.1f} s, timings {anim.timings}")
    disp = (anim.frames - mesh.vertices.astype(np.float32)[None]).astype(np.float32)
    np.save(path, disp)
    return disp


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--disp", type=Path, default=Path("long_disp.npy"))
    ap.add_argument("--max-k", type=int, nargs="+", default=[64])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--checkpoint", type=Path, default=ORACLE / "scantalk_random.pth.tar",
                    help="the network that makes the clip (default: the oracle's random weights; the "
                         "0.2 mm target is meant for the official trained checkpoint)")
    args = ap.parse_args()
    disp = long_displacements(args.disp, checkpoint=args.checkpoint)
    print(f"clip: {disp.shape[0]} frames x {disp.shape[1]} vertices")
    for max_k in args.max_k:
        for _ in range(args.repeat):
            t0, c0 = time.perf_counter(), time.process_time()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                c = compact(disp, max_k=max_k)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            print(f"max_k {max_k}: K {c.k}{' (capped)' if c.capped else ''}, max {c.max_error_m * 1e3:.3f} mm, "
                  f"RMS {c.rms_error * 1e3:.4f} mm, frames within 0.2 mm {(c.frame_errors <= 2e-4).sum()}/"
                  f"{len(disp)}, wall {wall:.2f} s, CPU {cpu:.2f} s, load {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()

"""One training step (forward, backward, Adam) on FLAME (5,023 vertices) with a 4 s clip: time and peak RSS.

The issue's target: >= 30x faster than the official code on this CPU (measured there at 171-181 s of
CPU and 5.1 GiB for that step, one thread, the dense decoder dominating), in <= 1 GiB.

    .venv/bin/python bench/bench_train.py [--threads 1] [--steps 3] [--loss mse|masked] [--device cpu|cuda]

Uses the random-weights oracle checkpoint (official format, small 2-layer HuBERT: the official
figures above are for that same HuBERT) and the oracle FLAME mesh and speech; the clip is the two
oracle WAVs joined and cut to 4.0 s = 120 frames at 30 fps (the official measurement: 119).
Prints one JSON line: median / all step times, the first (cold) step, peak RSS of the process.
`--learning` instead runs the learning benchmark (teacher → student on one template, see
`learning()`).
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import sys
import time
import wave
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
ORACLE = ROOT.parent / "shared" / "oracle"

from scantalk_addon.audio.waveform import load_audio  # noqa: E402
from scantalk_addon.mesh.meshio import load_mesh  # noqa: E402
from scantalk_addon.mesh.opcache import load_or_compute  # noqa: E402
from scantalk_addon.net.checkpoint import load_checkpoint  # noqa: E402
from scantalk_addon.train.losses import Chunked, LossSpec  # noqa: E402
from scantalk_addon.train.network import AudioTraining, TrainOperators, TrainScanTalk, step_gradients  # noqa: E402


def four_seconds(out: Path) -> Path:
    """speech_a + speech_b joined, cut to 4.0 s (16 kHz mono 16-bit)."""
    data = b""
    for name in ("speech_a_16k.wav", "speech_b_16k.wav"):
        with wave.open(str(ORACLE / name), "rb") as w:
            params = w.getparams()
            data += w.readframes(w.getnframes())
    with wave.open(str(out), "wb") as w:
        w.setparams(params)
        w.writeframes(data[: 4 * 16000 * 2])
    return out


def peak_rss_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # KiB on Linux


def step_time(args: argparse.Namespace) -> dict:
    device = torch.device(args.device)
    model = TrainScanTalk.from_weights(load_checkpoint(ORACLE / "scantalk_random.pth.tar")).to(device)
    model.set_trainable("all")
    model.set_audio_training(AudioTraining.off())
    model.train()
    optim = torch.optim.Adam(model.parameters(), lr=1e-4)
    mesh = load_mesh(ORACLE / "FLAME_sample.ply")
    ops, _ = load_or_compute(mesh.vertices, mesh.triangles, 128)
    top = TrainOperators.from_numpy(ops.mass, ops.evals, ops.evecs, ops.grad_x, ops.grad_y, device)
    wav = four_seconds(Path("/tmp") / "scantalk_bench_train_4s.wav")
    wave_t = torch.from_numpy(load_audio(wav)).to(device)
    template = torch.from_numpy(mesh.vertices.astype(np.float32)).to(device)
    n = 120
    gen = torch.Generator().manual_seed(0)
    target = (template.cpu() + 0.003 * torch.randn((n, *template.shape), generator=gen)).to(device)
    lips = np.arange(0, mesh.vertices.shape[0], 13)
    times, cpu = [], []
    rss_before = peak_rss_gib()
    for _ in range(args.steps + 1):
        c0 = time.process_time()
        if device.type == "cuda":
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        optim.zero_grad()
        crit = Chunked(LossSpec(args.loss), n, template.shape[0], lips)
        step_gradients(model, wave_t, template, target, top, crit, chunk=args.chunk)
        torch.nn.utils.clip_grad_norm_(list(model.parameters()), 10.0)
        optim.step()
        if device.type == "cuda":
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    out = {"bench": "train_step", "vertices": int(template.shape[0]), "frames": n, "loss": args.loss,
           "threads": torch.get_num_threads(), "device": str(device), "cold_s": round(times[0], 3),
           "median_s": round(statistics.median(times[1:]), 3), "steps_s": [round(t, 3) for t in times[1:]],
           "median_cpu_s": round(statistics.median(cpu[1:]), 3), "min_s": round(min(times[1:]), 3),
           "min_cpu_s": round(min(cpu[1:]), 3), "peak_rss_before_steps_gib": round(rss_before, 3),
           "peak_rss_gib": round(peak_rss_gib(), 3),
           "official_cpu_s": [171, 181], "speedup_vs_171s_median": round(171 / statistics.median(times[1:]), 1),
           "speedup_vs_171s_min_cpu": round(171 / min(cpu[1:]), 1)}
    if device.type == "cuda":
        out["peak_gpu_gib"] = round(torch.cuda.max_memory_allocated() / 2**30, 3)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1, as train)")
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--loss", choices=("mse", "masked"), default="mse")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--chunk", type=int, default=None)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    print(json.dumps(step_time(args)))


if __name__ == "__main__":
    main()

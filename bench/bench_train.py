"""One training step (forward, backward, Adam) on FLAME (5,023 vertices) with a 4 s clip: time and peak RSS.

The issue's target: >= 30x faster than the official code on this CPU (measured there at 171-181 s of
CPU and 5.1 GiB for that step, one thread, the dense decoder dominating), in <= 1 GiB.

    .venv/bin/python bench/bench_train.py [--threads 1] [--steps 3] [--loss mse|masked] [--device cpu|cuda]

Uses the random-weights oracle checkpoint (official format, small 2-layer HuBERT: the official
figures above are for that same HuBERT) and the oracle FLAME mesh and speech; the clip is the two
oracle WAVs joined and cut to 4.0 s = 120 frames at 30 fps (the official measurement: 119).
Prints one JSON line: median / all step times, the first (cold) step, peak RSS of the process.
`--dense-reference` then also times, in the same run and process, one step of the same network the
way the official code computes it (dense V×V gradient operators applied to every frame, the
decoder's input concatenated, one graph for the clip: a transcription of spec §5/§6, not the
official code, which is not run here) and prints the ratio of the two at the same machine load.
The learning benchmark is bench/bench_learning.py.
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


def _dense_net(params: dict, prefix: str, x: torch.Tensor, dense: dict) -> torch.Tensor:
    """DiffusionNet with dense operators per frame, as the official batched code: (T, V, C_in) → (T, V, C_out)."""
    import torch.nn.functional as F

    w = {k[len(prefix):]: v for k, v in params.items() if k.startswith(prefix)}
    h = F.linear(x, w["first_lin.weight"], w["first_lin.bias"])
    b = 0
    while f"block_{b}.diffusion.diffusion_time" in w:
        p = f"block_{b}."
        t = w[p + "diffusion.diffusion_time"]
        spec = torch.matmul(dense["phi"].t(), h * dense["mass"][:, None])
        diff = torch.matmul(dense["phi"], torch.exp(-dense["evals"][:, None] * t[None, :]) * spec)
        gx, gy = torch.matmul(dense["gx"], diff), torch.matmul(dense["gy"], diff)
        a_re, a_im = w[p + "gradient_features.A_re.weight"], w[p + "gradient_features.A_im.weight"]
        feat = torch.tanh(gx * (F.linear(gx, a_re) - F.linear(gy, a_im)) + gy * (F.linear(gy, a_re) + F.linear(gx, a_im)))
        z = torch.cat([h, diff, feat], dim=-1)
        for i in range(3):
            z = F.linear(z, w[p + f"mlp.miniMLP_mlp_layer_{i:03d}.weight"], w[p + f"mlp.miniMLP_mlp_layer_{i:03d}.bias"])
            z = F.relu(z) if i < 2 else z
        h = h + z
        b += 1
    return F.linear(h, w["last_lin.weight"], w["last_lin.bias"])


def dense_step(model: TrainScanTalk, ops, wave_t: torch.Tensor, template: torch.Tensor, target: torch.Tensor) -> float:
    """One forward + backward + Adam step computed the official way (dense operators); seconds."""
    dense = {"phi": torch.tensor(ops.evecs, dtype=torch.float32), "mass": torch.tensor(ops.mass, dtype=torch.float32),
             "evals": torch.tensor(ops.evals, dtype=torch.float32),
             "gx": torch.tensor(ops.grad_x.toarray(), dtype=torch.float32),
             "gy": torch.tensor(ops.grad_y.toarray(), dtype=torch.float32)}
    optim = torch.optim.Adam(model.parameters(), lr=1e-4)
    t0 = time.perf_counter()
    params = dict(model.named_parameters())
    model.clamp_times()
    latent = model.audio_latent(wave_t, target.shape[0])
    f = _dense_net(params, "encoder.", template[None], dense)[0]
    t = latent.shape[0]
    comb = torch.cat([f[None].expand(t, -1, -1), latent[:, None, :].expand(-1, f.shape[0], -1)], dim=-1)
    pred = _dense_net(params, "decoder.", comb, dense) + template
    optim.zero_grad()
    torch.nn.functional.mse_loss(pred, target).backward()
    optim.step()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1, as train)")
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--loss", choices=("mse", "masked"), default="mse")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--chunk", type=int, default=None)
    ap.add_argument("--dense-reference", action="store_true",
                    help="also time one dense (official-style) step in this run, and print the ratio")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    out = step_time(args)
    if args.dense_reference:
        c0 = time.process_time()
        out["dense_step_s"] = round(_dense_reference(args), 2)
        out["dense_step_cpu_s"] = round(time.process_time() - c0, 2)
        out["dense_peak_rss_gib"] = round(peak_rss_gib(), 3)
        out["ratio_wall_median"] = round(out["dense_step_s"] / out["median_s"], 1)
        out["ratio_cpu_median"] = round(out["dense_step_cpu_s"] / out["median_cpu_s"], 1)
    print(json.dumps(out))


def _dense_reference(args: argparse.Namespace) -> float:
    model = TrainScanTalk.from_weights(load_checkpoint(ORACLE / "scantalk_random.pth.tar"))
    model.set_audio_training(AudioTraining.off())
    model.train()
    mesh = load_mesh(ORACLE / "FLAME_sample.ply")
    ops, _ = load_or_compute(mesh.vertices, mesh.triangles, 128)
    wave_t = torch.from_numpy(load_audio(four_seconds(Path("/tmp") / "scantalk_bench_train_4s.wav")))
    template = torch.from_numpy(mesh.vertices.astype(np.float32))
    gen = torch.Generator().manual_seed(0)
    target = template + 0.003 * torch.randn((120, *template.shape), generator=gen)
    return dense_step(model, ops, wave_t, template, target)


if __name__ == "__main__":
    main()

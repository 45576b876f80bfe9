"""Engine benchmark: per-stage seconds and peak RSS, against the reference's own timings.

Run:  .venv/bin/python bench/bench_engine.py [--repeat 3] [--cases NAME ...]

Cases (each runs in a fresh child process, so its peak RSS is its own):
- the two oracle cases (small 2-layer HuBERT), compared with meta.json's t_ops_s + t_net_s;
- `hubert_base_5s`: a full-size HuBERT-base random checkpoint this script writes itself (the
  release's key layout: 12 layers, conv width 512, FFN 3072, positional kernel 128) on 5 s of
  speech and the 5k FLAME head — the ≤ 4 s (operators + network) target;
- `subdiv_20k` and `face_100k`: FLAME subdivided once (~20k vertices) and the libigl face scan
  subdivided once (~104k vertices, rescaled to metres), with the full-size checkpoint.
Operators are computed cold (no cache) for the timings; `cache_hit` is timed separately.
Figures are medians over --repeat runs; this machine is noisy, so read ratios, not decimals.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("SCANTALK_SHARED_DIR", REPO.parent / "shared"))
ORACLE = SHARED / "oracle"
WORK = Path(os.environ.get("SCANTALK_BENCH_DIR", Path(tempfile.gettempdir()) / "scantalk-bench"))
sys.path.insert(0, str(REPO))


def full_size_checkpoint() -> Path:
    """A random checkpoint with the release's shapes (HuBERT-base inside), written once."""
    path = WORK / "hubert_base_random.pth.tar"
    if path.exists():
        return path
    import torch

    small = torch.load(ORACLE / "scantalk_random.pth.tar", weights_only=True)["autoencoder_state_dict"]
    g = torch.Generator().manual_seed(1234)

    def rnd(*shape: int, scale: float | None = None) -> torch.Tensor:
        fan_in = shape[1] * (shape[2] if len(shape) > 2 else 1) if len(shape) > 1 else shape[0]
        return torch.randn(*shape, generator=g) * (scale if scale is not None else fan_in ** -0.5)

    p = "audio_encoder."
    sd = {k: v for k, v in small.items() if not k.startswith(p)}
    sd[p + "masked_spec_embed"] = torch.rand(768, generator=g)
    kernels = (10, 3, 3, 3, 3, 2, 2)
    for i, k in enumerate(kernels):
        sd[p + f"feature_extractor.conv_layers.{i}.conv.weight"] = rnd(512, 1 if i == 0 else 512, k)
    sd[p + "feature_extractor.conv_layers.0.layer_norm.weight"] = torch.ones(512)
    sd[p + "feature_extractor.conv_layers.0.layer_norm.bias"] = torch.zeros(512)
    sd[p + "feature_projection.layer_norm.weight"] = torch.ones(512)
    sd[p + "feature_projection.layer_norm.bias"] = torch.zeros(512)
    sd[p + "feature_projection.projection.weight"] = rnd(768, 512)
    sd[p + "feature_projection.projection.bias"] = torch.zeros(768)
    sd[p + "encoder.pos_conv_embed.conv.weight_v"] = rnd(768, 48, 128)
    sd[p + "encoder.pos_conv_embed.conv.weight_g"] = torch.full((1, 1, 128), 0.05)
    sd[p + "encoder.pos_conv_embed.conv.bias"] = torch.zeros(768)
    sd[p + "encoder.layer_norm.weight"] = torch.ones(768)
    sd[p + "encoder.layer_norm.bias"] = torch.zeros(768)
    for layer in range(12):
        q = p + f"encoder.layers.{layer}."
        for name in ("q_proj", "k_proj", "v_proj", "out_proj"):
            sd[q + f"attention.{name}.weight"] = rnd(768, 768)
            sd[q + f"attention.{name}.bias"] = torch.zeros(768)
        for ln in ("layer_norm", "final_layer_norm"):
            sd[q + f"{ln}.weight"] = torch.ones(768)
            sd[q + f"{ln}.bias"] = torch.zeros(768)
        sd[q + "feed_forward.intermediate_dense.weight"] = rnd(3072, 768)
        sd[q + "feed_forward.intermediate_dense.bias"] = torch.zeros(3072)
        sd[q + "feed_forward.output_dense.weight"] = rnd(768, 3072)
        sd[q + "feed_forward.output_dense.bias"] = torch.zeros(768)
    WORK.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    torch.save({"epoch": 0, "autoencoder_state_dict": sd, "optimizer_state_dict": {}}, tmp)
    os.replace(tmp, path)
    return path


def five_seconds_of_speech() -> Path:
    """5.0 s at 16 kHz: the two oracle clips back to back, cut."""
    path = WORK / "speech_5s_16k.wav"
    if not path.exists():
        import numpy as np
        from scipy.io import wavfile

        parts = [wavfile.read(ORACLE / n)[1] for n in ("speech_a_16k.wav", "speech_b_16k.wav")]
        WORK.mkdir(parents=True, exist_ok=True)
        wavfile.write(path, 16000, np.concatenate(parts)[: 5 * 16000])
    return path


def subdivided(name: str) -> Path:
    import numpy as np
    import trimesh

    path = WORK / f"{name}.ply"
    if path.exists():
        return path
    if name == "subdiv_20k":
        mesh = trimesh.load(ORACLE / "FLAME_sample.ply", process=False)
        v, f = trimesh.remesh.subdivide(np.asarray(mesh.vertices), np.asarray(mesh.faces))
    else:
        mesh = trimesh.load(SHARED / "testdata" / "igl_face.obj", process=False, force="mesh")
        v, f = trimesh.remesh.subdivide(np.asarray(mesh.vertices), np.asarray(mesh.faces))
        v = (v - v.mean(axis=0)) * 0.01  # centimetres → metres, near the origin
    WORK.mkdir(parents=True, exist_ok=True)
    trimesh.Trimesh(v, f, process=False).export(path)
    return path


def case_inputs(name: str) -> dict:
    meta = json.loads((ORACLE / "meta.json").read_text())
    for case in meta["cases"]:
        if case["name"] == name:
            return {"mesh": str(ORACLE / case["mesh"]), "audio": str(ORACLE / case["audio"]),
                    "checkpoint": str(ORACLE / "scantalk_random.pth.tar"), "style": case["style"],
                    "reference_s": case["t_ops_s"] + case["t_net_s"]}
    audio = str(five_seconds_of_speech())
    ckpt = str(full_size_checkpoint())
    mesh = str(ORACLE / "FLAME_sample.ply") if name == "hubert_base_5s" else str(subdivided(name))
    return {"mesh": mesh, "audio": audio, "checkpoint": ckpt, "style": "vocaset", "reference_s": None}


def run_child(name: str) -> dict:
    """One measurement, in this process: stage seconds and peak RSS."""
    import numpy as np

    from scantalk_addon.mesh.meshio import load_mesh
    from scantalk_addon.pipeline import animate

    inputs = case_inputs(name)
    t0 = time.perf_counter()
    mesh = load_mesh(inputs["mesh"])
    mesh_s = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as cache:
        anim = animate(mesh.vertices, mesh.triangles, inputs["audio"], inputs["checkpoint"], style=inputs["style"],
                       cache_dir=cache)
        t0 = time.perf_counter()
        animate(mesh.vertices, mesh.triangles, inputs["audio"], inputs["checkpoint"], style=inputs["style"],
                cache_dir=cache)
        hit = time.perf_counter() - t0
        from scantalk_addon.mesh.opcache import load_or_compute

        t0 = time.perf_counter()
        load_or_compute(np.asarray(mesh.vertices, np.float32), mesh.triangles, k=128, cache_dir=cache)
        hit_ops = time.perf_counter() - t0
    t = anim.timings
    return {"case": name, "vertices": int(len(mesh.vertices)), "frames": int(anim.frames.shape[0]),
            "mesh_load": mesh_s, **{k: t[k] for k in ("load", "audio", "operators", "network")},
            "ops_plus_net": t["operators"] + t["network"], "second_run_total": hit, "cache_hit_operators": hit_ops,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "reference_s": inputs["reference_s"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--cases", nargs="*",
                        default=["flame_speech_b", "decimated_speech_a", "hubert_base_5s", "subdiv_20k", "face_100k"])
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(run_child(args.child)))
        return
    for name in args.cases:
        case_inputs(name)  # build inputs once, outside the timed children
        runs = []
        for _ in range(args.repeat if not name.startswith("face") else 1):
            out = subprocess.run([sys.executable, __file__, "--child", name], capture_output=True, text=True)
            if out.returncode != 0:
                print(f"{name}: FAILED\n{out.stderr[-2000:]}")
                break
            runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
        if not runs:
            continue
        med = {k: statistics.median(r[k] for r in runs) for k in runs[0] if isinstance(runs[0][k], float)}
        line = (f"{name:20s} V={runs[0]['vertices']:6d} T={runs[0]['frames']:3d} | "
                f"load {med['load']:.2f}  audio {med['audio']:.3f}  operators {med['operators']:.2f}  "
                f"network {med['network']:.2f}  ops+net {med['ops_plus_net']:.2f} s | "
                f"cache-hit operators {med['cache_hit_operators']:.3f} s | peak RSS {med['peak_rss_mb']:.0f} MB")
        if runs[0]["reference_s"]:
            line += f" | reference {runs[0]['reference_s']:.2f} s → {runs[0]['reference_s'] / med['ops_plus_net']:.1f}×"
        print(line + f"  (median of {len(runs)})", flush=True)


if __name__ == "__main__":
    main()

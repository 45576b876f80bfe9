"""Tiny training material made on the fly: a small random ScanTalk checkpoint in the official
format, a small closed mesh, WAVs cut from the oracle speech, and motion a teacher network made.

Small enough that a training step takes a fraction of a second, so the tests stay fast.
"""

from __future__ import annotations

import json
import wave
from pathlib import Path

import numpy as np
import torch
import trimesh

from scantalk_addon.train.network import Sizes, TrainScanTalk

TINY = Sizes(latent=8, lstm_layers=1, blocks=2, hidden=64, hubert_layers=1, ffn=32, conv_widths=(16,) * 7,
             pos_kernel=4, pos_groups=16)


def tiny_model(seed: int, sizes: Sizes = TINY) -> TrainScanTalk:
    """Every weight seeded and random (the decoder's last_lin too, so the motion is not zero)."""
    torch.manual_seed(seed)
    model = TrainScanTalk(sizes)
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if name.endswith("diffusion_time"):
                p.copy_(torch.rand(p.shape, generator=gen) * 1e-3)
            elif name.endswith("last_lin.weight") and name.startswith("decoder"):
                p.copy_(torch.randn(p.shape, generator=gen) * 2e-3)
            elif p.dim() >= 2:
                p.copy_(torch.randn(p.shape, generator=gen) / np.sqrt(p[0].numel()))
            else:
                p.copy_(torch.randn(p.shape, generator=gen) * 0.1 + (1.0 if "norm" in name and "weight" in name else 0))
    return model


def save_checkpoint(model: TrainScanTalk, path: Path) -> Path:
    torch.save({"epoch": 0, "autoencoder_state_dict": model.official_state_dict(),
                "optimizer_state_dict": {"state": {}, "param_groups": []}}, path)
    return path


def tiny_mesh() -> tuple[np.ndarray, np.ndarray]:
    """A 162-vertex sphere of radius 9 cm (head-sized, metres), slightly squashed so it is not symmetric."""
    m = trimesh.creation.icosphere(subdivisions=2, radius=0.09)
    v = np.asarray(m.vertices) * np.array([1.0, 1.2, 0.9])
    return v, np.asarray(m.faces, dtype=np.int64)


def cut_wav(source: Path, out: Path, start: float, seconds: float) -> Path:
    with wave.open(str(source), "rb") as src:
        p = src.getparams()
        src.setpos(int(p.framerate * start))
        data = src.readframes(int(p.framerate * seconds))
    with wave.open(str(out), "wb") as dst:
        dst.setparams(p)
        dst.writeframes(data)
    return out


def teacher_motion(teacher: TrainScanTalk, wav: Path, vertices: np.ndarray, faces: np.ndarray, fps: int = 30
                   ) -> np.ndarray:
    """(T, V, 3) the teacher predicts for the clip (T from the clip length at `fps`)."""
    from scantalk_addon.audio.waveform import load_audio
    from scantalk_addon.mesh.opcache import load_or_compute
    from scantalk_addon.train.network import TrainOperators

    ops, _ = load_or_compute(vertices, faces, 128, use_cache=False)
    top = TrainOperators.from_numpy(ops.mass, ops.evals, ops.evecs, ops.grad_x, ops.grad_y)
    w = torch.from_numpy(load_audio(wav))
    n = int(w.shape[0] / 16000 * fps)
    teacher.eval()
    with torch.no_grad():
        return teacher(w, torch.from_numpy(vertices.astype(np.float32)), top, n).numpy()


def studio_folder(root: Path, speech: Path, teacher: TrainScanTalk, clips: int = 3, seconds: float = 0.7,
                  val: int = 1) -> Path:
    """A studio layout: neutral.ply, clip_i.npy + clip_i.wav from the teacher, manifest.json."""
    root.mkdir(parents=True, exist_ok=True)
    v, f = tiny_mesh()
    trimesh.Trimesh(v, f, process=False).export(root / "neutral.ply")
    np.save(root / "lips.npy", np.arange(0, 40))
    np.save(root / "upper.npy", np.arange(80, 160))
    entries = []
    for i in range(clips + val):
        wav = cut_wav(speech, root / f"clip_{i}.wav", 0.3 + 0.8 * i, seconds)
        np.save(root / f"clip_{i}.npy", teacher_motion(teacher, wav, v, f))
        entries.append({"motion": f"clip_{i}.npy", "audio": f"clip_{i}.wav", "split": "val" if i >= clips else "train"})
    (root / "manifest.json").write_text(json.dumps({"template": "neutral.ply", "fps": 30, "lips": "lips.npy",
                                                    "upper": "upper.npy", "clips": entries}))
    return root

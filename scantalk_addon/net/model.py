"""The ScanTalk network at inference (spec §6).

f = encoder(vertices) on the neutral mesh; a = BiLSTM(audio_embedding(HuBERT(audio))) per frame;
displacement_t = decoder(cat[f, a_t]); output = vertices + displacement. The decoder runs through
`FrameDecoder`, which shares one mesh's sparse operators across all frames.
"""

from __future__ import annotations

import os
import threading
from concurrent.futures import Executor
from pathlib import Path
from typing import Callable

import torch

from .checkpoint import ScanTalkWeights, load_checkpoint
from .diffusion_net import DiffusionNet, FrameDecoder, SpectralOperators, decode_frames
from ..errors import AudioError
from .hubert import Hubert, frame_count, resample_features, window_frames


def _usable_cpus() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


class ScanTalk:
    """Weights of one checkpoint, arranged for fast CPU inference."""

    def __init__(self, weights: ScanTalkWeights) -> None:
        self.weights_path = weights.path
        self.warnings = list(weights.warnings)  # e.g. half-precision weights cast to float32
        self.latent = weights.latent
        self.hubert = Hubert.from_state_dict(weights.state, prefix="audio_encoder.")
        self.embed_w = weights.state["audio_embedding.weight"].t().contiguous()
        self.embed_b = weights.state["audio_embedding.bias"]
        self.lstm = torch.nn.LSTM(input_size=weights.latent, hidden_size=weights.latent // 2,
                                  num_layers=weights.lstm_layers, batch_first=True, bidirectional=True)
        self.lstm.load_state_dict(weights.group("lstm."))
        self.lstm.eval()
        self.encoder = DiffusionNet(weights.group("encoder."), weights.encoder)
        self.decoder = DiffusionNet(weights.group("decoder."), weights.decoder)

    @classmethod
    def from_checkpoint(cls, path: str | Path) -> "ScanTalk":
        return cls(load_checkpoint(path))

    @torch.inference_mode()
    def audio_latent(self, wave: torch.Tensor, fps: int, workers: int | None = None,
                     stop: threading.Event | None = None) -> torch.Tensor:
        """(N,) normalised 16 kHz samples → (T, h) per-frame latents at `fps`.

        The conv features (50 Hz) are interpolated to T = int(T50 / 50 · fps) frames *before*
        the transformer, as in the reference. Clips up to `hubert.EXACT_SECONDS` get attention
        over the whole clip (exact); longer ones windows of that length, cross-faded. Memory is
        O(T) either way. `workers` (default: the CPUs this process may use) is how many feature
        chunks / windows run at once on threads; a short clip is one of each. `stop` set (the caller
        failed) ends it at the next chunk or window with CancelledError.
        """
        if workers is None:
            workers = _usable_cpus()
        features = self.hubert.extract_features(wave, workers=workers, stop=stop)
        n_frames = frame_count(int(features.shape[0]), fps)
        if n_frames < 1:
            seconds = wave.shape[0] / 16000
            raise AudioError(
                f"the audio is too short ({seconds:.3f} s) to give one frame at {fps} fps; "
                "use a clip of at least 0.1 s"
            )
        features = resample_features(features, n_frames)
        window, overlap = window_frames(fps)
        hidden = self.hubert.encode(features, window, overlap, workers=workers, stop=stop)  # (T, 768)
        del features
        embedded = torch.addmm(self.embed_b, hidden, self.embed_w)  # (T, h)
        latent, _ = self.lstm(embedded[None])
        return latent[0]

    @torch.inference_mode()
    def vertex_features(self, vertices: torch.Tensor, ops: SpectralOperators) -> torch.Tensor:
        """(V, 3) float32 neutral positions → (V, h) encoder features."""
        return self.encoder.forward(vertices, ops)

    @torch.inference_mode()
    def displacements(self, vertices: torch.Tensor, latent: torch.Tensor, ops: SpectralOperators,
                      on_chunk: Callable[[int, int], None] | None = None,
                      chunk: int | None = None, pool: Executor | None = None,
                      workers: int = 1,
                      sink: Callable[[int, torch.Tensor], None] | None = None) -> torch.Tensor | None:
        """(V, 3) neutral positions, (T, h) latents → (T, V, 3) float32 displacements; with `sink`,
        None: the frames go to it chunk by chunk instead (diffusion_net.decode_frames)."""
        decoder = FrameDecoder(self.decoder, self.vertex_features(vertices, ops), ops)
        return decode_frames(decoder, latent, on_chunk=on_chunk, chunk=chunk, pool=pool, workers=workers,
                             sink=sink)

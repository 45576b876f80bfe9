"""The ScanTalk network at inference (spec §6).

f = encoder(vertices) on the neutral mesh; a = BiLSTM(audio_embedding(HuBERT(audio))) per frame;
displacement_t = decoder(cat[f, a_t]); output = vertices + displacement. The decoder runs through
`FrameDecoder`, which shares one mesh's sparse operators across all frames.
"""

from __future__ import annotations

from concurrent.futures import Executor
from pathlib import Path
from typing import Callable

import torch

from .checkpoint import ScanTalkWeights, load_checkpoint
from .diffusion_net import DiffusionNet, FrameDecoder, SpectralOperators, decode_frames
from .errors import AudioError
from .hubert import Hubert, frame_count, resample_features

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
    def audio_latent(self, wave: torch.Tensor, fps: int) -> torch.Tensor:
        """(N,) normalised 16 kHz samples → (T, h) per-frame latents at `fps`.

        The conv features (50 Hz) are interpolated to T = int(T50 / 50 · fps) frames *before*
        the transformer, as in the reference.
        """
        features = self.hubert.extract_features(wave)
        n_frames = frame_count(int(features.shape[0]), fps)
        if n_frames < 1:
            seconds = wave.shape[0] / 16000
            raise AudioError(
                f"the audio is too short ({seconds:.3f} s) to give one frame at {fps} fps; "
                "use a clip of at least 0.1 s"
            )
        hidden = self.hubert.encode(resample_features(features, n_frames))  # (T, 768)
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
                      workers: int = 1) -> torch.Tensor:
        """(V, 3) neutral positions, (T, h) latents → (T, V, 3) float32 displacements."""
        decoder = FrameDecoder(self.decoder, self.vertex_features(vertices, ops), ops)
        return decode_frames(decoder, latent, on_chunk=on_chunk, chunk=chunk, pool=pool, workers=workers)

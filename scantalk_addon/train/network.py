"""The ScanTalk network as torch modules for training: autograd, train mode, the official names.

Why a second implementation next to net/: the inference network there runs under
`inference_mode` with fused, pre-transposed weights and in-place tiles (exact and fast, but it
cannot be differentiated). This one is plain `nn.Module`s whose `state_dict()` has exactly the
official keys in the official order (`audio_encoder.*` as transformers' HubertModel names them,
then `encoder.`, `decoder.`, `audio_embedding.`, `lstm.`), so a checkpoint written from it is an
official checkpoint and an Adam state indexes the parameters as the official script's does.

What is the same as the official training forward (spec: scantalk-training.md §b):
- HuBERT with its CNN feature extractor frozen; the CNN's 50 Hz features are interpolated to the
  ground truth's frame count *before* the projection; in train mode the dropouts, LayerDrop and
  SpecAugment time masking of the hub config (`AudioTraining`; `AudioTraining.off()` disables all).
- Each DiffusionNet block clamps its `diffusion_time` in place to >= 1e-8 before use.
- decoder(cat[f, a_t]) + template, with f the encoder features of the neutral template.
What differs, and why it gives the same numbers: the decoder does not densify L/gradX/gradY nor
expand them over frames; every frame shares one mesh's sparse gradient operator (`SparseGrad`),
and `step_gradients` runs the decoder a few frames at a time, backpropagating each chunk as it
goes, so memory is O(V · chunk) instead of O(T · V + V²) and the gradient is the same sum.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.sparse
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..net.checkpoint import ScanTalkWeights

#: Clamp of every DiffusionNet diffusion time before use (the official in-place clamp).
MIN_DIFFUSION_TIME = 1e-8
_LN_EPS = 1e-5
_HEAD_DIM = 64
_CONV_STRIDES = (5, 2, 2, 2, 2, 2, 2)
_POS = "audio_encoder.encoder.pos_conv_embed.conv."
_NEW_POS = (_POS + "parametrizations.weight.original0", _POS + "parametrizations.weight.original1")


@dataclass(frozen=True)
class AudioTraining:
    """HuBERT's stochastic train-mode switches (hubert-base-ls960's config, as the spec reads it)."""

    hidden_dropout: float = 0.1
    attention_dropout: float = 0.1
    activation_dropout: float = 0.1
    feat_proj_dropout: float = 0.1
    layerdrop: float = 0.1
    mask_time_prob: float = 0.05
    mask_time_length: int = 10
    mask_time_min_masks: int = 2

    @classmethod
    def off(cls) -> "AudioTraining":
        """No dropout, no LayerDrop, no SpecAugment: train mode then computes what eval mode does."""
        return cls(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


# ------------------------------------------------------------------------------------ operators


class _SparseMatrix:
    """A (R, V) float32 sparse matrix and its transpose, multiplied with (V, M) dense tensors.

    On the CPU scipy's CSR product (the engine's choice: ~4x torch.sparse.mm for these shapes);
    elsewhere torch's sparse CSR on the tensor's device.
    """

    def __init__(self, matrix: scipy.sparse.spmatrix, device: torch.device) -> None:
        m = scipy.sparse.csr_matrix(matrix, dtype=np.float32)
        m.sort_indices()
        self.shape = m.shape
        self.device = device
        if device.type == "cpu":
            self.fwd, self.bwd = m, m.T.tocsr()
        else:
            def to_torch(a: scipy.sparse.csr_matrix) -> Tensor:
                return torch.sparse_csr_tensor(torch.from_numpy(a.indptr.astype(np.int64)),
                                               torch.from_numpy(a.indices.astype(np.int64)),
                                               torch.from_numpy(a.data), size=a.shape).to(device)
            self.fwd, self.bwd = to_torch(m), to_torch(m.T.tocsr())

    def _mul(self, a: object, x: Tensor) -> Tensor:
        if self.device.type == "cpu":
            return torch.from_numpy(a @ x.detach().contiguous().numpy())
        return torch.sparse.mm(a, x.contiguous())

    def mul(self, x: Tensor) -> Tensor:
        return self._mul(self.fwd, x)

    def mul_t(self, x: Tensor) -> Tensor:
        return self._mul(self.bwd, x)


class SparseGrad(torch.autograd.Function):
    """(gX, gY) = (Gx x, Gy x) for constant sparse Gx, Gy; backward Gxᵀ g_x + Gyᵀ g_y (two outputs,
    so that no (2V, ·) result is sliced and no slice's gradient is zero-filled)."""

    @staticmethod
    def forward(ctx, x: Tensor, gx: _SparseMatrix, gy: _SparseMatrix) -> tuple[Tensor, Tensor]:  # type: ignore[override]
        ctx.gx, ctx.gy = gx, gy
        return gx.mul(x), gy.mul(x)

    @staticmethod
    def backward(ctx, g_x: Tensor, g_y: Tensor) -> tuple[Tensor, None, None]:  # type: ignore[override]
        out = ctx.gx.mul_t(g_x)
        return out.add_(ctx.gy.mul_t(g_y)), None, None


@dataclass(frozen=True)
class TrainOperators:
    """One mesh's operators as float32 tensors on the training device (built once per template).

    phi (V, K) eigenbasis; phi_t_mass (K, V) = (mass ⊙ phi)ᵀ, the projection onto the basis (as the
    inference engine precomputes it); evals (K,); grad_x, grad_y (V, V) sparse.
    """

    phi: Tensor
    phi_t_mass: Tensor
    evals: Tensor
    grad_x: _SparseMatrix
    grad_y: _SparseMatrix

    @property
    def n_vertices(self) -> int:
        return int(self.phi.shape[0])

    @classmethod
    def from_numpy(cls, mass: np.ndarray, evals: np.ndarray, evecs: np.ndarray, grad_x: scipy.sparse.spmatrix,
                   grad_y: scipy.sparse.spmatrix, device: torch.device | str = "cpu") -> "TrainOperators":
        """Cast the float64 operators to float32, as the official Dataset does."""
        device = torch.device(device)

        def t(a: np.ndarray) -> Tensor:
            return torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))

        phi, mass32 = t(evecs), t(mass)
        return cls(phi=phi.to(device), phi_t_mass=(phi * mass32[:, None]).t().contiguous().to(device),
                   evals=t(evals).to(device), grad_x=_SparseMatrix(grad_x, device),
                   grad_y=_SparseMatrix(grad_y, device))

    def diffuse(self, x: Tensor, coef: Tensor) -> Tensor:
        """(V, N, C) → (V, N, C): Φ (exp(−λt) ⊙ Φᵀ(mass ⊙ x)), `coef` = exp(−λt) (K, C)."""
        v, n, c = x.shape
        spec = torch.mm(self.phi_t_mass, x.reshape(v, n * c)).view(-1, n, c)
        return torch.mm(self.phi, (spec * coef[:, None, :]).reshape(-1, n * c)).view(v, n, c)

    def gradients(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """(V, N, C) → gradX·x, gradY·x, each (V, N, C)."""
        v, n, c = x.shape
        gx, gy = SparseGrad.apply(x.reshape(v, n * c), self.grad_x, self.grad_y)
        return gx.view(v, n, c), gy.view(v, n, c)


# ---------------------------------------------------------------------------------- DiffusionNet


class _TimeDiffusion(nn.Module):
    def __init__(self, width: int) -> None:
        super().__init__()
        self.diffusion_time = nn.Parameter(torch.zeros(width))  # official init: constant 0


class _GradientFeatures(nn.Module):
    def __init__(self, width: int) -> None:
        super().__init__()
        self.A_re = nn.Linear(width, width, bias=False)
        self.A_im = nn.Linear(width, width, bias=False)


def _mini_mlp(width: int) -> nn.Sequential:
    layers: OrderedDict[str, nn.Module] = OrderedDict()
    sizes = (3 * width, width, width, width)
    for i in range(3):
        layers[f"miniMLP_mlp_layer_{i:03d}"] = nn.Linear(sizes[i], sizes[i + 1])
        if i < 2:
            layers[f"miniMLP_mlp_act_{i:03d}"] = nn.ReLU()
    return nn.Sequential(layers)


class DiffusionBlock(nn.Module):
    """One DiffusionNet block on (V, N, C) activations: N frames share the mesh's operators."""

    def __init__(self, width: int) -> None:
        super().__init__()
        self.diffusion = _TimeDiffusion(width)
        self.gradient_features = _GradientFeatures(width)
        self.mlp = _mini_mlp(width)

    def clamp_time(self) -> None:
        """The official `diffusion_time.data = clamp(diffusion_time, min=1e-8)`, in place, no grad."""
        with torch.no_grad():
            t = self.diffusion.diffusion_time
            if bool((t < MIN_DIFFUSION_TIME).any()):
                t.clamp_(min=MIN_DIFFUSION_TIME)

    def coefficients(self, ops: TrainOperators) -> Tensor:
        """(K, C) exp(−λ t)."""
        return torch.exp(-ops.evals[:, None] * self.diffusion.diffusion_time[None, :])

    def tail(self, x: Tensor, x_diff: Tensor, gx: Tensor, gy: Tensor, first: Tensor | None = None) -> Tensor:
        """x + MLP(cat[x, x_diff, tanh(gX ⊙ b_re + gY ⊙ b_im)]), without materialising the cat:
        [b_re | b_im] = gX·[A_reᵀ | A_imᵀ] + gY·[−A_imᵀ | A_reᵀ] and the first layer as three products
        (`first`: its x-term, when the caller has it cheaper). On (rows, C) views, each product and
        its sum one addmm: fewer passes over memory, forward and backward."""
        shape = x.shape
        c = shape[-1]

        def rows(t: Tensor) -> Tensor:
            return t.reshape(-1, c)

        a_re, a_im = self.gradient_features.A_re.weight.t(), self.gradient_features.A_im.weight.t()
        gx2, gy2 = rows(gx), rows(gy)
        rotated = torch.addmm(torch.mm(gx2, torch.cat([a_re, a_im], 1)), gy2, torch.cat([-a_im, a_re], 1))
        b_re, b_im = rotated.split(c, dim=-1)  # split, not slices: its backward is one cat, no zero-fill
        features = torch.tanh(torch.addcmul(gx2 * b_re, gy2, b_im))
        lin1, lin2, lin3 = (getattr(self.mlp, f"miniMLP_mlp_layer_{i:03d}") for i in range(3))
        w1 = lin1.weight
        x2 = rows(x)
        first = torch.addmm(lin1.bias, x2, w1[:, :c].t()) if first is None else rows(first)
        hidden = torch.addmm(torch.addmm(first, rows(x_diff), w1[:, c:2 * c].t()), features, w1[:, 2 * c:].t())
        hidden = F.relu(torch.addmm(lin2.bias, F.relu(hidden), lin2.weight.t()))
        return (x2 + torch.addmm(lin3.bias, hidden, lin3.weight.t())).view(shape)

    def forward(self, x: Tensor, ops: TrainOperators) -> Tensor:
        x_diff = ops.diffuse(x, self.coefficients(ops))
        gx, gy = ops.gradients(x_diff)
        return self.tail(x, x_diff, gx, gy)


class TrainDiffusionNet(nn.Module):
    """first_lin → blocks → last_lin, outputs at vertices (the official module's names and order)."""

    def __init__(self, c_in: int, c_out: int, width: int, blocks: int) -> None:
        super().__init__()
        self.first_lin = nn.Linear(c_in, width)
        self.last_lin = nn.Linear(width, c_out)
        self.n_blocks = blocks
        for i in range(blocks):
            self.add_module(f"block_{i}", DiffusionBlock(width))

    def blocks(self) -> list[DiffusionBlock]:
        return [getattr(self, f"block_{i}") for i in range(self.n_blocks)]

    def body(self, x: Tensor, ops: TrainOperators) -> Tensor:
        """The blocks and last_lin on first_lin's output (V, N, C) → (V, N, C_out)."""
        for block in self.blocks():
            x = block(x, ops)
        return self.last_lin(x)

    def forward(self, x_in: Tensor, ops: TrainOperators) -> Tensor:
        """(V, C_in) → (V, C_out), or (V, N, C_in) → (V, N, C_out)."""
        squeeze = x_in.dim() == 2
        x = self.first_lin(x_in[:, None, :] if squeeze else x_in)
        out = self.body(x, ops)
        return out[:, 0] if squeeze else out


# ----------------------------------------------------------------------------------------- HuBERT


class _ConvLayer(nn.Module):
    def __init__(self, c_in: int, c_out: int, kernel: int, norm: bool) -> None:
        super().__init__()
        self.conv = nn.Conv1d(c_in, c_out, kernel, bias=False)
        if norm:
            self.layer_norm = nn.GroupNorm(c_out, c_out, affine=True)


class _FeatureExtractor(nn.Module):
    def __init__(self, widths: list[int], kernels: list[int]) -> None:
        super().__init__()
        c_in = 1
        layers = []
        for i, (c, k) in enumerate(zip(widths, kernels)):
            layers.append(_ConvLayer(c_in, c, k, norm=i == 0))
            c_in = c
        self.conv_layers = nn.ModuleList(layers)

    @torch.no_grad()
    def forward(self, wave: Tensor) -> Tensor:
        """(N,) → (T50, C); frozen, so never part of the graph."""
        x = wave[None, None, :]
        for i, (layer, stride) in enumerate(zip(self.conv_layers, _CONV_STRIDES)):
            x = F.conv1d(x, layer.conv.weight, stride=stride)
            if i == 0:
                x = F.group_norm(x, x.shape[1], layer.layer_norm.weight, layer.layer_norm.bias, eps=_LN_EPS)
            x = F.gelu(x)
        return x[0].t()


class _FeatureProjection(nn.Module):
    def __init__(self, c: int, d: int) -> None:
        super().__init__()
        self.layer_norm = nn.LayerNorm(c, eps=_LN_EPS)
        self.projection = nn.Linear(c, d)


class _PosConv(nn.Module):
    """Weight-normalised grouped conv (norm over dims 0, 1 per tap), the release's key names."""

    def __init__(self, d: int, kernel: int, groups: int) -> None:
        super().__init__()
        self.groups = groups
        self.bias = nn.Parameter(torch.zeros(d))
        self.weight_g = nn.Parameter(torch.ones(1, 1, kernel))
        self.weight_v = nn.Parameter(torch.randn(d, d // groups, kernel) * 0.02)

    def forward(self, x: Tensor) -> Tensor:  # (T, D) → (T, D)
        k = self.weight_v.shape[2]
        w = torch._weight_norm(self.weight_v, self.weight_g, 2)
        y = F.conv1d(x.t()[None], w, self.bias, padding=k // 2, groups=self.groups)[0]
        if k % 2 == 0:
            y = y[:, :-1]
        return F.gelu(y).t()


class _PosEmbedding(nn.Module):
    def __init__(self, d: int, kernel: int, groups: int) -> None:
        super().__init__()
        self.conv = _PosConv(d, kernel, groups)


class _Attention(nn.Module):
    def __init__(self, d: int) -> None:
        super().__init__()
        self.k_proj = nn.Linear(d, d)
        self.v_proj = nn.Linear(d, d)
        self.q_proj = nn.Linear(d, d)
        self.out_proj = nn.Linear(d, d)


class _FeedForward(nn.Module):
    def __init__(self, d: int, ffn: int) -> None:
        super().__init__()
        self.intermediate_dense = nn.Linear(d, ffn)
        self.output_dense = nn.Linear(ffn, d)


class _EncoderLayer(nn.Module):
    def __init__(self, d: int, ffn: int) -> None:
        super().__init__()
        self.attention = _Attention(d)
        self.layer_norm = nn.LayerNorm(d, eps=_LN_EPS)
        self.feed_forward = _FeedForward(d, ffn)
        self.final_layer_norm = nn.LayerNorm(d, eps=_LN_EPS)

    def forward(self, x: Tensor, cfg: AudioTraining, training: bool) -> Tensor:
        t, d = x.shape
        h = d // _HEAD_DIM
        a = self.attention
        q = (a.q_proj(x) * _HEAD_DIM ** -0.5).view(t, h, _HEAD_DIM).transpose(0, 1)
        k = a.k_proj(x).view(t, h, _HEAD_DIM).transpose(0, 1)
        v = a.v_proj(x).view(t, h, _HEAD_DIM).transpose(0, 1)
        probs = F.dropout(torch.bmm(q, k.transpose(1, 2)).softmax(-1), cfg.attention_dropout, training)
        att = a.out_proj(torch.bmm(probs, v).transpose(0, 1).reshape(t, d))
        x = self.layer_norm(x + F.dropout(att, cfg.hidden_dropout, training))
        f = self.feed_forward
        ff = F.dropout(F.gelu(f.intermediate_dense(x)), cfg.activation_dropout, training)
        ff = F.dropout(f.output_dense(ff), cfg.hidden_dropout, training)
        return self.final_layer_norm(x + ff)


class _Encoder(nn.Module):
    def __init__(self, d: int, layers: int, ffn: int, pos_kernel: int, pos_groups: int) -> None:
        super().__init__()
        self.pos_conv_embed = _PosEmbedding(d, pos_kernel, pos_groups)
        self.layer_norm = nn.LayerNorm(d, eps=_LN_EPS)
        self.layers = nn.ModuleList([_EncoderLayer(d, ffn) for _ in range(layers)])


def time_mask(n_frames: int, cfg: AudioTraining, rng: np.random.Generator) -> np.ndarray:
    """SpecAugment's time mask (bool (T,)): max(min_masks, int(p·T/L + U(0,1))) spans of L frames,
    at distinct random starts; none where the clip is shorter than one span."""
    span = cfg.mask_time_length
    if cfg.mask_time_prob <= 0 or n_frames < span:
        return np.zeros(n_frames, dtype=bool)
    n_spans = max(cfg.mask_time_min_masks, int(cfg.mask_time_prob * n_frames / span + rng.random()))
    n_spans = min(n_spans, n_frames // span, n_frames - span + 1)
    mask = np.zeros(n_frames, dtype=bool)
    for start in rng.choice(n_frames - span + 1, n_spans, replace=False):
        mask[start:start + span] = True
    return mask


class TrainHubert(nn.Module):
    """HuBERT (post-LN) with transformers' parameter names; `features` → `encode`."""

    def __init__(self, conv_widths: list[int], conv_kernels: list[int], d: int, layers: int, ffn: int,
                 pos_kernel: int, pos_groups: int) -> None:
        super().__init__()
        self.masked_spec_embed = nn.Parameter(torch.rand(d))
        self.feature_extractor = _FeatureExtractor(conv_widths, conv_kernels)
        self.feature_projection = _FeatureProjection(conv_widths[-1], d)
        self.encoder = _Encoder(d, layers, ffn, pos_kernel, pos_groups)
        for p in self.feature_extractor.parameters():  # the official _freeze_parameters()
            p.requires_grad_(False)
        self.config = AudioTraining()

    def encode(self, features: Tensor, rng: np.random.Generator | None = None) -> Tensor:
        """(T, C) features at the animation rate → (T, D); train mode draws from `rng` (LayerDrop, masks)."""
        cfg, training = self.config, self.training
        rng = rng if rng is not None else np.random.default_rng()
        p = self.feature_projection
        x = F.dropout(p.projection(p.layer_norm(features)), cfg.feat_proj_dropout, training)
        if training and cfg.mask_time_prob > 0:
            mask = time_mask(x.shape[0], cfg, rng)
            if mask.any():
                keep = torch.from_numpy(~mask).to(x.device)[:, None]
                x = torch.where(keep, x, self.masked_spec_embed.to(x.dtype)[None, :])
        enc = self.encoder
        x = enc.layer_norm(x + enc.pos_conv_embed.conv(x))
        x = F.dropout(x, cfg.hidden_dropout, training)
        for layer in enc.layers:
            if training and cfg.layerdrop > 0 and rng.random() < cfg.layerdrop:
                continue
            x = layer(x, cfg, training)
        return x


# ------------------------------------------------------------------------------------- ScanTalk


@dataclass(frozen=True)
class Sizes:
    """Every size of the network (the checkpoint stores none: they are read off tensor shapes)."""

    latent: int = 32
    lstm_layers: int = 3
    blocks: int = 4
    hidden: int = 768
    hubert_layers: int = 12
    ffn: int = 3072
    conv_widths: tuple[int, ...] = (512,) * 7
    conv_kernels: tuple[int, ...] = (10, 3, 3, 3, 3, 2, 2)
    pos_kernel: int = 128
    pos_groups: int = 16

    @classmethod
    def of(cls, weights: ScanTalkWeights) -> "Sizes":
        s = weights.state
        n_conv = sum(1 for k in s if k.startswith("audio_encoder.feature_extractor.conv_layers.")
                     and k.endswith(".conv.weight"))
        convs = [s[f"audio_encoder.feature_extractor.conv_layers.{i}.conv.weight"] for i in range(n_conv)]
        v_key = _POS + "weight_v" if _POS + "weight_v" in s else _NEW_POS[1]
        v = s[v_key]
        hidden = int(v.shape[0])
        layers = sum(1 for k in s if k.startswith("audio_encoder.encoder.layers.") and k.endswith("q_proj.weight"))
        return cls(latent=weights.latent, lstm_layers=weights.lstm_layers, blocks=weights.decoder.blocks,
                   hidden=hidden, hubert_layers=layers,
                   ffn=int(s["audio_encoder.encoder.layers.0.feed_forward.intermediate_dense.weight"].shape[0]),
                   conv_widths=tuple(int(w.shape[0]) for w in convs),
                   conv_kernels=tuple(int(w.shape[2]) for w in convs),
                   pos_kernel=int(v.shape[2]), pos_groups=hidden // int(v.shape[1]))


class TrainScanTalk(nn.Module):
    """The official `ScanTalk(3, 3, latent, lstm_layers)` module tree, forward on sparse operators."""

    def __init__(self, sizes: Sizes = Sizes()) -> None:
        super().__init__()
        h = sizes.latent
        self.sizes = sizes
        self.audio_encoder = TrainHubert(list(sizes.conv_widths), list(sizes.conv_kernels), sizes.hidden,
                                         sizes.hubert_layers, sizes.ffn, sizes.pos_kernel, sizes.pos_groups)
        self.encoder = TrainDiffusionNet(3, h, h, sizes.blocks)
        self.decoder = TrainDiffusionNet(2 * h, 3, h, sizes.blocks)
        nn.init.constant_(self.decoder.last_lin.weight, 0)  # as the official constructor
        nn.init.constant_(self.decoder.last_lin.bias, 0)
        self.audio_embedding = nn.Linear(sizes.hidden, h)
        self.lstm = nn.LSTM(input_size=h, hidden_size=h // 2, num_layers=sizes.lstm_layers,
                            batch_first=True, bidirectional=True)

    # -------------------------------------------------------------------------- weights in/out
    @classmethod
    def from_weights(cls, weights: ScanTalkWeights, keep: str = "all") -> "TrainScanTalk":
        """A network holding a checkpoint's weights; keep='audio' keeps only HuBERT's and leaves the
        rest as the official constructor initialises it (a from-scratch run on pretrained HuBERT)."""
        model = cls(Sizes.of(weights))
        state = dict(weights.state)
        if _NEW_POS[1] in state:  # torch.nn.utils.parametrizations names → the release's
            state[_POS + "weight_g"] = state.pop(_NEW_POS[0])
            state[_POS + "weight_v"] = state.pop(_NEW_POS[1])
        if keep == "audio":
            own = model.state_dict()
            state = {k: (v if k.startswith("audio_encoder.") else own[k]) for k, v in state.items()}
        model.load_state_dict(state, strict=True)
        return model

    def official_state_dict(self) -> dict[str, Tensor]:
        """state_dict() as plain contiguous CPU tensors (what the official checkpoint holds)."""
        return OrderedDict((k, v.detach().cpu().contiguous().clone()) for k, v in self.state_dict().items())

    def set_trainable(self, what: str) -> None:
        """'all': the official split (HuBERT fine-tuned, its CNN frozen); 'decoder': HuBERT frozen
        entirely, everything after it (embedding, BiLSTM, both DiffusionNets) trained."""
        for name, p in self.named_parameters():
            frozen = name.startswith("audio_encoder.feature_extractor.") or (
                what == "decoder" and name.startswith("audio_encoder."))
            p.requires_grad_(not frozen)

    def set_audio_training(self, cfg: AudioTraining) -> None:
        self.audio_encoder.config = cfg

    # ------------------------------------------------------------------------------- forward
    def clamp_times(self) -> None:
        for net in (self.encoder, self.decoder):
            for block in net.blocks():
                block.clamp_time()

    def audio_latent(self, wave: Tensor, fps_frames: int, rng: np.random.Generator | None = None) -> Tensor:
        """(N,) normalised 16 kHz samples → (T, h) with T = `fps_frames` (the ground truth's length)."""
        feats = self.audio_encoder.feature_extractor(wave)
        feats = F.interpolate(feats.t()[None], size=int(fps_frames), mode="linear", align_corners=True)[0].t()
        hubert_grad = any(p.requires_grad for p in self.audio_encoder.parameters())
        with torch.set_grad_enabled(torch.is_grad_enabled() and hubert_grad):
            hidden = self.audio_encoder.encode(feats.contiguous(), rng)
        latent, _ = self.lstm(self.audio_embedding(hidden)[None])
        return latent[0]

    def vertex_features(self, template: Tensor, ops: TrainOperators) -> Tensor:
        """(V, 3) → (V, h)."""
        return self.encoder(template, ops)

    def decode(self, features: Tensor, latent: Tensor, ops: TrainOperators) -> Tensor:
        """(V, h) mesh features, (N, h) frame latents → (N, V, 3) displacements.

        As the inference engine's FrameDecoder: the decoder's input layer is a per-vertex term plus a
        per-frame one, x0 = p_v + q_t (first_lin(cat[f_v, a_t]) = f_v·W_fᵀ + b + a_t·W_aᵀ), and
        diffusion and gradients are linear, so block 0's diffused features are diff(p)_v +
        diff(1)_v ⊙ q_t and its gradients likewise: block 0's spectral and sparse products run once
        per chunk on (V, C) instead of on (V, N, C). The same function, so the same gradients.
        """
        h = features.shape[1]
        lin = self.decoder.first_lin
        p = F.linear(features, lin.weight[:, :h], lin.bias)[:, None, :]  # (V, 1, C)
        q = F.linear(latent, lin.weight[:, h:])[None, :, :]  # (1, N, C)
        block0, *rest = self.decoder.blocks()
        coef = block0.coefficients(ops)
        ones = torch.ones_like(p)
        diff = ops.diffuse(torch.cat([p, ones], 1), coef)  # (V, 2, C): diff(p), diff(1)
        gx, gy = ops.gradients(diff)
        x0 = p + q
        w1 = block0.mlp.miniMLP_mlp_layer_000.weight[:, :p.shape[-1]]
        first = F.linear(p, w1, block0.mlp.miniMLP_mlp_layer_000.bias) + F.linear(q, w1)
        x = block0.tail(x0, diff[:, :1] + diff[:, 1:] * q, gx[:, :1] + gx[:, 1:] * q, gy[:, :1] + gy[:, 1:] * q,
                        first=first)
        for block in rest:
            x = block(x, ops)
        return self.decoder.last_lin(x).permute(1, 0, 2)

    def forward(self, wave: Tensor, template: Tensor, ops: TrainOperators, n_frames: int,
                rng: np.random.Generator | None = None) -> Tensor:
        """(T, V, 3) predicted positions in one graph (for evaluation and small clips)."""
        self.clamp_times()
        latent = self.audio_latent(wave, n_frames, rng)
        return self.decode(self.vertex_features(template, ops), latent, ops) + template


def frames_per_chunk(n_vertices: int, width: int, budget: int = 1_000_000) -> int:
    """Decoder frames run at once in a training step: one (V, N, C) activation ≤ `budget` floats
    (4 MB: 6 frames of FLAME at width 32). Backward keeps about ten of them per block, ~70 MB a
    FLAME frame in all, so a FLAME step stays under 1 GiB whatever the clip's length (measured with
    bench_train.py: 6 frames 0.88 GiB, 7 frames 0.93-0.98 GiB, 8 frames 1.07 GiB; fewer frames per
    chunk cost time)."""
    return max(1, budget // max(1, n_vertices * width))


#: criterion(pred (N, V, 3), target (N, V, 3), first) → {component: tensor}: sums already divided by
#: the whole clip's denominators, counting frame i's own terms only for i >= first (frame first-1,
#: when given, is there for the velocity term only). A criterion whose `needs_previous_frame` is
#: False gets no such frame (first = 0): no frame is decoded twice.
ChunkCriterion = Callable[[Tensor, Tensor, int], dict[str, Tensor]]


def step_gradients(model: TrainScanTalk, wave: Tensor, template: Tensor, target: Tensor, ops: TrainOperators,
                   criterion: ChunkCriterion, rng: np.random.Generator | None = None,
                   chunk: int | None = None, scale: float = 1.0) -> dict[str, float]:
    """Forward and backward of one sample, the decoder a chunk of frames at a time.

    Accumulates scale · ∂loss/∂θ into every parameter's `.grad` (as `loss.backward()` would) and
    returns the loss components (floats, unscaled). The mesh features f and frame latents a are
    computed once with their graphs; each decoder chunk is backpropagated at once into f's and
    a's gradients, which finally flow through the encoder and the audio path in one backward.
    """
    model.clamp_times()
    n_frames = int(target.shape[0])
    latent = model.audio_latent(wave, n_frames, rng)
    features = model.vertex_features(template, ops)
    lat = latent.detach().requires_grad_(latent.requires_grad)
    feat = features.detach().requires_grad_(features.requires_grad)
    overlap = int(getattr(criterion, "needs_previous_frame", True))
    step = chunk or max(1, frames_per_chunk(ops.n_vertices, model.sizes.latent) - overlap)
    totals: dict[str, float] = {}
    for start in range(0, n_frames, step):
        lo = max(0, start - overlap)  # a time-velocity term pairs the frame before with `start`
        stop = min(n_frames, start + step)
        pred = model.decode(feat, lat[lo:stop], ops) + template
        terms = criterion(pred, target[lo:stop], start - lo)
        loss = torch.stack(list(terms.values())).sum()
        if loss.requires_grad:
            (loss * scale).backward()
        for name, value in terms.items():
            totals[name] = totals.get(name, 0.0) + float(value.detach())
    roots = [(t, d.grad) for t, d in ((features, feat), (latent, lat)) if t.requires_grad and d.grad is not None]
    if roots:
        torch.autograd.backward([t for t, _ in roots], [g for _, g in roots])
    return totals


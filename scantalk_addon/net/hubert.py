"""HuBERT audio encoder at inference (spec section 3: the post-LayerNorm hubert-base-ls960 variant).

Why our own module instead of `transformers.HubertModel`: transformers would add transformers,
tokenizers, huggingface-hub and safetensors wheels (tens of MB, several platform-specific) to every
Blender install, for about a hundred lines of tensor code. The checkpoint stores HuBERT under
``audio_encoder.*`` with transformers' key names, so this module reads those keys directly.

The file stores no config: every size (conv layers, widths and kernels, hidden size, layer count,
FFN width, positional kernel and groups, heads = hidden / 64) is inferred from tensor shapes, and
any missing, unexpected or misshapen key raises `CheckpointError` naming it.

Order of use (as in the reference, which interpolates *before* the transformer)::

    feats = hubert.extract_features(wave)            # (T50, C) at 50 Hz
    n = frame_count(feats.shape[0], fps)             # output frames
    hidden = hubert.encode(resample_features(feats, n))   # (n, 768)

Everything is float32 and inference only (no dropout, no masking, no autograd).

Why one file of ~600 lines: it is one model with one weights layout (the checkpoint's
``audio_encoder.*`` keys), and its parts — the conv feature extractor run in chunks, the
positional convolution, the windowed attention for long clips and the encoder layers — are read
together against spec section 3; split up, the shapes each part infers from the same state dict
would be spread over several files.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from typing import TypeVar

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..errors import AudioError, CancelledError, CheckpointError
from .threads import ONE_TORCH_THREAD_EACH

__all__ = ["Hubert", "frame_count", "resample_features", "attention", "window_frames", "window_starts",
           "window_weights", "FEATURE_RATE", "EXACT_SECONDS", "OVERLAP_SECONDS"]

#: Frame rate (Hz) of the conv feature extractor's output for 16 kHz input (total stride 320).
FEATURE_RATE: int = 50

#: Clips up to this long (seconds) are encoded with attention over the whole clip, exactly as the
#: reference; longer ones in windows of this length, cross-faded (`Hubert.encode`).
EXACT_SECONDS: float = 64.0
#: Least overlap (seconds) of consecutive windows; the cross-fade ramps run over this length.
OVERLAP_SECONDS: float = 8.0
#: 50 Hz frames the conv feature extractor computes at once (10 s: ~130 MB of layer-0 activations).
FEATURE_CHUNK: int = 500

_R = TypeVar("_R")
_STATS_ROWS = 1 << 16  # layer-0 frames per piece of the GroupNorm statistics (5 MB of float64)
_DENSE_ROWS = 256  # up to this many frames, attention as two dense batched products (H x T x T)
_POS_ROWS = 2048  # frames per block of the positional conv
_FFN_ROWS = 1024  # frames per feed-forward block: (1024, 3072) float32 = 12 MB

# Strides are not visible in the weights; HuBERT's 7-layer extractor always uses these.
_STRIDES_7 = (5, 2, 2, 2, 2, 2, 2)
_HEAD_DIM = 64
_Q_SCALE = _HEAD_DIM**-0.5  # 0.125 exactly
_EPS = 1e-5

_POS = "encoder.pos_conv_embed.conv."
_POS_STYLES = (  # (g key, v key): old torch weight_norm, then torch.nn.utils.parametrizations
    (_POS + "weight_g", _POS + "weight_v"),
    (_POS + "parametrizations.weight.original0", _POS + "parametrizations.weight.original1"),
)
_IGNORED = ("masked_spec_embed",)  # used only for SpecAugment during training


def frame_count(t50: int, fps: int) -> int:
    """Number of output frames for `t50` feature frames at 50 Hz: ``int(t50 / 50 * fps)``.

    Written exactly as the reference computes it (float seconds, then truncation), so frame counts
    agree with the published model's even where rounding would differ.
    """
    seq_len = t50 / float(FEATURE_RATE)
    return int(seq_len * fps)


def resample_features(features: Tensor, n_frames: int) -> Tensor:
    """Linear interpolation along time with ``align_corners=True``: (T50, C) -> (n_frames, C), same dtype.

    First and last frames are kept exactly; this is the reference's step from 50 Hz to the animation
    frame rate, done between the conv extractor and the feature projection. The result may be a
    transposed view; `encode` accepts it as is.
    """
    if features.ndim != 2:
        raise ValueError(f"features must have shape (T, C), got {tuple(features.shape)}")
    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    out = F.interpolate(features.t().unsqueeze(0), size=int(n_frames), mode="linear", align_corners=True)
    return out[0].t()


class _Shapes:
    """Hands out state-dict tensors by key, checking each one's shape; remembers which were used so
    that leftover (unexpected) keys can be reported. Raises `CheckpointError` on the first problem."""

    def __init__(self, sd: Mapping[str, Tensor], prefix: str) -> None:
        self.sd = sd
        self.prefix = prefix
        self.used: set[str] = set()

    def get(self, key: str, shape: tuple[int, ...] | None = None, ndim: int | None = None) -> Tensor:
        full = self.prefix + key
        if key not in self.sd:
            raise CheckpointError(
                f"checkpoint is missing {full}; it is not a complete ScanTalk/HuBERT checkpoint "
                "(re-download it)"
            )
        t = self.sd[key]
        self.used.add(key)
        if not isinstance(t, Tensor) or not t.is_floating_point():
            kind = t.dtype if isinstance(t, Tensor) else type(t).__name__
            raise CheckpointError(f"{full} is {kind}, not a floating-point tensor; the checkpoint is corrupt")
        if ndim is not None and t.ndim != ndim:
            raise CheckpointError(
                f"{full} has shape {tuple(t.shape)} but a {ndim}-D tensor was expected; "
                "the checkpoint is not a HuBERT ScanTalk checkpoint"
            )
        if shape is not None and tuple(t.shape) != tuple(shape):
            raise CheckpointError(
                f"{full} has shape {tuple(t.shape)} but {tuple(shape)} was expected; "
                "the checkpoint is corrupt or from another model"
            )
        return t.detach().to(torch.float32)

    def check_unused(self) -> None:
        extra = sorted(k for k in self.sd if k not in self.used and k not in _IGNORED)
        if extra:
            shown = ", ".join(self.prefix + k for k in extra[:5])
            more = f" (and {len(extra) - 5} more)" if len(extra) > 5 else ""
            raise CheckpointError(
                f"unexpected HuBERT keys in the checkpoint: {shown}{more}; "
                "it is not the HuBERT variant ScanTalk uses"
            )


def _count(sd: Mapping[str, Tensor], pattern: str) -> int:
    """Number of consecutive indices i = 0, 1, ... for which pattern.format(i) is a key."""
    n = 0
    while pattern.format(n) in sd:
        n += 1
    return n


class Hubert(nn.Module):
    """HuBERT (post-LN) with weights taken from a state dict; see the module docstring.

    Build it with `Hubert.from_state_dict`. Parameters do not require grad; all methods run
    under `torch.no_grad()` and are safe inside `torch.inference_mode()`.
    """

    def __init__(
        self,
        conv_weights: Sequence[Tensor],
        conv_strides: Sequence[int],
        conv0_norm: tuple[Tensor, Tensor],
        proj_norm: tuple[Tensor, Tensor],
        proj: tuple[Tensor, Tensor],
        pos_weight: Tensor,
        pos_bias: Tensor,
        pos_groups: int,
        enc_norm: tuple[Tensor, Tensor],
        layers: Sequence[dict[str, Tensor]],
        num_heads: int,
    ) -> None:
        super().__init__()

        def param(t: Tensor) -> nn.Parameter:
            return nn.Parameter(t.contiguous(), requires_grad=False)

        self.conv_strides = tuple(int(s) for s in conv_strides)
        self.conv_kernels = tuple(int(w.shape[2]) for w in conv_weights)
        # Conv kernels stored as the matrices `extract_features` multiplies by (same values):
        # layer 0 (C_in = 1) as one (C, k) matrix; a later layer as one (k*C_in, C_out) matrix when
        # kernel == stride (windows tile the input), else one (C_in, C_out) matrix per kernel tap.
        self.conv_mats = nn.ModuleList()
        for i, (w, st) in enumerate(zip(conv_weights, self.conv_strides)):
            c_out, c_in, k = w.shape
            if i == 0:
                mats = [w[:, 0, :]]
            elif k == st:
                mats = [w.permute(2, 1, 0).reshape(k * c_in, c_out)]
            else:
                mats = [w[:, :, j].t() for j in range(k)]
            self.conv_mats.append(nn.ParameterList([param(m) for m in mats]))
        self.conv0_norm_weight, self.conv0_norm_bias = param(conv0_norm[0]), param(conv0_norm[1])
        self.proj_norm_weight, self.proj_norm_bias = param(proj_norm[0]), param(proj_norm[1])
        self.proj_weight, self.proj_bias = param(proj[0]), param(proj[1])
        self.pos_weight, self.pos_bias = param(pos_weight), param(pos_bias)
        self.pos_groups = int(pos_groups)
        self.enc_norm_weight, self.enc_norm_bias = param(enc_norm[0]), param(enc_norm[1])
        self.layers = nn.ModuleList()
        for lw in layers:
            m = nn.Module()
            for name, t in lw.items():
                setattr(m, name, param(t))
            self.layers.append(m)
        self.num_heads = int(num_heads)
        self.hidden_size = int(proj[0].shape[0])
        self.conv_dim = int(conv_weights[-1].shape[0])
        self.receptive_field = self._receptive_field()

    # ----------------------------------------------------------------------------------- loading
    @classmethod
    def from_state_dict(
        cls,
        sd: Mapping[str, Tensor],
        prefix: str = "audio_encoder.",
        conv_strides: Sequence[int] | None = None,
    ) -> Hubert:
        """Build from the ``{prefix}*`` keys of a ScanTalk (or HubertModel) state dict.

        All sizes come from tensor shapes. `conv_strides` is only needed for a conv stack that is
        not HuBERT's usual 7 layers (strides cannot be read from weights). The weight-normalised
        positional kernel is computed once here. Raises `CheckpointError` on a missing, unexpected
        or misshapen key.
        """
        sub = {k[len(prefix):]: v for k, v in sd.items() if k.startswith(prefix)}
        if not sub:
            raise CheckpointError(
                f"the checkpoint has no '{prefix}*' keys (no HuBERT audio encoder); "
                "use an official ScanTalk checkpoint"
            )
        s = _Shapes(sub, prefix)

        # Conv feature extractor.
        n_conv = _count(sub, "feature_extractor.conv_layers.{}.conv.weight")
        if n_conv == 0:
            s.get("feature_extractor.conv_layers.0.conv.weight")  # raises "missing"
        if conv_strides is None:
            if n_conv != len(_STRIDES_7):
                raise CheckpointError(
                    f"the HuBERT conv feature extractor has {n_conv} layers but 7 were expected; "
                    "this is not the HuBERT variant ScanTalk uses"
                )
            conv_strides = _STRIDES_7
        elif len(conv_strides) != n_conv:
            raise ValueError(f"conv_strides has {len(conv_strides)} entries for {n_conv} conv layers")
        conv_ws = []
        c_in = 1
        for i in range(n_conv):
            key = f"feature_extractor.conv_layers.{i}.conv.weight"
            w = s.get(key, ndim=3)
            w = s.get(key, shape=(w.shape[0], c_in, w.shape[2]))
            conv_ws.append(w)
            c_in = w.shape[0]
        c0 = conv_ws[0].shape[0]
        conv0_norm = (
            s.get("feature_extractor.conv_layers.0.layer_norm.weight", shape=(c0,)),
            s.get("feature_extractor.conv_layers.0.layer_norm.bias", shape=(c0,)),
        )
        c = c_in

        # Feature projection.
        proj_norm = (
            s.get("feature_projection.layer_norm.weight", shape=(c,)),
            s.get("feature_projection.layer_norm.bias", shape=(c,)),
        )
        pw = s.get("feature_projection.projection.weight", ndim=2)
        d = pw.shape[0]
        proj = (
            s.get("feature_projection.projection.weight", shape=(d, c)),
            s.get("feature_projection.projection.bias", shape=(d,)),
        )
        if d % _HEAD_DIM != 0:
            raise CheckpointError(
                f"{prefix}feature_projection.projection.weight gives hidden size {d}, "
                f"not a multiple of the head size {_HEAD_DIM}; not a HuBERT checkpoint"
            )
        heads = d // _HEAD_DIM

        # Positional convolution (weight norm over dim 2, either key style).
        style = next((st for st in _POS_STYLES if st[1] in sub), _POS_STYLES[0])
        g_key, v_key = style
        v = s.get(v_key, ndim=3)
        k_pos = v.shape[2]
        if v.shape[1] == 0 or d % v.shape[1] != 0:
            raise CheckpointError(
                f"{prefix}{v_key} has shape {tuple(v.shape)}: its second size must divide {d}; "
                "the checkpoint is corrupt"
            )
        groups = d // v.shape[1]
        v = s.get(v_key, shape=(d, d // groups, k_pos))
        g = s.get(g_key, shape=(1, 1, k_pos))
        pos_bias = s.get(_POS + "bias", shape=(d,))
        # In float64: a float32 norm over 36k strided elements is off by ~6e-6 relative.
        v64 = v.double()
        pos_weight = (v64 * (g.double() / v64.norm(dim=(0, 1), keepdim=True))).float()

        enc_norm = (s.get("encoder.layer_norm.weight", shape=(d,)), s.get("encoder.layer_norm.bias", shape=(d,)))

        # Transformer layers.
        n_layers = _count(sub, "encoder.layers.{}.attention.q_proj.weight")
        if n_layers == 0:
            s.get("encoder.layers.0.attention.q_proj.weight")  # raises "missing"
        ffn = s.get("encoder.layers.0.feed_forward.intermediate_dense.weight", ndim=2).shape[0]
        layers = []
        for i in range(n_layers):
            p = f"encoder.layers.{i}."
            q_w = s.get(p + "attention.q_proj.weight", shape=(d, d))
            k_w = s.get(p + "attention.k_proj.weight", shape=(d, d))
            v_w = s.get(p + "attention.v_proj.weight", shape=(d, d))
            q_b = s.get(p + "attention.q_proj.bias", shape=(d,))
            k_b = s.get(p + "attention.k_proj.bias", shape=(d,))
            v_b = s.get(p + "attention.v_proj.bias", shape=(d,))
            layers.append(
                {
                    # q, k, v fused into one matmul, with q's head_dim**-0.5 folded in: for
                    # head_dim 64 that is 1/8, a power of two, so the folding is exact.
                    "qkv_weight": torch.cat([q_w * _Q_SCALE, k_w, v_w], 0),
                    "qkv_bias": torch.cat([q_b * _Q_SCALE, k_b, v_b], 0),
                    "out_weight": s.get(p + "attention.out_proj.weight", shape=(d, d)),
                    "out_bias": s.get(p + "attention.out_proj.bias", shape=(d,)),
                    "ln1_weight": s.get(p + "layer_norm.weight", shape=(d,)),
                    "ln1_bias": s.get(p + "layer_norm.bias", shape=(d,)),
                    "ff1_weight": s.get(p + "feed_forward.intermediate_dense.weight", shape=(ffn, d)),
                    "ff1_bias": s.get(p + "feed_forward.intermediate_dense.bias", shape=(ffn,)),
                    "ff2_weight": s.get(p + "feed_forward.output_dense.weight", shape=(d, ffn)),
                    "ff2_bias": s.get(p + "feed_forward.output_dense.bias", shape=(d,)),
                    "ln2_weight": s.get(p + "final_layer_norm.weight", shape=(d,)),
                    "ln2_bias": s.get(p + "final_layer_norm.bias", shape=(d,)),
                }
            )
        s.check_unused()
        return cls(
            conv_ws, conv_strides, conv0_norm, proj_norm, proj, pos_weight, pos_bias, groups,
            enc_norm, layers, heads,
        )

    # ----------------------------------------------------------------------------- properties
    @property
    def num_layers(self) -> int:
        return len(self.layers)

    @property
    def pos_kernel(self) -> int:
        return int(self.pos_weight.shape[2])

    @property
    def ffn_size(self) -> int:
        return int(self.layers[0].ff1_weight.shape[0]) if len(self.layers) else 0

    def _receptive_field(self) -> int:
        """Fewest input samples that give one feature frame (400 for HuBERT: 25 ms at 16 kHz)."""
        n = 1
        for k, st in zip(reversed(self.conv_kernels), reversed(self.conv_strides)):
            n = (n - 1) * st + k
        return n

    # ------------------------------------------------------------------------------- forward
    @torch.no_grad()
    def extract_features(self, wave: Tensor, chunk: int = FEATURE_CHUNK, workers: int = 1,
                         stop: threading.Event | None = None) -> Tensor:
        """Conv feature extractor: float32 waveform (N,) at 16 kHz -> features (T50, C) float32.

        T50 = number of 50 Hz frames (for 7 layers: floor((N - 400) / 320) + 1); the result is
        contiguous in (T50, C) layout, the layout `encode` works in. A NumPy array is accepted too.

        Memory is bounded by `chunk` (output frames computed at once, default 10 s) whatever N is,
        and the result is the same as in one piece: chunk i reads the samples its frames see (its
        frames times the total stride plus the receptive field), every start is a multiple of the
        total stride so every layer's frames line up with the whole clip's, and layer 0's
        GroupNorm statistics (over the whole clip) are accumulated first, chunk by chunk.
        `workers` > 1 computes that many chunks at once on threads. `stop` set ends it at the next
        chunk (CancelledError): the caller failed and waits for this thread to end.
        """
        x = torch.as_tensor(wave, dtype=torch.float32).contiguous()
        if x.ndim != 1:
            raise ValueError(f"wave must have shape (N,), got {tuple(x.shape)}")
        if x.shape[0] < self.receptive_field:
            raise AudioError(
                f"the audio is too short for HuBERT: {x.shape[0]} samples at 16 kHz, at least "
                f"{self.receptive_field} needed; use a longer clip"
            )
        if chunk < 1:
            raise ValueError(f"chunk must be >= 1 frame, got {chunk}")
        w_fold, b_fold = self._conv0_folded(x)
        stride = math.prod(self.conv_strides)
        t50 = (x.shape[0] - self.receptive_field) // stride + 1
        out = torch.empty((t50, self.conv_dim))

        def run(a: int) -> None:
            b = min(t50, a + chunk)
            out[a:b] = self._conv_stack(x[a * stride:(b - 1) * stride + self.receptive_field], w_fold, b_fold)

        _run_all(_unless(stop, run), range(0, t50, chunk), workers)
        return out

    def _conv0_frames(self, x: Tensor) -> Tensor:
        """Layer 0's input windows as a (T0, k) view of the waveform: frames[t, j] = x[t * s + j]."""
        k0, s0 = self.conv_kernels[0], self.conv_strides[0]
        return x.as_strided(((x.shape[0] - k0) // s0 + 1, k0), (s0, 1))

    def _conv0_folded(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Layer 0's kernel (k, C) and bias (C,) with its GroupNorm over the whole clip folded in.

        GroupNorm normalises each output channel over time; the output is linear in the frames, so
        its per-channel mean and variance follow exactly from the frames' mean and k x k covariance
        (float64, tiny; two passes in pieces of _STATS_ROWS frames, so no (T0, k) float64 copy).
        Folding the normalisation into the weights gives one product straight into (T, C) layout:
        no separate norm pass over the (C, T) activations and no transpose copy afterwards.
        """
        frames = self._conv0_frames(x)
        t, k0 = frames.shape
        total = torch.zeros(k0, dtype=torch.float64)
        for a in range(0, t, _STATS_ROWS):
            total += frames[a:a + _STATS_ROWS].double().sum(0)
        mu = total / t
        cov = torch.zeros((k0, k0), dtype=torch.float64)
        for a in range(0, t, _STATS_ROWS):
            centred = frames[a:a + _STATS_ROWS].double() - mu
            cov.addmm_(centred.t(), centred)
        cov /= t  # (k, k)
        w64 = self.conv_mats[0][0].double()  # (C, k)
        mean = w64 @ mu  # (C,)
        var = ((w64 @ cov) * w64).sum(1)  # (C,) population variance, as GroupNorm
        scale = self.conv0_norm_weight.double() / torch.sqrt(var + _EPS)
        w_fold = (w64 * scale[:, None]).t().float()  # (k, C)
        b_fold = (self.conv0_norm_bias.double() - mean * scale).float()
        return w_fold, b_fold

    def _conv_stack(self, x: Tensor, w_fold: Tensor, b_fold: Tensor) -> Tensor:
        """The conv layers on one stretch of waveform (N',) -> (T', C), layer 0's norm given folded."""
        # Convolutions as matrix products in (T, C) layout: on 2 cores, as fast as F.conv1d for the
        # two long early layers and 1.5-4x faster for the short late ones (no per-call reorder).
        y = F.gelu(torch.addmm(b_fold, self._conv0_frames(x), w_fold))  # (T, C) from here on
        for mats, k, st in zip(self.conv_mats[1:], self.conv_kernels[1:], self.conv_strides[1:]):
            t_in, c_in = y.shape
            t = (t_in - k) // st + 1
            if k == st:  # one product over a free reshape of the input
                y = torch.mm(y[: t * k].reshape(t, k * c_in), mats[0])
            else:  # sum over kernel taps; y[j::st] is a strided view BLAS reads without a copy
                out = torch.mm(y[0 : (t - 1) * st + 1 : st], mats[0])
                for j in range(1, k):
                    out.addmm_(y[j : j + (t - 1) * st + 1 : st], mats[j])
                y = out
            y = F.gelu(y)
        return y

    @torch.no_grad()
    def encode(self, features: Tensor, window: int | None = None, overlap: int = 0, workers: int = 1,
               stop: threading.Event | None = None) -> Tensor:
        """Feature projection + transformer: features (T, C) float32 -> hidden states (T, D=768) float32.

        T is whatever frame count the caller chose (the pipeline passes features already
        interpolated to the animation frame rate). With `window` None or T <= `window`, attention is
        over the whole clip, no mask (the reference's global attention, exact). Longer clips are
        encoded in windows of `window` frames spread evenly from start to end, consecutive ones
        overlapping by at least `overlap` frames, and cross-faded (see `window_starts`,
        `window_weights`). Memory is bounded either way: attention is computed block-wise (no
        T x T matrix) and the feed-forward layers in row blocks. `workers` > 1 encodes that many
        windows at once on threads; `stop` set ends it at the next window (CancelledError).
        """
        x = torch.as_tensor(features, dtype=torch.float32)
        if x.ndim != 2 or x.shape[1] != self.conv_dim:
            raise ValueError(f"features must have shape (T, {self.conv_dim}), got {tuple(x.shape)}")
        t = x.shape[0]
        if window is None or t <= window:
            return self._encode_window(x)
        starts = window_starts(t, window, overlap)
        weights = window_weights(len(starts), window, overlap)  # (n, window)
        out = torch.zeros((t, self.hidden_size))
        total = torch.zeros((t, 1))
        # Results are blended on this thread, in order, as they come (at most 2 * workers in flight).
        one = _unless(stop, lambda a: self._encode_window(x[a:a + window]))
        for a, w, hidden in _ordered(one, starts, weights, workers):
            out[a:a + window].addcmul_(hidden, w[:, None])
            total[a:a + window, 0] += w
        return out.div_(total)

    def _encode_window(self, x: Tensor) -> Tensor:
        """Projection, positional conv and transformer over all of x (T, C) -> (T, D), one context."""
        t, d, h = x.shape[0], self.hidden_size, self.num_heads
        x = F.layer_norm(x, (self.conv_dim,), self.proj_norm_weight, self.proj_norm_bias, _EPS)
        x = F.linear(x, self.proj_weight, self.proj_bias)  # (T, D)

        x = F.layer_norm(x + self._positional(x), (d,), self.enc_norm_weight, self.enc_norm_bias, _EPS)

        for lw in self.layers:
            qkv = F.linear(x, lw.qkv_weight, lw.qkv_bias).view(t, 3, h, d // h).permute(1, 2, 0, 3)
            att = attention(qkv[0], qkv[1], qkv[2])  # (H, T, hd), q pre-scaled
            att = F.linear(att.transpose(0, 1).reshape(t, d), lw.out_weight, lw.out_bias)
            x = F.layer_norm(att.add_(x), (d,), lw.ln1_weight, lw.ln1_bias, _EPS)
            for a in range(0, t, _FFN_ROWS):  # (rows, FFN) at a time, not (T, FFN); rows are independent
                xa = x[a:a + _FFN_ROWS]
                ff = F.linear(F.gelu(F.linear(xa, lw.ff1_weight, lw.ff1_bias)), lw.ff2_weight, lw.ff2_bias)
                xa.copy_(F.layer_norm(ff.add_(xa), (d,), lw.ln2_weight, lw.ln2_bias, _EPS))
        return x

    def _positional(self, x: Tensor) -> Tensor:
        """GELU(grouped conv) positional embedding of x (T, D) -> (T, D), "same" length.

        As one conv with k // 2 zeros each side (for an even kernel the last output is dropped),
        but over blocks of _POS_ROWS output frames: output t reads padded frames t .. t + k - 1, so
        block [a, b) is a padding-free conv over padded[a : b + k - 1]; the conv's unfolded input
        stays (D/groups * k) x block instead of x T.
        """
        t, k = x.shape[0], self.pos_kernel
        padded = F.pad(x.t(), (k // 2, k // 2))  # (D, T + 2 * (k // 2))
        out = torch.empty_like(x)
        for a in range(0, t, _POS_ROWS):
            b = min(t, a + _POS_ROWS)
            pos = F.conv1d(padded[None, :, a:b + k - 1], self.pos_weight, self.pos_bias, groups=self.pos_groups)
            out[a:b] = F.gelu(pos[0]).t()
        return out

    def forward(self, wave: Tensor, fps: int | None = None) -> Tensor:
        """Waveform (N,) -> hidden states (T, 768); with `fps`, interpolated to that frame rate and
        encoded in windows of `EXACT_SECONDS` (see `encode`)."""
        feats = self.extract_features(wave)
        if fps is None:
            return self.encode(feats)
        feats = resample_features(feats, frame_count(feats.shape[0], fps))
        return self.encode(feats, *window_frames(fps))


def attention(q: Tensor, k: Tensor, v: Tensor) -> Tensor:
    """softmax(q k^T) v per head, q already scaled: (H, T, hd) x3 -> (H, T, hd) float32.

    Never holds the (H, T, T) scores at once beyond a short clip: up to _DENSE_ROWS frames the plain
    two batched products (fewest ops; each op is a thread barrier on a 2-core machine; short clips
    keep exactly the numbers they had); above, torch's scaled_dot_product_attention, whose CPU
    kernel is the block-wise (flash) algorithm with an online softmax — the same result to float32
    rounding (~1e-7 relative), memory O(T), and 2-3x faster than the dense products at T = 1,000-2,000.
    """
    t = q.shape[1]
    if t <= _DENSE_ROWS:
        return torch.bmm(torch.bmm(q, k.transpose(1, 2)).softmax(-1), v)
    return F.scaled_dot_product_attention(q[None], k[None], v[None], scale=1.0)[0]


def window_frames(fps: int) -> tuple[int, int]:
    """(window, overlap) in frames at `fps`: EXACT_SECONDS and OVERLAP_SECONDS rounded down."""
    return int(EXACT_SECONDS * fps), int(OVERLAP_SECONDS * fps)


def window_starts(t: int, window: int, overlap: int) -> list[int]:
    """First frames of the fewest windows of `window` frames that cover t frames with consecutive
    windows overlapping by >= `overlap`, spread evenly from 0 to t - window (all full length)."""
    if not 0 <= 2 * overlap < window:
        raise ValueError(f"overlap must be in [0, window / 2), got {overlap} for a window of {window}")
    if t <= window:
        return [0]
    n = math.ceil((t - overlap) / (window - overlap))
    return [round(i * (t - window) / (n - 1)) for i in range(n)]


def window_weights(n: int, window: int, overlap: int) -> Tensor:
    """(n, window) cross-fade weights: linear ramps over the first and last `overlap` frames of each
    window, none at the clip's two ends; a frame's result is the weighted mean over its windows."""
    j = torch.arange(window, dtype=torch.float32)
    ramp = torch.clamp(torch.minimum(j + 1, window - j) / (overlap + 1), max=1.0)
    w = ramp.repeat(n, 1)
    w[0, : window // 2] = 1.0
    w[-1, window // 2:] = 1.0
    return w


def _unless(stop: threading.Event | None, fn: Callable[[int], _R]) -> Callable[[int], _R]:
    """fn, which first raises CancelledError once `stop` is set."""
    if stop is None:
        return fn

    def call(item: int) -> _R:
        if stop.is_set():
            raise CancelledError("stopped: another stage of the job failed")
        return fn(item)

    return call


def _in_callers_mode(fn: Callable[[int], _R]) -> Callable[[int], _R]:
    """fn, run on another thread under this thread's inference mode (it is thread-local)."""
    inference = torch.is_inference_mode_enabled()

    def call(item: int) -> _R:
        with torch.inference_mode(inference), torch.no_grad():
            return fn(item)

    return call


def _run_all(fn: Callable[[int], None], items: Sequence[int], workers: int) -> None:
    """fn(item) for every item, on `workers` threads when > 1 (torch releases the GIL)."""
    if workers <= 1 or len(items) <= 1:
        for item in items:
            fn(item)
        return
    fn = _in_callers_mode(fn)
    with ThreadPoolExecutor(max_workers=workers, **ONE_TORCH_THREAD_EACH) as pool:
        for f in [pool.submit(fn, item) for item in items]:
            f.result()


def _ordered(fn: Callable[[int], Tensor], starts: Sequence[int], weights: Tensor,
             workers: int) -> Iterator[tuple[int, Tensor, Tensor]]:
    """(start, weights[i], fn(start)) in order, with at most 2 * workers results computed ahead."""
    if workers <= 1:
        for a, w in zip(starts, weights):
            yield a, w, fn(a)
        return
    fn = _in_callers_mode(fn)
    with ThreadPoolExecutor(max_workers=workers, **ONE_TORCH_THREAD_EACH) as pool:
        pending: deque[Future[Tensor]] = deque()
        for i, a in enumerate(starts):
            pending.append(pool.submit(fn, a))
            if len(pending) >= 2 * workers:
                j = i - len(pending) + 1
                yield starts[j], weights[j], pending.popleft().result()
        j = len(starts) - len(pending)
        while pending:
            yield starts[j], weights[j], pending.popleft().result()
            j += 1

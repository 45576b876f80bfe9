"""Safe loading and validation of official ScanTalk checkpoints.

The published files are `torch.save` dicts (`epoch`, `autoencoder_state_dict`,
`optimizer_state_dict`) of about 380 MB. They are loaded with `weights_only=True` so a file
whose pickle would run code is refused without running it, and every size of the network is
inferred from tensor shapes because the file stores no configuration (spec §1).
"""

from __future__ import annotations

import pickle
import re
from dataclasses import dataclass
from pathlib import Path

import torch

from .errors import CheckpointError

_WEIGHTS_HINT = (
    "download the official ScanTalk weights (linked from the README of "
    "https://github.com/miccunifi/ScanTalk) or pass another --checkpoint"
)
_GROUPS = ("audio_encoder.", "audio_embedding.", "lstm.", "encoder.", "decoder.")


@dataclass(frozen=True)
class DiffusionNetConfig:
    """Sizes of one DiffusionNet, read off its tensors."""

    c_in: int
    c_out: int
    width: int
    blocks: int


@dataclass(frozen=True)
class ScanTalkWeights:
    """A validated ScanTalk state dict with the sizes inferred from it."""

    state: dict[str, torch.Tensor]
    latent: int
    lstm_layers: int
    encoder: DiffusionNetConfig
    decoder: DiffusionNetConfig
    path: str

    def group(self, prefix: str) -> dict[str, torch.Tensor]:
        """The tensors under `prefix`, with the prefix stripped."""
        n = len(prefix)
        return {k[n:]: v for k, v in self.state.items() if k.startswith(prefix)}


def _read(path: Path) -> object:
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        if "weights only" in str(exc).lower() or "unsupported global" in str(exc).lower():
            raise CheckpointError(
                f"refused to load {path}: its pickle would import or run code "
                f"({_first_line(exc)}); ScanTalk only loads plain weight files; {_WEIGHTS_HINT}"
            ) from None
        raise CheckpointError(
            f"{path} is truncated or corrupt ({_first_line(exc)}); download it again"
        ) from None
    except Exception as exc:  # torch raises RuntimeError, EOFError, KeyError, IndexError... for garbage
        raise CheckpointError(
            f"{path} is not a readable PyTorch checkpoint, or it is truncated "
            f"({_first_line(exc)}); download it again"
        ) from None


_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def _first_line(exc: BaseException) -> str:
    text = _ANSI.sub("", str(exc)).strip().splitlines()
    return f"{type(exc).__name__}: {text[0][:200]}" if text else type(exc).__name__


def _state_dict_of(obj: object, path: Path) -> dict[str, torch.Tensor]:
    if isinstance(obj, dict) and "autoencoder_state_dict" in obj:
        obj = obj["autoencoder_state_dict"]
    state = {k: v for k, v in obj.items() if isinstance(v, torch.Tensor)} if isinstance(obj, dict) else {}
    if not state or len(state) != len(obj):
        found = sorted(map(str, obj))[:5] if isinstance(obj, dict) else type(obj).__name__
        raise CheckpointError(
            f"{path} is not a ScanTalk checkpoint: expected a dict with 'autoencoder_state_dict' "
            f"(found {found}); {_WEIGHTS_HINT}"
        )
    if all(k.startswith("module.") for k in state):  # saved from nn.DataParallel
        state = {k[len("module."):]: v for k, v in state.items()}
    missing = [g for g in _GROUPS if not any(k.startswith(g) for k in state)]
    if missing:
        raise CheckpointError(
            f"{path} is not a ScanTalk checkpoint: no weights for {', '.join(g.rstrip('.') for g in missing)}; "
            f"{_WEIGHTS_HINT}"
        )
    unexpected = sorted(k for k in state if not k.startswith(_GROUPS))
    if unexpected:
        raise CheckpointError(
            f"{path} is not a ScanTalk checkpoint: unexpected keys {unexpected[:5]}; {_WEIGHTS_HINT}"
        )
    return {k: v.float() if v.is_floating_point() else v for k, v in state.items()}


def _require(state: dict[str, torch.Tensor], key: str, shape: tuple[int, ...], path: Path) -> None:
    if key not in state:
        raise CheckpointError(f"{path} is not a complete ScanTalk checkpoint: missing {key}")
    if tuple(state[key].shape) != shape:
        raise CheckpointError(
            f"{path}: {key} has shape {tuple(state[key].shape)} but {shape} was expected; "
            "the file does not match the ScanTalk architecture"
        )


def _diffusion_net_config(state: dict[str, torch.Tensor], prefix: str, path: Path) -> DiffusionNetConfig:
    first = state.get(prefix + "first_lin.weight")
    last = state.get(prefix + "last_lin.weight")
    if first is None or last is None or first.dim() != 2 or last.dim() != 2:
        raise CheckpointError(f"{path}: {prefix}first_lin/last_lin weights are missing or malformed")
    width, c_in = first.shape
    c_out = last.shape[0]
    blocks = sorted({int(m.group(1)) for k in state if (m := re.match(re.escape(prefix) + r"block_(\d+)\.", k))})
    if not blocks or blocks != list(range(len(blocks))):
        raise CheckpointError(f"{path}: {prefix.rstrip('.')} has no or non-contiguous DiffusionNet blocks")
    _require(state, prefix + "first_lin.bias", (width,), path)
    _require(state, prefix + "last_lin.weight", (c_out, width), path)
    _require(state, prefix + "last_lin.bias", (c_out,), path)
    for b in blocks:
        p = f"{prefix}block_{b}."
        _require(state, p + "diffusion.diffusion_time", (width,), path)
        _require(state, p + "gradient_features.A_re.weight", (width, width), path)
        _require(state, p + "gradient_features.A_im.weight", (width, width), path)
        _require(state, p + "mlp.miniMLP_mlp_layer_000.weight", (width, 3 * width), path)
        _require(state, p + "mlp.miniMLP_mlp_layer_000.bias", (width,), path)
        for layer in ("001", "002"):
            _require(state, p + f"mlp.miniMLP_mlp_layer_{layer}.weight", (width, width), path)
            _require(state, p + f"mlp.miniMLP_mlp_layer_{layer}.bias", (width,), path)
    known = {prefix + s for s in ("first_lin.weight", "first_lin.bias", "last_lin.weight", "last_lin.bias")}
    for b in blocks:
        p = f"{prefix}block_{b}."
        known |= {p + "diffusion.diffusion_time", p + "gradient_features.A_re.weight",
                  p + "gradient_features.A_im.weight"}
        known |= {p + f"mlp.miniMLP_mlp_layer_{i}.{w}" for i in ("000", "001", "002") for w in ("weight", "bias")}
    extra = sorted(k for k in state if k.startswith(prefix) and k not in known)
    if extra:
        raise CheckpointError(f"{path}: unexpected keys in {prefix.rstrip('.')}: {extra[:5]}")
    return DiffusionNetConfig(c_in=int(c_in), c_out=int(c_out), width=int(width), blocks=len(blocks))


def _lstm_layers(state: dict[str, torch.Tensor], latent: int, path: Path) -> int:
    if latent % 2:
        raise CheckpointError(f"{path}: latent width {latent} is odd; ScanTalk's BiLSTM needs an even width")
    layers = sorted({int(m.group(1)) for k in state if (m := re.match(r"lstm\.weight_ih_l(\d+)$", k))})
    if not layers or layers != list(range(len(layers))):
        raise CheckpointError(f"{path}: the LSTM weights are missing or incomplete")
    hidden = latent // 2
    for i in layers:
        for suffix in ("", "_reverse"):
            _require(state, f"lstm.weight_ih_l{i}{suffix}", (4 * hidden, latent), path)
            _require(state, f"lstm.weight_hh_l{i}{suffix}", (4 * hidden, hidden), path)
            _require(state, f"lstm.bias_ih_l{i}{suffix}", (4 * hidden,), path)
            _require(state, f"lstm.bias_hh_l{i}{suffix}", (4 * hidden,), path)
    return len(layers)


def load_checkpoint(path: str | Path) -> ScanTalkWeights:
    """Load and validate a ScanTalk checkpoint; raise `CheckpointError` naming what is wrong."""
    path = Path(path).expanduser()
    if not path.exists():
        raise CheckpointError(f"checkpoint not found: {path}; {_WEIGHTS_HINT}")
    if not path.is_file():
        raise CheckpointError(f"checkpoint path is not a file: {path}")
    state = _state_dict_of(_read(path), path)
    emb = state.get("audio_embedding.weight")
    if emb is None or emb.dim() != 2:
        raise CheckpointError(f"{path}: audio_embedding.weight is missing or malformed")
    latent, audio_width = (int(s) for s in emb.shape)
    _require(state, "audio_embedding.bias", (latent,), path)
    lstm_layers = _lstm_layers(state, latent, path)
    encoder = _diffusion_net_config(state, "encoder.", path)
    decoder = _diffusion_net_config(state, "decoder.", path)
    if encoder.c_in != 3 or encoder.c_out != latent:
        raise CheckpointError(f"{path}: the encoder maps {encoder.c_in}→{encoder.c_out}, expected 3→{latent}")
    if decoder.c_in != 2 * latent or decoder.c_out != 3:
        raise CheckpointError(f"{path}: the decoder maps {decoder.c_in}→{decoder.c_out}, expected {2 * latent}→3")
    hidden = state.get("audio_encoder.feature_projection.projection.weight")
    if hidden is None or int(hidden.shape[0]) != audio_width:
        raise CheckpointError(
            f"{path}: HuBERT's hidden width does not match audio_embedding ({audio_width}); "
            "the file does not match the ScanTalk architecture"
        )
    return ScanTalkWeights(state=state, latent=latent, lstm_layers=lstm_layers, encoder=encoder,
                           decoder=decoder, path=str(path))

"""Safe loading and validation of ScanTalk checkpoints, and a report of what a file holds.

The released training script saves `{'epoch', 'autoencoder_state_dict', 'optimizer_state_dict'}`
with `torch.save`; the published `scantalk_mse*.pth.tar` files may come from another script, and
research checkpoints often carry more: an `argparse.Namespace` of options, numpy losses, a state
dict under another key, DataParallel `module.` keys, half-precision weights. All of those load.

Nothing in the file can run code: it is read with `torch.load(weights_only=True)` plus a small
allowlist of benign globals (`_benign_globals`), active only for the duration of the load
(`torch.serialization.safe_globals`, never the process-wide `add_safe_globals`). A file whose
pickle names any other global, or builds a numpy array of Python objects, is refused without
running anything, and the message names the global. Every size of the network is inferred from
tensor shapes, because the file stores no configuration (spec §1).
"""

from __future__ import annotations

import argparse
import functools
import pathlib
import pickle
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..errors import CheckpointError

_WEIGHTS_HINT = (
    "download the official ScanTalk weights (linked from the README of "
    "https://github.com/miccunifi/ScanTalk) or pass another --checkpoint"
)
_ALLOWED = "ScanTalk only loads tensors, numbers, strings, argparse options and plain numpy arrays"
_GROUPS = ("audio_encoder.", "audio_embedding.", "lstm.", "encoder.", "decoder.")
#: Where common training scripts put the weights, most specific first (the release uses the first).
WEIGHT_KEYS = ("autoencoder_state_dict", "state_dict", "model_state_dict", "model")
_LOW_PRECISION = (torch.float16, torch.bfloat16)


@dataclass(frozen=True)
class DiffusionNetConfig:
    """Sizes of one DiffusionNet, read off its tensors."""

    c_in: int
    c_out: int
    width: int
    blocks: int


@dataclass(frozen=True)
class ScanTalkWeights:
    """A validated ScanTalk state dict (float32) with the sizes inferred from it.

    `source` is the top-level key the weights were found under ('' for a bare state dict);
    `warnings` are for the user (e.g. half-precision weights were cast to float32).
    """

    state: dict[str, torch.Tensor]
    latent: int
    lstm_layers: int
    encoder: DiffusionNetConfig
    decoder: DiffusionNetConfig
    path: str
    source: str = ""
    module_prefix: bool = False
    warnings: tuple[str, ...] = ()

    def group(self, prefix: str) -> dict[str, torch.Tensor]:
        """The tensors under `prefix`, with the prefix stripped."""
        n = len(prefix)
        return {k[n:]: v for k, v in self.state.items() if k.startswith(prefix)}


# ------------------------------------------------------------------ what the unpickler may build


class _Refused(Exception):
    """Raised from inside the unpickler by a stand-in below when its arguments are not benign."""


# bool, signed/unsigned int, float, complex, fixed-width bytes/unicode: each element is a fixed
# number of raw bytes. Object ('O') arrays are refused because pickle rebuilds each element as an
# arbitrary Python object; structured/void ('V') ones because their fields can hold objects.
_PLAIN_KINDS = "biufcSU"


def _plain(dt: np.dtype) -> bool:
    return dt.kind in _PLAIN_KINDS and dt.fields is None and dt.subdtype is None and not dt.hasobject


def _named_dtype(spec: object) -> np.dtype | None:
    """The dtype a string/bytes code names ('f8', b'b', '<U2'); None for anything else."""
    if not isinstance(spec, (str, bytes)):
        return None
    try:
        return np.dtype(spec)
    except (TypeError, ValueError):
        return None


def _plain_dtype(spec: object, align: object = False, copy: object = False) -> np.dtype:
    """Stand-in for `numpy.dtype` in a pickle (it pickles as ``numpy.dtype('f8', False, True)``):
    only a plain dtype (numbers, fixed-width strings) named by a string."""
    dt = _named_dtype(spec) if isinstance(spec, str) else None
    if dt is None or not _plain(dt):
        what = "an array of Python objects, whose elements pickle would rebuild" if dt is not None and dt.hasobject \
            else "not a plain number or string dtype"
        raise _Refused(f"numpy.dtype({spec!r}) ({what})")
    return np.dtype(spec, bool(align), bool(copy))


_NP_RECONSTRUCT = np.array(0).__reduce__()[0]  # numpy's own, under whichever module name this numpy uses
_NP_SCALAR = np.float64(0).__reduce__()[0]


def _ndarray_reconstruct(cls: object, shape: object, typecode: object) -> np.ndarray:
    """Stand-in for `numpy.core.multiarray._reconstruct`: an empty plain `numpy.ndarray`, whose
    contents the pickle then sets from bytes (its dtype comes through `_plain_dtype`)."""
    dt = _named_dtype(typecode)
    if cls is not np.ndarray or dt is None or not _plain(dt):
        raise _Refused(f"numpy.core.multiarray._reconstruct({cls!r}, {typecode!r}) (only a plain "
                       "numpy.ndarray of numbers or strings is allowed)")
    return _NP_RECONSTRUCT(np.ndarray, shape, typecode)


def _plain_scalar(dtype: object, data: object = None) -> np.generic:
    """Stand-in for `numpy.core.multiarray.scalar`: a numpy number (``np.float64(0.5)``, an
    ``np.int64`` epoch) from its dtype and raw bytes."""
    if not isinstance(dtype, np.dtype) or not _plain(dtype) or not isinstance(data, bytes):
        raise _Refused(f"numpy.core.multiarray.scalar({dtype!r}, {type(data).__name__}) (only plain numpy "
                       "numbers are allowed)")
    return _NP_SCALAR(dtype, data)


@functools.lru_cache(maxsize=1)
def _benign_globals() -> tuple[tuple[Any, str], ...]:
    """(object, pickled name) pairs the unpickler may use besides torch's own tensors, storages,
    dtypes, `collections.OrderedDict`, `torch.Size` and `torch.device` (its default allowlist).

    Each one only builds data, never calls anything given by the file:
    * `argparse.Namespace`: the training options many scripts save as ``args``; a plain
      attribute bag, rebuilt by setting its `__dict__` (torch's BUILD).
    * numpy scalars, dtypes and arrays (losses, ``epoch = np.int64(199)``, a loss history),
      through the stand-ins above that accept plain dtypes only (numbers, fixed-width strings), under numpy 1.x
      (`numpy.core`) and 2.x (`numpy._core`) names alike. `numpy.ndarray` itself and the dtype
      classes (`numpy.dtypes.Float64DType`, ...) must be listed so that the pickle's BUILD step
      may set their state; `_refuse_non_plain` checks every array again after the load.
    * `pathlib` paths (``argparse`` options declared ``type=Path``), rebuilt as *pure* paths,
      which are strings with structure and never touch the file system (and load on any OS).
    Deliberately absent: `collections.defaultdict` (its factory is a callable from the file),
    `builtins.getattr`/`eval`/..., anything from `os`/`posix`/`subprocess`, `torch.nn.Module`
    subclasses (a pickled model object, not weights), numpy object or structured arrays.
    """
    pairs: list[tuple[Any, str]] = [
        (argparse.Namespace, "argparse.Namespace"),
        (_plain_dtype, "numpy.dtype"),
        (np.ndarray, "numpy.ndarray"),
    ]
    for module in ("numpy.core.multiarray", "numpy._core.multiarray"):
        pairs += [(_ndarray_reconstruct, f"{module}._reconstruct"), (_plain_scalar, f"{module}.scalar")]
    for code in ("?", *"bBhHiIlLqQ", *"efdgFDG", "S1", "U1"):
        cls = type(np.dtype(code))  # numpy.dtypes.Float64DType (numpy >= 1.25), numpy.dtype[float64] before
        pairs.append((cls, f"{cls.__module__}.{cls.__qualname__}"))
    for module in ("pathlib", "pathlib._local"):  # 3.13 moved the classes to pathlib._local
        pairs += [(pathlib.PurePosixPath, f"{module}.PosixPath"), (pathlib.PurePosixPath, f"{module}.PurePosixPath"),
                  (pathlib.PureWindowsPath, f"{module}.WindowsPath"),
                  (pathlib.PureWindowsPath, f"{module}.PureWindowsPath")]
    return tuple(dict.fromkeys(pairs))


def _refuse_non_plain(obj: object) -> None:
    """Walk the loaded object; raise `_Refused` for any numpy value that is not plain
    (an `np.ndarray(shape, 'O')` call in the pickle would build one without `numpy.dtype`)."""
    stack, seen = [obj], set()
    while stack:
        x = stack.pop()
        if isinstance(x, (np.ndarray, np.generic)):
            if not _plain(x.dtype):
                raise _Refused(f"a numpy value of dtype {x.dtype.str!r} (only numpy numbers and strings are allowed)")
            continue
        if id(x) in seen or isinstance(x, (torch.Tensor, str, bytes, int, float, complex, type(None))):
            continue
        seen.add(id(x))
        if isinstance(x, dict):
            stack += list(x.keys()) + list(x.values())
        elif isinstance(x, (list, tuple, set, frozenset)):
            stack += list(x)
        attrs = getattr(x, "__dict__", None)  # Namespace options, an OrderedDict's _metadata
        if isinstance(attrs, dict):
            stack += list(attrs.values())


_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_GLOBAL_IN_MESSAGE = re.compile(r"GLOBAL (\S+)")
_BOILERPLATE = ("Weights only load failed", "Check the documentation", "Please file an issue")
# What torch's restricted unpickler says when the file asks for something not allowed (as opposed
# to a damaged pickle: "Unsupported operand", EOF, ...).
_REFUSALS = ("GLOBAL", "unrecognized function", "Can only build", "Can only create", "blocked")


def _first_line(exc: BaseException) -> str:
    text = _ANSI.sub("", str(exc)).strip().splitlines()
    return f"{type(exc).__name__}: {text[0][:200]}" if text else type(exc).__name__


def _unpickler_detail(exc: BaseException) -> str:
    """The line of torch's weights-only error that says what went wrong (the rest is advice)."""
    text = _ANSI.sub("", str(exc)).replace("WeightsUnpickler error:", "\n")
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    refusal = [ln for ln in lines if any(word in ln for word in _REFUSALS)]
    other = [ln for ln in lines if not ln.startswith(_BOILERPLATE) and not ln.startswith("(")]
    return (refusal or other or [_first_line(exc)])[0]


def _offending_globals(path: Path) -> list[str]:
    """Every global the file's pickle names that may not be loaded (read without running it)."""
    try:
        return list(torch.serialization.get_unsafe_globals_in_checkpoint(path))
    except Exception:  # e.g. a legacy (pre-zip) file: the caller falls back to what torch said
        return []


def read_checkpoint(path: Path) -> object:
    """`torch.load` the file safely (see the module docstring); raise `CheckpointError` if it is
    refused, truncated or not a PyTorch file."""
    with torch.serialization.safe_globals(list(_benign_globals())):
        try:
            obj = torch.load(path, map_location="cpu", weights_only=True)
            _refuse_non_plain(obj)
            return obj
        except _Refused as exc:
            also = ", ".join(_offending_globals(path))
            also = f"; it also names {also}" if also else ""
            raise CheckpointError(
                f"refused to load {path}: its pickle builds {exc}{also}; nothing was run. {_ALLOWED}; {_WEIGHTS_HINT}"
            ) from None
        except pickle.UnpicklingError as exc:
            detail = _unpickler_detail(exc)
            if any(word in detail for word in _REFUSALS):
                names = ", ".join(_offending_globals(path) or _GLOBAL_IN_MESSAGE.findall(detail) or [detail[:200]])
                raise CheckpointError(
                    f"refused to load {path}: its pickle would import or run code ({names}); nothing was run. "
                    f"{_ALLOWED}; {_WEIGHTS_HINT}"
                ) from None
            raise CheckpointError(
                f"the checkpoint {path} is truncated or corrupt ({detail[:200]}); download it again"
            ) from None
        except Exception as exc:  # torch raises RuntimeError, EOFError, KeyError, IndexError... for garbage
            raise CheckpointError(
                f"{path} is not a readable PyTorch checkpoint, or it is truncated "
                f"({_first_line(exc)}); download it again"
            ) from None


# ------------------------------------------------------------------------- finding the weights


def is_state_dict(obj: object) -> bool:
    """A non-empty dict of name → tensor."""
    return (isinstance(obj, dict) and bool(obj)
            and all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in obj.items()))


def describe_keys(obj: dict, limit: int = 12) -> str:
    """'epoch' (int), 'net' (dict, 3 entries), ... for messages."""
    parts = [f"{k!r} ({_kind(v)})" for k, v in list(obj.items())[:limit]]
    if len(obj) > limit:
        parts.append(f"and {len(obj) - limit} more")
    return ", ".join(parts) if parts else "none"


def _kind(v: object) -> str:
    if is_state_dict(v):
        return f"state dict, {len(v)} tensors"
    if isinstance(v, (dict, list, tuple)):
        return f"{type(v).__name__}, {len(v)} entries"
    return type(v).__name__


def locate_weights(obj: object, path: Path) -> tuple[str, dict[str, torch.Tensor]]:
    """(top-level key or '' for a bare state dict, the state dict); `CheckpointError` otherwise."""
    if is_state_dict(obj):
        return "", obj  # type: ignore[return-value]
    if isinstance(obj, dict):
        for key in WEIGHT_KEYS:
            if is_state_dict(obj.get(key)):
                return key, obj[key]
        found = describe_keys(obj)
    else:
        found = f"a {type(obj).__name__}, not a dict"
    raise CheckpointError(
        f"{path} is not a ScanTalk checkpoint: no weights found, neither a state dict (name -> tensor) nor "
        f"one under {', '.join(repr(k) for k in WEIGHT_KEYS)}; top-level keys found: {found}; {_WEIGHTS_HINT}"
    )


def _state_dict_of(obj: object, path: Path) -> tuple[str, bool, dict[str, torch.Tensor], list[str]]:
    """(source key, module. prefix stripped, float32 state dict, warnings)."""
    source, state = locate_weights(obj, path)
    prefixed = all(k.startswith("module.") for k in state)  # saved from nn.DataParallel / DDP
    if prefixed:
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
    warnings = []
    low = sorted({str(v.dtype).removeprefix("torch.") for v in state.values() if v.dtype in _LOW_PRECISION})
    if low:
        warnings.append(f"the checkpoint's weights are {' and '.join(low)}; they were cast to float32, so the "
                        "motion can differ slightly from the full-precision original")
    return source, prefixed, {k: v.float() if v.is_floating_point() else v for k, v in state.items()}, warnings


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
    return weights_from(read_checkpoint(path), path)


def weights_from(obj: object, path: Path) -> ScanTalkWeights:
    """Validate what `read_checkpoint` returned; raise `CheckpointError` naming what is wrong."""
    source, prefixed, state, warnings = _state_dict_of(obj, path)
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
                           decoder=decoder, path=str(path), source=source, module_prefix=prefixed,
                           warnings=tuple(warnings))

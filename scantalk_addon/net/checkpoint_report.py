"""What a checkpoint file holds: `python -m scantalk_addon inspect-checkpoint FILE [--json]`.

A user with an odd file can paste this report into an issue: how the file is packaged (format,
top-level entries, where the weights are, what else it carries), the network's sizes, its
sha256, and whether the engine can use it. The file is read by `checkpoint.read_checkpoint`, the
same safe loader `animate` uses, so inspecting a hostile file runs nothing either; a file that
does not load still gets its size, sha256 and format, with the reason.
"""

from __future__ import annotations

import argparse
import hashlib
import zipfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .checkpoint import is_state_dict, locate_weights, read_checkpoint, weights_from
from ..errors import CheckpointError, ScanTalkError
from .model import ScanTalk

#: (hidden size, transformer layers) of the released HuBERT models.
_HUBERT_NAMES = {(768, 12): "HuBERT-base", (1024, 24): "HuBERT-large", (1280, 48): "HuBERT-xlarge"}


@dataclass
class CheckpointReport:
    """Everything `inspect-checkpoint` prints; `to_json()` is its `--json` form."""

    path: str
    size_bytes: int
    sha256: str
    format: str
    usable: bool = False
    problem: str = ""
    contents: dict[str, str] = field(default_factory=dict)  # top-level key → what it holds
    weights_key: str | None = None  # '' for a bare state dict, None when no weights were found
    module_prefix: bool = False
    tensors: int = 0
    parameters: int = 0
    dtypes: dict[str, int] = field(default_factory=dict)
    hubert: dict[str, Any] = field(default_factory=dict)
    network: dict[str, Any] = field(default_factory=dict)
    extras: dict[str, str] = field(default_factory=dict)  # top-level entries besides the weights
    warnings: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        """The fields, plus `lines`: the text report (the add-on shows it without importing torch)."""
        return {**asdict(self), "lines": self.lines()}

    def lines(self) -> list[str]:
        """The human-readable report, one fact per line."""
        out = [f"file        {self.path}",
               f"size        {self.size_bytes / 1e6:.1f} MB ({self.size_bytes} bytes)",
               f"sha256      {self.sha256}",
               f"format      {self.format}"]
        if self.contents:
            out.append(f"contents    {len(self.contents)} top-level entr{'y' if len(self.contents) == 1 else 'ies'}"
                       if self.weights_key != "" else "contents    a bare state dict (name -> tensor)")
        if self.weights_key is not None:
            where = f"under {self.weights_key!r}" if self.weights_key else "the whole file"
            prefix = ", 'module.' prefix removed" if self.module_prefix else ""
            kinds = ", ".join(f"{n} {d}" for d, n in sorted(self.dtypes.items()))
            out.append(f"weights     {where}{prefix}: {self.tensors} tensors, {self.parameters:,} parameters ({kinds})")
        if self.hubert:
            h = self.hubert
            out.append(f"HuBERT      {h['name']}: {h['layers']} layers, hidden {h['hidden']}, {h['heads']} heads, "
                       f"FFN {h['ffn']}, {h['conv_layers']} conv layers of width {h['conv_width']}, "
                       f"positional kernel {h['pos_kernel']}")
        if self.network:
            n = self.network
            out.append(f"network     latent {n['latent']}, BiLSTM {n['lstm_layers']} layers, encoder DiffusionNet "
                       f"{n['encoder']['blocks']} blocks of width {n['encoder']['width']}, decoder "
                       f"{n['decoder']['blocks']} blocks of width {n['decoder']['width']}")
        if self.weights_key is not None or self.extras:
            out.append(f"extras      {len(self.extras) or 'none'}")
            width = max((len(k) for k in self.extras), default=0)
            out += [f"  {k.ljust(width)}  {v}" for k, v in self.extras.items()]
        elif self.contents:
            width = max(len(k) for k in self.contents)
            out += [f"  {k.ljust(width)}  {v}" for k, v in self.contents.items()]
        out += [f"warning     {w}" for w in self.warnings]
        out.append("usable      yes" if self.usable else f"usable      no: {self.problem}")
        return out


def sha256_of(path: Path, chunk: int = 1 << 20) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def _format_of(path: Path) -> str:
    if zipfile.is_zipfile(path):
        return "torch.save zip archive (PyTorch 1.6 or later)"
    with open(path, "rb") as f:
        head = f.read(2)
    if head[:1] == b"\x80":
        return "legacy torch.save pickle (before PyTorch 1.6)"
    return "not a PyTorch file (neither a zip archive nor a pickle)"


def describe(value: object, limit: int = 100) -> str:
    """A short description of one loaded value, e.g. 'int 199' or 'numpy float64 array (200,)'."""
    if isinstance(value, torch.Tensor):
        return f"tensor {str(value.dtype).removeprefix('torch.')} {tuple(value.shape)}"
    if isinstance(value, np.ndarray):
        return f"numpy {value.dtype} array {value.shape}"
    if isinstance(value, np.generic):
        return f"numpy {type(value).__name__} {value.item()!r}"
    if isinstance(value, argparse.Namespace):
        options = ", ".join(f"{k}={v!r}" for k, v in vars(value).items())
        text = f"argparse.Namespace, {len(vars(value))} options: {options}"
    elif is_state_dict(value):
        text = f"state dict, {len(value)} tensors"  # type: ignore[arg-type]
    elif isinstance(value, dict):
        text = f"dict, {len(value)} entries: {', '.join(map(str, value))}"
    elif isinstance(value, (list, tuple, set)):
        text = f"{type(value).__name__} of {len(value)}"
        if value and all(isinstance(v, (int, float, np.number)) for v in value):
            text += " numbers"
    elif isinstance(value, (bool, int, float, complex, str, bytes, type(None))):
        text = f"{type(value).__name__} {value!r}"
    else:
        text = type(value).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _hubert_size(model: ScanTalk) -> dict[str, Any]:
    h = model.hubert
    return {"name": _HUBERT_NAMES.get((h.hidden_size, h.num_layers), "not a released HuBERT size"),
            "layers": h.num_layers, "hidden": h.hidden_size, "heads": h.num_heads, "ffn": h.ffn_size,
            "conv_layers": len(h.conv_kernels), "conv_width": h.conv_dim, "pos_kernel": h.pos_kernel}


def inspect_checkpoint(path: str | Path) -> CheckpointReport:
    """Describe the file; raises `CheckpointError` only when there is no file to describe."""
    path = Path(path).expanduser()
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}" if not path.exists()
                              else f"checkpoint path is not a file: {path}")
    report = CheckpointReport(path=str(path), size_bytes=path.stat().st_size, sha256=sha256_of(path),
                              format=_format_of(path))
    try:
        obj = read_checkpoint(path)
    except CheckpointError as exc:
        report.problem = str(exc)
        return report
    report.contents = ({str(k): describe(v) for k, v in obj.items()} if isinstance(obj, dict) and not is_state_dict(obj)
                       else {"": describe(obj)})
    try:
        key, raw = locate_weights(obj, path)
    except CheckpointError as exc:
        report.problem = str(exc)
        return report
    report.weights_key = key
    report.extras = {k: v for k, v in report.contents.items() if key and k != key}
    report.tensors = len(raw)
    report.parameters = sum(int(t.numel()) for t in raw.values())
    for t in raw.values():
        name = str(t.dtype).removeprefix("torch.")
        report.dtypes[name] = report.dtypes.get(name, 0) + 1
    try:
        weights = weights_from(obj, path)
        model = ScanTalk(weights)  # what `animate` builds: checks every HuBERT key too
    except ScanTalkError as exc:
        report.problem = str(exc)
        return report
    report.module_prefix = weights.module_prefix
    report.warnings = list(weights.warnings)
    report.hubert = _hubert_size(model)
    report.network = {"latent": weights.latent, "lstm_layers": weights.lstm_layers,
                      "encoder": asdict(weights.encoder), "decoder": asdict(weights.decoder)}
    report.usable = True
    return report


__all__ = ["CheckpointReport", "describe", "inspect_checkpoint", "sha256_of"]

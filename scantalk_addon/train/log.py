"""The run's logs: RUN/log.csv (a row per step and per validation) and TensorBoard event files.

TensorBoard's format is written here (a TFRecord file of `Event` protocol buffers holding scalar
summaries) because `torch.utils.tensorboard` needs the tensorboard package, and its protobuf and
grpc wheels, for what is 60 lines of stdlib: a record is [length u64][masked crc32c of the length]
[payload][masked crc32c of the payload]; an Event is wall_time (field 1, double), step (field 2,
varint) and either file_version (field 3) or a Summary (field 5) of Values (tag = field 1,
simple_value = field 2, float). `tensorboard --logdir RUN` reads it.
"""

from __future__ import annotations

import csv
import os
import socket
import struct
import time
from pathlib import Path


def _crc32c_table() -> list[int]:
    table = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = (c >> 1) ^ 0x82F63B78 if c & 1 else c >> 1
        table.append(c)
    return table


_TABLE = _crc32c_table()


def crc32c(data: bytes) -> int:
    """CRC-32C (Castagnoli), the checksum TFRecord uses."""
    c = 0xFFFFFFFF
    for b in data:
        c = _TABLE[(c ^ b) & 0xFF] ^ (c >> 8)
    return c ^ 0xFFFFFFFF


def masked_crc(data: bytes) -> int:
    c = crc32c(data)
    return (((c >> 15) | (c << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def _varint(n: int) -> bytes:
    out = bytearray()
    n &= (1 << 64) - 1
    while True:
        b = n & 0x7F
        n >>= 7
        out.append(b | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _field(number: int, wire: int) -> bytes:
    return _varint(number << 3 | wire)


def _bytes_field(number: int, payload: bytes) -> bytes:
    return _field(number, 2) + _varint(len(payload)) + payload


def event(wall_time: float, step: int, scalars: dict[str, float] | None = None, file_version: str | None = None) -> bytes:
    """One serialised `tensorflow.Event`."""
    out = _field(1, 1) + struct.pack("<d", wall_time) + _field(2, 0) + _varint(int(step))
    if file_version is not None:
        out += _bytes_field(3, file_version.encode())
    if scalars:
        values = b"".join(_bytes_field(1, _bytes_field(1, tag.encode()) + _field(2, 5) + struct.pack("<f", value))
                          for tag, value in scalars.items())
        out += _bytes_field(5, values)
    return out


def record(payload: bytes) -> bytes:
    length = struct.pack("<Q", len(payload))
    return length + struct.pack("<I", masked_crc(length)) + payload + struct.pack("<I", masked_crc(payload))


class EventWriter:
    """Appends scalar events to a new events.out.tfevents.* file in `folder` (one per process start)."""

    def __init__(self, folder: Path) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        self.path = folder / f"events.out.tfevents.{int(time.time())}.{socket.gethostname()}.{os.getpid()}.0"
        self._fh = open(self.path, "ab")
        self._fh.write(record(event(time.time(), 0, file_version="brain.Event:2")))
        self._fh.flush()

    def scalars(self, step: int, values: dict[str, float]) -> None:
        self._fh.write(record(event(time.time(), step, values)))
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


class CsvLog:
    """RUN/log.csv: `step, epoch, sample, loss, <components>`; a resumed run first drops the rows
    after the checkpoint it resumes from, so the file always describes the checkpoint's history."""

    def __init__(self, path: Path, components: tuple[str, ...], resume_step: int | None = None) -> None:
        self.path = path
        self.fields = ["step", "epoch", "sample", "loss", *components]
        rows = []
        if resume_step is not None and path.is_file():
            with open(path, newline="", encoding="utf-8") as fh:
                rows = [r for r in csv.DictReader(fh) if int(r["step"]) <= resume_step]
        with open(path, "w", newline="", encoding="utf-8") as fh:
            w = csv.DictWriter(fh, self.fields, extrasaction="ignore")
            w.writeheader()
            w.writerows(rows)
        self._fh = open(path, "a", newline="", encoding="utf-8")
        self._w = csv.DictWriter(self._fh, self.fields, extrasaction="ignore")

    def row(self, step: int, epoch: int, sample: str, loss: float, parts: dict[str, float]) -> None:
        self._w.writerow({"step": step, "epoch": epoch, "sample": sample, "loss": repr(float(loss)),
                          **{k: repr(float(v)) for k, v in parts.items()}})
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))

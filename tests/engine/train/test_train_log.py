"""train/log.py: TensorBoard's record format (read back field by field) and the CSV log on resume."""

from __future__ import annotations

import struct

import pytest

from scantalk_addon.train.log import CsvLog, EventWriter, crc32c, masked_crc, read_csv


def test_crc32c_known_vectors():
    assert crc32c(b"123456789") == 0xE3069283  # the CRC-32C check value (RFC 3720)
    assert crc32c(b"") == 0
    assert crc32c(bytes(32)) == 0x8A9136AA  # RFC 3720 B.4: 32 bytes of zeros


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    n = shift = 0
    while True:
        b = buf[i]
        n |= (b & 0x7F) << shift
        i += 1
        shift += 7
        if not b & 0x80:
            return n, i


def _fields(buf: bytes) -> list[tuple[int, object]]:
    out, i = [], 0
    while i < len(buf):
        key, i = _varint(buf, i)
        num, wire = key >> 3, key & 7
        if wire == 0:
            val, i = _varint(buf, i)
        elif wire == 1:
            val, i = struct.unpack("<d", buf[i:i + 8])[0], i + 8
        elif wire == 5:
            val, i = struct.unpack("<f", buf[i:i + 4])[0], i + 4
        else:
            n, i = _varint(buf, i)
            val, i = buf[i:i + n], i + n
        out.append((num, val))
    return out


def _records(data: bytes) -> list[bytes]:
    out, i = [], 0
    while i < len(data):
        head = data[i:i + 8]
        (n,) = struct.unpack("<Q", head)
        assert struct.unpack("<I", data[i + 8:i + 12])[0] == masked_crc(head)
        payload = data[i + 12:i + 12 + n]
        assert struct.unpack("<I", data[i + 12 + n:i + 16 + n])[0] == masked_crc(payload)
        out.append(payload)
        i += 16 + n
    return out


def test_event_file_holds_the_scalars_as_tensorboard_reads_them(tmp_path):
    w = EventWriter(tmp_path)
    w.scalars(3, {"train/loss": 0.25, "train/rec": 0.125})
    w.scalars(4, {"val/loss": 1.5})
    w.close()
    assert "tfevents" in w.path.name
    recs = [_fields(r) for r in _records(w.path.read_bytes())]
    assert dict(recs[0])[3] == b"brain.Event:2"
    first = dict(recs[1])
    assert first[2] == 3
    values = [dict(_fields(v)) for num, v in _fields(first[5]) if num == 1]
    assert [(v[1], v[2]) for v in values] == [(b"train/loss", 0.25), (b"train/rec", 0.125)]
    assert dict(recs[2])[2] == 4


def test_csv_log_resumed_drops_rows_after_the_checkpoint(tmp_path):
    log = CsvLog(tmp_path / "log.csv", ("rec",))
    for step in range(1, 6):
        log.row(step, 0, "s", 0.1 * step, {"rec": 0.1 * step})
    log.close()
    log = CsvLog(tmp_path / "log.csv", ("rec",), resume_step=3)
    log.row(4, 0, "t", 9.0, {"rec": 9.0})
    log.close()
    rows = read_csv(tmp_path / "log.csv")
    assert [(r["step"], r["sample"]) for r in rows] == [("1", "s"), ("2", "s"), ("3", "s"), ("4", "t")]
    assert float(rows[0]["loss"]) == pytest.approx(0.1)

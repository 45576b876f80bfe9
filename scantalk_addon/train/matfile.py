"""The numeric matrices of a MATLAB level-5 .mat file (VOCA's FLAME_lips_idx.mat), read without scipy.

Why not `scipy.io.loadmat`: on a damaged file it can crash the whole process (a 224-byte .mat whose element
type is 44 segfaults scipy 1.x's reader, found by tests/engine/test_readers_fuzz.py), and a training run must
refuse a bad file with a DataError, never die. The format is small: a 128-byte header, then tagged elements
(type, byte count, data padded to 8 bytes; "small" elements pack 1-4 bytes into the tag), zlib-compressed
elements holding one more element, and a matrix element holding flags, dimensions, a name and its real part.
Every count is checked against the bytes that are there before anything is read; only numeric matrices are
returned (cells, structs, sparse and character arrays are named as unsupported).
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

from ..errors import DataError

#: Data types of an element that holds numbers (miINT8 ... miUINT64), as numpy type codes.
_NUMBERS = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 9: "f8", 12: "i8", 13: "u8"}
_MATRIX, _COMPRESSED = 14, 15
_NUMERIC_CLASSES = range(6, 16)  # mxDOUBLE_CLASS ... mxUINT64_CLASS
#: The most a compressed element may inflate to: a table of vertex indices is kilobytes.
MAX_INFLATED = 256 << 20


class _Bad(Exception):
    """What is wrong with the file (the caller words the DataError)."""


def _elements(buf: bytes, endian: str) -> list[tuple[int, bytes]]:
    """(data type, payload) of each element in `buf`, every byte count checked against what is there."""
    out, pos = [], 0
    while pos < len(buf):
        if len(buf) - pos < 8:
            if buf[pos:].strip(b"\0"):
                raise _Bad(f"{len(buf) - pos} stray bytes after the last element")
            break
        a, b = struct.unpack_from(endian + "II", buf, pos)
        if a >> 16:  # small element: the type and count in the first word, up to 4 bytes of data in the second
            kind, n = a & 0xFFFF, a >> 16
            if n > 4:
                raise _Bad(f"a small element claims {n} bytes (at most 4)")
            out.append((kind, buf[pos + 4:pos + 4 + n]))
            pos += 8
            continue
        start = pos + 8
        if start + b > len(buf):
            raise _Bad(f"an element claims {b} bytes but {len(buf) - start} follow (the file is truncated)")
        out.append((a, buf[start:start + b]))
        pos = start + b + (0 if a == _COMPRESSED else (-b) % 8)
    return out


def _matrix(payload: bytes, endian: str) -> tuple[str, np.ndarray | None]:
    """(name, array) of a matrix element; the array is None for a kind that is not a numeric matrix."""
    parts = _elements(payload, endian)
    if len(parts) < 3 or parts[0][0] != 6 or len(parts[0][1]) < 4 or parts[1][0] != 5 or parts[2][0] not in (1, 2):
        raise _Bad("a matrix lacks its flags, dimensions or name")
    flags = struct.unpack_from(endian + "I", parts[0][1])[0]
    dims = np.frombuffer(parts[1][1], dtype=endian + "i4", count=len(parts[1][1]) // 4)
    name = parts[2][1].decode("ascii", "replace")
    if flags & 0xFF not in _NUMERIC_CLASSES:
        return name, None
    if len(dims) < 2 or (dims < 0).any():
        raise _Bad(f"matrix {name!r} has dimensions {dims.tolist()}")
    if len(parts) < 4 or parts[3][0] not in _NUMBERS:
        raise _Bad(f"matrix {name!r} has no numeric data")
    kind, data = parts[3]
    dtype = np.dtype(endian + _NUMBERS[kind])
    count = int(np.prod(dims.astype(object)))
    if len(data) != count * dtype.itemsize:
        raise _Bad(f"matrix {name!r} of dimensions {dims.tolist()} holds {len(data)} bytes of {dtype.name}")
    return name, np.frombuffer(data, dtype=dtype).reshape(tuple(int(d) for d in dims), order="F")


def read_mat_numeric(path: Path) -> dict[str, np.ndarray | None]:
    """{variable name: numeric array (None for a variable of another kind)} of a level-5 .mat; DataError if the
    file is damaged or not a level-5 .mat (MATLAB -v7.3 files are HDF5: save with -v7)."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise DataError(f"{path} cannot be read ({exc.strerror or exc})") from None
    if len(data) < 128:
        raise DataError(f"{path} is not a MATLAB .mat file (shorter than its 128-byte header)")
    endian = {b"IM": "<", b"MI": ">"}.get(data[126:128])
    version = data[124:126]
    if data[:19] == b"MATLAB 7.3 MAT-file" or (endian and struct.unpack(endian + "H", version)[0] == 0x0200):
        raise DataError(f"{path} is a MATLAB -v7.3 (HDF5) file; save it again with save(..., '-v7')")
    if endian is None or struct.unpack(endian + "H", version)[0] != 0x0100:
        raise DataError(f"{path} is not a level-5 MATLAB .mat file (no MATLAB 5 header); save it with -v7")
    out: dict[str, np.ndarray | None] = {}
    try:
        for kind, payload in _elements(data[128:], endian):
            if kind == _COMPRESSED:
                inflater = zlib.decompressobj()
                payload = inflater.decompress(payload, MAX_INFLATED)
                if inflater.unconsumed_tail:
                    raise _Bad(f"a compressed element inflates past {MAX_INFLATED >> 20} MB")
                inner = _elements(payload, endian)
                if len(inner) != 1:
                    raise _Bad("a compressed element holds more or less than one element")
                kind, payload = inner[0]
            if kind != _MATRIX:
                raise _Bad(f"a top-level element of type {kind} (a variable is a matrix, type 14)")
            if payload:
                name, arr = _matrix(payload, endian)
                out[name] = arr
    except (_Bad, zlib.error) as exc:
        raise DataError(f"{path} is a damaged .mat file ({exc}); save the indices again") from None
    return out

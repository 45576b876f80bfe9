"""The user's own .npy and .npz files (a region, a jaw-follow group, a motion, a rig, training data), read
safely: nothing pickled is ever loaded, a header that claims more data than the file holds is refused from the
file's size before anything is allocated, and every way numpy, zipfile or zlib fail on a damaged file becomes
the caller's own error class naming the flag or file and the fault.

In the mesh room (numpy only) so that every room that reads such a file — mesh, live, solve, train — may use it.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import BinaryIO

import numpy as np


def _npy_header(fh: BinaryIO) -> tuple[tuple[int, ...], np.dtype]:
    """(shape, dtype) of the .npy stream at `fh`, read from its header alone (no data, no pickle)."""
    version = np.lib.format.read_magic(fh)
    read = {(1, 0): np.lib.format.read_array_header_1_0, (2, 0): np.lib.format.read_array_header_2_0}.get(version)
    if read is None:
        raise ValueError(f"unsupported .npy format version {version}")
    shape, _fortran, dtype = read(fh)
    return tuple(int(n) for n in shape), np.dtype(dtype)


def _claimed_bytes(shape: tuple[int, ...], dtype: np.dtype) -> int:
    return int(np.prod(shape, dtype=object)) * dtype.itemsize if shape else dtype.itemsize


def read_npy(path: str | os.PathLike[str], error: type[Exception], label: str, mmap: bool = False) -> np.ndarray:
    """One array from a user's .npy, or `error` naming `label`, the file and the fault — never numpy's own
    exceptions: a header that does not parse, a shape the file is too short for (refused from the file's size
    before anything is allocated), pickled objects (never loaded), an .npz where one array was asked for."""
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            magic = fh.read(6)
            if magic[:4] == b"PK\x03\x04":
                raise error(f"{label} {p} is an .npz archive of several arrays; save one array with numpy.save")
            if magic != b"\x93NUMPY":
                raise error(f"{label} {p} is not a .npy file (no NUMPY header); save the array with numpy.save")
            fh.seek(0)
            shape, dtype = _npy_header(fh)
            held = os.fstat(fh.fileno()).st_size - fh.tell()
    except FileNotFoundError:
        raise error(f"{label} file not found: {p}; check the path") from None
    except error:
        raise
    except Exception as exc:  # noqa: BLE001 - a damaged header fails in many ways (ast's SyntaxError, TokenError...)
        raise error(f"{label} {p} is not a readable .npy file ({type(exc).__name__}: {str(exc)[:160]})") from None
    if dtype.hasobject:
        raise error(f"{label} {p} holds Python objects (a pickle), which are never loaded; save numbers")
    need = _claimed_bytes(shape, dtype)
    if need > held:
        raise error(f"{label} {p}: its header declares a {dtype} array of shape {shape} ({need} bytes) but the file "
                    f"holds {held}; it is truncated or corrupt")
    try:
        return np.load(p, allow_pickle=False, mmap_mode="r" if mmap else None)
    except MemoryError:
        raise
    except Exception as exc:  # noqa: BLE001 - numpy's reader on a damaged file; nothing here runs code
        raise error(f"{label} {p} is not a readable .npy file ({type(exc).__name__}: {str(exc)[:160]})") from None


def read_npz(path: str | os.PathLike[str], error: type[Exception], label: str) -> dict[str, np.ndarray]:
    """Every array of a user's .npz as {name: array}, or `error` naming `label`, the file and the fault (a damaged
    archive, a member whose header claims more than it holds, pickled objects)."""
    import zipfile

    p = Path(path)
    try:
        with zipfile.ZipFile(p) as zf:
            for info in zf.infolist():
                if not info.filename.endswith(".npy"):
                    continue
                with zf.open(info) as fh:
                    shape, dtype = _npy_header(fh)  # type: ignore[arg-type]
                if dtype.hasobject:
                    raise error(f"{label} {p}: {info.filename} holds Python objects (a pickle), which are never loaded")
                if _claimed_bytes(shape, dtype) > info.file_size:
                    raise error(f"{label} {p}: {info.filename} declares shape {shape} of {dtype}, more than its "
                                f"{info.file_size} bytes; the archive is corrupt")
        with np.load(p, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise error(f"{label} file not found: {p}; check the path") from None
    except MemoryError:
        raise
    except error:
        raise
    except Exception as exc:  # noqa: BLE001 - zipfile, zlib and numpy fail on a damaged archive in many ways
        raise error(f"{label} {p} is not a readable .npz archive ({type(exc).__name__}: {str(exc)[:160]})") from None

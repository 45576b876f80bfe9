"""Output files, written atomically.

Formats, chosen by the destination:

* ``*.npy``  — float32 array (T, V, 3) of absolute vertex positions.
* ``*.pc2``  — PointCache2 (Blender's Mesh Cache modifier, 3ds Max, Maya): a 32-byte little-endian
  header ``b"POINTCACHE2\\0"``, int32 version 1, int32 points, float32 start frame 0.0,
  float32 sample rate 1.0, int32 samples, then float32 xyz frame-major.
* ``*.glb`` / ``*.npz`` — the compact output (K basis shapes + per-frame weights): written by
  compact_files.write_compact (gltf.py for the glTF 2.0 binary), not by `write_output`.
* a directory (the path ends with a separator, has no suffix, or already is a directory) —
  ``frame_0000.ply`` … one binary PLY per frame, with the mesh faces when they are given.

Why atomic: a run can fail or be cancelled late (disk full, Ctrl-C), and a half-written cache
that Blender then loads is worse than no file. Every file is written under a temporary name in
the destination directory and moved into place with `os.replace`; a new frame directory is
built under a temporary name and renamed. Into an *existing* directory the frames are first
all written to a hidden temporary sub-directory and only then moved in (and stale
``frame_*.ply`` beyond the new frame count removed), so a failure leaves the directory as it was.

Long clips: `FrameStream` writes a .npy or .pc2 frame by frame while the network runs (the CLI's
way: a 60-minute clip on FLAME is 6.5 GB of frames), under the same temporary name and with the
same bytes as `write_output`; leaving it without `commit()` removes the temporary file.
"""

from __future__ import annotations

import os
import re
import shutil
import struct
import tempfile
from pathlib import Path
from typing import BinaryIO

import numpy as np

from ..errors import OutputError
from .atomic import atomic_write, check_parent, output_error

PC2_MAGIC = b"POINTCACHE2\0"
PC2_HEADER = struct.Struct("<12siiffi")  # magic, version, points, start, rate, samples (32 bytes)

#: What `write_output` accepts, for messages and help texts.
SUPPORTED_OUTPUTS = ".npy, .pc2, .glb, .npz (compact), or a directory (one PLY per frame)"
COMPACT_SUFFIXES = (".glb", ".npz")  # compact_files.write_compact writes these
STREAMED_SUFFIXES = (".npy", ".pc2")  # FrameStream writes these frame by frame

_FRAME_RE = re.compile(r"^frame_(\d+)\.ply$")


def _check_frames(frames: np.ndarray) -> np.ndarray:
    arr = np.asarray(frames)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.shape[0] < 1 or arr.shape[1] < 1:
        raise ValueError(f"frames must be a (T, V, 3) array with T, V >= 1, got shape {arr.shape}")
    return np.ascontiguousarray(arr, dtype="<f4")


def is_directory_output(path: str | os.PathLike[str]) -> bool:
    """True when `path` means "a folder of per-frame PLYs" (see module docstring)."""
    s = os.fspath(path)
    if s.endswith(("/", os.sep)) or (os.altsep and s.endswith(os.altsep)):
        return True
    p = Path(s)
    return p.is_dir() or p.suffix == ""


def write_npy(path: str | os.PathLike[str], frames: np.ndarray) -> Path:
    """Write (T, V, 3) float32 positions as .npy, atomically."""
    arr = _check_frames(frames).astype(np.float32, copy=False)
    return atomic_write(Path(path), lambda fh: np.save(fh, arr, allow_pickle=False))


def write_pc2(path: str | os.PathLike[str], frames: np.ndarray, start: float = 0.0, rate: float = 1.0) -> Path:
    """Write a PointCache2 file, atomically; `start`/`rate` in frames (Blender reads 0.0 / 1.0 as "every frame")."""
    arr = _check_frames(frames)
    header = PC2_HEADER.pack(PC2_MAGIC, 1, arr.shape[1], float(start), float(rate), arr.shape[0])

    def write(fh: BinaryIO) -> None:
        fh.write(header)
        fh.write(arr.tobytes(order="C"))

    return atomic_write(Path(path), write)


class FrameStream:
    """A .npy or .pc2 output written frame by frame, as a run produces them: the (T, V, 3) array is
    never held. The bytes are those `write_output` writes for the whole array.

    `begin(n_frames, n_vertices)` creates a temporary file next to the destination and writes the
    header; `write(start, frames)` appends the next frames (in order); `commit()` checks that every
    frame came, syncs and moves the file into place (`os.replace`). Leaving the `with` block without
    `commit()` — an error, a cancel, an out-of-memory, Ctrl-C — removes the temporary file, so
    nothing partial is left and an earlier file at the destination stays as it was.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.suffix = self.path.suffix.lower()
        if self.suffix not in STREAMED_SUFFIXES:
            raise OutputError(f"{self.path}: only {' and '.join(STREAMED_SUFFIXES)} outputs are written as a stream")
        self.n_frames = self.n_vertices = 0
        self.written = 0
        self._fh: BinaryIO | None = None
        self._tmp: str | None = None

    def begin(self, n_frames: int, n_vertices: int) -> None:
        if self._fh is not None or n_frames < 1 or n_vertices < 1:
            raise ValueError(f"begin() once, with n_frames, n_vertices >= 1 (got {n_frames}, {n_vertices})")
        self.n_frames, self.n_vertices = int(n_frames), int(n_vertices)
        parent = check_parent(self.path)
        if self.path.is_dir():
            raise OutputError(f"cannot write output {self.path}: a folder of that name exists; choose another --output")
        try:
            fd, self._tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=parent)
            self._fh = os.fdopen(fd, "wb")
            if self.suffix == ".npy":
                np.lib.format.write_array_header_1_0(  # np.save's header for this array (version 1.0 fits)
                    self._fh, {"descr": np.lib.format.dtype_to_descr(np.dtype("<f4")), "fortran_order": False,
                               "shape": (self.n_frames, self.n_vertices, 3)})
            else:
                self._fh.write(PC2_HEADER.pack(PC2_MAGIC, 1, self.n_vertices, 0.0, 1.0, self.n_frames))
        except OSError as exc:
            self.abort()
            raise output_error(self.path, exc) from exc

    def write(self, start: int, frames: np.ndarray) -> None:
        if self._fh is None:
            raise ValueError("write() before begin() or after commit()/abort()")
        arr = np.ascontiguousarray(frames, dtype="<f4")
        if start != self.written or arr.ndim != 3 or arr.shape[1:] != (self.n_vertices, 3) \
                or self.written + arr.shape[0] > self.n_frames:
            raise ValueError(f"frames {start}.. of shape {arr.shape} do not follow the {self.written} written "
                             f"of ({self.n_frames}, {self.n_vertices}, 3)")
        try:
            self._fh.write(memoryview(arr).cast("B"))
        except OSError as exc:
            self.abort()
            raise output_error(self.path, exc) from exc
        self.written += arr.shape[0]

    def commit(self) -> Path:
        if self._fh is None or self._tmp is None:
            raise ValueError("commit() before begin() or after commit()/abort()")
        if self.written != self.n_frames:
            self.abort()
            raise ValueError(f"{self.written} of {self.n_frames} frames were written; nothing was kept")
        try:
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()
            self._fh = None
            os.replace(self._tmp, self.path)
            self._tmp = None
        except OSError as exc:
            self.abort()
            raise output_error(self.path, exc) from exc
        return self.path

    def abort(self) -> None:
        """Close and remove the temporary file (no-op once committed)."""
        fh, self._fh = self._fh, None
        tmp, self._tmp = self._tmp, None
        if fh is not None:
            try:
                fh.close()
            except OSError:
                pass
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass

    def __enter__(self) -> "FrameStream":
        return self

    def __exit__(self, *exc: object) -> None:
        self.abort()


def stream_output(path: str | os.PathLike[str]) -> FrameStream | None:
    """A `FrameStream` for `path` when its format is written frame by frame (.npy, .pc2); None for
    the others (a folder of PLYs, the compact .glb/.npz), which need the whole array."""
    if is_directory_output(path) or Path(path).suffix.lower() not in STREAMED_SUFFIXES:
        return None
    return FrameStream(path)


def read_pc2(path: str | os.PathLike[str]) -> tuple[np.ndarray, float, float]:
    """Read a PointCache2 file → (frames (T, V, 3) float32, start, rate), checking header and size.

    Used by the Blender add-on to refuse a cache whose vertex count does not match the mesh.
    """
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            head = fh.read(PC2_HEADER.size)
            if len(head) < PC2_HEADER.size:
                raise OutputError(f"{p} is not a PC2 point cache: the file is shorter than the 32-byte header")
            magic, version, points, start, rate, samples = PC2_HEADER.unpack(head)
            if magic != PC2_MAGIC:
                raise OutputError(f"{p} is not a PC2 point cache: it does not start with POINTCACHE2")
            if version != 1:
                raise OutputError(f"{p}: unsupported PC2 version {version} (only version 1 exists)")
            if points < 1 or samples < 1:
                raise OutputError(f"{p}: PC2 header declares {points} points and {samples} samples; the file is empty or corrupt")
            expected = points * samples * 12
            held = os.fstat(fh.fileno()).st_size - PC2_HEADER.size
            body = fh.read(expected + 1) if held == expected else b""  # never read a declared size it lacks
    except FileNotFoundError:
        raise OutputError(f"PC2 file not found: {p}; check the path") from None
    except OSError as exc:
        raise OutputError(f"cannot read {p}: {exc.strerror or exc}") from exc
    if held != expected or len(body) != expected:
        raise OutputError(
            f"{p}: PC2 header declares {samples} frames of {points} points ({expected} bytes of data) but the "
            f"file holds {held} bytes; it is truncated or corrupt"
        )
    frames = np.frombuffer(body, dtype="<f4").reshape(samples, points, 3).astype(np.float32)
    return frames, float(start), float(rate)


def first_nonfinite_frame(frames: np.ndarray, chunk: int = 256) -> int | None:
    """The index of the first frame of (T, ...) `frames` holding a NaN or an infinity, or None (read in chunks,
    so a memory-mapped clip is never copied whole)."""
    for start in range(0, len(frames), chunk):
        block = np.asarray(frames[start:start + chunk])
        ok = np.isfinite(block.reshape(len(block), -1)).all(axis=1)
        if not ok.all():
            return start + int(np.flatnonzero(~ok)[0])
    return None


def _export_ply(fh: BinaryIO, vertices: np.ndarray, faces: np.ndarray | None) -> None:
    import trimesh  # lazy: only the directory output needs it

    if faces is None or len(faces) == 0:
        trimesh.PointCloud(vertices).export(fh, file_type="ply", encoding="binary")
    else:
        trimesh.Trimesh(vertices, faces, process=False).export(fh, file_type="ply", encoding="binary")


def write_ply_frames(path: str | os.PathLike[str], frames: np.ndarray, faces: np.ndarray | None = None) -> Path:
    """Write one binary PLY per frame (`frame_0000.ply` …) into the folder `path`, atomically.

    Without `faces` the PLYs hold vertices only (point clouds). Vertex order is kept.
    """
    arr = _check_frames(frames).astype(np.float32, copy=False)
    f = None if faces is None else np.asarray(faces, dtype=np.int64)
    if f is not None and f.size and (f.ndim != 2 or f.shape[1] != 3 or f.min() < 0 or f.max() >= arr.shape[1]):
        raise ValueError(f"faces must be (F, 3) indices into {arr.shape[1]} vertices")
    target = Path(os.fspath(path).rstrip("/" + os.sep + (os.altsep or "")) or ".")
    width = max(4, len(str(arr.shape[0] - 1)))
    names = [f"frame_{i:0{width}d}.ply" for i in range(arr.shape[0])]
    existing = target.is_dir()
    if target.exists() and not existing:
        raise OutputError(f"cannot write frames into {target}: it is a file, not a folder; choose another --output")
    parent = target if existing else check_parent(target)
    tmp_dir: str | None = None
    try:
        tmp_dir = tempfile.mkdtemp(prefix=f".{target.name or 'frames'}.", suffix=".tmp", dir=parent)
        for name, verts in zip(names, arr):
            with open(os.path.join(tmp_dir, name), "wb") as fh:
                _export_ply(fh, verts, f)
        if not existing:
            os.replace(tmp_dir, target)
            tmp_dir = None
        else:
            keep = set(names)
            for name in names:
                os.replace(os.path.join(tmp_dir, name), target / name)
            for old in target.iterdir():  # frames of an earlier, longer run would mix with ours
                if _FRAME_RE.match(old.name) and old.name not in keep and old.is_file():
                    old.unlink()
    except OSError as exc:
        raise output_error(target, exc) from exc
    finally:
        if tmp_dir is not None:
            shutil.rmtree(tmp_dir, ignore_errors=True)
    return target


def write_output(path: str | os.PathLike[str], frames: np.ndarray, faces: np.ndarray | None = None) -> Path:
    """Write `frames` (T, V, 3) to `path`, the format chosen by its suffix; returns the path written.

    Unknown suffixes and unwritable destinations raise `OutputError`; nothing partial is left behind.
    """
    if is_directory_output(path):
        return write_ply_frames(path, frames, faces)
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".npy":
        return write_npy(p, frames)
    if suffix == ".pc2":
        return write_pc2(p, frames)
    if suffix in COMPACT_SUFFIXES:
        raise OutputError(f"{p}: a {suffix} output holds the compact form, written by compact_files.write_compact "
                          "(it needs the rest mesh and the frame rate)")
    raise OutputError(f"unsupported output format {suffix!r} for {p}; supported: {SUPPORTED_OUTPUTS}")


def check_output_path(path: str | os.PathLike[str]) -> None:
    """Fail early (before minutes of compute) if `write_output` could not write `path`."""
    if is_directory_output(path):
        target = Path(os.fspath(path).rstrip("/" + os.sep + (os.altsep or "")) or ".")
        if target.exists() and not target.is_dir():
            raise OutputError(f"cannot write frames into {target}: it is a file, not a folder; choose another --output")
        parent = target if target.is_dir() else check_parent(target, create=False)
    else:
        p = Path(path)
        if p.suffix.lower() not in (".npy", ".pc2") + COMPACT_SUFFIXES:
            raise OutputError(f"unsupported output format {p.suffix.lower()!r} for {p}; supported: {SUPPORTED_OUTPUTS}")
        if p.is_dir():
            raise OutputError(f"cannot write output {p}: a folder of that name exists; choose another --output")
        parent = check_parent(p, create=False)
    if not os.access(parent, os.W_OK):
        raise OutputError(f"cannot write output {path}: the folder {parent} is not writable; choose another --output")

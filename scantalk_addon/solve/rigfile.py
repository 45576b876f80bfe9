"""A character's rig from a file: an .npz (`neutral`, `names`, `deltas`, as in the ICT test rig) or a glTF
(.glb / .gltf) mesh with morph targets, and a motion to solve (.npy positions or a .pc2).

glTF: the first mesh that has morph targets is the rig; its primitives' vertices, in primitive order, are the
rig's vertices (shared POSITION accessors count once), its targets' POSITION offsets the keys, and the names
come from `mesh.extras.targetNames`, as Blender's and three.js' exporters write them. The document is kept
(`RigFile.gltf`) so that the .glb output can be the very same file with a weights animation added. Read with
the standard library and numpy (no glTF dependency): accessors with or without a byteStride, sparse ones too.
"""

from __future__ import annotations

import base64
import json
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import OutputError, RigError
from ..formats.frames import read_pc2
from .solver import Rig

_COMPONENTS = {5120: "<i1", 5121: "<u1", 5122: "<i2", 5123: "<u2", 5125: "<u4", 5126: "<f4"}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


@dataclass
class GltfDoc:
    """A parsed glTF: its JSON, its buffers' bytes, and which mesh is the rig."""

    doc: dict
    buffers: list[bytes]
    mesh: int


@dataclass
class RigFile:
    rig: Rig
    triangles: np.ndarray | None  # (F, 3) int64, when the file has faces
    path: Path
    gltf: GltfDoc | None = None
    warnings: list[str] = field(default_factory=list)


def load_rig(path: str | Path) -> RigFile:
    """Read a rig file by its suffix (.npz, .glb, .gltf); RigError says what is wrong with it."""
    path = Path(path)
    if not path.is_file():
        raise RigError(f"rig file {path} not found; give a .glb/.gltf with morph targets or an .npz")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        return _load_npz(path)
    if suffix in (".glb", ".gltf"):
        return _load_gltf(path)
    raise RigError(f"a rig is a .glb, .gltf or .npz file, not {suffix or 'a file without a suffix'} ({path})")


def _load_npz(path: Path) -> RigFile:
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise RigError(f"rig file {path} is not a readable .npz ({exc})") from None
    missing = [k for k in ("neutral", "names", "deltas") if k not in arrays]
    if missing:
        raise RigError(f"rig file {path} lacks {', '.join(missing)}; an .npz rig holds neutral (V, 3), "
                       "names (K,) and deltas (K, V, 3)")
    rig = Rig.from_arrays(arrays["neutral"], arrays["deltas"], [str(n) for n in arrays["names"]])
    triangles = None
    if "poly_counts" in arrays and "poly_indices" in arrays:
        triangles = _fan(arrays["poly_counts"], arrays["poly_indices"])
    elif "triangles" in arrays or "faces" in arrays:
        triangles = np.asarray(arrays.get("triangles", arrays.get("faces")), dtype=np.int64).reshape(-1, 3)
    return RigFile(rig, triangles, path)


def _fan(counts: np.ndarray, flat: np.ndarray) -> np.ndarray:
    """Polygons (a count per polygon, the indices in a row) as fans of triangles."""
    counts = np.asarray(counts, dtype=np.int64)
    flat = np.asarray(flat, dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    n_tris = np.maximum(counts - 2, 0)
    first = np.repeat(starts, n_tris)
    within = np.arange(n_tris.sum()) - np.repeat(np.cumsum(n_tris) - n_tris, n_tris)
    return np.stack([flat[first], flat[first + within + 1], flat[first + within + 2]], axis=1)


def parse_gltf(path: Path) -> tuple[dict, list[bytes]]:
    """(JSON document, buffers' bytes) of a .glb or a .gltf (data: URIs or files beside it)."""
    data = path.read_bytes()
    if data[:4] == b"glTF":
        chunk: bytes | None = None
        try:
            json_len, json_type = struct.unpack_from("<II", data, 12)
            doc = json.loads(data[20:20 + json_len])
            offset = 20 + json_len
            if offset + 8 <= len(data):
                bin_len, _ = struct.unpack_from("<II", data, offset)
                chunk = data[offset + 8:offset + 8 + bin_len]
        except (struct.error, ValueError) as exc:
            raise RigError(f"{path} is not a readable .glb ({exc})") from None
        if json_type != 0x4E4F534A:
            raise RigError(f"{path} is not a readable .glb (its first chunk is not JSON)")
        buffers = []
        for i, buf in enumerate(doc.get("buffers", [])):
            if i == 0 and "uri" not in buf:
                if chunk is None:
                    raise RigError(f"{path}: its first buffer should be the BIN chunk, which is missing")
                buffers.append(chunk)
            else:
                buffers.append(_buffer(path, buf))
        return doc, buffers
    try:
        doc = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise RigError(f"{path} is not a readable glTF ({exc})") from None
    return doc, [_buffer(path, buf) for buf in doc.get("buffers", [])]


def _buffer(path: Path, buf: dict) -> bytes:
    uri = buf.get("uri")
    if uri is None:
        raise RigError(f"{path}: a buffer has no data (no uri and not the .glb's BIN chunk)")
    if uri.startswith("data:"):
        return base64.b64decode(uri.split(",", 1)[1])
    try:
        return (path.parent / uri).read_bytes()
    except OSError as exc:
        raise RigError(f"{path}: its buffer {uri} cannot be read ({exc.strerror or exc}); keep the .bin beside it") from None


def read_accessor(doc: dict, buffers: list[bytes], index: int) -> np.ndarray:
    """An accessor's values as a (count, width) float64 array (byteStride and sparse substitution honoured)."""
    acc = doc["accessors"][index]
    dtype = np.dtype(_COMPONENTS[acc["componentType"]])
    width = _WIDTH[acc["type"]]
    count = acc["count"]
    if "bufferView" in acc:
        view = doc["bufferViews"][acc["bufferView"]]
        blob = buffers[view["buffer"]]
        start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
        stride = view.get("byteStride") or dtype.itemsize * width
        rows = np.lib.stride_tricks.as_strided(
            np.frombuffer(blob, dtype=np.uint8, count=(count - 1) * stride + dtype.itemsize * width, offset=start),
            shape=(count, dtype.itemsize * width), strides=(stride, 1))
        out = np.ascontiguousarray(rows).view(dtype).reshape(count, width).astype(np.float64)
    else:
        out = np.zeros((count, width))
    sparse = acc.get("sparse")
    if sparse:
        n = sparse["count"]
        iv = doc["bufferViews"][sparse["indices"]["bufferView"]]
        idx = np.frombuffer(buffers[iv["buffer"]], dtype=_COMPONENTS[sparse["indices"]["componentType"]], count=n,
                            offset=iv.get("byteOffset", 0) + sparse["indices"].get("byteOffset", 0))
        vv = doc["bufferViews"][sparse["values"]["bufferView"]]
        vals = np.frombuffer(buffers[vv["buffer"]], dtype=dtype, count=n * width,
                             offset=vv.get("byteOffset", 0) + sparse["values"].get("byteOffset", 0))
        out[idx.astype(np.int64)] = vals.reshape(n, width)
    if acc.get("normalized"):
        raise RigError("the rig's glTF stores positions as normalised integers (mesh quantisation); "
                       "export it with float positions")
    return out


def _load_gltf(path: Path) -> RigFile:
    doc, buffers = parse_gltf(path)
    meshes = doc.get("meshes", [])
    rigged = [i for i, m in enumerate(meshes) if any(p.get("targets") for p in m.get("primitives", []))]
    if not rigged:
        raise RigError(f"{path} has no mesh with morph targets (shape keys); export the mesh with its shape keys")
    warnings = []
    if len(rigged) > 1:
        warnings.append(f"{path.name} has {len(rigged)} meshes with morph targets; solving onto the first, "
                        f"{meshes[rigged[0]].get('name', rigged[0])!r}")
    mesh = meshes[rigged[0]]
    prims = mesh["primitives"]
    n_targets = {len(p.get("targets", [])) for p in prims}
    if len(n_targets) != 1:
        raise RigError(f"{path}: the primitives of mesh {mesh.get('name', rigged[0])!r} have different numbers "
                       "of morph targets, which glTF forbids")
    (k,) = n_targets
    names = (mesh.get("extras") or {}).get("targetNames") or [f"target_{i}" for i in range(k)]
    if len(names) != k:
        raise RigError(f"{path}: mesh.extras.targetNames lists {len(names)} names for {k} morph targets")
    positions, offsets, tris = [], [], []
    seen: dict[int, tuple[int, int]] = {}  # POSITION accessor -> (first rig vertex, count)
    base = 0
    for prim in prims:
        pos_index = prim["attributes"]["POSITION"]
        if pos_index not in seen:
            positions.append(read_accessor(doc, buffers, pos_index))
            offsets.append([read_accessor(doc, buffers, t["POSITION"]) if "POSITION" in t
                            else np.zeros_like(positions[-1]) for t in prim["targets"]])
            seen[pos_index] = (base, len(positions[-1]))
            base += len(positions[-1])
        start, count = seen[pos_index]
        if prim.get("mode", 4) == 4:
            idx = (read_accessor(doc, buffers, prim["indices"]).astype(np.int64).reshape(-1)
                   if "indices" in prim else np.arange(count))
            tris.append(idx.reshape(-1, 3) + start)
    neutral = np.concatenate(positions)
    deltas = np.stack([np.concatenate([o[i] for o in offsets]) for i in range(k)])
    rig = Rig.from_arrays(neutral, deltas, [str(n) for n in names])
    triangles = np.concatenate(tris) if tris else None
    return RigFile(rig, triangles, path, GltfDoc(doc, buffers, rigged[0]), warnings)


def load_motion(path: str | Path) -> np.ndarray:
    """Frames (T, V, 3) float32 of absolute positions from a .npy or a .pc2 (neither says its fps)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if not path.is_file():
        raise RigError(f"motion file {path} not found; give a .npy (frames, vertices, 3) or a .pc2")
    if suffix == ".npy":
        try:
            frames = np.load(path, allow_pickle=False, mmap_mode="r")
        except (OSError, ValueError) as exc:
            raise RigError(f"motion file {path} is not a readable .npy ({exc})") from None
        return np.asarray(frames, dtype=np.float32)
    if suffix == ".pc2":
        try:
            return read_pc2(path)[0]
        except OutputError as exc:
            raise RigError(str(exc)) from None
    raise RigError(f"a motion is a .npy or a .pc2 file, not {suffix or 'a file without a suffix'} ({path})")

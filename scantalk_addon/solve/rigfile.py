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
from urllib.parse import unquote

import numpy as np

from ..errors import OutputError, RigError
from ..formats.frames import first_nonfinite_frame, read_pc2
from ..mesh.npyfile import read_npy, read_npz
from ..formats.gltf import CHUNK_BIN, CHUNK_JSON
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
    arrays = read_npz(path, RigError, "rig file")
    missing = [k for k in ("neutral", "names", "deltas") if k not in arrays]
    if missing:
        raise RigError(f"rig file {path} lacks {', '.join(missing)}; an .npz rig holds neutral (V, 3), "
                       "names (K,) and deltas (K, V, 3)")
    for key in ("neutral", "deltas"):
        if arrays[key].dtype.kind not in "fiu":
            raise RigError(f"rig file {path}: {key} holds {arrays[key].dtype}, not numbers")
    if arrays["names"].ndim != 1 or arrays["names"].dtype.kind not in "US":
        raise RigError(f"rig file {path}: names must be a 1-D array of strings, not {arrays['names'].dtype} of shape "
                       f"{arrays['names'].shape}")
    names = [n.decode("utf-8", "replace") if isinstance(n, bytes) else str(n) for n in arrays["names"]]
    rig = Rig.from_arrays(arrays["neutral"], arrays["deltas"], names)
    triangles = None
    n = len(rig.neutral)
    if "poly_counts" in arrays and "poly_indices" in arrays:
        triangles = _fan(arrays["poly_counts"], arrays["poly_indices"], path)
    elif "triangles" in arrays or "faces" in arrays:
        tris = arrays["triangles"] if "triangles" in arrays else arrays["faces"]
        if tris.dtype.kind not in "iu" or tris.size % 3:
            raise RigError(f"rig file {path}: triangles must be (F, 3) vertex indices, not {tris.dtype} of shape "
                           f"{tris.shape}")
        triangles = tris.astype(np.int64).reshape(-1, 3)
    if triangles is not None and triangles.size and (triangles.min() < 0 or triangles.max() >= n):
        raise RigError(f"rig file {path}: its faces use vertex indices outside 0..{n - 1}")
    return RigFile(rig, triangles, path)


def _fan(counts: np.ndarray, flat: np.ndarray, path: Path) -> np.ndarray:
    """Polygons (a count per polygon, the indices in a row) as fans of triangles."""
    if counts.ndim != 1 or flat.ndim != 1 or counts.dtype.kind not in "iu" or flat.dtype.kind not in "iu":
        raise RigError(f"rig file {path}: poly_counts and poly_indices must be 1-D integer arrays")
    counts = counts.astype(np.int64)
    flat = flat.astype(np.int64)
    if counts.size and (counts.min() < 3 or counts.sum() != len(flat)):
        raise RigError(f"rig file {path}: poly_counts (each >= 3) must add up to the {len(flat)} poly_indices")
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    n_tris = np.maximum(counts - 2, 0)
    first = np.repeat(starts, n_tris)
    within = np.arange(n_tris.sum()) - np.repeat(np.cumsum(n_tris) - n_tris, n_tris)
    return np.stack([flat[first], flat[first + within + 1], flat[first + within + 2]], axis=1)


def parse_gltf(path: Path) -> tuple[dict, list[bytes]]:
    """(JSON document, buffers' bytes) of a .glb or a .gltf (data: URIs or files beside it).

    Every fault of the container (a short header, a chunk that runs past the end, JSON that does not parse,
    a buffer that is missing or shorter than its byteLength) is a RigError naming the part and the fault.
    """
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise RigError(f"rig file {path} cannot be read ({exc.strerror or exc})") from None
    if data[:4] == b"glTF":
        doc, chunk = _glb_chunks(path, data)
    else:
        doc, chunk = _json(path, data, "glTF"), None
    raw = doc.get("buffers", [])
    if not isinstance(raw, list):
        raise RigError(f"{path}: \"buffers\" is not a list; {_REEXPORT}")
    buffers = []
    for i, buf in enumerate(raw):
        if not isinstance(buf, dict):
            raise RigError(f"{path}: buffer {i} is not a JSON object; {_REEXPORT}")
        if i == 0 and "uri" not in buf and data[:4] == b"glTF":
            if chunk is None:
                raise RigError(f"{path}: its buffer 0 should be the .glb's BIN chunk, which is missing; {_REEXPORT}")
            blob = chunk
        else:
            blob = _buffer(path, buf, i)
        length = buf.get("byteLength")
        if not _is_int(length) or length < 0:
            raise RigError(f"{path}: buffer {i} has no valid byteLength ({length!r}); {_REEXPORT}")
        if len(blob) < length:
            raise RigError(f"{path}: buffer {i} declares {length} bytes but holds {len(blob)}; the file is truncated, "
                           f"{_REEXPORT}")
        buffers.append(blob)
    return doc, buffers


_REEXPORT = "export it again (e.g. Blender: File > Export > glTF 2.0)"


def _is_int(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _json(path: Path, text: bytes, what: str) -> dict:
    try:
        doc = json.loads(text)
    except (ValueError, RecursionError) as exc:  # UnicodeDecodeError and JSONDecodeError are ValueErrors
        raise RigError(f"{path} is not a readable {what}: its JSON does not parse ({exc}); {_REEXPORT}") from None
    if not isinstance(doc, dict):
        raise RigError(f"{path} is not a readable {what}: its JSON is not an object; {_REEXPORT}")
    return doc


def _glb_chunks(path: Path, data: bytes) -> tuple[dict, bytes | None]:
    """The JSON document and the BIN chunk (None when absent) of a .glb, each chunk checked against the file."""
    if len(data) < 20:
        raise RigError(f"{path} is not a readable .glb: {len(data)} bytes, shorter than its 20-byte header; "
                       f"the file is truncated, {_REEXPORT}")
    _magic, version, total = struct.unpack_from("<III", data, 0)
    if version != 2:
        raise RigError(f"{path}: a .glb of version {version}; only glTF 2.0 is read, {_REEXPORT}")
    if total > len(data):
        raise RigError(f"{path}: the .glb header declares {total} bytes but the file holds {len(data)}; it is "
                       f"truncated, {_REEXPORT}")
    json_len, json_type = struct.unpack_from("<II", data, 12)
    if json_type != CHUNK_JSON:
        raise RigError(f"{path} is not a readable .glb: its first chunk is not JSON; {_REEXPORT}")
    if 20 + json_len > total:
        raise RigError(f"{path}: the .glb's JSON chunk declares {json_len} bytes, past the end of the file; it is "
                       f"truncated, {_REEXPORT}")
    doc = _json(path, data[20:20 + json_len], ".glb")
    offset = 20 + json_len
    if offset + 8 > total:
        return doc, None
    bin_len, bin_type = struct.unpack_from("<II", data, offset)
    if bin_type != CHUNK_BIN:
        return doc, None  # an unknown chunk: glTF says skip it; buffer 0 then has no BIN data
    if offset + 8 + bin_len > total:
        raise RigError(f"{path}: the .glb's BIN chunk declares {bin_len} bytes but only {total - offset - 8} follow; "
                       f"the file is truncated, {_REEXPORT}")
    return doc, data[offset + 8:offset + 8 + bin_len]


def _buffer(path: Path, buf: dict, index: int) -> bytes:
    uri = buf.get("uri")
    if uri is None:
        raise RigError(f"{path}: buffer {index} has no data (no uri and not the .glb's BIN chunk); {_REEXPORT}")
    if not isinstance(uri, str):
        raise RigError(f"{path}: buffer {index}'s uri is not a string ({uri!r}); {_REEXPORT}")
    if uri.startswith("data:"):
        head, sep, body = uri.partition(",")
        if not sep or not head.endswith(";base64"):
            raise RigError(f"{path}: buffer {index}'s data: URI is not base64 data; {_REEXPORT}")
        try:
            return base64.b64decode(body, validate=True)
        except ValueError as exc:  # binascii.Error
            raise RigError(f"{path}: buffer {index}'s base64 data does not decode ({exc}); {_REEXPORT}") from None
    try:
        return (path.parent / unquote(uri)).read_bytes()
    except (OSError, ValueError) as exc:
        reason = getattr(exc, "strerror", None) or exc
        raise RigError(f"{path}: its buffer {index} ({uri}) cannot be read ({reason}); keep the .bin beside it") \
            from None


def _item(doc: dict, key: str, index: object, what: str) -> dict:
    """doc[key][index] as a dict, or RigError naming `what` and why it is not there."""
    items = doc.get(key)
    if not _is_int(index) or not isinstance(items, list) or not 0 <= index < len(items):
        n = len(items) if isinstance(items, list) else 0
        raise RigError(f"{what} refers to {key[:-1]} {index!r}, but the file has {n} {key}")
    item = items[index]
    if not isinstance(item, dict):
        raise RigError(f"{what}: {key[:-1]} {index} is not a JSON object")
    return item


def _view_bytes(doc: dict, buffers: list[bytes], view_index: object, what: str) -> tuple[bytes, int, int, int | None]:
    """(buffer bytes, view start, view length, byteStride or None) of a bufferView, checked to lie in its buffer."""
    view = _item(doc, "bufferViews", view_index, what)
    where = f"{what}: bufferView {view_index}"
    b = view.get("buffer")
    if not _is_int(b) or not 0 <= b < len(buffers):
        raise RigError(f"{where} refers to buffer {b!r}, but the file has {len(buffers)} buffers")
    offset, length, stride = view.get("byteOffset", 0), view.get("byteLength"), view.get("byteStride")
    if not _is_int(offset) or offset < 0:
        raise RigError(f"{where} has a bad byteOffset {offset!r} (a whole number >= 0)")
    if not _is_int(length) or length < 1:
        raise RigError(f"{where} has a bad byteLength {length!r} (a whole number >= 1)")
    if offset + length > len(buffers[b]):
        raise RigError(f"{where} spans bytes {offset}..{offset + length} of buffer {b}, which holds "
                       f"{len(buffers[b])}; the file is truncated or corrupt")
    if stride is not None and (not _is_int(stride) or not 4 <= stride <= 252 or stride % 4):
        raise RigError(f"{where} has byteStride {stride!r}; glTF needs a multiple of 4 from 4 to 252")
    return buffers[b], offset, length, stride


def _read_elements(blob: bytes, start: int, count: int, stride: int, itemsize: int, width: int,
                   dtype: np.dtype) -> np.ndarray:
    """`count` elements of `width` components, `stride` bytes apart from `start` (all already range-checked)."""
    elem = itemsize * width
    raw = np.frombuffer(blob, dtype=np.uint8, count=(count - 1) * stride + elem, offset=start)
    rows = np.lib.stride_tricks.as_strided(raw, shape=(count, elem), strides=(stride, 1))
    return np.ascontiguousarray(rows).view(dtype).reshape(count, width)


def read_accessor(doc: dict, buffers: list[bytes], index: int, what: str = "") -> np.ndarray:
    """An accessor's values as a (count, width) float64 array (byteStride and sparse substitution honoured).

    Every structural fault (an accessor, view or buffer that is missing or out of range, a negative count, a bad
    componentType, type or stride, data past the end of its view, sparse indices out of range, NaN values)
    is a RigError that names the accessor (`what` says what it is for) and the fault.
    """
    label = f"accessor {index}" + (f" ({what})" if what else "")
    acc = _item(doc, "accessors", index, what or "the mesh")
    component, kind, count = acc.get("componentType"), acc.get("type"), acc.get("count")
    if not _is_int(component) or component not in _COMPONENTS:
        raise RigError(f"{label}: componentType {component!r} is not a glTF component type "
                       f"({', '.join(map(str, _COMPONENTS))})")
    if not isinstance(kind, str) or kind not in _WIDTH:
        raise RigError(f"{label}: type {kind!r} is not one of {', '.join(_WIDTH)}")
    if not _is_int(count) or count < 1:
        raise RigError(f"{label}: count {count!r} must be a whole number >= 1")
    if acc.get("normalized"):
        raise RigError(f"{label}: the rig's glTF stores values as normalised integers (mesh quantisation); "
                       "export it with float positions")
    dtype = np.dtype(_COMPONENTS[component])
    width = _WIDTH[kind]
    elem = dtype.itemsize * width
    if "bufferView" in acc:
        blob, view_start, view_len, stride = _view_bytes(doc, buffers, acc["bufferView"], label)
        stride = stride or elem
        offset = acc.get("byteOffset", 0)
        if not _is_int(offset) or offset < 0 or offset % dtype.itemsize:
            raise RigError(f"{label}: byteOffset {offset!r} must be a whole number >= 0, a multiple of "
                           f"{dtype.itemsize}")
        if stride < elem:
            raise RigError(f"{label}: its bufferView's byteStride {stride} is smaller than one {kind} of "
                           f"{dtype.name} ({elem} bytes)")
        end = offset + (count - 1) * stride + elem
        if end > view_len:
            raise RigError(f"{label}: {count} values need {end} bytes of bufferView {acc['bufferView']}, which holds "
                           f"{view_len}; the file is truncated or corrupt")
        out = _read_elements(blob, view_start + offset, count, stride, dtype.itemsize, width, dtype)
        out = out.astype(np.float64)
    else:
        out = np.zeros((count, width))
    sparse = acc.get("sparse")
    if sparse is not None:
        _apply_sparse(doc, buffers, sparse, out, dtype, width, label)
    if not np.isfinite(out).all():
        bad = int(np.flatnonzero(~np.isfinite(out).all(axis=1))[0])
        raise RigError(f"{label} holds NaN or infinite values (first at element {bad}); fix the mesh and export it again")
    return out


def _apply_sparse(doc: dict, buffers: list[bytes], sparse: object, out: np.ndarray, dtype: np.dtype, width: int,
                  label: str) -> None:
    """Substitute a sparse accessor's values into `out` (count, width), every index and range checked."""
    if not isinstance(sparse, dict) or not isinstance(sparse.get("indices"), dict) \
            or not isinstance(sparse.get("values"), dict):
        raise RigError(f"{label}: its sparse part needs count, indices and values")
    n = sparse.get("count")
    if not _is_int(n) or not 1 <= n <= len(out):
        raise RigError(f"{label}: sparse count {n!r} must be from 1 to the accessor's count {len(out)}")
    parts = []
    for part, part_dtype, part_width in (("indices", None, 1), ("values", dtype, width)):
        spec = sparse[part]
        if part_dtype is None:
            ct = spec.get("componentType")
            if ct not in (5121, 5123, 5125) or not _is_int(ct):
                raise RigError(f"{label}: sparse indices have componentType {ct!r}; glTF allows 5121, 5123, 5125")
            part_dtype = np.dtype(_COMPONENTS[ct])
        blob, start, length, _stride = _view_bytes(doc, buffers, spec.get("bufferView"), f"{label} sparse {part}")
        offset = spec.get("byteOffset", 0)
        need = n * part_dtype.itemsize * part_width
        if not _is_int(offset) or offset < 0 or offset + need > length:
            raise RigError(f"{label}: sparse {part} need {need} bytes from byteOffset {offset!r} of a "
                           f"{length}-byte bufferView; the file is truncated or corrupt")
        parts.append(_read_elements(blob, start + offset, n, part_dtype.itemsize * part_width,
                                    part_dtype.itemsize, part_width, part_dtype))
    idx = parts[0].reshape(-1).astype(np.int64)
    if idx.max() >= len(out):
        raise RigError(f"{label}: sparse index {int(idx.max())} is outside the accessor's {len(out)} values")
    out[idx] = parts[1].astype(np.float64)


def _check_document(path: Path, doc: dict, n_buffers: int) -> None:
    """What the .glb output (solve/exports.py) rewrites must be well formed even where the rig does not read it:
    every bufferView's buffer and offset, the nodes, the animations."""
    for key in ("bufferViews", "accessors", "nodes", "animations", "meshes"):
        items = doc.get(key, [])
        if not isinstance(items, list) or not all(isinstance(x, dict) for x in items):
            raise RigError(f"{path}: \"{key}\" is not a list of JSON objects; {_REEXPORT}")
    for i, view in enumerate(doc.get("bufferViews", [])):
        b, offset = view.get("buffer"), view.get("byteOffset", 0)
        if not _is_int(b) or not 0 <= b < n_buffers or not _is_int(offset) or offset < 0:
            raise RigError(f"{path}: bufferView {i} names buffer {b!r} at byteOffset {offset!r}, but the file has "
                           f"{n_buffers} buffers; {_REEXPORT}")


def _load_gltf(path: Path) -> RigFile:
    doc, buffers = parse_gltf(path)
    meshes = doc.get("meshes", [])
    if not isinstance(meshes, list) or not all(isinstance(m, dict) for m in meshes):
        raise RigError(f"{path}: \"meshes\" is not a list of mesh objects; {_REEXPORT}")
    for i, m in enumerate(meshes):
        prims = m.get("primitives")
        if not isinstance(prims, list) or not prims or not all(isinstance(p, dict) for p in prims):
            raise RigError(f"{path}: mesh {i} has no list of primitives; {_REEXPORT}")
        for j, p in enumerate(prims):
            if not isinstance(p.get("targets", []), list) or not isinstance(p.get("attributes"), dict):
                raise RigError(f"{path}: mesh {i} primitive {j} needs \"attributes\" (an object) and a list of "
                               f"\"targets\"; {_REEXPORT}")
    rigged = [i for i, m in enumerate(meshes) if any(p.get("targets") for p in m["primitives"])]
    if not rigged:
        raise RigError(f"{path} has no mesh with morph targets (shape keys); export the mesh with its shape keys")
    warnings = []
    if len(rigged) > 1:
        warnings.append(f"{path.name} has {len(rigged)} meshes with morph targets; solving onto the first, "
                        f"{meshes[rigged[0]].get('name', rigged[0])!r}")
    mesh = meshes[rigged[0]]
    mesh_name = f"mesh {rigged[0]}" + (f" {mesh['name']!r}" if isinstance(mesh.get("name"), str) else "")
    prims = mesh["primitives"]
    n_targets = {len(p.get("targets", [])) for p in prims}
    if len(n_targets) != 1:
        raise RigError(f"{path}: the primitives of {mesh_name} have different numbers of morph targets, which glTF "
                       "forbids")
    (k,) = n_targets
    names = (mesh.get("extras") if isinstance(mesh.get("extras"), dict) else {}).get("targetNames") \
        or [f"target_{i}" for i in range(k)]
    if not isinstance(names, list) or len(names) != k:
        raise RigError(f"{path}: mesh.extras.targetNames lists {len(names) if isinstance(names, list) else 'no'} "
                       f"names for {k} morph targets")
    positions, offsets, tris = [], [], []
    seen: dict[int, tuple[int, int]] = {}  # POSITION accessor -> (first rig vertex, count)
    base = 0
    try:
        for j, prim in enumerate(prims):
            where = f"{mesh_name} primitive {j}"
            pos_index = prim["attributes"].get("POSITION")
            if not _is_int(pos_index):
                raise RigError(f"{where} has no POSITION accessor")
            if pos_index not in seen:
                positions.append(_vec3(doc, buffers, pos_index, f"POSITION of {where}"))
                offsets.append([_target(doc, buffers, t, f"morph target {i} of {where}", len(positions[-1]))
                                for i, t in enumerate(prim["targets"])])
                seen[pos_index] = (base, len(positions[-1]))
                base += len(positions[-1])
            start, count = seen[pos_index]
            if prim.get("mode", 4) == 4:
                tris.append(_triangles(doc, buffers, prim, count, where) + start)
    except RigError as exc:
        raise RigError(f"{path}: {exc}; {_REEXPORT}") from None
    _check_document(path, doc, len(buffers))  # after the rig's own accessors, whose faults name the accessor
    neutral = np.concatenate(positions)
    deltas = np.stack([np.concatenate([o[i] for o in offsets]) for i in range(k)])
    rig = Rig.from_arrays(neutral, deltas, [str(n) for n in names])
    triangles = np.concatenate(tris) if tris else None
    return RigFile(rig, triangles, path, GltfDoc(doc, buffers, rigged[0]), warnings)


def _vec3(doc: dict, buffers: list[bytes], index: object, what: str) -> np.ndarray:
    if not _is_int(index):
        raise RigError(f"{what} names accessor {index!r}, not an index")
    acc = _item(doc, "accessors", index, what)
    if acc.get("type") != "VEC3":
        raise RigError(f"accessor {index} ({what}): a position is a VEC3, not {acc.get('type')!r}")
    return read_accessor(doc, buffers, index, what)


def _target(doc: dict, buffers: list[bytes], target: object, what: str, count: int) -> np.ndarray:
    if not isinstance(target, dict):
        raise RigError(f"{what} is not a JSON object")
    if "POSITION" not in target:
        return np.zeros((count, 3))
    out = _vec3(doc, buffers, target["POSITION"], what)
    if len(out) != count:
        raise RigError(f"accessor {target['POSITION']} ({what}) has {len(out)} offsets for {count} vertices")
    return out


def _triangles(doc: dict, buffers: list[bytes], prim: dict, count: int, where: str) -> np.ndarray:
    """(F, 3) int64 vertex indices of a TRIANGLES primitive, checked against its `count` vertices."""
    if "indices" not in prim:
        if count % 3:
            raise RigError(f"{where} has {count} vertices and no indices: not a whole number of triangles")
        return np.arange(count).reshape(-1, 3)
    index = prim["indices"]
    what = f"indices of {where}"
    acc = _item(doc, "accessors", index, what)
    if acc.get("type") != "SCALAR" or acc.get("componentType") not in (5121, 5123, 5125):
        raise RigError(f"accessor {index} ({what}): indices are unsigned SCALARs, not {acc.get('type')!r} of "
                       f"componentType {acc.get('componentType')!r}")
    idx = read_accessor(doc, buffers, index, what).astype(np.int64).reshape(-1)
    if len(idx) % 3:
        raise RigError(f"accessor {index} ({what}) holds {len(idx)} indices, not a whole number of triangles")
    if idx.max() >= count:
        raise RigError(f"accessor {index} ({what}) uses vertex {int(idx.max())}; the primitive has {count}")
    return idx.reshape(-1, 3)


def load_motion(path: str | Path) -> np.ndarray:
    """Frames (T, V, 3) float32 of absolute positions from a .npy or a .pc2 (neither says its fps).

    RigError for a file that cannot be read, that is not (T, V, 3) numbers, or that holds NaN or infinite
    positions (the file and the first such frame named).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if not path.is_file():
        raise RigError(f"motion file {path} not found; give a .npy (frames, vertices, 3) or a .pc2")
    if suffix == ".npy":
        frames = read_npy(path, RigError, "motion file", mmap=True)
        if not isinstance(frames, np.ndarray) or frames.dtype.kind not in "fiu" or frames.ndim != 3 \
                or frames.shape[2] != 3:
            raise RigError(f"motion file {path} holds {getattr(frames, 'dtype', 'no')} array of shape "
                           f"{getattr(frames, 'shape', '?')}; a motion is (frames, vertices, 3) positions")
        frames = np.asarray(frames, dtype=np.float32)
    elif suffix == ".pc2":
        try:
            frames = read_pc2(path)[0]
        except OutputError as exc:
            raise RigError(str(exc)) from None
    else:
        raise RigError(f"a motion is a .npy or a .pc2 file, not {suffix or 'a file without a suffix'} ({path})")
    bad = first_nonfinite_frame(frames)
    if bad is not None:
        raise RigError(f"motion file {path}: frame {bad} holds NaN or infinite positions; nothing was solved")
    return frames

"""Binary glTF 2.0 (.glb): the mesh, K morph targets and their weights animation.

What the file holds (one scene, one node, one mesh, one primitive):

* the rest mesh with **exactly the input's vertices in their order** (no splitting, no welding):
  ``POSITION`` (float32 VEC3, with the min/max the spec requires), optional ``NORMAL`` (area-weighted
  vertex normals of the rest mesh; a vertex in no face gets +Z) and triangle ``indices`` (uint32);
* K morph targets, each a ``POSITION`` delta (compact.py's basis shapes), named
  ``ScanTalk_B00`` … in ``mesh.extras.targetNames`` (Blender's importer names shape keys from it),
  then, when compact.py's offset shape is not zero, one more, ``ScanTalk_Offset``;
* one animation whose LINEAR sampler keys all the weights at time ``i / fps`` for output frame i
  (every weight in [0, 1]; the offset's is 1 at every frame), so a glTF player shows frame i as
  ``rest + Σ_k w[i, k] · target_k`` — the engine's output to within compact.py's error. The mesh's
  default ``weights`` are all 0: without the animation it shows the rest mesh.

The coordinates are the input's own (glTF calls its units metres with +Y up; a mesh stored otherwise
shows as it is stored). The audio is not embedded (glTF has no audio in its core spec): play the
speech file from time 0. Written with the standard library (struct, json) and numpy — no new
dependency — and atomically (formats.atomic.atomic_write). The container: a 12-byte header
``b"glTF", 2, total length``, a JSON chunk padded with spaces, a BIN chunk padded with zeros, each
chunk 4-byte aligned.
"""

from __future__ import annotations

import json
import os
import struct
from pathlib import Path

import numpy as np

from ..motion.compact import Compact
from .atomic import atomic_write

GLB_MAGIC = 0x46546C67  # "glTF"
CHUNK_JSON = 0x4E4F534A  # "JSON"
CHUNK_BIN = 0x004E4942  # "BIN\0"
FLOAT, UINT32 = 5126, 5125
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
TRIANGLES = 4


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(V, 3) float32 unit normals, area-weighted; +Z for a vertex in no (non-degenerate) face."""
    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.int64)
    face_n = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])  # length = 2 × area
    n = np.zeros_like(v)
    for c in range(3):
        np.add.at(n, t[:, c], face_n)
    length = np.linalg.norm(n, axis=1)
    ok = length > 1e-30
    n[ok] /= length[ok, None]
    n[~ok] = (0.0, 0.0, 1.0)
    return n.astype(np.float32)


class _Builder:
    """Collects binary blobs as bufferViews + accessors (one view each, 4-byte aligned)."""

    def __init__(self) -> None:
        self.blobs: list[bytes] = []
        self.offset = 0
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def add(self, data: np.ndarray, component: int, kind: str, target: int | None = None,
            min_max: bool = False) -> int:
        raw = np.ascontiguousarray(data).tobytes()
        view: dict = {"buffer": 0, "byteOffset": self.offset, "byteLength": len(raw)}
        if target is not None:
            view["target"] = target
        self.views.append(view)
        pad = (-len(raw)) % 4
        self.blobs.append(raw + b"\0" * pad)
        self.offset += len(raw) + pad
        count = data.shape[0]  # vectors: rows; scalars: 1-D arrays
        acc: dict = {"bufferView": len(self.views) - 1, "componentType": component, "count": int(count), "type": kind}
        if min_max:
            flat = data.reshape(int(count), -1)
            acc["min"] = [float(x) for x in flat.min(axis=0)]
            acc["max"] = [float(x) for x in flat.max(axis=0)]
        self.accessors.append(acc)
        return len(self.accessors) - 1


def glb_bytes(vertices: np.ndarray, triangles: np.ndarray, result: Compact, fps: float,
              normals: bool = True, name: str = "ScanTalk") -> bytes:
    """The .glb file as bytes; see the module docstring. vertices (V, 3), triangles (F, 3) int."""
    if result.basis.shape[1:] != np.shape(vertices):
        raise ValueError(f"the basis is for {result.basis.shape[1]} vertices, the mesh has {len(vertices)}")
    names, shapes, weights = result.keys()
    return morph_glb_bytes(vertices, triangles, names, shapes, weights, fps, normals=normals, name=name)


def morph_glb_bytes(vertices: np.ndarray, triangles: np.ndarray, names: list[str], shapes: np.ndarray,
                    weights: np.ndarray, fps: float, normals: bool = True, name: str = "ScanTalk") -> bytes:
    """A .glb of the mesh with K named morph targets `shapes` (K, V, 3) and their weights (T, K) animated.

    The compact output's writer (glb_bytes) and the rig solve's (a rig's own keys, solve/exports.py) share it.
    """
    verts = np.ascontiguousarray(vertices, dtype="<f4")
    tris = np.asarray(triangles)
    if verts.ndim != 2 or verts.shape[1] != 3 or len(verts) < 1:
        raise ValueError(f"vertices must be a (V, 3) array, got shape {verts.shape}")
    if tris.ndim != 2 or tris.shape[1] != 3 or len(tris) < 1:
        raise ValueError(f"triangles must be a non-empty (F, 3) array, got shape {tris.shape}")
    if tris.min() < 0 or tris.max() >= len(verts):
        raise ValueError(f"triangles index outside 0..{len(verts) - 1}")
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps!r}")
    k, n_frames = len(names), weights.shape[0]

    b = _Builder()
    attributes = {"POSITION": b.add(verts, FLOAT, "VEC3", ARRAY_BUFFER, min_max=True)}
    if normals:
        attributes["NORMAL"] = b.add(vertex_normals(verts, tris), FLOAT, "VEC3", ARRAY_BUFFER)
    primitive: dict = {"attributes": attributes, "mode": TRIANGLES,
                       "indices": b.add(tris.astype("<u4").reshape(-1), UINT32, "SCALAR", ELEMENT_ARRAY_BUFFER)}
    mesh: dict = {"name": name, "primitives": [primitive]}
    doc: dict = {
        "asset": {"version": "2.0", "generator": "ScanTalk for Blender"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"name": name, "mesh": 0}],
        "meshes": [mesh],
    }
    if k:
        primitive["targets"] = [
            {"POSITION": b.add(np.ascontiguousarray(shapes[i], dtype="<f4"), FLOAT, "VEC3", ARRAY_BUFFER,
                               min_max=True)}
            for i in range(k)
        ]
        mesh["weights"] = [0.0] * k
        mesh["extras"] = {"targetNames": list(names)}
    if k and n_frames:  # no frames: a rig at rest, its targets without an animation (autorig/rigfiles.py)
        times = (np.arange(n_frames, dtype=np.float64) / float(fps)).astype("<f4")
        t_in = b.add(times, FLOAT, "SCALAR", min_max=True)
        w_out = b.add(np.ascontiguousarray(weights, dtype="<f4").reshape(-1), FLOAT, "SCALAR")
        doc["animations"] = [{
            "name": f"{name}_speech",
            "samplers": [{"input": t_in, "output": w_out, "interpolation": "LINEAR"}],
            "channels": [{"sampler": 0, "target": {"node": 0, "path": "weights"}}],
        }]
    doc["accessors"] = b.accessors
    doc["bufferViews"] = b.views
    binary = b"".join(b.blobs)
    doc["buffers"] = [{"byteLength": len(binary)}]
    return glb_container(doc, binary)


def glb_container(doc: dict, binary: bytes) -> bytes:
    """The GLB container around a document and its one BIN buffer (each chunk padded to 4 bytes)."""
    binary = binary + b"\0" * ((-len(binary)) % 4)
    text = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    text += b" " * ((-len(text)) % 4)
    total = 12 + 8 + len(text) + 8 + len(binary)
    return b"".join([
        struct.pack("<III", GLB_MAGIC, 2, total),
        struct.pack("<II", len(text), CHUNK_JSON), text,
        struct.pack("<II", len(binary), CHUNK_BIN), binary,
    ])


def write_glb(path: str | os.PathLike[str], vertices: np.ndarray, triangles: np.ndarray, result: Compact,
              fps: float, normals: bool = True) -> Path:
    """Write `glb_bytes(...)` to `path` atomically; returns the path (OutputError if it cannot)."""
    data = glb_bytes(vertices, triangles, result, fps, normals=normals, name=Path(path).stem or "ScanTalk")
    return atomic_write(Path(path), lambda fh: fh.write(data))


# ----------------------------------------------------------------------------- a turning node (the head)


def quaternions_xyzw(rotations: np.ndarray) -> np.ndarray:
    """(T, 4) unit quaternions (x, y, z, w: glTF's order) of rotation matrices (T, 3, 3), each on the side of
    the one before (q and -q are the same turn; LINEAR playback then takes the short way)."""
    r = np.asarray(rotations, dtype=np.float64)
    w = np.sqrt(np.maximum(0.0, 1.0 + r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2])) / 2
    x = np.sqrt(np.maximum(0.0, 1.0 + r[:, 0, 0] - r[:, 1, 1] - r[:, 2, 2])) / 2
    y = np.sqrt(np.maximum(0.0, 1.0 - r[:, 0, 0] + r[:, 1, 1] - r[:, 2, 2])) / 2
    z = np.sqrt(np.maximum(0.0, 1.0 - r[:, 0, 0] - r[:, 1, 1] + r[:, 2, 2])) / 2
    x = np.copysign(x, r[:, 2, 1] - r[:, 1, 2])
    y = np.copysign(y, r[:, 0, 2] - r[:, 2, 0])
    z = np.copysign(z, r[:, 1, 0] - r[:, 0, 1])
    q = np.stack([x, y, z, w], axis=1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    for i in range(1, len(q)):
        if np.dot(q[i], q[i - 1]) < 0:
            q[i] = -q[i]
    return q


def split_glb(data: bytes) -> tuple[dict, bytes]:
    """(JSON document, BIN chunk) of a .glb this module wrote (glb_container's layout)."""
    json_len, _ = struct.unpack_from("<II", data, 12)
    doc = json.loads(data[20:20 + json_len])
    offset = 20 + json_len
    bin_len = struct.unpack_from("<I", data, offset)[0] if offset + 8 <= len(data) else 0
    return doc, data[offset + 8:offset + 8 + bin_len]


def with_turning_mesh(data: bytes, pivot: np.ndarray, quaternions: np.ndarray, name: str = "ScanTalk_head") -> bytes:
    """A .glb (as glb_container writes it) whose animated mesh turns by `quaternions` (T, 4 xyzw, one per key
    time of its last animation) about `pivot` (3,), in each mesh node's own coordinates.

    The nodes turned are those whose morph weights the last animation plays (the rig's head); other meshes of
    the scene (a body) stay. Each such node N keeps its name, transform and children; its mesh (with its morph weights)
    moves down to a new child chain N -> `name` (translation = pivot, the animated rotation) ->
    `name`_offset (translation = -pivot) -> N's mesh node. So the mesh turns about the pivot and nothing
    else in the scene moves; the weights channels follow the mesh to its new node. The rotation is a
    channel of the last animation (the speech's), on its key times."""
    doc, binary = split_glb(data)
    anims = doc.get("animations") or []
    if not anims:
        raise ValueError("the .glb has no animation whose key times the head's rotation could share")
    anim = anims[-1]
    times = anim["samplers"][0]["input"]
    q = np.ascontiguousarray(quaternions, dtype="<f4")
    if q.ndim != 2 or q.shape[1] != 4 or q.shape[0] != doc["accessors"][times]["count"]:
        raise ValueError(f"one quaternion per key time is needed ({doc['accessors'][times]['count']}), got {q.shape}")
    raw = q.tobytes()
    base = len(binary) + (-len(binary)) % 4
    binary = binary + b"\0" * (base - len(binary)) + raw
    doc.setdefault("bufferViews", []).append({"buffer": 0, "byteOffset": base, "byteLength": len(raw)})
    doc["accessors"].append({"bufferView": len(doc["bufferViews"]) - 1, "componentType": FLOAT,
                             "count": int(len(q)), "type": "VEC4"})
    output = len(doc["accessors"]) - 1
    anim["samplers"].append({"input": times, "output": output, "interpolation": "LINEAR"})
    sampler = len(anim["samplers"]) - 1
    nodes = doc["nodes"]
    p = [float(v) for v in np.asarray(pivot, dtype=np.float64)]
    played = {ch["target"].get("node") for ch in anim["channels"] if ch["target"]["path"] == "weights"}
    for i in [i for i, node in enumerate(nodes) if "mesh" in node and i in played]:
        node = nodes[i]
        held = {k: node.pop(k) for k in ("mesh", "weights", "skin") if k in node}
        mesh_node = len(nodes)
        nodes.append({"name": f"{node.get('name', 'mesh')}_mesh", **held})
        nodes.append({"name": f"{name}_offset", "translation": [-v for v in p], "children": [mesh_node]})
        nodes.append({"name": name, "translation": p, "rotation": [float(v) for v in q[0]],
                      "children": [mesh_node + 1]})
        node["children"] = [*node.get("children", []), mesh_node + 2]
        for a in anims:
            for ch in a["channels"]:
                if ch["target"].get("node") == i and ch["target"]["path"] == "weights":
                    ch["target"]["node"] = mesh_node
        anim["channels"].append({"sampler": sampler, "target": {"node": mesh_node + 2, "path": "rotation"}})
    doc["buffers"] = [{"byteLength": len(binary)}]
    return glb_container(doc, binary)

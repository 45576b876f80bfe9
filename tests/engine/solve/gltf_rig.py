"""A small valid glTF rig made in the test (a tetrahedron-ish patch with two morph targets), as .glb bytes or as
its (document, binary) parts, for the tests that break it on purpose."""

from __future__ import annotations

import json
import struct

import numpy as np

from scantalk_addon.formats.gltf import glb_container, morph_glb_bytes

VERTICES = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0]], dtype=np.float32) * 0.05
TRIANGLES = np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 4]])
SHAPES = np.stack([np.eye(5, 3, dtype=np.float32) * 0.01, np.ones((5, 3), dtype=np.float32) * 0.002])
NAMES = ["jawOpen", "mouthClose"]


def rig_glb() -> bytes:
    weights = np.array([[0.0, 0.0], [0.5, 0.2], [1.0, 0.0]], dtype=np.float32)
    return morph_glb_bytes(VERTICES, TRIANGLES, NAMES, SHAPES, weights, 30.0, normals=False)


def split_glb(data: bytes) -> tuple[dict, bytes]:
    """(JSON document, BIN chunk) of a .glb written by glb_container."""
    json_len = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20:20 + json_len])
    bin_len = struct.unpack_from("<I", data, 20 + json_len)[0]
    return doc, data[28 + json_len:28 + json_len + bin_len]


def join_glb(doc: dict, binary: bytes) -> bytes:
    return glb_container(doc, binary)

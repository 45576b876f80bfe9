"""Every structural fault of a .glb / .gltf rig is one RigError naming the accessor (or the part) and the
fault, never numpy's frombuffer traceback (issue 24 part 4). Each case breaks one thing of a valid rig."""

from __future__ import annotations

import base64
import json

import numpy as np
import pytest
from gltf_rig import NAMES, VERTICES, join_glb, rig_glb, split_glb

from scantalk_addon.errors import RigError
from scantalk_addon.solve.rigfile import load_rig


def _acc(i, **kw):
    def f(doc, binary):
        doc["accessors"][i].update(kw)
        return doc, binary
    return f


def _view(i, **kw):
    def f(doc, binary):
        doc["bufferViews"][i].update(kw)
        return doc, binary
    return f


def _drop(i, key):
    def f(doc, binary):
        doc["accessors"][i].pop(key)
        return doc, binary
    return f


def _sparse(indices, count=2, index_type=5125):
    """Accessor 2 (target 0) with a sparse part whose indices are `indices`, appended to the buffer."""
    def f(doc, binary):
        idx = np.asarray(indices, dtype={5121: "<u1", 5123: "<u2"}.get(index_type, "<u4")).tobytes()
        idx += b"\0" * ((-len(idx)) % 4)
        vals = np.ones((count, 3), dtype="<f4").tobytes()
        start = len(binary)
        doc["bufferViews"] += [{"buffer": 0, "byteOffset": start, "byteLength": len(idx)},
                               {"buffer": 0, "byteOffset": start + len(idx), "byteLength": len(vals)}]
        n = len(doc["bufferViews"])
        doc["accessors"][2]["sparse"] = {"count": count,
                                         "indices": {"bufferView": n - 2, "componentType": index_type},
                                         "values": {"bufferView": n - 1}}
        binary = binary + idx + vals
        doc["buffers"][0]["byteLength"] = len(binary)
        return doc, binary
    return f


CASES = {
    "accessor past its view": (_acc(2, byteOffset=48), ["accessor 2", "bufferView 2"]),
    "count past its view": (_acc(0, count=50), ["accessor 0", "50 values"]),
    "huge count": (_acc(2, count=2**40), ["accessor 2"]),
    "negative count": (_acc(2, count=-3), ["accessor 2", "count -3"]),
    "zero count": (_acc(0, count=0), ["accessor 0", "count 0"]),
    "count not a number": (_acc(0, count="5"), ["accessor 0", "count '5'"]),
    "odd stride": (_view(2, byteStride=13), ["bufferView 2", "byteStride 13"]),
    "stride too small": (_view(2, byteStride=8), ["accessor 2", "byteStride 8"]),
    "view past its buffer": (_view(3, byteLength=4000), ["accessor 3", "bufferView 3", "buffer 0"]),
    "negative view offset": (_view(0, byteOffset=-12), ["accessor 0", "byteOffset -12"]),
    "missing buffer": (_view(2, buffer=3), ["accessor 2", "buffer 3"]),
    "missing bufferView": (_acc(2, bufferView=42), ["accessor 2", "bufferView 42"]),
    "bad componentType": (_acc(2, componentType=5130), ["accessor 2", "componentType 5130"]),
    "bad type": (_acc(2, type="VEC7"), ["accessor 2", "VEC7"]),
    "position not VEC3": (_acc(0, type="VEC2"), ["accessor 0", "VEC2"]),
    "unaligned accessor offset": (_acc(2, byteOffset=2), ["accessor 2", "byteOffset 2"]),
    "indices not integers": (_acc(1, componentType=5126), ["accessor 1", "indices"]),
    "index past the vertices": (lambda d, b: (d, b[:60] + np.full(12, 99, "<u4").tobytes() + b[108:]),
                                ["accessor 1", "vertex 99"]),
    "indices not triangles": (_acc(1, count=11), ["accessor 1", "11 indices"]),
    "target of another vertex count": (_acc(3, count=4), ["accessor 3", "4 offsets for 5 vertices"]),
    "missing accessor": (lambda d, b: (d | {"accessors": d["accessors"][:2]}, b), ["accessor 2", "2 accessors"]),
    "sparse index out of range": (_sparse([1, 7]), ["accessor 2", "sparse index 7"]),
    "sparse count above count": (_sparse([0, 1, 2, 3, 4, 0], count=6), ["accessor 2", "sparse count 6"]),
    "sparse index type": (_sparse([1, 2], index_type=5126), ["accessor 2", "sparse indices", "5126"]),
    "NaN position": (lambda d, b: (d, np.full(3, np.nan, "<f4").tobytes() + b[12:]), ["accessor 0", "NaN"]),
    "normalized positions": (_acc(0, normalized=True), ["accessor 0", "normalised"]),
    "buffer shorter than declared": (lambda d, b: (d | {"buffers": [{"byteLength": len(b) + 400}]}, b),
                                     ["buffer 0", "truncated"]),
    "no buffers list": (lambda d, b: (d | {"buffers": {"0": 1}}, b), ["buffers"]),
    "primitive without attributes": (lambda d, b: (d | {"meshes": [{"primitives": [{"targets": [{}]}]}]}, b),
                                     ["primitive 0", "attributes"]),
    "mesh not an object": (lambda d, b: (d | {"meshes": [3]}, b), ["meshes"]),
}


@pytest.mark.parametrize("case", CASES, ids=list(CASES))
def test_a_broken_glb_rig_is_one_rig_error_naming_the_accessor_and_the_fault(case, tmp_path) -> None:
    mutate, words = CASES[case]
    doc, binary = mutate(*split_glb(rig_glb()))
    path = tmp_path / "rig.glb"
    path.write_bytes(join_glb(doc, binary))
    with pytest.raises(RigError) as err:
        load_rig(path)
    for word in words:
        assert word in str(err.value), str(err.value)
    assert str(path) in str(err.value)


def test_the_valid_rig_these_cases_break_loads(tmp_path) -> None:
    path = tmp_path / "rig.glb"
    path.write_bytes(rig_glb())
    rig = load_rig(path)
    assert rig.rig.names == tuple(NAMES) and np.allclose(rig.rig.neutral, VERTICES)


def test_a_sparse_target_within_range_is_substituted(tmp_path) -> None:
    doc, binary = _sparse([1, 3])(*split_glb(rig_glb()))
    path = tmp_path / "rig.glb"
    path.write_bytes(join_glb(doc, binary))
    deltas = load_rig(path).rig.deltas
    assert np.allclose(deltas[0, [1, 3]], 1.0)


CONTAINER = {
    "truncated file": (lambda g: g[:-40], ["header declares", "truncated"]),
    "truncated BIN chunk": (lambda g: g[:8] + (len(g) - 40).to_bytes(4, "little") + g[12:-40], ["BIN chunk", "truncated"]),
    "truncated JSON chunk": (lambda g: g[:60], ["truncated"]),
    "shorter than the header": (lambda g: g[:14], ["20-byte header"]),
    "bad JSON": (lambda g: g[:20] + b"}" + g[21:], ["JSON does not parse"]),
    "JSON not an object": (lambda g: g[:20] + b"[" + b" " * (int.from_bytes(g[12:16], "little") - 2) + b"]"
                           + g[20 + int.from_bytes(g[12:16], "little"):], ["not an object"]),
    "version 1": (lambda g: g[:4] + (1).to_bytes(4, "little") + g[8:], ["version 1"]),
    "first chunk not JSON": (lambda g: g[:16] + b"BIN\0" + g[20:], ["not JSON"]),
    "deeply nested JSON": (lambda g: join_glb({"a": 0}, b"")[:12] + len(b"[" * 100000).to_bytes(4, "little")
                           + b"JSON" + b"[" * 100000, ["JSON does not parse"]),
}


@pytest.mark.parametrize("case", CONTAINER, ids=list(CONTAINER))
def test_a_broken_glb_container_is_one_rig_error_naming_the_fault(case, tmp_path) -> None:
    cut, words = CONTAINER[case]
    data = cut(rig_glb())
    if case == "deeply nested JSON":
        data = data[:8] + len(data).to_bytes(4, "little") + data[12:]
    path = tmp_path / "rig.glb"
    path.write_bytes(data)
    with pytest.raises(RigError) as err:
        load_rig(path)
    for word in words:
        assert word in str(err.value), str(err.value)


def _gltf(tmp_path, uri: str | None, doc_change=None) -> object:
    doc, binary = split_glb(rig_glb())
    if uri == "data":
        doc["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(binary).decode()
    elif uri is not None:
        doc["buffers"][0]["uri"] = uri
    if doc_change:
        doc_change(doc)
    path = tmp_path / "rig.gltf"
    path.write_text(json.dumps(doc))
    return path


def test_a_gltf_with_its_buffer_inline_loads(tmp_path) -> None:
    assert load_rig(_gltf(tmp_path, "data")).rig.names == tuple(NAMES)


@pytest.mark.parametrize("uri, words", [
    (None, ["buffer 0 has no data"]),
    ("missing.bin", ["buffer 0", "missing.bin", "keep the .bin beside it"]),
    ("data:application/octet-stream;base64,@@@@", ["buffer 0", "base64"]),
    ("data:text/plain,hello", ["buffer 0", "not base64"]),
])
def test_a_gltf_whose_buffer_cannot_be_had_is_one_rig_error(tmp_path, uri, words) -> None:
    with pytest.raises(RigError) as err:
        load_rig(_gltf(tmp_path, uri))
    for word in words:
        assert word in str(err.value), str(err.value)


def test_a_gltf_with_bad_json_is_one_rig_error(tmp_path) -> None:
    path = tmp_path / "rig.gltf"
    path.write_bytes(b'{"accessors": [1, 2,')
    with pytest.raises(RigError, match="JSON does not parse"):
        load_rig(path)

"""Property-based tests of every reader of outside files (issue 24 part 4): start from a valid file made here,
then truncate it, flip bits, write huge counts or odd numbers into it, or give its fields the wrong types. Each
reader must either read the result or raise its own error class (errors.py's) — never another exception, never
a MemoryError from a size the file only claims, never a hang.

How it is kept deterministic and inside its budget: `derandomize=True` (the same examples on every run and
machine), `deadline=None` (no timing is ever asserted), a fixed `max_examples` per reader, no example database.
Two guards turn the failures a fuzzer is for into test failures instead of a stuck or swapped CI machine:
an address-space cap of the process's size + 1 GiB while a reader runs (a claimed count of 10^12 vertices
must be refused from the file's size, not allocated) and a 60 s alarm per example (a hang, not a timing).
"""

from __future__ import annotations

import contextlib
import json
import pickle
import re
import resource
import signal
import struct
import sys
import wave
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import scipy.io
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from scantalk_addon.align.alignment import read_alignment
from scantalk_addon.audio.waveform import load_audio, read_wav
from scantalk_addon.batch.manifest import ManifestError, read_manifest
from scantalk_addon.errors import (AlignmentError, AudioError, DataError, LivelinessError, MeshError, OutputError,
                                   RegionError, RigError)
from scantalk_addon.formats.frames import read_pc2, write_pc2
from scantalk_addon.live.options import load_followed
from scantalk_addon.mesh.meshio import load_mesh
from scantalk_addon.mesh.region import load_region
from scantalk_addon.solve.exports import _animated_copy
from scantalk_addon.solve.rigfile import load_motion, load_rig
from scantalk_addon.train.data import read_motion, read_templates_pkl, vertex_indices

sys.path.insert(0, str(Path(__file__).resolve().parent / "solve"))
from gltf_rig import rig_glb, split_glb  # noqa: E402

FUZZ = settings(derandomize=True, deadline=None, database=None, max_examples=100,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                       HealthCheck.data_too_large])
MANY = settings(FUZZ, max_examples=200)

# ------------------------------------------------------------------------------ valid files made here

V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, 0, 1]], dtype=np.float64) * 0.05
F = np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 4], [1, 3, 5]])


def ply_binary() -> bytes:
    head = ["ply", "format binary_little_endian 1.0", f"element vertex {len(V)}", "property float x",
            "property float y", "property float z", f"element face {len(F)}", "property list uchar int vertex_indices",
            "end_header"]
    body = V.astype("<f4").tobytes() + b"".join(b"\x03" + row.astype("<i4").tobytes() for row in F)
    return ("\n".join(head) + "\n").encode() + body


def ply_ascii() -> bytes:
    head = ["ply", "format ascii 1.0", f"element vertex {len(V)}", "property float x", "property float y",
            "property float z", f"element face {len(F)}", "property list uchar int vertex_indices", "end_header"]
    rows = [" ".join(f"{x:g}" for x in v) for v in V] + ["3 " + " ".join(map(str, f)) for f in F]
    return ("\n".join(head + rows) + "\n").encode()


def obj_text() -> bytes:
    return ("\n".join([f"v {x:g} {y:g} {z:g}" for x, y, z in V] + ["vt 0.5 0.5"]
                      + [f"f {a + 1}/1 {b + 1}/1 {c + 1}/1" for a, b, c in F]) + "\n").encode()


def off_text() -> bytes:
    return ("\n".join(["OFF", f"{len(V)} {len(F)} 0"] + [f"{x:g} {y:g} {z:g}" for x, y, z in V]
                      + [f"3 {a} {b} {c}" for a, b, c in F]) + "\n").encode()


def wav_pcm16(path: Path) -> bytes:
    t = np.arange(800) / 16000
    with wave.open(str(path), "wb") as w:
        w.setnchannels(2)
        w.setsampwidth(2)
        w.setframerate(16000)
        w.writeframes((np.stack([np.sin(2 * np.pi * 220 * t)] * 2, axis=1) * 2e4).astype("<i2").tobytes())
    return path.read_bytes()


def wav_float(path: Path) -> bytes:
    scipy.io.wavfile.write(path, 22050, (np.sin(np.arange(1100) / 7.0) * 0.5).astype(np.float32))
    return path.read_bytes()


def npy_bytes(arr: np.ndarray, path: Path) -> bytes:
    np.save(path, arr)
    return path.read_bytes()


def motion() -> np.ndarray:
    return (V[None] + np.linspace(0, 0.01, 4)[:, None, None]).astype(np.float32)


# ------------------------------------------------------------------------------ how files are broken

#: Little-endian words that make a count, a size or a value absurd, or a float NaN / infinite.
HUGE = [b"\xff\xff\xff\xff", b"\xff\xff\xff\x7f", b"\x00\x00\x00\x80", b"\x00\x00\x80\x7f", b"\x00\x00\xc0\x7f",
        b"\x00\xca\x9a\x3b", b"\xff\xff\xff\xff\xff\xff\xff\x7f"]
#: Text put in place of a number of a text format.
ODD_NUMBERS = ["99999999999", "4294967296", "-1", "-99999999999", "0", "nan", "inf", "-inf", "1e400", "x", "",
               "1.5", "0x10", "１"]
NUMBER = re.compile(rb"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?")


@st.composite
def corrupted(draw, data: bytes, text: bool = False) -> bytes:
    """`data` truncated, with bits flipped, bytes overwritten, a huge word written in, or (text) a number replaced."""
    kinds = ["truncate", "flip", "overwrite", "huge", "duplicate"] + (["number", "number", "number"] if text else [])
    kind = draw(st.sampled_from(kinds))
    buf = bytearray(data)
    if kind == "truncate":
        return bytes(buf[:draw(st.integers(0, max(len(buf) - 1, 0)))])
    if kind == "flip":
        for _ in range(draw(st.integers(1, 8))):
            i = draw(st.integers(0, len(buf) - 1))
            buf[i] ^= 1 << draw(st.integers(0, 7))
        return bytes(buf)
    if kind == "overwrite":
        i = draw(st.integers(0, len(buf) - 1))
        new = draw(st.binary(min_size=1, max_size=16))
        buf[i:i + len(new)] = new
        return bytes(buf)
    if kind == "huge":
        i = draw(st.integers(0, max(len(buf) - 4, 0)))
        word = draw(st.sampled_from(HUGE))
        buf[i:i + len(word)] = word
        return bytes(buf)
    if kind == "duplicate":  # a block repeated: lengths and offsets no longer agree
        i = draw(st.integers(0, len(buf) - 1))
        j = draw(st.integers(i, min(len(buf), i + 64)))
        return bytes(buf[:j] + buf[i:j] + buf[j:])
    spans = [m.span() for m in NUMBER.finditer(data)]
    if not spans:
        return data
    a, b = draw(st.sampled_from(spans))
    return data[:a] + draw(st.sampled_from(ODD_NUMBERS)).encode() + data[b:]


JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.sampled_from([0, 1, -1, 3, 2**31, 2**40, -2**40, 10**30, 0.5, 1e308, -0.0])
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=8),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=6), children, max_size=4),
    max_leaves=8)


def _paths(obj: object, here: tuple = ()) -> list[tuple]:
    out = [here]
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += _paths(v, here + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out += _paths(v, here + (i,))
    return out


@st.composite
def retyped(draw, doc: object) -> object:
    """`doc` (parsed JSON) with one value anywhere in it replaced by a JSON value of any type, or deleted."""
    doc = json.loads(json.dumps(doc))
    path = draw(st.sampled_from(_paths(doc)))
    if not path:
        return draw(JSON_VALUES)
    parent = doc
    for key in path[:-1]:
        parent = parent[key]
    if draw(st.booleans()) and isinstance(parent, dict):
        del parent[path[-1]]
    else:
        parent[path[-1]] = draw(JSON_VALUES)
    return doc


# ------------------------------------------------------------------------------ the guards


@contextlib.contextmanager
def guarded(seconds: int = 60, headroom: int = 1 << 30):
    """A reader's run, with its address space capped at the process's size + `headroom` and an alarm."""
    with open("/proc/self/statm") as fh:
        size = int(fh.read().split()[0]) * resource.getpagesize()
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    cap = size + headroom if hard == resource.RLIM_INFINITY else min(size + headroom, hard)

    def alarm(_signum, _frame):
        raise TimeoutError(f"the reader ran past {seconds} s: a hang")

    old = signal.signal(signal.SIGALRM, alarm)
    resource.setrlimit(resource.RLIMIT_AS, (cap, hard))
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))
        signal.signal(signal.SIGALRM, old)


def reads_or_refuses(read, path: Path, data: bytes, error: type[Exception]) -> None:
    """Write `data` at `path`; `read(path)` must return or raise `error` (and nothing else)."""
    path.write_bytes(data)
    try:
        with guarded():
            read(path)
    except error:
        pass


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


# ------------------------------------------------------------------------------ meshes


@pytest.mark.parametrize("suffix, make", [(".ply", ply_binary), (".ply", ply_ascii), (".obj", obj_text),
                                          (".off", off_text)], ids=["ply-binary", "ply-ascii", "obj", "off"])
def test_the_valid_meshes_read(work, suffix, make):
    (work / f"ok{suffix}").write_bytes(make())
    assert load_mesh(work / f"ok{suffix}").vertices.shape == V.shape


@MANY
@given(data=st.data())
def test_a_broken_ply_is_read_or_a_mesh_error(work, data):
    base = data.draw(st.sampled_from([ply_binary(), ply_ascii()]))
    reads_or_refuses(load_mesh, work / "m.ply", data.draw(corrupted(base, text=b"ascii" in base)), MeshError)


@FUZZ
@given(blob=corrupted(obj_text(), text=True))
def test_a_broken_obj_is_read_or_a_mesh_error(work, blob):
    reads_or_refuses(load_mesh, work / "m.obj", blob, MeshError)


@FUZZ
@given(blob=corrupted(off_text(), text=True))
def test_a_broken_off_is_read_or_a_mesh_error(work, blob):
    reads_or_refuses(load_mesh, work / "m.off", blob, MeshError)


# ------------------------------------------------------------------------------ audio


def test_the_valid_wavs_read(work):
    wav_pcm16(work / "a.wav")
    wav_float(work / "b.wav")
    assert read_wav(work / "a.wav")[1].shape == (800, 2)
    assert load_audio(work / "b.wav").dtype == np.float32


@MANY
@given(data=st.data())
def test_a_broken_wav_is_read_or_an_audio_error(work, data):
    base = data.draw(st.sampled_from(["pcm16", "float"]))
    valid = wav_pcm16(work / "valid.wav") if base == "pcm16" else wav_float(work / "valid.wav")
    blob = data.draw(corrupted(valid))
    reader = data.draw(st.sampled_from([read_wav, load_audio]))
    reads_or_refuses(reader, work / "a.wav", blob, AudioError)


# ------------------------------------------------------------------------------ point caches and arrays


@FUZZ
@given(data=st.data())
def test_a_broken_pc2_is_read_or_its_readers_error(work, data):
    write_pc2(work / "valid.pc2", motion())
    blob = data.draw(corrupted((work / "valid.pc2").read_bytes()))
    reader, error = data.draw(st.sampled_from([(read_pc2, OutputError), (load_motion, RigError),
                                               (read_motion, DataError)]))
    reads_or_refuses(reader, work / "m.pc2", blob, error)


def _npy_readers():
    n = len(V)
    return [(load_motion, RigError), (read_motion, DataError), (lambda p: load_region(p, n), RegionError),
            (lambda p: load_followed(p, n), LivelinessError), (lambda p: vertex_indices(p, "lip", n), DataError)]


@MANY
@given(data=st.data())
def test_a_broken_npy_is_read_or_its_readers_error(work, data):
    valid = data.draw(st.sampled_from([motion(), np.arange(4), np.linspace(0, 1, len(V)), np.ones(len(V), bool)]))
    blob = data.draw(corrupted(npy_bytes(valid, work / "valid.npy")))
    reader, error = data.draw(st.sampled_from(_npy_readers()))
    reads_or_refuses(reader, work / "a.npy", blob, error)


ARRAYS = hnp.arrays(
    dtype=st.sampled_from([np.bool_, np.int8, np.uint8, np.int64, np.uint64, np.float16, np.float32, np.float64,
                           np.complex64, np.dtype("U3"), np.dtype("S2"), np.dtype([("a", "<f4"), ("b", "<i2")])]),
    shape=hnp.array_shapes(min_dims=0, max_dims=4, min_side=0, max_side=7))


@MANY
@given(data=st.data())
def test_an_npy_of_any_dtype_and_shape_is_read_or_its_readers_error(work, data):
    arr = data.draw(ARRAYS)
    if arr.dtype.kind in "fc" and data.draw(st.booleans()):
        arr = arr.copy()
        arr.flat[:1] = data.draw(st.sampled_from([np.nan, np.inf, 1e300]))  # what float16/32 cannot hold, too
    reader, error = data.draw(st.sampled_from(_npy_readers()))
    reads_or_refuses(reader, work / "a.npy", npy_bytes(arr, work / "typed.npy"), error)


def rig_npz(path: Path, **change) -> bytes:
    arrays = dict(neutral=V.astype(np.float32), deltas=np.stack([V * 0.1, V * -0.2]).astype(np.float32),
                  names=np.array(["jawOpen", "mouthClose"]), triangles=F)
    arrays.update(change)
    np.savez(path, **arrays)
    return path.read_bytes()


def test_the_valid_npz_rig_reads(work):
    rig_npz(work / "ok.npz")
    assert load_rig(work / "ok.npz").rig.names == ("jawOpen", "mouthClose")


@FUZZ
@given(data=st.data())
def test_a_broken_npz_rig_is_read_or_a_rig_error(work, data):
    blob = data.draw(corrupted(rig_npz(work / "valid.npz")))
    reads_or_refuses(load_rig, work / "rig.npz", blob, RigError)


@FUZZ
@given(data=st.data())
def test_an_npz_rig_of_wrong_arrays_is_read_or_a_rig_error(work, data):
    key = data.draw(st.sampled_from(["neutral", "deltas", "names", "triangles", "poly_counts", "poly_indices"]))
    change = {key: data.draw(ARRAYS)}
    if key == "poly_counts":
        change["poly_indices"] = data.draw(ARRAYS)
    reads_or_refuses(load_rig, work / "rig.npz", rig_npz(work / "typed.npz", **change), RigError)


# ------------------------------------------------------------------------------ glTF


def _glb_from(doc: object, binary: bytes) -> bytes:
    text = json.dumps(doc).encode()
    text += b" " * ((-len(text)) % 4)
    return b"".join([struct.pack("<III", 0x46546C67, 2, 28 + len(text) + len(binary)),
                     struct.pack("<II", len(text), 0x4E4F534A), text,
                     struct.pack("<II", len(binary), 0x004E4942), binary])


def load_and_write_back(path: Path) -> None:
    """Read a rig .glb and, when it reads, write it back with a weights animation (what `solve -o x.glb` does with
    the very same document: it rewrites parts of the file the rig itself never reads)."""
    rig_file = load_rig(path)
    _animated_copy(rig_file.gltf, SimpleNamespace(weights=np.zeros((3, len(rig_file.rig.names))), fps=30.0))


@MANY
@given(blob=corrupted(rig_glb()))
def test_a_broken_glb_is_read_or_a_rig_error(work, blob):
    reads_or_refuses(load_and_write_back, work / "rig.glb", blob, RigError)


@MANY
@given(doc=retyped(split_glb(rig_glb())[0]))
def test_a_glb_with_wrong_types_in_its_json_is_read_or_a_rig_error(work, doc):
    reads_or_refuses(load_and_write_back, work / "rig.glb", _glb_from(doc, split_glb(rig_glb())[1]), RigError)


@FUZZ
@given(data=st.data())
def test_a_broken_gltf_with_an_inline_buffer_is_read_or_a_rig_error(work, data):
    import base64

    doc, binary = split_glb(rig_glb())
    doc["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(binary).decode()
    text = json.dumps(doc).encode()
    blob = data.draw(st.one_of(corrupted(text, text=True), retyped(doc).map(lambda d: json.dumps(d).encode())))
    reads_or_refuses(load_rig, work / "rig.gltf", blob, RigError)


# ------------------------------------------------------------------------------ training data


def templates_pkl(protocol: int) -> bytes:
    return pickle.dumps({"FaceTalk_170725_00137_TA": V, "FaceTalk_170728_03272_TA": V.astype(np.float32)},
                        protocol=protocol)


@MANY
@given(data=st.data())
def test_a_broken_templates_pkl_is_read_or_a_data_error(work, data):
    blob = data.draw(corrupted(templates_pkl(data.draw(st.sampled_from([0, 2, 4])))))
    reads_or_refuses(read_templates_pkl, work / "templates.pkl", blob, DataError)


def lips_mat(path: Path) -> bytes:
    scipy.io.savemat(path, {"lips_idx": np.arange(1, 5)[:, None]})
    return path.read_bytes()


@FUZZ
@given(data=st.data())
def test_a_broken_lips_mat_is_read_or_a_data_error(work, data):
    blob = data.draw(corrupted(lips_mat(work / "valid.mat")))
    reads_or_refuses(lambda p: vertex_indices(p, "lip", len(V)), work / "lips.mat", blob, DataError)


@FUZZ
@given(value=ARRAYS)
def test_a_lips_mat_of_any_array_is_read_or_a_data_error(work, value):
    if value.dtype.names:
        value = value["a"]
    scipy.io.savemat(work / "lips.mat", {"lips_idx": value})
    reads_or_refuses(lambda p: vertex_indices(p, "lip", len(V)), work / "lips.mat",
                     (work / "lips.mat").read_bytes(), DataError)


# ------------------------------------------------------------------------------ manifests and transforms

MANIFEST_CSV = b"mesh,audio,style,align,output,strength,id\nfaces/a.ply,a.wav,BIWI,auto,a.pc2,0.5,one\n" \
               b"# a comment\nb.ply,b.wav,,,,,two\n"
MANIFEST_JSONL = b'{"mesh": "a.ply", "audio": "a.wav", "strength": 1.5}\n{"mesh": "b.ply", "audio": "b.wav", ' \
                 b'"id": "x", "align": "t.json"}\n'


@MANY
@given(data=st.data())
def test_a_broken_manifest_is_read_or_a_manifest_error(work, data):
    suffix, base = data.draw(st.sampled_from([(".csv", MANIFEST_CSV), (".jsonl", MANIFEST_JSONL)]))
    reads_or_refuses(read_manifest, work / f"m{suffix}", data.draw(corrupted(base, text=True)), ManifestError)


@FUZZ
@given(rows=st.lists(retyped({"mesh": "a.ply", "audio": "a.wav", "style": "vocaset", "strength": 1.0,
                              "output": "o.npy", "id": "r"}), min_size=1, max_size=3))
def test_a_jsonl_manifest_of_wrong_types_is_read_or_a_manifest_error(work, rows):
    blob = "\n".join(json.dumps(r) for r in rows).encode()
    reads_or_refuses(read_manifest, work / "m.jsonl", blob, ManifestError)


T_JSON = {"matrix": [[0.001, 0, 0, 0.01], [0, 0.001, 0, -0.02], [0, 0, 0.001, 0.3], [0, 0, 0, 1]], "unit": "mm"}


def test_the_valid_alignment_reads(work):
    (work / "ok.json").write_text(json.dumps(T_JSON))
    assert read_alignment(work / "ok.json") is not None


@FUZZ
@given(blob=st.one_of(corrupted(json.dumps(T_JSON).encode(), text=True),
                      retyped(T_JSON).map(lambda d: json.dumps(d).encode())))
def test_a_broken_alignment_json_is_read_or_an_alignment_error(work, blob):
    reads_or_refuses(read_alignment, work / "T.json", blob, AlignmentError)

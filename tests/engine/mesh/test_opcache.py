"""On-disk operator cache: hits are exact, keys are sensitive, bad files and bad dirs never crash."""

from __future__ import annotations

import multiprocessing
import os
from pathlib import Path

import numpy as np
import pytest
import trimesh

from scantalk_addon.mesh import opcache
from scantalk_addon.mesh.geometry import Operators


@pytest.fixture(autouse=True)
def _private_cache(monkeypatch, tmp_path: Path) -> Path:
    """Never touch the real user cache: the default location goes to a temp dir."""
    root = tmp_path / "user-cache"
    monkeypatch.setenv("SCANTALK_CACHE_DIR", str(root))
    return root


def _mesh(subdivisions: int = 2) -> tuple[np.ndarray, np.ndarray]:
    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=0.1)
    return np.asarray(s.vertices), np.asarray(s.faces, dtype=np.int64)


def _assert_identical(a: Operators, b: Operators) -> None:
    for name in ("mass", "evals", "evecs"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y), name
    for name in ("grad_x", "grad_y"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape and x.dtype == y.dtype
        assert np.array_equal(x.indptr, y.indptr) and np.array_equal(x.indices, y.indices)
        assert np.array_equal(x.data, y.data), name


def _only_file(directory: Path) -> Path:
    files = sorted(directory.iterdir())
    assert len(files) == 1, files
    return files[0]


def test_second_call_is_a_hit_with_identical_arrays(tmp_path):
    v, f = _mesh()
    first, hit1 = opcache.load_or_compute(v, f, k=16, cache_dir=tmp_path)
    second, hit2 = opcache.load_or_compute(v, f, k=16, cache_dir=tmp_path)
    assert (hit1, hit2) == (False, True)
    _assert_identical(first, second)
    assert _only_file(tmp_path).name == opcache.cache_key(v, f, 16) + ".npz"


def test_a_hit_does_not_recompute(tmp_path, monkeypatch):
    v, f = _mesh()
    opcache.load_or_compute(v, f, k=8, cache_dir=tmp_path)

    def fail(*args, **kwargs):
        raise AssertionError("compute_operators called on a cache hit")

    monkeypatch.setattr(opcache, "compute_operators", fail)
    _, hit = opcache.load_or_compute(v, f, k=8, cache_dir=tmp_path)
    assert hit


def test_default_location_is_the_operator_cache_dir_under_scantalk_cache_dir(_private_cache):
    v, f = _mesh(1)
    _, hit = opcache.load_or_compute(v, f, k=8)
    assert not hit
    assert _only_file(_private_cache / "operators").suffix == ".npz"
    assert opcache.load_or_compute(v, f, k=8)[1]


def test_use_cache_false_neither_reads_nor_writes(tmp_path):
    v, f = _mesh(1)
    _, hit = opcache.load_or_compute(v, f, k=8, cache_dir=tmp_path, use_cache=False)
    assert not hit and not any(tmp_path.iterdir())
    opcache.load_or_compute(v, f, k=8, cache_dir=tmp_path)
    assert not opcache.load_or_compute(v, f, k=8, cache_dir=tmp_path, use_cache=False)[1]


def test_key_changes_when_one_vertex_moves_by_one_float32_ulp():
    v, f = _mesh()
    v32 = v.astype(np.float32)
    moved = v32.copy()
    moved[5, 1] = np.nextafter(moved[5, 1], np.float32(np.inf))
    assert opcache.cache_key(v32, f, 128) != opcache.cache_key(moved, f, 128)


def test_key_changes_with_k_faces_and_format_version(monkeypatch):
    v, f = _mesh()
    base = opcache.cache_key(v, f, 128)
    assert opcache.cache_key(v, f, 64) != base
    assert opcache.cache_key(v, f[:, [0, 2, 1]], 128) != base
    assert opcache.cache_key(v, f[:-1], 128) != base
    monkeypatch.setattr(opcache, "FORMAT_VERSION", opcache.FORMAT_VERSION + 1)
    assert opcache.cache_key(v, f, 128) != base


def test_key_is_the_same_for_inputs_that_round_to_the_same_float32():
    v, f = _mesh()
    v32 = v.astype(np.float32)
    nudged = v32.astype(np.float64) + np.spacing(v32).astype(np.float64) * 0.25
    key = opcache.cache_key(v32, f, 128)
    assert opcache.cache_key(nudged, f, 128) == key
    assert opcache.cache_key(v32.astype(">f4"), f.astype(np.int32), 128) == key  # endianness, int width
    assert len(key) == 64 and int(key, 16) >= 0


@pytest.mark.parametrize("damage", ["truncated", "garbage", "empty", "wrong-key", "wrong-shape"])
def test_bad_cache_file_is_a_miss_and_gets_rewritten(tmp_path, damage):
    v, f = _mesh()
    good, _ = opcache.load_or_compute(v, f, k=16, cache_dir=tmp_path)
    path = _only_file(tmp_path)
    raw = path.read_bytes()
    if damage == "truncated":
        path.write_bytes(raw[: len(raw) // 2])
    elif damage == "garbage":
        path.write_bytes(b"\x00not a zip file" * 100)
    elif damage == "empty":
        path.write_bytes(b"")
    else:
        with np.load(path, allow_pickle=False) as z:
            arrays = {name: z[name] for name in z.files}
        if damage == "wrong-key":
            arrays["key"] = np.array("0" * 64)
        else:
            arrays["evecs"] = arrays["evecs"][:, :3]
        with open(path, "wb") as fh:
            np.savez(fh, **arrays)
    again, hit = opcache.load_or_compute(v, f, k=16, cache_dir=tmp_path)
    assert not hit
    _assert_identical(good, again)
    assert opcache.load_or_compute(v, f, k=16, cache_dir=tmp_path)[1]  # repaired on disk


def test_pickled_payload_in_cache_file_is_never_unpickled(tmp_path):
    v, f = _mesh()
    opcache.load_or_compute(v, f, k=8, cache_dir=tmp_path)
    path = _only_file(tmp_path)
    with np.load(path, allow_pickle=False) as z:
        arrays = {name: z[name] for name in z.files}
    arrays["mass"] = np.array([object()], dtype=object)  # would need pickle to read
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)
    _, hit = opcache.load_or_compute(v, f, k=8, cache_dir=tmp_path)
    assert not hit


def test_unwritable_cache_dir_still_computes(tmp_path):
    v, f = _mesh(1)
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    ops, hit = opcache.load_or_compute(v, f, k=8, cache_dir=blocker / "operators")
    assert not hit and np.all(np.isfinite(ops.evecs))
    assert blocker.read_text() == "not a directory"


def test_failed_write_leaves_no_temp_file(tmp_path, monkeypatch):
    v, f = _mesh(1)

    def full_disk(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(opcache.np, "savez", full_disk)
    ops, hit = opcache.load_or_compute(v, f, k=8, cache_dir=tmp_path)
    assert not hit and ops.evals.shape == (8,)
    assert list(tmp_path.iterdir()) == []


def _hammer(cache_dir: str, barrier, rounds: int) -> None:
    """Child process: compute once, then rewrite the same key many times as fast as possible."""
    v, f = _mesh()
    barrier.wait()
    ops, _ = opcache.load_or_compute(v, f, k=16, cache_dir=cache_dir)
    key = opcache.cache_key(v, f, 16)
    path = Path(cache_dir) / f"{key}.npz"
    arrays = opcache._to_arrays(ops, key)
    for _ in range(rounds):
        assert opcache._write(path, arrays)


def test_concurrent_writers_of_one_key_leave_a_valid_file(tmp_path):
    ctx = multiprocessing.get_context("spawn")
    barrier = ctx.Barrier(2)
    procs = [ctx.Process(target=_hammer, args=(str(tmp_path), barrier, 30)) for _ in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(timeout=120)
    assert [p.exitcode for p in procs] == [0, 0]
    assert len(list(tmp_path.iterdir())) == 1  # no temp files left behind
    v, f = _mesh()
    expected, _ = opcache.load_or_compute(v, f, k=16, use_cache=False)
    cached, hit = opcache.load_or_compute(v, f, k=16, cache_dir=tmp_path)
    assert hit
    _assert_identical(expected, cached)


def test_cache_file_is_readable_without_pickle(tmp_path):
    v, f = _mesh(1)
    opcache.load_or_compute(v, f, k=8, cache_dir=tmp_path)
    with np.load(_only_file(tmp_path), allow_pickle=False) as z:
        assert int(z["format_version"]) == opcache.FORMAT_VERSION
        assert all(z[name].dtype != object for name in z.files)
    assert os.path.getsize(_only_file(tmp_path)) > 0


def test_in_memory_sets_are_hits_without_the_file_and_stay_within_the_budget(tmp_path):
    a, b = _mesh(1), _mesh(2)
    try:
        opcache.keep_in_memory(0)
        opcache.load_or_compute(*a, k=16, cache_dir=tmp_path)
        assert opcache.memory_keys() == []  # off by default (the CLI, one-shot workers)
        ops_a, _ = opcache.load_or_compute(*a, k=16, cache_dir=tmp_path)
        size_a = opcache._nbytes(ops_a)
        opcache.keep_in_memory(size_a)  # room for `a` only
        held, hit = opcache.load_or_compute(*a, k=16, cache_dir=tmp_path)  # from the file, now also held
        assert hit and opcache.memory_keys() == [opcache.cache_key(*a, 16)]
        for f in tmp_path.glob("*.npz"):
            f.unlink()
        again, hit = opcache.load_or_compute(*a, k=16, cache_dir=tmp_path)
        assert hit and again is held and not list(tmp_path.glob("*.npz"))  # memory, not the file
        ops_b, hit = opcache.load_or_compute(*b, k=16, cache_dir=tmp_path)  # bigger than the budget
        assert not hit and opcache._nbytes(ops_b) > size_a and opcache.memory_keys() == [opcache.cache_key(*a, 16)]
        opcache.keep_in_memory(size_a + opcache._nbytes(ops_b))
        opcache.load_or_compute(*b, k=16, cache_dir=tmp_path)
        assert opcache.memory_keys() == [opcache.cache_key(*a, 16), opcache.cache_key(*b, 16)]
        opcache.keep_in_memory(opcache._nbytes(ops_b))  # shrinking drops the least recently used
        assert opcache.memory_keys() == [opcache.cache_key(*b, 16)]
        _assert_identical(opcache.load_or_compute(*b, k=16, use_cache=False)[0], ops_b)
    finally:
        opcache.keep_in_memory(0)
    assert opcache.memory_keys() == []

"""The user's .npy / .npz files are read by one safe reader (mesh/npyfile.py), and --region and --jaw-follow by
one loader on top of it (mesh/region.read_vertex_file): each refusal is the caller's error naming its flag."""

from __future__ import annotations

import numpy as np
import pytest

from scantalk_addon.errors import LivelinessError, RegionError, RigError
from scantalk_addon.live.options import load_followed
from scantalk_addon.mesh.npyfile import read_npy, read_npz
from scantalk_addon.mesh.region import load_region


def test_a_header_claiming_more_than_the_file_holds_is_refused_before_allocating(tmp_path):
    path = tmp_path / "huge.npy"
    np.save(path, np.zeros((4, 6, 3), np.float32))
    data = path.read_bytes().replace(b"'shape': (4, 6, 3)", b"'shape': (99999999999, 6, 3)")
    path.write_bytes(data)
    with pytest.raises(RigError, match=r"declares a float32 array of shape \(99999999999, 6, 3\)"):
        read_npy(path, RigError, "motion file")


@pytest.mark.parametrize("content, needle", [
    (b"", "not a .npy file"),
    (b"\x93NUMPY\x01\x00v\x00{'descr': '<f4', 'shape': (4, }", "not a readable .npy"),
])
def test_a_damaged_npy_is_the_callers_error(tmp_path, content, needle):
    (tmp_path / "a.npy").write_bytes(content)
    with pytest.raises(RegionError, match=needle):
        read_npy(tmp_path / "a.npy", RegionError, "--region")


def test_an_npz_where_one_array_is_wanted_and_objects_are_refused(tmp_path):
    np.savez(tmp_path / "two.npy", a=np.arange(3), b=np.arange(2))  # numpy adds .npz
    with pytest.raises(RegionError, match="an .npz archive"):
        read_npy(tmp_path / "two.npy.npz", RegionError, "--region")
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(RegionError, match="Python objects"):
        read_npy(tmp_path / "obj.npy", RegionError, "--region")


def test_a_damaged_npz_is_the_callers_error(tmp_path):
    np.savez(tmp_path / "rig.npz", neutral=np.zeros((3, 3)))
    data = bytearray((tmp_path / "rig.npz").read_bytes())
    (tmp_path / "rig.npz").write_bytes(bytes(data[: len(data) // 2]))
    with pytest.raises(RigError, match="not a readable .npz"):
        read_npz(tmp_path / "rig.npz", RigError, "rig file")


@pytest.mark.parametrize("values, needle", [
    (np.array([0.5, np.nan, 1.0, 0.0]), "vertex 1 is NaN or infinite"),
    (np.array([0, 7]), "out of range (valid 0..3, found 7)"),
    (np.ones(5, bool), "has 5 mask entries but the mesh has 4"),
    (np.array(["a", "b"]), "not <U1"),
])
def test_region_and_jaw_follow_refuse_the_same_file_each_naming_its_flag(tmp_path, values, needle):
    np.save(tmp_path / "group.npy", values)
    with pytest.raises(RegionError) as region:
        load_region(tmp_path / "group.npy", 4)
    with pytest.raises(LivelinessError) as followed:
        load_followed(tmp_path / "group.npy", 4)
    assert "--region" in str(region.value) and needle in str(region.value)
    assert "--jaw-follow" in str(followed.value) and needle in str(followed.value)


def test_jaw_follow_takes_indices_or_a_mask_but_not_weights(tmp_path):
    np.save(tmp_path / "idx.npy", np.array([3, 1, 3]))
    assert load_followed(tmp_path / "idx.npy", 4).tolist() == [1, 3]
    np.save(tmp_path / "mask.npy", np.array([True, False, False, True]))
    assert load_followed(tmp_path / "mask.npy", 4).tolist() == [0, 3]
    np.save(tmp_path / "w.npy", np.array([1.0, 0.5, 0.0, 1.0]))
    with pytest.raises(LivelinessError, match="not float64 weights"):
        load_followed(tmp_path / "w.npy", 4)
    assert load_region(tmp_path / "w.npy", 4).tolist() == [1.0, 0.5, 0.0, 1.0]

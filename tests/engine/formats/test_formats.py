"""formats: exact PC2 bytes, round trips, and atomic writes that leave nothing behind on failure."""

from __future__ import annotations

import os
import struct

import numpy as np
import pytest
import trimesh

from scantalk_addon.formats import frames as formats
from scantalk_addon.errors import OutputError
from scantalk_addon.formats.frames import read_pc2, write_output, write_pc2


def _frames(t: int = 4, v: int = 7) -> np.ndarray:
    return np.random.default_rng(1).normal(size=(t, v, 3)).astype(np.float32)


def _listing(path) -> list[str]:
    return sorted(os.listdir(path))


def test_pc2_header_bytes_are_exact(tmp_path):
    frames = _frames(5, 3)
    write_pc2(tmp_path / "a.pc2", frames)
    data = (tmp_path / "a.pc2").read_bytes()
    assert data[:12] == b"POINTCACHE2\0"
    assert data[12:32] == struct.pack("<iiffi", 1, 3, 0.0, 1.0, 5)
    assert data[12:16] == b"\x01\x00\x00\x00"  # little-endian, whatever the host
    assert len(data) == 32 + 5 * 3 * 3 * 4
    np.testing.assert_array_equal(np.frombuffer(data[32:], dtype="<f4").reshape(5, 3, 3), frames)


def test_pc2_roundtrip_via_write_output(tmp_path):
    frames = _frames()
    assert write_output(tmp_path / "a.pc2", frames) == tmp_path / "a.pc2"
    back, start, rate = read_pc2(tmp_path / "a.pc2")
    assert (start, rate) == (0.0, 1.0)
    assert back.dtype == np.float32
    np.testing.assert_array_equal(back, frames)


def test_npy_is_float32_tv3(tmp_path):
    frames = _frames().astype(np.float64)
    write_output(tmp_path / "a.npy", frames)
    back = np.load(tmp_path / "a.npy")
    assert back.dtype == np.float32 and back.shape == frames.shape
    np.testing.assert_array_equal(back, frames.astype(np.float32))
    assert _listing(tmp_path) == ["a.npy"]


@pytest.mark.parametrize("spelling", ["frames/", "frames"])
def test_directory_output_writes_one_ply_per_frame_with_faces(tmp_path, spelling):
    frames = _frames(3, 4)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    out = write_output(str(tmp_path / spelling), frames, faces)
    assert out == tmp_path / "frames"
    assert _listing(out) == ["frame_0000.ply", "frame_0001.ply", "frame_0002.ply"]
    for i in range(3):
        m = trimesh.load(str(out / f"frame_{i:04d}.ply"), process=False)
        np.testing.assert_array_equal(np.asarray(m.vertices, dtype=np.float32), frames[i])
        np.testing.assert_array_equal(m.faces, faces)
    assert _listing(tmp_path) == ["frames"]


def test_directory_output_into_existing_folder_replaces_stale_frames_only(tmp_path):
    out = tmp_path / "renders"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    write_output(out, _frames(5, 4), np.array([[0, 1, 2]]))
    write_output(out, _frames(2, 4), np.array([[0, 1, 2]]))
    assert _listing(out) == ["frame_0000.ply", "frame_0001.ply", "notes.txt"]


def test_unknown_suffix_names_supported_formats(tmp_path):
    with pytest.raises(OutputError, match=r"\.npy.*\.pc2.*directory"):
        write_output(tmp_path / "a.abc", _frames())
    assert _listing(tmp_path) == []


def test_missing_parent_folders_are_created_on_write_but_not_by_the_preflight_check(tmp_path):
    from scantalk_addon.formats.frames import check_output_path

    check_output_path(tmp_path / "no" / "such" / "a.npy")
    assert _listing(tmp_path) == []
    write_output(tmp_path / "no" / "such" / "a.npy", _frames())
    assert np.load(tmp_path / "no" / "such" / "a.npy").shape == _frames().shape


def test_parent_that_is_a_file_is_an_output_error(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(OutputError):
        write_output(tmp_path / "file" / "a.pc2", _frames())


@pytest.mark.parametrize("name", ["a.npy", "a.pc2"])
def test_failed_file_write_leaves_no_file_and_no_temp_file(tmp_path, monkeypatch, name):
    def disk_full(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(formats.os, "fsync", disk_full)
    with pytest.raises(OutputError, match="No space left"):
        write_output(tmp_path / name, _frames())
    assert _listing(tmp_path) == []


def test_failed_write_keeps_the_previous_file_intact(tmp_path, monkeypatch):
    old = _frames(2, 3)
    write_pc2(tmp_path / "a.pc2", old)
    monkeypatch.setattr(formats.os, "fsync", lambda fd: (_ for _ in ()).throw(OSError(5, "I/O error")))
    with pytest.raises(OutputError):
        write_pc2(tmp_path / "a.pc2", _frames(9, 3))
    np.testing.assert_array_equal(read_pc2(tmp_path / "a.pc2")[0], old)
    assert _listing(tmp_path) == ["a.pc2"]


@pytest.mark.parametrize("existing", [False, True])
def test_failed_directory_write_leaves_no_folder_and_no_temp(tmp_path, monkeypatch, existing):
    real = formats._export_ply
    calls = []

    def flaky(fh, vertices, faces):
        calls.append(1)
        if len(calls) == 3:
            raise OSError(28, "No space left on device")
        real(fh, vertices, faces)

    monkeypatch.setattr(formats, "_export_ply", flaky)
    out = tmp_path / "frames"
    if existing:
        out.mkdir()
    with pytest.raises(OutputError):
        write_output(out, _frames(5, 4), np.array([[0, 1, 2]]))
    assert len(calls) == 3
    assert _listing(tmp_path) == (["frames"] if existing else [])
    if existing:
        assert _listing(out) == []


def test_read_pc2_refuses_truncated_file(tmp_path):
    write_pc2(tmp_path / "a.pc2", _frames(4, 5))
    data = (tmp_path / "a.pc2").read_bytes()
    (tmp_path / "b.pc2").write_bytes(data[:-12])
    with pytest.raises(OutputError, match="truncated"):
        read_pc2(tmp_path / "b.pc2")


def test_read_pc2_refuses_other_files(tmp_path):
    (tmp_path / "x.pc2").write_bytes(b"NOTACACHE___" + bytes(40))
    with pytest.raises(OutputError, match="POINTCACHE2"):
        read_pc2(tmp_path / "x.pc2")
    (tmp_path / "short.pc2").write_bytes(b"POINTCACHE2\0")
    with pytest.raises(OutputError, match="header"):
        read_pc2(tmp_path / "short.pc2")
    with pytest.raises(OutputError, match="not found"):
        read_pc2(tmp_path / "missing.pc2")


def test_read_pc2_reports_vertex_count_for_mesh_check(tmp_path):
    write_pc2(tmp_path / "a.pc2", _frames(3, 11))
    frames, _, _ = read_pc2(tmp_path / "a.pc2")
    assert frames.shape == (3, 11, 3)

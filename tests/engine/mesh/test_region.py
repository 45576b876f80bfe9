"""Region (the head of a full character) and strength: only the region moves, weights and strength scale.

The pipeline runs the network on the region's sub-mesh alone, so a region run must equal running
that cut-out sub-mesh by itself, bit for bit; everything outside keeps its input coordinates exactly.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from scantalk_addon.errors import RegionError
from scantalk_addon.mesh.meshio import load_mesh
from scantalk_addon.mesh.region import load_region, region_weights, submesh


# ----------------------------------------------------------------------------- validation (no network)


def test_indices_and_masks_become_weights():
    np.testing.assert_array_equal(region_weights(np.array([0, 2, 2]), 4), [1.0, 0.0, 1.0, 0.0])
    np.testing.assert_array_equal(region_weights(np.array([True, False, True]), 3), [1.0, 0.0, 1.0])
    w = np.array([0.0, 0.25, 1.0], dtype=np.float32)
    np.testing.assert_array_equal(region_weights(w, 3), w.astype(np.float64))


@pytest.mark.parametrize("region, n, fragment", [
    (np.array([0, 5]), 5, "out of range (valid 0..4, found 5)"),
    (np.array([-1, 2]), 5, "out of range"),
    (np.array([0.5, 0.5]), 3, "has 2 weights but the mesh has 3 vertices"),
    (np.array([True, False]), 3, "mask has 2 entries"),
    (np.array([0.5, np.nan, 1.0]), 3, "NaN or infinite (first: vertex 1)"),
    (np.array([0.5, -0.1, 1.0]), 3, "must be in [0, 1], found -0.1"),
    (np.array([0.5, 1.5, 1.0]), 3, "found 1.5"),
    (np.zeros(3), 3, "the region is empty"),
    (np.array([], dtype=np.int64), 3, "the region is empty"),
    (np.ones((3, 1)), 3, "1-D array"),
    (np.array(["a", "b", "c"]), 3, "not <U1"),
])
def test_bad_regions_are_refused_with_the_reason(region, n, fragment):
    with pytest.raises(RegionError) as exc:
        region_weights(region, n)
    assert fragment in str(exc.value)


def test_region_files_are_read_safely(tmp_path):
    np.save(tmp_path / "idx.npy", np.array([1, 3]))
    np.testing.assert_array_equal(load_region(tmp_path / "idx.npy", 4), [0.0, 1.0, 0.0, 1.0])
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object))
    with pytest.raises(RegionError, match="cannot read the region file"):
        load_region(tmp_path / "obj.npy", 4)  # a pickle is never loaded
    with pytest.raises(RegionError, match="region file not found"):
        load_region(tmp_path / "nope.npy", 4)
    np.save(tmp_path / "long.npy", np.ones(5, np.float32))
    with pytest.raises(RegionError, match=r"long\.npy: the region has 5 weights"):
        load_region(tmp_path / "long.npy", 4)


def test_submesh_keeps_whole_faces_only():
    tris = np.array([[0, 1, 2], [1, 2, 3], [3, 4, 5]])
    sub = submesh(tris, 7, np.array([1, 1, 1, 1, 0.5, 0, 1.0]))
    assert sub.moving.tolist() == [True] * 4 + [False] * 3
    np.testing.assert_array_equal(sub.triangles, [[0, 1, 2], [1, 2, 3]])
    assert sub.loose == 2  # vertex 4 (its face leaves the region) and vertex 6 (in no face)
    assert submesh(tris, 7).loose == 1 and submesh(tris, 6).everything
    with pytest.raises(RegionError, match="no whole face"):
        submesh(tris, 7, np.array([1.0, 1, 0, 0, 0, 0, 1]))


# ----------------------------------------------------------------------------- through the network


@pytest.fixture(scope="module")
def case(oracle_dir: Path, tmp_path_factory, cut_wav):
    """flame_decimated with a region of the upper half of the head (a neck-down cut), short speech."""
    tmp = tmp_path_factory.mktemp("region")
    audio = cut_wav(oracle_dir / "speech_a_16k.wav", 0.5, out=tmp / "short.wav")
    mesh = load_mesh(oracle_dir / "flame_decimated.ply")
    y = mesh.vertices[:, 1]
    inside = y > np.median(y)
    return {"mesh": mesh, "audio": audio, "ckpt": str(oracle_dir / "scantalk_random.pth.tar"),
            "cache": tmp / "cache", "inside": inside}


def _run(case, vertices=None, triangles=None, **kw):
    from scantalk_addon.pipeline import animate

    mesh = case["mesh"]
    return animate(mesh.vertices if vertices is None else vertices, mesh.triangles if triangles is None else triangles,
                   case["audio"], case["ckpt"], cache_dir=case["cache"], **kw)


def test_region_equals_the_cut_out_submesh_alone_and_the_rest_stays_exactly_still(case):
    mesh, inside = case["mesh"], case["inside"]
    anim = _run(case, region=inside.astype(np.float32))
    sub = submesh(mesh.triangles, len(mesh.vertices), inside)
    alone = _run(case, vertices=mesh.vertices[sub.moving], triangles=sub.triangles)
    np.testing.assert_array_equal(anim.frames[:, sub.moving], alone.frames)
    rest = mesh.vertices.astype(np.float32)
    np.testing.assert_array_equal(anim.frames[:, ~sub.moving], np.broadcast_to(rest[~sub.moving], anim.frames[:, ~sub.moving].shape))
    assert np.abs(anim.frames[:, sub.moving] - rest[sub.moving]).max() > 1e-4  # the region really moves
    assert any("of the region belong to no face wholly inside it" in w for w in anim.warnings) == (sub.loose > 0)
    # indices give the same run as a 0/1 weight array
    by_index = _run(case, region=np.flatnonzero(inside))
    np.testing.assert_array_equal(by_index.frames, anim.frames)


def test_weights_and_strength_scale_the_displacement(case):
    mesh, inside = case["mesh"], case["inside"]
    rest = mesh.vertices.astype(np.float32)
    full = _run(case, region=inside).frames - rest
    ramp = np.where(inside, np.linspace(0.1, 1.0, len(inside)), 0.0)  # a painted falloff
    scaled = _run(case, region=ramp, strength=1.5).frames - rest
    expected = full * (1.5 * ramp)[None, :, None]
    np.testing.assert_allclose(scaled, expected, rtol=0, atol=2e-7)
    assert not np.array_equal(scaled, full)
    still = _run(case, region=inside, strength=0.0).frames
    np.testing.assert_array_equal(still, np.broadcast_to(rest, still.shape))


def test_strength_scales_a_run_without_region(case):
    rest = case["mesh"].vertices.astype(np.float32)
    one = _run(case).frames - rest
    two = _run(case, strength=2.0).frames - rest
    np.testing.assert_allclose(two, 2 * one, rtol=0, atol=2e-7)


@pytest.mark.parametrize("strength", [-0.1, 2.5, float("nan"), "loud"])
def test_strength_outside_0_to_2_is_refused(case, strength):
    with pytest.raises(RegionError, match="strength must be"):
        _run(case, strength=strength)


def test_a_bad_region_stops_the_run_before_any_work(case):
    with pytest.raises(RegionError, match="out of range"):
        _run(case, region=np.array([0, len(case["inside"])]))


# ----------------------------------------------------------------------------- CLI


@pytest.fixture
def cli(run_cli, tmp_path):
    """`animate ARGS` through cli.main in this process (the engine conftest's run_cli), the test's own cache."""
    return lambda args: run_cli(["animate", *args], tmp_path / "cache")


@pytest.mark.parametrize("content, fragment", [
    (np.array([0.5, np.nan]), "has 2 weights but the mesh has 2533 vertices"),
    (np.array([3, 99999]), "out of range (valid 0..2532, found 99999)"),
    (None, "region file not found"),
])
def test_cli_bad_region_is_one_error_line_and_writes_nothing(case, tmp_path, content, fragment, oracle_dir,
                                                            cli):
    region = tmp_path / "region.npy"
    if content is not None:
        np.save(region, content)
    out = tmp_path / "out.npy"
    proc = cli(["--mesh", str(oracle_dir / "flame_decimated.ply"), "--audio", case["audio"], "--checkpoint", case["ckpt"],
                "--region", str(region), "--output", str(out)])
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert lines[-1].startswith("error: ") and fragment in lines[-1], proc.stderr
    assert "Traceback" not in proc.stderr and not out.exists()


def test_cli_region_and_strength(case, tmp_path, oracle_dir, cli):
    region = tmp_path / "head.npy"
    np.save(region, case["inside"].astype(np.float32) * 0.5)
    out = tmp_path / "out.npy"
    proc = cli(["--mesh", str(oracle_dir / "flame_decimated.ply"), "--audio", case["audio"], "--checkpoint", case["ckpt"],
                "--region", str(region), "--strength", "2", "--output", str(out)])
    assert proc.returncode == 0, proc.stderr
    frames = np.load(out)
    ref = _run(case, region=case["inside"]).frames  # 0.5 x 2 = the full motion
    np.testing.assert_allclose(frames, ref, rtol=0, atol=2e-7)
    bad = cli(["--mesh", str(oracle_dir / "flame_decimated.ply"), "--audio", case["audio"], "--strength", "3"])
    assert bad.returncode == 2 and "outside 0..2" in bad.stderr.strip().splitlines()[-1]

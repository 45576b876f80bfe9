"""High-resolution meshes through a proxy (scantalk_addon/proxy.py and its use in pipeline.animate)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.io import wavfile
from scipy.spatial import cKDTree

from scantalk_addon.mesh import proxy
from scantalk_addon.audio.waveform import Waveform
from scantalk_addon.errors import MeshError


@pytest.fixture(scope="module")
def flame(oracle_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    mesh = trimesh.load(oracle_dir / "FLAME_sample.ply", process=False)
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


@pytest.fixture(scope="module")
def speech(oracle_dir: Path) -> Waveform:
    rate, samples = wavfile.read(oracle_dir / "speech_b_16k.wav")
    return Waveform(samples[: rate // 2].astype(np.float32) / 32768.0, rate)  # 0.5 s


def folded_sheet(gap: float = 0.0002, bend: float = 0.1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two lips: a strip folded back onto itself (top sheet at y = +gap/2, bottom at -gap/2, joined by
    a half-circle fold at x = 0), a grid of quads, then bent round the x axis (radius `bend`) so that
    the proxy's chords dip across the gap; returns vertices, triangles and each vertex's side (+1 top,
    -1 bottom, 0 on the fold). The sheets touch far closer than the proxy's spacing."""
    r = gap / 2
    s = np.linspace(0.0, 2.0 + np.pi * r, 420)  # arc length: top from x = 1 to 0, the fold, bottom back to 1
    x = np.where(s < 1, 1 - s, np.where(s > 1 + np.pi * r, s - 1 - np.pi * r, -r * np.sin((s - 1) / r)))
    y = np.where(s < 1, r, np.where(s > 1 + np.pi * r, -r, r * np.cos((s - 1) / r)))
    side = np.where(s < 1, 1, np.where(s > 1 + np.pi * r, -1, 0))
    z = np.linspace(0.0, 0.25, 50)
    nu, nz = len(s), len(z)
    rho, theta = bend + np.repeat(y, nz), np.tile(z, nu) / bend
    v = np.stack([np.repeat(x, nz), rho * np.sin(theta), rho * np.cos(theta)], axis=1)
    i, j = np.meshgrid(np.arange(nu - 1), np.arange(nz - 1), indexing="ij")
    a = (i * nz + j).reshape(-1)
    quads = np.stack([a, a + nz, a + nz + 1, a + 1], axis=1)
    tris = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    return v, tris, np.repeat(side, nz)


def test_transfer_is_exact_on_the_proxys_own_vertices_and_interpolates_inside(flame) -> None:
    v, f = flame
    px = proxy.build_proxy(v, f, 1500)
    assert 1200 <= len(px.vertices) <= 1800, len(px.vertices)
    assert np.array_equal(px.vertices, v[px.seeds])
    rng = np.random.default_rng(0)
    d = rng.normal(size=(len(px.vertices), 3))
    moved = px.displace(d)
    np.testing.assert_allclose(moved[px.seeds], d, rtol=0, atol=1e-12)
    # An affine motion of the proxy arrives at every vertex as that motion at its closest point on the proxy,
    # within |A| times its distance to the proxy (here below a proxy edge): barycentric weights, not nearest seed.
    a = rng.normal(size=(3, 3))
    affine = px.vertices @ a.T + 0.01
    err = np.linalg.norm(px.displace(affine) - (v @ a.T + 0.01), axis=1)
    rows = np.diff(px.transfer.indptr)
    assert (rows == 0).sum() == 0  # FLAME is one head and two eyeballs: every vertex is carried
    np.testing.assert_allclose(np.asarray(px.transfer.sum(axis=1)).ravel(), 1.0, atol=1e-12)
    spacing = np.sqrt(np.mean(np.sum((px.vertices[px.triangles[:, 0]] - px.vertices[px.triangles[:, 1]]) ** 2, axis=1)))
    assert np.median(err) < 0.05 * np.linalg.norm(a, 2) * spacing, (np.median(err), spacing)
    nearest_seed = np.linalg.norm(affine[cKDTree(px.vertices).query(v)[1]] - (v @ a.T + 0.01), axis=1)
    assert np.median(err) < 0.2 * np.median(nearest_seed)


def test_a_lip_takes_motion_only_from_its_own_lip() -> None:
    v, f, side = folded_sheet()
    px = proxy.build_proxy(v, f, 400)
    seed_side = side[px.seeds]
    d = np.zeros((len(px.vertices), 3))
    d[:, 1] = seed_side  # the top lip moves up, the bottom one down, the fold not at all
    away = np.abs(v[:, 0]) > 0.15  # farther from the fold (the mouth corner) than ~3 proxy edges
    moved = px.displace(d)[:, 1]
    np.testing.assert_allclose(moved[away], side[away], rtol=0, atol=1e-9)
    # The test can fail: the plain closest point on the proxy takes the other lip's motion here.
    import igl

    _, tri, c = igl.point_mesh_squared_distance(v, px.vertices, px.triangles)
    naive_side = np.sign(seed_side[px.triangles[tri]].sum(axis=1))
    crossed = away & (naive_side == -side)
    assert crossed.sum() > 100, crossed.sum()


def test_vertices_far_from_any_proxy_triangle_stay_still(flame) -> None:
    v, f = flame
    speck = np.array([[1.0, 1.0, 1.0], [1.001, 1.0, 1.0], [1.0, 1.001, 1.0]])  # a lone triangle a metre away
    vv = np.concatenate([v, speck])
    ff = np.concatenate([f, [[len(v), len(v) + 1, len(v) + 2]]])
    px = proxy.build_proxy(vv, ff, 1500)
    rows = np.diff(px.transfer.indptr)
    assert np.all(rows[len(v):] == 0)
    assert np.all(rows[: len(v)] > 0)


def test_settings_off_auto_and_n() -> None:
    assert proxy.parse_setting("auto") == proxy.parse_setting(None) == proxy.AUTO_THRESHOLD == 30_000
    assert proxy.parse_setting("off") == proxy.parse_setting(0) == proxy.parse_setting("0") == 0
    assert proxy.parse_setting(" 20000 ") == 20_000
    for bad in ("many", 100, -5, 2.5, True):
        with pytest.raises(MeshError, match="proxy"):
            proxy.parse_setting(bad)
    assert proxy.proxy_size("auto", 30_000) is None
    assert proxy.proxy_size("auto", 30_001) == proxy.PROXY_SIZE == 10_000
    assert proxy.proxy_size(2000, 5023) == 2000
    assert proxy.proxy_size(2000, 2000) is None
    assert proxy.proxy_size("off", 1_000_000) is None
    assert proxy.proxy_size(50_000, 60_000) == 10_000


def test_cache_hit_and_corrupt_file(flame, tmp_path: Path) -> None:
    v, f = flame
    first, hit = proxy.load_or_build(v, f, 1500, cache_dir=tmp_path)
    assert not hit
    (path,) = tmp_path.glob("proxy-*.npz")
    again, hit = proxy.load_or_build(v, f, 1500, cache_dir=tmp_path)
    assert hit
    assert np.array_equal(again.seeds, first.seeds) and np.array_equal(again.triangles, first.triangles)
    assert (again.transfer != first.transfer).nnz == 0
    _, hit = proxy.load_or_build(v, f, 1400, cache_dir=tmp_path)  # another size is another key
    assert not hit
    path.write_bytes(path.read_bytes()[:200])
    rebuilt, hit = proxy.load_or_build(v, f, 1500, cache_dir=tmp_path)
    assert not hit and np.array_equal(rebuilt.seeds, first.seeds)


def test_pipeline_through_a_proxy(flame, speech, oracle_dir: Path, tmp_path: Path) -> None:
    from scantalk_addon.pipeline import animate
    from scantalk_addon.mesh.region import submesh

    v, f = flame
    loose = np.array([[0.3, 0.3, 0.3]])  # in no face
    vv = np.concatenate([v, loose])
    weights = np.append(np.where(v[:, 1] < np.median(v[:, 1]) - 0.02, 0.0, 1.0), 1.0)  # the lower neck stays
    ckpt = oracle_dir / "scantalk_random.pth.tar"
    anim = animate(vv, f, speech, ckpt, cache_dir=tmp_path, proxy=2000, region=weights)
    assert anim.proxy_vertices is not None and 1600 <= anim.proxy_vertices <= 2400
    t = anim.frames.shape[0]
    assert t > 5 and anim.frames.shape == (t, len(vv), 3) and anim.frames.dtype == np.float32
    still = weights == 0
    still[-1] = True
    assert np.array_equal(anim.frames[:, still], np.broadcast_to(vv[still].astype(np.float32), (t, int(still.sum()), 3)))
    assert {"proxy", "transfer"} <= set(anim.timings)
    sub = submesh(f, len(vv), weights)
    px, hit = proxy.load_or_build(vv[sub.moving].astype(np.float32), sub.triangles, 2000, cache_dir=tmp_path)
    assert hit and len(px.vertices) == anim.proxy_vertices
    # The proxy's own vertices move exactly as the network moves the proxy mesh itself.
    direct = animate(px.vertices, px.triangles, speech, ckpt, cache_dir=tmp_path, proxy="off")
    assert direct.proxy_vertices is None
    np.testing.assert_allclose(anim.frames[:, np.flatnonzero(sub.moving)[px.seeds]], direct.frames, rtol=0, atol=1e-6)
    assert np.linalg.norm(anim.frames[:, ~still] - vv[~still].astype(np.float32), axis=2).max() > 1e-4  # it moves


def test_cli_proxy_flag(oracle_dir: Path, tmp_path: Path, run_cli) -> None:
    """Through cli.main in this process (the engine conftest's run_cli)."""
    rate, samples = wavfile.read(oracle_dir / "speech_b_16k.wav")
    wav = tmp_path / "short.wav"
    wavfile.write(wav, rate, samples[: rate // 2])
    out = tmp_path / "out.npy"
    base = ["animate", "--mesh", str(oracle_dir / "FLAME_sample.ply"), "--audio", str(wav), "--checkpoint",
            str(oracle_dir / "scantalk_random.pth.tar"), "--output", str(out)]
    bad = run_cli(base + ["--proxy", "lots"], tmp_path / "cache")
    assert bad.returncode == 2 and "--proxy" in bad.stderr and "auto, off or a vertex count" in bad.stderr
    assert "Traceback" not in bad.stderr and not out.exists()
    ok = run_cli(base + ["--proxy", "2000", "--timings"], tmp_path / "cache")
    assert ok.returncode == 0, ok.stderr
    assert "proxy: the network ran on" in ok.stderr and '"transfer"' in ok.stderr.splitlines()[-1]
    assert np.load(out).shape[1:] == (5023, 3)

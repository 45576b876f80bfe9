"""The fast decoder equals the plain per-frame DiffusionNet of spec §5 on the same operators.

The engine folds frames into channels, tiles rows and splits block 0 into per-vertex and
per-frame terms; these tests compare it with a literal, frame-by-frame transcription of the spec.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from scantalk_addon.net.checkpoint import load_checkpoint
from scantalk_addon.net.diffusion_net import DiffusionNet, FrameDecoder, SpectralOperators, decode_frames
from scantalk_addon.mesh.geometry import compute_operators


def plain_diffusion_net(w: dict[str, torch.Tensor], n_blocks: int, x: torch.Tensor, mass, evals, evecs,
                        grad_x, grad_y) -> torch.Tensor:
    """Spec §5 written out for one frame (V, C_in), float64, no tricks."""
    x = x @ w["first_lin.weight"].T + w["first_lin.bias"]
    for b in range(n_blocks):
        p = f"block_{b}."
        t = torch.clamp(w[p + "diffusion.diffusion_time"], min=1e-8)
        spec = evecs.T @ (mass[:, None] * x)
        x_diff = evecs @ (torch.exp(-evals[:, None] * t[None, :]) * spec)
        gx, gy = grad_x @ x_diff, grad_y @ x_diff
        a_re, a_im = w[p + "gradient_features.A_re.weight"], w[p + "gradient_features.A_im.weight"]
        b_re = gx @ a_re.T - gy @ a_im.T
        b_im = gy @ a_re.T + gx @ a_im.T
        g = torch.tanh(gx * b_re + gy * b_im)
        h = torch.cat([x, x_diff, g], dim=-1)
        for i, act in (("000", True), ("001", True), ("002", False)):
            h = h @ w[p + f"mlp.miniMLP_mlp_layer_{i}.weight"].T + w[p + f"mlp.miniMLP_mlp_layer_{i}.bias"]
            if act:
                h = torch.relu(h)
        x = x + h
    return x @ w["last_lin.weight"].T + w["last_lin.bias"]


def assert_relative_close(fast: torch.Tensor, plain: torch.Tensor, what: str = "", tol: float = 1e-4) -> None:
    """float32 engine vs float64 transcription: error relative to the output's magnitude.

    A float32 run of the plain transcription itself is 1.5–2e-5 (relative) from float64 on these
    random inputs, so 1e-4 leaves room for rounding; a wrong term or constant is off by ≥ 1e-2.
    """
    err = float((fast.double() - plain).abs().max() / plain.abs().max())
    assert err <= tol, f"{what} relative error {err:.3g}"


@pytest.fixture(scope="module")
def setup(oracle_dir: Path):
    mesh = trimesh.load(oracle_dir / "flame_decimated.ply", process=False)
    vertices = np.asarray(mesh.vertices, dtype=np.float32)
    ops = compute_operators(vertices, np.asarray(mesh.faces), k=64)
    weights = load_checkpoint(oracle_dir / "scantalk_random.pth.tar")
    return vertices, ops, weights


def _dense64(ops):
    return (torch.from_numpy(ops.mass), torch.from_numpy(ops.evals), torch.from_numpy(ops.evecs),
            torch.from_numpy(ops.grad_x.toarray()), torch.from_numpy(ops.grad_y.toarray()))


def test_encoder_equals_the_plain_spec_network(setup) -> None:
    vertices, ops, weights = setup
    so = SpectralOperators.from_numpy(ops.mass, ops.evals, ops.evecs, ops.grad_x, ops.grad_y)
    fast = DiffusionNet(weights.group("encoder."), weights.encoder).forward(torch.from_numpy(vertices), so)
    w64 = {k: v.double() for k, v in weights.group("encoder.").items()}
    plain = plain_diffusion_net(w64, weights.encoder.blocks, torch.from_numpy(vertices).double(), *_dense64(ops))
    assert_relative_close(fast, plain)


@pytest.mark.parametrize("chunk", [1, 3, 7, None], ids=lambda c: f"chunk={c}")
def test_frame_decoder_equals_the_plain_spec_network_on_every_frame(setup, chunk) -> None:
    vertices, ops, weights = setup
    so = SpectralOperators.from_numpy(ops.mass, ops.evals, ops.evecs, ops.grad_x, ops.grad_y)
    torch.manual_seed(0)
    features = torch.randn(len(vertices), weights.latent)
    latent = torch.randn(7, weights.latent)
    decoder = FrameDecoder(DiffusionNet(weights.group("decoder."), weights.decoder), features, so)
    fast = decode_frames(decoder, latent, chunk=chunk)  # (T, V, 3)
    w64 = {k: v.double() for k, v in weights.group("decoder.").items()}
    dense = _dense64(ops)
    for t in range(latent.shape[0]):
        inp = torch.cat([features, latent[t].expand(len(vertices), -1)], dim=-1).double()
        plain = plain_diffusion_net(w64, weights.decoder.blocks, inp, *dense)
        assert_relative_close(fast[t], plain, f"frame {t}")


def test_row_tiles_cover_every_vertex_exactly_once() -> None:
    from scantalk_addon.net.diffusion_net import _tiles

    for n_vertices, n_frames in [(1, 1), (5023, 26), (100_000, 1), (7, 10_000)]:
        covered = np.zeros(n_vertices, dtype=int)
        for v0, v1 in _tiles(n_vertices, n_frames):
            assert v1 > v0
            covered[v0:v1] += 1
        assert (covered == 1).all()


def _small_decoder(setup):
    vertices, ops, weights = setup
    so = SpectralOperators.from_numpy(ops.mass, ops.evals, ops.evecs, ops.grad_x, ops.grad_y)
    torch.manual_seed(1)
    features = torch.randn(len(vertices), weights.latent)
    return FrameDecoder(DiffusionNet(weights.group("decoder."), weights.decoder), features, so), weights


def test_decoding_on_a_thread_pool_gives_bit_identical_frames(setup) -> None:
    from concurrent.futures import ThreadPoolExecutor

    decoder, weights = _small_decoder(setup)
    latent = torch.randn(23, weights.latent)
    serial = decode_frames(decoder, latent, chunk=4)
    with ThreadPoolExecutor(max_workers=2) as pool:
        pooled = decode_frames(decoder, latent, chunk=4, pool=pool, workers=2)
    assert torch.equal(serial, pooled)


def test_an_exception_from_the_progress_callback_stops_the_remaining_chunks(setup) -> None:
    from concurrent.futures import ThreadPoolExecutor

    decoder, weights = _small_decoder(setup)
    calls = []

    def cancel(done: int, total: int) -> None:
        calls.append(done)
        raise KeyboardInterrupt

    with ThreadPoolExecutor(max_workers=1) as pool, pytest.raises(KeyboardInterrupt):
        decode_frames(decoder, torch.randn(40, weights.latent), chunk=2, pool=pool, workers=1,
                      on_chunk=cancel)
    assert len(calls) == 1


def test_chunks_respect_the_memory_budget_and_balance_the_workers() -> None:
    from scantalk_addon.net.diffusion_net import frames_per_chunk

    assert frames_per_chunk(100_000, 32, 150, workers=2) == 1  # 100k vertices: one frame at a time
    step = frames_per_chunk(5023, 32, 115, workers=2)
    assert step * 5023 * 32 <= 1 << 21 and -(-115 // step) >= 8




def test_diffusion_factors_are_never_subnormal_and_dropping_them_changes_nothing(
        oracle_dir: Path, setup, monkeypatch) -> None:
    """A small head (the decimated FLAME at 0.3 scale: λ ×11) makes exp(−λt) fall below float32's
    normal range in every block; those factors are dropped (products with subnormal operands run
    ~10× slower), and the decoded frames equal those decoded with every factor kept."""
    import scantalk_addon.net.diffusion_net as dn

    vertices, _, weights = setup
    faces = np.asarray(trimesh.load(oracle_dir / "flame_decimated.ply", process=False).faces)
    small = vertices * np.float32(0.3)
    ops = compute_operators(small, faces, k=64)
    so = SpectralOperators.from_numpy(ops.mass, ops.evals, ops.evecs, ops.grad_x, ops.grad_y)
    net = DiffusionNet(weights.group("decoder."), weights.decoder)
    tiny = float(np.finfo(np.float32).tiny)
    for block in net.blocks:
        exact = torch.exp(-so.evals[:, None] * block.time[None, :])
        assert int(((exact > 0) & (exact < tiny)).sum()) > 0  # the case is real: plain exp is subnormal
        coef = block.coefficients(so.evals)
        assert int(((coef > 0) & (coef < tiny)).sum()) == 0
        kept = coef > 0
        assert torch.equal(coef[kept], exact[kept]) and float(exact[~kept].max()) < 2.0 ** -100
    torch.manual_seed(2)
    features = torch.randn(len(small), weights.latent)
    latent = torch.randn(3, weights.latent)
    dropped = decode_frames(FrameDecoder(net, features, so), latent)
    monkeypatch.setattr(dn, "_NEGLIGIBLE_FACTOR", 0.0)
    every = decode_frames(FrameDecoder(net, features, so), latent)
    assert float((dropped - every).abs().max()) <= 1e-7 * float(every.abs().max())

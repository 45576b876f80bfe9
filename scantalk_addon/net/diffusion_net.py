"""DiffusionNet at inference, on sparse operators shared by every frame (spec §5).

The reference densifies the V×V Laplacian and gradients and repeats them per frame, which is
O(T·V²). Here one mesh's operators are built once and every frame of a clip is folded into the
channel dimension: activations are laid out (V, N, C) so that `(V, N·C)` feeds the spectral
projections and sparse gradients as one wide matrix product, and `(V·N, C)` feeds the per-vertex
linear layers, with no copy between the two views.

Dimension letters: V vertices, K eigenpairs, N frames in a chunk, C channels.
"""

from __future__ import annotations

from concurrent.futures import Executor, as_completed, wait
from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.sparse
import torch

from .checkpoint import DiffusionNetConfig


@dataclass(frozen=True)
class SpectralOperators:
    """One mesh's operators as float32 tensors, in the layout the network consumes.

    phi (V, K) eigenbasis; phi_t_mass (K, V) = (mass ⊙ phi)ᵀ, the projection onto the basis;
    evals (K,); grad (2V, V) float32 scipy CSR: rows [0, V) are gradX, rows [V, 2V) gradY.
    The gradients stay in scipy: its CSR × dense product is ~4× faster on CPU than
    `torch.sparse.mm` for these shapes (measured on the FLAME head, 2 cores).
    """

    phi: torch.Tensor
    phi_t_mass: torch.Tensor
    evals: torch.Tensor
    grad: scipy.sparse.csr_matrix

    @property
    def n_vertices(self) -> int:
        return int(self.phi.shape[0])

    @classmethod
    def from_numpy(cls, mass: np.ndarray, evals: np.ndarray, evecs: np.ndarray,
                   grad_x: scipy.sparse.spmatrix, grad_y: scipy.sparse.spmatrix) -> "SpectralOperators":
        """Cast float64 operators to float32 as the reference does before its network."""
        phi = torch.from_numpy(np.ascontiguousarray(evecs, dtype=np.float32))
        mass32 = torch.from_numpy(np.asarray(mass, dtype=np.float32))
        phi_t_mass = (phi * mass32[:, None]).t().contiguous()
        grad = scipy.sparse.vstack([grad_x, grad_y]).tocsr().astype(np.float32)
        grad.sort_indices()
        return cls(phi=phi, phi_t_mass=phi_t_mass,
                   evals=torch.from_numpy(np.asarray(evals, dtype=np.float32)), grad=grad)

    def to_basis(self, x: torch.Tensor) -> torch.Tensor:
        """(V, M) → (K, M): Φᵀ (mass ⊙ x)."""
        return torch.mm(self.phi_t_mass, x)

    def gradients(self, x: torch.Tensor) -> torch.Tensor:
        """(V, M) → (2V, M): [gradX·x; gradY·x]."""
        return torch.from_numpy(self.grad @ x.contiguous().numpy())


#: Diffusion factors below this are dropped (see `_Block.coefficients`): 2⁻¹⁰⁰ ≈ 7.9e-31, far
#: above float32's smallest normal number (1.2e-38), so a product with a kept factor is normal
#: unless the spectral coefficient itself is below ~1e-8 of its scale.
_NEGLIGIBLE_FACTOR = 2.0 ** -100


class _Block:
    """One DiffusionNet block's weights, pre-transposed for right-multiplication."""

    def __init__(self, w: dict[str, torch.Tensor], width: int) -> None:
        c = width
        self.width = c
        self.time = torch.clamp(w["diffusion.diffusion_time"], min=1e-8)
        a_re_t = w["gradient_features.A_re.weight"].t()
        a_im_t = w["gradient_features.A_im.weight"].t()
        # [b_re | b_im] = gX·[A_reᵀ | A_imᵀ] + gY·[−A_imᵀ | A_reᵀ]
        self.rot_x = torch.cat([a_re_t, a_im_t], dim=1).contiguous()
        self.rot_y = torch.cat([-a_im_t, a_re_t], dim=1).contiguous()
        w1 = w["mlp.miniMLP_mlp_layer_000.weight"]  # (C, 3C) acting on [x, x_diffuse, g_features]
        self.w1_x = w1[:, :c].t().contiguous()
        self.w1_diff = w1[:, c:2 * c].t().contiguous()
        self.w1_grad = w1[:, 2 * c:].t().contiguous()
        self.b1 = w["mlp.miniMLP_mlp_layer_000.bias"]
        self.w2 = w["mlp.miniMLP_mlp_layer_001.weight"].t().contiguous()
        self.b2 = w["mlp.miniMLP_mlp_layer_001.bias"]
        self.w3 = w["mlp.miniMLP_mlp_layer_002.weight"].t().contiguous()
        self.b3 = w["mlp.miniMLP_mlp_layer_002.bias"]

    def coefficients(self, evals: torch.Tensor) -> torch.Tensor:
        """(K, C) heat-diffusion factors exp(−λ t), those below 2⁻¹⁰⁰ set to exactly 0.

        Where λ·t > 87 the float32 exp is subnormal, and every product with a subnormal operand
        takes a slow path in the CPU (a microcode assist). λ_k grows as k / area: thanos (0.093 m²)
        has λ₁₂₈ = 15,400 against FLAME's (0.18 m²) 7,600, so the decoder's longest diffusion
        times give it 19–83 subnormal factors per block (FLAME none); its dense matrix products
        ran 8× slower and the whole decoder 2.2×, and the network took longer for 10k vertices
        than for 20k. Dropping a
        factor below 2⁻¹⁰⁰ moves a diffused value by at most 2⁻¹⁰⁰ of the largest spectral
        coefficient times ‖φ‖, 2⁻⁷⁷ of float32's rounding step: the output is unchanged.
        """
        coef = torch.exp(-evals[:, None] * self.time[None, :])
        return coef.masked_fill_(coef < _NEGLIGIBLE_FACTOR, 0.0)

    def diffuse(self, x: torch.Tensor, ops: SpectralOperators, coef: torch.Tensor) -> torch.Tensor:
        """(V, N, C) → (V, N, C): Φ (exp(−λt) ⊙ Φᵀ(mass ⊙ x))."""
        v, n, c = x.shape
        spec = ops.to_basis(x.view(v, n * c)).view(-1, n, c)
        spec.mul_(coef[:, None, :])
        return torch.mm(ops.phi, spec.view(-1, n * c)).view(v, n, c)

    def tail(self, x: torch.Tensor, x_diff: torch.Tensor, gx: torch.Tensor, gy: torch.Tensor,
             hidden: torch.Tensor | None = None) -> None:
        """Gradient features, MLP and residual for one tile of rows: x += MLP(cat[x, x_diff, g]).

        Every argument is an (R, C) block of rows of the (V·N, C) views; `hidden`, if given, is the
        precomputed first-layer term x·W1xᵀ + b1 (the block-0 fast path) and is overwritten.
        Working tile by tile keeps every intermediate in the L2 cache: over whole (V, N, C)
        tensors the block is memory-bound.
        """
        c = self.width
        rotated = torch.mm(gx, self.rot_x)
        rotated.addmm_(gy, self.rot_y)
        features = gx * rotated[:, :c]
        features.addcmul_(gy, rotated[:, c:])
        features.tanh_()
        if hidden is None:
            hidden = torch.addmm(self.b1, x, self.w1_x)
        hidden.addmm_(x_diff, self.w1_diff)
        hidden.addmm_(features, self.w1_grad)
        hidden.relu_()
        hidden = torch.addmm(self.b2, hidden, self.w2).relu_()
        x.addmm_(hidden, self.w3)
        x.add_(self.b3)

    def forward(self, x: torch.Tensor, ops: SpectralOperators, coef: torch.Tensor) -> torch.Tensor:
        """(V, N, C) → (V, N, C), updating `x` in place (it is not needed afterwards)."""
        v, n, c = x.shape
        x_diff = self.diffuse(x, ops, coef)
        grads = ops.gradients(x_diff.view(v, n * c)).view(2 * v, n, c)
        for v0, v1 in _tiles(v, n):
            self.tail(x[v0:v1].view(-1, c), x_diff[v0:v1].view(-1, c),
                      grads[v0:v1].view(-1, c), grads[v + v0:v + v1].view(-1, c))
        return x


def _tiles(n_vertices: int, n_frames: int, rows: int = 8192) -> list[tuple[int, int]]:
    """Vertex ranges whose (vertices × frames) rows fit in a cache-sized tile."""
    step = max(1, rows // max(1, n_frames))
    return [(v0, min(v0 + step, n_vertices)) for v0 in range(0, n_vertices, step)]


class DiffusionNet:
    """`first_lin` → blocks → `last_lin`, outputs at vertices, inference only."""

    def __init__(self, weights: dict[str, torch.Tensor], config: DiffusionNetConfig) -> None:
        self.config = config
        self.first_w = weights["first_lin.weight"].t().contiguous()  # (C_in, C)
        self.first_b = weights["first_lin.bias"]
        self.last_w = weights["last_lin.weight"].t().contiguous()  # (C, C_out)
        self.last_b = weights["last_lin.bias"]
        self.blocks = [_Block({k[len(f"block_{i}."):]: v for k, v in weights.items()
                               if k.startswith(f"block_{i}.")}, config.width)
                       for i in range(config.blocks)]

    def forward(self, x_in: torch.Tensor, ops: SpectralOperators) -> torch.Tensor:
        """(V, C_in) or (V, N, C_in) features → (V, C_out) or (V, N, C_out)."""
        squeeze = x_in.dim() == 2
        x3 = x_in[:, None, :] if squeeze else x_in
        v, n, c_in = x3.shape
        if c_in != self.config.c_in:
            raise ValueError(f"DiffusionNet expects {self.config.c_in} input channels, got {c_in}")
        if v != ops.n_vertices:
            raise ValueError(f"features have {v} vertices but the operators have {ops.n_vertices}")
        x = torch.addmm(self.first_b, x3.reshape(v * n, c_in), self.first_w).view(v, n, -1)
        for block in self.blocks:
            x = block.forward(x, ops, block.coefficients(ops.evals))
        out = torch.addmm(self.last_b, x.view(v * n, -1), self.last_w).view(v, n, -1)
        return out[:, 0, :] if squeeze else out


class FrameDecoder:
    """The decoder DiffusionNet applied to cat[f, a_t] for every frame t, exploiting what is exact.

    Its first layer is a per-vertex term plus a per-frame term: first_lin(cat[f_v, a_t]) = P_v + q_t.
    Diffusion, spectral projection and gradients are linear, so block 0's diffused features and
    their gradients are also per-vertex terms plus per-vertex × per-frame products, computed once
    per clip instead of once per frame. Later blocks see a nonlinear mix and run in full, in
    chunks of frames so that memory stays bounded for long clips and big meshes.
    """

    def __init__(self, net: DiffusionNet, vertex_features: torch.Tensor, ops: SpectralOperators) -> None:
        cfg = net.config
        width = cfg.width
        latent = vertex_features.shape[1]
        if cfg.c_in != 2 * latent:
            raise ValueError(f"decoder expects {cfg.c_in} input channels, got 2×{latent}")
        self.net = net
        self.ops = ops
        self.coefs = [b.coefficients(ops.evals) for b in net.blocks]
        w_vertex = net.first_w[:latent]  # (h, C) acting on the mesh features
        self.w_frame = net.first_w[latent:]  # (h, C) acting on the audio latent
        self.p = torch.addmm(net.first_b, vertex_features, w_vertex)  # (V, C)
        b0 = net.blocks[0]
        v = ops.n_vertices
        coef0 = self.coefs[0]
        spec_p = ops.to_basis(self.p) * coef0  # (K, C)
        ones_spec = ops.phi_t_mass.sum(dim=1, keepdim=True) * coef0  # (K, C): Φᵀ mass, diffused
        self.diff_p = torch.mm(ops.phi, spec_p)  # (V, C)
        self.diff_q = torch.mm(ops.phi, ones_spec)  # (V, C), multiplied by q_t per frame
        self.grad_p = ops.gradients(self.diff_p)  # (2V, C)
        self.grad_q = ops.gradients(self.diff_q)  # (2V, C)
        self.mlp_p = torch.addmm(b0.b1, self.p, b0.w1_x)  # (V, C)
        self.width = width
        self.n_vertices = v

    def decode(self, latent: torch.Tensor) -> torch.Tensor:
        """(N, h) audio latents → (V, N, C_out) displacements."""
        b0 = self.net.blocks[0]
        q = torch.mm(latent, self.w_frame)  # (N, C)
        qb = q[None, :, :]
        mlp_q = torch.mm(q, b0.w1_x)[None, :, :]  # (1, N, C)
        v, n, c = self.n_vertices, q.shape[0], self.width
        x = torch.empty((v, n, c))
        for v0, v1 in _tiles(v, n):
            xt = torch.add(self.p[v0:v1, None, :], qb, out=x[v0:v1])
            x_diff = torch.addcmul(self.diff_p[v0:v1, None, :], self.diff_q[v0:v1, None, :], qb)
            gx = torch.addcmul(self.grad_p[v0:v1, None, :], self.grad_q[v0:v1, None, :], qb)
            gy = torch.addcmul(self.grad_p[v + v0:v + v1, None, :], self.grad_q[v + v0:v + v1, None, :], qb)
            hidden = torch.add(self.mlp_p[v0:v1, None, :], mlp_q)
            b0.tail(xt.view(-1, c), x_diff.view(-1, c), gx.view(-1, c), gy.view(-1, c), hidden.view(-1, c))
        for block, coef in zip(self.net.blocks[1:], self.coefs[1:]):
            x = block.forward(x, self.ops, coef)
        return torch.addmm(self.net.last_b, x.view(v * n, c), self.net.last_w).view(v, n, -1)


def frames_per_chunk(n_vertices: int, width: int, n_frames: int, workers: int = 1,
                     budget: int = 1 << 21) -> int:
    """Frames decoded per chunk: one (V, N, C) activation holds ≤ `budget` floats (8 MB), and
    there are a few chunks per worker so that the workers stay evenly loaded."""
    by_memory = max(1, budget // max(1, n_vertices * width))
    by_balance = max(4, -(-n_frames // (4 * max(1, workers))))
    return max(1, min(by_memory, by_balance))


def decode_frames(decoder: FrameDecoder, latent: torch.Tensor,
                  on_chunk: Callable[[int, int], None] | None = None,
                  chunk: int | None = None, pool: Executor | None = None, workers: int = 1,
                  sink: Callable[[int, torch.Tensor], None] | None = None) -> torch.Tensor | None:
    """(T, h) latents → (T, V, C_out) displacements, decoded chunk by chunk.

    With `pool` (of `workers` threads), chunks run concurrently (torch releases the GIL);
    `on_chunk` is called on the calling thread as chunks finish, and an exception it raises
    (e.g. a cancel) stops the chunks not yet started. With `sink`, nothing is kept and None is
    returned: each chunk goes to `sink(start, frames)` — frames (N, V, C_out) contiguous float32,
    the values the returned array would hold at [start, start + N) — on the thread that decoded
    it, as soon as it is done, so in any order and possibly from two threads at once; an
    exception it raises stops the run as one from `on_chunk` does.
    """
    t = latent.shape[0]
    step = chunk or frames_per_chunk(decoder.n_vertices, decoder.width, t, workers if pool else 1)
    out = None if sink is not None else torch.empty((t, decoder.n_vertices, decoder.net.config.c_out))

    def run(start: int) -> int:
        with torch.inference_mode():
            part = decoder.decode(latent[start:start + step])  # (V, N, C_out)
            if out is None:
                sink(start, part.permute(1, 0, 2).contiguous())
            else:
                out[start:start + part.shape[1]] = part.permute(1, 0, 2)
        return part.shape[1]

    starts = range(0, t, step)
    done = 0
    if pool is None:
        for start in starts:
            done += run(start)
            if on_chunk is not None:
                on_chunk(done, t)
        return out
    futures = [pool.submit(run, start) for start in starts]
    try:
        for future in as_completed(futures):
            done += future.result()
            if on_chunk is not None:
                on_chunk(done, t)
    finally:
        for future in futures:
            future.cancel()
        wait(futures)
    return out

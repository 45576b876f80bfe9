"""torch.distributed for training on several processes or machines (launched by `torchrun`).

Each rank reads its share of every optimiser step's samples and backpropagates them; the ranks'
gradients are then summed with one all-reduce (gloo on CPU, nccl on GPUs), as
DistributedDataParallel does. Why not the DDP wrapper itself: a training step backpropagates the
decoder a chunk of frames at a time (network.step_gradients, what keeps a step's memory O(V)),
i.e. several backward passes per forward, which DDP's reducer does not allow. Summing the
gradients once after them is the same all-reduce, done once per step.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist


@dataclass(frozen=True)
class World:
    rank: int = 0
    size: int = 1
    local_rank: int = 0
    device: str = "cpu"  # where collectives' tensors live (nccl: the GPU)

    @property
    def main(self) -> bool:
        return self.rank == 0

    @property
    def active(self) -> bool:
        return self.size > 1


def from_environment(device: torch.device) -> World:
    """Join the process group torchrun describes (RANK, WORLD_SIZE, ...); one process otherwise."""
    size = int(os.environ.get("WORLD_SIZE", "1"))
    if size <= 1:
        return World()
    if not dist.is_initialized():
        backend = "nccl" if device.type == "cuda" else "gloo"
        dist.init_process_group(backend=backend)
    return World(rank=dist.get_rank(), size=dist.get_world_size(), local_rank=int(os.environ.get("LOCAL_RANK", "0")),
                 device=str(device))


def sum_gradients(params: list[torch.nn.Parameter], world: World) -> None:
    """Sum every parameter's .grad over the ranks (a parameter no rank has a gradient for stays
    None, so Adam skips it exactly as in one process; one with a gradient on some rank only gets
    zeros on the others first)."""
    if not world.active:
        return
    device = params[0].device
    has = torch.tensor([p.grad is not None for p in params], dtype=torch.int32, device=device)
    dist.all_reduce(has)
    live = [p for p, n in zip(params, has.tolist()) if n > 0]
    for p in live:
        if p.grad is None:
            p.grad = torch.zeros_like(p)
    if not live:
        return
    flat = torch.cat([p.grad.reshape(-1) for p in live])
    dist.all_reduce(flat)
    offset = 0
    for p in live:
        n = p.numel()
        p.grad.copy_(flat[offset:offset + n].view_as(p))
        offset += n


def total(value: float, world: World) -> float:
    """Sum of a number over the ranks."""
    if not world.active:
        return value
    t = torch.tensor([value], dtype=torch.float64, device=world.device)
    dist.all_reduce(t)
    return float(t.item())


def barrier(world: World) -> None:
    if world.active:
        dist.barrier()


def leave(world: World) -> None:
    if world.active and dist.is_initialized():
        dist.destroy_process_group()

"""Multi-process plumbing shared by both trainers: the torchrun environment, DDP wrapping, reductions.

Launch one process per GPU (or several CPU processes) with torchrun, e.g.

    torchrun --nproc_per_node 4 -m train.cli fit --set data.shards=data/shards --out runs/a
    torchrun --nproc_per_node 4 -m pipeline.cli stereonet train MANIFEST --out runs/sn ...
    torchrun --nnodes 2 --node_rank 0 --master_addr HOST --nproc_per_node 8 -m train.cli fit ...

torchrun sets RANK / WORLD_SIZE / LOCAL_RANK; without them the run is a single process and none of
this does anything.  Backend: nccl when the process drives a GPU, gloo on CPU.  Only rank 0 writes
files (checkpoints, logs).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import torch
import torch.distributed as dist

from pipeline.base.devices import resolve_device

__all__ = ["DistContext", "setup_distributed", "cleanup_distributed", "wrap_model", "unwrap",
           "all_reduce_sum", "gather_floats"]


@dataclass(frozen=True)
class DistContext:
    rank: int
    world_size: int
    local_rank: int
    device: torch.device

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def _pick_device(pref: str, local_rank: int, world: int) -> torch.device:
    """run.device resolved (DeviceError, one line, when CUDA is asked for and unusable); under
    torchrun (world > 1) each process drives the GPU of its LOCAL_RANK, a single process the GPU
    asked for (cuda:N)."""
    device = resolve_device(pref, "run.device")
    return torch.device("cuda", local_rank) if device.type == "cuda" and world > 1 else device


def setup_distributed(device_pref: str = "auto") -> DistContext:
    """Read the torchrun environment; join the process group when WORLD_SIZE > 1."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    device = _pick_device(device_pref, local_rank, world)
    if device.type == "cuda":
        torch.cuda.set_device(device)
    if world > 1 and not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    return DistContext(rank, world, local_rank, device)


def cleanup_distributed() -> None:
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def wrap_model(model: torch.nn.Module, ctx: DistContext, find_unused: bool) -> torch.nn.Module:
    """DDP-wrap in a multi-process run.  `find_unused`: the sparse decoder may leave a level's head
    without gradient in a step (no mixed node above it), which plain DDP would wait for forever."""
    if not ctx.distributed:
        return model
    ids = [ctx.device.index] if ctx.device.type == "cuda" else None
    return torch.nn.parallel.DistributedDataParallel(model, device_ids=ids, find_unused_parameters=find_unused)


def all_reduce_sum(array: np.ndarray, ctx: DistContext) -> np.ndarray:
    """Sum a numeric array over ranks (identity in a single process)."""
    if not ctx.distributed:
        return array
    t = torch.as_tensor(np.asarray(array, dtype=np.float64), device=ctx.device)
    dist.all_reduce(t, op=dist.ReduceOp.SUM)
    return t.cpu().numpy().astype(np.asarray(array).dtype)


def gather_floats(values: list[float], ctx: DistContext) -> list[list[float]]:
    """Every rank's list of floats, on every rank (e.g. weight checksums, to check ranks agree)."""
    if not ctx.distributed:
        return [list(values)]
    t = torch.tensor(values, dtype=torch.float64, device=ctx.device)
    out = [torch.zeros_like(t) for _ in range(ctx.world_size)]
    dist.all_gather(out, t)
    return [o.cpu().tolist() for o in out]


def unwrap(model: torch.nn.Module) -> torch.nn.Module:
    """The network inside a DDP wrapper (its `.module`), or the model itself."""
    return model.module if hasattr(model, "module") else model

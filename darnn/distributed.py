"""Data-parallel runs under ``torchrun``: which rank this process is, the process group, and the few
collectives training needs. Outside torchrun (no WORLD_SIZE, or 1) every function is a no-op on a world
of one process, so single-process code paths stay as they are.

torchrun sets RANK, WORLD_SIZE and LOCAL_RANK (and the rendezvous address) in each process it starts;
``darnn.device.pick_device`` gives rank r the CUDA device LOCAL_RANK.
"""
from __future__ import annotations

import datetime
import hashlib
import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

from scenegen.errors import UserError


COLLECTIVE_TIMEOUT_S = 4 * 3600


@dataclass(frozen=True)
class World:
    rank: int = 0
    size: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        """Rank 0: the one process that writes checkpoints, logs, evaluations and tables."""
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.size > 1


def _env_int(env, name: str, default: int) -> int:
    try:
        return int(env.get(name, default))
    except ValueError:
        raise UserError(f"{name}={env.get(name)!r} in the environment is not an integer") from None


def world_from_env(env=None) -> World:
    env = os.environ if env is None else env
    w = World(_env_int(env, "RANK", 0), _env_int(env, "WORLD_SIZE", 1), _env_int(env, "LOCAL_RANK", 0))
    if w.size < 1 or not 0 <= w.rank < w.size:
        raise UserError(f"RANK={w.rank} and WORLD_SIZE={w.size} in the environment do not fit together")
    return w


def init(device: torch.device) -> World:
    """This process's World; joins the process group (NCCL on CUDA, gloo on CPU) the first time under torchrun."""
    w = world_from_env()
    if w.distributed and not dist.is_initialized():
        backend = "nccl" if device.type == "cuda" else "gloo"
        kwargs = {"device_id": device} if backend == "nccl" else {}
        # long: under darnn-bench run the other ranks wait while rank 0 alone evaluates, fuses and writes
        dist.init_process_group(backend, timeout=datetime.timedelta(seconds=COLLECTIVE_TIMEOUT_S), **kwargs)
    return w


def barrier() -> None:
    if dist.is_initialized():
        dist.barrier()


def mean_scalar(value: float, device: torch.device) -> float:
    """The mean of ``value`` over the ranks (the global batch's loss)."""
    if not dist.is_initialized():
        return value
    t = torch.tensor([value], dtype=torch.float64, device=device)
    dist.all_reduce(t)
    return float(t.item()) / dist.get_world_size()


def gather_objects(obj) -> list:
    """[obj of rank 0, obj of rank 1, ...] on every rank (picklable objects)."""
    if not dist.is_initialized():
        return [obj]
    out = [None] * dist.get_world_size()
    dist.all_gather_object(out, obj)
    return out


def broadcast_object(obj):
    """Rank 0's ``obj`` on every rank."""
    if not dist.is_initialized():
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=0)
    return box[0]


def weight_digest(model: torch.nn.Module) -> str:
    """sha256 of the parameters' bytes: data-parallel ranks apply the same averaged gradients to the same
    weights, so their digests are equal bit for bit, or the ranks diverged."""
    h = hashlib.sha256()
    with torch.no_grad():
        for p in model.parameters():
            h.update(p.detach().cpu().flatten().view(torch.uint8).numpy().tobytes())  # logical order, any layout
    return h.hexdigest()

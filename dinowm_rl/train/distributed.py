"""Data-parallel training under ``torchrun``: process group, shards, reductions, rank-0 writes.

``torchrun --nproc_per_node=N recipes/dinowm.py ...`` starts N copies of the recipe with
``RANK``/``WORLD_SIZE``/``LOCAL_RANK`` (and the rendezvous) in their environment;
:func:`init_distributed` joins them into one process group (NCCL on GPUs, gloo on CPU). Without
those variables everything here is a no-op for one process, so the single-process path is the
same code with ``world_size == 1``.

The trainer wraps the model's loss in :class:`torch.nn.parallel.DistributedDataParallel`; every
rank draws the same global batch order from the seed and keeps its slice
(:meth:`World.shard`), and losses are weighted so that averaged gradients equal those of the
global batch in one process (:meth:`World.loss_weight`).
"""
from __future__ import annotations

import datetime
import logging
import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

log = logging.getLogger(__name__)

#: how long a rank waits for the others at a barrier (rank 0 may generate and encode meanwhile)
BARRIER_TIMEOUT = datetime.timedelta(hours=12)


@dataclass(frozen=True)
class World:
    """This process's place among the ranks of a run (``rank 0 of 1`` without torchrun).

    Examples:
        >>> w = World(rank=1, world_size=2)
        >>> w.shard(torch.arange(5)).tolist(), w.is_main
        ([1, 3], False)
        >>> w.loss_weight(2, 5)  # 2 of the global batch's 5 windows: 2 * 2 / 5
        0.8
    """

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        """Rank 0: the one process that writes checkpoints, logs, plots and results."""
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    def shard(self, items: torch.Tensor) -> torch.Tensor:
        """This rank's slice of a global batch: every ``world_size``-th item from ``rank``."""
        return items[self.rank :: self.world_size]

    def loss_weight(self, local: int, global_: int) -> float:
        """Factor on a rank's mean loss over ``local`` items so that DDP's average over ranks is
        the mean over all ``global_`` items: ``local * world_size / global_``."""
        return local * self.world_size / global_

    def barrier(self) -> None:
        if self.distributed:
            dist.barrier()

    def sum(self, values: list[float]) -> list[float]:
        """Element-wise sum over ranks (float64 on the group's device)."""
        if not self.distributed:
            return list(values)
        t = torch.tensor(values, dtype=torch.float64, device=_collective_device())
        dist.all_reduce(t)
        return t.tolist()

    def gather(self, obj) -> list:
        """Every rank's ``obj``, in rank order (a one-element list in one process)."""
        if not self.distributed:
            return [obj]
        out = [None] * self.world_size
        dist.all_gather_object(out, obj)
        return out


def _collective_device() -> torch.device:
    if dist.get_backend() == "nccl":
        return torch.device("cuda", torch.cuda.current_device())
    return torch.device("cpu")


def world_from_env() -> World:
    """The ranks torchrun announced in the environment (``rank 0 of 1`` without them)."""
    env = os.environ
    return World(rank=int(env.get("RANK", 0)), world_size=int(env.get("WORLD_SIZE", 1)),
                 local_rank=int(env.get("LOCAL_RANK", 0)))


def init_distributed(device: torch.device) -> tuple[World, torch.device]:
    """Join torchrun's process group if there is one; returns this rank's :class:`World` and
    the device it trains on (``cuda:LOCAL_RANK`` when ``device`` is CUDA).

    NCCL on CUDA, gloo on CPU; a second call in the same process reuses the group.
    """
    world = world_from_env()
    if not world.distributed:
        return world, device
    if device.type == "cuda":
        device = torch.device("cuda", world.local_rank)
        torch.cuda.set_device(device)
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo", timeout=BARRIER_TIMEOUT)
        log.info("rank %d of %d joined the %s process group (device %s)", world.rank, world.world_size,
                 dist.get_backend(), device)
    return world, device


def shutdown_distributed() -> None:
    """Leave the process group (at the end of a rank's work)."""
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()

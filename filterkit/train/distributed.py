"""Data-parallel training under ``torchrun``: process group, device, sampler, DDP wrapping, rank-0 duties.

``filterkit train`` does not start processes itself. Run alone, it is one process; run as
``torchrun --nproc_per_node N -m filterkit train RECIPE`` (or ``torchrun --nnodes ... --rdzv-endpoint ...``), it
reads the environment torchrun sets (``RANK``, ``LOCAL_RANK``, ``WORLD_SIZE``, ``MASTER_ADDR``, ``MASTER_PORT``) and
joins the process group: ``gloo`` on the CPU, ``nccl`` on GPUs, one GPU per process (``cuda:LOCAL_RANK``).

A stage's ``batch_size`` is the global batch: each of the ``W`` processes takes ``batch_size / W`` clips per step
from a :class:`~torch.utils.data.DistributedSampler`, so a recipe means the same optimisation on any number of
processes. Rank 0 alone logs, writes checkpoints and validates; the others wait at a barrier.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import torch
import torch.distributed as dist
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DistributedSampler

from filterkit.arguments import DEVICES
from filterkit.errors import FilterkitError, RecipeError, RecipeIssue


@dataclass(frozen=True)
class Distributed:
    """Where this process stands in the job.

    Attributes:
        rank: global rank, 0 for a single process.
        local_rank: rank on this node (selects the GPU).
        world_size: number of processes.
        device: the device this process trains on.
        owns_group: this call initialised the process group (and :func:`teardown` destroys it).
    """

    rank: int = 0
    local_rank: int = 0
    world_size: int = 1
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))
    owns_group: bool = False

    @property
    def is_main(self) -> bool:
        """True on the process that logs and writes checkpoints (rank 0)."""
        return self.rank == 0

    @property
    def active(self) -> bool:
        """True when more than one process trains."""
        return self.world_size > 1


def pick_device(preference: str, local_rank: int = 0) -> torch.device:
    """The training device for a recipe's ``device`` (``auto`` | ``cpu`` | ``cuda``).

    Raises:
        RecipeError: ``device: cuda`` on a machine without a usable GPU.
        FilterkitError: another ``preference``, or more processes on this machine than it has GPUs (one GPU per
            process).
    """
    if preference not in DEVICES:
        raise FilterkitError(f"device: expected one of {', '.join(DEVICES)}, got {preference!r}")
    if preference == "cuda" and not torch.cuda.is_available():
        raise RecipeError([RecipeIssue(None, None, "device", "is 'cuda' but no CUDA device is available")])
    if preference == "cpu" or not torch.cuda.is_available():
        return torch.device("cpu")
    if local_rank >= torch.cuda.device_count():
        raise FilterkitError(f"LOCAL_RANK {local_rank}, but this machine shows {torch.cuda.device_count()} GPU(s): "
                             "start at most one process per GPU (torchrun --nproc_per_node)")
    return torch.device("cuda", local_rank)


def setup(preference: str = "auto") -> Distributed:
    """Joins the ``torchrun`` process group when ``WORLD_SIZE > 1``, else describes a single process.

    Args:
        preference: the recipe's ``device``.
    """
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    rank, local_rank = int(os.environ.get("RANK", "0")), int(os.environ.get("LOCAL_RANK", "0"))
    device = pick_device(preference, local_rank)
    if world_size == 1:
        return Distributed(device=device)
    if device.type == "cuda":
        torch.cuda.set_device(device)
    owns = not dist.is_initialized()
    if owns:
        dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo", init_method="env://",
                                rank=rank, world_size=world_size, device_id=device if device.type == "cuda" else None)
    return Distributed(rank, local_rank, world_size, device, owns)


def teardown(ctx: Distributed) -> None:
    """Destroys the process group if :func:`setup` created it."""
    if ctx.owns_group and dist.is_initialized():
        dist.destroy_process_group()


def barrier(ctx: Distributed) -> None:
    """Waits for every process (no-op for one process)."""
    if ctx.active:
        dist.barrier()


def per_rank_batch(batch_size: int, ctx: Distributed, loc: str) -> int:
    """The clips each process takes per step from the stage's global ``batch_size``.

    Raises:
        RecipeError: ``batch_size`` is not a multiple of the number of processes.
    """
    if batch_size % ctx.world_size:
        raise RecipeError([RecipeIssue(None, None, loc, f"global batch {batch_size} does not split over "
                                                        f"{ctx.world_size} processes; use a multiple of it")])
    return batch_size // ctx.world_size


def sampler(dataset: torch.utils.data.Dataset, ctx: Distributed, seed: int, shuffle: bool = True
            ) -> DistributedSampler:
    """This rank's share of the dataset, reshuffled per epoch from ``seed`` (also used for a single process, so
    one process with batch ``B`` sees the same clips per step as ``W`` processes with ``B / W`` each, as long as
    ``len(dataset)`` is a multiple of ``W``: otherwise each epoch drops its last ``len(dataset) % W`` clips)."""
    return DistributedSampler(dataset, num_replicas=ctx.world_size, rank=ctx.rank, shuffle=shuffle, seed=seed,
                              drop_last=True)


def wrap(module: nn.Module, ctx: Distributed, find_unused_parameters: bool) -> nn.Module:
    """Wraps a module in :class:`DistributedDataParallel` when several processes train.

    Args:
        module: the stage objective (its ``forward`` runs the model and returns the loss terms).
        ctx: this process.
        find_unused_parameters: some trainable parameters get no gradient in this stage (DDP must look for them).
    """
    if not ctx.active:
        return module
    device_ids = [ctx.device.index] if ctx.device.type == "cuda" else None
    return DistributedDataParallel(module, device_ids=device_ids, find_unused_parameters=find_unused_parameters)


def mean_over_ranks(values: torch.Tensor, ctx: Distributed) -> torch.Tensor:
    """Mean of a tensor over all processes (the tensor itself for one process)."""
    if not ctx.active:
        return values
    values = values.clone()
    dist.all_reduce(values, op=dist.ReduceOp.SUM)
    return values / ctx.world_size


def any_rank(flag: bool, ctx: Distributed) -> bool:
    """True if ``flag`` is true on any process (so that all processes take the same branch)."""
    if not ctx.active:
        return flag
    t = torch.tensor([1.0 if flag else 0.0], device=ctx.device if ctx.device.type == "cuda" else "cpu")
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return bool(t.item())


def gather_objects(obj: Any, ctx: Distributed) -> list[Any]:
    """``obj`` of every rank, in rank order (a one-element list for one process)."""
    if not ctx.active:
        return [obj]
    out: list[Any] = [None] * ctx.world_size
    dist.all_gather_object(out, obj)
    return out

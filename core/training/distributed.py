"""Data-parallel training with torch DistributedDataParallel, launched by torchrun.

``torchrun --standalone --nproc_per_node=N -m speech_gestures train-vae ...`` starts N processes with
``RANK``, ``WORLD_SIZE`` and ``LOCAL_RANK`` set; :func:`process_group` joins them (gloo on CPU, NCCL
on CUDA). Without those variables it is one process (rank 0 of 1) and nothing is initialised.

Batches: :func:`global_batches` gives every rank the same sequence of global batches (one seeded
permutation of the windows), whatever N; :func:`rank_chunks` cuts a rank's share into micro-batches
(gradient accumulation) with the same count on every rank, and the loss weight of each so that the
gradient DDP averages is the mean over the global batch. So one process with batch 2B and two with
B each compute the same gradients.

The RQ-VAE's codebook is not a parameter: models/rqvae.py all-reduces its EMA statistics and
broadcasts initialisation and dead-code resets from rank 0 whenever a process group is running.
"""

from __future__ import annotations

import contextlib
import logging
import os
from dataclasses import dataclass
from typing import Iterator

import numpy as np
import torch
import torch.distributed as dist

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class World:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def world_from_env() -> World:
    """The rank layout torchrun put in the environment (rank 0 of 1 without torchrun)."""
    return World(int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1)),
                 int(os.environ.get("LOCAL_RANK", 0)))


@contextlib.contextmanager
def process_group(device: torch.device | str = "cpu") -> Iterator[World]:
    """Join torchrun's process group for the duration of one training stage (if started by torchrun
    with more than one process, and none is running yet); leaves it afterwards."""
    world = world_from_env()
    owned = world.distributed and not dist.is_initialized()
    if owned:
        backend = "nccl" if torch.device(device).type == "cuda" else "gloo"
        dist.init_process_group(backend)
        log.info("rank %d of %d joined (%s)", world.rank, world.world_size, backend)
    try:
        yield world
        if owned:
            dist.barrier()  # finished: wait for every rank. After an error, no barrier: the rank
                            # exits, and torchrun stops the others instead of all of them hanging.
    finally:
        if owned:
            dist.destroy_process_group()


def barrier(world: World) -> None:
    if world.distributed and dist.is_initialized():
        dist.barrier()


def global_batches(n: int, batch_size: int, gen: torch.Generator, world_size: int = 1) -> Iterator[np.ndarray]:
    """Global batches of window indices: one permutation of ``n`` drawn from ``gen`` (the same on every
    rank), cut into ``batch_size`` pieces. A last piece smaller than ``world_size`` is dropped (a rank
    would get nothing to train on)."""
    order = torch.randperm(n, generator=gen).numpy()
    for i in range(0, n, batch_size):
        idx = order[i:i + batch_size]
        if len(idx) >= world_size:
            yield idx


def rank_chunks(idx: np.ndarray, world: World, micro_batch: int = 0) -> list[tuple[np.ndarray, float]]:
    """This rank's micro-batches of global batch ``idx`` and the weight of each one's mean loss.

    The global batch is cut into ``world_size`` contiguous shares, a share into micro-batches of at
    most about ``micro_batch`` windows (0: one micro-batch), the same number on every rank (the
    RQ-VAE updates its codebook once per global batch: ``accumulate_updates``). Weight
    ``len(chunk) * N / len(idx)``: DDP divides the summed gradients by N, which leaves the mean over
    the global batch.
    """
    shares = np.array_split(idx, world.world_size)
    smallest = min(len(s) for s in shares)
    count = max(1, -(-smallest // micro_batch)) if micro_batch > 0 else 1
    chunks = [c for c in np.array_split(shares[world.rank], count)]
    return [(c, len(c) * world.world_size / len(idx)) for c in chunks]


def wrap(module: torch.nn.Module, world: World, device: torch.device, find_unused: bool = False) -> torch.nn.Module:
    """``module`` in DistributedDataParallel when distributed (buffers are synchronised by the model
    itself: the RQ-VAE codebook), else as it is. ``find_unused``: some parameters may get no gradient
    in a step (the prior's null condition without condition dropout)."""
    if not world.distributed:
        return module
    ids = [device.index if device.index is not None else world.local_rank] if device.type == "cuda" else None
    return torch.nn.parallel.DistributedDataParallel(module, device_ids=ids, broadcast_buffers=False,
                                                     find_unused_parameters=find_unused)


def no_sync(model: torch.nn.Module, last: bool):
    """Skip DDP's gradient all-reduce on every micro-batch but the last of a step."""
    if last or not isinstance(model, torch.nn.parallel.DistributedDataParallel):
        return contextlib.nullcontext()
    return model.no_sync()


def all_reduce_sum(values: np.ndarray, world: World, device: torch.device | str = "cpu") -> np.ndarray:
    """Sum of a small float array over the ranks (the logged loss sums); NCCL needs it on the GPU."""
    if not world.distributed:
        return values
    t = torch.as_tensor(np.asarray(values, np.float64), device=device)
    dist.all_reduce(t)
    return t.cpu().numpy()

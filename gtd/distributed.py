"""Data parallelism over the processes that ``torchrun`` starts (DistributedDataParallel).

``torchrun --nproc-per-node K -m gtd train ...`` starts K processes per node; each one reads
its rank from torchrun's environment (``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``,
``LOCAL_WORLD_SIZE``). Without torchrun, a process is alone (:data:`SINGLE`) and nothing here
communicates. The rules, shared by training (:mod:`gtd.train`) and evaluation:

- Backend: ``nccl`` on CUDA (process ``LOCAL_RANK`` of a node on ``cuda:LOCAL_RANK``),
  ``gloo`` on the CPU.
- Training samples: torch's ``DistributedSampler`` (see :func:`gtd.data.make_loader`), the
  same global order for any process count; rank ``r`` takes every K-th index from ``r``.
- Evaluation rows: rank ``r`` scores rows ``r, r + K, r + 2K, ...`` (no padding, no row twice);
  :func:`all_gather` brings every rank's rows together, sorted back into row order by the caller.
- Only rank 0 writes files; every rank computes the same summaries from the gathered rows.

A failed or killed process ends the run: torchrun stops the others (a collective with a dead
peer raises in the survivors), and rank 0's files are the last ones written whole.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist
from torch import nn

log = logging.getLogger(__name__)


class DistributedError(ValueError):
    """A distributed launch that cannot run (the message says how to fix it)."""


@dataclass(frozen=True)
class Dist:
    """This process's place in the run.

    rank: 0 .. world_size - 1 (global). world_size: processes of the run. local_rank: the
    process's index on its node (its GPU). backend: ``"gloo"`` or ``"nccl"``; ``""`` when the
    process runs alone without torchrun. owns_group: whether :func:`setup` created the process
    group (and :func:`teardown` destroys it).
    """

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    backend: str = ""
    owns_group: bool = False

    @property
    def enabled(self) -> bool:
        """Launched by torchrun (even with one process): collectives and the distributed sampler are used."""
        return bool(self.backend)

    @property
    def is_main(self) -> bool:
        """Rank 0: the process that writes files, logs and shows progress."""
        return self.rank == 0

    @property
    def shard(self) -> tuple[int, int] | None:
        """``(rank, world_size)`` when distributed, else None (the argument of :func:`gtd.data.make_loader`)."""
        return (self.rank, self.world_size) if self.enabled else None


SINGLE = Dist()


def launched() -> bool:
    """Whether this process was started by torchrun (``TORCHELASTIC_RUN_ID`` is set)."""
    return dist.is_available() and dist.is_torchelastic_launched()


def setup(device: torch.device) -> tuple[Dist, torch.device]:
    """Join the run when launched by torchrun; returns this process's :class:`Dist` and device.

    ``device`` is the parsed ``--device``: under torchrun ``cuda`` (no index) becomes
    ``cuda:LOCAL_RANK`` and the backend is ``nccl``; ``cpu`` uses ``gloo``. An existing process
    group (a caller that initialised torch.distributed itself) is joined as it is.

    Raises:
        DistributedError: more processes on a node than GPUs, or one GPU index for several processes.
    """
    if not launched():
        return SINGLE, device
    rank, world = int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"])
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    local_world = int(os.environ.get("LOCAL_WORLD_SIZE", "1"))
    if device.type == "cuda":
        if device.index is not None and local_world > 1:
            raise DistributedError(f"--device {device}: the {local_world} processes of this node would share "
                                   "one GPU; give --device cuda (process LOCAL_RANK takes cuda:LOCAL_RANK)")
        if device.index is None:
            if local_world > torch.cuda.device_count():
                raise DistributedError(f"{local_world} processes on this node but {torch.cuda.device_count()} "
                                       "CUDA device(s): use --nproc-per-node <= the GPU count")
            device = torch.device("cuda", local_rank)
        torch.cuda.set_device(device)
    backend = "nccl" if device.type == "cuda" else "gloo"
    owns = not dist.is_initialized()
    if owns:
        dist.init_process_group(backend=backend, device_id=device if device.type == "cuda" else None)
    else:
        backend = dist.get_backend()
    log.info("rank %d of %d (local rank %d), backend %s, device %s", rank, world, local_rank, backend, device)
    return Dist(rank=rank, world_size=world, local_rank=local_rank, backend=backend, owns_group=owns), device


def teardown(d: Dist) -> None:
    """Leave the run (destroy the process group that :func:`setup` created)."""
    if d.owns_group and dist.is_initialized():
        dist.destroy_process_group()


def barrier(d: Dist) -> None:
    """Wait for every process (no-op alone)."""
    if d.enabled:
        dist.barrier()


def all_gather(d: Dist, obj: Any) -> list[Any]:
    """Every rank's ``obj`` (any picklable value), in rank order, on every rank; ``[obj]`` alone."""
    if not d.enabled:
        return [obj]
    out: list[Any] = [None] * d.world_size
    dist.all_gather_object(out, obj)
    return out


def sum_over_ranks(d: Dist, values: dict[str, float]) -> dict[str, float]:
    """The sum over ranks of each value (float64; every rank has the same keys)."""
    if not d.enabled or not values:
        return dict(values)
    keys = sorted(values)
    t = torch.tensor([float(values[k]) for k in keys], dtype=torch.float64)
    if d.backend == "nccl":
        t = t.cuda()
    dist.all_reduce(t)
    return dict(zip(keys, t.cpu().tolist(), strict=True))


def broadcast_buffers(d: Dist, model: nn.Module) -> None:
    """Give every rank rank 0's buffers (BatchNorm's running statistics): each rank updated its own
    copy on its own part of the last batch, and rank 0's are the ones its checkpoints keep."""
    if not d.enabled:
        return
    for b in model.buffers():
        dist.broadcast(b, src=0)


__all__ = ["SINGLE", "Dist", "DistributedError", "all_gather", "barrier", "broadcast_buffers",
           "launched", "setup", "sum_over_ranks", "teardown"]

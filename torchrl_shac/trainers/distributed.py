"""Data-parallel SHAC on ``torch.distributed``: each rank simulates its own worlds on its own device.

Launched by ``torchrun --nproc-per-node K examples/train_shac_asam.py ...`` (which sets ``RANK``,
``WORLD_SIZE``, ``LOCAL_RANK``, ``MASTER_ADDR``/``MASTER_PORT``). What the trainer does with it:

* gradients of the actor and the critic are averaged across ranks *before* clipping, so every
  rank clips and steps the same gradient; SHAC-ASAM's ascent direction is built from the averaged
  gradient, so the perturbation is the same on every rank;
* the observation statistics merge every rank's window (exact parallel mean/variance merge);
* parameters start equal (rank 0's are broadcast), exploration noise and initial states differ
  per rank (seed ``seed + 7919 * rank`` for torch and the env, so that seed 1's rank 0 does not
  repeat seed 0's rank 1);
* rank 0 alone logs, evaluates and writes checkpoints; a checkpoint holds every rank's carried
  state and RNG states, so resuming continues every rank exactly. The training-episode reward
  and ``nonfinite_resets`` that it logs and writes to ``summary.json`` are rank 0's worlds' (the
  updates use every rank's).
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist

__all__ = ["DistributedContext"]


@dataclass
class DistributedContext:
    """Rank, world size and the collective helpers the trainer needs (no-ops for one process)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @classmethod
    def from_environment(cls, device: str) -> DistributedContext:
        """Join the process group that ``torchrun`` describes (or return a single-process context).

        Uses NCCL for CUDA devices and gloo for the CPU. Already-initialised groups are reused.
        """
        world = int(os.environ.get("WORLD_SIZE", "1"))
        if world <= 1 and not (dist.is_available() and dist.is_initialized()):
            return cls()
        if str(device).startswith("cuda"):
            torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
        if not dist.is_initialized():
            backend = "nccl" if str(device).startswith("cuda") else "gloo"
            dist.init_process_group(backend=backend)
        return cls(rank=dist.get_rank(), world_size=dist.get_world_size(),
                   local_rank=int(os.environ.get("LOCAL_RANK", dist.get_rank())))

    @property
    def enabled(self) -> bool:
        """Whether more than one process takes part."""
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        """Rank 0: the one that logs, evaluates and checkpoints."""
        return self.rank == 0

    def device(self, device: str) -> str:
        """``cuda`` / ``cuda:N`` become this rank's GPU (``cuda:LOCAL_RANK``) when distributed."""
        if self.enabled and str(device).startswith("cuda"):
            return f"cuda:{self.local_rank}"
        return str(device)

    def average_gradients(self, params: Iterable[torch.nn.Parameter]) -> None:
        """All-reduce-average ``p.grad`` over ranks (one flat buffer; missing grads count as zero)."""
        if not self.enabled:
            return
        params = list(params)
        grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in params]
        flat = torch.cat([g.reshape(-1) for g in grads])
        dist.all_reduce(flat, op=dist.ReduceOp.SUM)
        flat /= self.world_size
        offset = 0
        for p, g in zip(params, grads, strict=True):
            n = g.numel()
            p.grad = flat[offset:offset + n].view_as(p).clone()
            offset += n

    def broadcast_parameters(self, tensors: Iterable[torch.Tensor]) -> None:
        """Copy rank 0's values into every rank's tensors (parameters and buffers)."""
        if not self.enabled:
            return
        with torch.no_grad():
            for t in tensors:
                dist.broadcast(t.data, src=0)

    def global_moments(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Mean, (population) variance and count of the rows of ``x`` over all ranks (float64)."""
        x = x.detach().reshape(-1, x.shape[-1]).to(torch.float64)
        x = x[torch.isfinite(x).all(-1)]
        stats = torch.cat([torch.tensor([float(x.shape[0])], dtype=torch.float64, device=x.device),
                           x.sum(0), (x * x).sum(0)])
        if self.enabled:
            dist.all_reduce(stats, op=dist.ReduceOp.SUM)
        count, s, s2 = stats[0], stats[1:1 + x.shape[-1]], stats[1 + x.shape[-1]:]
        mean = s / count.clamp_min(1.0)
        var = (s2 / count.clamp_min(1.0) - mean**2).clamp_min(0.0)
        return mean, var, count

    def gather_to_main(self, obj: Any) -> list[Any] | None:
        """Every rank's ``obj`` on rank 0 (``None`` elsewhere); ``[obj]`` for one process."""
        if not self.enabled:
            return [obj]
        out = [None] * self.world_size if self.is_main else None
        dist.gather_object(obj, out, dst=0)
        return out

    def barrier(self) -> None:
        """Wait for every rank (no-op for one process)."""
        if self.enabled:
            dist.barrier()

"""Running mean / variance of observations (parallel Welford / Chan et al. merge)."""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["RunningMeanStd"]


class RunningMeanStd(nn.Module):
    """Running per-feature mean and variance, updated with batches and mergeable across ranks.

    SHAC normalises observations with these statistics frozen for the whole window, then updates
    them with the window's raw observations (DiffRL's ``obs_rms``).

    Args:
        shape: feature shape.

    Keyword Args:
        epsilon: initial pseudo-count (avoids a division by zero before the first update).

    Examples:
        >>> import torch
        >>> rms = RunningMeanStd(2)
        >>> rms.update(torch.tensor([[1.0, 2.0], [3.0, 6.0]]))
        >>> [round(v, 3) for v in rms.mean.tolist()]
        [2.0, 4.0]
    """

    def __init__(self, shape: int | tuple[int, ...], *, epsilon: float = 1e-4) -> None:
        super().__init__()
        shape = (shape,) if isinstance(shape, int) else tuple(shape)
        self.register_buffer("mean", torch.zeros(shape, dtype=torch.float64))
        self.register_buffer("var", torch.ones(shape, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(float(epsilon), dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """Merge the statistics of ``x`` (``[..., *shape]``; non-finite rows are ignored)."""
        x = x.detach().reshape(-1, *self.mean.shape).to(torch.float64)
        x = x[torch.isfinite(x.reshape(x.shape[0], -1)).all(-1)]
        if x.shape[0] == 0:
            return
        self.merge(x.mean(0), x.var(0, unbiased=False), torch.tensor(float(x.shape[0]), dtype=torch.float64))

    @torch.no_grad()
    def merge(self, mean: torch.Tensor, var: torch.Tensor, count: torch.Tensor) -> None:
        """Merge externally computed batch statistics (e.g. from another rank)."""
        mean, var = mean.to(self.mean), var.to(self.var)
        count = count.to(self.count)
        delta = mean - self.mean
        total = self.count + count
        new_mean = self.mean + delta * count / total
        m2 = self.var * self.count + var * count + delta**2 * self.count * count / total
        self.mean.copy_(new_mean)
        self.var.copy_(m2 / total)
        self.count.copy_(total)

    def std(self, eps: float = 1e-5) -> torch.Tensor:
        """``sqrt(var + eps)`` in float32 (DiffRL's normaliser denominator)."""
        return torch.sqrt(self.var + eps).to(torch.float32)

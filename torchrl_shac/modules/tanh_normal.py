"""``tanh(Normal(loc, scale))``: SHAC's action distribution, without host synchronisations.

TorchRL's :class:`torchrl.modules.TanhNormal` builds its ``low`` / ``high`` bounds as device
tensors from Python floats on every construction (a host-to-device copy) and then branches on
``(high != 1).any()`` (a device-to-host read, i.e. a synchronisation); the SHAC actor builds one
distribution per env step, so on a GPU each step waited for the GPU to drain, and neither operation
can be captured in a CUDA graph. SHAC's actions live in ``[-1, 1]``, which needs no bounds at all:
this class is ``tanh`` of an independent Normal and nothing else. It samples the same values as
TorchRL's ``TanhNormal(loc, scale, low=-1, high=1)`` from the same random state (the same base
distribution and the same numerically safe ``tanh``), with the same gradients.
"""

from __future__ import annotations

import torch
from torch import distributions as D

try:  # TorchRL's tanh that stays strictly inside (-1, 1), so that log_prob stays finite
    from torchrl.modules.distributions.continuous import SafeTanhTransform as _Tanh
except ImportError:  # pragma: no cover - a TorchRL without it: the plain transform
    _Tanh = D.TanhTransform

__all__ = ["TanhNormal"]


class TanhNormal(D.TransformedDistribution):
    """``tanh(x)``, ``x ~ Normal(loc, scale)`` independently per action dimension, on ``(-1, 1)``.

    Argument validation is off (checking ``scale > 0`` would read the device), so pass a positive
    ``scale``. ``deterministic_sample`` (TorchRL's deterministic exploration) is ``tanh(loc)``.

    Args:
        loc: the Normal's mean, ``[..., action_dim]``.
        scale: its standard deviation, broadcastable to ``loc``, positive.

    Examples:
        >>> import torch
        >>> dist = TanhNormal(torch.zeros(4, 2), torch.ones(4, 2))
        >>> a = dist.rsample()
        >>> a.shape, bool((a.abs() < 1).all())
        (torch.Size([4, 2]), True)
        >>> dist.deterministic_sample
        tensor([[0., 0.],
                [0., 0.],
                [0., 0.],
                [0., 0.]])
        >>> dist.log_prob(a).shape
        torch.Size([4])
    """

    has_rsample = True

    def __init__(self, loc: torch.Tensor, scale: torch.Tensor) -> None:
        base = D.Independent(D.Normal(loc, scale, validate_args=False), 1, validate_args=False)
        super().__init__(base, [_Tanh()], validate_args=False)

    @property
    def loc(self) -> torch.Tensor:
        """The Normal's mean (before ``tanh``)."""
        return self.base_dist.base_dist.loc

    @property
    def scale(self) -> torch.Tensor:
        """The Normal's standard deviation (before ``tanh``)."""
        return self.base_dist.base_dist.scale

    @property
    def deterministic_sample(self) -> torch.Tensor:
        """``tanh(loc)``, the action of the deterministic policy."""
        return self.transforms[0](self.loc)

    @property
    def support(self):
        return D.constraints.interval(-1.0, 1.0)

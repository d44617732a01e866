"""TorchRL transforms for robustness evaluation: action noise and physics variation.

* :class:`NoisyActionTransform`: ``a' = (1 - lam) * clip(a, low, high) + lam * U(low, high)`` on the
  action that reaches the env (any TorchRL env with a bounded continuous action).
* :class:`PhysicsVariation`: per-world physics parameters ``("params", name)`` set at reset (fixed
  values, a grid of values with repeats, or domain randomisation).
"""

from __future__ import annotations

from torchrl_shac.transforms.action_noise import NoisyActionTransform
from torchrl_shac.transforms.physics import PhysicsVariation

__all__ = ["NoisyActionTransform", "PhysicsVariation"]

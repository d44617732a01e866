"""TorchRL transforms for robustness evaluation: action noise and physics variation.

* :class:`NoisyActionTransform`: ``a' = (1 - lam) * clip(a, low, high) + lam * U(low, high)`` on the
  action that reaches the env (any TorchRL env with a bounded continuous action).
* :class:`PhysicsVariation`: per-world physics parameters ``("params", name)`` set at reset (fixed
  values, a grid of values with repeats, or domain randomisation).
* :class:`StandardObservationNorm`: TorchRL's ``ObservationNorm`` in its standard-normal form without
  a device read per call (SHAC's frozen-statistics observation normalisation).
"""

from __future__ import annotations

from torchrl_shac.transforms.action_noise import NoisyActionTransform
from torchrl_shac.transforms.observation_norm import StandardObservationNorm
from torchrl_shac.transforms.physics import PhysicsVariation

__all__ = ["NoisyActionTransform", "PhysicsVariation", "StandardObservationNorm"]

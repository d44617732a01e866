"""torchrl_shac: first-order policy optimisation through differentiable Warp physics, for TorchRL.

Subpackages: :mod:`torchrl_shac.envs` (differentiable Warp envs), :mod:`torchrl_shac.objectives`
(the SHAC loss), :mod:`torchrl_shac.optim` (SAM / ASAM), :mod:`torchrl_shac.transforms` (action noise,
physics variation), :mod:`torchrl_shac.trainers` (SHAC and SHAC-ASAM training) and
:mod:`torchrl_shac.evaluation` (robustness sweeps).
"""

from torchrl_shac import gym  # noqa: F401  (registers the torchrl_shac/... Gymnasium ids, lazily)

__version__ = "0.1.0"

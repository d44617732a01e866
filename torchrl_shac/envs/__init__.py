"""Differentiable Warp environments as TorchRL ``EnvBase``.

``make_env(name, num_envs=..., device=...)`` builds a registered env; ``WarpEnv`` is the base class
of all of them (see :mod:`torchrl_shac.envs.base` for the contract).
"""

from torchrl_shac.envs.base import WarpEnv, resolve_device
from torchrl_shac.envs.cartpole import CartpoleSwingUpEnv
from torchrl_shac.envs.registry import get_env_class, list_envs, make_env, register_env

__all__ = ["WarpEnv", "CartpoleSwingUpEnv", "make_env", "register_env", "list_envs", "get_env_class", "resolve_device"]

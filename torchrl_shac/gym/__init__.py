"""Gymnasium adapters of the differentiable Warp envs, and their Gymnasium ids.

``import torchrl_shac`` registers, without importing torch, Warp or Newton (the entry points are
strings that Gymnasium resolves on first use):

* ``torchrl_shac/CartpoleSwingUp-v0``: ``make_env("cartpole_swingup")``
* ``torchrl_shac/Ant-v0``: ``make_env("ant")``
* ``torchrl_shac/Humanoid-v0``: ``make_env("humanoid")``

* ``gymnasium.make_vec(id, num_envs=N, **kwargs)`` builds a :class:`WarpVectorEnv` (one batched
  Warp env of ``N`` worlds, next-step autoreset by default) through :func:`make_vector_env`.
* ``gymnasium.make(id, **kwargs)`` builds a single :class:`WarpGymEnv` (one world) through
  :func:`make_gym_env`; ``gymnasium.make_vec(id, N, vectorization_mode="sync")`` then gives
  Gymnasium's own ``SyncVectorEnv`` of such envs, which behaves like the batched one (slower).

Keyword arguments (``device=``, ``array_type="torch"``, ``seed=``, ``episode_length=`` and the
env's own, e.g. ``early_termination=``) are forwarded; see :func:`make_vector_env`.

Examples:
    >>> import gymnasium
    >>> import torchrl_shac  # registers the ids
    >>> "torchrl_shac/Ant-v0" in gymnasium.registry
    True
    >>> envs = gymnasium.make_vec("torchrl_shac/CartpoleSwingUp-v0", num_envs=4, seed=0)
    >>> obs, info = envs.reset(seed=0)
    >>> obs.shape, envs.single_action_space.shape
    ((4, 5), (1,))
    >>> envs.metadata["autoreset_mode"]
    <AutoresetMode.NEXT_STEP: 'NextStep'>
    >>> envs.close()
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import gymnasium

if TYPE_CHECKING:  # pragma: no cover
    from torchrl_shac.gym.vector_env import WarpGymEnv, WarpVectorEnv, make_gym_env, make_vector_env

__all__ = ["GYMNASIUM_IDS", "WarpVectorEnv", "WarpGymEnv", "make_vector_env", "make_gym_env", "register_gymnasium_envs"]

#: Gymnasium id -> registered env name of :func:`torchrl_shac.envs.make_env`.
GYMNASIUM_IDS: dict[str, str] = {
    "torchrl_shac/CartpoleSwingUp-v0": "cartpole_swingup",
    "torchrl_shac/Ant-v0": "ant",
    "torchrl_shac/Humanoid-v0": "humanoid",
}

_LAZY_ATTRS = {"WarpVectorEnv", "WarpGymEnv", "make_vector_env", "make_gym_env"}


def register_gymnasium_envs() -> None:
    """Register :data:`GYMNASIUM_IDS` with Gymnasium (idempotent; imports nothing heavy)."""
    for env_id, name in GYMNASIUM_IDS.items():
        if env_id in gymnasium.registry:
            continue
        gymnasium.register(
            id=env_id,
            entry_point="torchrl_shac.gym.vector_env:make_gym_env",
            vector_entry_point="torchrl_shac.gym.vector_env:make_vector_env",
            # the env truncates its episodes itself (``episode_length``): no TimeLimit wrapper
            max_episode_steps=None,
            disable_env_checker=False,
            kwargs={"env_name": name},
        )


def __getattr__(name: str) -> Any:
    # the adapter classes import torch and the envs: load them on first use only
    if name in _LAZY_ATTRS:
        from torchrl_shac.gym import vector_env

        return getattr(vector_env, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


register_gymnasium_envs()

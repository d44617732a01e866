"""A registry of environment names for :func:`make_env`."""

from __future__ import annotations

import importlib
import importlib.util
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import torch

if TYPE_CHECKING:  # pragma: no cover
    from torchrl_shac.envs.base import WarpEnv

__all__ = ["register_env", "make_env", "list_envs", "get_env_class"]

_REGISTRY: dict[str, type] = {}
# envs whose modules import heavy dependencies (Newton) are imported on first use
_LAZY: dict[str, str] = {
    "ant": "torchrl_shac.envs.ant",
    "humanoid": "torchrl_shac.envs.humanoid",
    "hopper": "torchrl_shac.envs.hopper",
    "cheetah": "torchrl_shac.envs.cheetah",
}


def register_env(name: str) -> Callable[[type], type]:
    """Class decorator registering a :class:`~torchrl_shac.envs.WarpEnv` subclass under ``name``."""

    def deco(cls: type) -> type:
        if name in _REGISTRY and _REGISTRY[name] is not cls:
            raise ValueError(f"env name {name!r} is already registered to {_REGISTRY[name].__name__}.")
        _REGISTRY[name] = cls
        cls.env_name = name
        return cls

    return deco


def list_envs() -> list[str]:
    """Registered env names (including lazily imported ones that exist), sorted."""
    return sorted(set(_REGISTRY) | {k for k, m in _LAZY.items() if importlib.util.find_spec(m) is not None})


def get_env_class(name: str) -> type:
    """The class registered under ``name`` (importing its module on first use)."""
    if name not in _REGISTRY and name in _LAZY and importlib.util.find_spec(_LAZY[name]) is not None:
        importlib.import_module(_LAZY[name])
    if name not in _REGISTRY:
        raise ValueError(f"unknown env {name!r}; registered envs: {list_envs()}.")
    return _REGISTRY[name]


def make_env(name: str, *, num_envs: int, device: torch.device | str = "cpu", **kwargs: Any) -> WarpEnv:
    """Build a registered env.

    Args:
        name: a registered name, e.g. ``"cartpole_swingup"``, ``"ant"``, ``"humanoid"``.

    Keyword Args:
        num_envs: number of parallel worlds.
        device: ``"cpu"`` or ``"cuda:N"``.
        **kwargs: forwarded to the env's constructor (``seed``, ``requires_grad``, ...).

    Raises:
        ValueError: for an unknown name (the message lists the known ones).
    """
    return get_env_class(name)(num_envs=num_envs, device=device, **kwargs)

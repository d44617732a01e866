"""Robustness sweeps: reward vs action noise, vs friction, and over (ke, kd) grids.

Every sweep is **one batched rollout**: the worlds of a single env are split into sweep points
(``rollouts`` worlds per point), each point's value is set per world (a per-world noise strength
for :class:`~torchrl_shac.transforms.NoisyActionTransform`, a grid of
:class:`~torchrl_shac.transforms.PhysicsVariation` for contact parameters), and the first-episode
return of every world is recorded. The result is a tensor ``[*points, rollouts]``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torchrl.envs import Compose, TransformedEnv

from torchrl_shac.envs import make_env
from torchrl_shac.trainers.shac import evaluate_policy
from torchrl_shac.transforms import NoisyActionTransform, PhysicsVariation

__all__ = ["DEFAULT_NOISE_LEVELS", "action_noise_sweep", "physics_sweep", "summarize"]

#: The paper's noise strengths: 0, 0.05, ..., 0.5.
DEFAULT_NOISE_LEVELS = tuple(round(0.05 * i, 2) for i in range(11))


def _returns(env, policy, rollouts: int, points: int, max_steps: int | None) -> torch.Tensor:
    policy = policy.to(env.device)
    ret = evaluate_policy(env, policy, max_steps=max_steps)
    return ret.reshape(points, rollouts).cpu()


def action_noise_sweep(
    env_name: str,
    policy,
    noise_levels: Sequence[float] = DEFAULT_NOISE_LEVELS,
    *,
    rollouts: int = 100,
    device: str | torch.device = "cpu",
    seed: int = 0,
    max_steps: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> torch.Tensor:
    """First-episode returns under uniform action noise ``a' = (1-lam) clip(a) + lam n``.

    Args:
        env_name: registered env name.
        policy: a deterministic TensorDict policy reading ``"observation"`` (see ``load_policy``).
        noise_levels: the ``lam`` values.

    Keyword Args:
        rollouts: episodes (worlds) per noise level.
        device: where to simulate.
        seed: seeds the env's initial states and the noise.
        max_steps: episode steps (default: the env's episode length).
        env_kwargs: extra ``make_env`` arguments.

    Returns:
        ``[len(noise_levels), rollouts]`` returns.

    Examples:
        >>> import torch
        >>> from tensordict.nn import TensorDictModule
        >>> zero = TensorDictModule(lambda obs: torch.zeros(obs.shape[0], 1), ["observation"], ["action"])
        >>> action_noise_sweep("cartpole_swingup", zero, [0.0, 0.5], rollouts=3, max_steps=5).shape
        torch.Size([2, 3])
    """
    lams = torch.tensor([float(x) for x in noise_levels], dtype=torch.float32)
    n = len(lams) * rollouts
    base = make_env(env_name, num_envs=n, device=device, seed=seed, requires_grad=False, **(env_kwargs or {}))
    per_world = lams.repeat_interleave(rollouts).to(base.device)
    env = TransformedEnv(base, NoisyActionTransform(per_world, seed=seed + 1))
    return _returns(env, policy, rollouts, len(lams), max_steps)


def physics_sweep(
    env_name: str,
    policy,
    grid: dict[str, Sequence[float]],
    *,
    rollouts: int = 100,
    noise_strength: float = 0.0,
    device: str | torch.device = "cpu",
    seed: int = 0,
    max_steps: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> torch.Tensor:
    """First-episode returns over a grid of physics parameters (e.g. ``contact_mu`` or ke x kd).

    Args:
        env_name: registered env name.
        policy: a deterministic TensorDict policy reading ``"observation"``.
        grid: ``{param_name: values}``; the Cartesian product is swept, the last axis fastest.

    Keyword Args:
        rollouts: episodes per grid point.
        noise_strength: optional action noise on top.
        device, seed, max_steps, env_kwargs: as in :func:`action_noise_sweep`.

    Returns:
        ``[*(len(v) for v in grid.values()), rollouts]`` returns.
    """
    if not grid:
        raise ValueError("grid must name at least one physics parameter, e.g. grid={'contact_mu': [0.5, 1.0]}.")
    shape = [len(v) for v in grid.values()]
    points = 1
    for s in shape:
        points *= s
    base = make_env(env_name, num_envs=points * rollouts, device=device, seed=seed, requires_grad=False,
                    **(env_kwargs or {}))
    transforms = [PhysicsVariation.grid(repeats=rollouts, **{k: list(v) for k, v in grid.items()})]
    if torch.is_tensor(noise_strength) or noise_strength != 0:
        transforms.append(NoisyActionTransform(noise_strength, seed=seed + 1))
    env = TransformedEnv(base, Compose(*transforms))
    return _returns(env, policy, rollouts, points, max_steps).reshape(*shape, rollouts)


def summarize(returns: Sequence[torch.Tensor]) -> dict[str, torch.Tensor]:
    """Combine the sweeps of several policies (seeds) of one algorithm.

    Args:
        returns: one ``[*points, rollouts]`` tensor per policy.

    Returns:
        ``mean`` (over all rollouts of all policies), ``std`` (over all rollouts of all policies,
        the paper's shading), ``std_of_policy_means`` (spread across seeds), each ``[*points]``.
    """
    stacked = torch.stack(list(returns))  # [P, *points, R]
    flat = stacked.movedim(0, -2).reshape(*stacked.shape[1:-1], -1)
    return {
        "mean": flat.mean(-1),
        "std": flat.std(-1, unbiased=False),
        "std_of_policy_means": stacked.mean(-1).std(0, unbiased=False),
    }

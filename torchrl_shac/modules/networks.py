"""SHAC's actor and critic networks as TorchRL modules.

* :func:`make_mlp`: Linear -> ELU -> LayerNorm blocks, as DiffRL's ``actor_mlp`` / ``critic_mlp``.
* :func:`make_shac_actor`: a ``ProbabilisticActor`` whose distribution is
  :class:`~torchrl_shac.modules.tanh_normal.TanhNormal` ``(mu(obs), exp(log_std))`` with a
  state-independent ``log_std`` (initialised to -1). Sampling is reparameterised, so the action
  carries the gradient of the env back into the policy; the deterministic mode (evaluation) is
  ``tanh(mu)``.
* :func:`make_shac_critic`: a ``ValueOperator`` writing ``"state_value"``, orthogonally initialised
  (gain sqrt(2)) with zero biases, as DiffRL's critic.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict.nn import InteractionType, TensorDictModule
from torch import nn
from torchrl.modules import ProbabilisticActor, ValueOperator

from torchrl_shac.modules.tanh_normal import TanhNormal

__all__ = ["make_mlp", "StateIndependentNormalScale", "make_shac_actor", "make_shac_critic"]


def make_mlp(in_dim: int, hidden: Sequence[int], out_dim: int, *, layer_norm: bool = True) -> nn.Sequential:
    """``in -> [Linear, ELU, LayerNorm] * len(hidden) -> Linear -> out`` with PyTorch's default init."""
    if in_dim < 1 or out_dim < 1 or any(h < 1 for h in hidden):
        raise ValueError(f"layer sizes must be positive, got in={in_dim}, hidden={list(hidden)}, out={out_dim}.")
    layers: list[nn.Module] = []
    last = in_dim
    for h in hidden:
        layers += [nn.Linear(last, h), nn.ELU()]
        if layer_norm:
            layers.append(nn.LayerNorm(h))
        last = h
    layers.append(nn.Linear(last, out_dim))
    return nn.Sequential(*layers)


class StateIndependentNormalScale(nn.Module):
    """Maps ``mu -> (mu, exp(log_std))`` with a learned, state-independent ``log_std``.

    Args:
        dim: action dimension.

    Keyword Args:
        init_log_std: initial value of every ``log_std`` entry (DiffRL: -1.0).
    """

    def __init__(self, dim: int, *, init_log_std: float = -1.0) -> None:
        super().__init__()
        if not math.isfinite(init_log_std):
            raise ValueError(f"init_log_std must be finite, got {init_log_std}.")
        self.log_std = nn.Parameter(torch.full((dim,), float(init_log_std)))

    def forward(self, mu: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return mu, self.log_std.exp().expand_as(mu)


def make_shac_actor(
    obs_dim: int,
    action_dim: int,
    hidden: Sequence[int] = (64, 64),
    *,
    obs_key: str = "observation",
    init_log_std: float = -1.0,
    layer_norm: bool = True,
) -> ProbabilisticActor:
    """SHAC's stochastic actor: ``tanh`` of a reparameterised Gaussian.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.envs.utils import ExplorationType, set_exploration_type
        >>> actor = make_shac_actor(5, 1, (16,))
        >>> td = TensorDict({"observation": torch.randn(3, 5)}, [3])
        >>> with set_exploration_type(ExplorationType.RANDOM):
        ...     actor(td)["action"].shape
        torch.Size([3, 1])
    """
    net = nn.Sequential(make_mlp(obs_dim, hidden, action_dim, layer_norm=layer_norm),
                        StateIndependentNormalScale(action_dim, init_log_std=init_log_std))
    module = TensorDictModule(net, in_keys=[obs_key], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        out_keys=["action"],
        distribution_class=TanhNormal,  # ours: no host synchronisation per step (see its module)
        default_interaction_type=InteractionType.RANDOM,
        return_log_prob=False,
    )


def make_shac_critic(
    obs_dim: int, hidden: Sequence[int] = (64, 64), *, obs_key: str = "observation", layer_norm: bool = True
) -> ValueOperator:
    """SHAC's critic ``V(obs)`` writing ``"state_value"`` (orthogonal init, gain sqrt(2), zero bias)."""
    net = make_mlp(obs_dim, hidden, 1, layer_norm=layer_norm)
    for m in net.modules():
        if isinstance(m, nn.Linear):
            nn.init.orthogonal_(m.weight, gain=math.sqrt(2.0))
            nn.init.zeros_(m.bias)
    return ValueOperator(net, in_keys=[obs_key], out_keys=["state_value"])

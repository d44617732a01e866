"""A measured sharpness of a policy: how much its short-horizon loss rises in a rho-ball of weights.

The loss is the SHAC actor objective without critic (so that SHAC, SHAC-ASAM and PPO policies are
measured alike): ``L(theta) = -1/(N h) sum_{i,t} r_t^i`` of the deterministic policy over ``h``
steps from fixed start states (reached by a warm-up under the unperturbed policy), with fixed
initial-state noise. The neighbourhood is ASAM's: ``||T^{-1} eps||_2 <= rho`` with
``T = diag(|theta| + eta)`` (``adaptive=True``) or ``T = I``.

* *random*: ``eps = rho T u / ||u||`` for ``u ~ N(0, I)``; the mean and the worst increase over
  ``num_random`` draws;
* *adversarial*: ``eps = rho T^2 g / ||T g||`` with ``g = grad L`` through the differentiable env
  (the first-order maximiser in the ball, ASAM's ascent step), refined by ``ascent_steps`` of
  projected gradient ascent.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import step_mdp

from torchrl_shac.envs import make_env

__all__ = ["policy_sharpness"]


def _window_loss(env, policy, start: TensorDictBase, horizon: int) -> torch.Tensor:
    td = start.clone(False)
    total = 0.0
    for _ in range(horizon):
        td = env.step(policy(td))
        total = total + td["next", "reward"].mean()
        td = step_mdp(td)
    return -total / horizon


def policy_sharpness(
    env_name: str,
    policy,
    *,
    rho: float = 0.05,
    adaptive: bool = True,
    eta: float = 0.01,
    horizon: int = 32,
    warmup: int = 32,
    num_envs: int = 64,
    num_random: int = 16,
    ascent_steps: int = 3,
    device: str | torch.device = "cpu",
    seed: int = 0,
    env_kwargs: dict[str, Any] | None = None,
) -> dict[str, float]:
    """Sharpness of ``policy`` (the parameters of ``policy.actor`` are perturbed, then restored).

    Keyword Args:
        rho: radius of the (adaptive) ball.
        adaptive: ASAM's scale-invariant ball (``True``) or SAM's Euclidean ball.
        eta: ASAM's offset in ``T = |theta| + eta``.
        horizon: window length of the loss.
        warmup: steps under the unperturbed policy before the window (on-policy start states).
        num_envs: worlds in the window.
        num_random: random directions.
        ascent_steps: projected gradient-ascent refinements of the adversarial direction.
        device, seed, env_kwargs: where and how the env is built.

    Returns:
        ``base_loss``, ``random_mean_increase``, ``random_worst_increase``,
        ``adversarial_increase`` (all in loss units: negative mean reward per step).

    Examples:
        >>> from torchrl_shac.modules import make_shac_actor
        >>> from torchrl_shac.evaluation.policies import NormalizedPolicy
        >>> import torch
        >>> policy = NormalizedPolicy(make_shac_actor(5, 1, (8,)), torch.zeros(5), torch.ones(5))
        >>> out = policy_sharpness("cartpole_swingup", policy, rho=0.1, horizon=4, warmup=2, num_envs=4,
        ...                        num_random=2, ascent_steps=1)
        >>> sorted(out)
        ['adaptive', 'adversarial_increase', 'base_loss', 'random_mean_increase', 'random_worst_increase', 'rho']
    """
    for name, v in (("rho", rho), ("eta", eta)):
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"{name} must be a finite float >= 0, got {v!r}.")
    env = make_env(env_name, num_envs=num_envs, device=device, seed=seed, **(env_kwargs or {}))
    policy = policy.to(env.device)
    params = [p for p in policy.actor.parameters()]
    with torch.no_grad():
        start = env.reset()
        for _ in range(warmup):
            start = step_mdp(env.step(policy(start)))
        start = start.detach()
    original = [p.detach().clone() for p in params]
    scale = [(o.abs() + eta) if adaptive else torch.ones_like(o) for o in original]

    def loss_at(eps: list[torch.Tensor] | None, grad: bool = False) -> tuple[float, list[torch.Tensor] | None]:
        with torch.no_grad():
            for p, o, e in zip(params, original, eps or [None] * len(params), strict=True):
                p.copy_(o if e is None else o + e)
        env.set_seed(seed + 1)  # the same initial-state noise for every evaluation
        with torch.set_grad_enabled(grad):
            loss = _window_loss(env, policy, start, horizon)
            grads = torch.autograd.grad(loss, params, allow_unused=True) if grad else None
        if grads is not None:
            grads = [torch.zeros_like(p) if g is None else torch.nan_to_num(g)
                     for p, g in zip(params, grads, strict=True)]
        return float(loss.detach()), grads

    def project(direction: list[torch.Tensor]) -> list[torch.Tensor]:
        """``rho T d / ||d||``, i.e. a point on the ball's surface along T-scaled ``d``."""
        norm = torch.sqrt(sum((d**2).sum() for d in direction)).clamp_min(1e-12)
        return [rho * t * d / norm for t, d in zip(scale, direction, strict=True)]

    try:
        base, g = loss_at(None, grad=True)
        gen = torch.Generator(device="cpu").manual_seed(seed)
        increases = []
        for _ in range(num_random):
            u = [torch.randn(o.shape, generator=gen).to(o.device) for o in original]
            increases.append(loss_at(project(u))[0] - base)
        eps = project([t * gi for t, gi in zip(scale, g, strict=True)])  # rho T^2 g / ||T g||
        adv, _ = loss_at(eps)
        for _ in range(ascent_steps):
            _, g = loss_at(eps, grad=True)
            # ascend in the scaled coordinates eps~ = T^-1 eps, then back onto the sphere ||eps~|| = rho
            norm_tg = torch.sqrt(sum(((t * gj) ** 2).sum() for t, gj in zip(scale, g, strict=True))).clamp_min(1e-12)
            tilde = [e / t + rho * t * gi / norm_tg for e, t, gi in zip(eps, scale, g, strict=True)]
            candidate = project(tilde)
            value, _ = loss_at(candidate)
            if value > adv:
                adv, eps = value, candidate
    finally:
        with torch.no_grad():
            for p, o in zip(params, original, strict=True):
                p.copy_(o)
    return {
        "base_loss": base,
        "random_mean_increase": sum(increases) / max(len(increases), 1),
        "random_worst_increase": max(increases) if increases else 0.0,
        "adversarial_increase": adv - base,
        "rho": rho,
        "adaptive": adaptive,
    }

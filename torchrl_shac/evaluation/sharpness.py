"""A measured sharpness of a policy: how much its short-horizon loss rises in a rho-ball of weights.

The loss is the SHAC actor objective without critic and without discount (so that SHAC,
SHAC-ASAM and PPO policies are measured alike): ``L(theta) = -1/(N h) sum_{i,t} r_t^i`` of the
deterministic policy over ``h`` steps from fixed start states (reached by a warm-up under the
unperturbed policy, which resets the worlds whose episode ends), a world's rewards counting up to
the end of its episode inside the window (as in :func:`~torchrl_shac.trainers.evaluate_policy`).
The neighbourhood is ASAM's: ``||T^{-1} eps||_2 <= rho`` with
``T = diag(|theta| + eta)`` (``adaptive=True``) or ``T = I``.

* *random*: ``eps = rho T u / ||u||`` for ``u ~ N(0, I)``; the mean and the worst increase over
  ``num_random`` draws;
* *adversarial*: ``eps = rho T^2 g / ||T g||`` with ``g = grad L`` through the differentiable env
  (the first-order maximiser in the ball, ASAM's ascent step), refined by ``ascent_steps`` of
  projected gradient ascent.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import step_mdp

from torchrl_shac._validation import is_int, is_real
from torchrl_shac.envs import make_env

__all__ = ["policy_sharpness"]


def _window_loss(env, policy, start: TensorDictBase, horizon: int) -> torch.Tensor:
    td = start.clone(False)
    total = 0.0
    alive = torch.ones(env.batch_size, dtype=torch.bool, device=env.device)
    for _ in range(horizon):
        td = env.step(policy(td))
        reward = td["next", "reward"].squeeze(-1)
        total = total + torch.where(alive, reward, torch.zeros_like(reward)).mean()
        alive = alive & ~td["next", "done"].squeeze(-1)  # a fallen body's rewards after its episode end don't count
        td = step_mdp(td)
    return -total / horizon


def _check_count(name: str, value: Any, minimum: int) -> None:
    if not is_int(value) or value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}.")


def _check_radius(name: str, value: Any, alternative: str = "") -> None:
    """A ball radius or offset: a finite number >= 0 (``alternative`` names what else is accepted)."""
    if not is_real(value) or not (math.isfinite(value) and value >= 0):
        raise ValueError(f"{name} must be a finite float >= 0{alternative}, got {value!r}.")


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
) -> dict[str, float | bool]:
    """Sharpness of ``policy`` (the parameters of ``policy.actor`` are perturbed, then restored).

    Keyword Args:
        rho: radius of the (adaptive) ball.
        adaptive: ASAM's scale-invariant ball (``True``) or SAM's Euclidean ball.
        eta: ASAM's offset in ``T = |theta| + eta`` (> 0 with ``adaptive``: a zero weight would get
            a zero scale).
        horizon: window length of the loss.
        warmup: steps under the unperturbed policy before the window (on-policy start states).
        num_envs: worlds in the window.
        num_random: random directions.
        ascent_steps: projected gradient-ascent refinements of the adversarial direction.
        device, seed, env_kwargs: where and how the env is built (``env_kwargs`` must not set
            ``num_envs``, ``device``, ``seed`` or ``requires_grad``: the measurement sets them).
            ``policy`` is moved to the env's device.

    Returns:
        ``base_loss``, ``random_mean_increase``, ``random_worst_increase``,
        ``adversarial_increase`` (all in loss units: negative mean reward per step), and the
        ``rho`` and ``adaptive`` used. A ``RuntimeWarning`` says so if worlds were reset for a
        non-finite state or gradient during the measurement (their reward counts as 0).

    Examples:
        >>> from torchrl_shac.modules import make_shac_actor
        >>> from torchrl_shac.evaluation.policies import NormalizedPolicy
        >>> import torch
        >>> from torchrl_shac.trainers.shac import OBS_NORM_KEY
        >>> actor = make_shac_actor(5, 1, (8,), obs_key=OBS_NORM_KEY)
        >>> policy = NormalizedPolicy(actor, torch.zeros(5), torch.ones(5))
        >>> out = policy_sharpness("cartpole_swingup", policy, rho=0.1, horizon=4, warmup=2, num_envs=4,
        ...                        num_random=2, ascent_steps=1)
        >>> sorted(out)
        ['adaptive', 'adversarial_increase', 'base_loss', 'random_mean_increase', 'random_worst_increase', 'rho']
    """
    _check_radius("rho", rho)
    _check_radius("eta", eta)
    if adaptive and eta == 0:
        raise ValueError("eta must be > 0 with adaptive=True (T = |theta| + eta is 0 at a zero weight); "
                         "pass e.g. eta=0.01, or adaptive=False.")
    _check_count("horizon", horizon, 1)  # num_envs: checked by the env
    for name, v in (("warmup", warmup), ("num_random", num_random), ("ascent_steps", ascent_steps)):
        _check_count(name, v, 0)
    reserved = sorted({"num_envs", "device", "seed", "requires_grad"} & set(env_kwargs or {}))
    if reserved:
        raise ValueError(f"env_kwargs must not set {reserved}: pass num_envs, device and seed as arguments of "
                         "policy_sharpness; requires_grad is always True (the adversarial direction needs it).")
    actor = getattr(policy, "actor", None)
    if not isinstance(actor, torch.nn.Module) or not any(p.requires_grad for p in actor.parameters()):
        raise ValueError("policy must have an `actor` module with trainable parameters (e.g. a NormalizedPolicy "
                         "from torchrl_shac.evaluation.load_policy).")
    env = make_env(env_name, num_envs=num_envs, device=device, seed=seed, requires_grad=True, **(env_kwargs or {}))
    policy = policy.to(env.device)
    params = [p for p in policy.actor.parameters() if p.requires_grad]  # after the move
    with torch.no_grad():
        start = env.reset()
        for _ in range(warmup):
            start = env.reset_done(step_mdp(env.step(policy(start))))
        start = start.detach()
    nonfinite = env.num_nonfinite_resets, env.num_nonfinite_grads
    original = [p.detach().clone() for p in params]
    scale = [(o.abs() + eta) if adaptive else torch.ones_like(o) for o in original]

    def loss_at(eps: list[torch.Tensor] | None, grad: bool = False) -> tuple[float, list[torch.Tensor] | None]:
        with torch.no_grad():
            for p, o, e in zip(params, original, eps or [None] * len(params), strict=True):
                p.copy_(o if e is None else o + e)
        with torch.set_grad_enabled(grad):  # the window resets nothing: every evaluation replays the same start
            loss = _window_loss(env, policy, start, horizon)
            grads = torch.autograd.grad(loss, params, allow_unused=True) if grad else None
        if grads is not None:
            grads = [torch.zeros_like(p) if g is None else torch.nan_to_num(g)
                     for p, g in zip(params, grads, strict=True)]
        return float(loss.detach()), grads

    def project(direction: list[torch.Tensor]) -> list[torch.Tensor]:
        """``rho T d / ||d||``, i.e. a point on the ball's surface along T-scaled ``d``."""
        direction = [d.double() for d in direction]  # no float32 overflow of a huge (nan_to_num'ed) gradient
        norm = torch.sqrt(sum((d**2).sum() for d in direction)).clamp_min(1e-12)
        return [(rho * t.double() * d / norm).to(t.dtype) for t, d in zip(scale, direction, strict=True)]

    try:
        base, g = loss_at(None, grad=True)
        gen = torch.Generator(device="cpu").manual_seed(seed)
        increases = []
        for _ in range(num_random):
            u = [torch.randn(o.shape, generator=gen).to(o.device) for o in original]
            increases.append(loss_at(project(u))[0] - base)
        eps = project([t.double() * gi.double() for t, gi in zip(scale, g, strict=True)])  # rho T^2 g / ||T g||
        adv, _ = loss_at(eps)
        for _ in range(ascent_steps):
            _, g = loss_at(eps, grad=True)
            # ascend in the scaled coordinates eps~ = T^-1 eps, then back onto the sphere ||eps~|| = rho
            norm_tg = torch.sqrt(sum(((t.double() * gj.double()) ** 2).sum() for t, gj in zip(scale, g, strict=True)))
            norm_tg = norm_tg.clamp_min(1e-12)
            tilde = [(e.double() / t + rho * t.double() * gi.double() / norm_tg)
                     for e, t, gi in zip(eps, scale, g, strict=True)]
            candidate = project(tilde)
            value, _ = loss_at(candidate)
            if not value > adv:
                break  # the next step would recompute the same gradient and candidate
            adv, eps = value, candidate
    finally:
        with torch.no_grad():
            for p, o in zip(params, original, strict=True):
                p.copy_(o)
    resets, grads = env.num_nonfinite_resets - nonfinite[0], env.num_nonfinite_grads - nonfinite[1]
    if resets or grads:
        warnings.warn(f"policy_sharpness: {resets} world steps were reset for a non-finite state and {grads} "
                      "gradients were zeroed during the measurement; those worlds' rewards count as 0, so the "
                      "increases understate or overstate the sharpness.", RuntimeWarning, stacklevel=2)
    return {
        "base_loss": base,
        "random_mean_increase": sum(increases) / max(len(increases), 1),
        "random_worst_increase": max(increases) if increases else 0.0,
        "adversarial_increase": adv - base,
        "rho": rho,
        "adaptive": adaptive,
    }

"""SHAC: Short-Horizon Actor-Critic as a TorchRL ``LossModule``."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule, dispatch
from tensordict.utils import NestedKey, unravel_key
from torchrl.objectives.common import LossModule
from torchrl.objectives.utils import ValueEstimators, dispatch_value_estimator, distance_loss

__all__ = ["SHACLoss"]


class SHACLoss(LossModule):
    """The SHAC losses of a gradient-carrying short-horizon rollout.

    Presented in "Accelerated Policy Learning with Parallel Differentiable Simulation", Xu et al.,
    ICLR 2022, https://arxiv.org/abs/2204.07137.

    The rollout (a TensorDict of shape ``[*B, h]``, time last, as returned by
    ``env.rollout(h, actor, break_when_any_done=False)`` on a differentiable env) is the input; the
    actor loss backpropagates through it into the policy. With ``g_t`` the discount restarted at
    every episode start inside the window and ``V'`` the target critic,

    ``loss_actor = -1/(|B| h) * sum_b [ sum_t g_t r_t + sum_{t in boot} gamma g_t V'(s_{t+1}) ]``

    where ``boot`` holds the last step of the window and every step at which an episode ended:
    a *terminated* world bootstraps with 0, a *truncated* one with ``V'`` of its pre-reset
    observation (TorchRL stores it in ``("next", obs)``), as DiffRL does. With no episode end in the
    window this is ``-1/(|B| h) sum_b [sum_t gamma^t r_t + gamma^h V'(s_h)]``.
    ``loss_value`` regresses the online critic on detached TD(lambda) targets of the same rollout
    (computed with the target critic); the targets are written into the input TensorDict under
    ``value_target`` so that a trainer can fit the critic on minibatches with :meth:`loss_value`.

    Args:
        actor_network: the policy that produced the rollout. The loss does not call it (the
            rollout already carries its graph); it defines ``in_keys`` and owns the actor's
            parameters for ``loss.parameters()``-style optimiser construction.
        critic_network: a state-value network writing ``value`` (``"state_value"``).

    Keyword Args:
        loss_critic_type: ``"l2"`` (DiffRL), ``"l1"`` or ``"smooth_l1"``.
        bootstrap: add the target critic's value at episode ends and the window end (SHAC). With
            ``False`` and a window of a whole episode the actor loss is BPTT's (the analytic policy
            gradient of the return, no critic); the critic targets of :meth:`value_targets` then
            bootstrap with zeros too (returns cut off at the window's end).
        reduction: ``"mean"`` (default), ``"sum"`` or ``"none"``, over the batch dims.
        gamma: not accepted (a ``TypeError`` says so): the discount is the value estimator's, set
            with ``make_value_estimator(ValueEstimators.TDLambda, gamma=...)``.

    .. note:: The discount factor of the actor loss is the value estimator's ``gamma``
       (defaults: TD(lambda) with ``gamma=0.99``, ``lmbda=0.95``). Update the target critic with
       ``torchrl.objectives.SoftUpdate(loss, tau=1 - alpha)`` (DiffRL's ``target_critic_alpha``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.objectives import SoftUpdate
        >>> from torchrl_shac.objectives import SHACLoss
        >>> actor = TensorDictModule(torch.nn.Linear(3, 1), in_keys=["observation"], out_keys=["action"])
        >>> critic = TensorDictModule(torch.nn.Linear(3, 1), in_keys=["observation"], out_keys=["state_value"])
        >>> loss = SHACLoss(actor, critic)
        >>> updater = SoftUpdate(loss, tau=0.8)  # target <- 0.2 target + 0.8 critic
        >>> n, h = 4, 8
        >>> reward = torch.randn(n, h, 1, requires_grad=True)
        >>> false = torch.zeros(n, h, 1, dtype=torch.bool)
        >>> rollout = TensorDict({
        ...     "observation": torch.randn(n, h, 3),
        ...     "next": {"observation": torch.randn(n, h, 3), "reward": reward,
        ...              "done": false, "terminated": false, "truncated": false},
        ... }, batch_size=[n, h])
        >>> out = loss(rollout)
        >>> sorted(out.keys())
        ['bootstrap_value_mean', 'loss_actor', 'loss_value', 'reward_mean', 'value_target_mean']
        >>> out["loss_actor"].backward()
        >>> reward.grad.shape
        torch.Size([4, 8, 1])
    """

    @dataclass
    class _AcceptedKeys:
        """The tensordict keys the loss reads and writes (set with :meth:`set_keys`).

        Attributes:
            reward (NestedKey): reward, read under ``"next"``. Defaults to ``"reward"``.
            done (NestedKey): episode end, read under ``"next"``. Defaults to ``"done"``.
            terminated (NestedKey): termination (no bootstrap), under ``"next"``. Defaults to
                ``"terminated"``.
            truncated (NestedKey): truncation, under ``"next"``: listed in ``in_keys`` only, the
                loss reads a truncation as ``done & ~terminated`` (bootstrap from the pre-reset
                observation). Defaults to ``"truncated"``.
            value (NestedKey): the critic's output. Defaults to ``"state_value"``.
            value_target (NestedKey): where the TD(lambda) targets are written. Defaults to
                ``"value_target"``.
            advantage (NestedKey): written by the value estimator. Defaults to ``"advantage"``.
        """

        reward: NestedKey = "reward"
        done: NestedKey = "done"
        terminated: NestedKey = "terminated"
        truncated: NestedKey = "truncated"
        value: NestedKey = "state_value"
        value_target: NestedKey = "value_target"
        advantage: NestedKey = "advantage"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    default_value_estimator = ValueEstimators.TDLambda
    SUPPORTED_VALUE_ESTIMATORS = (ValueEstimators.TDLambda, ValueEstimators.TD0, ValueEstimators.TD1)
    out_keys = ["loss_actor", "loss_value"]

    actor_network: TensorDictModule
    critic_network: TensorDictModule
    critic_network_params: TensorDictParams
    target_critic_network_params: TensorDictParams

    def __init__(
        self,
        actor_network: TensorDictModule,
        critic_network: TensorDictModule,
        *,
        loss_critic_type: str = "l2",
        bootstrap: bool = True,
        reduction: str | None = None,
        gamma: float | None = None,
    ) -> None:
        if gamma is not None:
            raise TypeError(
                "SHACLoss takes no gamma; set it with loss.make_value_estimator(ValueEstimators.TDLambda, "
                "gamma=..., lmbda=...)."
            )
        if loss_critic_type not in ("l2", "l1", "smooth_l1"):
            raise ValueError(f"loss_critic_type must be 'l2', 'l1' or 'smooth_l1', got {loss_critic_type!r}.")
        reduction = "mean" if reduction is None else reduction
        if reduction not in ("mean", "sum", "none"):
            raise ValueError(f"reduction must be 'mean', 'sum' or 'none', got {reduction!r}.")
        super().__init__()
        self._in_keys = None
        self.loss_critic_type = loss_critic_type
        self.bootstrap = bool(bootstrap)
        self.reduction = reduction
        self.actor_network = actor_network
        self.convert_to_functional(critic_network, "critic_network", create_target_params=True)

    # ------------------------------------------------------------------ keys
    def _forward_value_estimator_keys(self, **kwargs) -> None:
        if self._value_estimator is not None:
            self._value_estimator.set_keys(
                advantage=self.tensor_keys.advantage,
                value_target=self.tensor_keys.value_target,
                value=self.tensor_keys.value,
                reward=self.tensor_keys.reward,
                done=self.tensor_keys.done,
                terminated=self.tensor_keys.terminated,
            )
        self._set_in_keys()

    def _set_in_keys(self) -> None:
        keys = [
            ("next", self.tensor_keys.reward),
            ("next", self.tensor_keys.done),
            ("next", self.tensor_keys.terminated),
            ("next", self.tensor_keys.truncated),
            *self.actor_network.in_keys,
            *self.critic_network.in_keys,
            *[("next", key) for key in self.critic_network.in_keys],
        ]
        self._in_keys = list(dict.fromkeys(unravel_key(k) for k in keys))

    @property
    def in_keys(self) -> list[NestedKey]:
        if self._in_keys is None:
            self._set_in_keys()
        return self._in_keys

    @in_keys.setter
    def in_keys(self, values) -> None:
        self._in_keys = values

    # ------------------------------------------------------------------ value estimator
    def make_value_estimator(self, value_type: ValueEstimators | None = None, **hyperparams) -> SHACLoss:
        """Build the value estimator that produces the critic's targets (TD(lambda) by default).

        Its ``gamma`` is also the discount of the actor loss.
        """
        value_type, hp = self._prepare_value_estimator_kwargs(value_type, **hyperparams)
        if value_type is None:
            return self
        hp.setdefault("differentiable", False)
        dispatch_value_estimator(
            self,
            value_type,
            supported=self.SUPPORTED_VALUE_ESTIMATORS,
            tensor_keys={
                "advantage": self.tensor_keys.advantage,
                "value": self.tensor_keys.value,
                "value_target": self.tensor_keys.value_target,
                "reward": self.tensor_keys.reward,
                "done": self.tensor_keys.done,
                "terminated": self.tensor_keys.terminated,
            },
            value_network=self.critic_network,
            **hp,
        )
        return self

    @property
    def discount(self) -> torch.Tensor:
        """The discount factor of the actor loss (the value estimator's ``gamma``)."""
        return self.value_estimator.gamma

    # ------------------------------------------------------------------ critic evaluation
    def _critic(self, td: TensorDictBase, params: TensorDictParams) -> torch.Tensor:
        td = td.select(*self.critic_network.in_keys, strict=True).copy()
        with params.to_module(self.critic_network, preserve_module_state=False):
            return self.critic_network(td).get(self.tensor_keys.value)

    # ------------------------------------------------------------------ losses
    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Actor and critic losses of a rollout ``[*B, h]`` (time last).

        Writes the detached TD(lambda) targets into ``tensordict[value_target]``.
        """
        loss_actor, next_value = self._actor_loss_and_next_value(tensordict)
        target = self.value_targets(tensordict, next_value=next_value)  # also written into tensordict
        loss_value = self.loss_value(tensordict.detach())
        td_out = TensorDict(
            {
                "loss_actor": loss_actor,
                "loss_value": loss_value,
                "reward_mean": tensordict.get(("next", self.tensor_keys.reward)).detach().mean(),
                "value_target_mean": target.mean(),
                "bootstrap_value_mean": next_value.detach().mean(),
            },
            batch_size=[],
        )
        self._clear_weakrefs(tensordict, td_out, "critic_network_params", "target_critic_network_params")
        return td_out

    @torch.no_grad()
    def value_targets(self, tensordict: TensorDictBase, *, next_value: torch.Tensor | None = None) -> torch.Tensor:
        """The detached TD(lambda) targets of a rollout ``[*B, h]``, also written into
        ``tensordict[value_target]`` (what :meth:`loss_value` regresses on).

        Args:
            tensordict: the rollout (its gradients are not used).

        Keyword Args:
            next_value: the target critic's value of every next state, if already computed (e.g.
                by the actor loss); evaluated here otherwise.

        Returns:
            The targets, shaped like the reward.
        """
        data = tensordict.detach()
        if next_value is None:
            next_value = self._next_value(data.get("next"))
        target = self.value_estimator.value_estimate(data, next_value=next_value.detach())
        tensordict.set(self.tensor_keys.value_target, target)
        return target

    def loss_actor(self, tensordict: TensorDictBase) -> torch.Tensor:
        """The actor loss alone (no critic targets): what SHAC-ASAM re-evaluates at perturbed weights."""
        return self._actor_loss_and_next_value(tensordict)[0]

    def _actor_loss_and_next_value(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        if tensordict.ndim < 2:
            raise ValueError(
                "SHACLoss expects a rollout TensorDict of shape [*batch, time] (time last), e.g. from "
                f"env.rollout(h, actor, break_when_any_done=False); got batch_size={tuple(tensordict.batch_size)}."
            )
        nxt = tensordict.get("next")
        reward = nxt.get(self.tensor_keys.reward)
        done = nxt.get(self.tensor_keys.done)
        terminated = nxt.get(self.tensor_keys.terminated, done)
        expected = (*tensordict.batch_size, 1)
        for key, t in ((self.tensor_keys.reward, reward), (self.tensor_keys.done, done),
                       (self.tensor_keys.terminated, terminated)):
            if t.shape != expected:  # a missing trailing dim would broadcast the masks silently
                raise ValueError(
                    f"('next', {key!r}) must have shape {list(expected)} (the rollout's batch size and a trailing "
                    f"dim of 1, as TorchRL envs write it), got {tuple(t.shape)}; e.g. use .unsqueeze(-1)."
                )
        next_value = self._next_value(nxt)
        if next_value.shape != reward.shape:
            raise ValueError(
                f"the critic's {self.tensor_keys.value!r} has shape {tuple(next_value.shape)} but the reward has "
                f"{tuple(reward.shape)}; the critic must output one value per step (trailing dim 1)."
            )
        return self._actor_objective(reward, done, terminated, next_value), next_value

    def _next_value(self, nxt: TensorDictBase) -> torch.Tensor:
        """The bootstrap value of every next state: the target critic, with gradients through the
        observation (zeros without ``bootstrap``)."""
        next_value = self._critic(nxt, self.target_critic_network_params)
        return next_value if self.bootstrap else torch.zeros_like(next_value)

    def _actor_objective(
        self, reward: torch.Tensor, done: torch.Tensor, terminated: torch.Tensor, next_value: torch.Tensor
    ) -> torch.Tensor:
        gamma = self.discount
        if gamma.device != reward.device:
            # moved once and kept there (as TorchRL's estimators do): a host-to-device copy per call
            # would also make the actor loss impossible to capture in a CUDA graph
            gamma = self.value_estimator.gamma = gamma.to(reward.device)
        h = reward.shape[-2]
        done = done.to(torch.bool)
        boot = done.clone()
        boot[..., -1, :] = True
        value = torch.where(terminated.to(torch.bool), torch.zeros_like(next_value), next_value)
        # g_t = gamma^(t - start_t), start_t the first step of the episode running at t (0, or one past
        # the last done before t): a dozen ops whatever h, instead of a loop of 8 per step
        steps = torch.arange(h, device=reward.device).view(h, 1)
        after_done = torch.where(done, steps + 1, torch.zeros_like(steps))
        start = torch.cat([torch.zeros_like(after_done[..., :1, :]), after_done[..., :-1, :]], dim=-2)
        start = start.cummax(dim=-2).values
        disc = gamma.to(reward.dtype) ** (steps - start).to(reward.dtype)
        boot_value = torch.where(boot, gamma * value, torch.zeros_like(value))
        total = (disc * (reward + boot_value)).sum(-2)
        per_world = -total.squeeze(-1) / h
        return self._reduce(per_world)

    def loss_value(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Critic regression on ``tensordict[value_target]`` (must be present, e.g. from :meth:`forward`)."""
        target = tensordict.get(self.tensor_keys.value_target, None)
        if target is None:
            raise KeyError(
                f"loss_value needs {self.tensor_keys.value_target!r} in the tensordict; run the loss's forward on the "
                "rollout first (it writes the TD(lambda) targets) or set them yourself."
            )
        value = self._critic(tensordict, self.critic_network_params)
        loss = distance_loss(value, target.detach(), self.loss_critic_type)
        return self._reduce(loss.squeeze(-1))

    def _reduce(self, loss: torch.Tensor) -> torch.Tensor:
        if self.reduction == "mean":
            return loss.mean()
        if self.reduction == "sum":
            return loss.sum()
        return loss

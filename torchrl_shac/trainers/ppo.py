"""PPO baseline (DiffRL's rl_games ``a2c_continuous`` settings) with TorchRL's own pieces.

The environment runs without gradients (``make_env(..., requires_grad=False)``, and TorchRL's
:class:`~torchrl.collectors.Collector` collects under ``no_grad``); the losses are TorchRL's
:class:`~torchrl.objectives.ClipPPOLoss` and :class:`~torchrl.objectives.value.GAE`.

One epoch, top to bottom (:meth:`PPOTrainer.train_epoch`):

1. **Collect** ``num_envs x horizon`` transitions with the stochastic policy (the collector keeps
   each world's episode going across epochs and resets finished worlds).
2. **Advantages**: scale the rewards by ``reward_scale``; GAE(gamma, lambda) with the critic's
   de-normalised values (a time-out bootstraps from ``V(s')``, a termination does not); update the
   value normaliser with the batch's value targets; standardise the advantages over the batch.
3. **PPO update**: ``mini_epochs`` passes over ``num_minibatches`` shuffled minibatches; loss =
   clipped surrogate + ``0.5 * critic_coef`` x clipped value loss (in normalised value units) +
   ``bounds_loss_coef`` x rl_games' soft bound on the action mean - ``entropy_coef`` x entropy;
   one Adam step per minibatch with the global grad norm clipped to ``grad_norm``; with the
   ``adaptive`` schedule the learning rate is divided (multiplied) by 1.5 after each minibatch whose
   KL(new || old) exceeds ``2 * kl_threshold`` (is below ``kl_threshold / 2``), as rl_games does.
4. **Observation statistics**: merge the batch's raw observations into the running mean / std.

Design decisions (where this differs from, or pins down, rl_games):

* **Policy**: ``Normal(mu(s), exp(log_std))`` with a state-independent, learnable ``log_std``
  (initialised to ``init_log_std`` = 0) as rl_games' ``fixed_sigma``. Sampled actions are stored
  *unclipped* (their log-probability is exact); the env clamps them to ``[-1, 1]``, which is what
  rl_games' ``clip_actions`` does. The deterministic action (evaluation, :func:`load_ppo_policy`)
  is ``clamp(mu, -1, 1)``.
* **Networks**: ``shared_network=True`` (default, rl_games' ``separate: False``) is one ELU MLP
  trunk with a mean head and a value head, trained by one Adam optimiser; ``False`` gives the actor
  and the critic their own trunks of the same sizes (still one optimiser). PyTorch default init,
  no LayerNorm, as rl_games' ``default`` initialiser.
* **Observation normalisation** is part of both networks: ``(obs - mean) / sqrt(var + 1e-5)``,
  clipped to ``+-obs_clip`` (rl_games clips at 5), with the project's :class:`RunningMeanStd`. The
  statistics stay frozen while a batch is collected *and* trained on (so the first PPO ratio is
  exactly 1), then absorb that batch's observations; rl_games instead updates them on every
  training minibatch. Evaluation and :func:`load_ppo_policy` use the very same normaliser module
  and statistics.
* **Value normalisation**: the value head predicts normalised values, de-normalised by a running
  mean / std of the value targets (so GAE works in real units); the critic loss and its clip run
  in normalised units (rl_games' ``normalize_value``). The statistics are updated once per batch,
  with its value targets, before the update.
* **Minibatches** are drawn by a fresh random permutation each mini-epoch (rl_games slices the
  batch in order); the advantages are standardised over the whole batch (as rl_games does).
* **Time-outs** bootstrap from the pre-reset observation (TorchRL's GAE with
  ``terminated``/``truncated``), which rl_games does only with ``value_bootstrap``.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import torch
from tensordict import TensorDictBase
from tensordict.nn import InteractionType, TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import IndependentNormal, ProbabilisticActor
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from torchrl_shac._validation import is_int, is_integral, is_real
from torchrl_shac.envs import make_env
from torchrl_shac.modules.networks import StateIndependentNormalScale
from torchrl_shac.trainers.checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state
from torchrl_shac.trainers.config import RunConfig
from torchrl_shac.trainers.loop import EpisodeTracker, TrainingLoop, make_logger
from torchrl_shac.trainers.running_stats import RunningMeanStd
from torchrl_shac.trainers.shac import OBS_NORM_KEY, evaluate_policy
from torchrl_shac.transforms._seeding import own_generator_transforms

__all__ = ["PPOConfig", "PPO_ENV_DEFAULTS", "PPOTrainer", "PPOPolicy", "load_ppo_policy"]

HIDDEN_KEY = "hidden"


# ---------------------------------------------------------------------------------------------- config
@dataclass
class PPOConfig(RunConfig):
    """PPO baseline configuration (rl_games ``a2c_continuous`` as in DiffRL's ``cfg/ppo``).

    Build one with :meth:`for_env` to get the per-env defaults (:data:`PPO_ENV_DEFAULTS`), then
    override fields; every field is also a ``--field-name`` option of ``examples/train_ppo.py``.
    """

    env: str = "cartpole_swingup"
    """Registered env name (``torchrl_shac.envs.list_envs()``)."""
    num_envs: int = 256
    """Parallel worlds (rl_games' ``num_actors``)."""
    horizon: int = 32
    """Steps per world per epoch (``horizon_length``); a batch holds ``num_envs * horizon`` steps."""
    epochs: int = 300
    """PPO iterations (``max_epochs``): collect one batch, then update on it."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden sizes of the ELU MLP (the shared trunk, or each of the two trunks)."""
    shared_network: bool = True
    """One trunk with a mean head and a value head (rl_games ``separate: False``); ``False``: separate
    actor and critic MLPs of the same sizes."""
    init_log_std: float = 0.0
    """Initial state-independent log-std of the Gaussian policy (rl_games ``sigma_init`` 0)."""
    lr: float = 3e-4
    """Initial Adam learning rate (``learning_rate``)."""
    lr_schedule: Literal["adaptive", "linear", "constant"] = "adaptive"
    """``adaptive``: rl_games' KL-adaptive rate; ``linear``: decay towards ``min_lr`` (epoch ``e``, from 0,
    uses ``lr + (min_lr - lr) * e / epochs``: the last epoch's rate is one step short of it)."""
    kl_threshold: float = 0.008
    """Target KL of the adaptive schedule: lr / 1.5 above 2x, lr * 1.5 below 0.5x (per minibatch)."""
    min_lr: float = 1e-6
    """Lower bound of the adaptive rate, and end of the linear schedule."""
    max_lr: float = 1e-2
    """Upper bound of the adaptive rate."""
    mini_epochs: int = 5
    """Passes over each batch (``mini_epochs``)."""
    num_minibatches: int = 4
    """Minibatches per pass; minibatch size = ``num_envs * horizon / num_minibatches`` (rl_games' Ant
    ``minibatch_size`` 16384 = 2048 * 32 / 4)."""
    clip_epsilon: float = 0.2
    """PPO ratio clip (``e_clip``); also the value clip when ``clip_value`` is set."""
    critic_coef: float = 4.0
    """rl_games' ``critic_coef``: the loss adds ``0.5 * critic_coef * (V - target)^2``."""
    clip_value: bool = True
    """Clip the value prediction to ``old +- clip_epsilon`` (in normalised units), as rl_games."""
    entropy_coef: float = 0.0
    """Entropy bonus coefficient."""
    bounds_loss_coef: float = 1e-4
    """Coefficient of rl_games' bound loss on the action mean (soft bound 1.1)."""
    gamma: float = 0.99
    """Discount factor."""
    lmbda: float = 0.95
    """GAE lambda (rl_games ``tau``)."""
    reward_scale: float = 0.01
    """Training rewards are multiplied by this (``reward_shaper.scale_value``); logs and evaluation
    report unscaled rewards."""
    obs_norm: bool = True
    """Normalise observations with running statistics (``normalize_input``)."""
    obs_clip: float | None = 5.0
    """Clip normalised observations to ``+-obs_clip`` (``None``: no clipping)."""
    value_norm: bool = True
    """Normalise the value targets (``normalize_value``)."""
    normalize_advantage: bool = True
    """Standardise the advantages over each batch (``normalize_advantage``)."""
    grad_norm: float | None = 1.0
    """Global grad-norm clip (``grad_norm`` with ``truncate_grads``); ``None`` disables clipping."""
    eval_interval: int = 25
    """Deterministic evaluation every this many epochs (0 disables; an evaluation before the first
    epoch and one after the last always run)."""
    out_dir: str = "runs/ppo"
    """Run directory: logs, checkpoints, ``summary.json``."""

    @classmethod
    def for_env(cls, env: str, **overrides: Any) -> PPOConfig:
        """DiffRL's PPO configuration for ``env`` (:data:`PPO_ENV_DEFAULTS`), then ``overrides``."""
        base = dict(PPO_ENV_DEFAULTS.get(env, {}))
        base.update(overrides)
        return cls(env=env, **base)

    def __post_init__(self) -> None:
        if isinstance(self.hidden, (str, bytes)) or not isinstance(self.hidden, (tuple, list)) or not all(
                is_integral(h) for h in self.hidden):
            raise ValueError(f"hidden must be a tuple of int layer sizes, e.g. (256, 128), got {self.hidden!r}.")
        self.hidden = tuple(int(h) for h in self.hidden)
        self.validate()

    @property
    def batch_size(self) -> int:
        """Env steps per epoch, ``num_envs * horizon``."""
        return self.num_envs * self.horizon

    @property
    def minibatch_size(self) -> int:
        """``num_envs * horizon / num_minibatches``."""
        return self.batch_size // self.num_minibatches

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first bad field and what it accepts."""
        self._validate_run()
        for name in ["num_envs", "horizon", "epochs", "mini_epochs", "num_minibatches"]:
            v = getattr(self, name)
            if not is_int(v) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}.")
        if not self.hidden or any(h < 1 for h in self.hidden):
            raise ValueError(f"hidden must be a non-empty tuple of positive sizes, got {self.hidden!r}.")
        for name in ["lr", "min_lr", "max_lr", "kl_threshold", "clip_epsilon", "reward_scale"]:
            v = getattr(self, name)
            if not is_real(v) or not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive finite float, got {v!r}.")
        if not self.min_lr <= self.lr <= self.max_lr:
            raise ValueError(f"lr must lie in [min_lr, max_lr] (the schedules stay in that range), got lr={self.lr}, "
                             f"min_lr={self.min_lr}, max_lr={self.max_lr}.")
        if not self.clip_epsilon < 1:
            raise ValueError(f"clip_epsilon must be in (0, 1) (the ratio is clipped to [1 - eps, 1 + eps]), "
                             f"got {self.clip_epsilon!r}.")
        for name in ["critic_coef", "entropy_coef", "bounds_loss_coef"]:
            v = getattr(self, name)
            if not is_real(v) or not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite float >= 0, got {v!r}.")
        for name in ["gamma", "lmbda"]:
            v = getattr(self, name)
            if not is_real(v) or not (0.0 <= v <= 1.0):
                raise ValueError(f"{name} must be a float in [0, 1], got {v!r}.")
        if not is_real(self.init_log_std) or not math.isfinite(self.init_log_std):
            raise ValueError(f"init_log_std must be a finite float, got {self.init_log_std!r}.")
        for name in ["obs_clip", "grad_norm"]:
            v = getattr(self, name)
            if v is not None and not (is_real(v) and v > 0):
                raise ValueError(f"{name} must be > 0 or None (disabled), got {v!r}.")
        choices = {"lr_schedule": ("adaptive", "linear", "constant")}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}.")
        if self.batch_size % self.num_minibatches:
            raise ValueError(f"num_minibatches={self.num_minibatches} must divide num_envs * horizon = "
                             f"{self.batch_size}.")


#: DiffRL's ``examples/cfg/ppo/<env>.yaml`` (rl_games) values, keyed by env name; Cartpole is a
#: small CPU default of ours (DiffRL has no PPO Cartpole config in the reference notes).
PPO_ENV_DEFAULTS: dict[str, dict[str, Any]] = {
    "cartpole_swingup": dict(num_envs=256, horizon=32, epochs=300, hidden=(64, 64), num_minibatches=4,
                             eval_interval=25),
    "ant": dict(num_envs=2048, horizon=32, epochs=5000, hidden=(128, 64, 32), num_minibatches=4,
                eval_interval=100, checkpoint_interval=100),
    "humanoid": dict(num_envs=1024, horizon=32, epochs=5000, hidden=(256, 128, 64), num_minibatches=4,
                     eval_interval=100, checkpoint_interval=100),
}


# ---------------------------------------------------------------------------------------------- networks
class ObservationNormalizer(nn.Module):
    """``(obs - mean) / sqrt(var + 1e-5)``, clipped to ``+-clip``, from a :class:`RunningMeanStd`.

    Args:
        obs_dim: observation size.

    Keyword Args:
        enabled: ``False`` makes it the identity (the trainer then does not update its statistics).
        clip: bound of the normalised observation (``None``: no clipping).
    """

    def __init__(self, obs_dim: int, *, enabled: bool = True, clip: float | None = 5.0) -> None:
        super().__init__()
        self.rms = RunningMeanStd(obs_dim)
        self.enabled = enabled
        self.clip = clip

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if not self.enabled:
            return obs
        out = (obs - self.rms.mean.to(obs.dtype)) / self.rms.std().to(obs.dtype)
        return out if self.clip is None else out.clamp(-self.clip, self.clip)


class ValueDenormalizer(nn.Module):
    """``v_norm -> v_norm * sqrt(var + 1e-5) + mean`` with the value targets' :class:`RunningMeanStd`."""

    def __init__(self, rms: RunningMeanStd | None) -> None:
        super().__init__()
        self.rms = rms

    def forward(self, value: torch.Tensor) -> torch.Tensor:
        if self.rms is None:
            return value
        return value * self.rms.std().to(value.dtype) + self.rms.mean.to(value.dtype)

    def normalize(self, value: torch.Tensor) -> torch.Tensor:
        """The inverse map (identity without statistics)."""
        if self.rms is None:
            return value
        return (value - self.rms.mean.to(value.dtype)) / self.rms.std().to(value.dtype)


def _trunk(in_dim: int, hidden: tuple[int, ...]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [nn.Linear(in_dim, h), nn.ELU()]
        in_dim = h
    return nn.Sequential(*layers)


def _gaussian(module: TensorDictModuleBase, *, return_log_prob: bool) -> ProbabilisticActor:
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        out_keys=["action"],
        distribution_class=IndependentNormal,
        distribution_kwargs={"tanh_loc": False},
        default_interaction_type=InteractionType.RANDOM,
        return_log_prob=return_log_prob,
    )


class PPONetworks(nn.Module):
    """The actor (``Normal(mu, exp(log_std))``) and the critic, both starting with the observation normaliser.

    Attributes:
        normalizer: the :class:`ObservationNormalizer` (``"observation" -> "observation_norm"``).
        policy_net: ``"observation_norm" -> ("loc", "scale")``.
        actor: the training actor (normaliser, policy net, Gaussian; writes ``"action_log_prob"``).
        critic: ``"observation" -> "state_value"`` (de-normalised).
        value_denorm: the :class:`ValueDenormalizer` at the end of the critic.
        value_rms: the value targets' :class:`RunningMeanStd` (``None`` without ``value_norm``).
        scale: the state-independent ``log_std`` module.
    """

    def __init__(self, obs_dim: int, action_dim: int, config: PPOConfig) -> None:
        super().__init__()
        hidden = tuple(config.hidden)
        self.normalizer = ObservationNormalizer(obs_dim, enabled=config.obs_norm, clip=config.obs_clip)
        self.value_rms = RunningMeanStd(1) if config.value_norm else None
        self.value_denorm = ValueDenormalizer(self.value_rms)
        norm = TensorDictModule(self.normalizer, in_keys=["observation"], out_keys=[OBS_NORM_KEY])
        actor_trunk = TensorDictModule(_trunk(obs_dim, hidden), in_keys=[OBS_NORM_KEY], out_keys=[HIDDEN_KEY])
        if config.shared_network:
            critic_trunk = actor_trunk
        else:
            critic_trunk = TensorDictModule(_trunk(obs_dim, hidden), in_keys=[OBS_NORM_KEY],
                                            out_keys=["critic_hidden"])
        self.scale = StateIndependentNormalScale(action_dim, init_log_std=config.init_log_std)
        mean_head = TensorDictModule(
            nn.Sequential(nn.Linear(hidden[-1], action_dim), self.scale),
            in_keys=[HIDDEN_KEY], out_keys=["loc", "scale"],
        )
        value_head = TensorDictModule(nn.Sequential(nn.Linear(hidden[-1], 1), self.value_denorm),
                                      in_keys=list(critic_trunk.out_keys), out_keys=["state_value"])
        self.policy_net = TensorDictSequential(actor_trunk, mean_head)
        self.actor = _gaussian(TensorDictSequential(norm, self.policy_net), return_log_prob=True)
        self.critic = TensorDictSequential(norm, critic_trunk, value_head)


class PPOPolicy(TensorDictModuleBase):
    """``"observation" -> "action"``: the trained normaliser, then ``clamp(mu, -1, 1)``.

    The object evaluation code gets from :func:`load_ppo_policy` and :attr:`PPOTrainer.policy`.

    Args:
        normalizer: the :class:`ObservationNormalizer` (its statistics are frozen here).
        actor: a ProbabilisticActor reading ``"observation_norm"`` (its parameters are the policy's).

    Keyword Args:
        deterministic: the mean action (default) instead of a sample (then still clamped).
    """

    def __init__(self, normalizer: ObservationNormalizer, actor: ProbabilisticActor, *,
                 deterministic: bool = True) -> None:
        super().__init__()
        self.normalizer = normalizer
        self.actor = actor
        self.deterministic = deterministic
        self.in_keys = ["observation"]
        self.out_keys = ["action"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(OBS_NORM_KEY, self.normalizer(tensordict.get("observation")))
        mode = ExplorationType.DETERMINISTIC if self.deterministic else ExplorationType.RANDOM
        with set_exploration_type(mode):
            tensordict = self.actor(tensordict)
        tensordict.set("action", tensordict.get("action").clamp(-1.0, 1.0))
        return tensordict


def _make_policy(nets: PPONetworks) -> PPOPolicy:
    return PPOPolicy(nets.normalizer, _gaussian(nets.policy_net, return_log_prob=False))


def load_ppo_policy(path: str | os.PathLike, env_or_device: EnvBase | str | torch.device = "cpu") -> PPOPolicy:
    """Rebuild a trained PPO policy from ``checkpoints/best_policy.pt`` or ``checkpoints/last.pt``.

    Args:
        path: a checkpoint written by :class:`PPOTrainer`.
        env_or_device: an env (its device is used and its observation / action sizes are checked)
            or a device.

    Returns:
        A :class:`PPOPolicy` in eval mode: observation normalisation included, deterministic
        actions ``clamp(mu, -1, 1)``, reading ``"observation"`` and writing ``"action"``.

    Raises:
        FileNotFoundError: if there is no checkpoint at ``path``.
        ValueError: for a checkpoint that is not PPO's, or an env whose sizes do not match.
    """
    env = env_or_device if isinstance(env_or_device, EnvBase) else None
    device = env.device if env is not None else torch.device(env_or_device)
    ckpt = load_checkpoint(path, map_location=device)
    if ckpt.get("algorithm") != "ppo":
        raise ValueError(f"checkpoint {path} has algorithm={ckpt.get('algorithm')!r}, not 'ppo'; "
                         "use torchrl_shac.evaluation.load_policy for SHAC checkpoints.")
    obs_dim, action_dim = int(ckpt["obs_dim"]), int(ckpt["action_dim"])
    if env is not None:
        env_dims = (env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1])
        if env_dims != (obs_dim, action_dim):
            raise ValueError(f"the policy in {path} has (obs_dim, action_dim) = {(obs_dim, action_dim)}, "
                             f"the env has {env_dims}.")
    cfg = dict(ckpt["config"])
    cfg.update(logger="none", progress_bar=False)
    nets = PPONetworks(obs_dim, action_dim, PPOConfig(**cfg))
    policy = _make_policy(nets)
    policy.load_state_dict(ckpt["actor"])
    return policy.to(device).eval()


class _PPOLoss(ClipPPOLoss):
    """TorchRL's ClipPPOLoss with the critic loss (and its clip) in normalised value units.

    The critic writes de-normalised values (GAE needs real units); ``_critic_loss_inputs`` is
    ClipPPOLoss's documented hook for mapping target, prediction and old value onto the normalised
    scale, as :class:`~torchrl.objectives.multiagent.MAPPOLoss` does. The statistics are not updated
    here (the trainer does it once per batch).
    """

    value_denorm: ValueDenormalizer | None = None

    def _critic_loss_inputs(self, target_return, state_value, old_state_value):
        norm = self.value_denorm
        if norm is None:
            return target_return, state_value, old_state_value
        old = None if old_state_value is None else norm.normalize(old_state_value)
        return norm.normalize(target_return), norm.normalize(state_value), old


def _bounds_loss(mu: torch.Tensor, soft_bound: float = 1.1) -> torch.Tensor:
    """rl_games' ``bound_loss``: squared excess of the action mean beyond ``+-soft_bound``."""
    high = (mu - soft_bound).clamp_min(0.0) ** 2
    low = (mu + soft_bound).clamp_max(0.0) ** 2
    return (high + low).sum(-1).mean()


def _gaussian_kl(mu0: torch.Tensor, sigma0: torch.Tensor, mu1: torch.Tensor, sigma1: torch.Tensor) -> torch.Tensor:
    """Mean over the batch of KL(N(mu0, sigma0) || N(mu1, sigma1)), summed over action dims."""
    kl = torch.log(sigma1 / sigma0) + (sigma0**2 + (mu0 - mu1) ** 2) / (2.0 * sigma1**2) - 0.5
    return kl.sum(-1).mean()


# ---------------------------------------------------------------------------------------------- trainer
class PPOTrainer(TrainingLoop):
    """Trains the PPO baseline (see the module docstring for the loop and the design).

    Args:
        config: the run's :class:`PPOConfig`.

    Keyword Args:
        env: a batched env to collect from (default: ``make_env(config.env, requires_grad=False, ...)``).
        eval_env: a batched env for deterministic evaluation (default: one with ``config.eval_envs``
            worlds; every evaluation reseeds it with ``config.seed + 10_000``).

    Attributes:
        nets: the :class:`PPONetworks` (actor, critic, normalisers).
        policy: the deterministic :class:`PPOPolicy` used for evaluation and saved as the policy.
        collector: TorchRL's :class:`~torchrl.collectors.Collector` over the training env.
        loss: the ClipPPOLoss; ``gae``: the GAE module.

    Examples:
        >>> from torchrl_shac.trainers import PPOConfig, PPOTrainer
        >>> cfg = PPOConfig.for_env("cartpole_swingup", num_envs=4, horizon=4, epochs=2, eval_envs=2,
        ...                         num_minibatches=2, mini_epochs=1, logger="none", progress_bar=False,
        ...                         out_dir="/tmp/torchrl_shac_ppo_doctest", resume=False)
        >>> summary = PPOTrainer(cfg).train()
        >>> summary["epochs"], summary["env_steps"]
        (2, 32)
    """

    algorithm = "ppo"
    run_fields = ("env", "seed", "num_envs", "horizon", "hidden", "shared_network", "value_norm")
    history_keys = ("train_episode_reward", "eval_reward", "loss_objective", "loss_critic", "kl", "lr")

    def __init__(self, config: PPOConfig, *, env: EnvBase | None = None, eval_env: EnvBase | None = None) -> None:
        config.validate()
        self.config = cfg = config
        self.device = torch.device(cfg.device)
        torch.manual_seed(cfg.seed)
        self.out_dir = Path(cfg.out_dir)
        self.env = env if env is not None else make_env(
            cfg.env, num_envs=cfg.num_envs, device=cfg.device, seed=cfg.seed, requires_grad=False, **cfg.env_kwargs
        )
        if tuple(self.env.batch_size) != (cfg.num_envs,):
            raise ValueError(f"env has batch_size {tuple(self.env.batch_size)}, config.num_envs={cfg.num_envs}.")
        self.eval_env = eval_env if eval_env is not None else make_env(
            cfg.env, num_envs=cfg.eval_envs, device=cfg.device, seed=cfg.seed + 1, requires_grad=False,
            **cfg.env_kwargs,
        )
        self.obs_dim = self.env.observation_spec["observation"].shape[-1]
        self.action_dim = self.env.action_spec.shape[-1]

        # networks: shared (or separate) ELU MLP, Gaussian policy with a state-independent log-std
        self.nets = PPONetworks(self.obs_dim, self.action_dim, cfg).to(self.device)
        self.actor, self.critic = self.nets.actor, self.nets.critic
        self.policy = _make_policy(self.nets)
        # TorchRL's GAE and clipped PPO loss (advantages are standardised by the trainer, per batch)
        self.gae = GAE(gamma=cfg.gamma, lmbda=cfg.lmbda, value_network=self.critic, average_gae=False)
        self.loss = _PPOLoss(
            self.actor, self.critic, clip_epsilon=cfg.clip_epsilon, entropy_bonus=True,
            entropy_coeff=cfg.entropy_coef, critic_coeff=0.5 * cfg.critic_coef if cfg.critic_coef > 0 else None,
            loss_critic_type="l2", normalize_advantage=False, clip_value=cfg.clip_value,
        )
        self.loss.value_denorm = self.nets.value_denorm if cfg.value_norm else None
        self.params = list(self.nets.parameters())
        self.optim = torch.optim.Adam(self.params, lr=cfg.lr)
        # TorchRL's collector: stochastic actions, no gradients, worlds reset when done
        self.collector = Collector(
            self.env, self.actor, frames_per_batch=cfg.batch_size, total_frames=-1, device=self.device,
            exploration_type=ExplorationType.RANDOM, trust_policy=True, auto_register_policy_transforms=False,
        )
        self.logger = make_logger(cfg.logger, f"{cfg.env}_ppo_s{cfg.seed}", self.out_dir,
                                  wandb_project=cfg.wandb_project)
        self._init_counters()
        self.episodes = EpisodeTracker(cfg.num_envs)

    # ------------------------------------------------------------------ one epoch
    @property
    def lr(self) -> float:
        """The optimiser's current learning rate."""
        return float(self.optim.param_groups[0]["lr"])

    def _set_lr(self, lr: float) -> None:
        for g in self.optim.param_groups:
            g["lr"] = lr

    @torch.no_grad()
    def _advantages(self, data: TensorDictBase) -> TensorDictBase:
        cfg = self.config
        data.set(("next", "reward"), data.get(("next", "reward")) * cfg.reward_scale)
        data = self.gae(data)
        if self.nets.value_rms is not None:
            self.nets.value_rms.update(data.get("value_target"))
        if cfg.normalize_advantage:
            adv = data.get("advantage")
            data.set("advantage", (adv - adv.mean()) / (adv.std() + 1e-8))
        return data

    def _update(self, data: TensorDictBase) -> dict[str, float]:
        """``mini_epochs`` passes of ``num_minibatches`` Adam steps on the flattened batch."""
        cfg = self.config
        max_norm = cfg.grad_norm if cfg.grad_norm is not None else math.inf
        flat = data.reshape(-1)
        n, size = flat.shape[0], cfg.minibatch_size
        sums: dict[str, float] = {}
        steps = 0
        for _ in range(cfg.mini_epochs):
            perm = torch.randperm(n, device=self.device)
            for b in range(cfg.num_minibatches):
                batch = flat[perm[b * size:(b + 1) * size]]
                out = self.loss(batch)
                dist = self.actor.get_dist(batch.clone(False))  # the clone keeps the batch's old loc/scale
                mu, sigma = dist.mean, dist.stddev
                bounds = _bounds_loss(mu)
                loss = out["loss_objective"] + out["loss_entropy"] + cfg.bounds_loss_coef * bounds
                if "loss_critic" in out.keys():
                    loss = loss + out["loss_critic"]
                self.optim.zero_grad(set_to_none=True)
                loss.backward()
                grad_norm = torch.nn.utils.clip_grad_norm_(self.params, max_norm)
                if not (torch.isfinite(loss) and torch.isfinite(grad_norm)):
                    self.optim.zero_grad(set_to_none=True)
                    self.skipped_updates += 1
                    continue
                self.optim.step()
                kl = float(_gaussian_kl(mu.detach(), sigma.detach(), batch["loc"], batch["scale"]))
                if cfg.lr_schedule == "adaptive":  # rl_games' AdaptiveScheduler, per minibatch
                    if kl > 2.0 * cfg.kl_threshold:
                        self._set_lr(max(self.lr / 1.5, cfg.min_lr))
                    elif kl < 0.5 * cfg.kl_threshold:
                        self._set_lr(min(self.lr * 1.5, cfg.max_lr))
                step = {"loss_objective": out["loss_objective"], "loss_critic": out.get("loss_critic", 0.0),
                        "entropy": out["entropy"], "clip_fraction": out["clip_fraction"], "kl": kl,
                        "bounds_loss": bounds, "grad_norm": grad_norm,
                        "explained_variance": out.get("explained_variance", float("nan"))}
                for k, v in step.items():
                    sums[k] = sums.get(k, 0.0) + float(v.detach() if torch.is_tensor(v) else v)
                steps += 1
        return {k: v / max(steps, 1) for k, v in sums.items()}

    def train_epoch(self) -> dict[str, float]:
        """Collect one batch, compute advantages, update; returns the epoch's metrics."""
        cfg = self.config
        t0 = time.perf_counter()
        if cfg.lr_schedule == "linear":
            self._set_lr(cfg.lr + (cfg.min_lr - cfg.lr) * self.epoch / cfg.epochs)
        # 1. collect num_envs x horizon steps with the stochastic policy (no gradients)
        data = self.collector.next().to(self.device)
        self.episodes.update(data["next", "reward"].squeeze(-1), data["next", "done"].squeeze(-1))
        reward_mean = float(data["next", "reward"].mean())
        # 2. scaled rewards -> GAE advantages and value targets
        data = self._advantages(data)
        # 3. PPO epochs over shuffled minibatches
        metrics = self._update(data)
        # 4. the observation statistics absorb this batch (frozen while it was collected and used)
        if cfg.obs_norm:
            self.nets.normalizer.rms.update(data.get("observation"))
        self.epoch += 1
        self.env_steps += cfg.batch_size
        dt = time.perf_counter() - t0
        self.wall_clock += dt
        metrics.update(reward_mean=reward_mean, lr=self.lr, epoch_time_s=dt, env_steps_per_s=cfg.batch_size / dt,
                       action_std=float(self.nets.scale.log_std.detach().exp().mean()))
        if self.episodes.mean is not None:
            metrics["train_episode_reward"] = self.episodes.mean
        return metrics

    # ------------------------------------------------------------------ evaluation
    def evaluate(self) -> float:
        """Mean deterministic first-episode return over ``eval_envs`` worlds (fixed evaluation seed)."""
        self.eval_env.set_seed(self.config.seed + 10_000)
        self.policy.eval()
        return float(evaluate_policy(self.eval_env, self.policy).mean())

    # ------------------------------------------------------------------ checkpoints
    def _rng_state(self) -> dict[str, Any]:
        return rng_state(self.device, getattr(self.env, "_generator", None), own_generator_transforms(self.env))

    def _set_rng_state(self, state: dict[str, Any]) -> None:
        set_rng_state(state, self.device, getattr(self.env, "_generator", None), own_generator_transforms(self.env))

    def _policy_state(self) -> dict[str, Any]:
        """What :func:`load_ppo_policy` needs (the ``best_policy.pt`` content)."""
        return {
            "algorithm": "ppo",
            "actor": self.policy.state_dict(),
            "obs_rms": self.nets.normalizer.rms.state_dict(),
            "obs_dim": self.obs_dim,
            "action_dim": self.action_dim,
            "epoch": self.epoch,
            "env_steps": self.env_steps,
            "config": self.config.to_dict(),
        }

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue the run exactly (on the same device); also loadable by
        :func:`load_ppo_policy`."""
        # the collector's carried TensorDict (each world's current state) is runtime state that
        # Collector.state_dict() does not keep; our envs carry their whole state in it
        carrier = getattr(self.collector, "_carrier", None)
        return {
            **self._policy_state(),
            "nets": self.nets.state_dict(),
            "optim": self.optim.state_dict(),
            "collector": self.collector.state_dict(),
            "carrier": None if carrier is None else carrier.clone(),
            **self._counters_state(),
            "episodes": self.episodes.state_dict(),
            "rng": self._rng_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict` (e.g. from :func:`load_checkpoint`)."""
        if state.get("algorithm") != "ppo":
            raise ValueError(f"not a PPO trainer checkpoint (algorithm={state.get('algorithm')!r}).")
        self.nets.load_state_dict(state["nets"])
        self.optim.load_state_dict(state["optim"])
        self.collector.load_state_dict(state["collector"], strict=False)
        if state["carrier"] is not None:
            if not hasattr(self.collector, "_carrier"):
                raise RuntimeError("this torchrl Collector keeps no '_carrier'; cannot resume the running episodes.")
            self.collector._carrier = state["carrier"].to(self.device)
        self._load_counters(state)
        self.episodes.load_state_dict(state["episodes"])
        self._set_rng_state(state["rng"])

    def save(self, path: str | os.PathLike | None = None) -> Path:
        """Write a resumable checkpoint (default :attr:`checkpoint_path`)."""
        return save_checkpoint(self.state_dict(), path or self.checkpoint_path)

    def _save_best(self, reward: float) -> None:
        if reward > self.best_eval_reward:
            self.best_eval_reward = reward
            save_checkpoint({**self._policy_state(), "eval_reward": reward}, self.best_policy_path)

    # ------------------------------------------------------------------ the loop (TrainingLoop)
    def _summary_extra(self) -> dict[str, Any]:
        return {"optimizer": "adam"}

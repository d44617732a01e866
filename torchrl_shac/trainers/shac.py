"""SHAC and SHAC-ASAM training: the loop, evaluation, logging and checkpoints.

One epoch, top to bottom (``SHACTrainer.train_epoch``):

1. Take the window's start TensorDict: the last state of the previous window (graph cut), with
   observations normalised by the statistics frozen for this window.
2. Roll the stochastic actor out for ``horizon`` steps through the differentiable env; finished
   worlds reset inside the window. ``SHACLoss``'s actor loss is backpropagated through the rollout
   into the actor (:class:`~torchrl_shac.trainers.actor_window.ActorWindow`: no host
   synchronisation, replayed from one CUDA graph with ``window_cuda_graph=True`` on a GPU).
3. Actor update: Adam (SHAC), or the sharpness-aware two-pass update (SHAC-ASAM): perturb the
   actor to ``theta + eps``, re-simulate the *same* window (same start state, same exploration
   noise, same frozen normaliser), and step with that gradient. LookSAM does the second pass
   only every k-th epoch and reuses the sharpness direction in between.
4. TD(lambda) targets of the unperturbed window (target critic, ``SHACLoss.value_targets``).
5. Critic: ``critic_iterations`` passes over ``critic_minibatches`` shuffled minibatches of the
   unperturbed window's states and targets (:class:`~torchrl_shac.trainers.critic_fit.CriticFit`;
   replayed from one CUDA graph with ``cuda_graphs=True`` on a GPU); then a Polyak update of the
   target critic.
6. Update the observation statistics with the window's raw observations.

SHAC's rollout lives inside the update (it must carry gradients), so TorchRL's collectors, which
run under ``no_grad``, are not used; the trainer follows TorchRL's Trainer conventions where they
fit (loggers, ``SoftUpdate``, loss modules, ``state_dict`` checkpoints).
"""

from __future__ import annotations

import math
import time
import warnings
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp
from torchrl.objectives import SoftUpdate
from torchrl.objectives.utils import ValueEstimators

from torchrl_shac.envs import make_env
from torchrl_shac.modules import make_shac_actor, make_shac_critic
from torchrl_shac.objectives import SHACLoss
from torchrl_shac.optim import ASAM, SAM, LookSAM
from torchrl_shac.trainers.actor_window import ActorWindow
from torchrl_shac.trainers.checkpoint import rng_state, save_checkpoint, set_rng_state
from torchrl_shac.trainers.config import GRAPH_WINDOW_SOLVERS, SHACConfig
from torchrl_shac.trainers.critic_fit import CriticFit, restore_optimizer_mode, set_group_lr
from torchrl_shac.trainers.distributed import DistributedContext
from torchrl_shac.trainers.loop import EpisodeTracker, TrainingLoop, make_logger
from torchrl_shac.trainers.running_stats import RunningMeanStd
from torchrl_shac.transforms import StandardObservationNorm
from torchrl_shac.transforms._seeding import own_generator_transforms

__all__ = ["SHACTrainer", "evaluate_policy"]

OBS_NORM_KEY = "observation_norm"


def _base_env(env: EnvBase) -> EnvBase:
    return env.base_env if isinstance(env, TransformedEnv) else env


@torch.no_grad()
def evaluate_policy(env: EnvBase, policy, *, max_steps: int | None = None) -> torch.Tensor:
    """Return of the first episode of every world, with the policy's deterministic actions.

    Args:
        env: a (possibly transformed) batched env; it is reset first.
        policy: a TensorDict module writing ``"action"``.

    Keyword Args:
        max_steps: steps to run (default: the base env's ``episode_length``).

    Returns:
        A float tensor ``[num_envs]`` of undiscounted episode returns.
    """
    base = _base_env(env)
    steps = max_steps if max_steps is not None else getattr(base, "episode_length", 1000)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):  # no graph is built
        td = env.reset()
        ret = torch.zeros(env.batch_size, device=env.device)
        alive = torch.ones(env.batch_size, dtype=torch.bool, device=env.device)
        for t in range(steps):
            td = env.step(policy(td))
            ret += torch.where(alive, td["next", "reward"].squeeze(-1), torch.zeros_like(ret))
            alive &= ~td["next", "done"].squeeze(-1)
            # stop once every episode has ended, looking every 32 steps (a host synchronisation)
            if t % 32 == 31 and not alive.any():
                break
            td = step_mdp(td)
    return ret


class SHACTrainer(TrainingLoop):
    """Trains a SHAC (``optimizer="adam"``) or SHAC-ASAM (``"asam"``, ``"sam"``, ``"looksam"``) policy.

    Args:
        config: the run's :class:`SHACConfig`.

    Keyword Args:
        env: a differentiable batched env to train on (default: ``make_env(config.env, ...)``).
        eval_env: a batched env for deterministic evaluation (default: a no-grad copy of the env
            with ``config.eval_envs`` worlds).

    Examples:
        >>> from torchrl_shac.trainers import SHACConfig, SHACTrainer
        >>> cfg = SHACConfig.for_env("cartpole_swingup", num_envs=4, horizon=4, epochs=2, eval_envs=2,
        ...                          critic_minibatches=2, logger="none", progress_bar=False,
        ...                          out_dir="/tmp/torchrl_shac_doctest", resume=False)
        >>> summary = SHACTrainer(cfg).train()
        >>> summary["epochs"], summary["env_steps"]
        (2, 32)
    """

    algorithm = "shac"
    run_fields = ("env", "seed", "optimizer", "critic", "num_envs", "horizon", "actor_hidden", "critic_hidden",
                  "rho", "eta", "looksam_k", "looksam_alpha")
    history_keys = ("train_episode_reward", "eval_reward", "loss_actor", "loss_value")

    def __init__(self, config: SHACConfig, *, env: EnvBase | None = None, eval_env: EnvBase | None = None) -> None:
        config.validate()
        self.config = cfg = config
        self.dist = DistributedContext.from_environment(cfg.device)
        rank = self.dist.rank
        self.device = torch.device(self.dist.device(cfg.device))
        torch.manual_seed(cfg.seed)
        self.out_dir = Path(cfg.out_dir)
        env_kwargs = self._env_kwargs()
        base = env if env is not None else make_env(
            cfg.env, num_envs=cfg.num_envs, device=self.device, seed=cfg.seed + 7919 * rank, **env_kwargs
        )
        obs_dim = base.observation_spec["observation"].shape[-1]
        act_dim = base.action_spec.shape[-1]
        self.obs_rms = RunningMeanStd(obs_dim).to(self.device)
        self.obs_norm = self._make_obs_norm(obs_dim)
        self.env = TransformedEnv(base, self.obs_norm)
        eval_base = eval_env if eval_env is not None else make_env(
            cfg.env, num_envs=cfg.eval_envs, device=self.device, seed=cfg.seed + 1, requires_grad=False,
            **env_kwargs,
        )
        self.eval_obs_norm = self._make_obs_norm(obs_dim)
        self.eval_env = TransformedEnv(eval_base, self.eval_obs_norm)

        self.actor = make_shac_actor(obs_dim, act_dim, cfg.actor_hidden, obs_key=OBS_NORM_KEY,
                                     init_log_std=cfg.init_log_std).to(self.device)
        critic = make_shac_critic(obs_dim, cfg.critic_hidden, obs_key=OBS_NORM_KEY).to(self.device)
        self.loss = SHACLoss(self.actor, critic, bootstrap=cfg.critic).to(self.device)
        self.loss.make_value_estimator(ValueEstimators.TDLambda, gamma=cfg.gamma, lmbda=cfg.lmbda)
        with warnings.catch_warnings():  # TorchRL warns for eps < 0.5; DiffRL's Ant uses alpha = 0.2
            warnings.filterwarnings("ignore", message="Found an eps value")
            self.target_updater = SoftUpdate(self.loss, tau=1.0 - cfg.target_critic_alpha)
        self.actor_params = list(self.actor.parameters())
        self.critic_params = [p for n, p in self.loss.named_parameters() if n.startswith("critic_network_params")]
        # equal parameters on every rank; exploration noise and initial states differ per rank
        self.dist.broadcast_parameters([*self.actor.parameters(), *self.loss.parameters(), *self.loss.buffers()])
        torch.manual_seed(cfg.seed + 7919 * rank)
        self.actor_opt = self._make_actor_optimizer()
        graph = cfg.cuda_graphs and self.device.type == "cuda" and self.dist.world_size == 1
        self.critic_opt = torch.optim.Adam(self.critic_params, lr=cfg.critic_lr, betas=cfg.betas, foreach=True,
                                           capturable=graph)
        self.critic_fit = CriticFit(
            self.loss, self.critic_opt, iterations=cfg.critic_iterations,
            minibatches=cfg.critic_minibatches, max_grad_norm=cfg.grad_norm, cuda_graph=graph,
            average_gradients=None if graph else self.dist.average_gradients,
        )
        self.window = ActorWindow(self.env, self.actor, self.loss, horizon=cfg.horizon,
                                  cuda_graph=self._replays_window())
        name = f"{cfg.env}_{cfg.optimizer}_s{cfg.seed}"
        self.logger = make_logger(cfg.logger, name, self.out_dir, wandb_project=cfg.wandb_project) \
            if self.dist.is_main else None
        self._init_counters()
        self._carried: TensorDictBase | None = None
        self.episodes = EpisodeTracker(cfg.num_envs)

    # ------------------------------------------------------------------ construction helpers
    def _make_obs_norm(self, obs_dim: int) -> StandardObservationNorm:
        return StandardObservationNorm(
            loc=torch.zeros(obs_dim, device=self.device),
            scale=torch.ones(obs_dim, device=self.device),
            in_keys=["observation"],
            out_keys=[OBS_NORM_KEY],
        )

    def _make_actor_optimizer(self) -> torch.optim.Optimizer:
        cfg = self.config
        kw = dict(lr=cfg.actor_lr, betas=cfg.betas)
        if cfg.optimizer == "adam":
            return torch.optim.Adam(self.actor_params, **kw)
        if cfg.optimizer == "sam":
            return SAM(self.actor_params, torch.optim.Adam, rho=cfg.rho, **kw)
        if cfg.optimizer == "asam":
            return ASAM(self.actor_params, torch.optim.Adam, rho=cfg.rho, eta=cfg.eta, **kw)
        return LookSAM(self.actor_params, torch.optim.Adam, rho=cfg.rho, adaptive=True, eta=cfg.eta,
                       k=cfg.looksam_k, alpha=cfg.looksam_alpha, **kw)

    # ------------------------------------------------------------------ state helpers
    def _sync_obs_norm(self) -> None:
        if not self.config.obs_norm:
            return
        mean, std = self.obs_rms.mean.to(torch.float32), self.obs_rms.std()
        for t in (self.obs_norm, self.eval_obs_norm):
            t.loc.copy_(mean)
            t.scale.copy_(std)

    def _rng_state(self) -> dict[str, Any]:
        return rng_state(self.device, _base_env(self.env)._generator, own_generator_transforms(self.env))

    def _set_rng_state(self, state: dict[str, Any]) -> None:
        set_rng_state(state, self.device, _base_env(self.env)._generator, own_generator_transforms(self.env))

    def _window_start(self) -> TensorDictBase:
        if self._carried is None:
            self._carried = self.env.reset()
        # re-normalise the carried observation with this window's (frozen) statistics
        return self.obs_norm(self._carried.clone(False))

    def _set_lr(self) -> float:
        cfg = self.config
        frac = self.epoch / cfg.epochs if cfg.lr_schedule == "linear" else 0.0
        actor_lr = cfg.actor_lr + (cfg.min_lr - cfg.actor_lr) * frac
        critic_lr = cfg.critic_lr + (cfg.min_lr - cfg.critic_lr) * frac
        for g in self.actor_opt.param_groups:
            set_group_lr(g, actor_lr)
        for g in self.critic_opt.param_groups:
            set_group_lr(g, critic_lr)
        return actor_lr

    def _clip(self, params) -> torch.Tensor:
        max_norm = self.config.grad_norm if self.config.grad_norm is not None else math.inf
        return torch.nn.utils.clip_grad_norm_(params, max_norm)

    # ------------------------------------------------------------------ one epoch
    def _actor_update(self, start: TensorDictBase, rng: dict[str, Any]) -> tuple[dict[str, float], tuple]:
        """The actor pass at ``theta`` (and, sharpness-aware, at ``theta + eps``) and the step;
        returns the metrics and the unperturbed pass's ``(rollout, loss_actor, last)``."""
        opt = self.actor_opt
        opt.zero_grad(set_to_none=True)
        first = self.window(start)
        self.dist.average_gradients(self.actor_params)
        metrics = self._step_actor(start, rng)
        return metrics, first

    def _step_actor(self, start: TensorDictBase, rng: dict[str, Any]) -> dict[str, float]:
        """Clip and step with the gradient at ``theta`` in ``p.grad``; sharpness-aware, first
        re-run the window at ``theta + eps`` from the same start and random state."""
        opt = self.actor_opt
        metrics: dict[str, float] = {}
        if isinstance(opt, SAM) and not (isinstance(opt, LookSAM) and not opt.needs_ascent()):
            first_norm = self._clip(self.actor_params)
            if not torch.isfinite(first_norm):
                return self._skip_update(metrics)
            opt.first_step(zero_grad=True)
            self._set_rng_state(rng)  # the same exploration noise and resets as the first pass
            with torch.enable_grad():
                _, loss_perturbed, _ = self.window(start)
            self.dist.average_gradients(self.actor_params)
            grad_norm = self._clip(self.actor_params)
            if not torch.isfinite(grad_norm):
                opt.restore()  # back to theta, no update
                return self._skip_update(metrics)
            opt.second_step(zero_grad=False)
            metrics["loss_actor_perturbed"] = float(loss_perturbed.detach())
            metrics["perturbation_norm"] = float(opt.last_perturbation_norm)
        else:
            grad_norm = self._clip(self.actor_params)
            if not torch.isfinite(grad_norm):
                return self._skip_update(metrics)
            if isinstance(opt, LookSAM):
                opt.reuse_step()
            else:
                opt.step()
        metrics["actor_grad_norm"] = float(grad_norm)
        return metrics

    def _skip_update(self, metrics: dict[str, float]) -> dict[str, float]:
        """A non-finite actor gradient: drop it, count it, keep the weights."""
        self.actor_opt.zero_grad(set_to_none=True)
        self.skipped_updates += 1
        metrics["actor_grad_norm"] = float("nan")
        return metrics

    def _fit_critic(self, data: TensorDictBase) -> float:
        """DiffRL's critic fit (:class:`CriticFit`; one CUDA-graph replay per epoch with
        ``cuda_graphs=True`` on a GPU); the loss is read back once."""
        return float(self.critic_fit(data))

    def train_epoch(self) -> dict[str, float]:
        """One SHAC / SHAC-ASAM epoch (see the module docstring); returns its metrics."""
        cfg = self.config
        t0 = time.perf_counter()
        actor_lr = self._set_lr()
        start = self._window_start()
        rng = self._rng_state()
        # the window's autograd graph (its nodes hold the Warp tapes and buffers of every step) is
        # released inside the pass, before the critic fit: nothing of it is alive, or freed, during
        # the fit's CUDA-graph capture, and the fit's peak memory is lower
        metrics, (data, loss_actor, last) = self._actor_update(start, rng)
        del start
        target = self.loss.value_targets(data)
        if cfg.critic:
            metrics["loss_value"] = self._fit_critic(data)
            self.target_updater.step()
        if cfg.obs_norm:
            self.obs_rms.merge(*self.dist.global_moments(data["observation"]))
            self._sync_obs_norm()
        self.episodes.update(data["next", "reward"].squeeze(-1), data["next", "done"].squeeze(-1))
        self._carried = last  # the next window starts where this one ended (done worlds reset)
        self.epoch += 1
        steps = cfg.num_envs * cfg.horizon * self.dist.world_size
        self.env_steps += steps
        dt = time.perf_counter() - t0
        self.wall_clock += dt
        metrics.update(
            loss_actor=float(loss_actor),
            reward_mean=float(data["next", "reward"].mean()),
            value_target_mean=float(target.mean()),
            actor_lr=actor_lr,
            epoch_time_s=dt,
            env_steps_per_s=steps / dt,
        )
        if self.episodes.mean is not None:
            metrics["train_episode_reward"] = self.episodes.mean
        return metrics

    # ------------------------------------------------------------------ evaluation
    def evaluate(self) -> float | None:
        """Mean deterministic episode return over ``eval_envs`` worlds (fixed evaluation seed);
        ``None`` on ranks other than 0."""
        if not self.dist.is_main:
            return None
        _base_env(self.eval_env).set_seed(self.config.seed + 10_000)
        return float(evaluate_policy(self.eval_env, self.actor).mean())

    # ------------------------------------------------------------------ checkpoints
    def _defining_fields(self) -> tuple[str, ...]:
        looksam = ("looksam_k", "looksam_alpha")
        unused = {"adam": ("rho", "eta", *looksam), "sam": ("eta", *looksam), "asam": looksam}
        return tuple(f for f in self.run_fields if f not in unused.get(self.config.optimizer, ()))

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue the run exactly (on the same device)."""
        return {
            "algorithm": "shac",
            "config": self.config.to_dict(),
            "actor": self.actor.state_dict(),
            "loss": self.loss.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "obs_rms": self.obs_rms.state_dict(),
            **self._counters_state(),
            # every rank's own part (collected on rank 0 when distributed)
            "ranks": self.dist.gather_to_main(self._rank_state()),
        }

    def _rank_state(self) -> dict[str, Any]:
        return {
            "carried": None if self._carried is None else self._carried.detach().clone().cpu(),
            "episodes": self.episodes.state_dict(),
            "rng": {k: v.cpu() for k, v in self._rng_state().items()},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict` (e.g. from :func:`load_checkpoint`)."""
        self.actor.load_state_dict(state["actor"])
        self.loss.load_state_dict(state["loss"])
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        restore_optimizer_mode(self.critic_opt, capturable=self.critic_fit.cuda_graph)
        self.critic_fit.reset()
        self.window.reset()
        self.obs_rms.load_state_dict(state["obs_rms"])
        self._sync_obs_norm()
        self._load_counters(state)
        ranks = state["ranks"]
        if len(ranks) != self.dist.world_size:
            raise ValueError(
                f"the checkpoint was written by {len(ranks)} rank(s) but this run has {self.dist.world_size}; "
                f"resume with --nproc-per-node {len(ranks)} or start a new out_dir."
            )
        mine = ranks[self.dist.rank]
        self._carried = None if mine["carried"] is None else mine["carried"].to(self.device)
        self.episodes.load_state_dict(mine["episodes"])
        self._set_rng_state(mine["rng"])

    def save(self, path: str | Path | None = None) -> Path:
        """Write a resumable checkpoint (default :attr:`checkpoint_path`); collective when distributed,
        rank 0 writes."""
        state = self.state_dict()
        path = Path(path or self.checkpoint_path)
        if self.dist.is_main:
            save_checkpoint(state, path)
        self.dist.barrier()
        return path

    def _save_best(self, reward: float | None) -> None:
        if reward is not None and reward > self.best_eval_reward:
            self.best_eval_reward = reward
            save_checkpoint(
                {"algorithm": "shac", "actor": self.actor.state_dict(), "obs_rms": self.obs_rms.state_dict(),
                 "eval_reward": reward,
                 "epoch": self.epoch, "config": self.config.to_dict()},
                self.best_policy_path,
            )

    # ------------------------------------------------------------------ the loop (TrainingLoop)
    def _progress_desc(self) -> str:
        return f"{self.config.env} {self.config.optimizer}"

    def _replays_window(self) -> bool:
        """Whether the actor's window is replayed from a CUDA graph (``window_cuda_graph`` on a
        CUDA device, one process; eager on the CPU and under torchrun)."""
        return self.config.window_cuda_graph and self.device.type == "cuda" and self.dist.world_size == 1

    def _env_kwargs(self) -> dict[str, Any]:
        """``config.env_kwargs``, plus the env's :data:`~torchrl_shac.trainers.config.GRAPH_WINDOW_SOLVERS`
        entry when no ``solver`` is named and the window will be replayed from a CUDA graph (its
        ``solver_options`` under the user's own)."""
        cfg = self.config
        kwargs = dict(cfg.env_kwargs)
        if "solver" not in kwargs and self._replays_window() and cfg.env in GRAPH_WINDOW_SOLVERS:
            entry = GRAPH_WINDOW_SOLVERS[cfg.env]
            kwargs["solver"] = entry["solver"]
            if "solver_options" in entry:
                kwargs["solver_options"] = {**entry["solver_options"], **kwargs.get("solver_options", {})}
        return kwargs

    def _summary_extra(self) -> dict[str, Any]:
        return {"optimizer": self.config.optimizer, "solver": getattr(_base_env(self.env), "solver", None)}

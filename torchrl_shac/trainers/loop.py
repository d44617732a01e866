"""What every trainer of the package shares: the epoch loop, logging, episode tracking, summaries.

A trainer (:class:`~torchrl_shac.trainers.SHACTrainer`, :class:`~torchrl_shac.trainers.PPOTrainer`)
subclasses :class:`TrainingLoop` and provides ``train_epoch()``, ``evaluate()``, ``state_dict()`` /
``load_state_dict()``, ``save()`` and ``_save_best(reward)``; the loop does the rest: resume,
periodic evaluation, logging, checkpoints, the wall-clock budget, the progress bar and
``summary.json``. A ``SIGTERM`` (what ``timeout``, Slurm and most job schedulers send) ends the run
like the wall-clock budget does: the current epoch finishes, then an evaluation, a checkpoint and
the summary are written, and rerunning the command resumes. A ``KeyboardInterrupt`` (Ctrl-C)
checkpoints only between epochs: one in the middle of an epoch keeps the last checkpoint, which a
half-done epoch would not resume exactly. A run killed without that chance (``SIGKILL``, a lost
machine) resumes from its last checkpoint; the CSV logs' rows of the epochs after it are dropped on
resume, since those epochs run again (and a run that starts afresh in a directory with logs drops
all their rows). A checkpoint is resumed only by the run that wrote it: one whose run-defining
config fields (:attr:`TrainingLoop.run_fields`: env, seed, sizes, algorithm) differ raises a
``ValueError`` instead of continuing another run's training.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import threading
from pathlib import Path
from typing import Any

import torch

from torchrl_shac.trainers.checkpoint import load_checkpoint
from torchrl_shac.trainers.distributed import DistributedContext

__all__ = ["TrainingLoop", "EpisodeTracker", "make_logger"]


def make_logger(kind: str, exp_name: str, out_dir: Path, *, wandb_project: str = "torchrl_shac"):
    """A TorchRL logger writing under ``out_dir/logs`` (``kind``: csv, tensorboard, wandb or none).

    wandb runs offline unless ``WANDB_MODE`` says otherwise.
    """
    if kind == "none":
        return None
    if kind == "csv":
        from torchrl.record.loggers.csv import CSVLogger

        return CSVLogger(exp_name=exp_name, log_dir=str(out_dir / "logs"))
    if kind == "tensorboard":
        from torchrl.record.loggers.tensorboard import TensorboardLogger

        return TensorboardLogger(exp_name=exp_name, log_dir=str(out_dir / "logs"))
    if kind == "wandb":
        from torchrl.record.loggers.wandb import WandbLogger

        offline = os.environ.get("WANDB_MODE", "offline") == "offline"
        return WandbLogger(exp_name=exp_name, offline=offline, save_dir=str(out_dir), project=wandb_project)
    raise ValueError(f"logger must be 'csv', 'tensorboard', 'wandb' or 'none', got {kind!r}.")


class EpisodeTracker:
    """Undiscounted training-episode returns of a batch of worlds, from rollouts ``[N, T]``.

    The bookkeeping runs on the host: one copy of a rollout's rewards and dones per update, instead of
    a device synchronisation per time step.

    Args:
        num_envs: worlds.

    Keyword Args:
        keep: how many finished returns :attr:`mean` averages over.
    """

    def __init__(self, num_envs: int, *, keep: int = 100) -> None:
        self.running = torch.zeros(num_envs)
        self.finished: list[float] = []
        self.keep = keep

    def update(self, reward: torch.Tensor, done: torch.Tensor) -> None:
        """Add a rollout's rewards and episode ends (each ``[N, T]``)."""
        reward, done = reward.detach().to("cpu", torch.float32), done.detach().to("cpu", torch.bool)
        for t in range(reward.shape[1]):
            self.running += reward[:, t]
            if done[:, t].any():
                self.finished.extend(self.running[done[:, t]].tolist())
                self.running = torch.where(done[:, t], torch.zeros_like(self.running), self.running)
        self.finished = self.finished[-self.keep:]

    @property
    def mean(self) -> float | None:
        """Mean of the last finished returns (``None`` before the first episode ends)."""
        return sum(self.finished) / len(self.finished) if self.finished else None

    def state_dict(self) -> dict[str, Any]:
        return {"running": self.running.clone().cpu(), "finished": list(self.finished)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.running = state["running"].to("cpu", torch.float32)
        self.finished = list(state["finished"])


class TrainingLoop:
    """The epoch loop shared by the trainers (a mixin; see the module docstring).

    Subclasses set in ``__init__``: ``config`` (with ``epochs``, ``eval_interval``,
    ``log_interval``, ``checkpoint_interval``, ``time_limit_s``, ``resume``, ``progress_bar``,
    ``env``, ``seed``), ``device``, ``out_dir``, ``logger``, ``env``, ``episodes``
    (:class:`EpisodeTracker`) and call :meth:`_init_counters`; optionally ``dist``.
    """

    algorithm: str = ""
    #: config fields that define a run: a checkpoint written with other values is not resumed
    run_fields: tuple[str, ...] = ("env", "seed")
    #: metrics copied into the in-memory / checkpointed ``history``
    history_keys: tuple[str, ...] = ("train_episode_reward", "eval_reward")
    dist: DistributedContext = DistributedContext()

    def _init_counters(self) -> None:
        self.epoch = 0
        self.env_steps = 0
        self.wall_clock = 0.0
        self.best_eval_reward = -math.inf
        self.initial_eval_reward: float | None = None
        self.last_eval_reward: float | None = None
        self.skipped_updates = 0
        self.history: list[dict[str, float]] = []
        self._nonfinite_resets_before = 0  # the env's non-finite resets before the last resume
        self._mid_epoch = False

    _COUNTERS = ("epoch", "env_steps", "wall_clock", "best_eval_reward", "initial_eval_reward",
                 "last_eval_reward", "skipped_updates", "history")

    def _counters_state(self) -> dict[str, Any]:
        return {**{k: getattr(self, k) for k in self._COUNTERS}, "nonfinite_resets": self.nonfinite_resets}

    def _load_counters(self, state: dict[str, Any]) -> None:
        for k in self._COUNTERS:
            setattr(self, k, state[k])
        self._nonfinite_resets_before = int(state.get("nonfinite_resets", 0)) - self._env_nonfinite_resets()

    def _env_nonfinite_resets(self) -> int:
        base_env = getattr(self.env, "base_env", self.env)
        return int(getattr(base_env, "num_nonfinite_resets", 0))

    @property
    def nonfinite_resets(self) -> int:
        """Worlds reset for a non-finite state over the whole run, resumes included."""
        return self._nonfinite_resets_before + self._env_nonfinite_resets()

    def _defining_fields(self) -> tuple[str, ...]:
        """The :attr:`run_fields` that matter for this run's config (a trainer may drop unused ones)."""
        return self.run_fields

    def _check_resumable(self, state: dict[str, Any]) -> None:
        """Raise ``ValueError`` if the checkpoint ``state`` was written by a run whose
        :attr:`run_fields` differ from this one's (e.g. another seed into the same ``out_dir``)."""
        saved = state.get("config") or {}
        mine = self.config.to_dict()

        def norm(v: Any) -> Any:
            return [norm(x) for x in v] if isinstance(v, (list, tuple)) else v

        for name in self._defining_fields():
            if name in saved and name in mine and norm(saved[name]) != norm(mine[name]):
                raise ValueError(
                    f"{self.checkpoint_path} belongs to another run: its {name} is {saved[name]!r}, this "
                    f"run's is {mine[name]!r}. Give this run its own out_dir (--out-dir), or pass "
                    f"resume=False (--resume false) to start over in this one."
                )

    @property
    def checkpoint_path(self) -> Path:
        """``out_dir/checkpoints/last.pt``."""
        return self.out_dir / "checkpoints" / "last.pt"

    @property
    def best_policy_path(self) -> Path:
        """``out_dir/checkpoints/best_policy.pt``."""
        return self.out_dir / "checkpoints" / "best_policy.pt"

    def _log(self, metrics: dict[str, float]) -> None:
        if self.logger is None:
            return
        for k, v in metrics.items():
            if isinstance(v, (int, float)) and math.isfinite(v):
                self.logger.log_scalar(k, v, step=self.env_steps)

    _stop_requested: bool = False

    def _out_of_time(self) -> bool:
        """Whether ``time_limit_s`` has passed or a ``SIGTERM`` asked to stop (decided on rank 0 and
        shared, so all ranks stop together)."""
        limit = self.config.time_limit_s
        if limit is None and not self._stop_requested and not self.dist.enabled:
            return False
        stop = self._stop_requested or (limit is not None and self.wall_clock >= limit)
        flag = torch.tensor([float(stop)], device=self.device)
        if self.dist.enabled:
            torch.distributed.broadcast(flag, src=0)
        return bool(flag.item())

    def _drop_logs_after_checkpoint(self) -> None:
        """Remove the CSV logger's rows of steps after ``env_steps`` (the checkpoint's on resume, 0
        on a fresh start): a run killed between two checkpoints logged epochs that the resumed run
        repeats, and its CSVs would hold them twice (a fresh start, every earlier row). A row cut
        off by the kill (no newline, not ``step,value``) goes too. Other loggers (TensorBoard,
        wandb) keep what they wrote."""
        from torchrl.record.loggers.csv import CSVLogger

        if not isinstance(self.logger, CSVLogger) or not self.dist.is_main:
            return

        def logged_before(line: str) -> bool:
            fields = line.rstrip("\n").split(",")
            try:
                return line.endswith("\n") and len(fields) == 2 and float(fields[0]) <= self.env_steps
            except ValueError:
                return False

        for path in (Path(self.logger.experiment.log_dir) / "scalars").glob("*.csv"):
            lines = path.read_text().splitlines(keepends=True)
            kept = [ln for ln in lines if logged_before(ln)]
            if len(kept) < len(lines):
                tmp = path.with_suffix(".csv.tmp")
                tmp.write_text("".join(kept))
                os.replace(tmp, path)

    def _progress_desc(self) -> str:
        return f"{self.config.env} {self.algorithm}"

    def _can_save_on_interrupt(self) -> bool:
        """Whether a KeyboardInterrupt may checkpoint: only between epochs (a half-done epoch would
        not resume exactly) and not under torchrun (a collective save could hang one rank)."""
        return not self.dist.enabled and not self._mid_epoch

    @contextlib.contextmanager
    def _stop_on_sigterm(self):
        """While training, a ``SIGTERM`` sets a flag that ends the run after the current epoch
        (see the module docstring); the previous handler is restored afterwards."""
        if threading.current_thread() is not threading.main_thread():
            yield
            return

        def request_stop(signum, frame):
            self._stop_requested = True

        previous = signal.signal(signal.SIGTERM, request_stop)
        try:
            yield
        finally:
            signal.signal(signal.SIGTERM, previous)

    def train(self) -> dict[str, Any]:
        """Run (or resume) the configured epochs; return and write ``out_dir/summary.json``."""
        with self._stop_on_sigterm():
            return self._train()

    def _train(self) -> dict[str, Any]:
        cfg = self.config
        if cfg.resume and self.checkpoint_path.is_file():
            state = load_checkpoint(self.checkpoint_path, map_location=self.device)
            self._check_resumable(state)
            self.load_state_dict(state)
        self._drop_logs_after_checkpoint()  # a fresh start (env_steps 0) drops every row of an earlier run
        if self.initial_eval_reward is None:
            self.initial_eval_reward = self.last_eval_reward = self.evaluate()
            self._save_best(self.initial_eval_reward)
        bar = None
        if cfg.progress_bar and self.dist.is_main:
            from tqdm.auto import tqdm

            bar = tqdm(total=cfg.epochs, initial=self.epoch, desc=self._progress_desc(), dynamic_ncols=True)
        try:
            while self.epoch < cfg.epochs:
                self._mid_epoch = True
                metrics = self.train_epoch()
                self._mid_epoch = False
                out_of_time = self._out_of_time()
                last = self.epoch == cfg.epochs or out_of_time
                if last or (cfg.eval_interval and self.epoch % cfg.eval_interval == 0):
                    self.last_eval_reward = metrics["eval_reward"] = self.evaluate()
                    self._save_best(self.last_eval_reward)
                if self.epoch % cfg.log_interval == 0 or last:
                    self._log({**metrics, "env_steps": self.env_steps, "wall_clock_s": self.wall_clock})
                    self.history.append({"epoch": self.epoch, "env_steps": self.env_steps,
                                         "wall_clock_s": self.wall_clock,
                                         **{k: v for k, v in metrics.items() if k in self.history_keys}})
                if self.epoch % cfg.checkpoint_interval == 0 or last:
                    self.save()
                if bar is not None:
                    bar.update(1)
                    reward = metrics.get("train_episode_reward", metrics.get("reward_mean", math.nan))
                    evaluated = self.last_eval_reward if self.last_eval_reward is not None else math.nan
                    bar.set_postfix(reward=f"{reward:.1f}", eval=f"{evaluated:.1f}",
                                    sps=f"{metrics['env_steps_per_s']:.0f}")
                if out_of_time:
                    break
            self.dist.barrier()
        except KeyboardInterrupt:
            if self._can_save_on_interrupt():
                self.save()
            raise
        finally:
            if bar is not None:
                bar.close()
        return self.write_summary()

    def _summary_extra(self) -> dict[str, Any]:
        """Trainer-specific ``summary.json`` fields."""
        return {}

    def write_summary(self) -> dict[str, Any]:
        """``out_dir/summary.json``: rewards, env steps, wall clock and the config (rank 0 writes)."""
        summary = {
            "env": self.config.env,
            "algorithm": self.algorithm,
            "seed": self.config.seed,
            "epochs": self.epoch,
            "target_epochs": self.config.epochs,
            "env_steps": self.env_steps,
            "wall_clock_s": self.wall_clock,
            "time_per_epoch_s": self.wall_clock / max(self.epoch, 1),
            "initial_eval_reward": self.initial_eval_reward,
            "final_eval_reward": self.last_eval_reward,
            "best_eval_reward": self.best_eval_reward,
            "train_episode_reward": self.episodes.mean,
            "skipped_updates": self.skipped_updates,
            "nonfinite_resets": self.nonfinite_resets,
            "device": str(self.device),
            "world_size": self.dist.world_size,
            **self._summary_extra(),
            "config": self.config.to_dict(),
        }
        if self.dist.is_main:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            (self.out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
        return summary

"""Configuration of SHAC / SHAC-ASAM training, with DiffRL's per-env defaults."""

from __future__ import annotations

import argparse
import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Literal

from torchrl_shac._validation import is_int

__all__ = ["RunConfig", "SHACConfig", "ENV_DEFAULTS", "GRAPH_WINDOW_SOLVERS", "config_from_args"]


@dataclass
class RunConfig:
    """The fields every training run has (seeding, device, evaluation, checkpoints, logging); the
    algorithm configs (:class:`SHACConfig`, ``PPOConfig``) extend it."""

    seed: int = 0
    """Seed of torch, the env's generator and the evaluation env."""
    device: str = "cpu"
    """``cpu`` or ``cuda:N``."""
    eval_interval: int = 50
    """Run deterministic evaluation episodes every this many epochs (0 disables; an evaluation before
    the first epoch and one after the last always run)."""
    eval_envs: int = 16
    """Worlds (= episodes) per evaluation."""
    checkpoint_interval: int = 50
    """Save a resumable checkpoint every this many epochs (and at the end)."""
    log_interval: int = 1
    """Log scalars every this many epochs."""
    out_dir: str = "runs"
    """Run directory: logs, checkpoints, ``summary.json``."""
    logger: Literal["csv", "wandb", "tensorboard", "none"] = "csv"
    """TorchRL logger backend (wandb runs offline unless ``WANDB_MODE`` says otherwise)."""
    wandb_project: str = "torchrl_shac"
    """wandb project name."""
    resume: bool = True
    """Resume from ``out_dir/checkpoints/last.pt`` if it exists."""
    time_limit_s: float | None = None
    """Stop (evaluate, checkpoint, write the summary) once the run's training wall clock passes this
    many seconds. ``None``: no limit. The clock is the run's total over all its resumes (what
    ``summary.json`` reports as ``wall_clock_s``), so a run that stopped at its limit continues when
    rerun with a larger one (rerun with the same limit, it trains one more epoch and stops). It
    counts the training epochs only: start-up and evaluations come on top, so under an outer limit
    (a job scheduler, ``timeout``) leave room for them — or rely on ``SIGTERM``, on which a trainer
    stops the same way."""
    progress_bar: bool = True
    """Show a tqdm progress bar with reward and env-steps/s."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Extra keyword arguments for ``make_env`` (e.g. ``{"episode_length": 500}``)."""

    def _validate_run(self) -> None:
        """Raise ``ValueError`` naming the first bad run field."""
        for name in ["eval_envs", "checkpoint_interval", "log_interval"]:
            v = getattr(self, name)
            if not is_int(v) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}.")
        if not is_int(self.eval_interval) or self.eval_interval < 0:
            raise ValueError(f"eval_interval must be an integer >= 0 (0 disables periodic evaluation), "
                             f"got {self.eval_interval!r}.")
        if self.time_limit_s is not None and not self.time_limit_s > 0:
            raise ValueError(f"time_limit_s must be > 0 or None, got {self.time_limit_s!r}.")
        if self.logger not in ("csv", "wandb", "tensorboard", "none"):
            raise ValueError(f"logger must be one of ('csv', 'wandb', 'tensorboard', 'none'), got {self.logger!r}.")
        if not isinstance(self.env_kwargs, dict):
            raise ValueError(f"env_kwargs must be a dict, got {self.env_kwargs!r}.")

    def to_dict(self) -> dict[str, Any]:
        """A JSON-friendly dict of every field."""
        return dataclasses.asdict(self)


@dataclass
class SHACConfig(RunConfig):
    """Everything a SHAC or SHAC-ASAM run needs. Build one with :meth:`for_env` to get DiffRL's
    per-env defaults, then override fields."""

    env: str = "cartpole_swingup"
    """Registered env name (``torchrl_shac.envs.list_envs()``)."""
    num_envs: int = 64
    """Parallel worlds per process (DiffRL's ``num_actors``); under torchrun every rank simulates this many."""
    horizon: int = 32
    """Short-horizon window length h (``steps_num``)."""
    epochs: int = 500
    """Number of actor updates (``max_epochs``); each simulates ``num_envs * horizon`` env steps."""
    actor_hidden: tuple[int, ...] = (64, 64)
    """Hidden sizes of the actor MLP (ELU + LayerNorm)."""
    critic_hidden: tuple[int, ...] = (64, 64)
    """Hidden sizes of the critic MLP (ELU + LayerNorm)."""
    actor_lr: float = 1e-2
    """Initial actor learning rate."""
    critic_lr: float = 1e-3
    """Initial critic learning rate."""
    lr_schedule: Literal["linear", "constant"] = "linear"
    """``linear``: decay from the initial rate towards ``min_lr``, as DiffRL does: epoch ``e`` (from 0)
    uses ``lr + (min_lr - lr) * e / epochs``, so the last epoch's rate is one step short of
    ``min_lr``."""
    min_lr: float = 1e-5
    """The rate the linear schedule decays towards (at most ``actor_lr`` and ``critic_lr``)."""
    betas: tuple[float, float] = (0.7, 0.95)
    """Adam betas of both optimisers (DiffRL)."""
    gamma: float = 0.99
    """Discount factor (actor loss and TD(lambda) targets)."""
    lmbda: float = 0.95
    """TD(lambda) parameter of the critic targets."""
    critic_iterations: int = 16
    """Passes over the window's data per epoch when fitting the critic."""
    critic_minibatches: int = 4
    """Minibatches per critic pass (minibatch size = num_envs * horizon / critic_minibatches)."""
    cuda_graphs: bool = True
    """On a CUDA device in a single process, capture the critic fit (all its passes and minibatches)
    in a CUDA graph and replay it each epoch instead of launching ~3,000 small kernels from Python.
    Ignored on the CPU and under torchrun (eager there). The replayed fit equals the eager one (GPU
    tests, H100, 2026-12-12) and resumes across modes; on an H200 it cut a SHAC epoch on Ant from
    0.469 s to 0.285 s and a SHAC-ASAM epoch from 0.708 s to 0.501 s (docs/benchmarks.md).
    ``--cuda-graphs false`` for the eager fit."""
    window_cuda_graph: bool = True
    """On a CUDA device in a single process, capture the actor's window (every step forward, the
    actor loss and its backward) in a CUDA graph on the second epoch and replay it afterwards,
    SHAC-ASAM's second pass included (:class:`~torchrl_shac.trainers.actor_window.ActorWindow`).
    The replayed window equals the eager one and a replayed training run the eager run (GPU tests,
    H100, 2026-12-13). Ant at 64 worlds on an H100: a SHAC epoch in 0.126 s against 0.211 s eagerly,
    SHAC-ASAM 0.233 s against 0.429 s (``benchmarks/shac_epoch_time.py``, docs/benchmarks.md); the
    Humanoid, whose step is kernel-bound, gains ~1 %. A window that cannot be captured (an env or
    transform that synchronises with the host) warns and runs eagerly. Ignored on the CPU and under
    torchrun (eager there). ``--window-cuda-graph false`` for the eager window. With it, the Ant and
    the Humanoid run on the generated level kernels (``solver="fused_levels"``) unless ``env_kwargs``
    names a ``solver``
    (:data:`GRAPH_WINDOW_SOLVERS`; ``summary.json`` records the solver used)."""
    target_critic_alpha: float = 0.2
    """Polyak factor: target <- alpha * target + (1 - alpha) * critic, once per epoch."""
    grad_norm: float | None = 1.0
    """Global grad-norm clip of actor and critic gradients (``None`` disables clipping)."""
    obs_norm: bool = True
    """Normalise observations with running mean/std, frozen during each window."""
    init_log_std: float = -1.0
    """Initial state-independent log-std of the actor."""
    critic: bool = True
    """Learn a critic and bootstrap the window with it (SHAC). ``False`` with ``horizon`` equal to the
    episode length is BPTT, the analytic policy gradient baseline (``examples/train_bptt.py``)."""
    optimizer: Literal["adam", "sam", "asam", "looksam"] = "adam"
    """Actor optimiser: plain Adam (SHAC), SAM, ASAM (SHAC-ASAM) or LookSAM-ASAM (cheap variant)."""
    rho: float = 0.05
    """Radius of the sharpness-aware neighbourhood (the paper uses 0.75 for ASAM on Ant)."""
    eta: float = 0.01
    """ASAM's offset in ``T = |theta| + eta`` (so that zero weights are perturbed too)."""
    looksam_k: int = 5
    """LookSAM: recompute the sharpness direction every k-th update."""
    looksam_alpha: float = 0.7
    """LookSAM: weight of the reused sharpness component (the LookSAM paper's 0.7; on Cartpole 0 to 0.3
    learned much better, see docs/results.md section 4.1)."""
    out_dir: str = "runs/shac"
    """Run directory: logs, checkpoints, ``summary.json``."""

    @classmethod
    def for_env(cls, env: str, **overrides: Any) -> SHACConfig:
        """DiffRL's SHAC configuration for ``env`` (``ENV_DEFAULTS``), then ``overrides``."""
        base = dict(ENV_DEFAULTS.get(env, {}))
        base.update(overrides)
        return cls(env=env, **base)

    def __post_init__(self) -> None:
        self.actor_hidden = tuple(int(h) for h in self.actor_hidden)
        self.critic_hidden = tuple(int(h) for h in self.critic_hidden)
        self.betas = tuple(float(b) for b in self.betas)
        self.validate()

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first bad field and what it accepts."""
        self._validate_run()
        positive_ints = ["num_envs", "horizon", "epochs", "critic_iterations", "critic_minibatches", "looksam_k"]
        for name in positive_ints:
            v = getattr(self, name)
            if not is_int(v) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}.")
        for name in ["actor_lr", "critic_lr", "min_lr"]:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive finite float, got {v!r}.")
        for name, lo, hi in [("gamma", 0.0, 1.0), ("lmbda", 0.0, 1.0), ("target_critic_alpha", 0.0, 1.0),
                             ("looksam_alpha", 0.0, math.inf)]:
            v = getattr(self, name)
            if not (lo <= v <= hi):
                raise ValueError(f"{name} must be in [{lo}, {hi}], got {v!r}.")
        for name in ["rho", "eta"]:
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite float >= 0, got {v!r}.")
        if self.lr_schedule == "linear":
            for name in ["actor_lr", "critic_lr"]:
                if self.min_lr > getattr(self, name):
                    raise ValueError(f"min_lr={self.min_lr} is above {name}={getattr(self, name)}: the linear "
                                     f"schedule decays towards min_lr; lower min_lr or use lr_schedule='constant'.")
        if self.grad_norm is not None and not self.grad_norm > 0:
            raise ValueError(f"grad_norm must be > 0 or None (no clipping), got {self.grad_norm!r}.")
        choices = {"optimizer": ("adam", "sam", "asam", "looksam"), "lr_schedule": ("linear", "constant")}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}.")
        if (self.num_envs * self.horizon) % self.critic_minibatches:
            raise ValueError(
                f"critic_minibatches={self.critic_minibatches} must divide num_envs * horizon = "
                f"{self.num_envs * self.horizon}."
            )


#: DiffRL's ``examples/cfg/shac/<env>.yaml`` values (see shared/reference), keyed by env name.
ENV_DEFAULTS: dict[str, dict[str, Any]] = {
    "cartpole_swingup": dict(num_envs=64, horizon=32, epochs=500, actor_hidden=(64, 64), critic_hidden=(64, 64),
                             actor_lr=1e-2, critic_lr=1e-3, target_critic_alpha=0.2),
    "ant": dict(num_envs=64, horizon=32, epochs=2000, actor_hidden=(128, 64, 32), critic_hidden=(64, 64),
                actor_lr=2e-3, critic_lr=2e-3, target_critic_alpha=0.2, eval_interval=100, eval_envs=16),
    "humanoid": dict(num_envs=64, horizon=32, epochs=2000, actor_hidden=(256, 128), critic_hidden=(128, 128),
                     actor_lr=2e-3, critic_lr=5e-4, target_critic_alpha=0.995, eval_interval=100, eval_envs=16),
    "hopper": dict(num_envs=256, horizon=32, epochs=2000, actor_hidden=(128, 64, 32), critic_hidden=(64, 64),
                   actor_lr=2e-3, critic_lr=2e-4, target_critic_alpha=0.2, eval_interval=100),
    "cheetah": dict(num_envs=64, horizon=32, epochs=2000, actor_hidden=(128, 64, 32), critic_hidden=(64, 64),
                    actor_lr=2e-3, critic_lr=2e-3, target_critic_alpha=0.2, eval_interval=100),
}

#: The solver :class:`~torchrl_shac.trainers.SHACTrainer` builds these envs with when the actor's
#: window is replayed from a CUDA graph (a CUDA device, ``window_cuda_graph``, one process) and
#: ``env_kwargs`` names no ``solver``: the generated level kernels (``"fused_levels"``), whose SHAC
#: epochs on an H100 were 25 % (Ant, 0.0765 s) and 13 % (Humanoid, 0.497 s) shorter than the
#: level-parallel solver's (``"levels"``, 0.1016 s and 0.571 s, measured beside them), itself 16 %
#: and 15 % faster than the fused solver, the envs' CUDA default (docs/benchmarks.md, sessions 22
#: and 27). Eagerly their tens to hundreds of launches per control step are paid from Python (the
#: level solver at 67 launches per Ant control step was 6.4x slower than the fused one there,
#: session 19; the generated level kernels, at 33, are not timed eagerly), so the envs' own
#: default (PPO, evaluation sweeps, a user's own loop) stays fused.
#: Each entry is the env keyword arguments it adds: ``solver`` and, where a layout or build of it
#: measured faster, ``solver_options`` (merged under the user's own ``solver_options``).
GRAPH_WINDOW_SOLVERS: dict[str, dict[str, Any]] = {
    "ant": {"solver": "fused_levels"},
    "humanoid": {"solver": "fused_levels"},
}


def _parse_value(text: str, default: Any) -> Any:
    import json

    if isinstance(default, bool):
        if text.lower() in ("1", "true", "yes", "on"):
            return True
        if text.lower() in ("0", "false", "no", "off"):
            return False
        raise argparse.ArgumentTypeError(f"expected a boolean (true/false), got {text!r}")
    if isinstance(default, tuple):
        return tuple(type(default[0])(x) if default else float(x) for x in text.replace(",", " ").split())
    if isinstance(default, dict):
        return json.loads(text)
    if default is None:
        return None if text.lower() == "none" else float(text)
    if isinstance(default, float):
        return None if text.lower() == "none" else float(text)
    return type(default)(text)


def _field_parser(default: Any):
    """The argparse ``type`` of a field: parses like its default, and is named after the default's
    type so that argparse's error reads e.g. ``invalid float value: 'x'``."""

    def parse(text: str) -> Any:
        return _parse_value(text, default)

    parse.__name__ = "boolean" if isinstance(default, bool) else type(default).__name__
    return parse


def config_from_args(
    argv: list[str] | None = None,
    *,
    config_cls: type | None = None,
    description: str | None = None,
    **defaults: Any,
) -> Any:
    """Parse ``--field-name VALUE`` for every field of a config dataclass (default :class:`SHACConfig`).

    ``--env`` is read first so that its per-env defaults apply (``config_cls.for_env``), then
    ``defaults`` (the example script's own, e.g. ``optimizer="asam"``), then the command line.
    Tuples take comma- or space-separated values (``--actor-hidden 128,64,32``), ``env_kwargs``
    takes JSON.

    Args:
        argv: the arguments (default: ``sys.argv[1:]``).

    Keyword Args:
        config_cls: the dataclass to build; it needs an ``env`` field, a ``for_env(env, **overrides)``
            classmethod and a constructor that raises ``ValueError`` for invalid values (reported
            as a usage error naming the field). Default: :class:`SHACConfig`.
        description: the ``--help`` description (default: SHAC's for :class:`SHACConfig`, else the
            first line of the class docstring).
        **defaults: field overrides applied before the command line.
    """
    cls = SHACConfig if config_cls is None else config_cls
    if description is None:
        if cls is SHACConfig:
            description = "Train SHAC / SHAC-ASAM on a differentiable Warp env."
        else:
            description = (cls.__doc__ or cls.__name__).strip().splitlines()[0]
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--env", default=defaults.get("env", cls.env))
    known, _ = pre.parse_known_args(argv)
    base = cls.for_env(known.env, **{k: v for k, v in defaults.items() if k != "env"})
    parser = argparse.ArgumentParser(description=description)
    docs = _field_docs(cls)
    for f in dataclasses.fields(cls):
        default = getattr(base, f.name)
        parser.add_argument(
            "--" + f.name.replace("_", "-"),
            dest=f.name,
            default=default,
            type=_field_parser(default),
            help=f"{docs.get(f.name, '')} (default: {default})".replace("%", "%%"),  # argparse formats help
        )
    ns = parser.parse_args(argv)
    values = vars(ns)
    try:
        return cls(**values)
    except ValueError as err:
        parser.error(str(err))
        raise  # pragma: no cover


def _field_docs(cls: type = SHACConfig) -> dict[str, str]:
    """Field docstrings of the dataclass ``cls`` (the string literal under each field), for ``--help``."""
    import ast
    import inspect
    import textwrap

    docs: dict[str, str] = {}
    for klass in reversed([k for k in cls.__mro__ if dataclasses.is_dataclass(k)]):  # bases first
        body = ast.parse(textwrap.dedent(inspect.getsource(klass))).body[0].body
        for node, nxt in zip(body, body[1:], strict=False):
            if isinstance(node, ast.AnnAssign) and isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant):
                docs[node.target.id] = " ".join(str(nxt.value.value).split())
    return docs

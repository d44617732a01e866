"""SHAC / SHAC-ASAM training: :class:`SHACTrainer`, :class:`SHACConfig` and checkpoints."""

from torchrl_shac.trainers.actor_window import ActorWindow
from torchrl_shac.trainers.checkpoint import load_checkpoint, save_checkpoint
from torchrl_shac.trainers.config import ENV_DEFAULTS, GRAPH_WINDOW_SOLVERS, SHACConfig, config_from_args
from torchrl_shac.trainers.ppo import PPO_ENV_DEFAULTS, PPOConfig, PPOTrainer, load_ppo_policy  # noqa: F401
from torchrl_shac.trainers.running_stats import RunningMeanStd
from torchrl_shac.trainers.shac import SHACTrainer, evaluate_policy

__all__ = [
    "ActorWindow",
    "SHACConfig",
    "SHACTrainer",
    "ENV_DEFAULTS",
    "GRAPH_WINDOW_SOLVERS",
    "config_from_args",
    "evaluate_policy",
    "RunningMeanStd",
    "save_checkpoint",
    "load_checkpoint",
]

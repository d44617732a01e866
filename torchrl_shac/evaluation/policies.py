"""Loading trained policies as deterministic TorchRL modules for evaluation."""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_shac.modules import make_shac_actor
from torchrl_shac.trainers.checkpoint import load_checkpoint
from torchrl_shac.trainers.running_stats import RunningMeanStd
from torchrl_shac.trainers.shac import OBS_NORM_KEY

__all__ = ["NormalizedPolicy", "load_shac_policy", "load_policy"]


class NormalizedPolicy(TensorDictModuleBase):
    """``observation -> action``: normalise with frozen statistics, then the actor's deterministic mode.

    Args:
        actor: a module reading ``norm_key`` and writing ``"action"`` (e.g. SHAC's TanhNormal actor,
            whose deterministic action is ``tanh(mu)``).
        mean: observation mean.
        std: observation std (the denominator).

    Keyword Args:
        norm_key: where the normalised observation is written for the actor.
        deterministic: use the actor's deterministic action (default) instead of sampling.
    """

    def __init__(
        self,
        actor: torch.nn.Module,
        mean: torch.Tensor,
        std: torch.Tensor,
        *,
        norm_key: str = OBS_NORM_KEY,
        deterministic: bool = True,
    ) -> None:
        super().__init__()
        self.actor = actor
        self.register_buffer("mean", mean.to(torch.float32))
        self.register_buffer("std", std.to(torch.float32))
        self.norm_key = norm_key
        self.deterministic = deterministic
        self.in_keys = ["observation"]
        self.out_keys = ["action"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(self.norm_key, (tensordict.get("observation") - self.mean) / self.std)
        mode = ExplorationType.DETERMINISTIC if self.deterministic else ExplorationType.RANDOM
        with set_exploration_type(mode):
            return self.actor(tensordict)


def load_shac_policy(path: str | Path, device: str | torch.device = "cpu") -> NormalizedPolicy:
    """Rebuild a SHAC / SHAC-ASAM policy from a ``best_policy.pt`` or ``last.pt`` checkpoint."""
    ckpt = load_checkpoint(path, map_location=device)
    cfg = ckpt["config"]
    actor_sd = ckpt["actor"]
    # the first Linear's weight gives obs_dim, the log-std gives act_dim
    first = next(v for k, v in actor_sd.items() if k.endswith("weight") and v.dim() == 2)
    log_std = next(v for k, v in actor_sd.items() if k.endswith("log_std"))
    actor = make_shac_actor(first.shape[1], log_std.shape[0], tuple(cfg["actor_hidden"]), obs_key=OBS_NORM_KEY)
    actor.load_state_dict(actor_sd)
    rms = RunningMeanStd(first.shape[1])
    rms.load_state_dict(ckpt["obs_rms"])
    if cfg.get("obs_norm", True):
        mean, std = rms.mean.to(torch.float32), rms.std()
    else:
        mean, std = torch.zeros(first.shape[1]), torch.ones(first.shape[1])
    return NormalizedPolicy(actor, mean, std).to(device).eval()


def load_policy(path: str | Path, device: str | torch.device = "cpu") -> TensorDictModuleBase:
    """Load any policy this package trains (SHAC, SHAC-ASAM, PPO) from its checkpoint.

    Raises:
        FileNotFoundError: if there is no checkpoint at ``path``.
        ValueError: for a file that is not a trainer's checkpoint, or one of an unknown algorithm.
    """
    ckpt = load_checkpoint(path, map_location="cpu")
    missing = [k for k in ("config", "actor") if k not in ckpt]
    if missing:
        raise ValueError(f"{path} is not a policy checkpoint of this package (no {missing}); pass a "
                         "checkpoints/best_policy.pt or checkpoints/last.pt written by a trainer.")
    algo = ckpt.get("algorithm", "shac")
    if algo == "shac":
        return load_shac_policy(path, device)
    if algo == "ppo":
        from torchrl_shac.trainers.ppo import load_ppo_policy

        return load_ppo_policy(path, device)
    raise ValueError(f"checkpoint {path} has algorithm={algo!r}; expected 'shac' or 'ppo'.")

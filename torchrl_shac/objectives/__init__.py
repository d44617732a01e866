"""Losses: :class:`SHACLoss` (Short-Horizon Actor-Critic)."""

from torchrl_shac.objectives.shac import SHACLoss

__all__ = ["SHACLoss"]

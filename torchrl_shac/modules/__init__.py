"""Policy and value networks used by SHAC and the baselines."""

from torchrl_shac.modules.networks import (
    StateIndependentNormalScale,
    make_mlp,
    make_shac_actor,
    make_shac_critic,
)
from torchrl_shac.modules.tanh_normal import TanhNormal

__all__ = ["make_mlp", "StateIndependentNormalScale", "make_shac_actor", "make_shac_critic", "TanhNormal"]

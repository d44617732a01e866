"""Robustness evaluation: policy loading, action-noise and physics sweeps, sharpness, figures, reports.

Command line: ``python -m torchrl_shac.evaluation --env ENV --policy LABEL=PATH[,PATH...] ... --out DIR``.
"""

from torchrl_shac.evaluation.policies import NormalizedPolicy, load_policy, load_shac_policy
from torchrl_shac.evaluation.sharpness import policy_sharpness
from torchrl_shac.evaluation.study import (
    DEFAULT_CONTACT_FACTORS,
    DEFAULT_FRICTION,
    degradation,
    robustness_study,
    write_figures_and_report,
)
from torchrl_shac.evaluation.sweeps import DEFAULT_NOISE_LEVELS, action_noise_sweep, physics_sweep, summarize

__all__ = [
    "NormalizedPolicy",
    "load_policy",
    "load_shac_policy",
    "action_noise_sweep",
    "physics_sweep",
    "summarize",
    "policy_sharpness",
    "plot_curves",
    "plot_heatmaps",
    "robustness_study",
    "degradation",
    "write_figures_and_report",
    "DEFAULT_NOISE_LEVELS",
    "DEFAULT_FRICTION",
    "DEFAULT_CONTACT_FACTORS",
]


def __getattr__(name: str):
    # the plotting helpers import matplotlib, which a bare GPU machine may lack: load them on use
    if name in ("plot_curves", "plot_heatmaps"):
        from torchrl_shac.evaluation import plots

        return getattr(plots, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

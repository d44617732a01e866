"""Figures laid out like the paper's: reward curves with std shading, and (ke, kd) heatmaps."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402

__all__ = ["plot_curves", "plot_heatmaps"]


def plot_curves(
    curves: Mapping[str, Mapping[str, torch.Tensor]],
    x: Sequence[float],
    *,
    xlabel: str,
    ylabel: str = "average episode reward",
    title: str = "",
    path: str | Path,
) -> Path:
    """One line per algorithm (``curves[name]["mean"]``) with a ``mean +- std`` band.

    Examples:
        >>> import torch, tempfile, os
        >>> c = {"SHAC": {"mean": torch.tensor([3.0, 1.0]), "std": torch.tensor([0.5, 0.2])}}
        >>> p = plot_curves(c, [0.0, 0.5], xlabel="noise strength", path=os.path.join(tempfile.mkdtemp(), "a.png"))
        >>> p.is_file()
        True
    """
    fig, ax = plt.subplots(figsize=(5.0, 3.6), dpi=150)
    for name, c in curves.items():
        mean, std = c["mean"].float().cpu(), c["std"].float().cpu()
        ax.plot(list(x), mean.tolist(), marker="o", ms=3, label=name)
        ax.fill_between(list(x), (mean - std).tolist(), (mean + std).tolist(), alpha=0.2)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_heatmaps(
    grids: Mapping[str, torch.Tensor],
    ke: Sequence[float],
    kd: Sequence[float],
    *,
    title: str = "",
    path: str | Path,
    value_format: str = "{:.0f}",
    label: str = "average episode reward",
) -> Path:
    """Side-by-side heatmaps of mean reward over ``(ke, kd)`` (rows ke, columns kd), one colour scale,
    each cell annotated with its value (``value_format``); ``label`` names the colour bar."""
    names = list(grids)
    vmin = min(float(g.min()) for g in grids.values())
    vmax = max(float(g.max()) for g in grids.values())
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.6), dpi=150, squeeze=False, sharey=True)
    im = None
    mid = 0.5 * (vmin + vmax)  # dark cells get white text
    for i, (ax, name) in enumerate(zip(axes[0], names, strict=True)):
        grid = grids[name].float().cpu().numpy()
        im = ax.imshow(grid, origin="lower", aspect="auto", vmin=vmin, vmax=vmax, cmap="viridis")
        for r in range(grid.shape[0]):
            for c in range(grid.shape[1]):
                ax.text(c, r, value_format.format(grid[r, c]), ha="center", va="center", fontsize=6,
                        color="white" if grid[r, c] < mid else "black")
        ax.set_xticks(range(len(kd)), [f"{v:.2g}" for v in kd], rotation=45)
        ax.set_yticks(range(len(ke)), [f"{v:.2g}" for v in ke])
        ax.set_xlabel("contact damping $k_d$")
        if i == 0:
            ax.set_ylabel("contact stiffness $k_e$")
        ax.set_title(name)
    fig.colorbar(im, ax=axes[0].tolist(), label=label)
    if title:
        fig.suptitle(title)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path

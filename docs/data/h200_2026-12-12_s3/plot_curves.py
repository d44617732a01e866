"""Learning curves of the nine concurrent Ant runs of session 3 (H200, 2026-12-12).

    python docs/data/h200_2026-12-12_s3/plot_curves.py   ->  docs/figures/ant_s3_learning_curves.png

Reads ``runs/ant_{shac,asam,ppo}_s{0,1,2}/`` next to this script: ``eval_reward.csv`` (env_steps,
deterministic eval reward), ``wall_clock_s.csv`` (env_steps, training wall-clock in s, one row per
epoch) and, where the run finished, ``summary.json`` (initial eval reward). SHAC-ASAM and PPO were
stopped by the command's ``timeout`` before their own time limit, so they have no summary; their
curves start at their first evaluation.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

HERE = Path(__file__).resolve().parent
OUT = HERE.parents[1] / "figures" / "ant_s3_learning_curves.png"
ALGOS = {"shac": ("SHAC", "tab:blue"), "asam": ("SHAC-ASAM (rho 0.75)", "tab:orange"), "ppo": ("PPO", "tab:green")}


def read_pairs(path: Path) -> list[tuple[float, float]]:
    with open(path, newline="") as f:
        return [(float(a), float(b)) for a, b in csv.reader(f) if a.strip() and a[0].isdigit()]


def main() -> None:
    fig, (ax_steps, ax_time) = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for key, (label, color) in ALGOS.items():
        for s in (0, 1, 2):
            run = HERE / "runs" / f"ant_{key}_s{s}"
            evals = read_pairs(run / "eval_reward.csv")
            if (run / "summary.json").exists():
                evals = [(0.0, json.loads((run / "summary.json").read_text())["initial_eval_reward"])] + evals
            wall = dict(read_pairs(run / "wall_clock_s.csv"))
            steps = [n for n, _ in evals]
            reward = [r for _, r in evals]
            kw = dict(color=color, label=label if s == 0 else None, marker="o", ms=3)
            ax_steps.plot([n / 1e6 for n in steps], reward, **kw)
            ax_time.plot([0.0 if n == 0 else wall.get(n, float("nan")) for n in steps], reward, **kw)
    ax_steps.set_xscale("symlog", linthresh=0.1)
    ax_steps.set_xlabel("env steps (millions; linear below 0.1, log above)")
    ax_time.set_xlabel("training wall-clock (s; 9 runs sharing one H200)")
    ax_steps.set_ylabel("deterministic eval reward")
    for ax in (ax_steps, ax_time):
        ax.grid(alpha=0.3)
    ax_steps.legend(loc="upper left", fontsize=8)
    fig.suptitle("Ant, fused solver, 3 seeds each, H200 2026-12-12 (session 3)")
    fig.tight_layout()
    OUT.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT, dpi=120)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()

"""Learning curves of the three time-limited SHAC runs on Ant with the fused solver (H100, 2026-12-12).

    python docs/data/h100_2026-12-12_s2/plot_curves.py   ->  docs/figures/ant_fused_shac_curves.png

Reads ``ant_fused_shac_s{0,1,2}/`` next to this script: ``summary.json`` (initial eval reward),
``eval_reward.csv`` (env_steps, deterministic eval reward; every 100 epochs and at the end),
``wall_clock_s.csv`` (env_steps, training wall-clock in s, one row per epoch) and
``train_episode_reward.csv`` (env_steps, mean reward of the training episodes finished so far).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

HERE = Path(__file__).resolve().parent
OUT = HERE.parents[1] / "figures" / "ant_fused_shac_curves.png"
SEEDS = (0, 1, 2)


def read_pairs(path: Path) -> list[tuple[float, float]]:
    with open(path, newline="") as f:
        return [(float(a), float(b)) for a, b in csv.reader(f) if a.strip()]


def main() -> None:
    fig, (ax_steps, ax_time) = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for s in SEEDS:
        run = HERE / f"ant_fused_shac_s{s}"
        summary = json.loads((run / "summary.json").read_text())
        wall = dict(read_pairs(run / "wall_clock_s.csv"))  # env_steps -> wall-clock at the end of that epoch
        evals = [(0.0, summary["initial_eval_reward"])] + read_pairs(run / "eval_reward.csv")
        steps = [n for n, _ in evals]
        reward = [r for _, r in evals]
        clock = [0.0 if n == 0 else wall[n] for n in steps]
        train = read_pairs(run / "train_episode_reward.csv")
        (line,) = ax_steps.plot([n / 1e6 for n in steps], reward, "o-", label=f"seed {s} (eval)")
        ax_steps.plot([n / 1e6 for n, _ in train], [r for _, r in train], color=line.get_color(), alpha=0.3, lw=0.8)
        ax_time.plot(clock, reward, "o-", color=line.get_color(), label=f"seed {s} (eval)")
        ax_time.plot([wall[n] for n, _ in train], [r for _, r in train], color=line.get_color(), alpha=0.3, lw=0.8)
    ax_steps.set_xlabel("env steps (millions)")
    ax_time.set_xlabel("training wall-clock (s; 3 runs sharing one H100)")
    ax_steps.set_ylabel("reward")
    for ax in (ax_steps, ax_time):
        ax.grid(alpha=0.3)
    ax_steps.legend(loc="upper left", fontsize=8, title="faint: training episodes", title_fontsize=8)
    fig.suptitle("SHAC on Ant, fused solver, 400 s per run (~392 of 2000 epochs), H100 2026-12-12")
    fig.tight_layout()
    OUT.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT, dpi=120)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()

"""Learning curves (deterministic eval reward vs env steps and vs training wall-clock) of stored runs.

    python docs/data/plot_curves.py --runs docs/data/h100_2026-12-12_s5/runs --env humanoid \
        --algos shac=SHAC asam="SHAC-ASAM (rho 0.75)" --title "Humanoid, H100 (session 5)" \
        --out docs/figures/humanoid_s5_learning_curves.png

Reads ``RUNS/{env}_{algo}_s{seed}/`` for every seed present: ``eval_reward.csv`` (env_steps,
deterministic eval reward), ``wall_clock_s.csv`` (env_steps, training wall-clock in s, one row per
epoch), optionally ``train_episode_reward.csv`` (drawn faint) and, where the run finished,
``summary.json`` (its initial eval reward becomes the point at 0 steps). One colour per algorithm.
The commands that drew each figure in docs/ are in docs/results.md beside it.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple")


def read_pairs(path: Path) -> list[tuple[float, float]]:
    """``(env_steps, value)`` rows of a CSV-logger file (a header row, if any, is skipped)."""
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return [(float(a), float(b)) for a, b in csv.reader(f) if a.strip() and a[0].isdigit()]


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", type=Path, required=True, help="folder holding {env}_{algo}_s{seed}/")
    p.add_argument("--env", required=True)
    p.add_argument("--algos", nargs="+", required=True, help="ALGO=LABEL, e.g. shac=SHAC")
    p.add_argument("--title", default="")
    p.add_argument("--time-label", default="training wall-clock (s)")
    p.add_argument("--symlog", action="store_true", help="env-step axis linear below 0.1 M, log above")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)

    fig, (ax_steps, ax_time) = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for k, spec in enumerate(args.algos):
        color = COLORS[k % len(COLORS)]
        algo, _, label = spec.partition("=")
        runs = sorted(r for r in args.runs.glob(f"{args.env}_{algo}_s[0-9]*") if r.is_dir())  # not the .log files
        if not runs:
            raise SystemExit(f"no runs {args.env}_{algo}_s* under {args.runs}")
        for i, run in enumerate(runs):
            evals = read_pairs(run / "eval_reward.csv")
            if (run / "summary.json").exists():
                evals = [(0.0, json.loads((run / "summary.json").read_text())["initial_eval_reward"])] + evals
            wall = dict(read_pairs(run / "wall_clock_s.csv"))
            steps = [n for n, _ in evals]
            kw = dict(color=color, label=f"{label or algo} (eval)" if i == 0 else None, marker="o", ms=3)
            ax_steps.plot([n / 1e6 for n in steps], [r for _, r in evals], **kw)
            ax_time.plot([0.0 if n == 0 else wall.get(n, float("nan")) for n in steps], [r for _, r in evals], **kw)
            train = read_pairs(run / "train_episode_reward.csv")
            if train:
                ax_steps.plot([n / 1e6 for n, _ in train], [r for _, r in train], color=color, alpha=0.25, lw=0.8)
                ax_time.plot([wall.get(n, float("nan")) for n, _ in train], [r for _, r in train],
                             color=color, alpha=0.25, lw=0.8)
    if args.symlog:
        ax_steps.set_xscale("symlog", linthresh=0.1)
    ax_steps.set_xlabel("env steps (millions)" + ("; linear below 0.1, log above" if args.symlog else ""))
    ax_time.set_xlabel(args.time_label)
    ax_steps.set_ylabel("reward")
    for ax in (ax_steps, ax_time):
        ax.grid(alpha=0.3)
    ax_steps.legend(loc="upper left", fontsize=8)
    fig.suptitle(args.title)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=120)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

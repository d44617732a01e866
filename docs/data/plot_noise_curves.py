"""Reward vs action noise of policies from several robustness studies, in one figure.

    python docs/data/plot_noise_curves.py \
        --results runs/study_ant_s7/results.json "SHAC=SHAC" "SHAC-ASAM=SHAC-ASAM rho 0.75" \
        --results runs/study_rho_a/results.json --results runs/study_rho_b/results.json \
        --order SHAC "SHAC-ASAM rho 0.25" "SHAC-ASAM rho 0.5" "SHAC-ASAM rho 0.75" "SHAC-ASAM rho 1.5" \
        --title "Ant, 2,000-epoch policies, 3 seeds x 100 rollouts" --out docs/figures/ant_s9_rho_sweep_action_noise.png

Each ``--results`` is a ``results.json`` of ``python -m torchrl_shac.evaluation``, optionally followed
by ``NAME=LABEL`` pairs: then only those algorithms of that file are drawn, under those labels
(without pairs, every algorithm under its own name). All files must share their noise levels.
"""

from __future__ import annotations

import argparse
import json

import torch

from torchrl_shac.evaluation.plots import plot_curves


def main(argv: list[str] | None = None) -> str:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--results", nargs="+", action="append", required=True, metavar="FILE [NAME=LABEL ...]")
    p.add_argument("--order", nargs="+", default=None, help="labels in drawing order (default: as read)")
    p.add_argument("--title", default="")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    curves, levels = {}, None
    for path, *pairs in args.results:
        d = json.load(open(path))
        if levels is not None and d["noise_levels"] != levels:
            raise SystemExit(f"{path}'s noise levels differ from the first file's; sweep them alike.")
        levels = d["noise_levels"]
        labels = dict(pair.split("=", 1) for pair in pairs) or {a: a for a in d["algorithms"]}
        for name, label in labels.items():
            noise = d["algorithms"][name]["noise"]
            curves[label] = {"mean": torch.tensor(noise["mean"]), "std": torch.tensor(noise["std"])}
    if args.order:
        curves = {k: curves[k] for k in args.order}
    out = plot_curves(curves, levels, xlabel="action noise strength λ", title=args.title, path=args.out)
    print(f"wrote {out}")
    return str(out)


if __name__ == "__main__":
    main()

"""Reward vs action noise (or vs friction) of policies from several robustness studies, in one figure.

    python docs/data/plot_noise_curves.py \
        --results runs/study_ant_s7/results.json "SHAC=SHAC" "SHAC-ASAM=SHAC-ASAM rho 0.75" \
        --results runs/study_rho_a/results.json --results runs/study_rho_b/results.json \
        --order SHAC "SHAC-ASAM rho 0.25" "SHAC-ASAM rho 0.5" "SHAC-ASAM rho 0.75" "SHAC-ASAM rho 1.5" \
        --title "Ant, 2,000-epoch policies, 3 seeds x 100 rollouts" --out docs/figures/ant_s9_rho_sweep_action_noise.png

Each ``--results`` is a ``results.json`` of ``python -m torchrl_shac.evaluation``, optionally followed
by ``NAME=LABEL`` pairs: then only those algorithms of that file are drawn, under those labels
(without pairs, every algorithm under its own name). ``--sweep friction`` draws the friction sweep
instead. All files must share the swept values.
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
    p.add_argument("--sweep", choices=("noise", "friction"), default="noise")
    p.add_argument("--title", default="")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    xs_key, xlabel = {"noise": ("noise_levels", "action noise strength λ"),
                      "friction": ("friction", "Coulomb friction μ")}[args.sweep]
    curves, xs = {}, None
    for path, *pairs in args.results:
        d = json.load(open(path))
        if xs is not None and d[xs_key] != xs:
            raise SystemExit(f"{path}'s {xs_key} differ from the first file's; sweep them alike.")
        xs = d[xs_key]
        labels = dict(pair.split("=", 1) for pair in pairs) or {a: a for a in d["algorithms"]}
        for name, label in labels.items():
            c = d["algorithms"][name][args.sweep]
            curves[label] = {"mean": torch.tensor(c["mean"]), "std": torch.tensor(c["std"])}
    if args.order:
        curves = {k: curves[k] for k in args.order}
    out = plot_curves(curves, xs, xlabel=xlabel, title=args.title, path=args.out)
    print(f"wrote {out}")
    return str(out)


if __name__ == "__main__":
    main()

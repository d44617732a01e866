"""Reward vs action noise (or vs friction) of policies from several robustness studies, in one figure.

    python docs/data/plot_noise_curves.py \
        --results runs/study_ant_s7/results.json "SHAC=SHAC" "SHAC-ASAM=SHAC-ASAM rho 0.75" \
        --results runs/study_rho_a/results.json --results runs/study_rho_b/results.json \
        --order SHAC "SHAC-ASAM rho 0.25" "SHAC-ASAM rho 0.5" "SHAC-ASAM rho 0.75" "SHAC-ASAM rho 1.5" \
        --title "Ant, 2,000-epoch policies, 3 seeds x 100 rollouts" --out docs/figures/ant_s9_rho_sweep_action_noise.png

Each ``--results`` is a ``results.json`` of ``python -m torchrl_shac.evaluation``, optionally followed
by ``NAME=LABEL`` pairs: then only those algorithms of that file are drawn, under those labels
(without pairs, every algorithm under its own name). ``--sweep friction`` draws the friction sweep
instead. A file may also be one of a study's CSVs (``ENV_action_noise.csv`` or ``ENV_friction.csv``,
for a study whose ``results.json`` was not kept): then it must be the CSV of the sweep drawn. All
files must share the swept values.
"""

from __future__ import annotations

import argparse
import csv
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
        read = _read_csv(path, args.sweep) if path.endswith(".csv") else _read_results(path, xs_key, args.sweep)
        file_xs, algos = read
        if xs is not None and file_xs != xs:
            raise SystemExit(f"{path}'s {xs_key} differ from the first file's; sweep them alike.")
        xs = file_xs
        labels = dict(pair.split("=", 1) for pair in pairs) or {a: a for a in algos}
        for name, label in labels.items():
            curves[label] = {k: torch.tensor(v) for k, v in algos[name].items()}
    if args.order:
        curves = {k: curves[k] for k in args.order}
    out = plot_curves(curves, xs, xlabel=xlabel, title=args.title, path=args.out)
    print(f"wrote {out}")
    return str(out)


def _read_results(path: str, xs_key: str, sweep: str) -> tuple[list[float], dict[str, dict[str, list[float]]]]:
    d = json.load(open(path))
    return d[xs_key], {a: {k: c[sweep][k] for k in ("mean", "std")} for a, c in d["algorithms"].items()}


def _read_csv(path: str, sweep: str) -> tuple[list[float], dict[str, dict[str, list[float]]]]:
    xname = {"noise": "noise_strength", "friction": "contact_mu"}[sweep]
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows or xname not in rows[0]:
        raise SystemExit(f"{path} is not a study's {sweep} CSV (no '{xname}' column); pass the CSV of the sweep drawn.")
    algos: dict[str, dict[str, list[float]]] = {}
    for r in rows:
        c = algos.setdefault(r["algorithm"], {"x": [], "mean": [], "std": []})
        for k, col in (("x", xname), ("mean", "mean"), ("std", "std")):
            c[k].append(float(r[col]))
    xs = next(iter(algos.values()))["x"]
    return xs, {a: {"mean": c["mean"], "std": c["std"]} for a, c in algos.items()}


if __name__ == "__main__":
    main()

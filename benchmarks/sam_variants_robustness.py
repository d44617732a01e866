"""Robustness of LookSAM-ASAM against exact SHAC-ASAM and plain SHAC on Cartpole swing-up (issue 5, item 4).

    python benchmarks/sam_variants_robustness.py --seeds 0 1 2 --epochs 150 --num-envs 32 --rho 0.2 --looksam-k 5

For every seed, three policies are trained with the same number of epochs (so the same env steps):
SHAC (``optimizer="adam"``), SHAC-ASAM (``optimizer="asam"``, radius ``--rho``) and LookSAM-ASAM
(``optimizer="looksam"``, the same radius, ``k = --looksam-k``). Then the best checkpoint of each
(``checkpoints/best_policy.pt``, picked by the trainer's periodic deterministic evaluation) is

* swept over uniform action noise ``lam = 0, 0.05, ..., 0.5`` (``action_noise_sweep``),
* swept over the pole mass (``physics_sweep`` over ``pole_mass``; Cartpole has no contact, so this
  is its "environment change"),
* measured for sharpness (``policy_sharpness``, adaptive ball of radius ``--sharpness-rho``).

Every sweep uses the same evaluation seed for every policy (the same initial states and the same
noise draws), and ``--rollouts`` episodes per point. The training time per epoch of each run is read
from its ``summary.json`` (``time_per_epoch_s``: the training epochs only, no evaluation).

``--rhos R1 R2 ...`` replaces the single SHAC-ASAM run per seed by one per radius (labels ``SHAC-ASAM
rho=R``, folders ``shac-asam_r{R}_s{seed}``; the ``--rho`` radius keeps ``shac-asam_s{seed}``), the
paper's rho sweep; ``--no-looksam`` leaves LookSAM out, e.g. (docs/results.md section 4.2)::

    python benchmarks/sam_variants_robustness.py --seeds 0 1 2 3 4 --epochs 150 --num-envs 32 --rho 0.2 \\
        --rhos 0.05 0.5 1 2 --no-looksam --rollouts 100 --json docs/data/cpu_cartpole_rho_sweep.json \\
        --figure docs/figures/cartpole_rho_sweep_noise.png

``--alphas A1 A2 ...`` replaces the single LookSAM-ASAM run per seed by one per LookSAM mixing factor
``looksam_alpha`` (labels ``LookSAM-ASAM alpha=A``, run folders ``looksam-asam_a{A}_s{seed}``; a
section-4 folder ``looksam-asam_s{seed}`` is reused for the alpha whose ``summary.json`` config it
matches), e.g. the alpha study of docs/results.md section 4.1::

    python benchmarks/sam_variants_robustness.py --seeds 0 1 2 --epochs 150 --num-envs 32 --rho 0.2 \\
        --looksam-k 5 --alphas 0 0.3 0.7 --json docs/data/cpu_cartpole_looksam_alpha.json \\
        --figure docs/figures/cartpole_looksam_alpha_noise.png

Resumable: a run whose ``summary.json`` reports the requested epochs is not trained again (an
interrupted run resumes from ``checkpoints/last.pt``), and a policy whose ``eval.json`` matches the
requested evaluation settings is not evaluated again. Runs live under ``--out`` (default
``runs/sam_variants``, git-ignored); the combined JSON and the noise figure go where ``--json`` and
``--figure`` say.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import platform
import time
from pathlib import Path

import torch

from torchrl_shac.evaluation import (
    DEFAULT_NOISE_LEVELS,
    action_noise_sweep,
    load_policy,
    physics_sweep,
    plot_curves,
    policy_sharpness,
    summarize,
)
from torchrl_shac.trainers import SHACConfig, SHACTrainer

ENV = "cartpole_swingup"
ALGORITHMS = ("SHAC", "SHAC-ASAM", "LookSAM-ASAM")


def algorithm_specs(args) -> dict:
    """label -> (config overrides, run-folder stem); one LookSAM entry per ``--alphas`` value if given."""
    specs = {"SHAC": (dict(optimizer="adam"), "shac")}
    if args.rhos:  # the rho sweep: one SHAC-ASAM run per radius (the --rho one keeps its folder)
        for r in sorted({*args.rhos, args.rho}):
            specs[f"SHAC-ASAM rho={r:g}"] = (dict(optimizer="asam", rho=r),
                                             "shac-asam" if r == args.rho else f"shac-asam_r{r:g}")
    else:
        specs["SHAC-ASAM"] = (dict(optimizer="asam", rho=args.rho), "shac-asam")
    if not args.alphas and not args.no_looksam:
        specs["LookSAM-ASAM"] = (dict(optimizer="looksam", rho=args.rho, looksam_k=args.looksam_k), "looksam-asam")
    for a in args.alphas or []:
        specs[f"LookSAM-ASAM alpha={a:g}"] = (dict(optimizer="looksam", rho=args.rho, looksam_k=args.looksam_k,
                                                   looksam_alpha=a), f"looksam-asam_a{a:g}")
    return specs


def run_dir(args, label: str, seed: int) -> Path:
    out = Path(args.out)
    overrides, stem = args.specs[label]
    d = out / f"{stem}_s{seed}"
    legacy = out / f"looksam-asam_s{seed}"  # a section-4 LookSAM run: reuse it if its config matches
    if "looksam_alpha" in overrides and not d.exists() and (legacy / "summary.json").is_file():
        cfg = json.loads((legacy / "summary.json").read_text()).get("config", {})
        if all(cfg.get(k) == v for k, v in overrides.items()) and cfg.get("epochs") == args.epochs \
                and cfg.get("num_envs") == args.num_envs:
            return legacy
    return d


def train_one(args, label: str, seed: int) -> dict:
    d = run_dir(args, label, seed)
    summary_path = d / "summary.json"
    if summary_path.is_file():
        summary = json.loads(summary_path.read_text())
        if summary.get("epochs") == args.epochs:
            print(f"[skip] {d} (summary.json with {args.epochs} epochs exists)", flush=True)
            return summary
    cfg = SHACConfig.for_env(ENV, num_envs=args.num_envs, epochs=args.epochs, seed=seed, out_dir=str(d),
                             eval_interval=args.eval_interval, checkpoint_interval=args.eval_interval,
                             logger="csv", progress_bar=False, resume=True,
                             **args.specs[label][0])
    t0 = time.perf_counter()
    summary = SHACTrainer(cfg).train()
    print(f"[train] {label} s{seed}: {summary['epochs']} epochs, {summary['time_per_epoch_s']:.3f} s/epoch, "
          f"best eval {summary['best_eval_reward']:.1f}, final eval {summary['final_eval_reward']:.1f} "
          f"({time.perf_counter() - t0:.0f} s wall)", flush=True)
    return summary


def evaluate_one(args, label: str, seed: int) -> dict:
    d = run_dir(args, label, seed)
    settings = dict(noise_levels=list(args.noise_levels), pole_mass=list(args.pole_mass), rollouts=args.rollouts,
                    sharpness_rho=args.sharpness_rho, eval_seed=args.eval_seed)
    cache = d / "eval.json"
    if cache.is_file():
        cached = json.loads(cache.read_text())
        if cached.get("settings") == settings:
            print(f"[skip] eval of {d}", flush=True)
            return cached
    ckpt = d / "checkpoints" / "best_policy.pt"
    policy = load_policy(ckpt)
    best_epoch = int(torch.load(ckpt, map_location="cpu", weights_only=False).get("epoch", -1))
    t0 = time.perf_counter()
    with torch.no_grad():
        noise = action_noise_sweep(ENV, policy, args.noise_levels, rollouts=args.rollouts, seed=args.eval_seed)
        mass = physics_sweep(ENV, policy, {"pole_mass": args.pole_mass}, rollouts=args.rollouts, seed=args.eval_seed)
    sharp = policy_sharpness(ENV, policy, rho=args.sharpness_rho, adaptive=True, seed=args.eval_seed)
    result = {"settings": settings, "checkpoint": str(ckpt), "best_epoch": best_epoch,
              "noise_returns": noise.tolist(), "pole_mass_returns": mass.tolist(), "sharpness": sharp}
    cache.write_text(json.dumps(result))
    print(f"[eval] {label} s{seed}: lam=0 {noise[0].mean():.1f}, lam=0.5 {noise[-1].mean():.1f}, "
          f"adv. sharpness {sharp['adversarial_increase']:.3f} ({time.perf_counter() - t0:.0f} s)", flush=True)
    return result


def _mean_std(xs: list[float]) -> dict:
    t = torch.tensor(xs, dtype=torch.float64)
    return {"mean": float(t.mean()), "std": float(t.std(unbiased=False)), "values": [float(x) for x in xs]}


def aggregate(args, summaries: dict, evals: dict) -> dict:
    algos = {}
    shac_tpe = {s: summaries["SHAC"][s]["time_per_epoch_s"] for s in args.seeds}
    for label in args.specs:
        noise = [torch.tensor(evals[label][s]["noise_returns"]) for s in args.seeds]
        mass = [torch.tensor(evals[label][s]["pole_mass_returns"]) for s in args.seeds]
        ns, ms = summarize(noise), summarize(mass)
        per_policy_noise = torch.stack([n.mean(-1) for n in noise])  # [P, levels]
        per_policy_mass = torch.stack([m.mean(-1) for m in mass])
        drop = (per_policy_noise[:, 0] - per_policy_noise[:, -1]).tolist()
        rel_drop = ((per_policy_noise[:, 0] - per_policy_noise[:, -1]) / per_policy_noise[:, 0].abs()).tolist()
        tpe = [summaries[label][s]["time_per_epoch_s"] for s in args.seeds]
        sharp = {k: _mean_std([evals[label][s]["sharpness"][k] for s in args.seeds])
                 for k in ("base_loss", "random_mean_increase", "random_worst_increase", "adversarial_increase")}
        algos[label] = {
            "noise": {k: v.tolist() for k, v in ns.items()},
            "noise_per_policy_mean": per_policy_noise.tolist(),
            "noise_drop_lam0_to_lam_max": _mean_std(drop),
            "noise_relative_drop_lam0_to_lam_max": _mean_std(rel_drop),
            "pole_mass": {k: v.tolist() for k, v in ms.items()},
            "pole_mass_per_policy_mean": per_policy_mass.tolist(),
            "sharpness": sharp,
            "time_per_epoch_s": _mean_std(tpe),
            "time_per_epoch_ratio_to_shac": _mean_std([t / shac_tpe[s] for t, s in zip(tpe, args.seeds, strict=True)]),
            "training": {str(s): {k: summaries[label][s][k] for k in (
                "epochs", "env_steps", "wall_clock_s", "time_per_epoch_s", "initial_eval_reward",
                "final_eval_reward", "best_eval_reward", "skipped_updates", "nonfinite_resets")}
                | {"best_checkpoint_epoch": evals[label][s]["best_epoch"]} for s in args.seeds},
        }
    return algos


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--epochs", type=int, default=150)
    p.add_argument("--num-envs", type=int, default=32)
    p.add_argument("--rho", type=float, default=0.2)
    p.add_argument("--looksam-k", type=int, default=5)
    p.add_argument("--alphas", type=float, nargs="+", default=None,
                   help="one LookSAM-ASAM run per seed and looksam_alpha value (default: one, the library's alpha)")
    p.add_argument("--rhos", type=float, nargs="+", default=None,
                   help="the rho sweep: one SHAC-ASAM run per seed and radius (with --rho among them)")
    p.add_argument("--no-looksam", action="store_true", help="train and evaluate no LookSAM-ASAM run")
    p.add_argument("--eval-interval", type=int, default=25,
                   help="deterministic evaluation (best-checkpoint selection) every this many epochs")
    p.add_argument("--rollouts", type=int, default=50)
    p.add_argument("--noise-levels", type=float, nargs="+", default=list(DEFAULT_NOISE_LEVELS))
    p.add_argument("--pole-mass", type=float, nargs="+", default=[5.0, 7.5, 10.0, 15.0, 20.0])
    p.add_argument("--sharpness-rho", type=float, default=0.05)
    p.add_argument("--eval-seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default="runs/sam_variants")
    p.add_argument("--json", default="docs/data/cpu_cartpole_sam_variants.json")
    p.add_argument("--figure", default="docs/figures/cartpole_sam_variants_noise.png")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    args.specs = algorithm_specs(args)
    ALGORITHMS = tuple(args.specs)  # noqa: N806
    t_start = time.perf_counter()

    summaries: dict = {a: {} for a in ALGORITHMS}
    for seed in args.seeds:  # seed-major, so that the three algorithms of a seed see similar machine load
        for label in ALGORITHMS:
            summaries[label][seed] = train_one(args, label, seed)
    evals: dict = {a: {} for a in ALGORITHMS}
    for seed in args.seeds:
        for label in ALGORITHMS:
            evals[label][seed] = evaluate_one(args, label, seed)

    algos = aggregate(args, summaries, evals)
    result = {
        "what": " vs ".join(ALGORITHMS) + (f" (looksam_alpha in {args.alphas})" if args.alphas else "")
                + " on cartpole_swingup: action-noise and pole-mass sweeps of the best checkpoints, sharpness, "
                "training time per epoch",
        "date": dt.date.today().isoformat(),
        "device": f"CPU (2-core, shared), {platform.machine()}, torch {torch.__version__}, "
                  f"{args.threads} torch thread(s)",
        "command": "python benchmarks/sam_variants_robustness.py " + " ".join(argv if argv is not None else
                                                                           __import__("sys").argv[1:]),
        "settings": {"env": ENV, "seeds": args.seeds, "epochs": args.epochs, "num_envs": args.num_envs,
                     "horizon": 32, "rho": args.rho, "rhos": args.rhos, "looksam_k": args.looksam_k,
                     "looksam_alphas": args.alphas,
                     "eval_interval": args.eval_interval, "rollouts": args.rollouts,
                     "noise_levels": args.noise_levels, "pole_mass": args.pole_mass, "pole_mass_nominal": 10.0,
                     "sharpness_rho": args.sharpness_rho, "sharpness_adaptive": True, "eval_seed": args.eval_seed,
                     "episode_length": 240},
        "algorithms": algos,
        "run_dirs": {a: {str(s): str(run_dir(args, a, s)) for s in args.seeds} for a in ALGORITHMS},
        "training_wall_clock_s_total": sum(summaries[a][s]["wall_clock_s"] for a in ALGORITHMS for s in args.seeds),
        # of the invocation that wrote this file: small when every run and evaluation was cached
        "script_wall_clock_s": time.perf_counter() - t_start,
    }
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(result, indent=2))
    curves = {a: {"mean": torch.tensor(algos[a]["noise"]["mean"]), "std": torch.tensor(algos[a]["noise"]["std"])}
              for a in ALGORITHMS}
    plot_curves(curves, args.noise_levels, xlabel=r"action noise strength $\lambda$",
                title=f"Cartpole swing-up, {len(args.seeds)} seeds x {args.rollouts} rollouts, "
                      + ("$\\rho$ sweep" if args.rhos else f"$\\rho$={args.rho}"), path=args.figure)

    # console tables
    print("\nlam | " + " | ".join(f"{x:g}" for x in args.noise_levels))
    for a in ALGORITHMS:
        n = algos[a]["noise"]
        print(f"{a} | " + " | ".join(f"{m:.0f} ± {s:.0f} ({sp:.0f})" for m, s, sp in
                                     zip(n["mean"], n["std"], n["std_of_policy_means"], strict=True)))
    print("\npole_mass | " + " | ".join(f"{x:g}" for x in args.pole_mass))
    for a in ALGORITHMS:
        n = algos[a]["pole_mass"]
        print(f"{a} | " + " | ".join(f"{m:.0f} ± {s:.0f} ({sp:.0f})" for m, s, sp in
                                     zip(n["mean"], n["std"], n["std_of_policy_means"], strict=True)))
    print()
    for a in ALGORITHMS:
        r = algos[a]
        print(f"{a}: {r['time_per_epoch_s']['mean']:.3f} s/epoch (x{r['time_per_epoch_ratio_to_shac']['mean']:.2f}), "
              f"adv. sharpness {r['sharpness']['adversarial_increase']['mean']:.3f} "
              f"± {r['sharpness']['adversarial_increase']['std']:.3f}, "
              f"drop lam0->max {r['noise_drop_lam0_to_lam_max']['mean']:.0f} "
              f"± {r['noise_drop_lam0_to_lam_max']['std']:.0f}")
    return result


if __name__ == "__main__":
    main()

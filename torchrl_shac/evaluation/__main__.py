"""``python -m torchrl_shac.evaluation``: the robustness study from the command line.

    python -m torchrl_shac.evaluation --env ant --out runs/ant_study \\
        --policy SHAC=runs/ant/shac_s0/checkpoints/best_policy.pt,runs/ant/shac_s1/checkpoints/best_policy.pt \\
        --policy SHAC-ASAM=runs/ant/asam_s0/checkpoints/best_policy.pt --rollouts 100 --device cuda:0
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from torchrl_shac.envs import get_env_class, resolve_device
from torchrl_shac.evaluation.study import (
    DEFAULT_CONTACT_FACTORS,
    DEFAULT_FRICTION,
    robustness_study,
    write_figures_and_report,
)
from torchrl_shac.evaluation.sweeps import DEFAULT_NOISE_LEVELS


def _floats(text: str) -> list[float]:
    return [float(x) for x in text.replace(",", " ").split()]


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(prog="python -m torchrl_shac.evaluation", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", help="registered env name")
    p.add_argument("--policy", action="append", metavar="LABEL=PATH[,PATH...]",
                   help="an algorithm label and its checkpoints (one per seed); repeat for each algorithm "
                        "(a label given twice collects the paths of both)")
    p.add_argument("--out", help="output directory")
    p.add_argument("--replot", metavar="DIR", help="only redraw the figures and report of DIR/results.json")
    p.add_argument("--rollouts", type=int, default=100, help="episodes per point and policy (default 100)")
    p.add_argument("--noise-levels", type=_floats, default=list(DEFAULT_NOISE_LEVELS))
    p.add_argument("--friction", type=_floats, default=list(DEFAULT_FRICTION))
    p.add_argument("--contact-factors", type=_floats, default=list(DEFAULT_CONTACT_FACTORS))
    p.add_argument("--sharpness-rho", type=float, default=0.05, help="negative to skip the sharpness measurement")
    p.add_argument("--max-steps", type=int, default=None, help="episode steps (default: the env's)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-progress-bar", action="store_true")
    args = p.parse_args(argv)
    if args.replot:
        write_figures_and_report(args.replot)
        return json.loads((Path(args.replot) / "results.json").read_text())
    missing = [f"--{k}" for k in ("env", "policy", "out") if not getattr(args, k)]
    if missing:
        p.error(f"the following arguments are required: {', '.join(missing)} (or --replot DIR)")
    policies = {}
    for spec in args.policy:
        if "=" not in spec:
            p.error(f"--policy {spec!r}: expected LABEL=PATH[,PATH...], e.g. SHAC=runs/shac/checkpoints/best_policy.pt")
        label, paths = spec.split("=", 1)
        paths = [x for x in paths.split(",") if x]
        if not label or not paths:
            p.error(f"--policy {spec!r}: needs a label and at least one path, "
                    "e.g. SHAC=runs/shac/checkpoints/best_policy.pt")
        policies.setdefault(label, []).extend(paths)  # one --policy per seed under the same label adds up
    if args.rollouts < 1:
        p.error("--rollouts must be >= 1")
    if args.max_steps is not None and args.max_steps < 1:
        p.error(f"--max-steps must be >= 1 (or left out for the env's episode length), got {args.max_steps}")
    if not math.isfinite(args.sharpness_rho):
        p.error(f"--sharpness-rho must be finite (negative to skip the measurement), got {args.sharpness_rho}")
    try:  # everything that would otherwise fail only when the sweeps reach it, possibly hours in
        get_env_class(args.env)
        resolve_device(args.device)
    except ValueError as err:
        p.error(str(err))
    missing = [x for paths in policies.values() for x in paths if not Path(x).is_file()]
    if missing:
        p.error(f"--policy: no checkpoint file at {missing}")
    return robustness_study(
        args.env, policies, args.out, rollouts=args.rollouts, noise_levels=args.noise_levels,
        friction=args.friction, contact_factors=args.contact_factors,
        sharpness_rho=None if args.sharpness_rho < 0 else args.sharpness_rho, device=args.device, seed=args.seed,
        max_steps=args.max_steps, progress_bar=not args.no_progress_bar,
    )


def console_main(argv: list[str] | None = None) -> None:
    """The ``torchrl-shac-eval`` console script: :func:`main`, exiting with status 0 on success
    (the script wrapper would pass :func:`main`'s results dict to ``sys.exit``)."""
    main(argv)


if __name__ == "__main__":
    console_main()

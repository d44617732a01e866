"""The paper's robustness study for a set of trained policies: sweeps, figures, a Markdown report."""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch

from torchrl_shac._validation import is_int
from torchrl_shac.envs import get_env_class
from torchrl_shac.evaluation.policies import load_policy
from torchrl_shac.evaluation.sharpness import _check_radius, policy_sharpness
from torchrl_shac.evaluation.sweeps import DEFAULT_NOISE_LEVELS, action_noise_sweep, physics_sweep, summarize

__all__ = ["robustness_study", "write_figures_and_report", "degradation", "DEFAULT_CONTACT_FACTORS",
           "DEFAULT_FRICTION"]

#: ke and kd are swept as these multiples of the env's nominal values.
DEFAULT_CONTACT_FACTORS = (0.25, 0.5, 1.0, 2.0, 4.0)
#: Coulomb friction coefficients of the friction sweep.
DEFAULT_FRICTION = (0.25, 0.5, 0.75, 1.0, 1.25, 1.5)


def _progress(total: int, enabled: bool):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc="robustness study", dynamic_ncols=True)


def robustness_study(
    env_name: str,
    policies: Mapping[str, Sequence[str | Path]],
    out_dir: str | Path,
    *,
    rollouts: int = 100,
    noise_levels: Sequence[float] = DEFAULT_NOISE_LEVELS,
    friction: Sequence[float] | None = DEFAULT_FRICTION,
    contact_factors: Sequence[float] | None = DEFAULT_CONTACT_FACTORS,
    sharpness_rho: float | None = 0.05,
    device: str | torch.device = "cpu",
    seed: int = 0,
    max_steps: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
    progress_bar: bool = True,
) -> dict[str, Any]:
    """Run every sweep for every policy and write ``results.json``, CSVs, PNGs and ``report.md``.

    Args:
        env_name: registered env name.
        policies: ``{algorithm label: [checkpoint paths, one per seed]}``.
        out_dir: output directory.

    Keyword Args:
        rollouts: episodes per sweep point and policy (the paper: 100).
        noise_levels: action-noise strengths.
        friction: ``contact_mu`` values (skipped for envs without contact).
        contact_factors: multiples of the nominal ke and kd for the heatmaps (skipped without contact).
        sharpness_rho: radius of the sharpness measurement (``None`` skips it).
        device, seed, max_steps, env_kwargs: simulation settings.
        progress_bar: show a tqdm bar.

    Returns:
        The results dict (also in ``out_dir/results.json``).
    """
    _check_study_args(policies, rollouts, noise_levels, friction, contact_factors, sharpness_rho)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    nominal = get_env_class(env_name)(num_envs=1, device="cpu", requires_grad=False,
                                      **(env_kwargs or {})).nominal_params
    has_contact = "contact_mu" in nominal
    kw = dict(rollouts=rollouts, device=device, seed=seed, max_steps=max_steps, env_kwargs=env_kwargs)
    n_jobs = sum(len(p) for p in policies.values()) * (1 + 2 * has_contact + (sharpness_rho is not None))
    bar = _progress(n_jobs, progress_bar)
    raw: dict[str, dict[str, list]] = {a: {"noise": [], "friction": [], "contact": [], "sharpness": []}
                                       for a in policies}
    ke = [f * nominal["contact_ke"] for f in contact_factors] if has_contact and contact_factors else []
    kd = [f * nominal["contact_kd"] for f in contact_factors] if has_contact and contact_factors else []
    for algo, paths in policies.items():
        for path in paths:
            policy = load_policy(path, device)
            raw[algo]["noise"].append(action_noise_sweep(env_name, policy, noise_levels, **kw))
            if bar is not None:
                bar.update(1)
            if has_contact and friction:
                raw[algo]["friction"].append(physics_sweep(env_name, policy, {"contact_mu": friction}, **kw))
                if bar is not None:
                    bar.update(1)
            if ke:
                raw[algo]["contact"].append(physics_sweep(env_name, policy, {"contact_ke": ke, "contact_kd": kd}, **kw))
                if bar is not None:
                    bar.update(1)
            if sharpness_rho is not None:
                raw[algo]["sharpness"].append(policy_sharpness(env_name, policy, rho=sharpness_rho, device=device,
                                                               seed=seed, env_kwargs=env_kwargs))
                if bar is not None:
                    bar.update(1)
    if bar is not None:
        bar.close()

    results: dict[str, Any] = {"env": env_name, "rollouts": rollouts, "policies": {a: [str(p) for p in ps]
                                                                                  for a, ps in policies.items()},
                               "noise_levels": list(noise_levels), "friction": list(friction or []) if has_contact
                               else [], "ke": ke, "kd": kd, "algorithms": {},
                               "nominal": {k: v for k, v in nominal.items() if k.startswith("contact_")}}
    noise_curves, friction_curves = {}, {}
    for algo, r in raw.items():
        entry: dict[str, Any] = {}
        s = summarize(r["noise"])
        noise_curves[algo] = s
        entry["noise"] = {k: v.tolist() for k, v in s.items()}
        if r["friction"]:
            s = summarize([t.reshape(len(friction), -1) for t in r["friction"]])
            friction_curves[algo] = s
            entry["friction"] = {k: v.tolist() for k, v in s.items()}
        if r["contact"]:
            s = summarize(r["contact"])
            entry["contact"] = {k: v.tolist() for k, v in s.items()}
        if r["sharpness"]:
            keys = ["base_loss", "random_mean_increase", "random_worst_increase", "adversarial_increase"]
            entry["sharpness"] = {k: sum(d[k] for d in r["sharpness"]) / len(r["sharpness"]) for k in keys}
            entry["sharpness"]["per_policy"] = r["sharpness"]
        results["algorithms"][algo] = entry
    (out / "results.json").write_text(json.dumps(results, indent=2))  # the sweeps are safe before what follows
    for algo, d in degradation(results).items():
        results["algorithms"][algo]["degradation"] = d
    (out / "results.json").write_text(json.dumps(results, indent=2))
    _write_csv(out / f"{env_name}_action_noise.csv", "noise_strength", noise_levels, noise_curves)
    if friction_curves:
        _write_csv(out / f"{env_name}_friction.csv", "contact_mu", friction, friction_curves)
    write_figures_and_report(out)
    return results


def _check_study_args(policies, rollouts, noise_levels, friction, contact_factors, sharpness_rho=None) -> None:
    """Raise ``ValueError`` naming the first bad argument of :func:`robustness_study`, before any
    sweep runs."""
    if not policies:
        raise ValueError("policies is empty; give {label: [checkpoint, ...]}, e.g. {'SHAC': ['best_policy.pt']}.")
    for label, paths in policies.items():
        if isinstance(paths, (str, Path)) or not list(paths):
            raise ValueError(f"policies[{label!r}] must be a non-empty list of checkpoint paths (one per seed), "
                             f"got {paths!r}.")
    if not is_int(rollouts) or rollouts < 1:
        raise ValueError(f"rollouts must be a positive int, got {rollouts!r}.")
    if not noise_levels or not all(0.0 <= float(x) <= 1.0 for x in noise_levels):
        raise ValueError(f"noise_levels must be a non-empty list of strengths in [0, 1], got {noise_levels!r}.")
    for name, values in (("friction", friction), ("contact_factors", contact_factors)):
        if values and not all(math.isfinite(float(x)) and float(x) > 0 for x in values):
            raise ValueError(f"{name} values must be finite and > 0 (compared on a log scale with the nominal "
                             f"value), got {list(values)!r}.")
    if sharpness_rho is not None:
        _check_radius("sharpness_rho", sharpness_rho, " or None (no sharpness)")


def _noise_ends(levels: Sequence[float]) -> tuple[int, int]:
    """Indices of the smallest and the largest action-noise strength of a study."""
    order = sorted(range(len(levels)), key=lambda i: levels[i])
    return order[0], order[-1]


def _nearest(values: Sequence[float], target: float) -> int:
    return min(range(len(values)), key=lambda i: abs(math.log(values[i] / target)))


def _nominal(results: Mapping[str, Any]) -> dict[str, float]:
    """The env's nominal contact parameters of a study (from the env class for results written
    before they were stored)."""
    nominal = dict(results.get("nominal") or {})
    if not nominal:
        cls = get_env_class(results["env"])
        nominal = {k: getattr(cls, k) for k in ("contact_ke", "contact_kd", "contact_mu") if hasattr(cls, k)}
    return nominal


def _nominal_cell(results: Mapping[str, Any], nominal: Mapping[str, float]) -> tuple[int, int]:
    """Row and column of the (ke, kd) grid nearest to the nominal contact parameters."""
    return _nearest(results["ke"], nominal["contact_ke"]), _nearest(results["kd"], nominal["contact_kd"])


def degradation(results: Mapping[str, Any]) -> dict[str, dict[str, float]]:
    """How much each algorithm loses away from the nominal conditions, relative to its own nominal
    reward (so algorithms at different reward levels compare): ``noise_max`` (the largest action
    noise vs the smallest, none by default), ``friction_worst`` (the worst friction vs the nominal
    one), ``contact_mean`` and ``contact_worst`` (the (ke, kd) grid's mean and worst cell vs the
    nominal cell). Each is
    ``reward / nominal reward - 1``; keys are missing where the study did not run that sweep.

    Examples:
        >>> r = {"env": "x", "noise_levels": [0.0, 0.5], "friction": [0.5, 1.0], "ke": [1.0, 2.0],
        ...      "kd": [1.0, 2.0], "nominal": {"contact_ke": 1.0, "contact_kd": 1.0, "contact_mu": 1.0},
        ...      "algorithms": {"A": {"noise": {"mean": [100.0, 50.0]}, "friction": {"mean": [80.0, 100.0]},
        ...                           "contact": {"mean": [[100.0, 90.0], [80.0, 70.0]]}}}}
        >>> {k: round(v, 3) for k, v in degradation(r)["A"].items()}
        {'noise_max': -0.5, 'friction_worst': -0.2, 'contact_mean': -0.15, 'contact_worst': -0.3}
    """
    nominal = _nominal(results)
    levels = results["noise_levels"]
    lo, hi = _noise_ends(levels) if len(levels) > 1 else (None, None)  # one level: nothing to compare
    out: dict[str, dict[str, float]] = {}
    for algo, e in results["algorithms"].items():
        d: dict[str, float] = {}
        noise = e["noise"]["mean"]
        if lo is not None and noise[lo]:
            d["noise_max"] = noise[hi] / noise[lo] - 1.0
        if "friction" in e and results.get("friction") and "contact_mu" in nominal:
            f = e["friction"]["mean"]
            ref = f[_nearest(results["friction"], nominal["contact_mu"])]
            d["friction_worst"] = min(f) / ref - 1.0
        if "contact" in e and results.get("ke") and "contact_ke" in nominal:
            grid = torch.tensor(e["contact"]["mean"])
            ref = float(grid[_nominal_cell(results, nominal)])
            d["contact_mean"] = float(grid.mean()) / ref - 1.0
            d["contact_worst"] = float(grid.min()) / ref - 1.0
        out[algo] = d
    return out


def write_figures_and_report(out_dir: str | Path) -> dict[str, Path]:
    """Draw the figures and write ``report.md`` from ``out_dir/results.json`` alone.

    So a study run where matplotlib is missing (a bare GPU machine) can be drawn later, elsewhere:
    ``python -m torchrl_shac.evaluation --replot DIR``. Without matplotlib the report is written
    without figures and a warning says so.
    """
    out = Path(out_dir)
    results = json.loads((out / "results.json").read_text())
    env = results["env"]
    figures: dict[str, Path] = {}
    try:
        from torchrl_shac.evaluation.plots import plot_curves, plot_heatmaps
    except ImportError as err:  # pragma: no cover - exercised on machines without matplotlib
        warnings.warn(f"no figures ({err}); redraw them with `python -m torchrl_shac.evaluation --replot {out}`.",
                      stacklevel=2)
    else:
        algos = results["algorithms"]
        curves = {a: {k: torch.tensor(v) for k, v in e["noise"].items()} for a, e in algos.items()}
        figures["noise"] = plot_curves(curves, results["noise_levels"], xlabel="noise strength $\\lambda$",
                                       title=f"{env}: action noise", path=out / f"{env}_action_noise.png")
        if all("friction" in e for e in algos.values()) and results["friction"]:
            curves = {a: {k: torch.tensor(v) for k, v in e["friction"].items()} for a, e in algos.items()}
            figures["friction"] = plot_curves(curves, results["friction"], xlabel="Coulomb friction $\\mu$",
                                              title=f"{env}: friction", path=out / f"{env}_friction.png")
        if all("contact" in e for e in algos.values()) and results["ke"]:
            heat = {a: torch.tensor(e["contact"]["mean"]) for a, e in algos.items()}
            figures["contact"] = plot_heatmaps(heat, results["ke"], results["kd"],
                                               title=f"{env}: contact stiffness and damping",
                                               path=out / f"{env}_contact_heatmaps.png")
            nominal = _nominal(results)
            if "contact_ke" in nominal:
                cell = _nominal_cell(results, nominal)
                rel = {a: g / g[cell] for a, g in heat.items()}
                figures["contact_relative"] = plot_heatmaps(
                    rel, results["ke"], results["kd"], value_format="{:.2f}", label="reward / nominal reward",
                    title=f"{env}: contact stiffness and damping, relative to each algorithm's nominal cell",
                    path=out / f"{env}_contact_heatmaps_relative.png")
    (out / "report.md").write_text(_report(results, figures))
    return figures


def _write_csv(path: Path, xname: str, xs: Sequence[float], curves: Mapping[str, Mapping[str, torch.Tensor]]) -> None:
    lines = [f"algorithm,{xname},mean,std,std_of_policy_means"]
    for algo, c in curves.items():
        for i, x in enumerate(xs):
            lines.append(f"{algo},{x},{float(c['mean'][i]):.6g},{float(c['std'][i]):.6g},"
                         f"{float(c['std_of_policy_means'][i]):.6g}")
    path.write_text("\n".join(lines) + "\n")


def _mean_std_row(algo: str, stats: Mapping[str, Sequence[float]]) -> str:
    """A Markdown table row ``| algo | mean ± std | ...`` of one sweep's per-point statistics."""
    cells = [f"{m:.1f} ± {s:.1f}" for m, s in zip(stats["mean"], stats["std"], strict=True)]
    return f"| {algo} | " + " | ".join(cells) + " |"


def _report(results: dict[str, Any], figures: Mapping[str, Path]) -> str:
    env = results["env"]
    lines = [f"# Robustness study: {env}", "",
             f"{results['rollouts']} rollouts per point and policy; policies per algorithm: "
             + ", ".join(f"{a} ({len(p)})" for a, p in results["policies"].items()) + ".", ""]
    lines += ["## Reward vs action noise", ""]
    if "noise" in figures:
        lines += [f"![noise]({Path(figures['noise']).name})", ""]
    lines += [
              "| algorithm | " + " | ".join(f"λ={x:g}" for x in results["noise_levels"]) + " |",
              "|---|" + "---:|" * len(results["noise_levels"])]
    lines += [_mean_std_row(algo, e["noise"]) for algo, e in results["algorithms"].items()]
    if results["friction"] and all("friction" in e for e in results["algorithms"].values()):
        lines += ["", "## Reward vs friction", ""]
        if "friction" in figures:
            lines += [f"![friction]({Path(figures['friction']).name})", ""]
        lines += [
                  "| algorithm | " + " | ".join(f"μ={x:g}" for x in results["friction"]) + " |",
                  "|---|" + "---:|" * len(results["friction"])]
        lines += [_mean_std_row(algo, e["friction"]) for algo, e in results["algorithms"].items()]
    if "contact" in figures:
        lines += ["", "## Reward over contact stiffness and damping", "",
                  f"![contact]({Path(figures['contact']).name})"]
        if "contact_relative" in figures:
            lines += ["", f"![contact, relative]({Path(figures['contact_relative']).name})"]
    deg = degradation(results)
    lo, hi = _noise_ends(results["noise_levels"])
    levels = results["noise_levels"]
    names = {"noise_max": f"λ={levels[hi]:g} vs λ={levels[lo]:g}", "friction_worst": "worst μ vs nominal",
             "contact_mean": "(ke, kd) grid mean vs nominal", "contact_worst": "worst (ke, kd) vs nominal"}
    cols = [k for k in names if any(k in d for d in deg.values())]
    if cols:
        lines += ["", "## Degradation away from the nominal conditions (relative to each algorithm's nominal reward)",
                  "", "| algorithm | " + " | ".join(names[k] for k in cols) + " |", "|---|" + "---:|" * len(cols)]
        for algo, d in deg.items():
            lines.append(f"| {algo} | " + " | ".join(f"{100 * d[k]:+.0f} %" if k in d else "—" for k in cols) + " |")
    sharp = {a: e["sharpness"] for a, e in results["algorithms"].items() if "sharpness" in e}
    if sharp:
        lines += ["", "## Measured sharpness (actor loss increase in a rho-ball of weights)", "",
                  "| algorithm | base loss | random mean increase | random worst increase | adversarial increase |",
                  "|---|---:|---:|---:|---:|"]
        for algo, s in sharp.items():
            lines.append(f"| {algo} | {s['base_loss']:.4g} | {s['random_mean_increase']:.4g} | "
                         f"{s['random_worst_increase']:.4g} | {s['adversarial_increase']:.4g} |")
    return "\n".join(lines) + "\n"

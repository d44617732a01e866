"""Gradient norm of the return vs. horizon (1..64 steps) for the articulated envs.

    python benchmarks/grad_vs_horizon.py --envs ant humanoid --num-envs 8 \\
        --out-json docs/figures/grad_vs_horizon.json --fig-dir docs/figures

For each env, from states reached after a warm-up under the policy (so that the worlds are in
ground contact), it rolls out ``H`` steps with TorchRL's auto-resets (terminated worlds restart,
as in SHAC) and backpropagates the return ``sum_t mean_worlds r_t`` for every ``H`` in
``--horizons``. Curves (all with the same initial states and, for a given policy, the same
action noise, so a longer window extends a shorter one):

* ``random policy``: SHAC's actor (DiffRL's MLP sizes, ``tanh`` Gaussian, log-std -1) at init;
  norm of the gradient w.r.t. the policy parameters.
* ``after N actor updates``: the same actor after ``--train-iters`` short-horizon actor updates
  (Adam 2e-3, 16-step windows, gradient norm clipped to 1, no critic).
* ``ASAM-perturbed``: the trained policy moved to SHAC-ASAM's ascent point
  ``w + rho T^2 g / |T g|`` with ``T = |w|`` and ``rho = 0.5``.
* ``open-loop actions``: uniform random actions; norm of the gradient w.r.t. the actions.
* ``open-loop, explicit contact``: the same with ``implicit_contact=False`` (dflex's fully
  explicit damping/friction update), for comparison.

Writes a JSON file with the numbers and one PNG per env (log-scale norm vs. horizon).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import platform
import sys
import time

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_shac.envs import make_env
from torchrl_shac.modules.networks import make_shac_actor

ACTOR_HIDDEN = {"ant": (128, 64, 32), "humanoid": (256, 128)}


def _warm_start(env, actor, steps: int, seed: int):
    torch.manual_seed(seed)
    td = env.reset()
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        for _ in range(steps):
            td = actor(td)
            td = env.step_and_maybe_reset(td)[1]
    return td


def _rollout_return(env, td0, horizon: int, seed: int, actor=None, actions=None):
    """Return ``sum_t mean_worlds r_t`` over ``horizon`` steps with auto-resets; also #terminations.

    The action noise (torch's seed) and the auto-resets' initial states (the env's generator) are
    both reseeded, so that a longer window extends a shorter one, resets included."""
    torch.manual_seed(seed)
    env.set_seed(seed)
    td = td0.clone(False)
    total = 0.0
    n_term = 0
    with set_exploration_type(ExplorationType.RANDOM):
        for t in range(horizon):
            if actor is not None:
                td = actor(td)
            else:
                td["action"] = actions[t]
            td, td_next = env.step_and_maybe_reset(td)
            total = total + td["next", "reward"].mean()
            n_term += int(td["next", "terminated"].sum())
            td = td_next
    return total, n_term


def policy_grad_norm(env, td0, actor, horizon: int, seed: int) -> tuple[float, float, int]:
    actor.zero_grad(set_to_none=True)
    ret, n_term = _rollout_return(env, td0, horizon, seed, actor=actor)
    ret.backward()
    sq = sum(float(p.grad.pow(2).sum()) for p in actor.parameters() if p.grad is not None)
    return math.sqrt(sq), float(ret.detach()), n_term


def action_grad_norm(env, td0, actions: torch.Tensor, horizon: int) -> tuple[float, float, int]:
    a = actions[:horizon].clone().requires_grad_(True)
    ret, n_term = _rollout_return(env, td0, horizon, 0, actions=a)
    ret.backward()
    return float(a.grad.norm()), float(ret.detach()), n_term


def train_actor(env, actor, iters: int, window: int, seed: int) -> list[float]:
    """Short-horizon actor updates (SHAC's actor step without the critic bootstrap)."""
    opt = torch.optim.Adam(actor.parameters(), lr=2e-3, betas=(0.7, 0.95))
    td = _warm_start(env, actor, 5, seed)
    returns = []
    with set_exploration_type(ExplorationType.RANDOM):
        for _ in range(iters):
            opt.zero_grad(set_to_none=True)
            total = 0.0
            for _t in range(window):
                td = actor(td)
                td, td_next = env.step_and_maybe_reset(td)
                total = total + td["next", "reward"].mean()
                td = td_next
            (-total / window).backward()
            torch.nn.utils.clip_grad_norm_(actor.parameters(), 1.0)
            opt.step()
            td = td.detach()
            returns.append(float(total.detach()) / window)
    return returns


def asam_perturbed(actor, env, td0, horizon: int, seed: int, rho: float = 0.5):
    """A copy of ``actor`` at ASAM's ascent point for the ``horizon``-step return (maximised)."""
    import copy

    pert = copy.deepcopy(actor)
    pert.zero_grad(set_to_none=True)
    ret, _ = _rollout_return(env, td0, horizon, seed, actor=pert)
    (-ret).backward()  # ascent on the loss = -return
    with torch.no_grad():
        params = [p for p in pert.parameters() if p.grad is not None]
        tg = [p.abs() * p.grad for p in params]
        norm = torch.sqrt(sum((t**2).sum() for t in tg)) + 1e-12
        for p, t in zip(params, tg, strict=True):
            p.add_(rho * p.abs() * t / norm)
    pert.zero_grad(set_to_none=True)
    return pert


def run_env(name: str, args) -> dict:
    torch.manual_seed(args.seed)
    env = make_env(name, num_envs=args.num_envs, device=args.device, seed=args.seed)
    actor = make_shac_actor(env.observation_dim, env.action_dim, ACTOR_HIDDEN.get(name, (64, 64)))
    horizons = sorted(args.horizons)
    out: dict = {"env": name, "num_envs": args.num_envs, "horizons": horizons, "curves": {}}
    t_start = time.perf_counter()
    td0 = _warm_start(env, actor, args.warmup, args.seed)

    def curve(label, fn):
        rows = []
        for h in horizons:
            g, r, nt = fn(h)
            rows.append({"horizon": h, "grad_norm": g, "return": r, "terminations": nt})
            print(f"  {name:9s} {label:28s} H={h:3d} |grad|={g:10.4g} return={r:9.3f} terminations={nt}", flush=True)
        out["curves"][label] = rows

    curve("random policy", lambda h: policy_grad_norm(env, td0, actor, h, args.seed + 1))
    gen = torch.Generator().manual_seed(args.seed)
    actions = torch.rand(max(horizons), args.num_envs, env.action_dim, generator=gen) * 2 - 1
    curve("open-loop actions", lambda h: action_grad_norm(env, td0, actions, h))
    if not args.skip_explicit:
        env_x = make_env(name, num_envs=args.num_envs, device=args.device, seed=args.seed, implicit_contact=False)
        curve("open-loop, explicit contact", lambda h: action_grad_norm(env_x, td0, actions, h))
    if args.train_iters > 0:
        t0 = time.perf_counter()
        hist = train_actor(env, actor, args.train_iters, 16, args.seed + 2)
        out["training"] = {"iters": args.train_iters, "window": 16, "mean_reward_per_iter": hist,
                           "seconds": time.perf_counter() - t0}  # fmt: skip
        print(f"  {name}: trained {args.train_iters} iters, mean reward {hist[0]:.3f} -> {hist[-1]:.3f}", flush=True)
        td1 = _warm_start(env, actor, args.warmup, args.seed + 3)
        curve(f"after {args.train_iters} actor updates", lambda h: policy_grad_norm(env, td1, actor, h, args.seed + 4))
        pert = asam_perturbed(actor, env, td1, 32, args.seed + 4)
        curve("ASAM-perturbed (rho 0.5)", lambda h: policy_grad_norm(env, td1, pert, h, args.seed + 4))
    out["nonfinite_grads"] = env.num_nonfinite_grads
    out["nonfinite_resets"] = env.num_nonfinite_resets
    out["seconds"] = time.perf_counter() - t_start
    return out


def plot(result: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    for label, rows in result["curves"].items():
        hs = [r["horizon"] for r in rows]
        gs = [max(r["grad_norm"], 1e-12) for r in rows]
        style = "--" if "explicit" in label else "-"
        ax.plot(hs, gs, style, marker="o", ms=3, label=label)
    ax.axvline(32, color="gray", lw=0.8, ls=":")
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlabel("horizon H (control steps)")
    ax.set_ylabel("|grad of the H-step return|")
    ax.set_title(f"{result['env']}: gradient norm vs horizon ({result['num_envs']} worlds, CPU)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=["ant", "humanoid"])
    p.add_argument("--num-envs", type=int, default=8)
    p.add_argument("--horizons", nargs="+", type=int, default=[1, 2, 4, 8, 16, 32, 48, 64])
    p.add_argument("--warmup", type=int, default=20, help="policy steps before the measured windows")
    p.add_argument("--train-iters", type=int, default=20)
    p.add_argument("--skip-explicit", action="store_true")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu")
    p.add_argument("--out-json", default=None)
    p.add_argument("--fig-dir", default=None)
    args = p.parse_args(argv)
    results = []
    for name in args.envs:
        res = run_env(name, args)
        results.append(res)
        if args.fig_dir:
            os.makedirs(args.fig_dir, exist_ok=True)
            plot(res, os.path.join(args.fig_dir, f"grad_vs_horizon_{name}.png"))
    meta = {
        "date": dt.date.today().isoformat(),
        "device": args.device if args.device != "cpu" else f"CPU {platform.machine()}",
        "torch": torch.__version__,
        "command": "python benchmarks/grad_vs_horizon.py " + " ".join(argv if argv is not None else sys.argv[1:]),
    }
    if args.out_json:
        os.makedirs(os.path.dirname(args.out_json) or ".", exist_ok=True)
        with open(args.out_json, "w") as f:
            json.dump({"meta": meta, "results": results}, f, indent=1)
    return results


if __name__ == "__main__":
    main()

"""Stability under random actions: non-finite observations/rewards over long rollouts.

    python benchmarks/stability.py --envs ant humanoid --num-envs 256 --steps 1000

Uniform random actions in [-1, 1] with TorchRL's auto-resets (early termination on, episode
length 1000), forward only. Reports, per env: non-finite observations or rewards seen by the
caller (must be 0), worlds the env itself reset because their state became non-finite
(``num_nonfinite_resets``), terminations, the largest ``|observation|`` entry and the time.
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from torchrl_shac.envs import make_env


def run(name: str, num_envs: int, steps: int, seed: int, device: str) -> dict:
    env = make_env(name, num_envs=num_envs, device=device, seed=seed)
    gen = torch.Generator(device=env.device).manual_seed(seed)
    td = env.reset()
    nonfinite = terminations = 0
    worst = 0.0
    t0 = time.perf_counter()
    with torch.no_grad():
        for _ in range(steps):
            td["action"] = torch.rand(num_envs, env.action_dim, generator=gen, device=env.device) * 2 - 1
            td, td_next = env.step_and_maybe_reset(td)
            obs, rew = td["next", "observation"], td["next", "reward"]
            bad = ~(torch.isfinite(obs).all(-1) & torch.isfinite(rew).squeeze(-1))
            nonfinite += int(bad.sum())
            terminations += int(td["next", "terminated"].sum())
            worst = max(worst, float(obs.abs().max()))
            td = td_next
    seconds = time.perf_counter() - t0
    return {
        "env": name,
        "num_envs": num_envs,
        "steps": steps,
        "nonfinite_obs_or_reward": nonfinite,
        "env_nonfinite_resets": env.num_nonfinite_resets,
        "terminations": terminations,
        "max_abs_observation": worst,
        "seconds": seconds,
        "env_steps_per_s": num_envs * steps / seconds,
    }


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=["ant", "humanoid"])
    p.add_argument("--num-envs", type=int, default=256)
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    rows = [run(name, args.num_envs, args.steps, args.seed, args.device) for name in args.envs]
    for r in rows:
        print(json.dumps(r), flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(rows, f, indent=1)
    return rows


if __name__ == "__main__":
    main()

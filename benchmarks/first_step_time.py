"""Cold-start cost of an env: construction, first step (kernel compile/load) and first backward.

    python benchmarks/first_step_time.py --envs ant humanoid --device cuda:0

With an empty Warp kernel cache this is dominated by compiling the env's kernels (NVRTC for CUDA;
see ``benchmarks/cuda_compile_time.py`` for the compile alone); with a warm cache, by loading them.
Prints one JSON line per env.
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from torchrl_shac.envs import make_env


def _sync(device: str) -> None:
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize(device)


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=["ant"])
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--device", default="cpu")
    args = p.parse_args(argv)
    rows = []
    for name in args.envs:
        t0 = time.perf_counter()
        env = make_env(name, num_envs=args.num_envs, device=args.device, seed=0)
        td = env.reset()
        td["action"] = torch.zeros(args.num_envs, env.action_dim, device=args.device, requires_grad=True)
        _sync(args.device)  # the reset's kernels belong to build_s, not to the first step
        t1 = time.perf_counter()
        out = env.step(td)
        _sync(args.device)
        t2 = time.perf_counter()
        out["next", "reward"].sum().backward()
        _sync(args.device)
        t3 = time.perf_counter()
        row = {"env": name, "device": args.device, "build_s": t1 - t0, "first_step_s": t2 - t1,
               "first_backward_s": t3 - t2}  # fmt: skip
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


if __name__ == "__main__":
    main()

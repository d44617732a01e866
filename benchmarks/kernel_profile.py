"""A workload for Nsight Compute: three control steps of one env's fused kernel, forward and backward.

    ncu --kernel-name regex:control_step --launch-skip 2 --launch-count 2 \\
        --section WarpStateStats --section SchedulerStats --section Occupancy --section LaunchStats \\
        --section SpeedOfLight --section MemoryWorkloadAnalysis --section ComputeWorkloadAnalysis \\
        python benchmarks/kernel_profile.py --env ant --num-envs 64 > ncu_ant.txt

Each step launches the control-step kernel forward (recording) and its adjoint; ``--launch-skip 2``
skips the first step's pair (module load, first touch of the buffers), so ncu profiles the second
step's forward and backward kernels. Needs a CUDA device; the kernels load from the Warp cache
(``benchmarks/precompile_cuda.py``) or compile on first use.
"""

from __future__ import annotations

import argparse

import torch

from torchrl_shac.envs import make_env
from torchrl_shac.envs._bridge import WarpStepFunction


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="ant")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=3)
    p.add_argument("--device", default="cuda:0")
    p.add_argument("--solver", default=None, help="the env's solver= (default: its default, fused)")
    args = p.parse_args(argv)
    kw = {} if args.solver is None else {"solver": args.solver}
    env = make_env(args.env, num_envs=args.num_envs, device=args.device, seed=0, **kw)
    td = env.reset()
    states = [td["state", k] for k in env.state_keys]
    params = [td["params", k] for k in env.param_keys]
    action = torch.zeros(env.num_envs, env.action_dim, device=env.device, requires_grad=True)
    for _ in range(args.steps):
        out = WarpStepFunction.apply(env, action, *states, *params)
        out[0].sum().backward()
    if env.device.type == "cuda":
        torch.cuda.synchronize(env.device)


if __name__ == "__main__":
    main()

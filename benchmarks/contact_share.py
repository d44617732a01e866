"""How much of the fused kernel's time is the ground contact? (upper bound of parallelising it)

    python benchmarks/contact_share.py --envs ant humanoid --num-envs 64 --device cuda:0 --out share.json
    python benchmarks/contact_share.py --envs ant humanoid --precompile --arch 90 --cache .warp-cache

The fused solver runs a world's whole substep in one thread (docs/solvers.md). Its contact
points are independent of each other once the bodies' poses are known, so they are the first
candidate for spreading a world over several threads. This script builds each env twice: as
shipped, and with **no contact points** (the generated kernel then has no contact code at all;
the robot falls through the floor, which changes no other code path: the kinematics, the
articulated-body passes and the integration do not branch on contact). From the same settled
state and the same actions it measures the GPU time per control step of the control-step
kernel's forward and backward (``wp.timing_begin``, as ``env_throughput.py --kernel-times``);
on the CPU, the wall time of the simulate call and of the tape's backward. The difference is
what the contact code costs in the one-thread chain, i.e. the most that computing the contact
points in parallel threads could save (less the launches and memory traffic such a split adds).

``--precompile`` compiles the no-contact variants' CUDA modules into ``--cache`` instead
(no GPU needed; see ``precompile_cuda.py``), so that a GPU machine does not spend minutes in
NVRTC. Prints one JSON line per (env, variant) and writes the list to ``--out``.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import datetime as dt
import json
import os
import time
from unittest import mock


@contextlib.contextmanager
def no_contact_points():
    """While active, the fused solver's generator sees a robot without contact points."""
    import torchrl_shac.envs.fused as fused

    original = fused.contact_points_from_shapes

    def empty(builder):
        c = original(builder)
        return type(c)(**{f.name: getattr(c, f.name)[:0] for f in dataclasses.fields(c)})

    with mock.patch.object(fused, "contact_points_from_shapes", empty):
        yield


def build(name: str, num_envs: int, device: str, contacts: bool):
    from torchrl_shac.envs import make_env

    with contextlib.nullcontext() if contacts else no_contact_points():
        return make_env(name, num_envs=num_envs, seed=0, device=device, solver="fused")


def settled_state(env, steps: int):
    """A state after ``steps`` control steps of small random actions from a reset (on the ground)."""
    import torch
    from torchrl.envs.utils import step_mdp

    g = torch.Generator(device=env.device).manual_seed(0)
    with torch.no_grad():
        td = env.reset()
        for _ in range(steps):
            td["action"] = 0.3 * torch.randn(env.num_envs, env.action_dim, generator=g, device=env.device)
            td = step_mdp(env.step(td))
    return td


def time_window(env, td, horizon: int, repeats: int) -> dict[str, float]:
    """Forward and backward time per control step (ms) of the raw simulation from ``td``."""
    import torch
    import warp as wp

    from torchrl_shac.envs._bridge import WarpStepFunction

    g = torch.Generator(device=env.device).manual_seed(1)
    actions = 0.3 * torch.randn(horizon, env.num_envs, env.action_dim, generator=g, device=env.device)
    actions.requires_grad_(True)
    params = [td["params", k] for k in env.param_keys]

    def window() -> tuple[float, float]:
        """One forward+backward window; its host time (ms) up to the backward call and after it."""
        states = [td["state", k].clone() for k in env.state_keys]
        t0 = time.perf_counter()
        for t in range(horizon):
            states = list(WarpStepFunction.apply(env, actions[t], *states, *params)[: len(states)])
        loss = sum(s.sum() for s in states)
        t1 = time.perf_counter()
        loss.backward()
        return (t1 - t0) * 1e3, (time.perf_counter() - t1) * 1e3

    window()  # warm-up: module load, allocator
    cuda = env.device.type == "cuda"
    fwd = bwd = 0.0
    for _ in range(repeats):
        if cuda:  # the kernels' GPU time, not the host's
            torch.cuda.synchronize(env.device)
            wp.timing_begin(cuda_filter=wp.TIMING_KERNEL)
            window()
            for r in wp.timing_end():
                if "control_step_kernel" in r.name:  # "forward kernel control_step_kernel_<hash>"
                    if r.name.startswith("backward"):
                        bwd += r.elapsed
                    else:
                        fwd += r.elapsed
        else:  # CPU: the kernels are most of the window's time; split it at the backward call
            f, b = window()
            fwd, bwd = fwd + f, bwd + b
    n = horizon * repeats
    return {"forward_ms_per_step": fwd / n, "backward_ms_per_step": bwd / n}


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=["ant", "humanoid"])
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--horizon", type=int, default=32)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--settle-steps", type=int, default=40, help="control steps from the reset to the measured state")
    p.add_argument("--device", default="cpu")
    p.add_argument("--precompile", action="store_true", help="only compile the no-contact CUDA modules (no GPU)")
    p.add_argument("--arch", type=int, default=90, help="with --precompile: the CUDA architecture")
    p.add_argument("--cache", default=".warp-cache", help="with --precompile: the Warp kernel cache to fill")
    p.add_argument("--out", default=None, help="write the results as JSON here")
    args = p.parse_args(argv)
    if args.precompile:
        os.environ["WARP_CACHE_PATH"] = os.path.abspath(args.cache)  # read when Warp initialises, below
        import warp as wp

        from torchrl_shac.envs.fused import kernel_module

        for name in args.envs:
            env = build(name, 1, "cpu", contacts=False)
            module = kernel_module(env.sim.source, cpu=False)
            t0 = time.perf_counter()
            wp.compile_aot_module(module, arch=args.arch, use_ptx=False, module_dir=None)
            print(json.dumps({"env": name, "module": module.__name__, "compile_s": time.perf_counter() - t0}))
        return []

    import torch
    from env_throughput import device_name  # benchmarks/ is the script's directory

    device = torch.device(args.device)
    rows = []
    for name in args.envs:
        full = build(name, args.num_envs, args.device, contacts=True)
        bare = build(name, args.num_envs, args.device, contacts=False)
        td = settled_state(full, args.settle_steps)
        base = None
        for variant, env in (("all contact points", full), ("no contact points", bare)):
            step_source = env.sim.source.split("def contact_wrench_kernel")[0]
            row = {"env": name, "variant": variant, "num_envs": args.num_envs,
                   "contact_points_in_kernel": step_source.count("ground_contact("),
                   **time_window(env, td, args.horizon, args.repeats)}  # fmt: skip
            total = row["forward_ms_per_step"] + row["backward_ms_per_step"]
            base = base or total
            row["fwd_plus_bwd_ms_per_step"] = total
            row["share_of_full_kernel"] = total / base
            rows.append(row)
            print(json.dumps(row), flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"device": device_name(device), "date": dt.date.today().isoformat(), "rows": rows}, f, indent=1)
    return rows


if __name__ == "__main__":
    main()

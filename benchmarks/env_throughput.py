"""Env throughput: env-steps/s, forward only and forward+backward, by env and num_envs.

    python benchmarks/env_throughput.py --envs cartpole_swingup ant --num-envs 64 256 --device cuda:0

For each (env, num_envs) it measures a SHAC-like window of ``--horizon`` steps with open-loop
actions that require grad:

* ``torchrl fwd``: ``env.step`` + ``step_mdp`` under ``torch.no_grad()`` (tape-free path);
* ``torchrl fwd+bwd``: the same with gradients recorded, then ``backward()`` of the summed reward;
* ``raw fwd`` / ``raw fwd+bwd``: the env's Warp simulation called directly (``_simulate_tensors`` /
  the autograd bridge) without TorchRL's step machinery, observation or reward, i.e. the physics
  alone; ``wrapper overhead`` compares the two fwd+bwd numbers.

Locomotion envs are measured with every solver in ``--solvers`` they support (``fused``: one
generated kernel per control step; ``newton``: Newton's Featherstone kernels).

Prints a Markdown table and writes JSON (``--out``) with the device name and the date.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import platform
import time

import torch
from torchrl.envs.utils import step_mdp

from torchrl_shac.envs import get_env_class, make_env
from torchrl_shac.envs._bridge import WarpStepFunction


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _actions(env, horizon: int, requires_grad: bool) -> torch.Tensor:
    g = torch.Generator(device=env.device).manual_seed(0)
    a = 0.5 * torch.randn(horizon, env.num_envs, env.action_dim, generator=g, device=env.device)
    return a.requires_grad_(requires_grad)


def torchrl_window(env, horizon: int, grad: bool) -> None:
    actions = _actions(env, horizon, grad)
    with torch.set_grad_enabled(grad):
        td = env.reset()
        total = 0.0
        for t in range(horizon):
            td["action"] = actions[t]
            td = env.step(td)
            total = total + td["next", "reward"].sum()
            td = step_mdp(td)
        if grad:
            total.backward()


def raw_window(env, horizon: int, grad: bool) -> None:
    actions = _actions(env, horizon, grad)
    td = env.reset()
    states = [td["state", k] for k in env.state_keys]
    params = [td["params", k] for k in env.param_keys]
    n_state = len(states)
    with torch.set_grad_enabled(grad):
        for t in range(horizon):
            if grad:
                outs = WarpStepFunction.apply(env, actions[t], *states, *params)
            else:
                outs = env._simulate_tensors(actions[t], states, params)
            states = list(outs[:n_state])
        if grad:
            sum(s.sum() for s in states).backward()


def measure(fn, env, horizon: int, grad: bool, repeats: int) -> float:
    fn(env, horizon, grad)  # warm-up: kernel load, allocator
    _sync(env.device)
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn(env, horizon, grad)
    _sync(env.device)
    return env.num_envs * horizon * repeats / (time.perf_counter() - t0)


def kernel_times(env, horizon: int) -> dict[str, float]:
    """GPU time per control step of each Warp kernel (ms) in one raw forward+backward window
    (``wp.timing_begin(cuda_filter=wp.TIMING_KERNEL)``), largest first."""
    import warp as wp

    raw_window(env, horizon, True)  # warm
    _sync(env.device)
    wp.timing_begin(cuda_filter=wp.TIMING_KERNEL)
    raw_window(env, horizon, True)
    results = wp.timing_end()
    per: dict[str, float] = {}
    for r in results:
        per[r.name] = per.get(r.name, 0.0) + r.elapsed / horizon
    return dict(sorted(per.items(), key=lambda kv: -kv[1])[:8])


def device_name(device: torch.device) -> str:
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    return f"CPU {platform.processor() or platform.machine()} ({torch.get_num_threads()} torch threads)"


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=["cartpole_swingup"])
    p.add_argument("--num-envs", nargs="+", type=int, default=[16, 64, 256])
    p.add_argument("--horizon", type=int, default=32)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--device", default="cpu")
    p.add_argument("--solvers", nargs="+", default=["fused", "newton"],
                   help="solvers to measure for the locomotion envs (where supported)")
    p.add_argument("--kernel-times", action="store_true",
                   help="on CUDA, also record the GPU time per control step of each Warp kernel")
    p.add_argument("--block-dims", nargs="+", type=int, default=None,
                   help="CUDA block sizes of the fused, table or level solver to compare (0: the solver's "
                        "default, Warp's 256 or the level solver's 8; default: that one only); precompile them with "
                        "benchmarks/precompile_cuda.py --block-dims")
    p.add_argument("--fast-math", action="store_true",
                   help="also measure the fused solver's kernel built with NVRTC's --use_fast_math (rows marked 'fm')")
    p.add_argument("--solver-options", type=json.loads, default={},
                   help='more solver_options of every solver measured, as JSON, e.g. \'{"segments": false}\' '
                        "with --solvers levels (a thread per body)")
    p.add_argument("--raw-only", action="store_true", help="measure only the raw loop (and kernel times)")
    p.add_argument("--out", default=None, help="write the results as JSON here")
    args = p.parse_args(argv)
    device = torch.device(args.device)
    rows = []
    cases = []
    for name in args.envs:
        supported = getattr(get_env_class(name), "solvers", None)
        for solver in [s for s in args.solvers if s in supported] if supported else [None]:
            blocks = [b or None for b in args.block_dims or [0]] if solver in ("fused", "table", "levels") else [None]
            maths = [False, True] if solver == "fused" and args.fast_math else [False]
            cases += [(name, solver, b, fm, n) for b in blocks for fm in maths for n in args.num_envs]
    for name, solver, block_dim, fast_math, n in cases:
            kwargs = {} if solver is None else {"solver": solver}
            options = {**args.solver_options, **({"block_dim": block_dim} if block_dim is not None else {}),
                       **({"fast_math": True} if fast_math else {})}
            if options:
                kwargs["solver_options"] = options
            env = make_env(name, num_envs=n, device=device, seed=0, early_termination=False,
                           episode_length=10**6, **kwargs)
            row = {"env": name, "solver": solver or "-", "num_envs": n, "horizon": args.horizon, **options}
            nan = float("nan")
            if not args.raw_only:
                row["torchrl_fwd"] = measure(torchrl_window, env, args.horizon, False, args.repeats)
                row["torchrl_fwd_bwd"] = measure(torchrl_window, env, args.horizon, True, args.repeats)
            row["raw_fwd"] = measure(raw_window, env, args.horizon, False, args.repeats)
            row["raw_fwd_bwd"] = measure(raw_window, env, args.horizon, True, args.repeats)
            row["wrapper_overhead"] = row["raw_fwd_bwd"] / row.get("torchrl_fwd_bwd", nan) - 1.0
            if args.kernel_times and device.type == "cuda":
                row["kernel_ms_per_step"] = kernel_times(env, args.horizon)
            rows.append(row)
            print(json.dumps(row), flush=True)
            if args.out:  # incremental: a call that runs out of time keeps what it measured
                _write(args.out, device, rows)
    meta = _meta(device)
    print(f"\nDevice: {meta['device']}, {meta['date']}, torch {meta['torch']}, window {args.horizon} steps\n")
    print("| env | solver | num_envs | TorchRL fwd | TorchRL fwd+bwd | raw fwd | raw fwd+bwd "
          "| wrapper overhead (fwd+bwd) |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        solver = (r["solver"] + (f" (block {r['block_dim']})" if "block_dim" in r else "")
                  + (" fm" if r.get("fast_math") else ""))
        print(f"| {r['env']} | {solver} | {r['num_envs']} | {r.get('torchrl_fwd', float('nan')):,.0f} | "
              f"{r.get('torchrl_fwd_bwd', float('nan')):,.0f} | "
              f"{r['raw_fwd']:,.0f} | {r['raw_fwd_bwd']:,.0f} | {100 * r['wrapper_overhead']:.0f} % |")
    return rows


def _meta(device: torch.device) -> dict:
    import warp as wp

    return {"device": device_name(device), "date": dt.date.today().isoformat(), "torch": torch.__version__,
            "warp": wp.__version__}


def _write(path: str, device: torch.device, rows: list[dict]) -> None:
    with open(path, "w") as f:
        json.dump({"meta": _meta(device), "rows": rows}, f, indent=2)


if __name__ == "__main__":
    main()

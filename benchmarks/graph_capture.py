"""Can a SHAC window be captured in a CUDA graph, and what would it gain? (CUDA only.)

    python benchmarks/graph_capture.py --envs ant humanoid --num-envs 64 --device cuda:0 --out graph.json

For each env, two windows of ``--horizon`` steps with open-loop actions that require grad (the same
windows as ``benchmarks/env_throughput.py``), each forward + backward:

* ``raw``: the autograd bridge alone (``WarpStepFunction``: physics, observation kernel);
* ``torchrl``: ``env.step`` + ``step_mdp`` and the summed reward (the TorchRL layer included).

Each is timed eagerly, then captured with ``torch.cuda.graph`` (after a warm-up on a side stream)
and timed by replaying the graph. A capture that fails is reported with its error: that names
what in the step is not capturable (a host synchronisation, an allocation outside the graph's
pool, ...). The replayed graph computes the same window from the same static inputs; the script
checks that its action gradient equals the eager one.
"""

from __future__ import annotations

import argparse
import json
import time

import torch
from torchrl.envs.utils import step_mdp

from torchrl_shac.envs import make_env
from torchrl_shac.envs._bridge import WarpStepFunction


def window(env, start, actions, kind: str) -> torch.Tensor:
    """Forward of one window; returns the scalar to backpropagate."""
    if kind == "raw":
        states = [start["state", k] for k in env.state_keys]
        params = [start["params", k] for k in env.param_keys]
        n_state = len(states)
        for t in range(actions.shape[0]):
            *outs, _ = WarpStepFunction.apply(env, actions[t], *states, *params)
            states = list(outs[:n_state])
        return sum(s.sum() for s in states)
    td = start.clone(False)
    total = 0.0
    for t in range(actions.shape[0]):
        td["action"] = actions[t]
        td = env.step(td)
        total = total + td["next", "reward"].sum()
        td = step_mdp(td)
    return total


def measure(fn, repeats: int) -> float:
    fn()
    torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    torch.cuda.synchronize()
    return (time.perf_counter() - t0) / repeats


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=["ant"])
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--horizon", type=int, default=32)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--device", default="cuda:0")
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    if not torch.cuda.is_available() or not args.device.startswith("cuda"):
        raise SystemExit("graph_capture.py needs a CUDA device (--device cuda:N).")
    rows = []
    for name in args.envs:
        env = make_env(name, num_envs=args.num_envs, device=args.device, seed=0, early_termination=False,
                       episode_length=10**6)
        start = env.reset()
        g = torch.Generator(device=args.device).manual_seed(0)
        actions = (0.5 * torch.randn(args.horizon, args.num_envs, env.action_dim, generator=g,
                                     device=args.device)).requires_grad_(True)
        for kind in ("raw", "torchrl"):
            row = {"env": name, "num_envs": args.num_envs, "horizon": args.horizon, "window": kind}

            def eager():
                actions.grad = None
                window(env, start, actions, kind).backward()

            row["eager_s"] = measure(eager, args.repeats)
            eager()
            reference = actions.grad.clone()
            try:
                side = torch.cuda.Stream()
                side.wait_stream(torch.cuda.current_stream())
                with torch.cuda.stream(side):
                    for _ in range(3):
                        eager()
                torch.cuda.current_stream().wait_stream(side)
                actions.grad = None
                graph = torch.cuda.CUDAGraph()
                with torch.cuda.graph(graph):
                    window(env, start, actions, kind).backward()
                row["graph_s"] = measure(graph.replay, args.repeats)
                graph.replay()
                torch.cuda.synchronize()
                row["grad_max_abs_diff"] = float((actions.grad - reference).abs().max())
                row["speedup"] = row["eager_s"] / row["graph_s"]
            except Exception as err:  # noqa: BLE001 - the point is to report what fails
                row["capture_error"] = f"{type(err).__name__}: {err}"[:2000]
                torch.cuda.synchronize()
            row["eager_env_steps_per_s"] = args.num_envs * args.horizon / row["eager_s"]
            if "graph_s" in row:
                row["graph_env_steps_per_s"] = args.num_envs * args.horizon / row["graph_s"]
            rows.append(row)
            print(json.dumps(row), flush=True)
            if args.out:
                with open(args.out, "w") as f:
                    json.dump({"device": torch.cuda.get_device_name(args.device), "rows": rows}, f, indent=1)
    return rows


if __name__ == "__main__":
    main()

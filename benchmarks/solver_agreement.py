"""How closely two solvers agree: states and gradients of the same short rollout, on any device.

    python benchmarks/solver_agreement.py --envs ant humanoid --solvers fused table --device cuda:0

For each env, both solvers start from the same settled state (a reset, then a few zero-action
steps on the first solver's env, the state copied), take the same random actions for ``--steps``
control steps, and the summed reward is differentiated with respect to the actions, the initial
``joint_q`` and every physics parameter. Printed per env (one JSON line): the relative max
difference of the final ``joint_q`` / ``joint_qd`` and of each gradient (``max |b - a| / max |a|``),
and the wall time of each solver's forward and backward (a second, warm rollout).
``tests/test_table_solver.py`` asserts the same on the CPU; this is the by-hand check for a card.
"""

from __future__ import annotations

import argparse
import json
import time

import torch


def _rollout(env, start, actions) -> dict:
    td = start.clone()
    params = {k: td["params", k].clone().requires_grad_(True) for k in env.param_keys}
    for k, v in params.items():
        td["params", k] = v
    q0 = td["state", "joint_q"].clone().requires_grad_(True)
    td["state", "joint_q"] = q0
    acts = [a.clone().requires_grad_(True) for a in actions]
    total = 0.0
    sync = torch.cuda.synchronize if env.device.type == "cuda" else (lambda: None)
    sync()
    t0 = time.perf_counter()
    for a in acts:
        td["action"] = a
        td = env.step(td)
        total = total + td["next", "reward"].sum()
        td = td["next"].exclude("reward", "done", "terminated", "truncated")
    sync()
    t1 = time.perf_counter()
    total.backward()
    sync()
    t2 = time.perf_counter()
    return {"q": td["state", "joint_q"].detach(), "qd": td["state", "joint_qd"].detach(),
            "grads": {"action": torch.stack([a.grad for a in acts]), "joint_q0": q0.grad,
                      **{k: v.grad for k, v in params.items()}},
            "fwd_s": t1 - t0, "bwd_s": t2 - t1}  # fmt: skip


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=["ant", "humanoid"])
    p.add_argument("--solvers", nargs=2, default=["fused", "table"], metavar=("A", "B"))
    p.add_argument("--device", default="cpu")
    p.add_argument("--num-envs", type=int, default=3)
    p.add_argument("--steps", type=int, default=4)
    args = p.parse_args(argv)
    from torchrl_shac.envs import make_env

    rows = []
    for name in args.envs:
        envs = [make_env(name, num_envs=args.num_envs, seed=0, device=args.device, solver=s) for s in args.solvers]
        td = envs[0].reset()
        with torch.no_grad():  # settle onto the ground
            for _ in range(5):
                td["action"] = torch.zeros(args.num_envs, envs[0].action_dim, device=envs[0].device)
                td = envs[0].step_and_maybe_reset(td)[1]
        gen = torch.Generator().manual_seed(1)
        actions = [(torch.rand(args.num_envs, envs[0].action_dim, generator=gen) * 2 - 1).to(envs[0].device)
                   for _ in range(args.steps)]  # fmt: skip
        a, b = (_rollout(env, td, actions) for env in envs)  # the first of each loads its kernels
        a_warm, b_warm = (_rollout(env, td, actions) for env in envs)

        def rel(x: torch.Tensor, y: torch.Tensor) -> float:
            return float((x - y).abs().max() / (y.abs().max() + 1e-12))

        row = {"env": name, "device": args.device, "solvers": args.solvers, "steps": args.steps,
               "q": rel(b["q"], a["q"]), "qd": rel(b["qd"], a["qd"]),
               "grads": {k: rel(b["grads"][k], g) for k, g in a["grads"].items()},
               "fwd_s": [a_warm["fwd_s"], b_warm["fwd_s"]], "bwd_s": [a_warm["bwd_s"], b_warm["bwd_s"]]}  # fmt: skip
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


if __name__ == "__main__":
    main()

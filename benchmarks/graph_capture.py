"""Can a SHAC window be captured in a CUDA graph, and what would it gain? (CUDA only.)

    python benchmarks/graph_capture.py --envs ant humanoid --num-envs 64 --device cuda:0 --out graph.json

For each env, two windows of ``--horizon`` steps with open-loop actions that require grad, each
forward + backward. They are ``benchmarks/env_throughput.py``'s windows except that every window
starts from one fixed start state (a graph replays fixed buffers), where ``env_throughput.py``
resets the env inside each timed window; the two scripts' eager numbers are therefore close but
not interchangeable (the reset's share of a 32-step window was not measured):

* ``raw``: the autograd bridge alone (``WarpStepFunction``: physics, observation kernel);
* ``torchrl``: ``env.step`` + ``step_mdp`` and the summed reward (the TorchRL layer included);
* ``shac``: SHAC's actor update without the optimiser step — the SHAC actor chooses the actions
  (deterministic mode, so that eager and replayed windows are comparable), the steps are stacked
  into a ``[N, h]`` rollout and ``SHACLoss.loss_actor`` (target-critic bootstrap, discounting) is
  backpropagated into the actor. No episode ends inside the window (no early termination, long
  episodes): TorchRL's rollout and reset synchronise with the host, so a captured *training*
  window needs resets without them; this measures what capture would gain once it has them.
* ``actor_window``: the trainer's own window, :class:`~torchrl_shac.trainers.ActorWindow`
  (stochastic actor, the done worlds reset inside it with ``reset_done``, ``loss_actor``,
  backward), eager against ``cuda_graph=True`` (replays include copying the start in and the
  outputs out); both from the same random state, so their gradients must agree.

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
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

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


def shac_window(env, actor, loss, start, horizon: int) -> torch.Tensor:
    """SHAC's actor loss of one ``horizon``-step window from ``start`` (a loop without host
    synchronisations; no resets, so no episode may end inside it)."""
    td = start.clone(False)
    steps = []
    for _ in range(horizon):
        td = env.step(actor(td))
        steps.append(td)
        td = step_mdp(td)
    return loss.loss_actor(torch.stack(steps, dim=1))


def shac_parts(env, hidden=(128, 64, 32)):
    """The SHAC actor and loss for ``env`` (observations unnormalised)."""
    from torchrl.objectives import ValueEstimators

    from torchrl_shac.modules import make_shac_actor, make_shac_critic
    from torchrl_shac.objectives import SHACLoss

    obs_dim = env.observation_spec["observation"].shape[-1]
    actor = make_shac_actor(obs_dim, env.action_dim, hidden).to(env.device)
    loss = SHACLoss(actor, make_shac_critic(obs_dim, (64, 64))).to(env.device)
    loss.make_value_estimator(ValueEstimators.TDLambda, gamma=0.99, lmbda=0.95)
    return actor, loss


def actor_window_row(name: str, env, actor, loss, start, args) -> dict:
    """The ``actor_window`` row: the trainer's window, eager and replayed, from one random state."""
    from torchrl_shac.trainers import ActorWindow
    from torchrl_shac.trainers.checkpoint import rng_state, set_rng_state

    dev = torch.device(args.device)
    params = list(actor.parameters())
    row = {"env": name, "num_envs": args.num_envs, "horizon": args.horizon, "window": "actor_window"}
    windows = {"eager": ActorWindow(env, actor, loss, horizon=args.horizon),
               "graph": ActorWindow(env, actor, loss, horizon=args.horizon, cuda_graph=True)}
    state = rng_state(dev, env._generator)
    grads = {}
    for mode, w in windows.items():
        def run(w=w):
            set_rng_state(state, dev, env._generator)
            for p in params:
                p.grad = None
            w(start)

        for _ in range(2):  # the graph's warm-up and capture; the eager window's warm-up
            run()
        row[f"{mode}_s"] = measure(run, args.repeats)
        run()
        _sync()
        grads[mode] = torch.cat([p.grad.reshape(-1) for p in params]).clone()
        row[f"{mode}_env_steps_per_s"] = args.num_envs * args.horizon / row[f"{mode}_s"]
    row["captured"] = windows["graph"]._graph is not None
    if not row["captured"]:
        row["capture_error"] = (windows["graph"].capture_error or "")[-2000:]
    row["grad_max_abs_diff"] = float((grads["graph"] - grads["eager"]).abs().max())
    row["grad_max_abs"] = float(grads["eager"].abs().max())
    row["speedup"] = row["eager_s"] / row["graph_s"]
    return row


def _sync() -> None:
    if torch.cuda.is_available():
        torch.cuda.synchronize()


def measure(fn, repeats: int) -> float:
    fn()
    _sync()
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    _sync()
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
        actor, loss = shac_parts(env)
        for kind in ("raw", "torchrl", "shac"):
            row = {"env": name, "num_envs": args.num_envs, "horizon": args.horizon, "window": kind}
            leaves = list(actor.parameters()) if kind == "shac" else [actions]

            # bound now: the closures are called (and captured into a graph) within this iteration
            def eager(env=env, actor=actor, loss=loss, start=start, actions=actions, kind=kind, leaves=leaves):
                for t in leaves:
                    t.grad = None
                if kind == "shac":
                    with set_exploration_type(ExplorationType.DETERMINISTIC):
                        shac_window(env, actor, loss, start, args.horizon).backward()
                else:
                    window(env, start, actions, kind).backward()

            def grads(leaves=leaves) -> torch.Tensor:
                return torch.cat([t.grad.reshape(-1) if t.grad is not None else t.new_zeros(t.numel()) for t in leaves])

            row["eager_s"] = measure(eager, args.repeats)
            eager()
            reference = grads().clone()
            try:
                side = torch.cuda.Stream()
                side.wait_stream(torch.cuda.current_stream())
                with torch.cuda.stream(side):
                    for _ in range(3):
                        eager()
                torch.cuda.current_stream().wait_stream(side)
                graph = torch.cuda.CUDAGraph()
                with torch.cuda.graph(graph):
                    eager()
                row["graph_s"] = measure(graph.replay, args.repeats)
                graph.replay()
                torch.cuda.synchronize()
                row["grad_max_abs_diff"] = float((grads() - reference).abs().max())
                row["grad_max_abs"] = float(reference.abs().max())
                row["speedup"] = row["eager_s"] / row["graph_s"]
            except Exception as err:  # noqa: BLE001 - the point is to report what fails
                row["capture_error"] = f"{type(err).__name__}: {err}"[:2000]
                torch.cuda.synchronize()
            row["eager_env_steps_per_s"] = args.num_envs * args.horizon / row["eager_s"]
            if "graph_s" in row:
                row["graph_env_steps_per_s"] = args.num_envs * args.horizon / row["graph_s"]
            rows.append(row)
            print(json.dumps(row), flush=True)
        rows.append(actor_window_row(name, env, actor, loss, start, args))
        print(json.dumps(rows[-1]), flush=True)
        if args.out:
            with open(args.out, "w") as f:
                json.dump({"device": torch.cuda.get_device_name(args.device), "rows": rows}, f, indent=1)
    return rows


if __name__ == "__main__":
    main()

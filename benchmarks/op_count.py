"""How many torch ops a SHAC epoch dispatches outside the physics kernels: the window, the TD(lambda)
targets and the critic fit, counted on any device (the CPU is enough).

    python benchmarks/op_count.py --env ant --out op_count_ant.json

In the trainer's CUDA graphs every such op is a kernel node of a few microseconds, so their number
is the torch share of an epoch that a card then times (``profile_epoch.py``). Counted with a
``TorchDispatchMode`` after two warm-up epochs of DiffRL's config for the env (the same trainer
the examples build): one window (its forward and backward), the targets and the critic fit of
the same data, each op with the two innermost lines of this package (or TorchRL / tensordict) on
its stack, innermost first.
View ops (``view``, ``t``, ``select``, ...) make no kernel and are not counted; Warp launches are
not torch ops and are not counted either. On the CPU, an optimiser's ``_foreach`` op counts once,
as it is one launch on CUDA (a capturable optimiser on CUDA issues somewhat different ops than
the CPU's).

Writes JSON (``--out``) and prints the totals and the top call sites.
"""

from __future__ import annotations

import argparse
import collections
import json
import tempfile
import traceback

import torch
from torch.utils._python_dispatch import TorchDispatchMode

from torchrl_shac.trainers import SHACConfig, SHACTrainer

#: ops that make no kernel (views, metadata, allocation)
VIEW_OPS = frozenset({
    "view", "_unsafe_view", "as_strided", "t", "transpose", "unsqueeze", "squeeze", "select", "slice", "expand",
    "detach", "alias", "permute", "unbind", "split", "split_with_sizes", "narrow", "empty", "empty_strided",
    "empty_like", "_reshape_alias", "lift_fresh", "sym_size", "sym_stride", "sym_numel", "sym_storage_offset",
    "is_same_size", "_local_scalar_dense", "_record_function_enter_new", "_record_function_exit",
})
#: the packages whose lines name a call site
SITES = ("torchrl_shac/", "/torchrl/", "/tensordict/")


class OpCounter(TorchDispatchMode):
    """Counts the ops dispatched inside its context, by op name and by call site (the last two
    frames of :data:`SITES`)."""

    def __init__(self) -> None:
        super().__init__()
        self.ops: collections.Counter[str] = collections.Counter()
        self.sites: collections.Counter[str] = collections.Counter()

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        name = func.__name__.split(".")[0]
        if name not in VIEW_OPS:
            self.ops[name] += 1
            frames = [f for f in traceback.extract_stack() if any(s in f.filename for s in SITES)]
            self.sites[" <- ".join(_where(f) for f in reversed(frames[-2:])) or "?"] += 1
        return func(*args, **(kwargs or {}))

    def summary(self, top: int) -> dict:
        return {"total": sum(self.ops.values()), "ops": dict(self.ops.most_common(top)),
                "sites": dict(self.sites.most_common(top))}


def _where(frame: traceback.FrameSummary) -> str:
    path = frame.filename
    for s in SITES:
        if s in path:
            path = s.strip("/") + "/" + path.split(s, 1)[1]
            break
    return f"{path}:{frame.lineno}"


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="ant")
    p.add_argument("--device", default="cpu")
    p.add_argument("--num-envs", type=int, default=None)
    p.add_argument("--env-kwargs", type=json.loads, default=None,
                   help='JSON keyword arguments for the env, e.g. \'{"solver": "levels"}\'')
    p.add_argument("--top", type=int, default=15)
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    overrides = {} if args.num_envs is None else {"num_envs": args.num_envs}
    if args.env_kwargs:
        overrides["env_kwargs"] = args.env_kwargs
    with tempfile.TemporaryDirectory() as tmp:
        cfg = SHACConfig.for_env(args.env, device=args.device, logger="none", progress_bar=False, out_dir=tmp,
                                 resume=False, eval_interval=0, **overrides)
        trainer = SHACTrainer(cfg)
        for _ in range(2):
            trainer.train_epoch()
        start, rng = trainer._window_start(), trainer._rng_state()
        parts = {"window": OpCounter(), "value_targets": OpCounter(), "critic_fit": OpCounter()}
        with parts["window"]:
            _, (data, _, _) = trainer._actor_update(start, rng)
        with parts["value_targets"]:
            trainer.loss.value_targets(data)
        fit = trainer.critic_fit
        inputs = fit._inputs(data)  # the eager fit, whose ops a CUDA graph would hold as its nodes
        with parts["critic_fit"]:
            fit._fit(*inputs)
        minibatch_steps = fit.iterations * fit.minibatches
    result = {
        "meta": {"env": args.env, "device": args.device, "num_envs": cfg.num_envs, "horizon": cfg.horizon,
                 "minibatch_steps": minibatch_steps, "torch": torch.__version__,
                 "solver": getattr(trainer.env.base_env, "solver", None)},
        **{k: v.summary(args.top) for k, v in parts.items()},
    }
    print(f"{args.env} ({cfg.num_envs} worlds, h = {cfg.horizon}, solver {result['meta']['solver']}): window "
          f"{result['window']['total']} ops ({result['window']['total'] / cfg.horizon:.0f} per step), TD(lambda) "
          f"targets {result['value_targets']['total']}, critic fit {result['critic_fit']['total']} "
          f"({result['critic_fit']['total'] / minibatch_steps:.0f} per minibatch step)")
    for site, n in list(result["window"]["sites"].items())[: args.top]:
        print(f"  window {n:6d}  {site}")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)
    return result


if __name__ == "__main__":
    main()

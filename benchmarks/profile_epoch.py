"""Where a SHAC / SHAC-ASAM epoch spends its time: phases, and the top ops by GPU and CPU time.

    python benchmarks/profile_epoch.py --env ant --optimizer adam --device cuda:0 --out profile_ant.json

Two measurements on one trainer (DiffRL's config for the env, no evaluation), after two warm-up
epochs:

* **phases**: the mean time of each part of ``SHACTrainer.train_epoch`` over ``--epochs`` epochs —
  the actor update (the window's forward through env and policy and its backward, for SHAC-ASAM
  twice, and the optimiser step), the critic fit (the rest, TD(lambda) targets included, is "other") —
  each followed by a device synchronisation so that GPU work is charged to the phase that queued
  it. The sum is therefore >= the unsynchronised epoch time (``epoch_s``, measured first), and
  their difference is the overlap the synchronisations removed.
* **ops**: ``torch.profiler`` over one more epoch, the top ``--top`` ops by self CUDA time and by
  self CPU time, and the number of kernel launches from the host.
* **GPU kernels** of that epoch (``gpu``; CUDA only): every kernel CUPTI reports, the nodes of
  the replayed CUDA graphs included, counted and timed in three groups (Warp's forward kernels,
  Warp's adjoints, the rest: torch's), and the span from the first kernel's start to the last
  one's end. Busy time well under the span means the GPU waits between kernels.

Writes JSON (``--out``) and prints a summary.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import tempfile
import time

import torch

from torchrl_shac.trainers import SHACConfig, SHACTrainer

PHASES = ("_actor_update", "_fit_critic")


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _mean_epoch_time(trainer: SHACTrainer, epochs: int) -> float:
    _sync(trainer.device)
    t0 = time.perf_counter()
    for _ in range(epochs):
        trainer.train_epoch()
    _sync(trainer.device)
    return (time.perf_counter() - t0) / epochs


def _kernel_totals(events, profiled_s: float) -> dict:
    """The profiled epoch's GPU kernels (CUDA-graph nodes included): how many, their summed time,
    Warp's forward and adjoint kernels apart, and the span from the first kernel's start to the
    last one's end. Busy time well under the span means the GPU waits between kernels (launch
    latency of dependent nodes), not on them."""
    kernels = [e for e in events if e.device_type == torch.autograd.DeviceType.CUDA]
    out = {"profiled_epoch_s": profiled_s, "kernels": len(kernels), "span_s": 0.0}
    groups = {"warp_forward": lambda n: n.endswith("_kernel_forward"),
              "warp_backward": lambda n: n.endswith("_kernel_backward")}
    rest = [e for e in kernels if not any(g(e.name) for g in groups.values())]
    for name, pred in groups.items():
        sel = [e for e in kernels if pred(e.name)]
        out[f"{name}_n"], out[f"{name}_s"] = len(sel), sum(e.time_range.elapsed_us() for e in sel) / 1e6
    out["other_n"], out["other_s"] = len(rest), sum(e.time_range.elapsed_us() for e in rest) / 1e6
    out["kernel_s"] = out["warp_forward_s"] + out["warp_backward_s"] + out["other_s"]
    if kernels:
        out["span_s"] = (max(e.time_range.end for e in kernels) - min(e.time_range.start for e in kernels)) / 1e6
    return out


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="ant")
    p.add_argument("--optimizer", default="adam", choices=("adam", "asam", "looksam"))
    p.add_argument("--device", default="cpu")
    p.add_argument("--num-envs", type=int, default=None)
    p.add_argument("--epochs", type=int, default=5)
    p.add_argument("--top", type=int, default=20)
    p.add_argument("--env-kwargs", type=json.loads, default=None,
                   help='JSON keyword arguments for the env, e.g. \'{"solver": "levels"}\'')
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    overrides = {} if args.num_envs is None else {"num_envs": args.num_envs}
    if args.env_kwargs:
        overrides["env_kwargs"] = args.env_kwargs
    with tempfile.TemporaryDirectory() as tmp:
        cfg = SHACConfig.for_env(args.env, device=args.device, optimizer=args.optimizer, rho=0.75, logger="none",
                                 progress_bar=False, out_dir=tmp, resume=False, eval_interval=0, **overrides)
        trainer = SHACTrainer(cfg)
        dev = trainer.device
        _mean_epoch_time(trainer, 2)  # warm-up
        epoch_s = _mean_epoch_time(trainer, args.epochs)

        acc = dict.fromkeys(PHASES, 0.0)
        originals = {k: getattr(trainer, k) for k in PHASES}

        def timed(name):
            fn = originals[name]

            def wrapper(*a, **kw):
                _sync(dev)
                t = time.perf_counter()
                out = fn(*a, **kw)
                _sync(dev)
                acc[name] += time.perf_counter() - t
                return out

            return wrapper

        for k in PHASES:
            setattr(trainer, k, timed(k))
        synced_s = _mean_epoch_time(trainer, args.epochs)
        phases = {k.lstrip("_"): v / args.epochs for k, v in acc.items()}
        phases["other"] = synced_s - sum(phases.values())
        for k in PHASES:
            setattr(trainer, k, originals[k])

        activities = [torch.profiler.ProfilerActivity.CPU]
        if dev.type == "cuda":
            activities.append(torch.profiler.ProfilerActivity.CUDA)
        with torch.profiler.profile(activities=activities) as prof:
            t = time.perf_counter()
            trainer.train_epoch()
            _sync(dev)
            profiled_s = time.perf_counter() - t
        events = prof.key_averages()
        gpu = _kernel_totals(prof.events(), profiled_s)
        cuda_attr = "self_device_time_total" if dev.type == "cuda" else None

        def top(attr):
            rows = sorted(events, key=lambda e: -getattr(e, attr))[: args.top]
            return [{"op": e.key, "count": e.count, "self_ms": getattr(e, attr) / 1e3} for e in rows]

        result = {
            "meta": {"env": args.env, "optimizer": args.optimizer, "device": str(dev),
                     "device_name": torch.cuda.get_device_name(dev) if dev.type == "cuda" else "cpu",
                     "date": dt.date.today().isoformat(), "torch": torch.__version__,
                     "num_envs": cfg.num_envs, "horizon": cfg.horizon, "epochs": args.epochs,
                     "env_kwargs": cfg.env_kwargs, "solver": getattr(trainer.env.base_env, "solver", None)},
            "epoch_s": epoch_s,
            "epoch_synced_s": synced_s,
            "phases_s": phases,
            "top_cpu": top("self_cpu_time_total"),
            "top_cuda": top(cuda_attr) if cuda_attr else [],
            "gpu": gpu,
            "cuda_launches": sum(e.count for e in events if e.key in ("cudaLaunchKernel", "cuLaunchKernel",
                                                                       "cudaLaunchKernelExC", "cuLaunchKernelEx")),
        }
    print(f"{args.env} {args.optimizer} on {result['meta']['device_name']}: epoch {epoch_s * 1e3:.1f} ms "
          f"(synchronised phases {synced_s * 1e3:.1f} ms), launches per epoch {result['cuda_launches']}")
    for k, v in phases.items():
        print(f"  {k:>14}: {v * 1e3:8.1f} ms")
    if gpu["kernels"]:
        print(f"  GPU kernels in the profiled epoch ({profiled_s * 1e3:.1f} ms): {gpu['kernels']}, busy "
              f"{gpu['kernel_s'] * 1e3:.1f} ms of a {gpu['span_s'] * 1e3:.1f} ms span; Warp forward "
              f"{gpu['warp_forward_s'] * 1e3:.1f} ms ({gpu['warp_forward_n']}), Warp adjoint "
              f"{gpu['warp_backward_s'] * 1e3:.1f} ms ({gpu['warp_backward_n']}), the rest "
              f"{gpu['other_s'] * 1e3:.1f} ms ({gpu['other_n']})")
    for row in result["top_cuda"][:10]:
        print(f"  cuda {row['self_ms']:8.2f} ms  x{row['count']:<6} {row['op'][:70]}")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)
    return result


if __name__ == "__main__":
    main()

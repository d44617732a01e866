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
* **ops**: ``torch.profiler`` over one more epoch, the top ``--top`` ops by self CUDA time (Warp
  kernels are not torch ops: they show in the phases, and by name with
  ``benchmarks/env_throughput.py --kernel-times``) and by self CPU time, and the number of kernel
  launches.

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
            trainer.train_epoch()
            _sync(dev)
        events = prof.key_averages()
        cuda_attr = "self_device_time_total" if dev.type == "cuda" else None

        def top(attr):
            rows = sorted(events, key=lambda e: -getattr(e, attr))[: args.top]
            return [{"op": e.key, "count": e.count, "self_ms": getattr(e, attr) / 1e3} for e in rows]

        result = {
            "meta": {"env": args.env, "optimizer": args.optimizer, "device": str(dev),
                     "device_name": torch.cuda.get_device_name(dev) if dev.type == "cuda" else "cpu",
                     "date": dt.date.today().isoformat(), "torch": torch.__version__,
                     "num_envs": cfg.num_envs, "horizon": cfg.horizon, "epochs": args.epochs,
                     "env_kwargs": cfg.env_kwargs},
            "epoch_s": epoch_s,
            "epoch_synced_s": synced_s,
            "phases_s": phases,
            "top_cpu": top("self_cpu_time_total"),
            "top_cuda": top(cuda_attr) if cuda_attr else [],
            "cuda_launches": sum(e.count for e in events if e.key in ("cudaLaunchKernel", "cuLaunchKernel",
                                                                       "cudaLaunchKernelExC", "cuLaunchKernelEx")),
        }
    print(f"{args.env} {args.optimizer} on {result['meta']['device_name']}: epoch {epoch_s * 1e3:.1f} ms "
          f"(synchronised phases {synced_s * 1e3:.1f} ms), launches per epoch {result['cuda_launches']}")
    for k, v in phases.items():
        print(f"  {k:>14}: {v * 1e3:8.1f} ms")
    for row in result["top_cuda"][:10]:
        print(f"  cuda {row['self_ms']:8.2f} ms  x{row['count']:<6} {row['op'][:70]}")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)
    return result


if __name__ == "__main__":
    main()

"""Time per training epoch of SHAC, SHAC-ASAM and LookSAM-ASAM (the cost of the second pass).

    python benchmarks/shac_epoch_time.py --envs ant humanoid --device cuda:0 --epochs 10

Each run uses the env's DiffRL configuration (64 worlds, h = 32, the paper's networks), runs two
warm-up epochs (kernel loading, allocator), then times ``--epochs`` epochs (rollout, backward, the
ASAM re-simulation where it applies, 16 x 4 critic minibatches, target update). Prints a Markdown
table with the ratios to SHAC and writes JSON (``--out``).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import tempfile
import time

import torch

from torchrl_shac.trainers import SHACConfig, SHACTrainer

OPTIMIZERS = {"SHAC": dict(optimizer="adam"), "SHAC-ASAM": dict(optimizer="asam", rho=0.75),
              "LookSAM-ASAM (k=5)": dict(optimizer="looksam", rho=0.75, looksam_k=5)}


def time_epochs(env: str, device: str, epochs: int, **overrides) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        cfg = SHACConfig.for_env(env, device=device, logger="none", progress_bar=False, out_dir=tmp,
                                 resume=False, eval_interval=0, **overrides)
        trainer = SHACTrainer(cfg)
        for _ in range(2):
            trainer.train_epoch()
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        for _ in range(epochs):
            trainer.train_epoch()
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        return (time.perf_counter() - t0) / epochs


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=["cartpole_swingup"])
    p.add_argument("--device", default="cpu")
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--num-envs", type=int, default=None)
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    rows = []
    for env in args.envs:
        base = None
        for label, kw in OPTIMIZERS.items():
            if args.num_envs:
                kw = {**kw, "num_envs": args.num_envs}
            t = time_epochs(env, args.device, args.epochs, **kw)
            base = t if base is None else base
            row = {"env": env, "algorithm": label, "time_per_epoch_s": t, "ratio_to_shac": t / base,
                   "env_steps_per_s": SHACConfig.for_env(env, **kw).num_envs * 32 / t}
            rows.append(row)
            print(json.dumps(row), flush=True)
    name = torch.cuda.get_device_name() if args.device.startswith("cuda") else "CPU"
    print(f"\n{name}, {dt.date.today().isoformat()}, torch {torch.__version__}\n")
    print("| env | algorithm | time per epoch (s) | x SHAC | env-steps/s |")
    print("|---|---|---:|---:|---:|")
    for r in rows:
        print(f"| {r['env']} | {r['algorithm']} | {r['time_per_epoch_s']:.3f} | {r['ratio_to_shac']:.2f} | "
              f"{r['env_steps_per_s']:,.0f} |")
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"device": name, "date": dt.date.today().isoformat(), "rows": rows}, f, indent=2)
    return rows


if __name__ == "__main__":
    main()

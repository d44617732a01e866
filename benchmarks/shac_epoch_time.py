"""Time per training epoch of SHAC, SHAC-ASAM and LookSAM-ASAM (the cost of the second pass).

    python benchmarks/shac_epoch_time.py --envs ant humanoid --device cuda:0 --epochs 10

Each run uses the env's DiffRL configuration (64 worlds, h = 32, the paper's networks). The three
trainers of an env are built side by side, each runs two warm-up epochs (kernel loading,
allocator), then their epochs are timed **interleaved** (SHAC, SHAC-ASAM, LookSAM, SHAC, ...), so
that a drift of the machine (clocks, other load) falls on all three alike. Each epoch: rollout,
backward, the ASAM re-simulation where it applies, 16 x 4 critic minibatches, target update. Use a
multiple of LookSAM's k (5) for ``--epochs``: its ascent runs every k-th epoch. ``--cuda-graphs both``
times every optimiser twice, with the critic fit replayed from a CUDA graph (``SHACConfig.cuda_graphs``) and
eagerly; ``--window-graph both`` likewise for the actor window (``SHACConfig.window_cuda_graph``). Prints a Markdown
table with the mean and std of the epoch times and the ratios of the means to SHAC, and writes
JSON (``--out``, with every epoch's time).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import statistics
import tempfile
import time

import torch

from torchrl_shac.trainers import SHACConfig, SHACTrainer

OPTIMIZERS = {"SHAC": dict(optimizer="adam"), "SHAC-ASAM": dict(optimizer="asam", rho=0.75),
              "LookSAM-ASAM (k=5)": dict(optimizer="looksam", rho=0.75, looksam_k=5)}


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def time_epochs_interleaved(
    env: str, device: str, epochs: int, configs: dict[str, dict]
) -> tuple[dict[str, list[float]], dict[str, bool]]:
    """Per-epoch times (s) of one trainer per ``configs`` entry, timed round-robin, and whether
    each trainer's actor window ran replayed from a CUDA graph (a failed capture runs it eagerly)."""
    with tempfile.TemporaryDirectory() as tmp:
        trainers = {}
        for label, overrides in configs.items():
            cfg = SHACConfig.for_env(env, device=device, logger="none", progress_bar=False,
                                     out_dir=f"{tmp}/{len(trainers)}", resume=False, eval_interval=0, **overrides)
            trainers[label] = SHACTrainer(cfg)
            for _ in range(2):
                trainers[label].train_epoch()
        times: dict[str, list[float]] = {label: [] for label in trainers}
        for _ in range(epochs):
            for label, trainer in trainers.items():
                _sync(device)
                t0 = time.perf_counter()
                trainer.train_epoch()
                _sync(device)
                times[label].append(time.perf_counter() - t0)
        captured = {label: tr.window._graph is not None for label, tr in trainers.items()}
        return times, captured


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=["cartpole_swingup"])
    p.add_argument("--device", default="cpu")
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--num-envs", type=int, default=None)
    p.add_argument("--cuda-graphs", choices=("on", "off", "both"), default="off",
                   help="the critic fit replayed from a CUDA graph (SHACConfig.cuda_graphs), eager, or both "
                        "(each ratio is then to the SHAC row of the same mode)")
    p.add_argument("--window-graph", choices=("on", "off", "both"), default="off",
                   help="the actor window replayed from a CUDA graph (SHACConfig.window_cuda_graph), eager, or both")
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    k = OPTIMIZERS["LookSAM-ASAM (k=5)"]["looksam_k"]
    if args.epochs < 1 or args.epochs % k:
        p.error(f"--epochs must be a positive multiple of LookSAM's k = {k} (got {args.epochs}): its ascent runs "
                f"every k-th update, and a mean over another count over- or under-counts it")
    on_off = {"on": [True], "off": [False], "both": [True, False]}
    modes = [(c, w) for w in on_off[args.window_graph] for c in on_off[args.cuda_graphs]]
    rows = []
    for env in args.envs:
        configs, baseline = {}, {}  # label -> config overrides, label -> the SHAC label of its mode
        for graphs, window in modes:
            suffix = {(False, False): "", (True, False): " [critic graph]", (False, True): " [window graph]",
                      (True, True): " [critic + window graphs]"}[graphs, window]
            for label, kw in OPTIMIZERS.items():
                configs[label + suffix] = {**kw, "cuda_graphs": graphs, "window_cuda_graph": window,
                                           **({"num_envs": args.num_envs} if args.num_envs else {})}
                baseline[label + suffix] = "SHAC" + suffix
        times, captured = time_epochs_interleaved(env, args.device, args.epochs, configs)
        for label, ts in times.items():
            t = statistics.mean(ts)
            base = statistics.mean(times[baseline[label]])
            cfg = SHACConfig.for_env(env, **configs[label])
            row = {"env": env, "algorithm": label, "cuda_graphs": configs[label]["cuda_graphs"],
                   "window_cuda_graph": configs[label]["window_cuda_graph"], "window_captured": captured[label],
                   "time_per_epoch_s": t, "std_s": statistics.pstdev(ts),
                   "ratio_to_shac": t / base, "env_steps_per_s": cfg.num_envs * cfg.horizon / t, "epoch_times_s": ts}
            rows.append(row)
            print(json.dumps(row), flush=True)
    name = torch.cuda.get_device_name() if args.device.startswith("cuda") else "CPU"
    print(f"\n{name}, {dt.date.today().isoformat()}, torch {torch.__version__}\n")
    print("| env | algorithm | time per epoch (s), mean ± std | x SHAC | env-steps/s |")
    print("|---|---|---:|---:|---:|")
    for r in rows:
        print(f"| {r['env']} | {r['algorithm']} | {r['time_per_epoch_s']:.3f} ± {r['std_s']:.3f} | "
              f"{r['ratio_to_shac']:.2f} | {r['env_steps_per_s']:,.0f} |")
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"device": name, "date": dt.date.today().isoformat(), "rows": rows}, f, indent=2)
    return rows


if __name__ == "__main__":
    main()

"""Reproduce the paper's study for one env with one command.

    python examples/reproduce_paper.py --env ant --device cuda:0 --out runs/paper_ant

1. Trains whatever policies are missing (resumable: finished runs are skipped, interrupted ones
   resume from their checkpoints): SHAC, SHAC-ASAM at the paper's rho, PPO — ``--seeds`` each —
   plus SHAC-ASAM at every ``--rho-sweep`` value (one seed each).
2. Runs the robustness study (reward vs action noise, vs friction, (ke, kd) heatmaps, sharpness)
   for SHAC / SHAC-ASAM / PPO, and the noise sweep for the rho sweep.
3. Writes every figure, ``results.json`` and ``report.md`` (with the training-time table) to
   ``--out``.

``--jobs N`` trains up to N runs at once (they share the device; a GPU running the paper's small
SHAC batches is mostly idle, so this multiplies the throughput); ``--mps`` runs them under NVIDIA's
multi-process service, so that their kernels run side by side rather than in turns. ``--quick`` shrinks everything
(few epochs, few rollouts) to check the pipeline on a CPU.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from torchrl_shac.envs import get_env_class, resolve_device
from torchrl_shac.evaluation import plot_curves, robustness_study
from torchrl_shac.evaluation.policies import load_policy
from torchrl_shac.evaluation.sweeps import DEFAULT_NOISE_LEVELS, action_noise_sweep, summarize
from torchrl_shac.trainers.config import _parse_value

HERE = Path(__file__).resolve().parent


def _same(value: Any, text: str) -> bool:
    """Whether a config value (from ``summary.json``) is what the command-line ``text`` sets, parsed
    as the trainers' CLI parses it (``config_from_args``)."""
    value = tuple(value) if isinstance(value, list) else value  # JSON turned the tuples into lists
    try:
        return _parse_value(text, value) == value
    except (ValueError, TypeError, argparse.ArgumentTypeError):  # not a value of that field's type
        return False


def finished(out: Path, args: list[str] | None = None) -> dict | None:
    """The run's summary if it says the run is finished and, given the job's command-line ``args``
    (``--name value`` pairs), was trained with those values; else ``None`` (the trainer then runs:
    it resumes an unfinished run, continues one with a larger ``--epochs``, and refuses a checkpoint
    of another run with an error that names the differing field)."""
    summary = out / "summary.json"
    if not summary.is_file():
        return None
    s = json.loads(summary.read_text())
    if s.get("epochs", 0) < s.get("target_epochs", s.get("epochs", 0)):
        return None
    config = s.get("config", {})
    pairs = zip(args or [], (args or [])[1:], strict=False)
    for name, value in pairs:
        key = name[2:].replace("-", "_") if name.startswith("--") else None
        if key in config and key != "device" and not _same(config[key], value):
            return None
    return s


def child_env(max_parallel: int) -> dict[str, str]:
    """The environment of a training subprocess: this one's, with ``OMP_NUM_THREADS`` set to an
    equal share of the CPU cores among ``max_parallel`` concurrent runs unless the user set it.
    Two runs with two torch threads each on a 2-core machine trained about 20 times slower than
    with one thread each."""
    env = dict(os.environ)
    env.setdefault("OMP_NUM_THREADS", str(max(1, (os.cpu_count() or 1) // max(1, max_parallel))))
    return env


def run_all(jobs: list[tuple[str, Path, list[str]]], max_parallel: int) -> list[dict]:
    """Run the training examples ``(script, out_dir, args)`` whose summaries are missing or
    unfinished, at most ``max_parallel`` at a time (one device can run several: the small SHAC
    worlds leave a GPU mostly idle); return every job's summary, in order.

    Each run gets an equal share of the CPU's threads (:func:`child_env`). A ``SIGTERM`` or
    ``Ctrl-C`` of this script is passed on to the running trainers as a ``SIGTERM``
    (they run in sessions of their own, so a terminal's Ctrl-C does not reach them directly):
    each finishes its epoch, checkpoints and stops; rerunning resumes them.

    Raises:
        RuntimeError: naming the runs that failed, or that stopped before their last epoch (e.g. a
            ``SIGTERM`` sent to a trainer alone).
    """
    pending = [(i, script, out, args) for i, (script, out, args) in enumerate(jobs) if finished(out, args) is None]
    running: list[tuple[subprocess.Popen, list[str]]] = []
    failed: list[str] = []

    def interrupted(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupted)
    try:
        while pending or running:
            while pending and len(running) < max_parallel:
                _, script, out, args = pending.pop(0)
                cmd = [sys.executable, str(HERE / script), *args, "--out", str(out), "--progress-bar", "false"]
                print("+", " ".join(cmd), flush=True)
                running.append((subprocess.Popen(cmd, start_new_session=True, env=child_env(max_parallel)), cmd))
            time.sleep(0.5)
            for proc, cmd in [r for r in running if r[0].poll() is not None]:
                running.remove((proc, cmd))
                if proc.returncode != 0:
                    failed.append(" ".join(cmd))
    finally:
        signal.signal(signal.SIGTERM, previous)
        for proc, _ in running:  # interrupted: let the trainers checkpoint
            proc.send_signal(signal.SIGTERM)
        for proc, _ in running:
            proc.wait()
    if failed:
        raise RuntimeError("training failed (rerun to resume):\n  " + "\n  ".join(failed))
    unfinished = [str(out) for _, out, args in jobs if finished(out, args) is None]
    if unfinished:
        raise RuntimeError("training stopped before the last epoch (rerun to resume):\n  " + "\n  ".join(unfinished))
    return [json.loads((out / "summary.json").read_text()) for _, out, _ in jobs]


@contextlib.contextmanager
def mps_service(enabled: bool):
    """NVIDIA's multi-process service for the concurrent training runs of ``--jobs`` (their kernels
    then share the GPU's multiprocessors instead of time-slicing it: a 64-world SHAC kernel uses few
    of them); started for the training, stopped after it. A no-op when not ``enabled``.

    Raises:
        SystemExit: when ``nvidia-cuda-mps-control`` is not on ``PATH``.
    """
    if not enabled:
        yield
        return
    exe = shutil.which("nvidia-cuda-mps-control")
    if exe is None:
        raise SystemExit("--mps: nvidia-cuda-mps-control is not on PATH (NVIDIA's MPS is not installed on this "
                         "machine); run without --mps.")
    tmp = tempfile.mkdtemp(prefix="torchrl_shac_mps_")
    env = {"CUDA_MPS_PIPE_DIRECTORY": os.path.join(tmp, "pipe"), "CUDA_MPS_LOG_DIRECTORY": os.path.join(tmp, "log")}
    for d in env.values():
        os.makedirs(d)
    os.environ.update(env)  # the trainers inherit it
    subprocess.run([exe, "-d"], check=True)
    try:
        yield
    finally:
        subprocess.run([exe], input=b"quit\n", check=False)
        for k in env:
            os.environ.pop(k, None)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="ant")
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", default=None)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--rho", type=float, default=0.75, help="SHAC-ASAM's rho (the paper: 0.75)")
    p.add_argument("--rho-sweep", type=float, nargs="*", default=[0.25, 0.5, 1.0])
    p.add_argument("--epochs", type=int, default=None, help="SHAC epochs (default: DiffRL's)")
    p.add_argument("--ppo-epochs", type=int, default=None, help="PPO epochs (default: the PPO config's)")
    p.add_argument("--rollouts", type=int, default=100)
    p.add_argument("--quick", action="store_true", help="a tiny end-to-end check of the pipeline")
    p.add_argument("--jobs", type=int, default=1,
                   help="training runs at once (on one H200, 9 concurrent Ant runs each took 2x the time of "
                        "one alone: ~4x the throughput; see docs/results.md section 6)")
    p.add_argument("--mps", action="store_true",
                   help="run the concurrent trainings under NVIDIA's multi-process service (CUDA, --jobs > 1)")
    args = p.parse_args(argv)
    for name in ("jobs", "seeds", "rollouts", "epochs", "ppo_epochs"):
        value = getattr(args, name)
        if value is not None and value < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1, got {value}")
    if len(set(args.rho_sweep)) != len(args.rho_sweep):
        p.error(f"--rho-sweep has a value twice ({args.rho_sweep}): each value trains one run in its own folder")
    for rho in [args.rho, *args.rho_sweep]:
        if not (math.isfinite(rho) and rho >= 0):
            p.error(f"--rho / --rho-sweep values must be finite and >= 0, got {rho}")
    try:  # a typo would otherwise fail every training subprocess with "training failed (rerun to resume)"
        get_env_class(args.env)
        device = resolve_device(args.device)
    except ValueError as err:
        p.error(str(err))
    if args.mps and (device.type != "cuda" or args.jobs < 2):
        p.error(f"--mps shares one GPU between concurrent trainings: it needs a CUDA --device and --jobs > 1 "
                f"(got --device {args.device} --jobs {args.jobs})")
    out = Path(args.out or (f"runs/paper_{args.env}_quick" if args.quick else f"runs/paper_{args.env}"))
    common = ["--env", args.env, "--device", args.device]
    extra, ppo_extra = [], []
    if args.quick:
        args.epochs, args.ppo_epochs, args.rollouts = args.epochs or 3, args.ppo_epochs or 2, min(args.rollouts, 4)
        extra = ["--num-envs", "8", "--horizon", "8", "--critic-minibatches", "2", "--eval-envs", "4"]
        ppo_extra = ["--num-envs", "16"]
    if args.epochs is not None:
        extra += ["--epochs", str(args.epochs)]
    if args.ppo_epochs is not None:
        ppo_extra += ["--epochs", str(args.ppo_epochs)]

    summaries: dict[str, list[dict]] = {}
    runs: dict[str, list[Path]] = {}
    algos = {
        "SHAC": ("train_shac.py", extra),
        f"SHAC-ASAM (rho={args.rho:g})": ("train_shac_asam.py", [*extra, "--rho", str(args.rho)]),
        "PPO": ("train_ppo.py", ppo_extra),
    }
    jobs: list[tuple[str, Path, list[str]]] = []
    labels: list[str] = []
    for label, (script, a) in algos.items():
        tag = label.split(" ")[0].lower()
        for seed in range(args.seeds):
            d = out / "train" / f"{tag}_s{seed}"
            jobs.append((script, d, [*common, "--seed", str(seed), *a]))
            labels.append(label)
            runs.setdefault(label, []).append(d / "checkpoints" / "best_policy.pt")
    rho_runs: dict[str, list[Path]] = {}
    for rho in args.rho_sweep:
        d = out / "train" / f"asam_rho{rho:g}_s0"
        jobs.append(("train_shac_asam.py", d, [*common, "--seed", "0", *extra, "--rho", str(rho)]))
        labels.append("")
        rho_runs[f"rho={rho:g}"] = [d / "checkpoints" / "best_policy.pt"]
    with mps_service(args.mps):
        trained = run_all(jobs, args.jobs)
    for label, s in zip(labels, trained, strict=True):
        if label:
            summaries.setdefault(label, []).append(s)

    max_steps = 50 if args.quick else None
    results = robustness_study(args.env, runs, out, rollouts=args.rollouts, device=args.device,
                               max_steps=max_steps, progress_bar=True)
    # reward vs noise for the rho sweep (with the main SHAC-ASAM and SHAC for reference)
    rho_curves = {}
    for label, paths in {"SHAC": runs["SHAC"][:1], f"rho={args.rho:g}": runs[list(algos)[1]][:1], **rho_runs}.items():
        rets = [action_noise_sweep(args.env, load_policy(pth, args.device), DEFAULT_NOISE_LEVELS,
                                   rollouts=args.rollouts, device=args.device, max_steps=max_steps) for pth in paths]
        rho_curves[label] = summarize(rets)
    plot_curves(rho_curves, DEFAULT_NOISE_LEVELS, xlabel="noise strength $\\lambda$",
                title=f"{args.env}: SHAC-ASAM rho sweep", path=out / f"{args.env}_rho_sweep.png")
    lines = ["", "## Reward vs action noise for a rho sweep of SHAC-ASAM", "",
             f"![rho sweep]({args.env}_rho_sweep.png)", "",
             "| policy | " + " | ".join(f"λ={x:g}" for x in DEFAULT_NOISE_LEVELS) + " |",
             "|---|" + "---:|" * len(DEFAULT_NOISE_LEVELS)]
    for label, c in rho_curves.items():
        lines.append(f"| {label} | " + " | ".join(f"{m:.1f}" for m in c["mean"].tolist()) + " |")
    lines += ["", "## Training time", "", "| algorithm | seeds | env steps | wall clock (s) | time per epoch (s) | "
              "final eval reward |", "|---|---:|---:|---:|---:|---:|"]
    for label, ss in summaries.items():
        wc = [s["wall_clock_s"] for s in ss]
        fr = [s["final_eval_reward"] for s in ss]
        tpe = [s.get("time_per_epoch_s", s["wall_clock_s"] / max(s["epochs"], 1)) for s in ss]
        lines.append(f"| {label} | {len(ss)} | {ss[0]['env_steps']:,} | {sum(wc) / len(wc):.1f} | "
                     f"{sum(tpe) / len(tpe):.3f} | {sum(fr) / len(fr):.1f} |")
    with open(out / "report.md", "a") as f:
        f.write("\n".join(lines) + "\n")
    results["training"] = summaries
    (out / "results.json").write_text(json.dumps(results, indent=2, default=str))
    print(f"report: {out / 'report.md'}")


if __name__ == "__main__":
    main()

"""Time to compile the fused solver's generated kernels for CUDA, on any machine (no GPU needed).

    python benchmarks/cuda_compile_time.py --envs ant humanoid --arch 90 --opt 2 3

Warp compiles a module on its first launch; for the generated Ant/Humanoid modules (forward and
adjoint of a whole control step in one kernel) NVRTC's time dominates the first step of a run.
This compiles them ahead of time (``wp.compile_aot_module``) to a cubin for ``--arch`` at each
NVRTC optimization level in ``--opt`` and prints seconds and cubin size (JSON lines).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

import warp as wp

from torchrl_shac.envs import fused, make_env


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=["ant"])
    p.add_argument("--arch", type=int, default=90, help="SM architecture (90: H100/H200)")
    p.add_argument("--opt", nargs="+", type=int, default=[fused.CUDA_MODULE_OPTIONS["optimization_level"]])
    args = p.parse_args(argv)
    rows = []
    for name in args.envs:
        env = make_env(name, num_envs=1, seed=0, solver="fused")
        source = env.sim.source  # the generated source of the env's fused solver (robot, gear, act_offset, contact)
        for level in args.opt:
            module = fused._load_generated(source, f"aot_{name}_O{level}", {"optimization_level": level})
            with tempfile.TemporaryDirectory() as d:
                t0 = time.perf_counter()
                paths = wp.compile_aot_module(module, arch=args.arch, use_ptx=False, module_dir=d)
                row = {"env": name, "arch": args.arch, "opt": level, "compile_s": time.perf_counter() - t0,
                       "cubin_bytes": sum(p.stat().st_size for p in paths)}  # fmt: skip
            rows.append(row)
            print(json.dumps(row), flush=True)
    return rows


if __name__ == "__main__":
    main()

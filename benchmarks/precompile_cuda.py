"""Compile the fused solver's CUDA kernels ahead of time into a Warp kernel cache (no GPU needed).

    python benchmarks/precompile_cuda.py --envs ant humanoid hopper cheetah --arch 90 --cache .warp-cache

On a GPU machine, ``export WARP_CACHE_PATH=$PWD/.warp-cache`` then finds the generated modules
compiled (an sm_90 cubin each) instead of spending minutes in NVRTC on the first step. The module
names and hashes are those :class:`~torchrl_shac.envs.fused.FusedArticulatedSim` builds on CUDA,
so the same code, Warp version and options must be used on both machines.
"""

from __future__ import annotations

import argparse
import json
import os
import time


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=["ant", "humanoid"])
    p.add_argument("--arch", type=int, default=90)
    p.add_argument("--cache", default=".warp-cache", help="Warp kernel cache directory to compile into")
    args = p.parse_args(argv)
    os.environ["WARP_CACHE_PATH"] = os.path.abspath(args.cache)  # read when Warp initialises, below
    import warp as wp

    from torchrl_shac.envs import make_env
    from torchrl_shac.envs.fused import kernel_module

    for name in args.envs:
        env = make_env(name, num_envs=1, seed=0)
        module = kernel_module(env.sim.source, cpu=False)  # the source the env built, compiled for CUDA
        t0 = time.perf_counter()
        wp.compile_aot_module(module, arch=args.arch, use_ptx=False, module_dir=None)
        print(json.dumps({"env": name, "module": module.__name__, "compile_s": time.perf_counter() - t0}), flush=True)


if __name__ == "__main__":
    main()

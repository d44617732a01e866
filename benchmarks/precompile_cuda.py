"""Compile the fused solver's CUDA kernels ahead of time into a Warp kernel cache (no GPU needed);
with ``--envs``, also the locomotion envs' own module (observation and start-state kernels).

    python benchmarks/precompile_cuda.py --envs ant humanoid hopper cheetah --arch 90 --cache .warp-cache
    python benchmarks/precompile_cuda.py --envs ant humanoid --fast-math on --cache .warp-cache-fm
    python benchmarks/precompile_cuda.py --table --envs --cache .warp-cache   # the table solver's one module
    python benchmarks/precompile_cuda.py --levels --envs --cache .warp-cache  # the level solver's one module
    python benchmarks/precompile_cuda.py --levels --envs --block-dims 32 64 0 --cache .warp-cache  # per block size
    python benchmarks/precompile_cuda.py --envs ant humanoid --fused-levels --no-fused --cache .warp-cache
    python benchmarks/precompile_cuda.py --envs humanoid --fused-levels --down levels leaves --per-segment --no-fused
    python benchmarks/precompile_cuda.py --envs humanoid --fused-levels --no-fused --down levels leaves --fast-math on

On a GPU machine, ``export WARP_CACHE_PATH=$PWD/.warp-cache`` then finds the generated modules
compiled (an sm_90 cubin each) instead of spending minutes in NVRTC on the first step. The module
names and hashes are those :class:`~torchrl_shac.envs.fused.FusedArticulatedSim` builds on CUDA,
so the same code, Warp version and options must be used on both machines.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import time


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="*", default=["ant", "humanoid"])
    p.add_argument("--table", action="store_true",
                   help="also compile the table-driven solver's module (solver='table'; one for every robot)")
    p.add_argument("--levels", action="store_true",
                   help="also compile the level-parallel solver's module (solver='levels'; one for every robot)")
    p.add_argument("--fused-levels", action="store_true",
                   help="also compile the envs' generated level kernels (solver='fused_levels'; with shared code, "
                        "and for --per-segment also without)")
    p.add_argument("--no-fused", action="store_true", help="skip the envs' fused kernels")
    p.add_argument("--per-segment", nargs="*", default=["ant"],
                   help="with --fused-levels: the envs also compiled with a code path per segment "
                        "(shared_code=False; the Humanoid's took over 30 min of NVRTC on a 2-core CPU, so by "
                        "default only the Ant's, as gpu_suite.sh fused_levels measures it)")
    p.add_argument("--down", nargs="+", choices=["levels", "leaves"], default=["levels"],
                   help="with --fused-levels: the down launches (solver_options 'down'; a module each)")
    p.add_argument("--arch", type=int, default=90)
    p.add_argument("--cache", default=".warp-cache", help="Warp kernel cache directory to compile into")
    p.add_argument("--block-dims", nargs="+", type=int, default=[0],
                   help="CUDA block sizes to compile for (0: the solver's default, 256, or 8 for the "
                        "level solvers; a module per size)")
    p.add_argument("--fast-math", choices=["off", "on", "both"], default="off",
                   help="compile the default build, the --use_fast_math build "
                        "(solver_options={'fast_math': True}), or both (fused and --fused-levels modules)")
    args = p.parse_args(argv)
    os.environ["WARP_CACHE_PATH"] = os.path.abspath(args.cache)  # read when Warp initialises, below
    import warp as wp

    import torchrl_shac.envs.levels as levels
    import torchrl_shac.envs.table as table
    from torchrl_shac.envs import make_env
    from torchrl_shac.envs.fused import kernel_module

    def compile_module(module, **info) -> None:
        """Compile ``module`` to a cubin in the cache and print a JSON line: ``info``, its name, the seconds."""
        t0 = time.perf_counter()
        wp.compile_aot_module(module, arch=args.arch, use_ptx=False, module_dir=None)
        print(json.dumps({**info, "module": module.__name__, "compile_s": time.perf_counter() - t0}), flush=True)

    # the table-driven and level-parallel solvers: one module each, for every robot
    # (a module per block size: Warp hashes a launch's block_dim into the module it loads)
    for module in [m for m, on in ((table, args.table), (levels, args.levels)) if on]:
        default = levels.LevelArticulatedSim.DEFAULT_BLOCK_DIM if module is levels else 256
        for block_dim in args.block_dims:
            wp.set_module_options({"block_dim": block_dim or default}, module=module)
            compile_module(module, block_dim=block_dim or default)

    if args.envs:  # the locomotion envs' own kernels (observation, start state), one module for every robot
        import torchrl_shac.envs.locomotion as locomotion

        compile_module(locomotion)

    fast = {"off": [False], "on": [True], "both": [False, True]}[args.fast_math]
    if args.fused_levels:  # a module per robot (and block size), like the fused kernels
        from torchrl_shac.envs.fused_levels import FusedLevelSim

        layouts = [(n, True) for n in args.envs] + [(n, False) for n in args.envs if n in args.per_segment]
        for (name, shared), down in itertools.product(layouts, args.down):
            env = make_env(name, num_envs=1, seed=0, solver="fused_levels",
                           solver_options={"shared_code": shared, "down": down})
            for block_dim, fast_math in itertools.product(args.block_dims, fast):
                bd = block_dim or FusedLevelSim.DEFAULT_BLOCK_DIM
                compile_module(kernel_module(env.sim.source, cpu=False, block_dim=bd, fast_math=fast_math),
                               env=name, solver="fused_levels", shared_code=shared, down=down, block_dim=bd,
                               fast_math=fast_math)

    for name in [] if args.no_fused else args.envs:
        env = make_env(name, num_envs=1, seed=0, solver="fused")
        for block_dim in args.block_dims:
            for fast_math in fast:
                # the source the env built, compiled for CUDA
                module = kernel_module(env.sim.source, cpu=False, block_dim=block_dim or None, fast_math=fast_math)
                compile_module(module, env=name, block_dim=block_dim or 256, fast_math=fast_math)


if __name__ == "__main__":
    main()

"""Registers, per-thread local memory (stack frame, spills) and code size of the solvers' CUDA kernels.

    python benchmarks/kernel_resources.py --envs ant humanoid [--fast-math] [--out resources.json]
    python benchmarks/kernel_resources.py --envs ant humanoid --solver fused_levels  # the generated level kernels
    python benchmarks/kernel_resources.py --solver levels                            # one module for every robot

No GPU needed: Warp's NVRTC writes the generated module's PTX for sm_``--arch``, and the CUDA
toolkit's ``ptxas -v`` (``--ptxas``, default ``ptxas`` on ``PATH``) reports each kernel's
registers, stack frame and spill bytes; the size of each kernel's machine code (SASS) is read
from the cubin that ``ptxas`` writes (``readelf -S``: the kernel's ``.text`` section). Nsight
Compute shows the fused kernel waiting mostly on instruction fetch (docs/solvers.md, *Profile*),
so the code size is a GPU-free proxy for that wait. The fused kernel runs one thread per world, so its stack
frame times the threads resident on one streaming multiprocessor (the CUDA block size at a few
worlds) is what must fit in that SM's L1 cache for the spills not to go to L2; this is the number
that ``FusedArticulatedSim``'s ``block_dim`` trades against (``env_throughput.py --block-dims``).

Warp's NVRTC can be newer than the installed ``ptxas``: the PTX ``.version`` line is then lowered
to ``--ptx-version`` (ptxas rejects the module if it uses anything newer) and the trailing NUL that
NVRTC leaves in the file is dropped.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import tempfile
import time
from pathlib import Path

_ENTRY = re.compile(r"Compiling entry function '(\w+)'")
_PROPS = re.compile(r"Function properties for (\w+)")
_FRAME = re.compile(r"(\d+) bytes stack frame, (\d+) bytes spill stores, (\d+) bytes spill loads")
_USED = re.compile(r"Used (\d+) registers")


def parse_ptxas(text: str) -> list[dict]:
    """One dict per entry function of ``ptxas -v`` output: registers, stack frame and spill bytes
    of the entry function itself (the properties of the functions it calls are skipped)."""
    rows: list[dict] = []
    current: dict | None = None
    props_of = None
    for line in text.splitlines():
        if m := _ENTRY.search(line):
            current = {"kernel": m.group(1)}
            rows.append(current)
        elif m := _PROPS.search(line):
            props_of = m.group(1)
        elif current is not None and props_of == current["kernel"] and (m := _FRAME.search(line)):
            current.update(stack_frame_bytes=int(m.group(1)), spill_store_bytes=int(m.group(2)),
                           spill_load_bytes=int(m.group(3)))
        elif current is not None and (m := _USED.search(line)):
            current["registers"] = int(m.group(1))
            current = None
    return rows


_TEXT = re.compile(r"\.text\.(\w+)\s+PROGBITS\s+\S+\s+\S+\s+([0-9a-fA-F]+)")


def code_sizes(readelf_sections: str) -> dict[str, int]:
    """Bytes of machine code per kernel, from ``readelf -S -W`` of a cubin (``.text.<kernel>``)."""
    return {m.group(1): int(m.group(2), 16) for m in _TEXT.finditer(readelf_sections)}


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=["ant", "humanoid"])
    p.add_argument("--arch", type=int, default=90)
    p.add_argument("--fast-math", action="store_true",
                   help="the --use_fast_math build (solver_options; fused, fused_levels)")
    p.add_argument("--solver", choices=["fused", "table", "levels", "fused_levels"], default="fused",
                   help="fused, fused_levels: the env's generated module; table, levels: the table-driven or "
                        "level-parallel module (one for every env; levels at its default 8 threads per block)")
    p.add_argument("--down", choices=["levels", "leaves"], default="levels",
                   help="with --solver fused_levels: the down launches (solver_options 'down')")
    p.add_argument("--no-shared-code", action="store_true",
                   help="with --solver fused_levels: a code path per segment (solver_options shared_code=False)")
    p.add_argument("--ptxas", default="ptxas")
    p.add_argument("--ptx-version", default="9.0", help="PTX ISA version the installed ptxas accepts")
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    cache = tempfile.mkdtemp(prefix="kernel_resources_")
    os.environ["WARP_CACHE_PATH"] = cache  # read when Warp initialises, below
    import warp as wp

    from torchrl_shac.envs import make_env
    from torchrl_shac.envs.fused import kernel_module

    rows = []
    # the table and level solvers' modules are one for every robot: compiled once, their rows labelled "all"
    shared = args.solver in ("table", "levels")
    for name in ["all"] if shared else args.envs:
        if args.solver == "table":
            import torchrl_shac.envs.table as module
        elif args.solver == "levels":
            import torchrl_shac.envs.levels as module

            wp.set_module_options({"block_dim": module.LevelArticulatedSim.DEFAULT_BLOCK_DIM}, module=module)
        elif args.solver == "fused_levels":
            from torchrl_shac.envs.fused_levels import FusedLevelSim

            env = make_env(name, num_envs=1, seed=0, solver="fused_levels",
                           solver_options={"shared_code": not args.no_shared_code, "down": args.down})
            module = kernel_module(env.sim.source, cpu=False, block_dim=FusedLevelSim.DEFAULT_BLOCK_DIM,
                                   fast_math=args.fast_math)
        else:
            env = make_env(name, num_envs=1, seed=0, solver="fused")
            module = kernel_module(env.sim.source, cpu=False, fast_math=args.fast_math)
        t0 = time.perf_counter()
        wp.compile_aot_module(module, arch=args.arch, use_ptx=True, module_dir=None)
        compile_s = time.perf_counter() - t0
        ptx = next(Path(cache).rglob(f"*{module.__name__}*.ptx"))
        text = ptx.read_bytes().replace(b"\0", b"").decode()
        text = re.sub(r"^\.version \d+\.\d+", f".version {args.ptx_version}", text, count=1, flags=re.M)
        fixed = Path(cache) / f"{name}.ptx"
        fixed.write_text(text)
        cubin = Path(cache) / f"{name}.cubin"
        out = subprocess.run([args.ptxas, f"-arch=sm_{args.arch}", "-v", str(fixed), "-o", str(cubin)],
                             capture_output=True, text=True, check=True)
        sizes = code_sizes(subprocess.run(["readelf", "-S", "-W", str(cubin)], capture_output=True, text=True,
                                          check=True).stdout)  # fmt: skip
        for r in parse_ptxas(out.stderr + out.stdout):
            r["sass_bytes"] = sizes.get(r["kernel"])
            r.update(env=name, solver=args.solver, fast_math=args.fast_math, module=module.__name__,
                     shared_code=(not args.no_shared_code) if args.solver == "fused_levels" else None,
                     down=args.down if args.solver == "fused_levels" else None,
                     nvrtc_s=round(compile_s, 1))
            rows.append(r)
            print(json.dumps(r), flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps({"arch": args.arch, "rows": rows}, indent=1))
    return rows


if __name__ == "__main__":
    main()

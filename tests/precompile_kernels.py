"""Compile the suite's Warp kernels into the kernel caches ahead of the tests (CPU).

``python tests/precompile_kernels.py [--nice] JOB [JOB ...]`` builds, for each job, what the
tests build and launches it once, so that Warp compiles the modules (forward and adjoint) into its
kernel cache (``WARP_CACHE_PATH``, default ``~/.cache/warp``) and the fused solver writes its
generated sources to ``$TORCHRL_SHAC_CACHE/kernels``. A later process that builds the same thing
then loads the binaries (Warp: "(cached)") instead of compiling them. ``tests/conftest.py`` runs
it in two background processes at a low CPU priority during a full test run, while the tests
that need no robot run (on a 2-core CI machine the first compile of the suite's kernels is about
250 s of one core, most of the cold run's extra time over a warm one).

Nothing here is asserted: a job that fails only leaves its kernels to be compiled by the tests that
need them (the caches are keyed by the kernels' source, so a wrong guess costs time, never results).

Jobs: ``cartpole`` (its env's kernels), ``ant``, ``humanoid``, ``hopper``, ``cheetah`` (the fused
solver's kernel of each robot); ``newton`` (Newton's Featherstone path and its forward kinematics, as
``solver="newton"`` and the Newton reference in ``test_fused_solver.py`` use them); ``fused_solver``
(the solver pairs of ``test_fused_solver.py::test_same_equations_as_newton_per_substep``, built by
that file's own ``_pair``); ``fused_levels_ant``, ``fused_levels_humanoid``, ``fused_levels_planar``
(the generated level kernels of ``tests/test_fused_levels.py``, the Ant's also with explicit contact
and without shared code; Hopper and Cheetah); ``table`` (the table-driven solver's module, the same for every
robot); ``docs_pendulum`` (the custom env of ``docs/tutorials``, which the
Sphinx doctest build compiles).
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROBOTS = ("ant", "humanoid", "hopper", "cheetah")
JOBS = ("cartpole", *ROBOTS, "newton", "fused_solver", "fused_levels_ant", "fused_levels_humanoid",
        "fused_levels_planar", "table", "docs_pendulum")


def _step(env):
    import torch

    td = env.reset()
    td["action"] = torch.zeros(env.num_envs, env.action_dim)
    return env.step(td)


def run(job: str) -> None:
    if str(HERE) not in sys.path:
        sys.path.insert(0, str(HERE))
    from fd_helpers import make_test_env

    if job == "cartpole":
        from torchrl_shac.envs import make_env

        _step(make_env("cartpole_swingup", num_envs=1, seed=0))
    elif job in ROBOTS:  # the fused kernel of the robot (the CPU default is the table solver: job "table")
        _step(make_test_env(job, num_envs=1, solver="fused"))
    elif job == "newton":
        env = make_test_env("ant", num_envs=1, solver="newton")
        out = _step(env)["next"]
        env.contact_forces(out["state"], out["params"])
    elif job == "fused_solver":
        import test_fused_solver as t
        import torch

        test = t.test_same_equations_as_newton_per_substep
        cases = next(m.args[1] for m in test.pytestmark if m.name == "parametrize")
        for name, implicit in cases:
            env = make_test_env(name, num_envs=1, solver="fused")
            td = env.reset()
            q, qd = td["state", "joint_q"], td["state", "joint_qd"]
            params = {k: td["params", k] for k in env.param_keys}
            actions = torch.zeros(1, 1, env.action_dim)
            newton_sim, fused_sim = t._pair(env, implicit)
            t._run(newton_sim, actions, q, qd, params)
            if fused_sim.source != env.sim.source:  # else the env's own kernel: the robot's job compiles it
                t._run(fused_sim, actions, q, qd, params)
    elif job == "fused_levels_ant":  # the generated level kernels, as tests/test_fused_levels.py builds them
        for kw in ({}, {"implicit_contact": False}, {"solver_options": {"shared_code": False}}):
            _step(make_test_env("ant", num_envs=1, solver="fused_levels", **kw))
    elif job == "fused_levels_humanoid":
        _step(make_test_env("humanoid", num_envs=1, solver="fused_levels"))
    elif job == "fused_levels_planar":
        for name in ("hopper", "cheetah"):
            _step(make_test_env(name, num_envs=1, solver="fused_levels"))
    elif job == "table":  # the table-driven solver's one module (every robot shares it)
        _step(make_test_env("ant", num_envs=1, solver="table"))
    elif job == "docs_pendulum":
        sys.path.insert(0, str(HERE.parent / "docs" / "tutorials"))
        import damped_pendulum  # noqa: F401  (registers "damped_pendulum")

        from torchrl_shac.envs import make_env

        _step(make_env("damped_pendulum", num_envs=1, seed=0))
    else:
        raise SystemExit(f"unknown job {job!r}; jobs: {', '.join(JOBS)}")


def main(argv: list[str]) -> int:
    if argv[:1] == ["--nice"]:  # a low CPU priority: leave the cores to the tests that run meanwhile
        argv = argv[1:]
        if hasattr(os, "nice"):
            os.nice(10)
    failed = []
    for job in argv:
        t = time.perf_counter()
        try:
            run(job)
        except Exception as err:  # the tests compile what this could not
            failed.append(job)
            print(f"{job}: failed ({type(err).__name__}: {err})", flush=True)
        else:
            print(f"{job}: {time.perf_counter() - t:.1f} s", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

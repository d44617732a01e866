"""Test-session setup (CPU): one torch thread, and the Warp kernels compiled in the background.

One thread: ``OMP_NUM_THREADS=1`` (unless set) for this process and the Pythons the tests start
(example scripts, ``reproduce_paper.py --jobs 2``, the Sphinx builds). The tests' tensors are tiny;
on a 2-core machine two torch threads per process gain nothing, and as soon as another process
wants a core (a second training job, a kernel compile) they stall each other: the epochs of
``benchmarks/shac_epoch_time.py`` ran ~10x slower with one core busy elsewhere.

Kernels in the background: the suite's first compile of its Warp kernels (the fused solver's
kernel per robot, Newton's Featherstone path, ...) is about 250 s of one core on a 2-core CI
machine, one module at a time, in the tests that first need them. In a full run (``pytest`` with
no paths, or with ``tests``, as CI runs it) this starts ``tests/precompile_kernels.py`` in two
processes at a low CPU priority (nice 10) when the session starts, and runs the test modules that
build the articulated robots (:data:`ROBOT_MODULES`) after the others (Cartpole and the rest, a
few minutes of mostly one core): the kernels compile on the core those tests leave idle, and the
robot tests, which wait for the workers before the first of them, load the binaries from the
caches. Nothing else changes: the caches are keyed by the kernels' source, so a kernel the
workers did not build (or built differently) is compiled by its test as before.
``TORCHRL_SHAC_TEST_PRECOMPILE=0`` turns this off (default order, no workers); ``=1`` turns it on
for any selection. A worker that fails is named in the terminal summary, with its log.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
os.environ.setdefault("OMP_NUM_THREADS", "1")

#: the test modules that build the articulated robots (table, fused or Newton kernels): run last in a
#: full run, after the workers' kernels. A module missing here still passes, compiling for itself.
ROBOT_MODULES = frozenset({"test_actor_window.py", "test_ant_humanoid.py", "test_benchmarks.py", "test_env_core.py",
                           "test_fused_levels.py", "test_fused_solver.py", "test_gpu.py", "test_hopper_cheetah.py",
                           "test_table_solver.py"})
#: two workers' jobs, of about equal work (first compiles on a 2-core machine: the table solver,
#: the robots' CPU default, ~20 s; the docs' pendulum ~5 s, the Newton path ~50 s and the
#: fused-solver test variants ~45 s, which need it, the generated level kernels' Ant variants ~45 s
#: and planar robots ~30 s;
#: Cartpole ~5 s, Humanoid ~65, Ant ~27, Cheetah ~16, Hopper ~9, the Humanoid's level kernels ~45 s),
#: what the early tests need first
WORKERS = (("table", "docs_pendulum", "newton", "fused_solver", "fused_levels_ant", "fused_levels_planar"),
           ("cartpole", "humanoid", "ant", "cheetah", "hopper", "fused_levels_humanoid"))

_workers: list[dict] = []
_logs: list[Path] = []
_waited: list[bool] = []


def _precompile_wanted(config: pytest.Config) -> bool:
    flag = os.environ.get("TORCHRL_SHAC_TEST_PRECOMPILE", "")
    if flag in ("0", "1"):
        return flag == "1"
    if config.option.collectonly or hasattr(config, "workerinput") or (os.cpu_count() or 1) < 2:
        return False
    if config.args_source == pytest.Config.ArgsSource.TESTPATHS:
        return True
    return any(Path(a.split("::")[0]).resolve() in (HERE, HERE.parent) for a in config.args)


def pytest_configure(config: pytest.Config) -> None:
    import torch

    torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))
    if not _precompile_wanted(config):
        return
    logs = Path(tempfile.mkdtemp(prefix="torchrl_shac_precompile_"))
    _logs.append(logs)
    for i, jobs in enumerate(WORKERS):
        log = logs / f"worker{i}.log"
        with open(log, "w") as f:
            proc = subprocess.Popen([sys.executable, str(HERE / "precompile_kernels.py"), "--nice", *jobs],
                                    stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=HERE.parent)
        _workers.append({"proc": proc, "jobs": jobs, "log": log})


def pytest_collection_modifyitems(session, config, items) -> None:
    if _workers:  # the robot modules last, each module's tests in their order
        items.sort(key=lambda item: item.path.name in ROBOT_MODULES)


def pytest_runtest_setup(item) -> None:
    if _workers and item.path.name in ROBOT_MODULES and not _waited:
        _waited.append(True)
        for w in _workers:  # nothing else of ours runs now: normal priority, where allowed (it needs privileges)
            try:
                os.setpriority(os.PRIO_PROCESS, w["proc"].pid, 0)
            except (AttributeError, OSError):
                pass
        for w in _workers:
            try:
                w["proc"].wait(timeout=600)
            except subprocess.TimeoutExpired:  # then the tests compile what is missing
                pass


def pytest_terminal_summary(terminalreporter) -> None:
    for w in _workers:
        rc = w["proc"].poll()
        if rc not in (0, None):
            terminalreporter.write_line(f"precompile_kernels.py {' '.join(w['jobs'])} exited with {rc} (the tests "
                                        f"compiled those kernels themselves); log: {w['log']}")


def pytest_unconfigure(config: pytest.Config) -> None:
    for w in _workers:
        proc = w["proc"]
        if proc.poll() is None:  # a selection that ended first: stop it (SIGINT lets Warp remove its build dir)
            w["stopped"] = True
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    if all(w["proc"].returncode == 0 or w.get("stopped") for w in _workers):
        for logs in _logs:
            shutil.rmtree(logs, ignore_errors=True)
    _workers.clear()
    _waited.clear()

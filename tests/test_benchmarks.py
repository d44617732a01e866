"""The benchmark scripts run (tiny sizes, CPU): GPU time is too scarce to find a broken script there."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"bench_{name}", BENCH / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_env_throughput(tmp_path):
    out = tmp_path / "tp.json"
    rows = _load("env_throughput").main(["--envs", "cartpole_swingup", "ant", "--solvers", "fused", "--num-envs", "2",
                                         "--horizon", "2", "--repeats", "1", "--out", str(out)])
    assert [r["env"] for r in rows] == ["cartpole_swingup", "ant"]
    assert all(r["raw_fwd_bwd"] > 0 and r["torchrl_fwd_bwd"] > 0 for r in rows)
    assert len(json.loads(out.read_text())["rows"]) == 2
    raw = _load("env_throughput").main(["--envs", "ant", "--solvers", "fused", "--num-envs", "2", "--horizon", "2",
                                        "--repeats", "1", "--block-dims", "32", "--raw-only", "--fast-math"])
    assert [r.get("fast_math", False) for r in raw] == [False, True]
    assert raw[0]["block_dim"] == 32 and "torchrl_fwd" not in raw[0]


def test_solver_agreement():
    (row,) = _load("solver_agreement").main(["--envs", "hopper", "--solvers", "fused", "table", "--num-envs", "2",
                                             "--steps", "2"])
    assert row["env"] == "hopper" and row["solvers"] == ["fused", "table"]
    assert row["q"] < 1e-5 and row["qd"] < 1e-4  # the same model: float32 rounding
    assert set(row["grads"]) >= {"action", "joint_q0", "contact_ke"} and max(row["grads"].values()) < 1e-3


def test_shac_epoch_time(tmp_path, capsys):
    script = _load("shac_epoch_time")
    with pytest.raises(SystemExit):  # LookSAM ascends every 5th update: another count mis-weights it
        script.main(["--envs", "cartpole_swingup", "--epochs", "4"])
    assert "--epochs must be a positive multiple of LookSAM's k = 5" in capsys.readouterr().err
    rows = script.main(["--envs", "cartpole_swingup", "--epochs", "5", "--num-envs", "4",
                        "--out", str(tmp_path / "e.json")])
    assert [r["algorithm"] for r in rows] == ["SHAC", "SHAC-ASAM", "LookSAM-ASAM (k=5)"]
    assert rows[0]["ratio_to_shac"] == 1.0 and all(len(r["epoch_times_s"]) == 5 for r in rows)
    assert not any(r["window_captured"] for r in rows)  # eager on the CPU


def test_profile_epoch(tmp_path):
    result = _load("profile_epoch").main(["--env", "cartpole_swingup", "--optimizer", "asam", "--epochs", "1",
                                          "--num-envs", "4", "--out", str(tmp_path / "p.json")])
    assert set(result["phases_s"]) == {"actor_update", "fit_critic", "other"}
    assert result["top_cpu"] and result["epoch_s"] > 0


def test_first_step_time():
    rows = _load("first_step_time").main(["--envs", "cartpole_swingup", "--num-envs", "2"])
    assert rows[0]["first_step_s"] > 0


def test_graph_capture_needs_cuda():
    with pytest.raises(SystemExit, match="needs a CUDA device"):
        _load("graph_capture").main(["--device", "cpu"])


def test_graph_capture_actor_window_row_on_the_cpu():
    """The ``actor_window`` row's two windows start from one random state: on the CPU (no graph)
    their gradients are equal."""
    import argparse

    from torchrl_shac.envs import make_env

    gc = _load("graph_capture")
    env = make_env("cartpole_swingup", num_envs=2, seed=0, episode_length=3)
    actor, loss = gc.shac_parts(env, hidden=(16,))
    args = argparse.Namespace(num_envs=2, horizon=4, repeats=1, device="cpu")
    row = gc.actor_window_row("cartpole_swingup", env, actor, loss, env.reset(), args)
    assert row["captured"] is False and row["grad_max_abs_diff"] == 0.0 and row["grad_max_abs"] > 0


def test_graph_capture_shac_window_runs_eagerly():
    """The SHAC window the script captures on a GPU, run eagerly on the CPU: its actor gradient is
    finite and not zero, and equals env.rollout's (deterministic actions, no episode end)."""
    import torch
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from torchrl_shac.envs import make_env

    gc = _load("graph_capture")
    env = make_env("ant", num_envs=2, seed=0, early_termination=False, episode_length=10**6)
    actor, loss = gc.shac_parts(env, hidden=(16,))
    start = env.reset()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        mine = torch.autograd.grad(gc.shac_window(env, actor, loss, start, 3), list(actor.parameters()),
                                   allow_unused=True)
        ref = env.rollout(3, actor, tensordict=start.clone(False), auto_reset=False, break_when_any_done=False)
        theirs = torch.autograd.grad(loss.loss_actor(ref), list(actor.parameters()), allow_unused=True)
    assert any(g is not None and g.abs().sum() > 0 for g in mine)
    for a, b in zip(mine, theirs, strict=True):
        assert (a is None) == (b is None)
        if a is not None:
            assert torch.isfinite(a).all()
            torch.testing.assert_close(a, b)


def test_kernel_resources_parses_ptxas_output():
    # ptxas 13.0 -v on the fused Ant module (sm_90), shortened; the called function's properties
    # after an entry's own are not the entry's
    text = """ptxas info    : 178 bytes gmem
ptxas info    : Compiling entry function 'control_step_kernel_0cb3a6ff_cuda_kernel_backward' for 'sm_90'
ptxas info    : Function properties for control_step_kernel_0cb3a6ff_cuda_kernel_backward
    8600 bytes stack frame, 16608 bytes spill stores, 22980 bytes spill loads
ptxas info    : Used 255 registers, used 0 barriers, 8600 bytes cumulative stack size, 1024 bytes smem
ptxas info    : Function properties for _Z8callee
    0 bytes stack frame, 0 bytes spill stores, 0 bytes spill loads
ptxas info    : Compile time = 26308.906 ms
ptxas info    : Compiling entry function 'control_step_kernel_0cb3a6ff_cuda_kernel_forward' for 'sm_90'
ptxas info    : Function properties for control_step_kernel_0cb3a6ff_cuda_kernel_forward
    1584 bytes stack frame, 2656 bytes spill stores, 2976 bytes spill loads
ptxas info    : Used 255 registers, used 0 barriers, 1584 bytes cumulative stack size, 1024 bytes smem
"""
    rows = _load("kernel_resources").parse_ptxas(text)
    assert rows == [
        {"kernel": "control_step_kernel_0cb3a6ff_cuda_kernel_backward", "stack_frame_bytes": 8600,
         "spill_store_bytes": 16608, "spill_load_bytes": 22980, "registers": 255},
        {"kernel": "control_step_kernel_0cb3a6ff_cuda_kernel_forward", "stack_frame_bytes": 1584,
         "spill_store_bytes": 2656, "spill_load_bytes": 2976, "registers": 255},
    ]


def test_kernel_resources_reads_machine_code_sizes_from_readelf():
    # readelf -S -W of the fused Ant module's sm_90 cubin, shortened: the kernels' .text sections
    text = """  [Nr] Name              Type            Address          Off    Size   ES Flg Lk Inf Al
  [ 4] .nv.info.control_step_kernel_0cb3a6ff_cuda_kernel_forward CUDA_INFO 0000000000000000 000300 000070 00 0 3 4
  [ 9] .text.control_step_kernel_0cb3a6ff_cuda_kernel_backward PROGBITS 0000000000000000 03a100 0cc780 00  AX  3 0 128
  [10] .text.control_step_kernel_0cb3a6ff_cuda_kernel_forward PROGBITS 0000000000000000 000a00 039680 00  AX  3 0 128
"""
    assert _load("kernel_resources").code_sizes(text) == {
        "control_step_kernel_0cb3a6ff_cuda_kernel_backward": 837504,
        "control_step_kernel_0cb3a6ff_cuda_kernel_forward": 235136,
    }


def _help_text(script: Path) -> str:
    """``python SCRIPT --help``'s output, run in this process (``runpy``, as ``__main__``, with the
    script's ``sys.argv``): the same top-level code and argument parser as the command, without a new
    interpreter importing torch and the package again for each of the ten scripts (~4 s each on a
    2-core machine). ``sys.argv``, ``sys.path`` and the scripts' own sibling modules in
    ``sys.modules`` (``train_shac_asam.py`` puts ``examples/`` on the path and imports
    ``train_shac``) are put back afterwards; the package modules a script imports stay loaded."""
    import contextlib
    import io
    import runpy
    import sys

    path, modules, argv = list(sys.path), set(sys.modules), sys.argv
    out = io.StringIO()
    try:
        sys.argv = [str(script), "--help"]
        with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as exit_info:
            runpy.run_path(str(script), run_name="__main__")
        assert exit_info.value.code in (0, None), f"{script.name} --help exited with {exit_info.value.code}"
    finally:
        sys.argv, sys.path[:] = argv, path
        for name in set(sys.modules) - modules:
            file = getattr(sys.modules[name], "__file__", None) or ""
            if Path(file).resolve().parent == script.parent:
                del sys.modules[name]
    return out.getvalue()


def test_gpu_suite_calls_existing_scripts_with_existing_flags():
    """Every ``python benchmarks/X.py`` / ``examples/X.py`` line of gpu_suite.sh names a script that exists
    and flags its ``--help`` lists, and the script (and stage_device.sh) parses (``bash -n``)."""
    import re
    import subprocess

    root = BENCH.parent
    suite = (BENCH / "gpu_suite.sh").read_text()
    subprocess.run(["bash", "-n", str(BENCH / "gpu_suite.sh")], check=True)
    subprocess.run(["bash", "-n", str(BENCH / "stage_device.sh")], check=True)
    joined = suite.replace("\\\n", " ")
    calls = re.findall(r"python ((?:benchmarks|examples)/\w+\.py)([^;&|>\n]*)", joined)
    # the train step builds its command lines from `common` and a per-algorithm `cmd`
    common = re.search(r'common="([^"]*)"', joined).group(1)
    calls += [(script, f"{args} {common}") for script, args in re.findall(
        r'cmd="((?:benchmarks|examples)/\w+\.py)([^"]*)"', joined)]
    assert len(calls) >= 12
    helps: dict[str, str] = {}
    for script, args in calls:
        assert (root / script).is_file(), script
        if script not in helps:
            helps[script] = _help_text(root / script)
        for flag in re.findall(r"(--[a-z][a-z-]*)", args):
            assert flag in helps[script], f"{script} has no {flag}"


def test_op_count(tmp_path):
    result = _load("op_count").main(["--env", "cartpole_swingup", "--num-envs", "4", "--out", str(tmp_path / "o.json")])
    assert result["window"]["total"] > result["value_targets"]["total"] > 0 and result["critic_fit"]["total"] > 0
    assert result["meta"]["minibatch_steps"] == 64 and "view" not in result["window"]["ops"]
    assert any(site.startswith("torchrl_shac/") for site in result["window"]["sites"])
    assert json.loads((tmp_path / "o.json").read_text())["window"]["total"] == result["window"]["total"]

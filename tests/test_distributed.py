"""Data-parallel SHAC-ASAM on CPU with the gloo backend and two processes."""

from __future__ import annotations

import json
import os
import socket
import sys
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp
from subprocesses import run_ok

ROOT = Path(__file__).resolve().parents[1]
PER_RANK = 4
MASSES = torch.linspace(5.0, 15.0, 2 * PER_RANK)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _config(out: str, num_envs: int):
    from torchrl_shac.trainers import SHACConfig

    # deterministic worlds that differ by pole mass; negligible exploration noise, one critic
    # minibatch: then 2 ranks x 4 worlds must equal 1 process x 8 worlds up to float rounding
    return SHACConfig.for_env(
        "cartpole_swingup", num_envs=num_envs, horizon=8, epochs=3, critic_iterations=2, critic_minibatches=1,
        eval_envs=2, init_log_std=-30.0, optimizer="asam", rho=0.2, logger="none", progress_bar=False,
        out_dir=out, eval_interval=0, env_kwargs={"stochastic_init": False},
    )


def _run(out: str, rank: int, world: int) -> dict[str, torch.Tensor]:
    from torchrl_shac.envs import make_env
    from torchrl_shac.trainers import SHACTrainer

    cfg = _config(out, PER_RANK * (2 // world))
    env = make_env("cartpole_swingup", num_envs=cfg.num_envs, seed=0, stochastic_init=False)
    lo = rank * cfg.num_envs
    env.set_physics_params(pole_mass=MASSES[lo:lo + cfg.num_envs])
    trainer = SHACTrainer(cfg, env=env)
    trainer.train()
    return {k: v.detach().clone() for k, v in trainer.actor.state_dict().items()}


def _worker(rank: int, world: int, port: int, out: str, result_dir: str) -> None:
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank), MASTER_ADDR="127.0.0.1",
                      MASTER_PORT=str(port))
    torch.set_num_threads(1)
    params = _run(out, rank, world)
    torch.save(params, os.path.join(result_dir, f"rank{rank}.pt"))
    torch.distributed.destroy_process_group()


def test_two_ranks_equal_each_other_and_one_process_with_all_worlds(tmp_path):
    mp.spawn(_worker, args=(2, _free_port(), str(tmp_path / "ddp"), str(tmp_path)), nprocs=2, join=True)
    r0 = torch.load(tmp_path / "rank0.pt")
    r1 = torch.load(tmp_path / "rank1.pt")
    for k in r0:
        assert torch.equal(r0[k], r1[k]), f"{k} differs between ranks"
    single = _run(str(tmp_path / "single"), rank=0, world=1)
    for k in r0:
        torch.testing.assert_close(r0[k], single[k], rtol=1e-4, atol=1e-4, msg=f"{k}: DDP != single process")
    summary = json.loads((tmp_path / "ddp" / "summary.json").read_text())
    assert summary["world_size"] == 2 and summary["env_steps"] == 3 * 8 * 2 * PER_RANK
    assert not (tmp_path / "single" / "ddp").exists()


def _torchrun(args: list[str], env: dict[str, str]) -> None:
    """Run ``torchrun --standalone`` (its rendezvous picks a free port) and show both ranks' output on failure."""
    run_ok([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2", *args], cwd=ROOT,
           env=env, timeout=600)


@pytest.mark.timeout(900)
def test_torchrun_example_runs_and_resumes(tmp_path):
    out = tmp_path / "run"
    base = [str(ROOT / "examples" / "train_shac_asam.py"), "--num-envs", "4", "--horizon", "4",
            "--critic-minibatches", "2", "--critic-iterations", "1", "--eval-envs", "2", "--device", "cpu",
            "--out", str(out), "--progress-bar", "false", "--checkpoint-interval", "1"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    _torchrun([*base, "--epochs", "2"], env)
    first = json.loads((out / "summary.json").read_text())
    assert first["world_size"] == 2 and first["epochs"] == 2
    _torchrun([*base, "--epochs", "3"], env)
    second = json.loads((out / "summary.json").read_text())
    assert second["epochs"] == 3 and second["env_steps"] == 3 * 4 * 4 * 2

if __name__ == "__main__":
    pytest.main([__file__, "-q"])

"""CUDA tests (skipped without a GPU): the env, its gradients and a trainer epoch on the device."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import check_env_specs, step_mdp

from torchrl_shac.envs import list_envs, make_env

pytestmark = [pytest.mark.gpu, pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")]


@pytest.mark.parametrize("name", [n for n in ["cartpole_swingup", "ant", "humanoid"] if n in list_envs()])
def test_cuda_matches_cpu_forward_and_gradient(name):
    # the same start state on both devices (CPU and CUDA generators draw different numbers)
    start = make_env(name, num_envs=4, device="cpu", seed=0).reset()

    def run(device):
        env = make_env(name, num_envs=4, device=device, seed=0)
        td = start.clone().to(device)
        a = torch.full((4, env.action_dim), 0.3, device=device, requires_grad=True)
        total = 0.0
        for t in range(4):
            td["action"] = a if t == 0 else torch.zeros_like(a)
            td = env.step(td)
            total = total + td["next", "reward"].sum()
            td = step_mdp(td)
        (g,) = torch.autograd.grad(total, a)
        return total.detach().cpu(), g.cpu()

    r_cpu, g_cpu = run("cpu")
    r_gpu, g_gpu = run("cuda:0")
    torch.testing.assert_close(r_gpu, r_cpu, rtol=1e-3, atol=1e-3)
    torch.testing.assert_close(g_gpu, g_cpu, rtol=2e-2, atol=1e-3 * g_cpu.abs().max().item() + 1e-5)


@pytest.mark.parametrize("name", [n for n in ["cartpole_swingup", "ant", "humanoid"] if n in list_envs()])
def test_cuda_specs(name):
    check_env_specs(make_env(name, num_envs=8, device="cuda:0", seed=0))


def test_cuda_trainer_epoch(tmp_path):
    from torchrl_shac.trainers import SHACConfig, SHACTrainer

    cfg = SHACConfig.for_env("cartpole_swingup", num_envs=16, horizon=8, epochs=2, eval_envs=4,
                             critic_minibatches=2, device="cuda:0", optimizer="asam", logger="none",
                             progress_bar=False, out_dir=str(tmp_path), eval_interval=0)
    summary = SHACTrainer(cfg).train()
    assert summary["epochs"] == 2 and summary["device"] == "cuda:0"

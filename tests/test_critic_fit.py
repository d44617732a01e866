"""The critic fit: DiffRL's minibatch regression, eager (CPU) and replayed from a CUDA graph (GPU)."""

from __future__ import annotations

import copy

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from torchrl_shac.modules import make_shac_critic
from torchrl_shac.objectives import SHACLoss
from torchrl_shac.trainers.critic_fit import CriticFit, restore_optimizer_mode, set_group_lr

cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


def _problem(device="cpu", n=32, obs=5):
    torch.manual_seed(0)
    actor = TensorDictModule(torch.nn.Linear(obs, 1), in_keys=["observation"], out_keys=["action"])
    loss = SHACLoss(actor, make_shac_critic(obs, (16, 16))).to(device)
    params = list(loss.critic_network_params.values(True, True))
    x = torch.randn(n, obs, device=device)
    data = TensorDict({"observation": x, "value_target": x.sum(-1, keepdim=True)}, [n], device=device)
    return loss, params, data


def _manual_fit(loss, params, opt, data, iterations, minibatches, clip):
    """The fit written out: a randperm per pass, zero_grad/backward/nan_to_num/clip/step per minibatch."""
    n = data.shape[0]
    size = n // minibatches
    for _ in range(iterations):
        perm = torch.randperm(n, device=data.device)
        total = 0.0
        for b in range(minibatches):
            opt.zero_grad(set_to_none=True)
            lv = loss.loss_value(data[perm[b * size:(b + 1) * size]])
            lv.backward()
            torch.nn.utils.clip_grad_norm_(params, clip)
            opt.step()
            total += float(lv)
    return total / minibatches


def test_fit_equals_the_written_out_loop():
    loss_a, params_a, data = _problem()
    loss_b = copy.deepcopy(loss_a)
    params_b = list(loss_b.critic_network_params.values(True, True))
    opt_a = torch.optim.Adam(params_a, lr=1e-2, betas=(0.7, 0.95))
    opt_b = torch.optim.Adam(params_b, lr=1e-2, betas=(0.7, 0.95))
    fit = CriticFit(loss_a, opt_a, iterations=3, minibatches=4, max_grad_norm=0.5)
    torch.manual_seed(1)
    got = fit(data)
    torch.manual_seed(1)
    want = _manual_fit(loss_b, params_b, opt_b, data, 3, 4, 0.5)
    assert abs(float(got) - want) < 1e-6
    for a, b in zip(params_a, params_b, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-7)


def test_fit_reduces_the_loss_and_zeroes_nonfinite_gradients():
    loss, params, data = _problem()
    fit = CriticFit(loss, torch.optim.Adam(params, lr=1e-2), iterations=8, minibatches=2, max_grad_norm=1.0)
    first = float(fit(data))
    for _ in range(10):
        last = float(fit(data))
    assert last < 0.5 * first
    bad = data.clone()
    bad["value_target"][0] = float("nan")
    fit(bad)
    assert all(torch.isfinite(p).all() for p in params)


def test_fit_rejects_bad_arguments():
    loss, params, data = _problem()
    opt = torch.optim.Adam(params, lr=1e-2)
    with pytest.raises(ValueError, match="iterations and minibatches"):
        CriticFit(loss, opt, iterations=0, minibatches=2, max_grad_norm=1.0)
    with pytest.raises(ValueError, match="capturable"):
        CriticFit(loss, opt, iterations=1, minibatches=2, max_grad_norm=1.0, cuda_graph=True)
    with pytest.raises(ValueError, match="average gradients"):
        CriticFit(loss, opt, iterations=1, minibatches=2, max_grad_norm=1.0, cuda_graph=True,
                  average_gradients=lambda ps: None)
    with pytest.raises(ValueError, match="equal minibatches"):
        CriticFit(loss, opt, iterations=1, minibatches=5, max_grad_norm=1.0)(data)


def test_lr_helpers():
    p = torch.nn.Parameter(torch.zeros(2))
    opt = torch.optim.Adam([p], lr=0.1)
    set_group_lr(opt.param_groups[0], 0.2)
    assert opt.param_groups[0]["lr"] == 0.2
    opt.param_groups[0]["lr"] = torch.tensor(0.3)
    set_group_lr(opt.param_groups[0], 0.4)
    lr = opt.param_groups[0]["lr"]
    assert isinstance(lr, torch.Tensor) and float(lr) == pytest.approx(0.4)
    opt.param_groups[0]["capturable"] = True  # as a CUDA-graph run's checkpoint would have it
    restore_optimizer_mode(opt, capturable=False)
    assert opt.param_groups[0]["capturable"] is False and opt.param_groups[0]["lr"] == pytest.approx(0.4)
    p.grad = torch.ones(2)
    opt.step()  # eager foreach Adam accepts the restored group
    opt.state[p]["step"] = torch.tensor(3, dtype=torch.int64)  # as a checkpoint of another mode may leave it
    restore_optimizer_mode(opt, capturable=False)
    step = opt.state[p]["step"]
    assert step.device.type == "cpu" and step.dtype == torch.float32 and float(step) == 3.0


@pytest.mark.gpu
@cuda
def test_cuda_graph_fit_matches_eager():
    loss_g, params_g, data = _problem("cuda:0", n=64)
    loss_e = copy.deepcopy(loss_g)
    params_e = list(loss_e.critic_network_params.values(True, True))
    opt_g = torch.optim.Adam(params_g, lr=1e-2, betas=(0.7, 0.95), foreach=True, capturable=True)
    opt_e = torch.optim.Adam(params_e, lr=1e-2, betas=(0.7, 0.95), foreach=True, capturable=True)
    graph = CriticFit(loss_g, opt_g, iterations=4, minibatches=4, max_grad_norm=1.0, cuda_graph=True)
    eager = CriticFit(loss_e, opt_e, iterations=4, minibatches=4, max_grad_norm=1.0)
    for call in range(4):  # warm-up, capture + replay, replay, replay with a new learning rate and data
        if call == 3:
            set_group_lr(opt_g.param_groups[0], 3e-3)
            set_group_lr(opt_e.param_groups[0], 3e-3)
            data = data.apply(lambda t: t * 0.5)
        torch.manual_seed(call)
        out_g = graph(data)
        torch.manual_seed(call)
        out_e = eager(data)
        torch.testing.assert_close(out_g, out_e, rtol=1e-4, atol=1e-6)
        for a, b in zip(params_g, params_e, strict=True):
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)
    assert graph._graph is not None  # it really replayed a graph
    graph.reset()
    assert graph._graph is None


@pytest.mark.gpu
@cuda
@pytest.mark.parametrize("first, then", [(False, False), (True, True), (False, True), (True, False)])
def test_cuda_graph_trainer_resume_equals_uninterrupted(tmp_path, first, then):
    """A run resumed from a checkpoint equals the uninterrupted one, also when the checkpoint was
    written with the other critic-fit mode (eager <-> CUDA graph)."""
    from torchrl_shac.trainers import SHACConfig, SHACTrainer

    def cfg(out, epochs, graphs):
        return SHACConfig.for_env("cartpole_swingup", num_envs=16, horizon=8, epochs=epochs, eval_envs=4,
                                  critic_minibatches=2, device="cuda:0", logger="none", progress_bar=False,
                                  out_dir=str(out), eval_interval=0, lr_schedule="linear", cuda_graphs=graphs)

    full = SHACTrainer(cfg(tmp_path / "full", 4, then))
    assert full.critic_fit.cuda_graph == then
    for _ in range(4):
        full.train_epoch()
    part = SHACTrainer(cfg(tmp_path / "part", 4, first))
    for _ in range(2):
        part.train_epoch()
    path = part.save()
    resumed = SHACTrainer(cfg(tmp_path / "part", 4, then))
    from torchrl_shac.trainers.checkpoint import load_checkpoint

    resumed.load_state_dict(load_checkpoint(path, map_location="cuda:0"))
    for _ in range(2):
        resumed.train_epoch()
    for a, b in zip(full.critic_params, resumed.critic_params, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
    for a, b in zip(full.actor_params, resumed.actor_params, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)

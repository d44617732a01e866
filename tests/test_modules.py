"""SHAC's networks and its action distribution (``torchrl_shac.modules``)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import TanhNormal as TorchRLTanhNormal

from torchrl_shac.modules import TanhNormal, make_shac_actor


def _params(requires_grad: bool = True):
    g = torch.Generator().manual_seed(0)
    loc = (3.0 * torch.randn(64, 6, generator=g)).requires_grad_(requires_grad)  # some saturate
    scale = (0.1 + torch.rand(64, 6, generator=g)).requires_grad_(requires_grad)
    return loc, scale


def test_tanh_normal_equals_torchrl_tanh_normal_on_unit_bounds():
    loc, scale = _params()
    ours, theirs = TanhNormal(loc, scale), TorchRLTanhNormal(loc, scale, low=-1.0, high=1.0)
    torch.manual_seed(1)
    a = ours.rsample()
    torch.manual_seed(1)
    b = theirs.rsample()
    assert torch.equal(a, b)  # the same base distribution, draws and safe tanh
    assert torch.equal(ours.deterministic_sample, theirs.deterministic_sample)
    assert torch.allclose(ours.log_prob(a.detach()), theirs.log_prob(b.detach()))
    assert a.abs().max() < 1.0  # strictly inside: log_prob stays finite
    ga = torch.autograd.grad((a * torch.arange(6.0)).sum(), (loc, scale))
    gb = torch.autograd.grad((b * torch.arange(6.0)).sum(), (loc, scale))
    for x, y in zip(ga, gb, strict=True):
        assert torch.equal(x, y)


def test_tanh_normal_shapes_and_parameters():
    loc, scale = _params(requires_grad=False)
    d = TanhNormal(loc, scale)
    assert d.batch_shape == (64,) and d.event_shape == (6,)
    assert torch.equal(d.loc, loc) and torch.equal(d.scale, scale)
    assert d.rsample((3,)).shape == (3, 64, 6)
    assert torch.allclose(d.deterministic_sample, torch.tanh(loc))


def test_shac_actor_samples_with_gradient_and_acts_deterministically():
    torch.manual_seed(0)
    actor = make_shac_actor(5, 3, (16,))
    td = TensorDict({"observation": torch.randn(8, 5)}, [8])
    with set_exploration_type(ExplorationType.RANDOM):
        a = actor(td.clone())["action"]
    assert a.shape == (8, 3) and a.abs().max() < 1.0
    a.sum().backward()
    log_std = actor.module[0].module[1].log_std
    assert log_std.grad is not None and log_std.grad.abs().sum() > 0  # reparameterised through the std
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        out = actor(td.clone())
    assert torch.allclose(out["action"], torch.tanh(out["loc"]))


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_shac_actor_step_makes_no_host_synchronisation():
    actor = make_shac_actor(5, 3, (16,)).cuda()
    td = TensorDict({"observation": torch.randn(8, 5, device="cuda")}, [8], device="cuda")
    with set_exploration_type(ExplorationType.RANDOM):
        actor(td.clone())  # warm-up (lazy initialisation may synchronise)
        torch.cuda.synchronize()
        torch.cuda.set_sync_debug_mode("error")
        try:
            actor(td.clone())["action"].sum().backward()
        finally:
            torch.cuda.set_sync_debug_mode("default")


def test_shac_actor_reads_nothing_back_from_the_device():
    from host_reads import HostReads

    actor = make_shac_actor(5, 3, (16,))
    td = TensorDict({"observation": torch.randn(8, 5)}, [8])
    with set_exploration_type(ExplorationType.RANDOM):
        actor(td.clone())
        with HostReads() as reads:
            actor(td.clone())["action"].sum().backward()
    assert reads.count == 0, reads.sites
    with HostReads() as reads:  # TorchRL's TanhNormal reads (high != 1).any() back (why ours exists)
        TorchRLTanhNormal(torch.zeros(8, 3), torch.ones(8, 3), low=-1.0, high=1.0)
    assert reads.count >= 1

"""Tests for torchrl_shac.optim.sam: SAM, ASAM and LookSAM against their equations."""

from __future__ import annotations

import copy
import math
import warnings

import pytest
import torch

from torchrl_shac.optim import ASAM, SAM, LookSAM

DT = torch.float64
TOL = dict(rtol=1e-12, atol=1e-14)
TOL_PROJ = dict(rtol=1e-10, atol=1e-12)  # g_v involves cancellation (g_s - c g)


def _data() -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    return torch.randn(8, 3, generator=g, dtype=DT), torch.randn(8, generator=g, dtype=DT)


X, Y = _data()


def loss_fn(w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return ((X @ w + b - Y) ** 2).mean() + 0.1 * (w**4).sum()


def grads_at(w: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    w, b = w.detach().clone().requires_grad_(), b.detach().clone().requires_grad_()
    return torch.autograd.grad(loss_fn(w, b), (w, b))


def make_params(bias: float = 0.3) -> tuple[torch.nn.Parameter, torch.nn.Parameter]:
    w = torch.nn.Parameter(torch.tensor([0.5, -1.2, 2.0], dtype=DT))
    b = torch.nn.Parameter(torch.tensor([bias], dtype=DT))
    return w, b


def backward(w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    loss = loss_fn(w, b)
    loss.backward()
    return loss


def t_of(p: torch.Tensor, adaptive: bool, eta: float) -> torch.Tensor:
    return p.abs() + eta if adaptive else torch.ones_like(p)


def expected_eps(gs, rhos, ts):
    norm = math.sqrt(sum(float(((t * g) ** 2).sum()) for t, g in zip(ts, gs, strict=True)))
    return [rho * t**2 * g / (norm + 1e-12) for rho, t, g in zip(rhos, ts, gs, strict=True)]


def expected_sam_update(w, b, *, rho, adaptive, eta, lr, wd):
    """theta' = theta - lr * (grad L(theta + eps) + wd * theta), computed independently."""
    w, b = w.detach().clone(), b.detach().clone()
    gw, gb = grads_at(w, b)
    ts = [t_of(w, adaptive, eta), t_of(b, adaptive, eta)]
    ew, eb = expected_eps([gw, gb], [rho, rho], ts)
    sw, sb = grads_at(w + ew, b + eb)
    return w - lr * (sw + wd * w), b - lr * (sb + wd * b)


CONFIGS = {
    "sam": (SAM, dict(rho=0.1), False, 0.0),
    "asam_eta0": (SAM, dict(rho=0.2, adaptive=True, eta=0.0), True, 0.0),
    "asam_eta": (ASAM, dict(rho=0.2, eta=0.05), True, 0.05),
}


@pytest.mark.parametrize("wd", [0.0, 0.1])
@pytest.mark.parametrize("api", ["two_step", "closure"])
@pytest.mark.parametrize("name", list(CONFIGS))
def test_update_matches_equations(name: str, api: str, wd: float) -> None:
    cls, kw, adaptive, eta = CONFIGS[name]
    w, b = make_params()
    opt = cls([w, b], torch.optim.SGD, lr=0.05, weight_decay=wd, **kw)
    for _ in range(3):
        exp_w, exp_b = expected_sam_update(w, b, rho=kw["rho"], adaptive=adaptive, eta=eta, lr=0.05, wd=wd)
        opt.zero_grad()
        backward(w, b)
        if api == "two_step":
            opt.first_step(zero_grad=True)
            backward(w, b)
            opt.second_step(zero_grad=True)
        else:
            loss = opt.step(lambda: backward(w, b))
            assert loss.requires_grad  # closure ran with grad enabled
        torch.testing.assert_close(w.detach(), exp_w, **TOL)
        torch.testing.assert_close(b.detach(), exp_b, **TOL)


def test_step_returns_perturbed_loss_and_perturbation_norm() -> None:
    w, b = make_params()
    opt = SAM([w, b], torch.optim.SGD, rho=0.1, lr=0.05)
    backward(w, b)
    gw, gb = grads_at(w, b)
    ew, eb = expected_eps([gw, gb], [0.1, 0.1], [torch.ones_like(w), torch.ones_like(b)])
    expected_loss = loss_fn(w.detach() + ew, b.detach() + eb)
    loss = opt.step(lambda: backward(w, b))
    torch.testing.assert_close(loss.detach(), expected_loss, **TOL)
    torch.testing.assert_close(opt.last_perturbation_norm, torch.tensor(0.1, dtype=DT), **TOL)


def test_zero_gradient_gives_no_perturbation_and_no_nan() -> None:
    w, b = make_params()
    for cls in (SAM, ASAM):
        opt = cls([w, b], torch.optim.SGD, lr=0.1)
        before = [w.detach().clone(), b.detach().clone()]
        w.grad, b.grad = torch.zeros_like(w), torch.zeros_like(b)
        norm = opt.first_step()
        assert float(norm) == 0.0
        assert torch.equal(w.detach(), before[0]) and torch.equal(b.detach(), before[1])
        opt.second_step()
        assert torch.isfinite(w).all() and torch.isfinite(b).all()
        assert torch.equal(w.detach(), before[0])


def test_asam_zero_parameter_perturbed_only_with_eta() -> None:
    for eta, moved in ((0.0, False), (0.01, True)):
        w, b = make_params(bias=0.0)
        opt = ASAM([w, b], torch.optim.SGD, rho=0.5, eta=eta, lr=0.1)
        backward(w, b)
        assert b.grad.abs().item() > 0
        opt.first_step()
        assert (b.detach().abs().item() > 0) == moved
        assert not torch.equal(w.detach(), make_params()[0].detach())  # nonzero weights always move


def test_asam_default_eta() -> None:
    w, b = make_params()
    opt = ASAM([w, b], torch.optim.SGD, lr=0.1)
    assert opt.param_groups[0]["adaptive"] is True
    assert opt.param_groups[0]["eta"] == 0.01 and opt.param_groups[0]["rho"] == 0.05


def test_per_group_rho_and_adaptivity() -> None:
    w, b = make_params()
    groups = [
        {"params": [w], "rho": 0.1},
        {"params": [b], "rho": 0.3, "adaptive": True, "eta": 0.05},
    ]
    opt = SAM(groups, torch.optim.SGD, rho=0.9, lr=0.05)
    w0, b0 = w.detach().clone(), b.detach().clone()
    backward(w, b)
    gw, gb = w.grad.clone(), b.grad.clone()
    ew, eb = expected_eps([gw, gb], [0.1, 0.3], [torch.ones_like(w), b0.abs() + 0.05])
    opt.first_step(zero_grad=True)
    torch.testing.assert_close(w.detach(), w0 + ew, **TOL)
    torch.testing.assert_close(b.detach(), b0 + eb, **TOL)
    backward(w, b)
    sw, sb = w.grad.clone(), b.grad.clone()
    opt.second_step()
    torch.testing.assert_close(w.detach(), w0 - 0.05 * sw, **TOL)
    torch.testing.assert_close(b.detach(), b0 - 0.05 * sb, **TOL)


def test_param_groups_shared_and_add_param_group() -> None:
    w, b = make_params()
    opt = SAM([w], torch.optim.Adam, rho=0.1, lr=1e-3)
    assert opt.param_groups is opt.base_optimizer.param_groups
    opt.add_param_group({"params": [b], "rho": 0.2})
    assert len(opt.base_optimizer.param_groups) == 2
    group = opt.base_optimizer.param_groups[1]
    assert group["rho"] == 0.2 and group["adaptive"] is False and group["lr"] == 1e-3
    with pytest.raises(ValueError, match="rho"):
        opt.add_param_group({"params": [torch.nn.Parameter(torch.zeros(1))], "rho": -1.0})
    assert "SAM(base_optimizer=Adam" in repr(opt) and "rho" in repr(opt)


def _run(opt, w, b, n):
    for _ in range(n):
        opt.zero_grad()
        backward(w, b)
        opt.step(lambda: backward(w, b))


@pytest.mark.parametrize("cls,kw", [(ASAM, dict(rho=0.2)), (LookSAM, dict(rho=0.1, k=3, alpha=0.5))])
def test_state_dict_round_trip_resumes_identically(cls, kw) -> None:
    wa, ba = make_params()
    opt_a = cls([wa, ba], torch.optim.Adam, lr=1e-2, **kw)
    _run(opt_a, wa, ba, 4)
    sd = copy.deepcopy(opt_a.state_dict())
    assert "exp_avg" in sd["base_optimizer"]["state"][0]

    wb, bb = (torch.nn.Parameter(p.detach().clone()) for p in (wa, ba))
    wc, bc = (torch.nn.Parameter(p.detach().clone()) for p in (wa, ba))
    opt_b = cls([wb, bb], torch.optim.Adam, lr=1e-2, **kw)
    opt_b.load_state_dict(sd)
    assert opt_b.param_groups is opt_b.base_optimizer.param_groups
    opt_c = cls([wc, bc], torch.optim.Adam, lr=1e-2, **kw)  # fresh: must diverge

    for opt, w, b in ((opt_a, wa, ba), (opt_b, wb, bb), (opt_c, wc, bc)):
        _run(opt, w, b, 4)
    assert torch.equal(wa, wb) and torch.equal(ba, bb)
    assert not torch.equal(wa, wc)


@pytest.mark.parametrize("on_wrapper", [False, True])
def test_lr_scheduler_is_honoured(on_wrapper: bool) -> None:
    w, b = make_params()
    opt = SAM([w, b], torch.optim.SGD, rho=0.1, lr=1.0)
    sched = torch.optim.lr_scheduler.LambdaLR(opt if on_wrapper else opt.base_optimizer, lambda e: 0.5**e)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # step(closure) counts as optimizer.step() for both
        for lr in (1.0, 0.5, 0.25):
            assert opt.param_groups[0]["lr"] == lr
            exp_w, _ = expected_sam_update(w, b, rho=0.1, adaptive=False, eta=0.0, lr=lr, wd=0.0)
            opt.zero_grad()
            backward(w, b)
            opt.step(lambda: backward(w, b))
            torch.testing.assert_close(w.detach(), exp_w, **TOL)
            sched.step()


def test_errors() -> None:
    w, b = make_params()
    opt = SAM([w, b], torch.optim.SGD, lr=0.1)
    with pytest.raises(RuntimeError, match=r"backward\(\)"):
        opt.first_step()
    with pytest.raises(RuntimeError, match="first_step"):
        opt.second_step()
    backward(w, b)
    with pytest.raises(ValueError, match="closure"):
        opt.step()
    for kwargs, arg in (
        (dict(rho=-0.1), "rho"),
        (dict(eta=-1.0), "eta"),
        (dict(rho=float("nan")), "rho"),
    ):
        with pytest.raises(ValueError, match=f"{arg} must be >= 0"):
            SAM([w], torch.optim.SGD, lr=0.1, **kwargs)
    with pytest.raises(ValueError, match="eta"):
        ASAM([w], torch.optim.SGD, eta=-0.01, lr=0.1)
    with pytest.raises(ValueError, match="rho"):
        SAM([{"params": [w], "rho": -1.0}], torch.optim.SGD, lr=0.1)
    for kwargs, arg in ((dict(k=0), "k"), (dict(k=2.5), "k"), (dict(alpha=-1.0), "alpha")):
        with pytest.raises(ValueError, match=f"{arg} must be"):
            LookSAM([w], torch.optim.SGD, lr=0.1, **kwargs)


def test_looksam_reuse_step_matches_formula() -> None:
    rho, alpha, lr = 0.1, 0.7, 0.05
    w, b = make_params()
    opt = LookSAM([w, b], torch.optim.SGD, rho=rho, k=3, alpha=alpha, lr=lr)
    assert opt.needs_ascent()
    backward(w, b)
    with pytest.raises(RuntimeError, match="ascent step"):
        opt.reuse_step()

    # Ascent step (two-step API): record g and g_s, check the stored g_v.
    opt.zero_grad()
    backward(w, b)
    g = [w.grad.clone(), b.grad.clone()]
    opt.first_step(zero_grad=True)
    backward(w, b)
    g_s = [w.grad.clone(), b.grad.clone()]
    opt.second_step(zero_grad=True)
    coef = sum(float((s * x).sum()) for s, x in zip(g_s, g, strict=True)) / sum(float((x * x).sum()) for x in g)
    g_v = [s - coef * x for s, x in zip(g_s, g, strict=True)]
    assert abs(sum(float((v * x).sum()) for v, x in zip(g_v, g, strict=True))) < 1e-12  # orthogonal to g
    for p, v in zip((w, b), g_v, strict=True):
        torch.testing.assert_close(opt.state[p]["g_v"], v, **TOL_PROJ)

    # Two reuse steps: one via reuse_step(), one via step(closure) (closure not called).
    calls = []
    for use_step in (False, True):
        assert not opt.needs_ascent()
        w0, b0 = w.detach().clone(), b.detach().clone()
        opt.zero_grad()
        backward(w, b)
        g1 = [w.grad.clone(), b.grad.clone()]
        n_g = math.sqrt(sum(float((x * x).sum()) for x in g1))
        n_v = math.sqrt(sum(float((v * v).sum()) for v in g_v))
        d = [x + alpha * n_g / (n_v + 1e-12) * v for x, v in zip(g1, g_v, strict=True)]
        if use_step:
            assert opt.step(lambda: calls.append(1)) is None
        else:
            opt.reuse_step()
        torch.testing.assert_close(w.detach(), w0 - lr * d[0], **TOL_PROJ)
        torch.testing.assert_close(b.detach(), b0 - lr * d[1], **TOL_PROJ)
    assert calls == [] and opt.num_steps == 3 and opt.needs_ascent()


@pytest.mark.parametrize("kw", [dict(rho=0.1), dict(rho=0.3, adaptive=True, eta=0.02)])
def test_looksam_k1_equals_sam(kw) -> None:
    w1, b1 = make_params()
    w2, b2 = make_params()
    sam = SAM([w1, b1], torch.optim.SGD, lr=0.05, momentum=0.9, weight_decay=0.01, **kw)
    look = LookSAM([w2, b2], torch.optim.SGD, lr=0.05, momentum=0.9, weight_decay=0.01, k=1, **kw)
    for _ in range(5):
        assert look.needs_ascent()
        _run(sam, w1, b1, 1)
        _run(look, w2, b2, 1)
        assert torch.equal(w1, w2) and torch.equal(b1, b2)


def test_looksam_schedule() -> None:
    w, b = make_params()
    opt = LookSAM([w, b], torch.optim.SGD, k=3, lr=0.01)
    pattern = []
    for _ in range(7):
        pattern.append(opt.needs_ascent())
        _run(opt, w, b, 1)
    assert pattern == [True, False, False, True, False, False, True]


@pytest.mark.parametrize("cls", [SAM, ASAM, LookSAM])
def test_restore_returns_to_theta_without_a_step(cls) -> None:
    w, b = make_params()
    opt = cls([w, b], torch.optim.Adam, rho=0.1, lr=0.01)
    theta = [w.detach().clone(), b.detach().clone()]
    backward(w, b)
    opt.first_step(zero_grad=True)
    assert not torch.equal(w, theta[0])
    backward(w, b)
    opt.restore()
    assert torch.equal(w, theta[0]) and torch.equal(b, theta[1])
    assert not opt.base_optimizer.state, "no base step was taken"
    if cls is LookSAM:
        assert opt.needs_ascent(), "a dropped step is not counted"
    with pytest.raises(RuntimeError, match="first_step"):
        opt.restore()



@pytest.mark.parametrize("cls", [SAM, ASAM, LookSAM])
def test_theta_is_never_lost(cls) -> None:
    """A second first_step() without second_step()/restore() is refused, and a closure that raises
    leaves the parameters at theta (no update)."""
    w, b = make_params()
    opt = cls([w, b], torch.optim.Adam, rho=0.1, lr=0.01)
    theta = [w.detach().clone(), b.detach().clone()]
    backward(w, b)
    opt.first_step()
    with pytest.raises(RuntimeError, match="still applied: call second_step"):
        opt.first_step()
    opt.restore()
    assert torch.equal(w, theta[0]) and torch.equal(b, theta[1])

    def failing_closure():
        raise FloatingPointError("the perturbed rollout diverged")

    backward(w, b)
    with pytest.raises(FloatingPointError):
        opt.step(failing_closure)
    assert torch.equal(w, theta[0]) and torch.equal(b, theta[1])
    assert not opt.base_optimizer.state, "no base step was taken"
    backward(w, b)
    opt.step(lambda: backward(w, b))  # usable again
    assert not torch.equal(w, theta[0])


if __name__ == "__main__":
    pytest.main([__file__])

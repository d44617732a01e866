"""Finite-difference and rollout helpers shared by the articulated-env tests (float32, CPU).

The checks compare autograd with central differences of the summed return of a short open-loop
rollout along random unit directions, with an absolute tolerance at the rounding floor
``(3 sigma + 8 eps32 |R|) / h`` (``sigma`` the measured scatter of the return under 1e-6
perturbations), accepting agreement at any of the given step sizes.
"""

from __future__ import annotations

import torch

from torchrl_shac.envs import make_env

EPS32 = float(torch.finfo(torch.float32).eps)


def make_test_env(name: str, num_envs: int = 2, **kw):
    kw.setdefault("seed", 1)
    return make_env(name, num_envs=num_envs, device="cpu", **kw)


def rollout_return(env, td0, actions, state=None, params=None):
    """Summed reward of an open-loop rollout (no resets) from ``td0``; ``actions`` is ``[T, n, a]``."""
    x = td0.clone(False).exclude("next")
    for k, v in (state or {}).items():
        x["state", k] = v
    for k, v in (params or {}).items():
        x["params", k] = v
    total = 0.0
    for t in range(actions.shape[0]):
        x["action"] = actions[t]
        out = env.step(x)
        total = total + out["next", "reward"].sum()
        x = out["next"].exclude("reward", "done", "terminated", "truncated")
    return total


def return_noise(fn, x0, u, delta=1e-6):
    """Scatter of ``fn`` around a straight line over ``x0 + [-2..2] * delta * u`` (float32 rounding)."""
    t = torch.arange(-2, 3, dtype=torch.float64) * delta
    with torch.no_grad():
        v = torch.tensor([float(fn(x0 + float(s) * u)) for s in t], dtype=torch.float64)
    a = torch.stack([torch.ones_like(t), t], -1)
    coef = torch.linalg.lstsq(a, v.unsqueeze(-1)).solution
    return float((v - (a @ coef).squeeze(-1)).abs().max())


def directional_check(label, fn, x0, grad, u, hs, ret, rtol, noise=0.0):
    ad = float((grad * u).sum())
    report = []
    ok = False
    with torch.no_grad():
        for h in hs:
            fd = (float(fn(x0 + h * u)) - float(fn(x0 - h * u))) / (2 * h)
            atol = (3 * noise + 8 * EPS32 * max(1.0, abs(ret))) / h
            report.append(f"h={h:g}: fd={fd:.5g} (tol {rtol * abs(fd) + atol:.2g})")
            ok |= abs(ad - fd) <= rtol * abs(fd) + atol
    print(f"{label:16s} autograd {ad: .5g} | " + "; ".join(report))  # shown with pytest -s
    assert ok, f"{label}: autograd {ad:.5g} vs " + "; ".join(report)


def grad_norm_open_loop(env, td0, actions):
    """|d(sum of rewards)/d actions| over a rollout with TorchRL's auto-resets."""
    a = actions.clone().requires_grad_(True)
    td = td0.clone(False)
    total = 0.0
    for t in range(a.shape[0]):
        td["action"] = a[t]
        td, td_next = env.step_and_maybe_reset(td)
        total = total + td["next", "reward"].sum()
        td = td_next
    total.backward()
    return float(a.grad.norm())

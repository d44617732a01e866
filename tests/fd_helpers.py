"""Finite-difference and rollout helpers shared by the articulated-env tests (float32, CPU).

The checks compare autograd with central differences of the summed return of a short open-loop
rollout along random unit directions, with an absolute tolerance at the rounding floor
``(3 sigma + 8 eps32 |R|) / h`` (``sigma`` the measured scatter of the return under 1e-6
perturbations), accepting agreement at any of the given step sizes.
"""

from __future__ import annotations

import math

import torch
import warp as wp

from torchrl_shac.envs import make_env

EPS32 = float(torch.finfo(torch.float32).eps)


def make_test_env(name: str, num_envs: int = 2, **kw):
    kw.setdefault("seed", 1)
    return make_env(name, num_envs=num_envs, device="cpu", **kw)


def solver_pair(env, classes, substeps: int, implicit: bool = True):
    """One solver of each class in ``classes`` for ``env``'s robot, worlds and gear, with ``substeps``
    substeps per control step of the same length."""
    kw = dict(num_envs=env.num_envs, device="cpu", substeps=substeps, frame_dt=env.sim.dt * substeps, gear=env.gear,
              act_offset=env.sim.act_offset, implicit_contact=implicit)  # fmt: skip
    return tuple(cls(env.sim.template, **kw) for cls in classes)


def run_steps(sim, actions, q, qd, params):
    """``sim``'s state after one control step per row of ``actions`` from ``(q, qd)`` (not recorded)."""
    for a in actions:
        qo, qdo = torch.empty_like(q), torch.empty_like(qd)
        sim.simulate(
            wp.from_torch(a.contiguous().reshape(-1)),
            wp.from_torch(q.contiguous().reshape(-1)),
            wp.from_torch(qd.contiguous().reshape(-1)),
            {k: wp.from_torch(v.contiguous()) for k, v in params.items()},
            wp.from_torch(qo.reshape(-1)),
            wp.from_torch(qdo.reshape(-1)),
            record=False,
        )
        q, qd = qo, qdo
    return q, qd


def assert_same_states(sims, actions, q, qd, params):
    """Two solvers of the same model, stepped from ``(q, qd)`` with the same ``actions``: the robot
    moves, and both end in the same state to float32 rounding."""
    (qa, qda), (qb, qdb) = (run_steps(sim, actions, q, qd, params) for sim in sims)
    assert (qa - q).abs().max() > 1e-2  # it moved
    assert torch.allclose(qa, qb, atol=1e-5, rtol=0), float((qa - qb).abs().max())
    assert torch.allclose(qda, qdb, atol=2e-5 * float(qda.abs().max()), rtol=0), float((qda - qdb).abs().max())


def settled_rollout_gradients(
    name: str, solver: str, steps: int, settle: int, solver_options: dict | None = None
) -> list[torch.Tensor]:
    """Gradients of a short rollout's return (2 worlds, random actions after ``settle`` zero-action
    steps onto the ground) w.r.t. the actions, the initial ``joint_q`` and every physics parameter."""
    env = make_test_env(name, num_envs=2, solver=solver, solver_options=solver_options)
    td = env.reset()
    with torch.no_grad():
        for _ in range(settle):
            td["action"] = torch.zeros(2, env.action_dim)
            td = env.step_and_maybe_reset(td)[1]
    q0 = td["state", "joint_q"].clone().requires_grad_(True)
    params = {k: td["params", k].clone().requires_grad_(True) for k in env.param_keys}
    actions = torch.rand(steps, 2, env.action_dim, generator=torch.Generator().manual_seed(2)) * 2 - 1
    actions.requires_grad_(True)
    rollout_return(env, td, actions, state={"joint_q": q0}, params=params).backward()
    return [actions.grad, q0.grad, *(params[k].grad for k in env.param_keys)]


def assert_same_gradients(
    name: str, solvers: tuple[str, str], steps: int, settle: int, rtol: float, options: dict | None = None
) -> None:
    """:func:`settled_rollout_gradients` of two solvers (the second with ``solver_options=options``)
    agree to ``rtol`` of their largest entry, the second's are finite, and those w.r.t. the actions
    and the initial state are not zero."""
    grads = [settled_rollout_gradients(name, solver, steps, settle=settle, solver_options=opts)
             for solver, opts in zip(solvers, (None, options), strict=True)]  # fmt: skip
    for ga, gb in zip(*grads, strict=True):
        assert torch.isfinite(gb).all()
        assert torch.allclose(ga, gb, atol=rtol * float(ga.abs().max()) + 1e-6, rtol=0), (ga, gb)
    assert grads[1][0].abs().sum() > 0 and grads[1][1].abs().sum() > 0


def contact_forces_in_the_ground(name: str, solvers: tuple[str, str], num_envs: int = 3, drop: float = 0.3):
    """Per-body ground wrenches ``env.contact_forces`` of one robot on two solvers, from the same
    reset state with the root lowered by ``drop`` (feet into the ground)."""
    a, b = (make_test_env(name, num_envs=num_envs, solver=s) for s in solvers)
    td = a.reset()
    state, params = td["state"].clone(), td["params"]
    state["joint_q"][:, 2] -= drop
    return a.contact_forces(state, params), b.contact_forces(state, params)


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


def fd_suite(env, td0, T, amp, rtol, gen, *, contact_params: bool, joints_from: int, root_label: str):
    """Autograd vs finite differences of an open-loop ``T``-step return from ``td0``: two action
    directions, the root position (coordinates ``:3``), the joint angles (``joints_from:``), the
    velocities, ``action_strength`` and, with ``contact_params``, the four contact parameters."""
    state0 = {k: td0["state", k].detach().clone() for k in env.state_keys}
    params0 = {k: td0["params", k].detach().clone() for k in env.param_keys}
    acts0 = (torch.rand(T, env.num_envs, env.action_dim, generator=gen) * 2 - 1) * amp
    acts = acts0.clone().requires_grad_(True)
    state = {k: v.clone().requires_grad_(True) for k, v in state0.items()}
    params = {k: v.clone().requires_grad_(True) for k, v in params0.items()}
    ret = rollout_return(env, td0, acts, state, params)
    ret.backward()
    R = float(ret.detach())
    assert math.isfinite(R) and env.num_nonfinite_grads == 0

    def unit(shape, mask=None):
        u = torch.randn(shape, generator=gen)
        if mask is not None:
            u = u * mask
        return u / u.norm()

    fa = lambda a: rollout_return(env, td0, a, state0, params0)  # noqa: E731
    noise = return_noise(fa, acts0, unit(acts0.shape))
    for i in range(2):
        directional_check(
            f"action dir {i}", fa, acts0, acts.grad, unit(acts0.shape), (1e-2, 3e-3, 1e-3), R, rtol, noise
        )
    q0 = state0["joint_q"]
    root = torch.zeros_like(q0)
    root[:, :3] = 1.0
    joints = torch.zeros_like(q0)
    joints[:, joints_from:] = 1.0
    fq = lambda q: rollout_return(env, td0, acts0, {**state0, "joint_q": q}, params0)  # noqa: E731
    directional_check(
        root_label, fq, q0, state["joint_q"].grad, unit(q0.shape, root), (1e-3, 3e-4, 1e-4), R, rtol, noise
    )
    directional_check(
        "joint angles", fq, q0, state["joint_q"].grad, unit(q0.shape, joints), (1e-3, 3e-4, 1e-4), R, rtol, noise
    )
    qd0 = state0["joint_qd"]
    directional_check("velocities", lambda v: rollout_return(env, td0, acts0, {**state0, "joint_qd": v}, params0),
                       qd0, state["joint_qd"].grad, unit(qd0.shape), (1e-2, 3e-3, 1e-3), R, rtol, noise)  # fmt: skip
    names = ["action_strength"] + (["contact_ke", "contact_kd", "contact_kf", "contact_mu"] if contact_params else [])
    for k in names:
        h = 0.01 * env.nominal_params[k]
        fp = lambda p, k=k: rollout_return(env, td0, acts0, state0, {**params0, k: p})  # noqa: E731
        ones = torch.ones_like(params0[k])
        directional_check(k, fp, params0[k], params[k].grad, ones, (h, h / 3, h / 10), R, rtol, noise)

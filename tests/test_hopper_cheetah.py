"""Hopper and Cheetah (planar, Newton Featherstone + own ground contact): specs, gradients, stability (CPU).

The finite-difference checks follow ``tests/test_ant_humanoid.py``: autograd against central
differences of the summed return of a short open-loop rollout along random unit directions, in
float32, with an absolute tolerance at the rounding floor ``(3 sigma + 8 eps32 |R|) / h`` (``sigma``
the measured scatter of the return under 1e-6 perturbations) and agreement at any of three step
sizes accepted. In-air checks lift the robot 2 m; the contact checks start from a state settled
on the ground with small actions, so the contact set barely changes over the horizon.
"""

from __future__ import annotations

import math

import pytest
import torch
from fd_helpers import fd_suite, grad_norm_open_loop, make_test_env
from torchrl.envs.utils import check_env_specs

from torchrl_shac.envs import list_envs

ENVS = ["hopper", "cheetah"]
ROOT = 3  # planar root dofs: x, z, pitch
_FD_LAYOUT = {"joints_from": ROOT, "root_label": "root x/z/pitch"}


def _settle(env, steps):
    td = env.reset()
    with torch.no_grad():
        for _ in range(steps):
            td["action"] = torch.zeros(env.num_envs, env.action_dim)
            td = env.step(td)["next"]
    return td


# --------------------------------------------------------------------------------------------- basics


@pytest.mark.parametrize("name", ENVS)
def test_registered_and_specs(name):
    assert name in list_envs()
    env = make_test_env(name)
    check_env_specs(env)
    td = env.reset()
    assert td["observation"].shape == (2, env.observation_dim)
    assert td["state", "joint_q"].shape == (2, ROOT + env.action_dim)
    assert td["state", "joint_qd"].shape == (2, ROOT + env.action_dim)
    assert set(env.param_keys) == {"action_strength", "contact_ke", "contact_kd", "contact_kf", "contact_mu"}


@pytest.mark.parametrize(
    "name, dims, nominal",
    [
        ("hopper", (11, 3, 16), {"action_strength": 200.0, "contact_ke": 2e4, "contact_kd": 1e3, "contact_kf": 1e3,
                                 "contact_mu": 0.9}),
        ("cheetah", (17, 6, 16), {"action_strength": 200.0, "contact_ke": 2e4, "contact_kd": 1e3, "contact_kf": 1e3,
                                  "contact_mu": 1.0}),
    ],
)  # fmt: skip
def test_diffrl_constants(name, dims, nominal):
    env = make_test_env(name, stochastic_init=False)
    assert (env.observation_dim, env.action_dim, env.substeps) == dims
    assert env.frame_dt == pytest.approx(1 / 60) and env.episode_length == 1000
    assert env.nominal_params == pytest.approx(nominal)
    b = env.sim.template
    n = b.joint_dof_count
    assert list(b.joint_dof_dim[0]) == [2, 1]  # D6 root: slide x, slide z, pitch
    if name == "hopper":
        assert sum(b.body_mass) == pytest.approx(15.8, rel=1e-2)
        assert b.joint_armature == pytest.approx([1.0] * n)
        assert b.joint_damping == pytest.approx([10.0] * 3 + [12.0] * 3)
        assert list(b.joint_X_p[0])[:3] == pytest.approx([0.0, 0.0, 1.25])  # pitch about the torso centre
    else:
        assert b.joint_armature == pytest.approx([0.1] * n)
        assert b.joint_damping == pytest.approx([10.0] * 3 + [16.0, 14.5, 13.0, 14.5, 13.0, 11.5])
        assert b.joint_stiffness == pytest.approx([0.0] * 3 + [240.0, 180.0, 120.0, 180.0, 120.0, 60.0])
        assert b.joint_limit_lower[3:] == pytest.approx([-0.52, -0.785, -0.4, -1.5, -1.2, -3.1])
        assert b.joint_limit_upper[3:] == pytest.approx([1.05, 0.785, 0.785, 0.8, 1.1, -0.3])


@pytest.mark.parametrize("name", ENVS)
def test_start_observation_layout(name):
    env = make_test_env(name, stochastic_init=False)
    td = env.reset()
    obs, q = td["observation"][0], td["state", "joint_q"][0]
    assert torch.equal(obs[: env.n_coords - 1], q[1:])
    assert torch.allclose(obs[env.n_coords - 1 :], torch.zeros(env.n_dofs))
    assert float(env.root_height(td["state"])[0]) == pytest.approx(1.25 if name == "hopper" else 0.8)


def test_stochastic_init_ranges():
    env = make_test_env("hopper", num_envs=64)
    td = env.reset()
    q, qd = td["state", "joint_q"], td["state", "joint_qd"]
    assert q.abs().max() <= 0.05 + 1e-6 and q.abs().max() > 0.04
    assert qd.abs().max() <= 0.05 + 1e-6
    env = make_test_env("cheetah", num_envs=64)
    td = env.reset()
    q, qd = td["state", "joint_q"], td["state", "joint_qd"]
    assert (q - env._start_q).abs().max() <= 0.1 + 1e-6
    assert qd.abs().max() <= 0.25 + 1e-6


@pytest.mark.parametrize("name", ENVS)
def test_reward_and_termination(name):
    env = make_test_env(name, stochastic_init=False)
    td = env.reset()
    a = torch.full((2, env.action_dim), 0.5)
    td["action"] = a
    out = env.step(td)["next"]
    assert not out["terminated"].any()
    obs, r = out["observation"], out["reward"][:, 0]
    if name == "hopper":
        d = torch.clamp(obs[:, 0] + 0.3, -1.0, 0.3)
        expected = obs[:, 5] + torch.where(d < 0, -200 * d**2, d) + 1 - obs[:, 1] ** 2 / (math.pi / 6) ** 2
        expected = expected - 0.1 * (a**2).sum(-1)
    else:
        expected = obs[:, 8] - 0.1 * (a**2).sum(-1)
    assert torch.allclose(r, expected, atol=1e-5)
    state = {k: out["state", k] for k in env.state_keys}
    low = obs.clone()
    low[:, 0] = -0.5  # torso 0.5 m below its start height
    assert env._compute_terminated(low, state).all() == (name == "hopper")
    assert not env._compute_terminated(obs, state).any()


@pytest.mark.parametrize("name", ENVS)
def test_contact_supports_weight(name):
    env = make_test_env(name, stochastic_init=False)
    td = _settle(env, 60)
    f = env.contact_forces(td["state"], td["params"])
    weight = sum(env.sim.template.body_mass) * 9.81
    assert torch.allclose(f[..., 2].sum(-1), torch.full((2,), weight), rtol=0.03)


# --------------------------------------------------------------------------------------------- gradients


@pytest.mark.parametrize("name", ENVS)
def test_gradients_match_finite_differences_in_air(name):
    env = make_test_env(name)
    td0 = env.reset()
    q = td0["state", "joint_q"].clone()
    q[:, 1] += 2.0
    td0["state", "joint_q"] = q
    fd_suite(env, td0, 4, amp=0.5, rtol=2e-2, gen=torch.Generator().manual_seed(0),
             contact_params=False, **_FD_LAYOUT)  # fmt: skip


@pytest.mark.parametrize("name", ENVS)
def test_gradients_match_finite_differences_in_contact(name):
    env = make_test_env(name)
    td0 = _settle(env, 30)
    assert (env.contact_forces(td0["state"], td0["params"])[..., 2].sum(-1) > 0).all()
    fd_suite(env, td0, 4, amp=0.1, rtol=5e-2, gen=torch.Generator().manual_seed(0),
             contact_params=True, **_FD_LAYOUT)  # fmt: skip


@pytest.mark.parametrize("name", ENVS)
def test_32_step_gradient_is_finite_and_close_to_8_step(name):
    n = 2
    env = make_test_env(name, num_envs=n)
    td0 = env.reset()
    with torch.no_grad():
        for _ in range(10):
            td0["action"] = torch.zeros(n, env.action_dim)
            td0 = env.step_and_maybe_reset(td0)[1]
    actions = torch.rand(32, n, env.action_dim, generator=torch.Generator().manual_seed(3)) * 2 - 1
    g8 = grad_norm_open_loop(env, td0, actions[:8])
    g32 = grad_norm_open_loop(env, td0, actions)
    print(f"{name}: |g8| = {g8:.4g}, |g32| = {g32:.4g}")
    assert math.isfinite(g32) and g8 > 0
    # healthy: 5-12x here, 2-18x in docs/gradients.md; the explicit-contact blow-up was 2.5e3-4.7e3
    assert 0.5 < g32 / g8 < 100, (g8, g32)
    assert env.num_nonfinite_grads == 0


# --------------------------------------------------------------------------------------------- stability


@pytest.mark.parametrize("name", ENVS)
def test_random_actions_stay_finite(name):
    env = make_test_env(name, num_envs=4)
    gen = torch.Generator().manual_seed(0)
    td = env.reset()
    worst = 0.0
    with torch.no_grad():
        for _ in range(100):
            td["action"] = torch.rand(env.num_envs, env.action_dim, generator=gen) * 2 - 1
            td, td_next = env.step_and_maybe_reset(td)
            obs, rew = td["next", "observation"], td["next", "reward"]
            assert torch.isfinite(obs).all() and torch.isfinite(rew).all()
            worst = max(worst, float(obs.abs().max()))
            td = td_next
    assert env.num_nonfinite_resets == 0
    assert worst < 1e3

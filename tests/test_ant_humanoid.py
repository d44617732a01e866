"""Ant and Humanoid (Newton Featherstone + own ground contact): specs, gradients, stability (CPU).

The finite-difference checks compare autograd with central differences of the summed return of a
short open-loop rollout along random unit directions. Everything runs in float32, so the rounding
of the return bounds what a difference quotient can resolve. The absolute tolerance is that
rounding floor, ``(3 sigma + 8 eps32 |R|) / h``, where ``sigma`` is the scatter of the return
under perturbations of 1e-6 (measured: about 1 ulp for the Ant and 15 ulp for the Humanoid, whose
144 substeps accumulate more rounding). Penalty contact is only piecewise smooth (the damper switches on at
touch-down), so the contact checks start from states whose contact set does not change much over
the horizon (a settled Ant; a Humanoid lowered onto its feet while moving forward and down) and
accept agreement at any of three step sizes.
"""

from __future__ import annotations

import math

import pytest
import torch
from fd_helpers import fd_suite, grad_norm_open_loop, make_test_env
from torchrl.envs.utils import check_env_specs, step_mdp

from torchrl_shac.envs import list_envs, make_env
from torchrl_shac.envs.locomotion import quat_from_angle_axis, quat_mul, quat_rotate

ENVS = ["ant", "humanoid"]
#: FREE root: position (3), quaternion (4), then the joint angles
_FD_LAYOUT = {"joints_from": 7, "root_label": "root position"}


# --------------------------------------------------------------------------------------------- basics


@pytest.mark.parametrize("name", ENVS)
def test_registered_and_specs(name):
    assert name in list_envs()
    env = make_test_env(name)
    check_env_specs(env)
    td = env.reset()
    assert td["observation"].shape == (2, env.observation_dim)
    assert td["state", "joint_q"].shape == (2, 7 + env.action_dim)
    assert td["state", "joint_qd"].shape == (2, 6 + env.action_dim)
    assert set(env.param_keys) == {"action_strength", "contact_ke", "contact_kd", "contact_kf", "contact_mu"}


@pytest.mark.parametrize(
    "name, dims, nominal",
    [
        ("ant", (37, 8, 16), {"action_strength": 200.0, "contact_ke": 4e4, "contact_kd": 1e4, "contact_kf": 3e3,
                              "contact_mu": 0.75}),
        ("humanoid", (76, 21, 48), {"action_strength": 0.35, "contact_ke": 2e4, "contact_kd": 5e3,
                                    "contact_kf": 1e3, "contact_mu": 0.75}),
    ],
)  # fmt: skip
def test_diffrl_constants(name, dims, nominal):
    env = make_test_env(name, stochastic_init=False)
    assert (env.observation_dim, env.action_dim, env.substeps) == dims
    assert env.frame_dt == pytest.approx(1 / 60) and env.episode_length == 1000
    assert env.nominal_params == pytest.approx(nominal)
    if name == "ant":
        assert sum(env.sim.template.body_mass) == pytest.approx(182.2, rel=1e-2)  # density 1000


@pytest.mark.parametrize("name", ENVS)
def test_start_observation_layout(name):
    env = make_test_env(name, stochastic_init=False)
    obs = env.reset()["observation"][0]
    n = env.action_dim
    assert obs[0] == pytest.approx(env.start_height)
    assert torch.allclose(obs[1:5], torch.tensor([0.0, 0.0, 0.0, 1.0]))
    assert torch.allclose(obs[5:11], torch.zeros(6))
    assert torch.allclose(obs[11 : 11 + n], torch.tensor(env.start_joint_q, dtype=torch.float32))
    assert obs[11 + 2 * n] == pytest.approx(1.0)  # up
    assert obs[12 + 2 * n] == pytest.approx(1.0)  # heading towards +x
    assert torch.allclose(obs[13 + 2 * n :], torch.zeros(n))


def torch_observation(env, state, action):
    """The observation formula of ``torchrl_shac.envs.locomotion`` (module docstring) in torch: the
    reference ``observation_kernel`` is checked against."""
    q, qd = state["joint_q"], state["joint_qd"]
    pos, rot = q[:, 0:3], q[:, 3:7]
    v_com, omega = qd[:, 0:3], qd[:, 3:6]
    com = torch.as_tensor(env.sim.body_com[0], dtype=torch.float32).expand_as(pos)
    v_origin = v_com - torch.cross(omega, quat_rotate(rot, com), dim=-1)  # the torso origin's velocity
    to_target = env._target + env._start_pos - pos
    to_target = torch.stack([to_target[:, 0], to_target[:, 1], torch.zeros_like(to_target[:, 2])], dim=-1)
    target_dir = torch.nn.functional.normalize(to_target, dim=-1)
    up = quat_rotate(rot, torch.tensor([0.0, 0.0, 1.0]).expand_as(pos))
    heading = quat_rotate(rot, torch.tensor([1.0, 0.0, 0.0]).expand_as(pos))
    return torch.cat([pos[:, 2:3], rot, v_origin, omega, q[:, 7:], env.joint_vel_obs_scaling * qd[:, 6:],
                      up[:, 2:3], (heading * target_dir).sum(-1, keepdim=True), action], dim=-1)


def test_reset_observation_is_the_kernel_formula():
    env = make_test_env("ant", num_envs=5, seed=2)
    td = env.reset()
    zero = torch.zeros(5, env.action_dim)
    assert torch.allclose(td["observation"], torch_observation(env, td["state"], zero), atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("name", ENVS)
def test_step_observation_kernel_matches_torch_formula(name):
    """A step's observation comes from ``observation_kernel`` (on the physics tape); it equals the
    formula written in torch, and so do its gradients."""
    env = make_test_env(name, num_envs=3, seed=4)
    td = env.reset()
    gen = torch.Generator().manual_seed(0)
    for _ in range(5):  # a moving, rotated state
        td["action"] = 2 * torch.rand(3, env.action_dim, generator=gen) - 1
        td = step_mdp(env.step(td))
    action = (2 * torch.rand(3, env.action_dim, generator=gen) - 1).requires_grad_(True)
    td["action"] = action
    td["state", "joint_q"] = td["state", "joint_q"].clone().requires_grad_(True)
    out = env.step(td)["next"]
    reference = torch_observation(env, out["state"], action)
    assert torch.allclose(out["observation"], reference, atol=1e-5, rtol=1e-5)
    w = torch.randn(reference.shape, generator=gen)
    g_kernel = torch.autograd.grad((out["observation"] * w).sum(), [action, td["state", "joint_q"]])
    td2 = td.clone(False)
    td2["state", "joint_q"] = td["state", "joint_q"].detach().clone().requires_grad_(True)
    a2 = action.detach().clone().requires_grad_(True)
    td2["action"] = a2
    st = env.step(td2)["next", "state"]
    ref2 = torch_observation(env, st, a2)
    g_torch = torch.autograd.grad((ref2 * w).sum(), [a2, td2["state", "joint_q"]])
    for gk, gt in zip(g_kernel, g_torch, strict=True):
        assert torch.allclose(gk, gt, atol=1e-4, rtol=1e-4)


def test_stochastic_init_ranges():
    env = make_test_env("ant", num_envs=64)
    q, qd = env.reset()["state", "joint_q"], env.reset()["state", "joint_qd"]
    assert (q[:, :3] - torch.tensor([0.0, 0.0, 0.75])).abs().max() <= 0.1 + 1e-6
    assert torch.allclose(q[:, 3:7].norm(dim=-1), torch.ones(64), atol=1e-5)
    assert q[:, 6].min() >= math.cos(math.pi / 48) - 1e-6  # rotation angle <= pi/24
    start = torch.tensor(env.start_joint_q)
    assert (q[:, 7:] - start).abs().max() <= 0.2 + 1e-6 and (q[:, 7:] - start).abs().max() > 0.15
    assert qd.abs().max() <= 0.25 + 1e-6


@pytest.mark.parametrize("name", ENVS)
def test_initial_state_kernel_matches_the_torch_formula(name):
    """``initial_state_kernel`` (one launch per reset) against DiffRL's perturbation written in torch,
    from the same ``U(-1, 1)`` draw; and zero noise gives the nominal start exactly."""
    env = make_test_env(name, num_envs=16)
    init = env._sample_initial_state(16, torch.Generator().manual_seed(3))
    nq, nd = env.n_coords, env.n_dofs
    noise = -1.0 + 2.0 * torch.rand((16, nq + nd), generator=torch.Generator().manual_seed(3))
    q0 = env._start_q.clone()
    angle = (math.pi / 24.0) * noise[:, 3]
    axis = torch.nn.functional.normalize(noise[:, 4:7], dim=-1)
    rot = quat_mul(q0[3:7].expand(16, 4), quat_from_angle_axis(angle, axis))
    expected_q = torch.cat([q0[:3] + 0.1 * noise[:, :3], rot, q0[7:] + 0.2 * noise[:, 7:nq]], dim=-1)
    torch.testing.assert_close(init["joint_q"], expected_q, atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(init["joint_qd"], 0.25 * noise[:, nq:], atol=1e-7, rtol=1e-6)
    nominal = make_test_env(name, num_envs=3, stochastic_init=False)._sample_initial_state(3, torch.Generator())
    assert torch.equal(nominal["joint_q"], q0.expand(3, -1)) and not nominal["joint_qd"].any()


@pytest.mark.parametrize("name", ENVS)
def test_termination_and_reward_at_start(name):
    env = make_test_env(name, stochastic_init=False)
    td = env.reset()
    td["action"] = torch.zeros(2, env.action_dim)
    out = env.step(td)["next"]
    assert not out["terminated"].any()
    obs = out["observation"]
    r = out["reward"][:, 0]
    if name == "ant":
        expected = obs[:, 5] + 0.1 * obs[:, 27] + obs[:, 28] + obs[:, 0] - 0.27
    else:
        d = torch.clamp(obs[:, 0] - 0.84, -1.0, 0.1)
        expected = obs[:, 5] + 0.1 * obs[:, 53] + obs[:, 54] + torch.where(d < 0, -200 * d**2, 10 * d)
    assert torch.allclose(r, expected, atol=1e-5)
    # a torso below the termination height terminates (rule checked on the observation: a state
    # that low would be pushed back up by the penetrating legs within the step)
    low = obs.clone()
    low[:, 0] = env.termination_height - 0.05
    state = {k: out["state", k] for k in env.state_keys}
    assert env._compute_terminated(low, state).all()
    assert not env._compute_terminated(obs, state).any()
    if name == "humanoid":  # DiffRL's invalid-value reset: like a non-finite world, reward 0
        bad = dict(state, joint_qd=torch.full_like(state["joint_qd"], 2e6))
        assert env._invalid_state(bad).all() and not env._invalid_state(state).any()
        assert not env._compute_terminated(obs, bad).any(), "the rule is the invalid-state reset's, not a termination"


def test_humanoid_invalid_state_is_reset_with_reward_zero_without_early_termination():
    env = make_test_env("humanoid", stochastic_init=False, early_termination=False)
    td = env.reset()
    td["action"] = torch.zeros(2, env.action_dim)
    td["state", "joint_qd"][0] = 2e6  # world 0 exploded (finite, but beyond DiffRL's 1e6)
    before = env.num_nonfinite_resets
    out = env.step(td)["next"]
    assert out["terminated"][:, 0].tolist() == [True, False]
    assert out["reward"][0, 0].item() == 0.0 and out["reward"][1, 0].item() != 0.0
    assert (out["observation"][0] == 0).all()
    assert env.num_nonfinite_resets == before + 1


def test_contact_supports_weight_and_params_are_per_world():
    env = make_test_env("ant", stochastic_init=False)
    env.set_physics_params(contact_ke=torch.tensor([4e4, 1e4]))
    td = env.reset()
    with torch.no_grad():
        for _ in range(30):
            td["action"] = torch.zeros(2, 8)
            td = env.step(td)["next"]
    f = env.contact_forces(td["state"], td["params"])
    weight = sum(env.sim.template.body_mass) * 9.81
    assert torch.allclose(f[..., 2].sum(-1), torch.full((2,), weight), rtol=0.03)
    h = td["observation"][:, 0]
    assert h[1] < h[0] - 5e-3  # the softer ground lets the ant sink deeper


# --------------------------------------------------------------------------------------------- gradients


@pytest.mark.parametrize("name, T", [("ant", 4), ("humanoid", 3)])
def test_gradients_match_finite_differences_in_air(name, T):
    env = make_test_env(name)
    td0 = env.reset()
    q = td0["state", "joint_q"].clone()
    q[:, 2] += 3.0
    td0["state", "joint_q"] = q
    fd_suite(env, td0, T, amp=0.5, rtol=2e-2, gen=torch.Generator().manual_seed(0),
             contact_params=False, **_FD_LAYOUT)  # fmt: skip


@pytest.mark.parametrize("name, T", [("ant", 4), ("humanoid", 3)])
def test_gradients_match_finite_differences_in_contact(name, T):
    gen = torch.Generator().manual_seed(0)
    if name == "ant":  # settled on its feet from the nominal start (a state that no random draw moves)
        env = make_test_env(name, stochastic_init=False)
        td0 = env.reset()
        with torch.no_grad():
            for _ in range(60):
                td0["action"] = torch.zeros(2, env.action_dim)
                td0 = env.step(td0)["next"]
    else:  # lowered onto its feet, moving forward and down (feet slide, dampers engage)
        env = make_test_env(name, stochastic_init=False)
        td0 = env.reset()
        q = td0["state", "joint_q"].clone()
        q[:, 2] -= 0.07
        td0["state", "joint_q"] = q
        qd = td0["state", "joint_qd"].clone()
        qd[:, 0] = 0.5
        qd[:, 2] = -0.3
        td0["state", "joint_qd"] = qd
    assert (env.contact_forces(td0["state"], td0["params"])[..., 2].sum(-1) > 0).all()
    fd_suite(env, td0, T, amp=0.2, rtol=5e-2, gen=gen, contact_params=True, **_FD_LAYOUT)


def test_translation_invariance_of_the_gradient_in_contact():
    """Shifting the ant horizontally shifts its trajectory: d x_T / d x_0 = 1, d y_T / d x_0 = 0.

    Exact on flat ground, and sensitive to the adjoint of the RNEA pass with external forces
    (Newton 1.8's ``eval_rigid_tau`` rewrites its input wrenches, which gave 5 % errors here).
    """
    env = make_test_env("ant")
    td = env.reset()
    with torch.no_grad():
        for _ in range(20):
            td["action"] = torch.zeros(2, 8)
            td = env.step(td)["next"]
    q = td["state", "joint_q"].detach().clone().requires_grad_(True)
    x = td.clone(False)
    x["state", "joint_q"] = q
    for t in range(3):
        x["action"] = torch.full((2, 8), 0.3 * (-1) ** t)
        x = env.step(x)["next"].exclude("reward", "done", "terminated", "truncated")
    assert (env.contact_forces(x["state"], x["params"])[..., 2].sum(-1) > 0).all()
    (g,) = torch.autograd.grad(x["state", "joint_q"][:, 0].sum(), q)
    assert torch.allclose(g[:, 0], torch.ones(2), atol=2e-3)
    assert torch.allclose(g[:, 1], torch.zeros(2), atol=2e-3)


@pytest.mark.parametrize("name, n", [("ant", 4), ("humanoid", 2)])
def test_32_step_gradient_is_finite_and_close_to_8_step(name, n):
    env = make_test_env(name, num_envs=n)
    td0 = env.reset()
    with torch.no_grad():
        for _ in range(10):
            td0["action"] = torch.zeros(n, env.action_dim)
            td0 = env.step_and_maybe_reset(td0)[1]
    gen = torch.Generator().manual_seed(3)
    actions = torch.rand(32, n, env.action_dim, generator=gen) * 2 - 1
    g8 = grad_norm_open_loop(env, td0, actions[:8])
    g32 = grad_norm_open_loop(env, td0, actions)
    print(f"{name}: |g8| = {g8:.4g}, |g32| = {g32:.4g}")
    assert math.isfinite(g32) and g8 > 0
    # healthy: 5-12x here, 2-18x in docs/gradients.md; the explicit-contact blow-up was 2.5e3-4.7e3
    assert 0.5 < g32 / g8 < 100, (g8, g32)
    assert env.num_nonfinite_grads == 0


# --------------------------------------------------------------------------------------------- stability


def _random_rollout(env, steps, gen):
    td = env.reset()
    worst = 0.0
    with torch.no_grad():
        for _ in range(steps):
            td["action"] = torch.rand(env.num_envs, env.action_dim, generator=gen) * 2 - 1
            td, td_next = env.step_and_maybe_reset(td)
            obs, rew = td["next", "observation"], td["next", "reward"]
            assert torch.isfinite(obs).all() and torch.isfinite(rew).all()
            worst = max(worst, float(obs.abs().max()))
            td = td_next
    return worst


@pytest.mark.parametrize("name, n, steps", [("ant", 4, 120), ("humanoid", 2, 60)])
def test_random_actions_stay_finite(name, n, steps):
    env = make_test_env(name, num_envs=n)
    worst = _random_rollout(env, steps, torch.Generator().manual_seed(0))
    assert env.num_nonfinite_resets == 0
    assert worst < 1e3


@pytest.mark.slow
@pytest.mark.parametrize("name", ENVS)
def test_random_actions_256_worlds_1000_steps(name):
    env = make_test_env(name, num_envs=256)
    _random_rollout(env, 1000, torch.Generator().manual_seed(0))
    assert env.num_nonfinite_resets == 0


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@pytest.mark.parametrize("name", ENVS)
def test_gpu_step_and_backward(name):
    env = make_env(name, num_envs=8, device="cuda:0", seed=0)
    td = env.reset()
    a = torch.zeros(8, env.action_dim, device="cuda:0", requires_grad=True)
    td["action"] = a
    out = env.step(td)
    out["next", "reward"].sum().backward()
    assert torch.isfinite(a.grad).all()
    cpu = make_test_env(name, num_envs=8, seed=0)
    tdc = cpu.reset()
    tdc["state", "joint_q"] = td["state", "joint_q"].cpu()
    tdc["state", "joint_qd"] = td["state", "joint_qd"].cpu()
    tdc["action"] = torch.zeros(8, env.action_dim)
    outc = cpu.step(tdc)
    assert torch.allclose(outc["next", "state", "joint_q"], out["next", "state", "joint_q"].cpu(), atol=1e-4)

"""The WarpEnv contract, tested on Cartpole swing-up (CPU)."""

from __future__ import annotations

import pytest
import torch
from tensordict.nn import TensorDictModule
from torchrl.envs.utils import check_env_specs, step_mdp

from torchrl_shac.envs import CartpoleSwingUpEnv, list_envs, make_env

N = 3


def _env(**kw) -> CartpoleSwingUpEnv:
    kw.setdefault("seed", 0)
    kw.setdefault("device", "cpu")
    return make_env("cartpole_swingup", num_envs=kw.pop("num_envs", N), **kw)


def _open_loop_return(env, td0, actions: torch.Tensor) -> torch.Tensor:
    """Sum of rewards of an open-loop rollout from ``td0`` (actions ``[N, H, act]``)."""
    td = td0
    ret = torch.zeros(env.num_envs)
    for t in range(actions.shape[1]):
        td = td.clone(False)
        td["action"] = actions[:, t]
        td = env.step(td)
        ret = ret + td["next", "reward"].squeeze(-1)
        td = step_mdp(td)
    return ret


def test_registry_and_specs():
    assert "cartpole_swingup" in list_envs()
    env = _env()
    check_env_specs(env)
    td = env.reset()
    assert td["observation"].shape == (N, 5)
    assert td["state", "joint_q"].shape == (N, 2)
    assert td["params", "action_strength"].shape == (N,)
    assert torch.equal(td["params", "action_strength"], torch.full((N,), 1000.0))


@pytest.mark.parametrize(
    "kwargs, match",
    [({"num_envs": 0}, "num_envs"), ({"device": "tpu"}, "device"), ({"episode_length": 0}, "episode_length"),
     ({"requires_grad": "false"}, "requires_grad must be True or False"),
     ({"early_termination": 0}, "early_termination must be True or False"),
     ({"stochastic_init": None}, "stochastic_init must be True or False"),
     ({"seed": "1"}, "seed must be an int or None"), ({"seed": 1.5}, "seed must be an int or None")],
)
def test_bad_arguments_name_the_argument(kwargs, match):
    with pytest.raises(ValueError, match=match):
        _env(**kwargs)


def test_a_numpy_integer_seed_is_an_int_seed():
    import numpy as np

    a, b = _env(seed=np.int64(3)).reset(), _env(seed=3).reset()
    torch.testing.assert_close(a["state", "joint_q"], b["state", "joint_q"])


def test_step_checks_the_shapes_of_state_and_params():
    """A state or parameter of the wrong shape is refused by name (the kernels would read past it)."""
    env = _env(num_envs=3)
    td = env.reset()
    td["action"] = torch.zeros(3, 1)
    bad_state = td.clone()
    bad_state["state", "joint_q"] = torch.zeros(3, 1)
    with pytest.raises(ValueError, match=r"\('state', 'joint_q'\) must have shape \[3, 2\], got \(3, 1\)"):
        env.step(bad_state)
    name = next(iter(td["params"].keys()))
    bad_param = td.clone()
    bad_param["params", name] = torch.ones(3, 2)
    with pytest.raises(ValueError, match=rf"\('params', '{name}'\) must have shape \[3\].*set_physics_params"):
        env.step(bad_param)
    env.step(td)  # the right shapes pass


def test_unknown_env_name_lists_known_ones():
    with pytest.raises(ValueError, match="cartpole_swingup"):
        make_env("no_such_env", num_envs=1)


def _fd_check(env, make_inputs, h=5, eps=1e-2, rtol=3e-2):
    """Autograd vs central differences of the summed return w.r.t. a scalar input (per world)."""
    x = make_inputs(None)
    grad = torch.autograd.grad(x[0].sum(), x[1])[0]
    with torch.no_grad():
        plus = make_inputs(eps)[0]
        minus = make_inputs(-eps)[0]
    fd = (plus - minus) / (2 * eps)
    grad = grad.reshape(fd.shape)
    torch.testing.assert_close(grad, fd, rtol=rtol, atol=1e-3 * fd.abs().max().item() + 1e-4)
    assert grad.abs().max() > 1e-3, "gradient suspiciously small; the test would pass vacuously"


def test_gradient_wrt_first_action_matches_finite_differences():
    env = _env(stochastic_init=True)
    td0 = env.reset()
    torch.manual_seed(1)
    base = 0.3 * torch.randn(N, 5, 1)

    def run(delta):
        a0 = base[:, 0].clone().requires_grad_(delta is None)
        a = torch.cat([(a0 if delta is None else a0 + delta).unsqueeze(1), base[:, 1:]], 1)
        return _open_loop_return(env, td0, a), a0

    _fd_check(env, run)


def test_gradient_wrt_initial_state_matches_finite_differences():
    env = _env()
    td0 = env.reset()
    actions = 0.2 * torch.randn(N, 5, 1, generator=torch.Generator().manual_seed(2))

    def run(delta):
        th = td0["state", "joint_q"][:, 1].clone().requires_grad_(delta is None)
        q = torch.stack([td0["state", "joint_q"][:, 0], th if delta is None else th + delta], -1)
        td = td0.clone()
        td["state", "joint_q"] = q
        return _open_loop_return(env, td, actions), th

    _fd_check(env, run)


def test_gradient_wrt_physics_parameter_matches_finite_differences():
    env = _env()
    td0 = env.reset()
    actions = 0.5 * torch.ones(N, 5, 1)

    def run(delta):
        m = td0["params", "pole_mass"].clone().requires_grad_(delta is None)
        td = td0.clone()
        td["params", "pole_mass"] = m if delta is None else m + 10 * delta
        return _open_loop_return(env, td, actions), m

    x = run(None)
    grad = torch.autograd.grad(x[0].sum(), x[1])[0]
    with torch.no_grad():
        fd = (run(1e-2)[0] - run(-1e-2)[0]) / (2 * 0.1)
    torch.testing.assert_close(grad, fd, rtol=3e-2, atol=1e-4)
    assert grad.abs().max() > 1e-4


def test_rollout_gradient_reaches_policy_parameters():
    env = _env()
    net = torch.nn.Sequential(torch.nn.Linear(5, 16), torch.nn.Tanh(), torch.nn.Linear(16, 1), torch.nn.Tanh())
    policy = TensorDictModule(net, in_keys=["observation"], out_keys=["action"])
    rollout = env.rollout(8, policy, break_when_any_done=False)
    assert rollout.batch_size == (N, 8)
    loss = -rollout["next", "reward"].mean()
    loss.backward()
    grads = [p.grad for p in net.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert sum(g.abs().sum() for g in grads) > 0


def test_partial_reset_keeps_graph_of_other_worlds():
    env = _env()
    td = env.reset()
    a0 = torch.full((N, 1), 0.3, requires_grad=True)
    td["action"] = a0
    td = step_mdp(env.step(td))
    mask = torch.tensor([True] + [False] * (N - 1)).unsqueeze(-1)
    td["_reset"] = mask
    td = env.reset(td)
    td["action"] = torch.zeros(N, 1)
    td = env.step(td)
    (g,) = torch.autograd.grad(td["next", "reward"].sum(), a0)
    assert g[0].item() == 0.0, "the reset world must not depend on its pre-reset action"
    assert (g[1:].abs() > 0).all(), "the other worlds must keep their graph through the reset"


def test_same_seed_same_trajectory_and_different_seed_differs():
    def traj(seed):
        return _rollout_obs(_env(seed=seed))

    assert torch.equal(traj(3), traj(3))
    assert not torch.equal(traj(3), traj(4))


def _rollout_obs(env):
    with torch.no_grad():
        td = env.reset()
        obs = [td["observation"]]
        for _ in range(10):
            td["action"] = torch.sin(td["observation"][:, :1] * 3.0)
            td = step_mdp(env.step(td))
            obs.append(td["observation"])
    return torch.stack(obs)


def test_restart_from_cloned_tensordict_is_identical():
    env = _env()
    net = torch.nn.Sequential(torch.nn.Linear(5, 8), torch.nn.Tanh(), torch.nn.Linear(8, 1), torch.nn.Tanh())
    policy = TensorDictModule(net, in_keys=["observation"], out_keys=["action"])
    td = env.reset()
    with torch.no_grad():
        warm = env.rollout(7, policy, break_when_any_done=False, tensordict=td, auto_reset=False)
    start = step_mdp(warm[..., -1]).clone()
    r1 = env.rollout(12, policy, break_when_any_done=False, tensordict=start.clone(), auto_reset=False)
    r2 = env.rollout(12, policy, break_when_any_done=False, tensordict=start.clone(), auto_reset=False)
    assert torch.equal(r1["next", "observation"], r2["next", "observation"])
    assert torch.equal(r1["next", "reward"], r2["next", "reward"])


def test_no_grad_path_matches_grad_path():
    env = _env()
    td = env.reset()
    a = torch.linspace(-1, 1, N).unsqueeze(-1)
    td_grad = td.clone()
    td_grad["action"] = a.clone().requires_grad_(True)
    out_grad = env.step(td_grad)
    assert out_grad["next", "reward"].requires_grad
    td_fast = td.clone()
    td_fast["action"] = a.clone()
    with torch.no_grad():
        out_fast = env.step(td_fast)
    assert not out_fast["next", "reward"].requires_grad
    for key in [("next", "reward"), ("next", "observation"), ("next", "state", "joint_q")]:
        assert torch.equal(out_grad[key].detach(), out_fast[key])
    env_nograd = _env(requires_grad=False)
    td_ng = td.clone()
    td_ng["action"] = a.clone().requires_grad_(True)
    out_ng = env_nograd.step(td_ng)
    assert not out_ng["next", "reward"].requires_grad
    assert torch.equal(out_ng["next", "reward"], out_fast["next", "reward"])


def test_gradients_only_for_inputs_that_ask_for_them():
    """Parameters that do not require grad get no Warp gradient buffer and no gradient; the action
    gradient is the same either way; a parameter that requires grad gets one."""
    env = _env()
    td = env.reset()
    a = torch.linspace(-1, 1, N).unsqueeze(-1)
    grads = []
    for with_param_grad in (False, True):
        x = td.clone()
        x["action"] = a.clone().requires_grad_(True)
        p = x["params", "pole_mass"].clone().requires_grad_(with_param_grad)
        x["params", "pole_mass"] = p
        env.step(x)["next", "reward"].sum().backward()
        grads.append(x["action"].grad)
        assert (p.grad is not None) == with_param_grad
        if with_param_grad:
            assert torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0
    assert torch.allclose(grads[0], grads[1])


def test_truncation_and_auto_reset():
    env = _env(episode_length=4)
    with torch.no_grad():
        r = env.rollout(6, break_when_any_done=False)
    trunc = r["next", "truncated"].squeeze(-1)
    assert trunc[:, 3].all() and not trunc[:, :3].any()
    assert (r["step_count"][:, 4].squeeze(-1) == 0).all(), "worlds restart after truncation"
    assert not r["next", "terminated"].any()


def test_nonfinite_world_is_reset_counted_and_isolated():
    env = _env()
    td = env.reset()
    qd = td["state", "joint_qd"].clone()
    qd[1, 0] = float("nan")
    td["state", "joint_qd"] = qd
    a = torch.full((N, 1), 0.5, requires_grad=True)
    td["action"] = a
    out = env.step(td)
    nxt = out["next"]
    assert nxt["info", "nonfinite"].squeeze(-1).tolist() == [False, True, False]
    assert nxt["terminated"][1].item() and nxt["done"][1].item()
    assert torch.isfinite(nxt["reward"]).all() and nxt["reward"][1].item() == 0.0
    assert torch.isfinite(nxt["observation"]).all()
    assert env.num_nonfinite_resets == 1
    (g,) = torch.autograd.grad(nxt["reward"].sum() + nxt["observation"].sum(), a)
    assert torch.isfinite(g).all()
    assert g[1].item() == 0.0 and (g[[0, 2]].abs() > 0).all()
    # the next auto-reset restarts the flagged world
    td = env.step_mdp(out)
    td = env.reset(td.set("_reset", nxt["done"].clone()))
    assert torch.isfinite(td["state", "joint_qd"]).all()


def test_physics_params_from_setter_and_reset_tensordict():
    env = _env()
    env.set_physics_params(gravity=torch.tensor([1.0, 2.0, 3.0]), cart_mass=5.0)
    td = env.reset()
    assert td["params", "gravity"].tolist() == [1.0, 2.0, 3.0]
    assert td["params", "cart_mass"].tolist() == [5.0] * N
    td2 = env.reset(td.select("params").clone().set(("params", "gravity"), torch.full((N,), 7.0)))
    assert td2["params", "gravity"].tolist() == [7.0] * N
    env.reset_physics_params()
    assert env.reset()["params", "gravity"].tolist() == pytest.approx([9.81] * N)
    with pytest.raises(KeyError, match="contact_ke"):
        env.set_physics_params(contact_ke=1.0)
    with pytest.raises(ValueError, match="broadcastable"):
        env.set_physics_params(gravity=torch.ones(N + 1))
    with pytest.raises(ValueError, match="action must have shape"):
        env.step(env.reset().set("action", torch.zeros(N, 2)))


def test_params_stay_through_auto_reset():
    env = _env(episode_length=3)
    env.set_physics_params(gravity=4.0)
    with torch.no_grad():
        r = env.rollout(7, break_when_any_done=False)
        assert (r["params", "gravity"] == 4.0).all()
        td = env.reset()
        td["params", "gravity"] = torch.tensor([1.0, 2.0, 3.0])
        r = env.rollout(7, break_when_any_done=False, tensordict=td, auto_reset=False)
    assert r["next", "done"][:, 2].all(), "the worlds auto-reset inside the rollout"
    assert r["params", "gravity"].tolist() == [[1.0] * 7, [2.0] * 7, [3.0] * 7]
    assert env.reset()["params", "gravity"].tolist() == [4.0] * N, "a full reset restores the defaults"


def test_reset_done_resets_only_the_done_worlds_without_host_reads():
    from host_reads import HostReads

    env = _env()
    td = env.reset()
    td["params", "gravity"] = torch.tensor([1.0, 2.0, 3.0])
    td["action"] = torch.full((N, 1), 0.5)
    td = step_mdp(env.step(td))
    td["done"] = torch.tensor([[True], [False], [True]])
    with HostReads() as reads:
        out = env.reset_done(td)
    assert reads.count == 0 and reads.uploads == 0, (reads.sites, reads.upload_sites)
    assert out["step_count"].flatten().tolist() == [0, 1, 0]
    assert not out["done"].any() and not out["truncated"].any()
    kept = torch.tensor([False, True, False])
    assert torch.equal(out["state", "joint_q"][kept], td["state", "joint_q"][kept])
    assert torch.equal(out["observation"][kept], td["observation"][kept])
    assert not torch.equal(out["state", "joint_q"][~kept], td["state", "joint_q"][~kept])
    assert out["params", "gravity"].tolist() == [1.0, 2.0, 3.0], "each world keeps its physics parameters"
    # a reset world's observation is that of its new state
    obs = env._compute_observation({k: out["state", k] for k in env.state_keys}, torch.zeros(N, 1),
                                   {k: out["params", k] for k in env.param_keys})
    torch.testing.assert_close(out["observation"][~kept], obs[~kept])


def test_reset_through_transformed_env_honours_params():
    from torchrl.envs import ObservationNorm, TransformedEnv

    env = TransformedEnv(_env(), ObservationNorm(loc=torch.zeros(5), scale=torch.ones(5), in_keys=["observation"],
                                                 out_keys=["obs_n"], standard_normal=True))
    check_env_specs(env)
    td = env.reset()
    td["params", "gravity"] = torch.tensor([1.0, 2.0, 3.0])
    assert env.reset(td)["params", "gravity"].tolist() == [1.0, 2.0, 3.0]


if __name__ == "__main__":
    pytest.main([__file__, "-q"])


def test_a_nonfinite_gradient_is_zeroed_for_its_world_only_and_counted():
    env = _env()
    td = env.reset()
    a = torch.full((N, 1), 0.3, requires_grad=True)
    td["action"] = a
    q = env.step(td)["next", "state", "joint_q"]
    g = torch.ones_like(q)
    (ref,) = torch.autograd.grad(q, a, grad_outputs=g, retain_graph=True)
    assert (ref != 0).all()
    env2 = _env()
    td2 = env2.reset()
    a2 = torch.full((N, 1), 0.3, requires_grad=True)
    td2["action"] = a2
    q2 = env2.step(td2)["next", "state", "joint_q"]
    g2 = g.clone()
    g2[1, 0] = float("inf")
    before = env2.num_nonfinite_grads
    (got,) = torch.autograd.grad(q2, a2, grad_outputs=g2, retain_graph=True)
    assert env2.num_nonfinite_grads == before + 1
    assert got[1].item() == 0.0
    torch.testing.assert_close(got[[0, 2]], ref[[0, 2]])
    with pytest.raises(RuntimeError, match="called twice"):
        torch.autograd.grad(q2, a2, grad_outputs=g)


@pytest.mark.parametrize("name", ["cartpole_swingup", "hopper", "ant"])
def test_initial_state_noise_comes_from_the_given_generator(name):
    env = make_env(name, num_envs=3, seed=0)
    own = env._generator.get_state()
    a = env._sample_initial_state(3, torch.Generator().manual_seed(5))
    b = env._sample_initial_state(3, torch.Generator().manual_seed(5))
    c = env._sample_initial_state(3, torch.Generator().manual_seed(6))
    assert torch.equal(env._generator.get_state(), own), "the env's own generator is not drawn from"
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert any(not torch.equal(a[k], c[k]) for k in a)

"""The fused solver split over the root's subtrees (``solver_options={"parallel_subtrees": True}``)
integrates the same equations as the one-thread kernel: same trajectory, same gradients."""

from __future__ import annotations

import pytest
import torch

from torchrl_shac.envs import make_env
from torchrl_shac.envs.fused_subtrees import generate_subtree_kernel_source, subtrees


def _rollout(env, steps: int = 4):
    """From a state 12 control steps after a reset (in contact), ``steps`` steps of random actions
    with gradients to the actions, the initial state and every physics parameter."""
    g = torch.Generator().manual_seed(0)
    n = env.num_envs
    td = env.reset()
    with torch.no_grad():
        for _ in range(12):
            td["action"] = torch.rand(n, env.action_dim, generator=g) * 2 - 1
            td = env.step_and_maybe_reset(td)[1]
    params = {k: td["params", k].clone().requires_grad_(True) for k in env.param_keys}
    for k, v in params.items():
        td["params", k] = v
    q0 = td["state", "joint_q"].clone().requires_grad_(True)
    qd0 = td["state", "joint_qd"].clone().requires_grad_(True)
    td["state", "joint_q"], td["state", "joint_qd"] = q0, qd0
    actions = (torch.rand(steps, n, env.action_dim, generator=g) * 2 - 1).requires_grad_(True)
    total = 0.0
    for t in range(steps):
        td["action"] = actions[t]
        td = env.step(td)
        total = total + td["next", "reward"].sum()
        td = td["next"].exclude("reward", "done", "terminated", "truncated")
    total.backward()
    out = {"joint_q": td["state", "joint_q"].detach(), "joint_qd": td["state", "joint_qd"].detach(),
           "action": actions.grad, "joint_q0": q0.grad, "joint_qd0": qd0.grad}  # fmt: skip
    out.update({k: v.grad for k, v in params.items()})
    return out


# Humanoid: a FREE root with three unequal subtrees and multi-axis (D6) joints, whose joint-space
# inverses go through the buffers as matrices; Hopper: a root jointed to the world (x, z, pitch)
# with a single subtree (a chain). Ant (four one-axis legs) is the same code path as the Humanoid's
# one-axis joints.
@pytest.mark.parametrize("name", ["humanoid", "hopper"])
def test_same_trajectory_and_gradients_as_the_one_thread_kernel(name):
    one = make_env(name, num_envs=2, seed=3)
    split = make_env(name, num_envs=2, seed=3, solver_options={"parallel_subtrees": True})
    assert split.sim.parallel_subtrees and "subtree_up_kernel" in split.sim.source
    a, b = _rollout(one), _rollout(split)
    # the same float32 operations in the same order: the states are bit-identical
    assert torch.equal(a["joint_q"], b["joint_q"]) and torch.equal(a["joint_qd"], b["joint_qd"])
    for k in a:
        assert torch.isfinite(b[k]).all(), k
        # gradients: Warp's adjoints accumulate a body's children in another order
        scale = float(a[k].abs().max())
        assert (a[k] - b[k]).abs().max() <= 1e-4 * scale + 1e-12, k
    assert a["contact_ke"].abs().max() > 0  # in contact: the contact code's adjoint is compared too


def test_subtrees_and_generated_kernels():
    ant = make_env("ant", num_envs=1).sim.template
    assert subtrees(ant) == [[1, 2], [3, 4], [5, 6], [7, 8]]  # four legs of two bodies
    src = generate_subtree_kernel_source(ant, gear=[1.0] * 8, act_offset=6)
    for kernel in ("subtree_up_kernel", "root_kernel", "subtree_down_kernel", "contact_wrench_kernel"):
        assert f"def {kernel}(" in src
    # four legs and the torso's nine contact points: five groups of threads; (36 + 6) floats per
    # leg, and the torso contacts' summed force (6) and implicit blocks (3 + 9 + 9)
    assert "NG = 5" in src and "UP = 195" in src
    # every leg's actuators belong to its own up-function: the action is read once per dof
    assert sum(src.count(f"tau_act_{k} = action[") for k in range(8)) == 8


def test_option_is_validated():
    with pytest.raises(ValueError, match="parallel_subtrees must be True or False"):
        make_env("ant", num_envs=1, solver_options={"parallel_subtrees": "yes"})

"""The table-driven solver (``solver="table"``) against the fused one (CPU).

Both integrate the same model: the table solver's chains of single-dof virtual bodies solve the
same linear system as the fused kernel's multi-dof joint blocks, so states and gradients agree to
float32 rounding (the fused solver is itself checked against Newton and finite differences).
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from fd_helpers import (
    assert_same_gradients,
    assert_same_states,
    contact_forces_in_the_ground,
    make_test_env,
    rollout_return,
    solver_pair,
)

from torchrl_shac.envs import make_env
from torchrl_shac.envs.fused import FusedArticulatedSim
from torchrl_shac.envs.table import RobotTables, TableArticulatedSim

ROBOTS = ["ant", "humanoid", "hopper", "cheetah"]


@pytest.mark.parametrize("name, implicit", [("ant", True), ("ant", False), ("humanoid", True), ("hopper", True),
                                            ("cheetah", True)])  # fmt: skip
def test_same_states_as_fused(name, implicit):
    env = make_test_env(name, num_envs=4)
    td = env.reset()  # stochastic init: feet on or near the ground, random joint angles and rates
    q, qd = td["state", "joint_q"], td["state", "joint_qd"]
    params = {k: td["params", k] for k in env.param_keys}
    for substeps, steps in ((1, 40), (env.sim.substeps, 10)):
        actions = torch.rand(steps, 4, env.action_dim, generator=torch.Generator().manual_seed(0)) * 2 - 1
        sims = solver_pair(env, (FusedArticulatedSim, TableArticulatedSim), substeps, implicit)
        assert_same_states(sims, actions, q, qd, params)


@pytest.mark.parametrize("name, steps, rtol", [("ant", 4, 1e-4), ("humanoid", 2, 1e-2), ("cheetah", 4, 1e-4)])
def test_same_gradients_as_fused(name, steps, rtol):
    """Gradients of a short rollout's return w.r.t. the actions, the initial state and every
    physics parameter (in contact). The Humanoid's are the least well conditioned (armatures of
    0.006 beside the torso's mass): its float32 rounding differences grow most over the window."""
    assert_same_gradients(name, ("fused", "table"), steps, settle=8, rtol=rtol)


def test_recording_does_not_change_the_step():
    """Recording (for the backward, which replays each substep into the shared scratch slot) and
    not recording give the same states."""
    env = make_test_env("humanoid", num_envs=2, solver="table")
    td = env.reset()
    td["action"] = torch.rand(2, env.action_dim, generator=torch.Generator().manual_seed(0)) * 2 - 1
    with torch.no_grad():
        a = env.step(td.clone())
    b = env.step(td.clone().apply(lambda x: x.requires_grad_(True) if x.is_floating_point() else x))
    for key in ("joint_q", "joint_qd"):
        assert torch.equal(a["next", "state", key], b["next", "state", key].detach())


def test_contact_wrenches_match_fused():
    fa, fb = contact_forces_in_the_ground("humanoid", ("fused", "table"))
    assert fa.shape == fb.shape == (3, 13, 6)
    assert fa[..., 2].sum() > 0  # the ground pushes up
    assert torch.allclose(fa, fb, atol=1e-4 * float(fa.abs().max()))


def test_tables_of_the_humanoid():
    """A multi-dof joint becomes a chain of massless single-dof bodies ending in the real body."""
    env = make_test_env("humanoid", num_envs=1)
    b = env.sim.template
    t = RobotTables(b, env.gear, env.sim.act_offset)
    assert t.floating and t.nb == 1 + b.joint_dof_count - 6 == 22
    assert sorted(t.didx[1:].tolist()) == list(range(6, b.joint_dof_count))  # every joint dof once
    assert all(t.parent[v] < v for v in range(1, t.nb))  # parents first
    assert t.parent[0] == t.nb  # the world
    real = t.real[t.real >= 0]
    assert sorted(real.tolist()) == list(range(b.body_count))
    assert np.isclose(t.mass.sum(), sum(b.body_mass))
    assert (t.mass[t.real < 0] == 0).all()
    assert t.nc == env.sim.contacts.count
    assert (t.gear[t.didx >= env.sim.act_offset][1:] != 0).all()
    hopper = RobotTables(make_test_env("hopper", num_envs=1).sim.template, (1.0,) * 3, 3)
    assert not hopper.floating and hopper.prismatic[:3].tolist() == [1, 1, 0]  # slide x, slide z, pitch
    assert hopper.parent[0] == hopper.nb  # the world-attached root


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="block_dim must be None or an int"):
        make_env("ant", num_envs=1, solver="table", solver_options={"block_dim": 0})
    with pytest.raises(ValueError, match="not options of solver='table'"):
        make_env("ant", num_envs=1, solver="table", solver_options={"fast_math": True})
    env = make_test_env("humanoid", num_envs=1)
    template = copy.deepcopy(env.sim.template)
    two_axis = next(j for j in range(template.joint_count) if tuple(template.joint_dof_dim[j]) == (0, 2))
    d = template.joint_qd_start[two_axis]
    template.joint_axis[d + 1] = (0.6, 0.8, 0.0)  # no longer orthogonal to the first axis
    template.joint_axis[d] = (1.0, 0.0, 0.0)
    with pytest.raises(NotImplementedError, match="orthonormal axes"):
        RobotTables(template, env.gear, env.sim.act_offset)
    with pytest.raises(ValueError, match="gear is empty"):
        TableArticulatedSim(env.sim.template, num_envs=1, device="cpu", substeps=1, frame_dt=0.01, gear=())


def test_backward_after_other_steps_overwrote_the_scratch():
    """The scratch slot is shared by every step; the backward refills it from each substep's
    recorded input, so steps run between a window's forward and its backward change nothing."""
    env = make_test_env("ant", num_envs=2, solver="table")
    td = env.reset()
    grads = []
    for interleave in (False, True):
        actions = (torch.rand(3, 2, env.action_dim, generator=torch.Generator().manual_seed(4)) * 2 - 1)
        actions.requires_grad_(True)
        total = rollout_return(env, td, actions)
        if interleave:
            with torch.no_grad():  # overwrite the scratch with an unrelated state
                other = td.clone()
                other["action"] = torch.ones(2, env.action_dim)
                env.step(other)
        total.backward()
        grads.append(actions.grad)
    assert grads[0].abs().sum() > 0
    assert torch.equal(grads[0], grads[1])


def test_both_scratch_layouts_give_the_same_gradients(monkeypatch):
    """The scratch is laid out world-major on the CPU and entry-major on CUDA (strides only; the
    kernel's indexing is the same): the CUDA layout, forced here on the CPU, changes no bit."""
    import torchrl_shac.envs.table as table

    typed = table._typed
    grads = []
    for world_major in (True, False):
        def layout(data, grad, dtype, shape, _, wm=world_major):
            return typed(data, grad, dtype, shape, wm)

        monkeypatch.setattr(table, "_typed", layout)
        env = make_test_env("humanoid", num_envs=3, solver="table")
        actions = torch.rand(3, 3, env.action_dim, generator=torch.Generator().manual_seed(0)) * 2 - 1
        actions.requires_grad_(True)
        rollout_return(env, env.reset(), actions).backward()
        grads.append(actions.grad)
    assert grads[0].abs().sum() > 0 and torch.equal(grads[0], grads[1])

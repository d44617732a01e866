"""The level-parallel solver (``solver="levels"``) against the table-driven one (CPU).

Both integrate the same model over the same virtual bodies (:class:`~torchrl_shac.envs.table.RobotTables`);
the level solver spreads each world's substep over a thread per segment (a chain of bodies with one
child each; ``segments=False``: a thread per body) and a launch per segment level, so states and
gradients agree to float32 rounding.
"""

from __future__ import annotations

import functools

import pytest
import torch
from fd_helpers import assert_same_gradients, assert_same_states, make_test_env, solver_pair

from torchrl_shac.envs.levels import LevelArticulatedSim, LevelTables
from torchrl_shac.envs.table import RobotTables, TableArticulatedSim


@pytest.mark.parametrize("name, implicit, segments", [("ant", True, True), ("ant", False, True), ("ant", True, False),
                                                      ("humanoid", True, True), ("humanoid", True, False),
                                                      ("hopper", True, True), ("cheetah", True, True)])  # fmt: skip
def test_same_states_as_table(name, implicit, segments):
    env = make_test_env(name, num_envs=4)
    td = env.reset()  # stochastic init: feet on or near the ground, random joint angles and rates
    q, qd = td["state", "joint_q"], td["state", "joint_qd"]
    params = {k: td["params", k] for k in env.param_keys}
    steps = 6
    actions = torch.rand(steps, 4, env.action_dim, generator=torch.Generator().manual_seed(0)) * 2 - 1
    levels = functools.partial(LevelArticulatedSim, segments=segments)
    sims = solver_pair(env, (TableArticulatedSim, levels), env.sim.substeps, implicit)
    assert_same_states(sims, actions, q, qd, params)


@pytest.mark.parametrize("name, steps, rtol, segments", [
    ("ant", 3, 1e-4, True), ("ant", 3, 1e-4, False), ("humanoid", 2, 1e-2, True), ("hopper", 3, 1e-4, True),
])  # fmt: skip
def test_same_gradients_as_table(name, steps, rtol, segments):
    """Gradients of a short rollout's return w.r.t. the actions, the initial state and every
    physics parameter (in contact), through the tape of the level solver's launches."""
    assert_same_gradients(name, ("table", "levels"), steps, settle=4, rtol=rtol, options={"segments": segments})


@pytest.mark.parametrize("solver", ["levels", "fused_levels"])
def test_recording_does_not_change_the_step(solver):
    """Recording (a row set per substep) and not recording (two alternating sets) give the same states
    (both level-parallel solvers: ``tests/test_fused_levels.py`` for the second's other checks)."""
    env = make_test_env("ant", num_envs=2, solver=solver)
    td = env.reset()
    td["action"] = torch.rand(2, env.action_dim, generator=torch.Generator().manual_seed(0)) * 2 - 1
    with torch.no_grad():
        a = env.step(td.clone())
    td_rec = td.clone()
    td_rec["action"] = td["action"].clone().requires_grad_(True)
    b = env.step(td_rec)
    for k in ("joint_q", "joint_qd"):
        assert torch.equal(a["next", "state", k], b["next", "state", k].detach())


def test_level_structure_of_the_ant():
    env = make_test_env("ant", num_envs=1, solver="levels", solver_options={"segments": False})
    lt = env.sim.levels
    assert lt.level.tolist() == [0, 1, 2, 1, 2, 1, 2, 1, 2]  # torso, then hip and ankle of each leg
    assert lt.height.tolist() == [2, 1, 0, 1, 0, 1, 0, 1, 0]
    assert lt.segments == [[b] for b in range(1, 9)]  # a segment per body
    assert [c for _, c in lt.down] == [4, 4] and [c for _, c in lt.up] == [4]  # the hips' up pass
    assert sorted(lt.children[0].tolist()) == [1, 3, 5, 7]
    # first substep's kinematics (root + 2 levels), then per substep: up (hips), root, down (2 levels)
    assert env.sim.launches_per_step == 3 + env.sim.substeps * 4


@pytest.mark.parametrize("name, segments, down, root_up, per_substep", [
    ("ant", [[1, 2], [3, 4], [5, 6], [7, 8]], [4], [], 2),  # a leg per thread: root, then one down launch
    # abdomen (2 virtual bodies + pelvis), two legs (hip 3, knee, ankle 2), two arms (shoulder 2, elbow);
    # the abdomen's up pass (the one up launch, one segment) is walked by the root launch's thread
    ("humanoid", [[1, 2, 3], [4, 5, 6, 7, 8, 9], [10, 11, 12, 13, 14, 15], [16, 17, 18], [19, 20, 21]],
     [3, 2], [0], 3),
])  # fmt: skip
def test_segment_structure(name, segments, down, root_up, per_substep):
    env = make_test_env(name, num_envs=1, solver="levels")
    lt = env.sim.levels
    assert lt.segments == segments
    assert [c for _, c in lt.down] == down and lt.up == []
    assert lt.order[lt.root_up[0] : lt.root_up[1]].tolist() == root_up
    assert env.sim.launches_per_step == 1 + len(down) + env.sim.substeps * per_substep


def test_segments_must_be_a_bool():
    with pytest.raises(TypeError, match="segments must be True or False"):
        make_test_env("ant", num_envs=1, solver="levels", solver_options={"segments": "yes"})


def test_too_many_children_is_refused():
    env = make_test_env("ant", num_envs=1, solver="table")
    t = RobotTables(env.sim.template, env.gear, env.sim.act_offset)
    t.parent = t.parent.copy()
    t.parent[[2, 4, 6, 8]] = 0  # the ankles hang off the torso too: 8 children
    with pytest.raises(NotImplementedError, match="8 children; solver=.levels. supports at most 4"):
        LevelTables(t)

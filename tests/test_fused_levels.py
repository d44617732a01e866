"""The generated level kernels (``solver="fused_levels"``) against the fused solver (CPU): Ant and
Humanoid (FREE roots), Hopper and Cheetah (a world-attached root).

Both integrate the fused solver's model from the same generated per-body code; the level kernels
spread each world's substep over a thread per segment and a launch per segment level, so states
and gradients agree to float32 rounding (on this CPU they were bitwise equal for the Ant and the
Humanoid when written).
"""

from __future__ import annotations

import functools

import pytest
import torch
import warp as wp
from fd_helpers import assert_same_gradients, assert_same_states, make_test_env, solver_pair

from torchrl_shac.envs.fused import FusedArticulatedSim
from torchrl_shac.envs.fused_levels import FusedLevelSim, SegmentPlan


@pytest.mark.parametrize("name, implicit, shared_code, down", [
    ("ant", True, True, "levels"), ("ant", False, True, "levels"), ("ant", True, False, "levels"),
    ("humanoid", True, True, "levels"), ("hopper", True, True, "levels"), ("cheetah", True, True, "levels"),
    # one down launch: the legs' threads run the abdomen's down pass too, an arm's owns it (a path per
    # segment, shared_code=False, passed when written but takes 2 min to compile here)
    ("humanoid", True, True, "leaves"),
])  # fmt: skip
def test_same_states_as_fused(name, implicit, shared_code, down):
    env = make_test_env(name, num_envs=4)
    td = env.reset()  # stochastic init: feet on or near the ground, random joint angles and rates
    q, qd = td["state", "joint_q"], td["state", "joint_qd"]
    params = {k: td["params", k] for k in env.param_keys}
    actions = torch.rand(6, 4, env.action_dim, generator=torch.Generator().manual_seed(0)) * 2 - 1
    levels = functools.partial(FusedLevelSim, shared_code=shared_code, down=down)
    sims = solver_pair(env, (FusedArticulatedSim, levels), env.sim.substeps, implicit)
    assert_same_states(sims, actions, q, qd, params)


@pytest.mark.parametrize("name, steps, rtol, down", [("ant", 3, 1e-4, "levels"), ("humanoid", 2, 1e-2, "levels"),
                                                     ("cheetah", 3, 1e-4, "levels"), ("humanoid", 2, 1e-2, "leaves")])
def test_same_gradients_as_fused(name, steps, rtol, down):
    """Gradients of a short rollout's return w.r.t. the actions, the initial state and every
    physics parameter (in contact), through the tape of the level kernels' launches."""
    assert_same_gradients(name, ("fused", "fused_levels"), steps, settle=4, rtol=rtol, options={"down": down})


@pytest.mark.parametrize("name, segments, levels, leaf, groups", [
    # a leg (hip, ankle) per thread, the four legs one code path
    ("ant", [[1, 2], [3, 4], [5, 6], [7, 8]], [[0, 1, 2, 3]], [True] * 4, [[(0, 4)]]),
    # the abdomen (waist, pelvis) above the two legs (thigh, shin, foot), and the two arms (upper, lower):
    # level 1 has two code paths (the abdomen, which is no leaf, and the arms), level 2 one (the legs)
    ("humanoid", [[1, 2], [3, 4, 5], [6, 7, 8], [9, 10], [11, 12]], [[0, 3, 4], [1, 2]],
     [False, True, True, True, True], [[(0, 1), (1, 2)], [(0, 2)]]),
    # a world-attached root (x, z, pitch): the Cheetah's back and front legs (thigh, shin, foot), one path
    ("cheetah", [[1, 2, 3], [4, 5, 6]], [[0, 1]], [True, True], [[(0, 2)]]),
])  # fmt: skip
def test_segment_plan(name, segments, levels, leaf, groups):
    env = make_test_env(name, num_envs=1, solver="fused_levels")
    plan = env.sim.plan
    assert plan.segments == segments and plan.levels == levels and plan.leaf == leaf
    assert env.sim.groups == groups
    nl = len(levels)
    assert env.sim.launches_per_step == nl + env.sim.substeps * (1 + nl)


def test_one_leaf_launch_per_substep():
    """``down="leaves"``: the Humanoid's substep is the root launch and one launch of its four leaf
    segments (legs, then arms: two code paths); the Ant's one level gives the level kernels."""
    env = make_test_env("humanoid", num_envs=1, solver="fused_levels", solver_options={"down": "leaves"})
    assert env.sim.launches == [[1, 2, 3, 4]] and env.sim.groups == [[(0, 2), (2, 2)]]
    assert env.sim.launches_per_step == 1 + env.sim.substeps * 2 == 97
    # the abdomen's new coordinates, inertias and rows come from one thread: the first arm's (thread 2),
    # whose own work is shorter than a leg's, in a block of its own
    assert env.sim.owners == {0: 2} and "if i == 2:" in env.sim.source
    ant = [make_test_env("ant", num_envs=1, solver="fused_levels", solver_options={"down": d})
           for d in ("levels", "leaves")]  # fmt: skip
    assert ant[0].sim.source == ant[1].sim.source and ant[1].sim.launches_per_step == 33


def test_bad_down_option_names_the_argument():
    with pytest.raises(ValueError, match="down must be one of"):
        make_test_env("ant", num_envs=1, solver="fused_levels", solver_options={"down": "leafs"})


def test_segment_plan_of_a_chain_and_a_fork():
    # root 0 with a chain 1-2 that forks into 3 and 4-5
    plan = SegmentPlan([-1, 0, 1, 2, 2, 4])
    assert plan.segments == [[1, 2], [3], [4, 5]]
    assert plan.level == [1, 2, 2] and plan.leaf == [False, True, True] and plan.levels == [[0], [1, 2]]


def test_contact_wrenches_equal_the_fused_solvers():
    env = make_test_env("ant", num_envs=3)
    td = env.reset()
    q, qd = (td["state", k].contiguous().reshape(-1) for k in ("joint_q", "joint_qd"))
    q[2::env.sim.coords_per_world] -= 0.3  # root height: every world pressed into the ground
    params = {k: td["params", k] for k in env.param_keys}
    wparams = {k: wp.from_torch(v.contiguous().reshape(-1)) for k, v in params.items()}
    fused, levels = solver_pair(env, (FusedArticulatedSim, FusedLevelSim), env.sim.substeps)
    fa, fb = (wp.to_torch(s.contact_wrenches(wp.from_torch(q), wp.from_torch(qd), wparams)) for s in (fused, levels))
    assert fa.abs().max() > 0 and torch.equal(fa, fb)


def test_without_shared_code_each_segment_has_its_own_code_path():
    env = make_test_env("ant", num_envs=1, solver="fused_levels", solver_options={"shared_code": False})
    assert env.sim.groups == [[(0, 1), (1, 1), (2, 1), (3, 1)]]
    with pytest.raises(TypeError, match="shared_code must be True or False"):
        make_test_env("ant", num_envs=1, solver="fused_levels", solver_options={"shared_code": 1})


def test_block_dim_is_checked():
    with pytest.raises(ValueError, match="block_dim must be None or an int"):
        make_test_env("ant", num_envs=1, solver="fused_levels", solver_options={"block_dim": 0})


def test_fast_math_is_checked_and_leaves_the_cpu_build_alone():
    # NVRTC's --use_fast_math is a CUDA build option: on the CPU the same module as without it
    with pytest.raises(ValueError, match="fast_math must be True or False"):
        make_test_env("ant", num_envs=1, solver="fused_levels", solver_options={"fast_math": 1})
    fm, default = (make_test_env("ant", num_envs=1, solver="fused_levels", solver_options={"fast_math": f})
                   for f in (True, False))  # fmt: skip
    assert fm.sim.fast_math and not default.sim.fast_math and fm.sim._module is default.sim._module


def test_shac_trainer_runs_on_it(tmp_path):
    """``env_kwargs={"solver": "fused_levels"}``: the SHAC trainer's windows and evaluations run on it."""
    from torchrl_shac.trainers import SHACConfig, SHACTrainer

    cfg = SHACConfig.for_env("ant", num_envs=4, horizon=4, epochs=2, eval_envs=2, critic_minibatches=2, device="cpu",
                             logger="none", progress_bar=False, out_dir=str(tmp_path), eval_interval=0,
                             env_kwargs={"solver": "fused_levels"})  # fmt: skip
    trainer = SHACTrainer(cfg)
    summary = trainer.train()
    assert summary["solver"] == "fused_levels" and summary["epochs"] == 2
    assert trainer.env.base_env.num_nonfinite_grads == 0 and summary["final_eval_reward"] is not None

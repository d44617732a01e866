"""The fused one-kernel-per-step solver against Newton's Featherstone path (CPU).

With one substep per control step both solvers form the joint-space inertia at every substep,
so they integrate the same equations and must agree to float32 rounding; with DiffRL's substeps
the Newton path keeps ``H`` for the whole control step (dflex's mass-matrix caching) and the two
differ by O(dt). The gradient checks of the fused solver (finite differences, 32-step norms,
stability) are the env tests in ``test_ant_humanoid.py``, which run on it by default.
"""

from __future__ import annotations

import copy

import newton
import numpy as np
import pytest
import torch
from fd_helpers import contact_forces_in_the_ground, make_test_env
from fd_helpers import run_steps as _run
from torchrl.envs.utils import step_mdp

from torchrl_shac.envs import make_env
from torchrl_shac.envs.articulation import ArticulatedSim
from torchrl_shac.envs.codegen import lit_mat33, lit_vec3
from torchrl_shac.envs.fused import FusedArticulatedSim, _cache_dir, generate_kernel_source


def _pair(env, implicit: bool):
    # Newton (like dflex) adds a FREE root's armature in twist coordinates at the world origin,
    # the fused solver at the root COM (see envs/fused.py); without root armature they coincide.
    # A planar root (Hopper, Cheetah: slide x, slide z, pitch, attached to the world) gets its
    # armature in joint coordinates in both solvers, so those robots keep theirs: the comparison
    # then covers the planar armature too, and the fused kernel is the env's own (already compiled).
    template = copy.deepcopy(env.sim.template)
    if template.joint_type[0] == newton.JointType.FREE:
        template.joint_armature = [0.0] * 6 + list(template.joint_armature[6:])
    kw = dict(num_envs=env.num_envs, device="cpu", substeps=1, frame_dt=env.sim.dt, gear=env.gear,
              act_offset=env.sim.act_offset, implicit_contact=implicit)  # fmt: skip
    return ArticulatedSim(template, **kw), FusedArticulatedSim(template, **kw)


@pytest.mark.parametrize(
    "name, implicit", [("ant", True), ("ant", False), ("humanoid", True), ("hopper", True), ("cheetah", True)]
)
def test_same_equations_as_newton_per_substep(name, implicit):
    env = make_test_env(name, num_envs=4, solver="fused")
    td = env.reset()  # stochastic init: feet on or near the ground, random joint angles and rates
    q, qd = td["state", "joint_q"], td["state", "joint_qd"]
    params = {k: td["params", k] for k in env.param_keys}
    actions = torch.rand(40, 4, env.action_dim, generator=torch.Generator().manual_seed(0)) * 2 - 1
    newton_sim, fused_sim = _pair(env, implicit)
    qa, qda = _run(newton_sim, actions, q, qd, params)
    qb, qdb = _run(fused_sim, actions, q, qd, params)
    assert torch.isfinite(qb).all() and torch.isfinite(qdb).all()
    assert (qa - q).abs().max() > 1e-3  # it moved
    assert torch.allclose(qa, qb, atol=2e-6, rtol=0)
    assert torch.allclose(qda, qdb, atol=2e-5 * float(qda.abs().max()), rtol=0)


def test_dynamics_are_translation_invariant():
    """Shifting a world horizontally shifts its trajectory and changes nothing else (the fused
    solver's root armature acts at the COM; Newton's, at the world origin, would not pass)."""
    env = make_test_env("ant", num_envs=2, solver="fused")
    td = env.reset()
    q, qd = td["state", "joint_q"], td["state", "joint_qd"]
    params = {k: td["params", k] for k in env.param_keys}
    actions = torch.rand(20, 2, env.action_dim, generator=torch.Generator().manual_seed(0)) * 2 - 1
    shift = torch.zeros_like(q)
    shift[:, 0], shift[:, 1] = 40.0, -25.0
    qa, qda = _run(env.sim, actions, q, qd, params)
    qb, qdb = _run(env.sim, actions, q + shift, qd, params)
    assert torch.allclose(qb - shift, qa, atol=5e-5)
    assert torch.allclose(qdb, qda, atol=1e-3)


@pytest.mark.parametrize("name", ["ant", "humanoid"])
def test_env_step_close_to_newton_env(name):
    fused = make_test_env(name, num_envs=3, solver="fused")
    newton_env = make_test_env(name, num_envs=3, solver="newton")
    assert isinstance(fused.sim, FusedArticulatedSim) and isinstance(newton_env.sim, ArticulatedSim)
    td = fused.reset()
    td["action"] = torch.rand(3, fused.action_dim, generator=torch.Generator().manual_seed(1)) * 2 - 1
    a, b = fused.step(td.clone()), newton_env.step(td.clone())
    # one control step of DiffRL's substeps: the Newton path keeps H fixed over them
    assert torch.allclose(a["next", "state", "joint_q"], b["next", "state", "joint_q"], atol=3e-3)
    assert torch.allclose(a["next", "observation"][:, :5], b["next", "observation"][:, :5], atol=1e-2)


def test_contact_wrenches_match_newton():
    fa, fb = contact_forces_in_the_ground("ant", ("fused", "newton"))
    assert fa.shape == fb.shape == (3, 9, 6)
    assert fa[..., 2].sum() > 0  # the ground pushes up
    assert torch.allclose(fa, fb, atol=1e-2 * float(fb.abs().max()))


def test_gradients_reach_every_input():
    env = make_test_env("ant", num_envs=2, solver="fused")
    td = env.reset()
    a = torch.zeros(2, env.action_dim, requires_grad=True)
    td["action"] = a
    for k in env.param_keys:
        td["params", k] = td["params", k].clone().requires_grad_(True)
    td["state", "joint_q"] = td["state", "joint_q"].clone().requires_grad_(True)
    out = env.step(td)
    out["next", "reward"].sum().backward()
    assert a.grad.abs().sum() > 0
    assert td["state", "joint_q"].grad.abs().sum() > 0
    for k in env.param_keys:
        assert torch.isfinite(td["params", k].grad).all()


def test_every_physics_parameter_gets_a_gradient_in_contact():
    env = make_test_env("ant", num_envs=2, solver="fused")
    td = env.reset()
    with torch.no_grad():  # settle onto the ground
        for _ in range(10):
            td["action"] = torch.zeros(2, env.action_dim)
            td = env.step_and_maybe_reset(td)[1]
    params = {k: td["params", k].clone().requires_grad_(True) for k in env.param_keys}
    for k, v in params.items():
        td["params", k] = v
    gen = torch.Generator().manual_seed(0)
    total = 0.0
    for _ in range(4):
        td["action"] = torch.rand(2, env.action_dim, generator=gen) * 2 - 1
        td = env.step(td)
        total = total + td["next", "reward"].sum()
        td = td["next"].exclude("reward", "done", "terminated", "truncated")
    total.backward()
    for k, v in params.items():
        assert torch.isfinite(v.grad).all(), k
        # the Coulomb limit acts only on a sliding contact point: a world whose feet all stick has none
        nonzero = (v.grad != 0).any() if k == "contact_mu" else (v.grad != 0).all()
        assert nonzero, (k, v.grad)


def test_solver_argument_is_validated():
    with pytest.raises(ValueError, match="solver='bogus'"):
        make_env("ant", num_envs=1, solver="bogus")
    with pytest.raises(ValueError, match="solver='featherstone'"):
        make_env("hopper", num_envs=1, solver="featherstone")


def test_solver_options_are_validated_and_block_dim_changes_nothing_on_cpu():
    fused = {"solver": "fused"}
    with pytest.raises(ValueError, match=r"solver_options \['bogus'\].*takes \['block_dim', 'fast_math'\]"):
        make_env("ant", num_envs=1, solver_options={"bogus": 1}, **fused)
    with pytest.raises(ValueError, match="not options of solver='newton'"):
        make_env("ant", num_envs=1, solver="newton", solver_options={"block_dim": 32})
    with pytest.raises(ValueError, match="block_dim must be None or an int"):
        make_env("ant", num_envs=1, solver_options={"block_dim": 0}, **fused)
    with pytest.raises(ValueError, match="fast_math must be True or False"):
        make_env("ant", num_envs=1, solver_options={"fast_math": 1}, **fused)
    # on the CPU the block size and fast math are CUDA build details: same module, same trajectory
    a = make_env("ant", num_envs=2, seed=3, **fused)
    b = make_env("ant", num_envs=2, seed=3, solver_options={"block_dim": 32, "fast_math": True}, **fused)
    assert b.sim.block_dim == 32 and b.sim.fast_math and a.sim._module is b.sim._module
    ta, tb = a.reset(), b.reset()
    for _ in range(3):
        ta["action"] = tb["action"] = torch.full((2, 8), 0.3)
        ta, tb = step_mdp(a.step(ta)), step_mdp(b.step(tb))
    assert torch.equal(ta["state", "joint_q"], tb["state", "joint_q"])


def test_the_default_solver_is_the_faster_one_of_the_device():
    # CPU: the table-driven kernel (3-4x faster there); CUDA: the fused one (docs/solvers.md)
    env = make_env("hopper", num_envs=1)
    assert env.solver == "table" and type(env.sim).__name__ == "TableArticulatedSim"
    assert dict(type(env).default_solver) == {"cpu": "table", "cuda": "fused"}


def test_drives_on_a_planar_root_are_refused_and_implicit_contact_must_be_a_bool():
    """The fused kernel applies no joint drive: one on any non-FREE dof (here the Hopper's planar
    root) is refused, not ignored; a non-bool ``implicit_contact`` (e.g. the string "false") too."""
    env = make_env("hopper", num_envs=1)
    template = copy.deepcopy(env.sim.template)
    template.joint_target_ke = [500.0] + list(template.joint_target_ke[1:])
    with pytest.raises(NotImplementedError, match="joint_target_ke.*set them to 0.*solver='newton'"):
        generate_kernel_source(template, gear=env.gear, act_offset=env.sim.act_offset)
    with pytest.raises(ValueError, match="implicit_contact must be True or False, got 'false'"):
        make_env("hopper", num_envs=1, implicit_contact="false")


def test_unsupported_topology_is_refused():
    b = newton.ModelBuilder()
    root, child = b.add_link(mass=1.0), b.add_link(mass=1.0)
    b.add_articulation([b.add_joint_free(root), b.add_joint_ball(parent=root, child=child)])
    with pytest.raises(NotImplementedError, match="joint 1: type BALL"):
        generate_kernel_source(b, gear=[1.0, 1.0, 1.0])


def test_generated_source_is_deterministic_and_cached(tmp_path, monkeypatch):
    env = make_test_env("ant", num_envs=1, solver="fused")
    src = generate_kernel_source(env.sim.template, gear=env.gear)
    assert src == generate_kernel_source(env.sim.template, gear=env.gear)
    assert "def control_step_kernel(" in src and "def contact_wrench_kernel(" in src
    assert src != generate_kernel_source(env.sim.template, gear=env.gear, implicit=False)
    assert env.sim.source == src
    monkeypatch.setenv("TORCHRL_SHAC_CACHE", str(tmp_path))
    assert _cache_dir() == str(tmp_path / "kernels") and (tmp_path / "kernels").is_dir()


def test_generated_constants_do_not_carry_float64_rounding_noise():
    # The Humanoid torso's rotated inertia has off-diagonal terms of ~1e-19 whose sign differed
    # between this CPU and an H100 host (session 11): the source, its hash and so the precompiled
    # cubin's name differed. Noise below float32's resolution of the largest entry is dropped.
    inertia = np.diag([0.173, 0.154, 0.0412])
    a, b = inertia.copy(), inertia.copy()
    a[0, 1] = a[1, 0] = -7.3e-20
    b[0, 1] = b[1, 0] = 9.5e-20
    assert lit_mat33(a) == lit_mat33(b) == lit_mat33(inertia)
    assert lit_vec3([0.3, 1e-18, -0.1]) == lit_vec3([0.3, 0.0, -0.1])
    # real small entries, and small matrices, are kept
    c = inertia.copy()
    c[0, 2] = c[2, 0] = -0.0035
    assert lit_mat33(c) != lit_mat33(inertia)
    assert lit_mat33(inertia * 1e-6) != lit_mat33(np.zeros((3, 3)))

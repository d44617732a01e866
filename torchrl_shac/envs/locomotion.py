"""Common base of the floating-base locomotion envs (Ant, Humanoid), DiffRL-style, z-up.

The simulator state of a world is Newton's generalized coordinates:

* ``joint_q``: ``[root position (3), root quaternion xyzw (4), joint angles]``, world frame;
* ``joint_qd``: ``[root COM linear velocity (3), root angular velocity (3), joint rates]``, both
  root parts in the world frame (Newton's public FREE-joint convention).

Observation layout (DiffRL's, with ``n`` joints and ``m`` actions, z-up here):
``[0]`` torso height (z), ``[1:5]`` torso quaternion (xyzw), ``[5:8]`` linear velocity of the torso
origin, ``[8:11]`` angular velocity (both world frame), ``[11:11+n]`` joint angles,
``[11+n:11+2n]`` ``0.1 *`` joint rates, then the z component of the torso's up axis, the dot of
its heading (body x) with the horizontal direction to the target, and the last action (``m``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from types import MappingProxyType

import numpy as np
import torch
import warp as wp

from torchrl_shac.envs._bridge import to_warp, warp_view
from torchrl_shac.envs.articulation import ArticulatedSim, ArticulationSolver
from torchrl_shac.envs.base import WarpEnv, resolve_device
from torchrl_shac.envs.fused import FusedArticulatedSim
from torchrl_shac.envs.fused_levels import FusedLevelSim
from torchrl_shac.envs.levels import LevelArticulatedSim
from torchrl_shac.envs.table import TableArticulatedSim

#: ``solver=`` choices (docs/solvers.md): the fused one-kernel-per-step ABA solver, Newton's Featherstone
#: kernels, the table-driven kernel, and the two level-parallel solvers
SOLVER_CLASSES: dict[str, type[ArticulationSolver]] = {
    "fused": FusedArticulatedSim,
    "newton": ArticulatedSim,
    "table": TableArticulatedSim,
    "levels": LevelArticulatedSim,
    "fused_levels": FusedLevelSim,
}
SOLVERS = tuple(SOLVER_CLASSES)

__all__ = ["LocomotionEnv", "quat_mul", "quat_rotate", "quat_from_angle_axis"]


def quat_mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product of xyzw quaternions, batched on the last dim."""
    ax, ay, az, aw = a.unbind(-1)
    bx, by, bz, bw = b.unbind(-1)
    return torch.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        dim=-1,
    )


def quat_rotate(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate ``v`` by the (unit) xyzw quaternion ``q``, batched on the last dim."""
    u, w = q[..., :3], q[..., 3:4]
    t = 2.0 * torch.cross(u, v, dim=-1)
    return v + w * t + torch.cross(u, t, dim=-1)


def quat_from_angle_axis(angle: torch.Tensor, axis: torch.Tensor) -> torch.Tensor:
    """xyzw quaternion of a rotation by ``angle`` ``[n]`` about ``axis`` ``[n, 3]`` (unit or zero)."""
    half = 0.5 * angle.unsqueeze(-1)
    return torch.cat([axis * torch.sin(half), torch.cos(half)], dim=-1)


@wp.kernel
def observation_kernel(
    joint_q: wp.array(dtype=wp.float32),
    joint_qd: wp.array(dtype=wp.float32),
    action: wp.array(dtype=wp.float32),
    root_com: wp.vec3,
    target: wp.vec3,
    joint_vel_scaling: float,
    num_joints: int,
    obs: wp.array(dtype=wp.float32),
):
    """The observation of :class:`LocomotionEnv` (see the module docstring) of one world, from the
    state a step just produced (on its tape) or a reset sampled; one launch instead of ~30 torch ops
    and as many autograd nodes. ``tests/test_ant_humanoid.py`` checks it, values and gradients,
    against the formula written in torch."""
    w = wp.tid()
    nq = 7 + num_joints
    nd = 6 + num_joints
    no = 13 + 3 * num_joints
    q0 = w * nq
    d0 = w * nd
    o0 = w * no
    pos = wp.vec3(joint_q[q0], joint_q[q0 + 1], joint_q[q0 + 2])
    rot = wp.quat(joint_q[q0 + 3], joint_q[q0 + 4], joint_q[q0 + 5], joint_q[q0 + 6])
    v_com = wp.vec3(joint_qd[d0], joint_qd[d0 + 1], joint_qd[d0 + 2])
    omega = wp.vec3(joint_qd[d0 + 3], joint_qd[d0 + 4], joint_qd[d0 + 5])
    v_origin = v_com - wp.cross(omega, quat_rotate_unit(rot, root_com))
    to_target = target - pos
    target_dir = wp.normalize(wp.vec3(to_target[0], to_target[1], 0.0))
    up = quat_rotate_unit(rot, wp.vec3(0.0, 0.0, 1.0))
    heading = quat_rotate_unit(rot, wp.vec3(1.0, 0.0, 0.0))
    obs[o0] = pos[2]
    for i in range(4):
        obs[o0 + 1 + i] = joint_q[q0 + 3 + i]
    for i in range(3):
        obs[o0 + 5 + i] = v_origin[i]
        obs[o0 + 8 + i] = omega[i]
    for j in range(num_joints):
        obs[o0 + 11 + j] = joint_q[q0 + 7 + j]
        obs[o0 + 11 + num_joints + j] = joint_vel_scaling * joint_qd[d0 + 6 + j]
        obs[o0 + 13 + 2 * num_joints + j] = action[w * num_joints + j]
    obs[o0 + 11 + 2 * num_joints] = up[2]
    obs[o0 + 12 + 2 * num_joints] = wp.dot(heading, target_dir)


@wp.kernel
def initial_state_kernel(
    noise: wp.array2d(dtype=wp.float32),
    start_q: wp.array(dtype=wp.float32),
    num_joints: int,
    joint_q: wp.array2d(dtype=wp.float32),
    joint_qd: wp.array2d(dtype=wp.float32),
):
    """DiffRL's perturbed start state of one world (see :meth:`LocomotionEnv._sample_initial_state`)
    from its row of ``noise``, uniform in ``[-1, 1)``: ``[root position (3), rotation angle (1),
    rotation axis (3, normalised), joint angles, velocities]``; zeros give the nominal start
    exactly. One launch instead of ~60 torch ops per reset (every step of a window samples one)."""
    w = wp.tid()
    nq = 7 + num_joints
    nd = 6 + num_joints
    for i in range(3):
        joint_q[w, i] = start_q[i] + 0.1 * noise[w, i]
    half = 0.5 * (wp.pi / 24.0) * noise[w, 3]
    axis = wp.normalize(wp.vec3(noise[w, 4], noise[w, 5], noise[w, 6]))
    s = wp.sin(half)
    turn = wp.quat(axis[0] * s, axis[1] * s, axis[2] * s, wp.cos(half))
    rot = wp.quat(start_q[3], start_q[4], start_q[5], start_q[6]) * turn
    for i in range(4):
        joint_q[w, 3 + i] = rot[i]
    for j in range(num_joints):
        joint_q[w, 7 + j] = start_q[7 + j] + 0.2 * noise[w, 7 + j]
    for j in range(nd):
        joint_qd[w, j] = 0.25 * noise[w, nq + j]


@wp.func
def quat_rotate_unit(q: wp.quat, v: wp.vec3):
    """``v`` rotated by the unit xyzw quaternion ``q``: ``v + w t + u x t`` with ``t = 2 u x v``
    (the formula of :func:`quat_rotate`)."""
    u = wp.vec3(q[0], q[1], q[2])
    t = 2.0 * wp.cross(u, v)
    return v + q[3] * t + wp.cross(u, t)


class LocomotionEnv(WarpEnv):
    """A floating-base robot from MJCF with dflex-style ground contact (solver: see ``solver`` below).

    Subclasses set the class constants below and may override :meth:`_configure_template` (joint
    constants), :meth:`_compute_reward` and :meth:`_compute_terminated`.

    Keyword Args:
        solver: ``"fused"``: :class:`~torchrl_shac.envs.fused.FusedArticulatedSim`, one generated
            Warp kernel per control step (the articulated-body algorithm, all substeps fused);
            ``"table"``: :class:`~torchrl_shac.envs.table.TableArticulatedSim`, the same model in one
            table-driven kernel for every robot; ``"newton"``:
            :class:`~torchrl_shac.envs.articulation.ArticulatedSim`, Newton's Featherstone kernels
            (the reference the fused solver is tested against); ``"levels"``:
            :class:`~torchrl_shac.envs.levels.LevelArticulatedSim`, the table solver's model with a
            thread per segment, and ``"fused_levels"``: :class:`~torchrl_shac.envs.fused_levels.FusedLevelSim`,
            the fused solver's generated code with a thread per segment (both meant for CUDA graphs;
            docs/solvers.md). ``None`` (default):
            :attr:`default_solver` of the device type, ``"table"`` on the CPU and ``"fused"`` on
            CUDA, the faster one on each (docs/solvers.md). The two integrate the same model and
            agree to float32 rounding.
        solver_options: keyword arguments of the solver class, e.g. ``{"block_dim": 32}`` for the
            fused solver's CUDA block size (see
            :class:`~torchrl_shac.envs.fused.FusedArticulatedSim`); checked against the solver
            class's ``options``.
        implicit_contact: integrate the contact dampers, sticking friction and joint damping
            backward-Euler (default ``True``); ``False`` gives dflex's fully explicit update, whose
            gradients blow up on these robots (see :mod:`torchrl_shac.envs.articulation`).
        **kwargs: :class:`~torchrl_shac.envs.base.WarpEnv`'s (``num_envs``, ``device``, ``seed``, ...).

    The physics parameters ``action_strength``, ``contact_ke``, ``contact_kd``, ``contact_kf`` and
    ``contact_mu`` are per world (``("params", name)``) and receive gradients.
    """

    #: MJCF asset path and density override (``None`` keeps the file's / Newton's default)
    mjcf_path: str = ""
    density: float | None = None
    #: start pose: root height (z), joint angles
    start_height: float = 1.0
    start_joint_q: Sequence[float] = ()
    #: target of the heading term (added to the nominal start position, as DiffRL does)
    target: Sequence[float] = (10000.0, 0.0, 0.0)
    #: torque per unit action for each actuated dof (times the ``action_strength`` parameter)
    gear: Sequence[float] = ()
    termination_height: float = 0.0
    joint_vel_obs_scaling: float = 0.1
    #: nominal physics parameters
    action_strength: float = 1.0
    contact_ke: float = 1.0e4
    contact_kd: float = 1.0e3
    contact_kf: float = 1.0e3
    contact_mu: float = 0.75

    # ------------------------------------------------------------------ construction
    #: the ``solver=`` values this robot supports
    solvers: Sequence[str] = SOLVERS
    #: the solver ``solver=None`` picks, per device type: the table-driven kernel is 3-4x faster
    #: than the fused one on a CPU and slower on an H100 (docs/solvers.md)
    default_solver: Mapping[str, str] = MappingProxyType({"cpu": "table", "cuda": "fused"})

    def __init__(
        self,
        *,
        implicit_contact: bool = True,
        solver: str | None = None,
        solver_options: Mapping[str, object] | None = None,
        **kwargs,
    ) -> None:
        if solver is None:
            solver = self.default_solver[resolve_device(kwargs.get("device", "cpu")).type]
        if solver not in self.solvers:
            raise ValueError(f"solver={solver!r}: {type(self).__name__} supports {list(self.solvers)}")
        options = dict(solver_options or {})
        allowed = SOLVER_CLASSES[solver].options
        unknown = sorted(set(options) - set(allowed))
        if unknown:
            raise ValueError(
                f"solver_options {unknown} are not options of solver={solver!r}; it takes {list(allowed)}."
            )
        if not isinstance(implicit_contact, bool):
            raise ValueError(f"implicit_contact must be True or False, got {implicit_contact!r}.")
        self.implicit_contact = implicit_contact
        self.solver = solver
        self.solver_options = options
        super().__init__(**kwargs)

    def _configure_template(self, builder) -> None:
        """Adjust joint constants of the one-robot builder before it is replicated."""

    def _make_sim(self, template, *, act_offset: int) -> ArticulationSolver:
        """The solver chosen by ``solver=`` for ``num_envs`` copies of ``template``."""
        return SOLVER_CLASSES[self.solver](
            template,
            **self.solver_options,
            num_envs=self.num_envs,
            device=self.wp_device,
            substeps=self.substeps,
            frame_dt=self.frame_dt,
            gear=self.gear,
            act_offset=act_offset,
            implicit_contact=self.implicit_contact,
        )

    def _build(self) -> None:
        from torchrl_shac.envs.articulation import load_mjcf_template

        template = load_mjcf_template(self.mjcf_path, density=self.density)
        self._configure_template(template)
        self.sim = self._make_sim(template, act_offset=6)
        self.n_coords = self.sim.coords_per_world
        self.n_dofs = self.sim.dofs_per_world
        if len(self.start_joint_q) not in (0, self.n_coords - 7):
            raise ValueError(f"start_joint_q has {len(self.start_joint_q)} entries, expected {self.n_coords - 7}")
        if self.action_dim != len(self.gear) or self.action_dim != self.n_dofs - 6:
            raise ValueError(
                f"{type(self).__name__}: action_dim={self.action_dim}, len(gear)={len(self.gear)} and the model's "
                f"{self.n_dofs - 6} actuated dofs must agree."
            )
        dev = self.device
        q0 = np.zeros(self.n_coords, dtype=np.float32)
        q0[2] = self.start_height
        q0[6] = 1.0
        if len(self.start_joint_q):
            q0[7:] = np.asarray(self.start_joint_q, dtype=np.float32)
        self._start_q = torch.as_tensor(q0, device=dev)
        self._start_pos = self._start_q[:3].clone()
        self._target = torch.as_tensor(np.asarray(self.target, dtype=np.float32), device=dev)
        self._obs_root_com = wp.vec3(*(float(x) for x in self.sim.body_com[0]))
        self._obs_target = wp.vec3(*(float(x) for x in (self._target + self._start_pos).tolist()))

    # ------------------------------------------------------------------ hooks
    def _state_layout(self) -> Mapping[str, int]:
        # known before _build from the class constants
        n_joint = self.action_dim
        return {"joint_q": 7 + n_joint, "joint_qd": 6 + n_joint}

    def _param_defaults(self) -> Mapping[str, float]:
        return {
            "action_strength": self.action_strength,
            "contact_ke": self.contact_ke,
            "contact_kd": self.contact_kd,
            "contact_kf": self.contact_kf,
            "contact_mu": self.contact_mu,
        }

    def _aux_layout(self) -> Mapping[str, int]:
        # the step's observation, computed by observation_kernel on the same tape as the physics
        return {"observation": self.observation_dim}

    def _simulate(self, action, state_in, params, state_out) -> None:
        self.sim.simulate(
            action,
            state_in["joint_q"],
            state_in["joint_qd"],
            params,
            state_out["joint_q"],
            state_out["joint_qd"],
            record=bool(state_out["joint_q"].requires_grad),
        )
        if "observation" in state_out:  # not for a subclass with its own observation (planar robots)
            self._launch_observation(state_out["joint_q"], state_out["joint_qd"], action, state_out["observation"])

    def _launch_observation(self, joint_q: wp.array, joint_qd: wp.array, action: wp.array, obs: wp.array) -> None:
        """:func:`observation_kernel` over every world (on a tape when one is recording)."""
        wp.launch(
            observation_kernel,
            dim=obs.shape[0] // self.observation_dim,
            inputs=[joint_q, joint_qd, action, self._obs_root_com, self._obs_target, self.joint_vel_obs_scaling,
                    self.action_dim],
            outputs=[obs],
            device=self.wp_device,
        )  # fmt: skip

    def _sample_initial_state(self, n: int, generator: torch.Generator) -> dict[str, torch.Tensor]:
        """DiffRL's start state, perturbed when ``stochastic_init``: root position ``U(-0.1, 0.1)``
        per axis, root rotation by ``U(-pi/24, pi/24)`` about a random axis (body frame), joint
        angles ``U(-0.2, 0.2)``, all velocities ``U(-0.25, 0.25)``: one draw of ``U(-1, 1)`` noise
        from ``generator`` and one launch of :func:`initial_state_kernel`."""
        noise = self.uniform(n, self.n_coords + self.n_dofs, -1.0, 1.0, generator=generator)
        q = torch.empty((n, self.n_coords), dtype=torch.float32, device=self.device)
        qd = torch.empty((n, self.n_dofs), dtype=torch.float32, device=self.device)
        with torch.no_grad(), self.torch_stream():
            wp.launch(initial_state_kernel, dim=n,
                      inputs=[warp_view(noise), warp_view(self._start_q), self.action_dim],
                      outputs=[warp_view(q), warp_view(qd)], device=self.wp_device)
        return {"joint_q": q, "joint_qd": qd}

    def _compute_observation(self, state, action, params) -> torch.Tensor:
        if "observation" in state:  # a step: observation_kernel computed it with the physics
            return state["observation"]
        # a reset: the same kernel on the sampled state (not differentiable: nothing precedes it)
        n = state["joint_q"].shape[0]
        obs = torch.empty((n, self.observation_dim), dtype=torch.float32, device=self.device)
        with torch.no_grad(), self.torch_stream():
            self._launch_observation(to_warp(state["joint_q"], False), to_warp(state["joint_qd"], False),
                                     to_warp(action, False), warp_view(obs.view(-1)))
        return obs

    def contact_forces(self, state: Mapping[str, torch.Tensor], params: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Ground-contact wrenches on every body, ``[num_envs, bodies, 6]`` (force, torque about the
        body COM; world frame), for a state/params pair such as ``td["state"]``, ``td["params"]``.
        Not differentiable (diagnostics, contact-force thresholds)."""
        with torch.no_grad(), self.torch_stream():
            f = self.sim.contact_wrenches(
                to_warp(state["joint_q"], False),
                to_warp(state["joint_qd"], False),
                {k: to_warp(params[k], False) for k in ("contact_ke", "contact_kd", "contact_kf", "contact_mu")},
            )
            return wp.to_torch(f).reshape(self.num_envs, self.sim.bodies_per_world, 6).clone()

    # index helpers for subclasses
    @property
    def _i_up(self) -> int:
        return 11 + 2 * self.action_dim

    @property
    def _i_heading(self) -> int:
        return 12 + 2 * self.action_dim

    def _compute_terminated(self, obs, state) -> torch.Tensor:
        return obs[:, 0] < self.termination_height

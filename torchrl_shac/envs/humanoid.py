"""DiffRL's Humanoid on Newton Featherstone with dflex-style ground contact (z-up)."""

from __future__ import annotations

import numpy as np
import torch

from torchrl_shac.envs.articulation import newton_asset
from torchrl_shac.envs.locomotion import LocomotionEnv
from torchrl_shac.envs.registry import register_env

__all__ = ["HumanoidEnv"]

#: DiffRL's ``motor_strengths``, in the dof order of the asset (abdomen z, y, x; right hip x, z, y;
#: right knee; right ankle y, x; left leg likewise; right shoulder 1, 2; right elbow; left arm)
HUMANOID_GEAR = (
    200.0, 200.0, 200.0,
    200.0, 200.0, 600.0, 400.0, 100.0, 100.0,
    200.0, 200.0, 600.0, 400.0, 100.0, 100.0,
    100.0, 100.0, 200.0,
    100.0, 100.0, 200.0,
)  # fmt: skip


@register_env("humanoid")
class HumanoidEnv(LocomotionEnv):
    """Humanoid, after DiffRL's ``HumanoidEnv`` (obs 76, action 21, dt 1/60 s with 48 substeps).

    * Model: Newton's ``nv_humanoid.xml``, which has the same bodies, geoms, joints and joint
      attributes as DiffRL's ``humanoid.xml``; density 1000 (MuJoCo's default), 40.8 kg in all.
      Bodies with several hinges (abdomen, hips, ankles, shoulders) become one Newton D6 joint
      with one angular dof per hinge, in the file's order; dflex chains massless links instead.
      The angles and rates are the same generalized coordinates either way.
    * Actuation: ``action * 0.35 * gear`` (``action_strength = 0.35``, DiffRL's ``motor_scale``,
      and DiffRL's ``motor_strengths`` as gears, see :data:`HUMANOID_GEAR`), per dof in the file's
      joint order, as DiffRL indexes ``joint_act[6:]``.
    * Joints, as DiffRL's loader with ``load_stiffness`` / ``load_armature``: stiffness and
      armature from each joint's own attributes (else 5 and 0.007), damping from the joint (else
      0.1), limits from the file with ``limit_ke = 1e3``. dflex applies its ``limit_kd`` (10) to
      the joint rate at all times, so Newton's passive ``joint_damping`` is the file's damping plus
      10 and Newton's ``limit_kd`` is 0. The stiffness pulls towards the start pose (all zeros).
    * Contact: 35 contact spheres (head and hands, both ends of every capsule) against ``z = 0``,
      nominal ``ke 2e4, kd 5e3, kf 1e3, mu 0.75`` per world.
    * Integration: semi-implicit Euler with the mass matrix formed once per control step, as
      dflex, except that the contact dampers, sticking friction and joint damping are integrated
      backward-Euler (``implicit_contact=True``, the default; ``False`` gives dflex's explicit
      update). Same forces, different time discretization: explicitly these dampers are unstable
      on light links at DiffRL's ``kd`` and substeps, which blows up the gradients (not the
      forward pass); see :mod:`torchrl_shac.envs.articulation`.
    * Start: root (torso origin) at height 1.35, identity rotation, joints 0; stochastic init as
      in :meth:`~torchrl_shac.envs.locomotion.LocomotionEnv._sample_initial_state`.
    * Observation (76): see :mod:`torchrl_shac.envs.locomotion` (z-up; raw root quaternion; the
      torso-origin linear velocity, computed from Newton's COM velocity).
    * Reward: ``v_x + 0.1 up_z + heading + h_rew - 0.002 |a|^2`` with ``d = clip(height - 0.84,
      -1, 0.1)``, ``h_rew = -200 d^2`` if ``d < 0`` else ``10 d``; target ``(200, 0, 0)``.
    * Termination: torso height below 0.74. A world with any ``|joint_q|``/``|joint_qd|`` above
      ``1e6`` is reset with reward 0 like a non-finite one (DiffRL's invalid-value reset), whatever
      ``early_termination``, and counted in ``num_nonfinite_resets``.
    """

    mjcf_path = newton_asset("nv_humanoid.xml")
    density = None
    observation_dim = 76
    action_dim = 21
    default_episode_length = 1000
    frame_dt = 1.0 / 60.0
    substeps = 48
    start_height = 1.35
    start_joint_q = (0.0,) * 21
    target = (200.0, 0.0, 0.0)
    gear = HUMANOID_GEAR
    termination_height = 0.74
    termination_tolerance = 0.1
    height_rew_scale = 10.0
    action_penalty = -0.002
    action_strength = 0.35
    contact_ke = 2.0e4
    contact_kd = 5.0e3
    contact_kf = 1.0e3
    contact_mu = 0.75
    limit_ke = 1.0e3
    limit_kd = 10.0

    def _configure_template(self, b) -> None:
        n = b.joint_dof_count
        hinge = np.arange(n) >= 6
        # Newton's importer has already applied the file's joint attributes and class defaults,
        # which equal DiffRL's loader defaults (stiffness 5, damping 0.1, armature 0.007).
        b.joint_damping = [d + self.limit_kd if h else 0.0 for d, h in zip(b.joint_damping, hinge, strict=True)]
        b.joint_limit_ke = [self.limit_ke if h else 0.0 for h in hinge]
        b.joint_limit_kd = [0.0] * n
        b.joint_target_ke = [0.0] * n
        b.joint_target_kd = [0.0] * n
        b.joint_rest_q = list(b.joint_rest_q[:7]) + [0.0] * (len(b.joint_rest_q) - 7)

    def _compute_reward(self, obs, state, action, params):
        d = torch.clamp(
            obs[:, 0] - (self.termination_height + self.termination_tolerance), -1.0, self.termination_tolerance
        )
        h_rew = torch.where(d < 0.0, -200.0 * d * d, self.height_rew_scale * d)
        return (
            obs[:, 5]
            + 0.1 * obs[:, self._i_up]
            + obs[:, self._i_heading]
            + h_rew
            + self.action_penalty * (action**2).sum(-1)
        )

    def _compute_terminated(self, obs, state):
        return obs[:, 0] < self.termination_height

    def _invalid_state(self, state):
        # DiffRL resets such a world with reward 0, as a NaN one
        return (state["joint_q"].abs() > 1e6).any(-1) | (state["joint_qd"].abs() > 1e6).any(-1)

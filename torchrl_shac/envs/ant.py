"""DiffRL's Ant on Newton Featherstone with dflex-style ground contact (z-up)."""

from __future__ import annotations

import numpy as np

from torchrl_shac.envs.articulation import newton_asset
from torchrl_shac.envs.locomotion import LocomotionEnv
from torchrl_shac.envs.registry import register_env

__all__ = ["AntEnv"]


@register_env("ant")
class AntEnv(LocomotionEnv):
    """Ant, after DiffRL's ``AntEnv`` (obs 37, action 8, dt 1/60 s with 16 substeps, 1000 steps).

    * Model: Newton's ``nv_ant.xml`` (the same geometry as DiffRL's ``ant.xml``) at density 1000
      (the file says 5): torso 96.8 kg, 182 kg in all. One free root and 8 hinges.
    * Actuation: joint torque ``action * action_strength`` with ``action_strength = 200`` on each
      hinge, in the file's body order (hip_1, ankle_1, hip_2, ..., ankle_4), as DiffRL does; the
      MJCF motor gears are not used.
    * Joints: armature 0.05 on every dof (root included, as dflex's loader does), limits from the
      file with ``limit_ke = 1e3``, stiffness 0. **Damping 11 N m s/rad, always on**: dflex's joint
      kernel applies its ``limit_kd`` (10) to the joint rate unconditionally, on top of the loader's
      ``damping = 1``; Newton's ``limit_kd`` acts only beyond a limit, so we put 1 + 10 into
      Newton's passive ``joint_damping`` and set its ``limit_kd`` to 0.
    * Contact: every contact sphere (torso sphere centre, both end centres of every capsule, 25
      per ant) against ``z = 0``, nominal ``ke 4e4, kd 1e4, kf 3e3, mu 0.75`` per world
      (``("params", "contact_*")``); see :func:`~torchrl_shac.envs.articulation.ground_contact_kernel`.
      Friction is clamped to ``mu (fn + fd)`` (normal plus damping force), as in dflex.
    * Integration: semi-implicit Euler with the mass matrix formed once per control step, as
      dflex, except that the contact dampers, sticking friction and joint damping are integrated
      backward-Euler (``implicit_contact=True``, the default; ``False`` gives dflex's explicit
      update). Same forces, different time discretization: explicitly these dampers are unstable
      on light links at DiffRL's ``kd`` and substeps, which blows up the gradients (not the
      forward pass); see :mod:`torchrl_shac.envs.articulation`.
    * Start: root at height 0.75 with identity rotation (DiffRL's -90 deg about x only maps its
      z-up asset into its y-up world), joints ``[0, 1, 0, -1, 0, -1, 0, 1]``; stochastic init as in
      :meth:`~torchrl_shac.envs.locomotion.LocomotionEnv._sample_initial_state`.
    * Observation (37): see :mod:`torchrl_shac.envs.locomotion`. Frame changes from DiffRL: height
      and "up" are z components; the quaternion is the raw root rotation (identity at the start,
      where DiffRL's includes its start rotation); the root velocity part of the state is the COM
      velocity (Newton's convention), the observation shows the torso-origin velocity as DiffRL
      does (identical for the symmetric ant torso).
    * Reward: ``v_x + 0.1 up_z + heading + (height - 0.27)`` (action penalty 0); target
      ``(10000, 0, 0)`` from the start position.
    * Termination: torso height below 0.27 (``early_termination``); truncation at 1000 steps.
    """

    mjcf_path = newton_asset("nv_ant.xml")
    density = 1000.0
    observation_dim = 37
    action_dim = 8
    default_episode_length = 1000
    frame_dt = 1.0 / 60.0
    substeps = 16
    start_height = 0.75
    start_joint_q = (0.0, 1.0, 0.0, -1.0, 0.0, -1.0, 0.0, 1.0)
    target = (10000.0, 0.0, 0.0)
    gear = (1.0,) * 8
    termination_height = 0.27
    action_strength = 200.0
    contact_ke = 4.0e4
    contact_kd = 1.0e4
    contact_kf = 3.0e3
    contact_mu = 0.75
    #: dflex loader constants
    joint_armature = 0.05
    joint_damping = 1.0
    limit_ke = 1.0e3
    limit_kd = 10.0

    def _configure_template(self, b) -> None:
        n = b.joint_dof_count
        b.joint_armature = [self.joint_armature] * n
        b.joint_stiffness = [0.0] * n
        b.joint_target_ke = [0.0] * n
        b.joint_target_kd = [0.0] * n
        hinge = np.arange(n) >= 6
        b.joint_damping = [self.joint_damping + self.limit_kd if h else 0.0 for h in hinge]
        b.joint_limit_ke = [self.limit_ke if h else 0.0 for h in hinge]
        b.joint_limit_kd = [0.0] * n

    def _compute_reward(self, obs, state, action, params):
        return obs[:, 5] + 0.1 * obs[:, self._i_up] + obs[:, self._i_heading] + (obs[:, 0] - self.termination_height)

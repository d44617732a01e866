"""DiffRL's Hopper with dflex-style ground contact (z-up, planar)."""

from __future__ import annotations

import math

import torch

from torchrl_shac.envs.planar import PlanarLocomotionEnv, _replace_once, gymnasium_asset
from torchrl_shac.envs.registry import register_env

__all__ = ["HopperEnv"]


@register_env("hopper")
class HopperEnv(PlanarLocomotionEnv):
    """Hopper, after DiffRL's ``HopperEnv`` (obs 11, action 3, dt 1/60 s with 16 substeps, 1000 steps).

    * Model: gymnasium's ``hopper.xml`` (Hopper-v5), patched to DiffRL's ``hopper.xml``: the foot
      capsule's centre 0.06 m (not 0.065 m) ahead of the ankle; bodies, capsule sizes, joint axes
      and ranges (thigh and leg ``[-150, 0]`` deg, foot ``[-45, 45]`` deg) are the same in both.
      Density 1000 (DiffRL's loader and Newton's default): 15.8 kg in all. Per-geom friction,
      ``ref`` and MuJoCo's contact/solver settings are not used (dflex does not read them either).
    * Root: one Newton D6 joint (slide x, slide z, pitch about +y) at the torso centre, 1.25 m
      above the ground at ``joint_q = 0``. The file puts ``rootx`` 1.25 m below the torso, which
      Newton's importer would take as the D6 anchor (pitching about a point on the ground), and
      gives ``rootz`` ``ref = 1.25``; DiffRL overrides the first link's frame with the origin, so
      its hopper also pitches about the torso centre with ``z = 0`` at 1.25 m. We patch the file
      the same way (``rootx`` at the torso, no ``ref``).
    * Actuation: ``action * action_strength`` with ``action_strength = 200`` on the three hinges
      (gear 1 each), as DiffRL's ``joint_act[3:]``; the file's motor gears (200) are not applied on
      top.
    * Joints, as DiffRL's ``parse_mjcf(damping=2, armature=1, stiffness=0, limit_ke=1e3,
      limit_kd=10, load_stiffness=True)``: armature 1.0 on every dof, the root's three included
      (dflex's loader ignores the file's ``armature="0"`` without ``load_armature``); stiffness 0;
      limits from the file with ``limit_ke = 1e3``, root unlimited. **Damping 12 on the hinges and
      10 on the root dofs, always on**: dflex's prismatic/revolute joint kernel applies ``limit_kd``
      (10) to the joint rate unconditionally, on top of the joint's damping (2 for the hinges,
      which have no ``damping`` attribute, 0 for the root); its planar root is a chain of such
      joints, so the torso's x, z and pitch rates are damped by 10 too. Newton's ``limit_kd`` acts
      only beyond a limit, so the sums go into Newton's passive ``joint_damping`` and its
      ``limit_kd`` is 0.
    * Contact: both end-sphere centres of the four capsules (8 points) against ``z = 0``, nominal
      ``ke 2e4, kd 1e3, kf 1e3, mu 0.9`` per world (``("params", "contact_*")``).
    * Integration: as :class:`~torchrl_shac.envs.ant.AntEnv` (mass matrix once per control step,
      contact dampers, sticking friction and joint damping backward-Euler with the default
      ``implicit_contact=True``).
    * Start: all coordinates 0 (torso centre at 1.25 m, foot capsule bottom 4 cm above the
      ground). Stochastic init as DiffRL: root x, z ``+U(-0.05, 0.05)``, pitch ``U(-0.05, 0.05)``,
      joints ``+U(-0.05, 0.05)``, all velocities ``U(-0.05, 0.05)``.
    * Observation (11): ``[z, pitch, thigh, leg, foot, v_x, v_z, pitch rate, 3 joint rates]``
      (DiffRL's ``cat([joint_q[1:], joint_qd])``; z relative to the start height 1.25 m).
    * Reward: ``v_x + h_rew + (1 - pitch^2 / (pi/6)^2) - 0.1 |a|^2`` with ``d = clip(z - (-0.45 +
      0.15), -1, 0.3)`` and ``h_rew = -200 d^2`` if ``d < 0`` else ``d``.
    * Termination: ``z < -0.45``, i.e. **relative**: the torso centre more than 0.45 m below its
      start height, absolute height below 0.80 m (gymnasium's Hopper uses ``z > 0.7`` absolute);
      truncation at 1000 steps.
    """

    observation_dim = 11
    action_dim = 3
    default_episode_length = 1000
    frame_dt = 1.0 / 60.0
    substeps = 16
    start_root = (0.0, 0.0, 0.0)
    start_joint_q = (0.0, 0.0, 0.0)
    root_origin = (0.0, 0.0, 1.25)
    gear = (1.0, 1.0, 1.0)
    termination_height = -0.45
    termination_height_tolerance = 0.15
    termination_angle = math.pi / 6.0
    height_rew_scale = 1.0
    action_penalty = -0.1
    action_strength = 200.0
    contact_ke = 2.0e4
    contact_kd = 1.0e3
    contact_kf = 1.0e3
    contact_mu = 0.9
    joint_armature = 1.0
    default_damping = 2.0
    limit_ke = 1.0e3
    limit_kd = 10.0
    init_pos_noise = 0.05
    init_pitch_noise = 0.05
    init_joint_noise = 0.05
    init_vel_noise = 0.05

    def _asset_xml(self) -> str:
        with open(gymnasium_asset("hopper.xml")) as f:
            xml = f.read()
        xml = _replace_once(xml, 'name="rootx" pos="0 0 -1.25"', 'name="rootx" pos="0 0 0"')
        xml = _replace_once(xml, 'name="rootz" pos="0 0 -1.25" ref="1.25"', 'name="rootz" pos="0 0 0"')
        # DiffRL's foot capsule centre is 0.06 m ahead of the ankle (gymnasium: 0.065 m)
        xml = _replace_once(xml, 'pos="-0.065 0 0.1"', 'pos="-0.07 0 0.1"')
        return xml

    def _compute_reward(self, obs, state, action, params):
        d = torch.clamp(obs[:, 0] - (self.termination_height + self.termination_height_tolerance), -1.0, 0.3)
        h_rew = torch.where(d < 0.0, -200.0 * d * d, self.height_rew_scale * d)
        angle_rew = 1.0 - obs[:, 1] ** 2 / self.termination_angle**2
        return obs[:, self._i_vx] + h_rew + angle_rew + self.action_penalty * (action**2).sum(-1)

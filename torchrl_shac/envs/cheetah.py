"""DiffRL's (half) Cheetah with dflex-style ground contact (z-up, planar)."""

from __future__ import annotations

from torchrl_shac.envs.planar import PlanarLocomotionEnv, _replace_once, gymnasium_asset
from torchrl_shac.envs.registry import register_env

__all__ = ["CheetahEnv"]


@register_env("cheetah")
class CheetahEnv(PlanarLocomotionEnv):
    """Half-Cheetah, after DiffRL's ``CheetahEnv`` (obs 17, action 6, dt 1/60 s, 16 substeps, 1000 steps).

    * Model: gymnasium's ``half_cheetah.xml`` (the same bodies, capsules, joint axes, stiffness and
      damping as DiffRL's), with DiffRL's joint ranges where they differ: ``fthigh [-1.5, 0.8]``
      (gymnasium ``[-1, 0.7]``), ``fshin [-1.2, 1.1]`` (``[-1.2, 0.87]``), ``ffoot [-3.1, -0.3]``
      (``[-0.5, 0.5]``); ``bthigh [-0.52, 1.05]``, ``bshin [-0.785, 0.785]``, ``bfoot [-0.4,
      0.785]`` are the same. Note that DiffRL's ``ffoot`` range excludes its start angle 0: the
      limit spring (1e3) against the joint stiffness (60, towards 0) settles the front foot near
      -0.28 rad. Density 1000: 21.2 kg in all (the file's ``settotalmass="14"`` is a MuJoCo
      compiler option that neither dflex nor Newton applies).
    * Root: one Newton D6 joint (slide x, slide z, pitch about +y) at the torso origin, which we
      place 1.0 m above the ground at ``joint_q = 0`` (DiffRL: ``joint_X_pj`` of the root at height
      1.0 in its y-up world; gymnasium: 0.7), so the generalized coordinates equal DiffRL's.
    * Actuation: ``action * action_strength`` with ``action_strength = 200`` on all six hinges
      (gear 1 each), as DiffRL's ``joint_act[3:]``; the file's motor gears (120, 90, 60, 120, 60,
      30) are not used, as in DiffRL.
    * Joints, as DiffRL's ``parse_mjcf(damping=1, armature=0.1, stiffness=0, limit_ke=1e3,
      limit_kd=10, load_stiffness=True)``: armature 0.1 on every dof, the root's three included;
      stiffness from the file (240, 180, 120, 180, 120, 60 towards 0; root 0); limits with
      ``limit_ke = 1e3``, root unlimited. **Damping = the file's (6, 4.5, 3, 4.5, 3, 1.5; root 0)
      plus 10 on every dof, always on** (dflex's ``limit_kd`` acts on the joint rate
      unconditionally, on the chained prismatic/revolute root too); Newton's ``limit_kd`` is 0.
    * Contact: both end-sphere centres of the eight capsules (torso, head, six limbs; 16 points)
      against ``z = 0``, nominal ``ke 2e4, kd 1e3, kf 1e3, mu 1.0`` per world.
    * Integration: as :class:`~torchrl_shac.envs.ant.AntEnv` (``implicit_contact=True``).
    * Start: root ``(x, z, pitch) = (0, -0.2, 0)`` (torso at 0.8 m), joints 0. Stochastic init as
      DiffRL: root x, z ``+U(-0.1, 0.1)``, pitch ``U(-0.1, 0.1)``, joints ``+U(-0.1, 0.1)``, all
      velocities ``U(-0.25, 0.25)``.
    * Observation (17): ``[z, pitch, 6 joint angles, v_x, v_z, pitch rate, 6 joint rates]``
      (DiffRL's ``cat([joint_q[1:], joint_qd])``; z relative to 1.0 m).
    * Reward: ``v_x - 0.1 |a|^2`` (``obs[8]``). Termination: none (time limit 1000 steps only).
    """

    observation_dim = 17
    action_dim = 6
    default_episode_length = 1000
    frame_dt = 1.0 / 60.0
    substeps = 16
    start_root = (0.0, -0.2, 0.0)
    start_joint_q = (0.0,) * 6
    root_origin = (0.0, 0.0, 1.0)
    gear = (1.0,) * 6
    termination_height = None
    action_penalty = -0.1
    action_strength = 200.0
    contact_ke = 2.0e4
    contact_kd = 1.0e3
    contact_kf = 1.0e3
    contact_mu = 1.0
    joint_armature = 0.1
    default_damping = 1.0
    limit_ke = 1.0e3
    limit_kd = 10.0
    #: DiffRL's ranges where its asset differs from gymnasium's (hinge index: fthigh 3, fshin 4, ffoot 5)
    limit_overrides = {3: (-1.5, 0.8), 4: (-1.2, 1.1), 5: (-3.1, -0.3)}
    init_pos_noise = 0.1
    init_pitch_noise = 0.1
    init_joint_noise = 0.1
    init_vel_noise = 0.25

    def _asset_xml(self) -> str:
        with open(gymnasium_asset("half_cheetah.xml")) as f:
            xml = f.read()
        return _replace_once(xml, '<body name="torso" pos="0 0 .7">', '<body name="torso" pos="0 0 1.0">')

    def _compute_reward(self, obs, state, action, params):
        return obs[:, self._i_vx] + self.action_penalty * (action**2).sum(-1)

"""Common base of the planar locomotion envs (Hopper, Cheetah), DiffRL-style, z-up.

The robots move in the world's x-z plane. Newton's MJCF importer turns the three root joints of
the MuJoCo files (``rootx`` slide, ``rootz`` slide, ``rooty`` hinge) into one D6 joint with two
linear dofs (x, z) and one angular dof (pitch about +y), followed by the hinges. The simulator
state of a world is Newton's generalized coordinates, the same numbers as DiffRL's (whose dflex
loader chains two prismatic and one revolute joint instead):

* ``joint_q``: ``[root x, root z, root pitch, joint angles]``; x and z are displacements of the
  torso origin from its rest position in the asset (the root joint's frame), pitch in radians;
* ``joint_qd``: ``[root x rate, root z rate, pitch rate, joint rates]`` (joint-frame rates, i.e.
  the velocity of the torso origin; D6 joints have no COM/origin conversion).

Observation (DiffRL's ``cat([joint_q[1:], joint_qd])``): ``[0]`` root z (relative), ``[1]`` pitch,
``[2:2+n]`` joint angles, ``[2+n]`` forward velocity, ``[3+n]`` vertical velocity, ``[4+n]`` pitch
rate, then the joint rates (unscaled). DiffRL's y-up rotation of the asset only relabels world
axes; the generalized coordinates (and so the observation) are unchanged by our z-up frame.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import newton
import numpy as np
import torch

from torchrl_shac.envs.locomotion import LocomotionEnv

__all__ = ["PlanarLocomotionEnv", "gymnasium_asset", "load_mjcf_string"]

#: number of root dofs of a planar robot (x, z, pitch)
ROOT_DOFS = 3


def gymnasium_asset(name: str) -> str:
    """Path of a MuJoCo asset shipped with gymnasium (``gymnasium/envs/mujoco/assets``)."""
    import os

    import gymnasium

    return os.path.join(os.path.dirname(gymnasium.__file__), "envs", "mujoco", "assets", name)


def load_mjcf_string(xml: str, *, ignore_names: Sequence[str] = ("floor",)) -> newton.ModelBuilder:
    """One robot from MJCF text as a ``ModelBuilder`` (z-up, gravity -9.81 z), floor dropped."""
    builder = newton.ModelBuilder()
    builder.add_mjcf(xml, ignore_names=list(ignore_names), parse_sites=False, parse_visuals=False)
    return builder


def _replace_once(xml: str, old: str, new: str) -> str:
    if xml.count(old) != 1:
        raise ValueError(
            f"asset patch: expected exactly one {old!r} in the MJCF file, found {xml.count(old)}; the installed "
            "gymnasium's MuJoCo asset has changed: use a gymnasium 1.x release (pyproject's range) or update the patch."
        )
    return xml.replace(old, new)


class PlanarLocomotionEnv(LocomotionEnv):
    """A planar robot (D6 root: x, z, pitch) from MJCF with dflex contact (``solver``: see LocomotionEnv).

    Subclasses set the class constants, :meth:`_asset_xml` (the patched MJCF text) and
    :meth:`_compute_reward`; :meth:`_configure_template` sets the joint constants the way DiffRL's
    loader does (see :meth:`_configure_template`).

    The physics parameters ``action_strength``, ``contact_ke``, ``contact_kd``, ``contact_kf`` and
    ``contact_mu`` are per world (``("params", name)``) and receive gradients.
    """

    #: every solver; the fused and table ones eliminate the world-attached D6 root like any other joint
    solvers = ("fused", "newton", "table", "levels", "fused_levels")
    #: start pose: root (x, z, pitch) and joint angles, in generalized coordinates
    start_root: Sequence[float] = (0.0, 0.0, 0.0)
    #: root position of the asset's torso (world frame) at ``joint_q = 0``
    root_origin: Sequence[float] = (0.0, 0.0, 0.0)
    #: stochastic init (DiffRL): root x/z ``+U(-a, a)``, pitch ``U(-b, b)``, joints ``+U(-a, a)``,
    #: velocities ``U(-c, c)``
    init_pos_noise: float = 0.0
    init_pitch_noise: float = 0.0
    init_joint_noise: float = 0.0
    init_vel_noise: float = 0.0
    #: dflex loader constants (DiffRL's ``parse_mjcf`` arguments)
    joint_armature: float = 0.0
    #: damping of hinges without a ``damping`` attribute (dflex reads only the joint's own attribute)
    default_damping: float = 0.0
    limit_ke: float = 1.0e3
    limit_kd: float = 10.0
    #: per-hinge overrides of the limits, ``{joint index (0 = first hinge): (lower, upper)}``
    limit_overrides: Mapping[int, tuple[float, float]] = {}
    #: termination on the relative root height (``None``: time limit only)
    termination_height: float | None = None

    def _asset_xml(self) -> str:  # pragma: no cover - abstract
        raise NotImplementedError

    # ------------------------------------------------------------------ construction
    def _configure_template(self, b) -> None:
        """DiffRL's loader constants: armature ``joint_armature`` on every dof (root included);
        passive damping = the joint's own ``damping`` attribute (else :attr:`default_damping`)
        plus ``limit_kd`` on every dof, root included (dflex's prismatic/revolute joint kernel
        applies ``limit_kd * qd`` unconditionally, and its planar root is a chain of such joints;
        Newton's ``limit_kd`` acts only beyond a limit, so it is set to 0 here); stiffness from the
        joint's attribute towards 0; ``limit_ke`` on the hinges, root unlimited."""
        n = b.joint_dof_count
        hinge = np.arange(n) >= ROOT_DOFS
        b.joint_armature = [self.joint_armature] * n
        damping = list(self._file_damping)
        b.joint_damping = [d + self.limit_kd for d in damping]
        b.joint_limit_ke = [self.limit_ke if h else 0.0 for h in hinge]
        b.joint_limit_kd = [0.0] * n
        b.joint_target_ke = [0.0] * n
        b.joint_target_kd = [0.0] * n
        b.joint_stiffness = [s if h else 0.0 for s, h in zip(b.joint_stiffness, hinge, strict=True)]
        b.joint_rest_q = [0.0] * b.joint_coord_count
        lower, upper = list(b.joint_limit_lower), list(b.joint_limit_upper)
        for j, (lo, hi) in self.limit_overrides.items():
            lower[ROOT_DOFS + j], upper[ROOT_DOFS + j] = float(lo), float(hi)
        b.joint_limit_lower, b.joint_limit_upper = lower, upper

    def _build(self) -> None:
        xml = self._asset_xml()
        template = load_mjcf_string(xml)
        if list(template.joint_type)[0] != newton.JointType.D6 or template.joint_dof_dim[0] != (2, 1):
            raise ValueError(
                f"{type(self).__name__}: expected a D6 root with 2 linear and 1 angular dof (rootx, rootz, rooty), "
                f"got joint type {list(template.joint_type)[0]} with dof dims {template.joint_dof_dim[0]}."
            )
        # dflex reads the damping attribute of each joint only (MuJoCo class defaults are ignored)
        self._file_damping = self._damping_from_xml(xml, template.joint_dof_count)
        self._configure_template(template)
        self.sim = self._make_sim(template, act_offset=ROOT_DOFS)
        self.n_coords = self.sim.coords_per_world
        self.n_dofs = self.sim.dofs_per_world
        if self.n_coords != self.n_dofs or self.action_dim != self.n_dofs - ROOT_DOFS:
            raise ValueError(
                f"{type(self).__name__}: action_dim={self.action_dim} but the model has {self.n_dofs} dofs "
                f"({self.n_coords} coordinates), i.e. {self.n_dofs - ROOT_DOFS} actuated."
            )
        if self.action_dim != len(self.gear) or len(self.start_joint_q) != self.action_dim:
            raise ValueError(
                f"{type(self).__name__}: len(gear)={len(self.gear)} and len(start_joint_q)={len(self.start_joint_q)} "
                f"must both equal action_dim={self.action_dim}."
            )
        q0 = np.concatenate([np.asarray(self.start_root, np.float32), np.asarray(self.start_joint_q, np.float32)])
        self._start_q = torch.as_tensor(q0, device=self.device)

    def _damping_from_xml(self, xml: str, n_dofs: int) -> list[float]:
        import xml.etree.ElementTree as ET

        world = ET.fromstring(xml).find("worldbody")
        vals = [float(j.attrib.get("damping", self.default_damping)) for j in world.iter("joint")]
        if len(vals) != n_dofs:
            raise ValueError(f"{type(self).__name__}: the MJCF has {len(vals)} <joint> elements, expected one per dof "
                             f"({n_dofs}).")
        return vals

    # ------------------------------------------------------------------ hooks
    def _state_layout(self) -> Mapping[str, int]:
        n = ROOT_DOFS + self.action_dim
        return {"joint_q": n, "joint_qd": n}

    def _sample_initial_state(self, n: int, generator: torch.Generator) -> dict[str, torch.Tensor]:
        """DiffRL's start state; with ``stochastic_init``: root x, z ``+U(-a, a)``, pitch
        ``U(-b, b)``, joints ``+U(-a, a)``, all velocities ``U(-c, c)`` (per env, see the class)."""
        q = self._start_q.expand(n, -1).clone()
        pos = q[:, 0:2] + self.uniform(n, 2, -self.init_pos_noise, self.init_pos_noise, generator=generator)
        pitch = q[:, 2:3] + self.uniform(n, 1, -self.init_pitch_noise, self.init_pitch_noise, generator=generator)
        noise = self.init_joint_noise
        joints = q[:, 3:] + self.uniform(n, self.action_dim, -noise, noise, generator=generator)
        qd = self.uniform(n, self.n_dofs, -self.init_vel_noise, self.init_vel_noise, generator=generator)
        return {"joint_q": torch.cat([pos, pitch, joints], dim=-1).contiguous(), "joint_qd": qd.contiguous()}

    def _aux_layout(self):
        return {}  # the observation below is computed in torch

    def _compute_observation(self, state, action, params) -> torch.Tensor:
        return torch.cat([state["joint_q"][:, 1:], state["joint_qd"]], dim=-1)

    @property
    def _i_vx(self) -> int:
        """Index of the forward velocity in the observation."""
        return 2 + self.action_dim

    def _compute_terminated(self, obs, state) -> torch.Tensor:
        if self.termination_height is None:
            return torch.zeros(obs.shape[0], dtype=torch.bool, device=obs.device)
        return obs[:, 0] < self.termination_height

    # ------------------------------------------------------------------ helpers
    def root_height(self, state: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Absolute height (z) of the torso origin, ``[num_envs]``."""
        return state["joint_q"][:, 1] + float(self.root_origin[2])

"""A damped pendulum as a differentiable Warp env: the complete example of the "write your own env" tutorial.

The docs build (``sphinx -b doctest``) and ``tests/test_docs.py`` import and run this file, so
the code shown in the tutorial is the code that is tested.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import torch
import warp as wp

from torchrl_shac.envs import WarpEnv, register_env
from torchrl_shac.envs.base import wrap_angle

__all__ = ["DampedPendulumEnv"]


# --8<-- [start:kernel]
@wp.kernel
def pendulum_substep(
    q: wp.array(dtype=wp.float32),  # angle, one per world (0 = upright)
    qd: wp.array(dtype=wp.float32),  # angular velocity
    action: wp.array(dtype=wp.float32),  # in [-1, 1]
    gravity: wp.array(dtype=wp.float32),  # one physics parameter per world
    mass: wp.array(dtype=wp.float32),
    length: wp.array(dtype=wp.float32),
    damping: wp.array(dtype=wp.float32),
    max_torque: wp.array(dtype=wp.float32),
    dt: float,
    q_out: wp.array(dtype=wp.float32),
    qd_out: wp.array(dtype=wp.float32),
):
    w = wp.tid()
    inertia = mass[w] * length[w] * length[w]  # a point mass on a massless rod
    torque = max_torque[w] * action[w] - damping[w] * qd[w]
    qdd = gravity[w] / length[w] * wp.sin(q[w]) + torque / inertia
    qd_new = qd[w] + dt * qdd  # semi-implicit Euler
    qd_out[w] = qd_new
    q_out[w] = q[w] + dt * qd_new


# --8<-- [end:kernel]


# --8<-- [start:env]
@register_env("damped_pendulum")
class DampedPendulumEnv(WarpEnv):
    """Swing a damped pendulum up and hold it (obs 3, action 1, 200 steps of 0.05 s).

    * Observation ``[cos(theta), sin(theta), theta_dot]``; ``theta = 0`` is upright.
    * Reward ``-(theta^2 + 0.1 theta_dot^2 + 0.001 torque^2)`` with ``theta`` wrapped to ``(-pi, pi]``.
    * Start hanging down; with ``stochastic_init``, ``U(-0.5, 0.5)`` is added to the angle and the
      velocity.
    * Physics parameters (per world, differentiable): ``gravity``, ``mass``, ``length``,
      ``damping`` and ``max_torque``.
    """

    observation_dim = 3
    action_dim = 1
    default_episode_length = 200
    frame_dt = 0.05
    substeps = 5

    def _state_layout(self) -> Mapping[str, int]:
        return {"joint_q": 1, "joint_qd": 1}

    def _param_defaults(self) -> Mapping[str, float]:
        return {"gravity": 9.81, "mass": 1.0, "length": 1.0, "damping": 0.1, "max_torque": 5.0}

    def _simulate(self, action, state_in, params, state_out) -> None:
        dt = self.frame_dt / self.substeps
        q, qd = state_in["joint_q"], state_in["joint_qd"]
        record = state_out["joint_q"].requires_grad  # the call is recorded on a tape
        for i in range(self.substeps):
            last = i == self.substeps - 1
            # every substep writes fresh arrays, so that the tape can replay it backwards
            q_next = state_out["joint_q"] if last else wp.empty_like(q, requires_grad=record)
            qd_next = state_out["joint_qd"] if last else wp.empty_like(qd, requires_grad=record)
            wp.launch(
                pendulum_substep,
                dim=self.num_envs,
                inputs=[q, qd, action, params["gravity"], params["mass"], params["length"], params["damping"],
                        params["max_torque"], dt],
                outputs=[q_next, qd_next],
                device=self.wp_device,
            )
            q, qd = q_next, qd_next

    def _sample_initial_state(self, n: int, generator: torch.Generator) -> dict[str, torch.Tensor]:
        q = math.pi + self.uniform(n, 1, -0.5, 0.5)  # self.uniform draws from the env's generator
        qd = self.uniform(n, 1, -0.5, 0.5)
        return {"joint_q": q, "joint_qd": qd}

    def _compute_observation(self, state, action, params) -> torch.Tensor:
        th, thd = state["joint_q"][:, 0], state["joint_qd"][:, 0]
        return torch.stack([torch.cos(th), torch.sin(th), thd], dim=-1)

    def _compute_reward(self, obs, state, action, params) -> torch.Tensor:
        th, thd = wrap_angle(state["joint_q"][:, 0]), state["joint_qd"][:, 0]
        torque = params["max_torque"] * action[:, 0]
        return -(th**2 + 0.1 * thd**2 + 0.001 * torque**2)


# --8<-- [end:env]

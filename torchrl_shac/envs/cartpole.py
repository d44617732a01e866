"""Cartpole swing-up (DiffRL's ``CartPoleSwingUp``), simulated by a Warp kernel.

The cart slides on a rail (prismatic dof ``x``) and carries a pole on a hinge (``theta``, 0 is
upright). Each control step (dt = 1/60 s) runs 4 semi-implicit Euler substeps of the exact
Lagrangian dynamics of a cart and a uniform rod, one kernel launch per substep with explicit
per-substep state buffers, so a ``wp.Tape`` over the step differentiates it exactly.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import torch
import warp as wp

from torchrl_shac.envs.base import WarpEnv, wrap_angle
from torchrl_shac.envs.registry import register_env

__all__ = ["CartpoleSwingUpEnv"]


@wp.kernel
def _cartpole_substep(
    q: wp.array(dtype=wp.float32),
    qd: wp.array(dtype=wp.float32),
    action: wp.array(dtype=wp.float32),
    action_strength: wp.array(dtype=wp.float32),
    gravity: wp.array(dtype=wp.float32),
    cart_mass: wp.array(dtype=wp.float32),
    pole_mass: wp.array(dtype=wp.float32),
    pole_length: wp.array(dtype=wp.float32),
    armature: float,
    damping: float,
    dt: float,
    q_out: wp.array(dtype=wp.float32),
    qd_out: wp.array(dtype=wp.float32),
):
    w = wp.tid()
    x = q[2 * w]
    th = q[2 * w + 1]
    xd = qd[2 * w]
    thd = qd[2 * w + 1]
    mc = cart_mass[w]
    mp = pole_mass[w]
    half = 0.5 * pole_length[w]
    inertia = mp * pole_length[w] * pole_length[w] / 12.0
    s = wp.sin(th)
    c = wp.cos(th)
    # mass matrix [[a, b], [b, d]] of (x, theta), with joint armature on the diagonal
    a = mc + mp + armature
    b = mp * half * c
    d = inertia + mp * half * half + armature
    f_x = action[w] * action_strength[w] + mp * half * s * thd * thd - damping * xd
    f_th = mp * gravity[w] * half * s - damping * thd
    det = a * d - b * b
    xdd = (d * f_x - b * f_th) / det
    thdd = (a * f_th - b * f_x) / det
    xd_new = xd + dt * xdd
    thd_new = thd + dt * thdd
    qd_out[2 * w] = xd_new
    qd_out[2 * w + 1] = thd_new
    q_out[2 * w] = x + dt * xd_new
    q_out[2 * w + 1] = th + dt * thd_new


@register_env("cartpole_swingup")
class CartpoleSwingUpEnv(WarpEnv):
    """Cartpole swing-up, after DiffRL's ``CartPoleSwingUp`` (obs 5, action 1, 240 steps).

    * Observation ``[x, x_dot, sin(theta), cos(theta), theta_dot]``; ``theta = 0`` is upright.
    * Reward ``-(theta^2 + 0.1 theta_dot^2 + 0.05 x^2 + 0.1 x_dot^2)`` with ``theta`` wrapped to
      ``(-pi, pi]``.
    * Action in ``[-1, 1]`` times ``action_strength`` (1000, DiffRL's value) is the cart force.
    * Start: hanging down (``theta = pi``); with ``stochastic_init`` both joint positions get
      ``U(-pi/2, pi/2)`` and both velocities ``U(-0.25, 0.25)`` added, as DiffRL does.
    * No early termination: episodes end by truncation after 240 steps (4 s).

    DiffRL takes its masses from a URDF asset that the reference notes do not record, so the
    inertial values here are our own choice, picked so that the nominal 1000 N force is a
    realistic actuator for the system (peak cart acceleration about 30 m/s^2): cart 20 kg, a
    uniform 1 m pole of 10 kg, joint armature 0.1 and no joint damping. ``action_strength``,
    ``gravity``, ``cart_mass``, ``pole_mass`` and ``pole_length`` are per-world physics
    parameters and receive gradients.

    Examples:
        >>> import torch
        >>> from torchrl_shac.envs import make_env
        >>> env = make_env("cartpole_swingup", num_envs=4, device="cpu", seed=0)
        >>> td = env.reset()
        >>> td["observation"].shape
        torch.Size([4, 5])
        >>> td["action"] = torch.zeros(4, 1, requires_grad=True)
        >>> td = env.step(td)
        >>> td["next", "reward"].sum().backward()
        >>> td["action"].grad.shape
        torch.Size([4, 1])
    """

    observation_dim = 5
    action_dim = 1
    default_episode_length = 240
    frame_dt = 1.0 / 60.0
    substeps = 4
    armature = 0.1
    joint_damping = 0.0

    def _state_layout(self) -> Mapping[str, int]:
        return {"joint_q": 2, "joint_qd": 2}

    def _param_defaults(self) -> Mapping[str, float]:
        return {
            "action_strength": 1000.0,
            "gravity": 9.81,
            "cart_mass": 20.0,
            "pole_mass": 10.0,
            "pole_length": 1.0,
        }

    def _simulate(self, action, state_in, params, state_out) -> None:
        n = self.num_envs
        dt = self.frame_dt / self.substeps
        q, qd = state_in["joint_q"], state_in["joint_qd"]
        record = state_out["joint_q"].requires_grad  # recorded on a tape: intermediates need gradients
        for i in range(self.substeps):
            last = i == self.substeps - 1
            q_next = state_out["joint_q"] if last else wp.empty_like(q, requires_grad=record)
            qd_next = state_out["joint_qd"] if last else wp.empty_like(qd, requires_grad=record)
            wp.launch(
                _cartpole_substep,
                dim=n,
                inputs=[
                    q,
                    qd,
                    action,
                    params["action_strength"],
                    params["gravity"],
                    params["cart_mass"],
                    params["pole_mass"],
                    params["pole_length"],
                    self.armature,
                    self.joint_damping,
                    dt,
                ],
                outputs=[q_next, qd_next],
                device=self.wp_device,
            )
            q, qd = q_next, qd_next

    def _sample_initial_state(self, n: int, generator: torch.Generator) -> dict[str, torch.Tensor]:
        # no tensor from host data here: a CUDA graph of a window with resets cannot capture the upload
        q = self.uniform(n, 2, -math.pi / 2, math.pi / 2, generator=generator)
        q[:, 1] += math.pi  # the pole starts hanging down
        qd = self.uniform(n, 2, -0.25, 0.25, generator=generator)
        return {"joint_q": q, "joint_qd": qd}

    def _compute_observation(self, state, action, params) -> torch.Tensor:
        q, qd = state["joint_q"], state["joint_qd"]
        th = q[:, 1]
        return torch.stack([q[:, 0], qd[:, 0], torch.sin(th), torch.cos(th), qd[:, 1]], dim=-1)

    def _compute_reward(self, obs, state, action, params) -> torch.Tensor:
        q, qd = state["joint_q"], state["joint_qd"]
        th = wrap_angle(q[:, 1])
        return -(th**2 + 0.1 * qd[:, 1] ** 2 + 0.05 * q[:, 0] ** 2 + 0.1 * qd[:, 0] ** 2)

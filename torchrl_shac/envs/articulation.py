"""Shared machinery of the articulated locomotion envs (Ant, Humanoid, ...).

* :func:`load_mjcf_template` builds one robot from an MJCF file with Newton's importer (at the
  density DiffRL uses); the env then sets the joint constants the way DiffRL's loader does.
* :func:`ground_contact_kernel` is a dedicated penalty contact of every contact sphere against the
  ``z = 0`` plane with per-world ``ke, kd, kf, mu`` (dflex's model), evaluated at every substep and
  applied as a body wrench.
* :class:`ArticulatedSim` steps ``num_envs`` replicated worlds, one call of
  :meth:`ArticulatedSim.simulate` per control step, with Newton's Featherstone (reduced-coordinate)
  kernels sequenced so that a ``wp.Tape`` differentiates many steps exactly.

Why not ``SolverFeatherstone.step`` itself (Newton 1.8):

1. it keeps one set of mass-matrix buffers ``M, J, P, H, L`` per solver and rewrites them at every
   update, so a tape over several control steps backpropagates every step with the last step's
   matrices; here each control step gets its own;
2. its RNEA backward pass (``eval_rigid_tau``) rewrites its input wrenches ``body_f_ext`` in place
   (public COM wrench -> solve frame). Warp's adjoint kernel replays the forward pass and reads the
   rewritten values, so gradients of anything an external force multiplies (positions, motion
   subspaces) are wrong as soon as there is contact: a horizontal shift of a standing Ant gave
   ``d x_T / d x_0 = 1.05`` instead of 1. :func:`_eval_rigid_tau` is the same computation without
   the rewrite;
3. it forms ``H = J^T M J`` with two dense GEMMs over a block-diagonal ``M``; they were ~40 % of the
   CPU forward+backward time. :func:`_joint_space_inertia_kernel` sums ``S_k . I_b S_l`` over the
   bodies both dofs move (CRBA), one thread per matrix entry;
4. it also rewrites ``state_in.body_q``; here every intermediate is a fresh array when recording.

Time discretization: semi-implicit Euler like Newton and dflex (``qd += dt qdd; q += dt qd``), the
mass matrix formed on the first substep of every control step (dflex's ``MM_caching_frequency =
substeps``), contact forces at every substep. One change, on by default (``implicit_contact``):
the velocity-dependent forces that are stiff — the contact dampers while a point approaches the
ground, friction on each axis while it sticks, and the joint damping — are integrated
backward-Euler, linearized: the substep solves ``(H + dt C) qdd = tau`` with ``C`` the Jacobian of
those forces w.r.t. ``qd`` (``kd J_c^T n n^T J_c`` per active contact, likewise ``kf`` per sticking
axis, ``diag(damping)``). The forces are dflex's; only their time discretization differs, by
``O(dt)``. Explicitly, a damper is stable only while ``dt kd < 2 m_eff`` (the effective mass at the
contact point); a Humanoid toe has ``m_eff`` of about 0.5 kg (foot inertia about the ankle plus
armature 0.006), so ``dt kd / m_eff`` is about 3.5 at DiffRL's ``kd = 5e3`` and 48 substeps, and
although the forward pass stays bounded (the one-sided damper switches off when it overshoots),
its linearization is not: the 16-step action gradient of a standing Humanoid reached 1e9 (1.2
with the implicit update), a fallen Ant's 1e16 after 64 steps (about 4).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import newton
import numpy as np
import warp as wp
from newton._src.solvers.featherstone import kernels as _k
from newton.solvers import SolverFeatherstone

__all__ = [
    "ArticulatedSim",
    "ArticulationSolver",
    "FeatherstoneStepper",
    "ContactTemplate",
    "contact_points_from_shapes",
    "ground_contact_kernel",
    "load_mjcf_template",
    "newton_asset",
]


def newton_asset(name: str) -> str:
    """Path of an MJCF/URDF asset shipped in Newton's wheel (``newton/examples/assets``)."""
    return os.path.join(os.path.dirname(newton.__file__), "examples", "assets", name)


def load_mjcf_template(
    path: str,
    *,
    density: float | None = None,
    ignore_names: Sequence[str] = ("floor",),
) -> newton.ModelBuilder:
    """One robot as a ``ModelBuilder`` (z-up, gravity -9.81 z), its floor geom dropped.

    Args:
        path: MJCF file.
        density: if given, every geom's ``density`` attribute in the file is replaced by it (the
            MuJoCo-style ``nv_ant.xml`` says 5; DiffRL builds its Ant at 1000). Geoms without the
            attribute take Newton's default density, 1000.
        ignore_names: MJCF elements to skip (our ground is the analytic plane of the contact kernel).
    """
    with open(path) as f:
        xml = f.read()
    if density is not None:
        import re

        xml = re.sub(r'density="[^"]*"', f'density="{float(density)}"', xml)
    builder = newton.ModelBuilder()
    builder.add_mjcf(xml, ignore_names=list(ignore_names), parse_sites=False, parse_visuals=False)
    return builder


# ---------------------------------------------------------------------------------------------
# contact


@dataclass
class ContactTemplate:
    """Contact points of one robot (dflex's choice of points), in the frame of their body.

    ``ancestors[i, :n_ancestors[i]]`` are the (world-local) dofs that move point ``i``: the dofs of
    the joints on the path from its body to the root.
    """

    body: np.ndarray  # int32 [P]
    point: np.ndarray  # float32 [P, 3]
    radius: np.ndarray  # float32 [P]
    ancestors: np.ndarray  # int32 [P, A]
    n_ancestors: np.ndarray  # int32 [P]

    @property
    def count(self) -> int:
        return int(self.body.shape[0])


def _quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    # q = (x, y, z, w)
    u, w = q[:3], q[3]
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def _body_ancestor_dofs(builder: newton.ModelBuilder, body: int) -> list[int]:
    child_joint = {int(c): j for j, c in enumerate(builder.joint_child)}
    qd_start = list(builder.joint_qd_start) + [builder.joint_dof_count]
    dofs: list[int] = []
    b = body
    while b >= 0:
        j = child_joint[b]
        dofs.extend(range(int(qd_start[j]), int(qd_start[j + 1])))
        b = int(builder.joint_parent[j])
    return sorted(dofs)


def _dof_pair_bodies(builder: newton.ModelBuilder) -> tuple[np.ndarray, np.ndarray]:
    """For every dof pair ``(k, l)`` of one robot, the bodies moved by both (padded with -1)."""
    if list(builder.joint_child) != list(range(builder.body_count)):
        raise NotImplementedError("expects joint i to be the inbound joint of body i")
    n = builder.joint_dof_count
    moves = np.zeros((n, builder.body_count), dtype=bool)  # moves[k, b]: dof k is on b's root path
    for b in range(builder.body_count):
        moves[_body_ancestor_dofs(builder, b), b] = True
    both = moves[:, None, :] & moves[None, :, :]
    count = both.sum(-1).astype(np.int32).reshape(-1)
    width = max(1, int(count.max()))
    table = np.full((n * n, width), -1, dtype=np.int32)
    for e, row in enumerate(both.reshape(n * n, -1)):
        idx = np.flatnonzero(row)
        table[e, : len(idx)] = idx
    return table, count


def contact_points_from_shapes(builder: newton.ModelBuilder) -> ContactTemplate:
    """dflex's contact points: a sphere's centre, a capsule's two end-sphere centres (both with
    the shape radius) and a box's eight corners (radius 0), in the frame of the owning body."""
    bodies, points, radii = [], [], []
    for s in range(builder.shape_count):
        b = int(builder.shape_body[s])
        if b < 0:
            continue
        tf = np.asarray(builder.shape_transform[s], dtype=np.float64)
        pos, rot = tf[:3], tf[3:7]
        scale = np.asarray(builder.shape_scale[s], dtype=np.float64)
        gtype = int(builder.shape_type[s])
        radius = 0.0
        if gtype == int(newton.GeoType.SPHERE):
            local, radius = [np.zeros(3)], scale[0]
        elif gtype == int(newton.GeoType.CAPSULE):
            # Newton capsules run along their local z axis, half length scale[1]
            local, radius = [np.array([0.0, 0.0, -scale[1]]), np.array([0.0, 0.0, scale[1]])], scale[0]
        elif gtype == int(newton.GeoType.BOX):
            local = [
                np.array([sx * scale[0], sy * scale[1], sz * scale[2]])
                for sx in (-1, 1)
                for sy in (-1, 1)
                for sz in (-1, 1)
            ]
        else:
            raise NotImplementedError(f"ground contact for shape type {newton.GeoType(gtype).name} is not implemented")
        for p in local:
            bodies.append(b)
            points.append(pos + _quat_rotate(rot, p))
            radii.append(radius)
    anc = [_body_ancestor_dofs(builder, b) for b in bodies]
    width = max(len(a) for a in anc)
    table = np.full((len(anc), width), -1, dtype=np.int32)
    for i, a in enumerate(anc):
        table[i, : len(a)] = a
    return ContactTemplate(
        body=np.asarray(bodies, dtype=np.int32),
        point=np.asarray(points, dtype=np.float32),
        radius=np.asarray(radii, dtype=np.float32),
        ancestors=table,
        n_ancestors=np.asarray([len(a) for a in anc], dtype=np.int32),
    )


@wp.func
def _add_implicit_term(
    coef: float,
    d: wp.vec3,
    rp: wp.vec3,
    world: int,
    i: int,
    anc_width: int,
    n_anc: int,
    dofs_per_world: int,
    h_start: int,
    ancestors: wp.array(dtype=wp.int32),
    joint_S_s: wp.array(dtype=wp.spatial_vector),
    H_out: wp.array(dtype=wp.float32),
):
    # H += coef * g g^T with g = J_c^T d, the generalized force of a unit force d at the point
    w = wp.spatial_vector(d, wp.cross(rp, d))
    for k in range(n_anc):
        dk = ancestors[i * anc_width + k]
        gk = wp.dot(joint_S_s[world * dofs_per_world + dk], w)
        for m in range(n_anc):
            dm = ancestors[i * anc_width + m]
            gm = wp.dot(joint_S_s[world * dofs_per_world + dm], w)
            wp.atomic_add(H_out, h_start + dk * dofs_per_world + dm, coef * gk * gm)


@wp.kernel
def ground_contact_kernel(
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    body_com: wp.array(dtype=wp.vec3),
    cp_body: wp.array(dtype=wp.int32),
    cp_point: wp.array(dtype=wp.vec3),
    cp_radius: wp.array(dtype=wp.float32),
    points_per_world: int,
    bodies_per_world: int,
    ke: wp.array(dtype=wp.float32),
    kd: wp.array(dtype=wp.float32),
    kf: wp.array(dtype=wp.float32),
    mu: wp.array(dtype=wp.float32),
    implicit_dt: float,
    ancestors: wp.array(dtype=wp.int32),
    n_ancestors: wp.array(dtype=wp.int32),
    anc_width: int,
    dofs_per_world: int,
    H_start: wp.array(dtype=wp.int32),
    joint_S_s: wp.array(dtype=wp.spatial_vector),
    body_solve_origin: wp.array(dtype=wp.vec3),
    # outputs
    body_f: wp.array(dtype=wp.spatial_vector),
    H_out: wp.array(dtype=wp.float32),
):
    """Penalty contact of one point against the ground plane ``z = 0`` (dflex's model, z-up).

    With ``c = min(p_z, 0)`` at the lowest point ``p`` of the contact sphere and ``v`` its velocity:
    normal ``fn = ke c``, damping ``fd = kd min(v_z, 0)`` while ``c < 0``, box-Coulomb friction
    ``clamp(kf v_t, mu (fn + fd), -mu (fn + fd))`` per tangent axis. The force on the body is
    ``-(ft_x, ft_y, fn + fd)``, applied at ``p`` and accumulated as a COM wrench into ``body_f``.

    With ``implicit_dt > 0`` the kernel also adds ``dt * dF/dv`` of the velocity-dependent terms
    that are active (the damper while approaching, each friction axis while it sticks) to the
    joint-space system matrix ``H_out`` (``+= dt c J_c^T d d^T J_c``), which makes the velocity
    update backward-Euler in those terms (see :class:`ArticulatedSim`).
    """
    tid = wp.tid()
    world = tid // points_per_world
    i = tid - world * points_per_world
    b = world * bodies_per_world + cp_body[i]
    X = body_q[b]
    p = wp.transform_point(X, cp_point[i]) - wp.vec3(0.0, 0.0, cp_radius[i])
    if p[2] >= 0.0:
        return
    x_com = wp.transform_point(X, body_com[b])
    twist = body_qd[b]
    r = p - x_com
    v = wp.spatial_top(twist) + wp.cross(wp.spatial_bottom(twist), r)
    c = p[2]
    kd_w = kd[world]
    kf_w = kf[world]
    fn = c * ke[world]
    fd = wp.min(v[2], 0.0) * kd_w
    lower = mu[world] * (fn + fd)
    upper = -lower
    ftx_raw = kf_w * v[0]
    fty_raw = kf_w * v[1]
    ftx = wp.clamp(ftx_raw, lower, upper)
    fty = wp.clamp(fty_raw, lower, upper)
    f = wp.vec3(-ftx, -fty, -(fn + fd))
    wp.atomic_add(body_f, b, wp.spatial_vector(f, wp.cross(r, f)))
    if implicit_dt > 0.0:
        rp = p - body_solve_origin[b]
        n_anc = n_ancestors[i]
        h_start = H_start[world]
        if v[2] < 0.0:
            _add_implicit_term(implicit_dt * kd_w, wp.vec3(0.0, 0.0, 1.0), rp, world, i, anc_width, n_anc,
                               dofs_per_world, h_start, ancestors, joint_S_s, H_out)  # fmt: skip
        if ftx_raw > lower and ftx_raw < upper:
            _add_implicit_term(implicit_dt * kf_w, wp.vec3(1.0, 0.0, 0.0), rp, world, i, anc_width, n_anc,
                               dofs_per_world, h_start, ancestors, joint_S_s, H_out)  # fmt: skip
        if fty_raw > lower and fty_raw < upper:
            _add_implicit_term(implicit_dt * kf_w, wp.vec3(0.0, 1.0, 0.0), rp, world, i, anc_width, n_anc,
                               dofs_per_world, h_start, ancestors, joint_S_s, H_out)  # fmt: skip


@wp.kernel
def _actuation_kernel(
    action: wp.array(dtype=wp.float32),
    gear: wp.array(dtype=wp.float32),
    strength: wp.array(dtype=wp.float32),
    act_dim: int,
    dofs_per_world: int,
    act_offset: int,
    joint_f: wp.array(dtype=wp.float32),
):
    tid = wp.tid()
    world = tid // act_dim
    j = tid - world * act_dim
    joint_f[world * dofs_per_world + act_offset + j] = action[tid] * gear[j] * strength[world]


@wp.kernel
def _eval_rigid_tau(
    articulation_start: wp.array(dtype=int),
    articulation_end: wp.array(dtype=int),
    joint_type: wp.array(dtype=int),
    joint_parent: wp.array(dtype=int),
    joint_child: wp.array(dtype=int),
    joint_q_start: wp.array(dtype=int),
    joint_qd_start: wp.array(dtype=int),
    joint_target_q_start: wp.array(dtype=int),
    joint_dof_dim: wp.array2d(dtype=int),
    joint_target_q: wp.array(dtype=float),
    joint_target_qd: wp.array(dtype=float),
    joint_q: wp.array(dtype=float),
    joint_qd: wp.array(dtype=float),
    joint_f: wp.array(dtype=float),
    joint_target_ke: wp.array(dtype=float),
    joint_target_kd: wp.array(dtype=float),
    joint_limit_lower: wp.array(dtype=float),
    joint_limit_upper: wp.array(dtype=float),
    joint_limit_ke: wp.array(dtype=float),
    joint_limit_kd: wp.array(dtype=float),
    joint_damping: wp.array(dtype=float),
    joint_stiffness: wp.array(dtype=float),
    joint_rest_q: wp.array(dtype=float),
    joint_S_s: wp.array(dtype=wp.spatial_vector),
    body_q_com: wp.array(dtype=wp.transform),
    body_solve_origin: wp.array(dtype=wp.vec3),
    body_fb_s: wp.array(dtype=wp.spatial_vector),
    body_f_ext: wp.array(dtype=wp.spatial_vector),
    # outputs
    body_ft_s: wp.array(dtype=wp.spatial_vector),
    tau: wp.array(dtype=float),
):
    """Newton 1.8's ``eval_rigid_tau`` (RNEA backward pass + joint forces), one thread per
    articulation, without its in-place rewrite of ``body_f_ext`` into the solve frame.

    Newton's kernel overwrites its input wrenches; the adjoint kernel replays the forward pass
    and then reads the rewritten values, so the gradients of anything the external wrench
    multiplies (positions, motion subspaces) come out wrong whenever there is contact.
    """
    index = wp.tid()
    start = articulation_start[index]
    end = articulation_end[index]
    count = end - start
    for offset in range(count):
        i = end - offset - 1
        parent = joint_parent[i]
        child = joint_child[i]
        f_ext_public = body_f_ext[child]
        force = wp.spatial_top(f_ext_public)
        torque_com = wp.spatial_bottom(f_ext_public)
        x_com_s = wp.transform_get_translation(body_q_com[child]) - body_solve_origin[child]
        f_ext = -wp.spatial_vector(force, torque_com + wp.cross(x_com_s, force))
        f_s = body_fb_s[child] + body_ft_s[child] + f_ext
        _k.jcalc_tau(
            joint_type[i],
            joint_target_ke,
            joint_target_kd,
            joint_limit_ke,
            joint_limit_kd,
            joint_damping,
            joint_stiffness,
            joint_rest_q,
            joint_S_s,
            joint_q,
            joint_qd,
            joint_f,
            joint_target_q,
            joint_target_qd,
            joint_limit_lower,
            joint_limit_upper,
            joint_q_start[i],
            joint_qd_start[i],
            joint_target_q_start[i],
            joint_dof_dim[i, 0],
            joint_dof_dim[i, 1],
            f_s,
            tau,
        )
        if parent >= 0:
            body_ft_s[parent] = body_ft_s[parent] + f_s


@wp.kernel
def _joint_space_inertia_kernel(
    joint_S_s: wp.array(dtype=wp.spatial_vector),
    body_I_s: wp.array(dtype=wp.spatial_matrix),
    pair_bodies: wp.array(dtype=wp.int32),
    pair_count: wp.array(dtype=wp.int32),
    max_pair_bodies: int,
    dofs_per_world: int,
    bodies_per_world: int,
    H_start: wp.array(dtype=wp.int32),
    H: wp.array(dtype=wp.float32),
):
    """``H[k, l] = sum_b S_k . (I_b S_l)`` over the bodies ``b`` that both dofs move (CRBA).

    One thread per matrix entry. The same matrix as Newton's ``J^T M J`` with a block-diagonal
    ``M`` (``eval_rigid_jacobian``/``eval_rigid_mass``/two ``eval_dense_gemm_batched``), without
    the dense products over ``M``'s zero blocks, which dominated the forward and backward time.
    """
    tid = wp.tid()
    dd = dofs_per_world * dofs_per_world
    world = tid // dd
    e = tid - world * dd
    k = e // dofs_per_world
    l = e - k * dofs_per_world
    sk = joint_S_s[world * dofs_per_world + k]
    sl = joint_S_s[world * dofs_per_world + l]
    idx = H_start[world] + e
    for i in range(pair_count[e]):
        b = world * bodies_per_world + pair_bodies[e * max_pair_bodies + i]
        wp.atomic_add(H, idx, wp.dot(sk, body_I_s[b] * sl))


@wp.kernel
def _system_matrix_kernel(
    H: wp.array(dtype=wp.float32),
    joint_damping: wp.array(dtype=wp.float32),
    dofs_per_world: int,
    H_start: wp.array(dtype=wp.int32),
    dt: float,
    H_out: wp.array(dtype=wp.float32),
):
    """``H_out = H + dt * diag(joint_damping)``: passive joint damping backward-Euler."""
    tid = wp.tid()
    dd = dofs_per_world * dofs_per_world
    world = tid // dd
    e = tid - world * dd
    k = e // dofs_per_world
    l = e - k * dofs_per_world
    v = H[H_start[world] + e]
    if k == l:
        v = v + dt * joint_damping[world * dofs_per_world + k]
    H_out[H_start[world] + e] = v


# ---------------------------------------------------------------------------------------------
# solver


class FeatherstoneStepper(SolverFeatherstone):
    """Newton's ``SolverFeatherstone`` as a holder of the model-derived index arrays (articulation
    offsets of the dense joint-space matrices, spatial inertias, armature) and of the scratch
    buffers reused when a step is not recorded. :class:`ArticulatedSim` launches the kernels; the
    solver's own :meth:`step` is not used (see the module docstring).

    Only trees of FREE, REVOLUTE, PRISMATIC, BALL and D6 joints without mimic constraints or
    kinematic bodies are supported.
    """

    def __init__(self, model: newton.Model, *, substeps: int) -> None:
        super().__init__(model, update_mass_matrix_interval=substeps, use_tile_gemm=False)
        if (
            self._has_joint_mimics
            or self.has_kinematic_bodies
            or self.descendant_free_distance_joint_indices is not None
        ):
            raise NotImplementedError(
                "FeatherstoneStepper supports plain trees: no mimic joints, kinematic bodies, or free / distance "
                "joints below the root; remove them from the model."
            )
        self._cache: dict[str, wp.array] = {}

    def buf(self, name: str, shape: int, dtype, record: bool, zero: bool = False) -> wp.array:
        """A fresh array when recording, otherwise a reused one (zeroed if asked)."""
        if record:
            return wp.zeros(shape, dtype=dtype, device=self.model.device, requires_grad=True)
        a = self._cache.get(name)
        if a is None or a.shape[0] != shape:
            a = wp.zeros(shape, dtype=dtype, device=self.model.device)
            self._cache[name] = a
        elif zero:
            a.zero_()
        return a


class ArticulationSolver:
    """What the locomotion envs need of a solver: ``num_envs`` copies of one robot, stepped one
    control step at a time. :class:`ArticulatedSim` (Newton's Featherstone kernels) and
    :class:`~torchrl_shac.envs.fused.FusedArticulatedSim` (one generated kernel) implement it.

    Args:
        template: the robot (one world), e.g. from :func:`load_mjcf_template`, with its joint
            constants already set.
        num_envs: number of worlds.
        device: Warp device.
        substeps: substeps per control step.
        frame_dt: control step length.
        gear: per-actuated-dof torque scale (multiplied by the per-world ``action_strength``).
        act_offset: first actuated dof in a world (6 after a FREE root, 3 after the planar root).
        implicit_contact: treat the contact dampers, sticking friction and joint damping
            backward-Euler in the velocity update (default); ``False`` gives dflex's fully
            explicit update (kept for comparison: its tangent dynamics are unstable whenever
            ``dt * kd`` exceeds twice the effective mass at a contact).
    """

    #: keyword arguments a subclass takes beyond these (the envs' ``solver_options``)
    options: tuple[str, ...] = ()

    def __init__(
        self,
        template: newton.ModelBuilder,
        *,
        num_envs: int,
        device: wp.context.Device | str,
        substeps: int,
        frame_dt: float,
        gear: Sequence[float],
        act_offset: int = 6,
        implicit_contact: bool = True,
    ) -> None:
        self.num_envs = int(num_envs)
        self.device = wp.get_device(device)
        self.substeps = int(substeps)
        self.dt = float(frame_dt) / self.substeps
        self.implicit_contact = bool(implicit_contact)
        self.template = template
        self.contacts = contact_points_from_shapes(template)
        self.bodies_per_world = template.body_count
        self.coords_per_world = template.joint_coord_count
        self.dofs_per_world = template.joint_dof_count
        self.act_dim = len(gear)
        self.act_offset = int(act_offset)
        #: body COM in body frame of each template body, [bodies_per_world, 3]
        self.body_com = np.asarray(template.body_com, dtype=np.float32).reshape(-1, 3)

    def simulate(
        self,
        action: wp.array,
        joint_q: wp.array,
        joint_qd: wp.array,
        params: dict[str, wp.array],
        joint_q_out: wp.array,
        joint_qd_out: wp.array,
        *,
        record: bool,
    ) -> None:
        """One control step ``(joint_q, joint_qd) -> (joint_q_out, joint_qd_out)`` of every world
        (flat world-major arrays, Newton's public convention: FREE root position and xyzw
        quaternion, COM linear and angular velocity in the world frame). With ``record`` the call
        runs under a ``wp.Tape`` and must leave it exact (fresh intermediates)."""
        raise NotImplementedError

    def contact_wrenches(self, joint_q: wp.array, joint_qd: wp.array, params: dict[str, wp.array]) -> wp.array:
        """Ground-contact wrenches ``[num_envs * bodies]`` (force, torque about the body COM;
        world frame) of a state, forward only (diagnostics)."""
        raise NotImplementedError


class ArticulatedSim(ArticulationSolver):
    """``num_envs`` copies of one articulation on Newton's Featherstone kernels with ground contact
    (arguments: :class:`ArticulationSolver`)."""

    def __init__(self, template: newton.ModelBuilder, **kwargs) -> None:
        super().__init__(template, **kwargs)
        num_envs = self.num_envs
        gear = kwargs["gear"]
        builder = newton.ModelBuilder()
        builder.replicate(template, num_envs)
        self.model = builder.finalize(device=self.device, requires_grad=True)
        m = self.model
        assert m.body_count == num_envs * self.bodies_per_world
        assert m.joint_coord_count == num_envs * self.coords_per_world
        assert m.articulation_count == num_envs
        dev = self.device
        self.gear = wp.array(np.asarray(gear, dtype=np.float32), dtype=wp.float32, device=dev)
        ct = self.contacts
        self.cp_body = wp.array(ct.body, dtype=wp.int32, device=dev)
        self.cp_point = wp.array(ct.point, dtype=wp.vec3, device=dev)
        self.cp_radius = wp.array(ct.radius, dtype=wp.float32, device=dev)
        self.cp_ancestors = wp.array(ct.ancestors.reshape(-1), dtype=wp.int32, device=dev)
        self.cp_n_ancestors = wp.array(ct.n_ancestors, dtype=wp.int32, device=dev)
        self.solver = FeatherstoneStepper(m, substeps=self.substeps)
        pb, pc = _dof_pair_bodies(template)
        self.pair_bodies = wp.array(pb.reshape(-1), dtype=wp.int32, device=dev)
        self.pair_count = wp.array(pc, dtype=wp.int32, device=dev)
        self.max_pair_bodies = int(pb.shape[1])

    # -------------------------------------------------------------------------------------
    def contact_wrenches(self, joint_q: wp.array, joint_qd: wp.array, params: dict[str, wp.array]) -> wp.array:
        """Ground-contact COM wrenches ``[body_count]`` (force, torque; world frame) of a state.

        Forward only (no tape), the forces the first substep of the next control step would
        apply; e.g. for contact-force diagnostics or AHAC's contact-threshold horizon.
        """
        m, dev = self.model, self.device
        st = newton.State()
        st.body_q = wp.zeros(m.body_count, dtype=wp.transform, device=dev)
        st.body_qd = wp.zeros(m.body_count, dtype=wp.spatial_vector, device=dev)
        newton.eval_fk(m, joint_q, joint_qd, st)
        f = wp.zeros(m.body_count, dtype=wp.spatial_vector, device=dev)
        dummy = wp.zeros(1, dtype=wp.float32, device=dev)
        wp.launch(
            ground_contact_kernel,
            dim=self.num_envs * self.contacts.count,
            inputs=[st.body_q, st.body_qd, m.body_com, self.cp_body, self.cp_point, self.cp_radius,
                    self.contacts.count, self.bodies_per_world, params["contact_ke"], params["contact_kd"],
                    params["contact_kf"], params["contact_mu"], 0.0, self.cp_ancestors, self.cp_n_ancestors,
                    self.contacts.ancestors.shape[1], self.dofs_per_world, self.solver.articulation_H_start,
                    wp.zeros(1, dtype=wp.spatial_vector, device=dev), wp.zeros(1, dtype=wp.vec3, device=dev)],
            outputs=[f, dummy],
            device=dev,
        )  # fmt: skip
        return f

    # -------------------------------------------------------------------------------------
    def simulate(
        self,
        action: wp.array,
        joint_q: wp.array,
        joint_qd: wp.array,
        params: dict[str, wp.array],
        joint_q_out: wp.array,
        joint_qd_out: wp.array,
        *,
        record: bool,
    ) -> None:
        """One control step of ``substeps`` substeps, contacts evaluated at every substep.

        ``joint_q``/``joint_qd`` are in Newton's public convention (FREE root: position, xyzw
        quaternion; COM linear velocity and angular velocity, world frame). With ``record`` (the
        call runs under a ``wp.Tape``) every intermediate is a fresh array, so the tape is exact.
        """
        m, s, dev = self.model, self.solver, self.device
        rg = bool(record)
        nb, nj, nd = m.body_count, m.joint_count, m.joint_dof_count
        na = m.articulation_count
        dt = self.dt

        joint_f = s.buf("joint_f", nd, wp.float32, rg)
        wp.launch(
            _actuation_kernel,
            dim=self.num_envs * self.act_dim,
            inputs=[action, self.gear, params["action_strength"], self.act_dim, self.dofs_per_world, self.act_offset],
            outputs=[joint_f],
            device=dev,
        )

        def fk(q, tag):
            body_q = s.buf("body_q" + tag, nb, wp.transform, rg)
            body_q_com = s.buf("body_q_com" + tag, nb, wp.transform, rg)
            wp.launch(
                _k.eval_rigid_fk,
                dim=na,
                inputs=[m.articulation_start, m.articulation_end, m.joint_type, m.joint_parent, m.joint_child,
                        m.joint_q_start, m.joint_qd_start, q, m.joint_X_p, m.joint_X_c, s.body_X_com,
                        m.joint_axis, m.joint_dof_dim],
                outputs=[body_q, body_q_com],
                device=dev,
            )  # fmt: skip
            return body_q, body_q_com

        q = joint_q
        body_q, body_q_com = fk(q, "0")
        qd = s.buf("qd_in", nd, wp.float32, rg)
        wp.launch(
            _k.convert_free_distance_joint_qd_public_to_internal,
            dim=nj,
            inputs=[
                m.joint_type,
                m.joint_parent,
                m.joint_child,
                m.joint_qd_start,
                m.joint_X_p,
                body_q,
                m.body_com,
                joint_qd,
            ],
            outputs=[qd],
            device=dev,
        )

        H = None
        for i in range(self.substeps):
            last = i == self.substeps - 1
            tag = str(i % 2)
            # ---- inverse dynamics terms (velocities, motion subspaces, bias forces)
            body_qd = s.buf("body_qd", nb, wp.spatial_vector, rg)
            S_s = s.buf("S_s", nd, wp.spatial_vector, rg)
            origin = s.buf("origin", nb, wp.vec3, rg)
            I_s = s.buf("I_s", nb, wp.spatial_matrix, rg)
            v_s = s.buf("v_s", nb, wp.spatial_vector, rg)
            f_s = s.buf("f_s", nb, wp.spatial_vector, rg, zero=True)
            a_s = s.buf("a_s", nb, wp.spatial_vector, rg)
            wp.launch(
                _k.eval_rigid_id,
                dim=na,
                inputs=[None, m.articulation_start, m.articulation_end, m.joint_type, m.joint_parent, m.joint_child,
                        m.joint_q_start, m.joint_qd_start, q, qd, None, m.joint_axis, m.joint_dof_dim, s.body_I_m,
                        body_q, body_q_com, m.joint_X_p, m.body_world, m.gravity],
                outputs=[body_qd, S_s, origin, I_s, v_s, f_s, a_s],
                device=dev,
            )  # fmt: skip
            # ---- joint-space inertia, once per control step
            if i == 0:
                H = s.buf("H", s.H_size, wp.float32, rg, zero=True)
                wp.launch(
                    _joint_space_inertia_kernel,
                    dim=self.num_envs * self.dofs_per_world * self.dofs_per_world,
                    inputs=[S_s, I_s, self.pair_bodies, self.pair_count, self.max_pair_bodies, self.dofs_per_world,
                            self.bodies_per_world, s.articulation_H_start],
                    outputs=[H],
                    device=dev,
                )  # fmt: skip
            # ---- system matrix of this substep: H (+ dt * C)
            if self.implicit_contact:
                if i == 0:  # passive joint damping, backward-Euler: H + dt * diag(damping)
                    H_damped = s.buf("H_damped", s.H_size, wp.float32, rg)
                    wp.launch(
                        _system_matrix_kernel,
                        dim=self.num_envs * self.dofs_per_world * self.dofs_per_world,
                        inputs=[H, m.joint_damping, self.dofs_per_world, s.articulation_H_start, dt],
                        outputs=[H_damped],
                        device=dev,
                    )
                # + dt * (active contact dampers / sticking friction), added by the contact kernel
                Hs = s.buf("Hs", s.H_size, wp.float32, rg)
                wp.copy(Hs, H_damped)
            else:
                Hs = H
            # ---- ground contact
            body_f = s.buf("body_f", nb, wp.spatial_vector, rg, zero=True)
            wp.launch(
                ground_contact_kernel,
                dim=self.num_envs * self.contacts.count,
                inputs=[body_q, body_qd, m.body_com, self.cp_body, self.cp_point, self.cp_radius,
                        self.contacts.count, self.bodies_per_world, params["contact_ke"], params["contact_kd"],
                        params["contact_kf"], params["contact_mu"], dt if self.implicit_contact else 0.0,
                        self.cp_ancestors, self.cp_n_ancestors, self.contacts.ancestors.shape[1],
                        self.dofs_per_world, s.articulation_H_start, S_s, origin],
                outputs=[body_f, Hs],
                device=dev,
            )  # fmt: skip
            # ---- generalized forces (RNEA backward pass, joint drives/limits, actuation)
            ft_s = s.buf("ft_s", nb, wp.spatial_vector, rg, zero=True)
            tau = s.buf("tau", nd, wp.float32, rg)
            wp.launch(
                _eval_rigid_tau,
                dim=na,
                inputs=[m.articulation_start, m.articulation_end, m.joint_type, m.joint_parent, m.joint_child,
                        m.joint_q_start, m.joint_qd_start, m.joint_target_q_start, m.joint_dof_dim,
                        m.joint_target_q, m.joint_target_qd, q, qd, joint_f, m.joint_target_ke, m.joint_target_kd,
                        m.joint_limit_lower, m.joint_limit_upper, m.joint_limit_ke, m.joint_limit_kd,
                        m.joint_damping, m.joint_stiffness, m.joint_rest_q, S_s, body_q_com, origin, f_s, body_f],
                outputs=[ft_s, tau],
                device=dev,
            )  # fmt: skip
            # ---- solve (Hs + armature) qdd = tau
            if self.implicit_contact or i == 0:
                L = s.buf("L", s.H_size, wp.float32, rg, zero=True)
                wp.launch(
                    _k.eval_dense_cholesky_batched,
                    dim=na,
                    inputs=[s.articulation_H_start, s.articulation_H_rows, s.articulation_dof_start, Hs,
                            s.joint_armature_effective],
                    outputs=[L],
                    device=dev,
                    # its adjoint is a no-op (Newton differentiates the solve through H directly), so
                    # keep it off the tape: the backward pass would only replay the factorization
                    record_tape=False,
                )  # fmt: skip
            qdd = s.buf("qdd", nd, wp.float32, rg, zero=True)
            tmp = s.buf("solve_tmp", nd, wp.float32, rg, zero=True)
            wp.launch(
                _k.eval_dense_solve_batched,
                dim=na,
                inputs=[s.articulation_H_start, s.articulation_H_rows, s.articulation_dof_start, Hs, L, tau],
                outputs=[qdd, tmp],
                device=dev,
            )
            # ---- semi-implicit Euler
            q_new = joint_q_out if last else s.buf("q" + tag, m.joint_coord_count, wp.float32, rg)
            qd_new = s.buf("qd" + tag, nd, wp.float32, rg)
            wp.launch(
                _k.integrate_generalized_joints,
                dim=nj,
                inputs=[m.joint_type, m.joint_parent, m.joint_child, m.joint_q_start, m.joint_qd_start,
                        m.joint_dof_dim, m.joint_X_c, m.body_com, q, qd, qdd, dt],
                outputs=[q_new, qd_new],
                device=dev,
            )  # fmt: skip
            q, qd = q_new, qd_new
            body_q, body_q_com = fk(q, tag)

        wp.launch(
            _k.convert_free_distance_joint_qd_internal_to_public,
            dim=nj,
            inputs=[m.joint_type, m.joint_parent, m.joint_child, m.joint_qd_start, m.joint_X_p, body_q, m.body_com, qd],
            outputs=[joint_qd_out],
            device=dev,
        )

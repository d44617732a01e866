"""A table-driven, differentiable articulated-body solver: one Warp kernel for every robot.

:class:`TableArticulatedSim` integrates the same model as
:class:`~torchrl_shac.envs.fused.FusedArticulatedSim` (one thread per world, one launch per
control step, the articulated-body algorithm in world-aligned coordinates about the root's
centre of mass, dflex's penalty contact, semi-implicit Euler), but its kernel is **not generated
per robot**: the robot is a set of tables (parent, joint axis and frames, mass, inertia, joint
constants, contact points) in device arrays, and the kernel loops over the bodies. The fused
solver unrolls every body, joint and contact point into straight-line code, 235 KB (Ant) to
1.6 MB (Humanoid) of machine code per substep, far more than a GPU's instruction caches, and its
Nsight Compute profile shows it waiting mostly on instruction fetch (docs/solvers.md,
*Profile*). Here each pass is one loop whose body is the code of one joint, so the kernel's code
is the same whatever the robot (80 KB forward and 305 KB backward for a whole control step on
sm_90), and it compiles once for every robot. On a CPU it is 3-4x faster than the fused solver
(the envs' CPU default); on an H100 it is slower, and what bounds it there is not yet profiled
(moving its scratch into shared memory made it slower still; docs/solvers.md, *The table-driven
solver*).

**One dof per body.** A joint with ``k`` dofs (the FREE root excepted) becomes a chain of ``k``
single-dof *virtual bodies*: massless links for the first ``k - 1`` dofs, the real body last.
Newton's D6 joints compose their rotations intrinsically (``compute_3d_rotational_dofs``:
``q_2 q_1 q_0 = R(a_0, q_0) R(a_1, q_1) R(a_2, q_2)`` in the joint frame), which is exactly such a
chain, and the prismatic axes of a planar root come first, as in ``jcalc``. Every virtual body
then has one revolute or prismatic dof, and the code of one joint kind is the only joint code.
The articulated-body algorithm of the chain solves the same linear system as the joint's
``k x k`` block (it is exact for any tree), so the two solvers agree to float32 rounding
(``tests/test_table_solver.py``).

**Differentiation.** Warp's adjoint replays each iteration of a dynamic loop before its adjoint,
but not the loop's forward before the code that follows it, and a value carried from one
iteration to the next in a local variable would be lost. So nothing crosses an iteration or a
loop in a local: every pass reads what earlier passes wrote to scratch arrays (``X``: body
poses; ``SV``: the spatial vectors ``S, v, c, abar, U, acc`` and the accumulated bias force;
``SM``: the accumulated articulated inertia; ``SF``: ``u``, ``D^-1``), and sums over children and
contact points are atomic adds (which Warp does not replay). The scratch is **one slot**, reused
by every substep of every step: the backward pass replays a whole substep
(``wp.func_replay``) before its adjoint, refilling the slot from the substep's recorded input
state, and the adjoint of each store resets that entry's gradient (Warp's overwrite rule), so
the slot's gradients start from zero for every substep. Recording memory is then that of the
substep states alone, as in the fused solver. Gradients flow to the action, the incoming state
and the per-world parameters, as in the fused solver.
"""

from __future__ import annotations

import newton
import numpy as np
import torch
import warp as wp

from torchrl_shac.envs._bridge import warp_view
from torchrl_shac.envs.articulation import ArticulationSolver
from torchrl_shac.envs.codegen import RobotModel
from torchrl_shac.envs.fused import (
    check_block_dim,
    contact_inertia_blocks,
    crf,
    crm,
    ground_contact,
    joint_passive_force,
    read_state,
    solve6,
    spatial_from_blocks,
    spatial_inertia_at,
    substep_buffers,
)

__all__ = ["Robot", "RobotTables", "TableArticulatedSim"]

# slots of the spatial-vector scratch ``SV[body, k, world]`` (worlds last: a warp's threads
# read and write neighbouring addresses)
_S, _V, _C, _AB, _U, _ACC, _PA = 0, 1, 2, 3, 4, 5, 6
_NSV = 7
# slots of the float scratch ``SF[body, k, world]``
_UU, _DINV = 0, 1
_NSF = 2
# columns of the joint-constant table ``jparam[body, k]``
_ARM, _DAMP, _STIFF, _REST, _LOWER, _UPPER, _LKE, _LKD = range(8)


class RobotTables:
    """One robot as the tables the kernel reads (host arrays; :meth:`to_device` copies them).

    Bodies are the *virtual* bodies of the module docstring: index 0 is the FREE root (or the
    first dof of a world-attached root), joints with several dofs become chains, and index
    ``nb`` is the world (identity pose, at rest), the parent of a world-attached root.

    Args:
        builder: the robot (one world), with its joint constants set.
        gear: per-actuated-dof torque scale.
        act_offset: the first actuated dof.
    """

    def __init__(self, builder: newton.ModelBuilder, gear, act_offset: int) -> None:
        m = RobotModel(builder, gear, act_offset)
        self.floating = m.floating
        self.nq, self.nd, self.na = m.nq, m.nd, len(m.gear)
        ident = np.array([0, 0, 0, 0, 0, 0, 1], dtype=np.float64)
        rows: list[dict] = []
        last: dict[int, int] = {}  # real body -> its virtual body (the last of its joint's chain)
        for b in range(m.nb):
            kind, lin, ang = m.kind[b]
            body = dict(mass=m.mass[b], com=m.com[b], inertia=m.inertia[b], real=b)
            if kind == "free":
                rows.append(dict(parent=-1, prismatic=0, q=0, d=0, X_p=ident, X_c_inv=ident,
                                 axis=np.zeros(3), **body))  # fmt: skip
                last[b] = 0
                continue
            k = lin + ang
            qs, ds = m.q_start[b], m.qd_start[b]
            axes = [m.axis[ds + i] for i in range(k)]
            if ang == 2:  # Newton orthonormalizes a 2-axis joint's frame; the chain needs it to be so already
                a0, a1 = axes[lin], axes[lin + 1]
                gram = np.array([[a0 @ a0, a0 @ a1], [a1 @ a0, a1 @ a1]])
                if np.abs(gram - np.eye(2)).max() > 1e-6:
                    raise NotImplementedError(f"joint {b}: a 2-axis joint needs orthonormal axes for solver='table'")
            parent = last[m.parent[b]] if m.parent[b] >= 0 else -1
            for i in range(k):
                is_last = i == k - 1
                rows.append(dict(
                    parent=parent, prismatic=int(i < lin), q=qs + i, d=ds + i,
                    X_p=m.X_p[b] if i == 0 else ident, X_c_inv=m.X_c_inv[b] if is_last else ident,
                    axis=np.asarray(axes[i], dtype=np.float64),
                    **(body if is_last else dict(mass=0.0, com=np.zeros(3), inertia=np.zeros((3, 3)), real=-1)),
                ))  # fmt: skip
                parent = len(rows) - 1
            last[b] = len(rows) - 1
        nb = self.nb = len(rows)
        world = nb
        self.real_bodies = m.nb
        self.parent = np.array([world if r["parent"] < 0 else r["parent"] for r in rows], dtype=np.int32)
        self.prismatic = np.array([r["prismatic"] for r in rows], dtype=np.int32)
        self.qidx = np.array([r["q"] for r in rows], dtype=np.int32)
        self.didx = np.array([r["d"] for r in rows], dtype=np.int32)
        self.real = np.array([r["real"] for r in rows], dtype=np.int32)
        self.X_p = np.array([r["X_p"] for r in rows], dtype=np.float32)
        self.X_c_inv = np.array([r["X_c_inv"] for r in rows], dtype=np.float32)
        self.axis = np.array([r["axis"] for r in rows], dtype=np.float32)
        self.mass = np.array([r["mass"] for r in rows], dtype=np.float32)
        self.com = np.array([r["com"] for r in rows], dtype=np.float32)
        self.inertia = np.array([r["inertia"] for r in rows], dtype=np.float32)
        self.aidx = np.zeros(nb, dtype=np.int32)
        self.gear = np.zeros(nb, dtype=np.float32)
        self.jparam = np.zeros((nb, 8), dtype=np.float32)
        for v, r in enumerate(rows):
            if v == 0 and self.floating:
                continue
            d, c = r["d"], r["q"]
            self.jparam[v] = [m.armature[d], m.damping[d], m.stiffness[d], m.rest_q[c], m.lower[d], m.upper[d],
                              m.limit_ke[d], m.limit_kd[d]]  # fmt: skip
            if m.act_offset <= d < m.act_offset + self.na:
                self.aidx[v] = d - m.act_offset
                self.gear[v] = m.gear[d - m.act_offset]
        self.root_armature = np.diag(m.armature[:6] if self.floating else np.zeros(6)).astype(np.float32)
        #: the body whose COM is the solve frame's origin: the real root body
        self.origin_body = last[0]
        self.gravity = m.gravity.astype(np.float32)
        ct = m.contacts
        self.cbody = np.array([last[int(b)] for b in ct.body], dtype=np.int32)
        self.cpoint = np.asarray(ct.point, dtype=np.float32).reshape(-1, 3)
        self.cradius = np.asarray(ct.radius, dtype=np.float32).reshape(-1)
        self.nc = int(self.cbody.shape[0])
        if self.nc == 0:  # keep the arrays non-empty
            self.cbody = np.zeros(1, np.int32)
            self.cpoint = np.zeros((1, 3), np.float32)
            self.cradius = np.zeros(1, np.float32)

    def to_device(self, device) -> Robot:
        """The tables as a :class:`Robot` of Warp arrays on ``device``."""
        r = Robot()
        for name, dtype in (("parent", wp.int32), ("prismatic", wp.int32), ("qidx", wp.int32), ("didx", wp.int32),
                            ("aidx", wp.int32), ("gear", wp.float32), ("X_p", wp.transform),
                            ("X_c_inv", wp.transform), ("axis", wp.vec3), ("mass", wp.float32), ("com", wp.vec3),
                            ("inertia", wp.mat33), ("jparam", wp.float32), ("cbody", wp.int32), ("cpoint", wp.vec3),
                            ("cradius", wp.float32), ("real", wp.int32)):  # fmt: skip
            setattr(r, name, wp.array(getattr(self, name), dtype=dtype, device=device))
        r.root_arm = wp.array(self.root_armature[None], dtype=wp.spatial_matrix, device=device)
        r.gravity = wp.vec3(*self.gravity)
        r.floating = int(self.floating)
        for name in ("origin_body", "nb", "nc", "nq", "nd", "na", "real_bodies"):
            setattr(r, name, int(getattr(self, name)))
        return r


# ---------------------------------------------------------------------------------------------
# the robot on the device


@wp.struct
class Robot:
    """The tables of :class:`RobotTables` on the device, as the kernels read them (no gradients)."""

    parent: wp.array(dtype=wp.int32)
    prismatic: wp.array(dtype=wp.int32)
    qidx: wp.array(dtype=wp.int32)
    didx: wp.array(dtype=wp.int32)
    aidx: wp.array(dtype=wp.int32)
    gear: wp.array(dtype=wp.float32)
    X_p: wp.array(dtype=wp.transform)
    X_c_inv: wp.array(dtype=wp.transform)
    axis: wp.array(dtype=wp.vec3)
    mass: wp.array(dtype=wp.float32)
    com: wp.array(dtype=wp.vec3)
    inertia: wp.array(dtype=wp.mat33)
    jparam: wp.array2d(dtype=wp.float32)
    cbody: wp.array(dtype=wp.int32)
    cpoint: wp.array(dtype=wp.vec3)
    cradius: wp.array(dtype=wp.float32)
    root_arm: wp.array(dtype=wp.spatial_matrix)
    real: wp.array(dtype=wp.int32)
    gravity: wp.vec3
    floating: int
    origin_body: int
    nb: int
    nc: int
    nq: int
    nd: int
    na: int
    real_bodies: int


# ---------------------------------------------------------------------------------------------
# the model of one virtual body, on values (shared by this solver and the level-parallel one,
# :mod:`torchrl_shac.envs.levels`, which only lay their rows out differently)


@wp.func
def write_state(
    x_out: wp.array(dtype=wp.float32), x_buf: wp.array2d(dtype=wp.float32), s: int, num_substeps: int, slot: int,
    i: int, v: float,
):  # fmt: skip
    """Store entry ``i`` of the state after substep ``s``: into ``x_buf[slot]``, or the control
    step's output after the last substep (the counterpart of :func:`read_state`)."""
    if s < num_substeps - 1:
        x_buf[slot, i] = v
    else:
        x_out[i] = v


@wp.func
def free_root_read(
    q_in: wp.array(dtype=wp.float32), qd_in: wp.array(dtype=wp.float32),
    q_buf: wp.array2d(dtype=wp.float32), qd_buf: wp.array2d(dtype=wp.float32), s: int, si: int, iq: int, idd: int,
):  # fmt: skip
    """A FREE root's pose and twist (COM velocity, angular velocity; world frame) at substep ``s``."""
    X0 = wp.transform(
        wp.vec3(read_state(q_in, q_buf, s, si, iq + 0), read_state(q_in, q_buf, s, si, iq + 1),
                read_state(q_in, q_buf, s, si, iq + 2)),
        wp.quat(read_state(q_in, q_buf, s, si, iq + 3), read_state(q_in, q_buf, s, si, iq + 4),
                read_state(q_in, q_buf, s, si, iq + 5), read_state(q_in, q_buf, s, si, iq + 6)),
    )  # fmt: skip
    V0 = wp.spatial_vector(
        read_state(qd_in, qd_buf, s, si, idd + 0), read_state(qd_in, qd_buf, s, si, idd + 1),
        read_state(qd_in, qd_buf, s, si, idd + 2), read_state(qd_in, qd_buf, s, si, idd + 3),
        read_state(qd_in, qd_buf, s, si, idd + 4), read_state(qd_in, qd_buf, s, si, idd + 5),
    )  # fmt: skip
    return X0, V0


@wp.func
def free_root_update(
    r: Robot, X0: wp.transform, V0: wp.spatial_vector, acc0: wp.spatial_vector, com: wp.vec3, dt: float,
    q_out: wp.array(dtype=wp.float32), qd_out: wp.array(dtype=wp.float32),
    q_buf: wp.array2d(dtype=wp.float32), qd_buf: wp.array2d(dtype=wp.float32),
    s: int, num_substeps: int, so: int, iq: int, idd: int,
):  # fmt: skip
    """Semi-implicit Euler of a FREE root at its COM ``com`` (Newton's FREE joint) from its spatial
    acceleration ``acc0`` about ``com``, stored as the state after substep ``s``."""
    w0 = wp.spatial_bottom(V0)
    vc0 = wp.spatial_top(V0)
    r0 = wp.transform_get_rotation(X0)
    w_new = w0 + wp.spatial_bottom(acc0) * dt
    vc_new = vc0 + (wp.spatial_top(acc0) + wp.cross(w0, vc0)) * dt
    r_new = wp.normalize(r0 + wp.quat(w_new, 0.0) * r0 * (0.5 * dt))
    x_new = com + vc_new * dt - wp.quat_rotate(r_new, r.com[0])
    for i in range(3):
        write_state(q_out, q_buf, s, num_substeps, so, iq + i, x_new[i])
        write_state(qd_out, qd_buf, s, num_substeps, so, idd + i, vc_new[i])
        write_state(qd_out, qd_buf, s, num_substeps, so, idd + 3 + i, w_new[i])
    for i in range(4):
        write_state(q_out, q_buf, s, num_substeps, so, iq + 3 + i, r_new[i])


@wp.func
def joint_pose(r: Robot, b: int, Xp: wp.transform, qv: float):
    """World pose of (one-dof) body ``b`` from its parent's pose ``Xp`` and its coordinate ``qv``."""
    pf = float(r.prismatic[b])
    ax = r.axis[b]
    Xj = wp.transform_multiply(Xp, r.X_p[b])
    Xq = wp.transform(ax * (qv * pf), wp.quat_from_axis_angle(ax, qv * (1.0 - pf)))
    return wp.transform_multiply(wp.transform_multiply(Xj, Xq), r.X_c_inv[b])


@wp.func
def joint_motion(r: Robot, b: int, Xp: wp.transform, o: wp.vec3, qv: float, qdv: float, vp: wp.spatial_vector):
    """Motion subspace (about the origin ``o``), twist and velocity-product acceleration of
    (one-dof) body ``b``, from its parent's pose ``Xp`` and twist ``vp``: ``(S, v, c)``."""
    pf = float(r.prismatic[b])
    rf = 1.0 - pf
    ax = r.axis[b]
    Xj = wp.transform_multiply(Xp, r.X_p[b])
    Rj = wp.transform_get_rotation(Xj)
    a = wp.quat_rotate(Rj, ax)
    ra = wp.transform_get_translation(Xj) + wp.quat_rotate(Rj, ax * (qv * pf)) - o
    Sb = wp.spatial_vector(wp.cross(ra, a) * rf + a * pf, a * rf)
    vj = Sb * qdv
    vb = vp + vj
    return Sb, vb, crm(vb, vj)


@wp.func
def body_rigid(r: Robot, b: int, Xb: wp.transform, o: wp.vec3, vb: wp.spatial_vector):
    """Spatial inertia about ``o`` and bias force (gravity included) of body ``b`` with pose
    ``Xb`` and twist ``vb`` (both zero for a massless virtual body): ``(I, p)``."""
    mb = r.mass[b]
    R = wp.quat_to_matrix(wp.transform_get_rotation(Xb))
    cm = wp.transform_point(Xb, r.com[b]) - o
    Ib = spatial_inertia_at(mb, cm, R @ r.inertia[b] @ wp.transpose(R))
    fg = r.gravity * mb
    return Ib, crf(vb, Ib @ vb) - wp.spatial_vector(fg, wp.cross(cm, fg))


@wp.func
def joint_force(r: Robot, b: int, qv: float, qdv: float, act: float, strength: float):
    """Generalized force of body ``b``'s dof: limits, damping, stiffness and the actuator."""
    return joint_passive_force(
        qv, qdv, r.jparam[b, _LOWER], r.jparam[b, _UPPER], r.jparam[b, _LKE], r.jparam[b, _LKD], r.jparam[b, _DAMP],
        r.jparam[b, _STIFF], r.jparam[b, _REST],
    ) + act * (r.gear[b] * strength)  # fmt: skip


@wp.func
def joint_articulate(
    r: Robot, b: int, IA: wp.spatial_matrix, pA: wp.spatial_vector, Sb: wp.spatial_vector, cb: wp.spatial_vector,
    tau: float, dt_imp: float,
):  # fmt: skip
    """The articulated-body step of (one-dof) body ``b`` with articulated inertia ``IA`` and bias
    force ``pA``: ``(U, u, D^-1, Ia, pa)``, the last two its parent's parts."""
    Ub = IA @ Sb
    ub = tau - wp.dot(Sb, pA)
    Dinv = 1.0 / (wp.dot(Sb, Ub) + r.jparam[b, _ARM] + dt_imp * r.jparam[b, _DAMP])
    Vb = Ub * Dinv
    Ia = IA - wp.outer(Ub, Vb)
    return Ub, ub, Dinv, Ia, pA + Ia @ cb + Vb * ub


@wp.func
def joint_accel(ap: wp.spatial_vector, Sb: wp.spatial_vector, Ub: wp.spatial_vector, ub: float, Dinv: float):
    """Joint acceleration and spatial acceleration of a body whose parent accelerates by ``ap``
    (its velocity-product term included): ``(qdd, a)``."""
    qdd = Dinv * (ub - wp.dot(Ub, ap))
    return qdd, ap + Sb * qdd


# ---------------------------------------------------------------------------------------------
# the passes (wp.funcs over the scratch arrays; see the module docstring for why no local
# crosses an iteration)


@wp.func
def _kinematics(
    r: Robot, w: int, s: int, si: int,
    q_in: wp.array(dtype=wp.float32), qd_in: wp.array(dtype=wp.float32),
    q_buf: wp.array2d(dtype=wp.float32), qd_buf: wp.array2d(dtype=wp.float32),
    X: wp.array2d(dtype=wp.transform), SV: wp.array3d(dtype=wp.spatial_vector),
):  # fmt: skip
    """Poses, motion subspaces, twists and velocity-product accelerations of the bodies of world
    ``w`` at substep ``s``, root to leaves; returns the solve frame's origin."""
    X[r.nb, w] = wp.transform_identity()  # the world
    SV[r.nb, _V, w] = wp.spatial_vector()
    SV[r.nb, _AB, w] = wp.spatial_vector()
    SV[r.nb, _ACC, w] = wp.spatial_vector()
    first = r.floating  # a FREE root is body 0, set here; a world-attached root's dofs are bodies like the rest
    if r.floating != 0:
        X0, V0 = free_root_read(q_in, qd_in, q_buf, qd_buf, s, si, w * r.nq, w * r.nd)
        X[0, w] = X0
        SV[0, _V, w] = V0
        SV[0, _AB, w] = wp.spatial_vector()
    for b in range(first, r.nb):
        X[b, w] = joint_pose(r, b, X[r.parent[b], w], read_state(q_in, q_buf, s, si, w * r.nq + r.qidx[b]))
    o = wp.transform_point(X[r.origin_body, w], r.com[r.origin_body])
    for b in range(first, r.nb):
        p = r.parent[b]
        qv = read_state(q_in, q_buf, s, si, w * r.nq + r.qidx[b])
        qdv = read_state(qd_in, qd_buf, s, si, w * r.nd + r.didx[b])
        Sb, vb, cb = joint_motion(r, b, X[p, w], o, qv, qdv, SV[p, _V, w])
        SV[b, _S, w] = Sb
        SV[b, _V, w] = vb
        SV[b, _C, w] = cb
        SV[b, _AB, w] = SV[p, _AB, w] + cb
    return o


@wp.func_replay(_kinematics)
def _kinematics_replay(
    r: Robot, w: int, s: int, si: int,
    q_in: wp.array(dtype=wp.float32), qd_in: wp.array(dtype=wp.float32),
    q_buf: wp.array2d(dtype=wp.float32), qd_buf: wp.array2d(dtype=wp.float32),
    X: wp.array2d(dtype=wp.transform), SV: wp.array3d(dtype=wp.spatial_vector),
):  # fmt: skip
    """What the backward pass replays of :func:`_kinematics`: its result only, from the poses the
    forward pass wrote (the passes themselves run once more, iteration by iteration, in its adjoint)."""
    return wp.transform_point(X[r.origin_body, w], r.com[r.origin_body])


@wp.func
def _substep(
    w: int, s: int,
    r: Robot,
    q_in: wp.array(dtype=wp.float32), qd_in: wp.array(dtype=wp.float32),
    q_buf: wp.array2d(dtype=wp.float32), qd_buf: wp.array2d(dtype=wp.float32),
    action: wp.array(dtype=wp.float32), action_strength: wp.array(dtype=wp.float32),
    contact_ke: wp.array(dtype=wp.float32), contact_kd: wp.array(dtype=wp.float32),
    contact_kf: wp.array(dtype=wp.float32), contact_mu: wp.array(dtype=wp.float32),
    num_substeps: int, num_slots: int, dt: float, implicit: int,
    X: wp.array2d(dtype=wp.transform), SV: wp.array3d(dtype=wp.spatial_vector),
    SM: wp.array2d(dtype=wp.spatial_matrix), SF: wp.array3d(dtype=wp.float32),
    q_out: wp.array(dtype=wp.float32), qd_out: wp.array(dtype=wp.float32),
):  # fmt: skip
    """Substep ``s`` of world ``w``: the passes of the module docstring, in the one scratch slot."""
    ke = contact_ke[w]
    kd = contact_kd[w]
    kf = contact_kf[w]
    mu = contact_mu[w]
    strength = action_strength[w]
    dt_imp = dt * float(implicit)
    first = r.floating
    si = (s + num_slots - 1) % num_slots
    so = s % num_slots
    for b in range(r.nb + 1):  # the accumulators
        SM[b, w] = wp.spatial_matrix()
        SV[b, _PA, w] = wp.spatial_vector()
    o = _kinematics(r, w, s, si, q_in, qd_in, q_buf, qd_buf, X, SV)
    # rigid-body inertias and bias forces (gravity included)
    for b in range(r.nb):
        if r.mass[b] > 0.0:
            Ib, pb = body_rigid(r, b, X[b, w], o, SV[b, _V, w])
            wp.atomic_add(SM, b, w, Ib)
            wp.atomic_add(SV, b, _PA, w, pb)
    # ground contact at every contact point
    for i in range(r.nc):
        cb = r.cbody[i]
        fc, cc, rc = ground_contact(X[cb, w], r.cpoint[i], r.cradius[i], o, SV[cb, _V, w], SV[cb, _AB, w],
                                    ke, kd, kf, mu, dt_imp)  # fmt: skip
        wp.atomic_sub(SV, cb, _PA, w, fc)
        if implicit != 0:
            Bc, Dc = contact_inertia_blocks(cc, rc)
            wp.atomic_add(SM, cb, w, spatial_from_blocks(cc, Bc, Dc))
    # articulated-body inertias, leaves to root (children's parts added to the parent atomically)
    for j in range(r.nb - first):
        b = r.nb - 1 - j
        d = r.didx[b]
        qv = read_state(q_in, q_buf, s, si, w * r.nq + r.qidx[b])
        qdv = read_state(qd_in, qd_buf, s, si, w * r.nd + d)
        tau = joint_force(r, b, qv, qdv, action[w * r.na + r.aidx[b]], strength)
        Ub, ub, Dinv, Ia, pa = joint_articulate(r, b, SM[b, w], SV[b, _PA, w], SV[b, _S, w], SV[b, _C, w], tau, dt_imp)
        SV[b, _U, w] = Ub
        SF[b, _UU, w] = ub
        SF[b, _DINV, w] = Dinv
        p = r.parent[b]
        wp.atomic_add(SM, p, w, Ia)
        wp.atomic_add(SV, p, _PA, w, pa)
    # accelerations, root to leaves, and semi-implicit Euler of the joints
    if r.floating != 0:
        SV[0, _ACC, w] = solve6(SM[0, w] + r.root_arm[0], -SV[0, _PA, w])
    for b in range(first, r.nb):
        qdd, ab = joint_accel(SV[r.parent[b], _ACC, w] + SV[b, _C, w], SV[b, _S, w], SV[b, _U, w], SF[b, _UU, w],
                              SF[b, _DINV, w])  # fmt: skip
        SV[b, _ACC, w] = ab
        iq = w * r.nq + r.qidx[b]
        idd = w * r.nd + r.didx[b]
        qdn = read_state(qd_in, qd_buf, s, si, idd) + qdd * dt
        write_state(qd_out, qd_buf, s, num_substeps, so, idd, qdn)
        write_state(q_out, q_buf, s, num_substeps, so, iq, read_state(q_in, q_buf, s, si, iq) + qdn * dt)
    if r.floating != 0:
        X0, V0 = free_root_read(q_in, qd_in, q_buf, qd_buf, s, si, w * r.nq, w * r.nd)
        free_root_update(r, X0, V0, SV[0, _ACC, w], o, dt, q_out, qd_out, q_buf, qd_buf, s, num_substeps, so,
                         w * r.nq, w * r.nd)  # fmt: skip


@wp.func_replay(_substep)  # Warp wants the replay's signature to repeat the function's
def _substep_replay(
    w: int, s: int,
    r: Robot,
    q_in: wp.array(dtype=wp.float32), qd_in: wp.array(dtype=wp.float32),
    q_buf: wp.array2d(dtype=wp.float32), qd_buf: wp.array2d(dtype=wp.float32),
    action: wp.array(dtype=wp.float32), action_strength: wp.array(dtype=wp.float32),
    contact_ke: wp.array(dtype=wp.float32), contact_kd: wp.array(dtype=wp.float32),
    contact_kf: wp.array(dtype=wp.float32), contact_mu: wp.array(dtype=wp.float32),
    num_substeps: int, num_slots: int, dt: float, implicit: int,
    X: wp.array2d(dtype=wp.transform), SV: wp.array3d(dtype=wp.spatial_vector),
    SM: wp.array2d(dtype=wp.spatial_matrix), SF: wp.array3d(dtype=wp.float32),
    q_out: wp.array(dtype=wp.float32), qd_out: wp.array(dtype=wp.float32),
):  # fmt: skip
    """What the backward pass replays of a substep: all of it, refilling the scratch slot that the
    later substeps overwrote (the adjoint of each store then resets that entry's gradient)."""
    _substep(
        w, s, r, q_in, qd_in, q_buf, qd_buf, action, action_strength, contact_ke, contact_kd, contact_kf,
        contact_mu, num_substeps, num_slots, dt, implicit, X, SV, SM, SF, q_out, qd_out,
    )  # fmt: skip


@wp.kernel
def table_step_kernel(
    r: Robot,
    q_in: wp.array(dtype=wp.float32), qd_in: wp.array(dtype=wp.float32),
    q_buf: wp.array2d(dtype=wp.float32), qd_buf: wp.array2d(dtype=wp.float32),
    action: wp.array(dtype=wp.float32), action_strength: wp.array(dtype=wp.float32),
    contact_ke: wp.array(dtype=wp.float32), contact_kd: wp.array(dtype=wp.float32),
    contact_kf: wp.array(dtype=wp.float32), contact_mu: wp.array(dtype=wp.float32),
    num_substeps: int, num_slots: int, dt: float, implicit: int,
    X: wp.array2d(dtype=wp.transform), SV: wp.array3d(dtype=wp.spatial_vector),
    SM: wp.array2d(dtype=wp.spatial_matrix), SF: wp.array3d(dtype=wp.float32),
    q_out: wp.array(dtype=wp.float32), qd_out: wp.array(dtype=wp.float32),
):  # fmt: skip
    """One control step of world ``wp.tid()``: ``num_substeps`` substeps (:func:`_substep`)."""
    w = wp.tid()
    for s in range(num_substeps):
        _substep(
            w, s, r, q_in, qd_in, q_buf, qd_buf, action, action_strength, contact_ke, contact_kd, contact_kf,
            contact_mu, num_substeps, num_slots, dt, implicit, X, SV, SM, SF, q_out, qd_out,
        )  # fmt: skip


@wp.kernel(enable_backward=False)
def table_contact_wrench_kernel(
    r: Robot, joint_q: wp.array(dtype=wp.float32), joint_qd: wp.array(dtype=wp.float32),
    q_buf: wp.array2d(dtype=wp.float32),
    contact_ke: wp.array(dtype=wp.float32), contact_kd: wp.array(dtype=wp.float32),
    contact_kf: wp.array(dtype=wp.float32), contact_mu: wp.array(dtype=wp.float32),
    X: wp.array2d(dtype=wp.transform), SV: wp.array3d(dtype=wp.spatial_vector),
    wrench: wp.array(dtype=wp.spatial_vector),
):  # fmt: skip
    """Ground-contact wrenches (force, torque about the body's COM) of a state, per real body."""
    w = wp.tid()
    o = _kinematics(r, w, 0, 0, joint_q, joint_qd, q_buf, q_buf, X, SV)
    for i in range(r.nc):
        cb = r.cbody[i]
        Xb = X[cb, w]
        fc, cc, rc = ground_contact(Xb, r.cpoint[i], r.cradius[i], o, SV[cb, _V, w], SV[cb, _AB, w],
                                    contact_ke[w], contact_kd[w], contact_kf[w], contact_mu[w], 0.0)  # fmt: skip
        cm = wp.transform_point(Xb, r.com[cb]) - o
        f = wp.spatial_top(fc)
        torque = wp.spatial_bottom(fc) - wp.cross(cm, f)
        wp.atomic_add(wrench, w * r.real_bodies + r.real[cb], wp.spatial_vector(f, torque))


# ---------------------------------------------------------------------------------------------


def _typed(data: torch.Tensor, grad: torch.Tensor, dtype, shape: tuple[int, ...], world_major: bool) -> wp.array:
    """A Warp array of ``dtype`` and ``shape`` (worlds last) over the float32 tensor ``data``, with
    ``grad`` as its gradient. ``world_major`` lays the memory out with each world's entries together (as one CPU
    thread walks them) instead of with the worlds of an entry together (as a GPU warp reads them);
    the kernel's indexing is the same."""
    base = warp_view(data, grad)
    size = wp.types.type_size_in_bytes(dtype)
    strides = None
    if world_major:  # physical order (world, rest...): C order within a world's block
        inner = [size]
        for d in reversed(shape[1:-1]):
            inner.insert(0, inner[0] * d)
        strides = (*inner, inner[0] * shape[0])
    a, g = (wp.array(ptr=ptr, dtype=dtype, shape=shape, strides=strides, device=base.device, copy=False)
            for ptr in (base.ptr, base.grad.ptr))  # fmt: skip
    a.grad = g
    a.requires_grad = True
    a._keep = base
    return a


def typed_arrays(
    shapes: list[tuple[object, tuple[int, ...], int]], device, *, world_major: bool, zero_data: bool = True
) -> tuple[wp.array, ...]:
    """Warp arrays of ``(dtype, shape, floats per element)`` (worlds last) over one float32 tensor
    of data and one of gradients (zeroed; the data too unless ``zero_data=False``), laid out as
    :func:`_typed` says."""
    sizes = [int(np.prod(s)) * c for _, s, c in shapes]
    dev = wp.device_to_torch(device)
    data = (torch.zeros if zero_data else torch.empty)(sum(sizes), dtype=torch.float32, device=dev)
    grad = torch.zeros(sum(sizes), dtype=torch.float32, device=dev)
    out, off = [], 0
    for (dtype, shape, _), size in zip(shapes, sizes, strict=True):
        out.append(_typed(data[off : off + size], grad[off : off + size], dtype, shape, world_major))
        off += size
    return tuple(out)


class TableArticulatedSim(ArticulationSolver):
    """``num_envs`` copies of one robot, one table-driven Warp kernel per control step.

    The drop-in alternative to :class:`~torchrl_shac.envs.fused.FusedArticulatedSim` (the same
    :class:`~torchrl_shac.envs.articulation.ArticulationSolver` arguments and contract, the same
    model); see the module docstring for how it differs.

    Keyword Args:
        block_dim: CUDA threads per block of the control-step kernel (``None``: Warp's 256;
            ignored on the CPU).
        **kwargs: :class:`~torchrl_shac.envs.articulation.ArticulationSolver`'s.
    """

    options: tuple[str, ...] = ("block_dim",)
    #: the ``solver=`` value of this class (in error messages)
    name = "table"

    def __init__(self, template: newton.ModelBuilder, *, block_dim: int | None = None, **kwargs) -> None:
        check_block_dim(block_dim)
        if not len(kwargs.get("gear", ())):
            raise ValueError(
                f"gear is empty: solver={self.name!r} needs at least one actuated dof (or use solver='fused')."
            )
        super().__init__(template, **kwargs)
        self.block_dim = block_dim
        self.tables = RobotTables(template, kwargs["gear"], self.act_offset)
        self._robot = self.tables.to_device(self.device)
        #: ``X, SV, SM, SF``: the one scratch slot (with gradients), shared by every step and by
        #: :meth:`contact_wrenches`: the backward refills it (module docstring)
        self._shared_scratch = self._scratch_arrays()

    # scratch ----------------------------------------------------------------------------------

    def _scratch_arrays(self) -> tuple[wp.array, ...]:
        """``X, SV, SM, SF`` (the world's row included), zeroed, with zeroed gradients."""
        n, b1 = self.num_envs, self.tables.nb + 1
        shapes = [(wp.transform, (b1, n), 7), (wp.spatial_vector, (b1, _NSV, n), 6),
                  (wp.spatial_matrix, (b1, n), 36), (wp.float32, (b1, _NSF, n), 1)]  # fmt: skip
        return typed_arrays(shapes, self.device, world_major=self.device.is_cpu)

    # the contract -----------------------------------------------------------------------------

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
        """One control step (see :meth:`ArticulationSolver.simulate`), one kernel launch."""
        qb, qdb = substep_buffers(self, record)
        X, SV, SM, SF = self._shared_scratch
        wp.launch(
            table_step_kernel,
            dim=self.num_envs,
            inputs=[self._robot, joint_q, joint_qd, qb, qdb, action, params["action_strength"], params["contact_ke"],
                    params["contact_kd"], params["contact_kf"], params["contact_mu"], self.substeps, qb.shape[0],
                    self.dt, int(self.implicit_contact), X, SV, SM, SF],
            outputs=[joint_q_out, joint_qd_out],
            device=self.device,
            block_dim=self.block_dim or 256,
        )  # fmt: skip

    def contact_wrenches(self, joint_q: wp.array, joint_qd: wp.array, params: dict[str, wp.array]) -> wp.array:
        """Ground-contact wrenches ``[num_envs * bodies]`` (force, torque about the body COM; world
        frame) of a state: the forces of the next substep. Forward only (diagnostics)."""
        X, SV, _, _ = self._shared_scratch
        f = wp.zeros(self.num_envs * self.bodies_per_world, dtype=wp.spatial_vector, device=self.device)
        dummy = wp.zeros((1, 1), dtype=wp.float32, device=self.device)
        wp.launch(
            table_contact_wrench_kernel,
            dim=self.num_envs,
            inputs=[self._robot, joint_q, joint_qd, dummy, params["contact_ke"], params["contact_kd"],
                    params["contact_kf"], params["contact_mu"], X, SV],
            outputs=[f],
            device=self.device,
        )  # fmt: skip
        return f

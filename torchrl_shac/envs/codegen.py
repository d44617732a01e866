"""Code generation for the generated solvers (:mod:`~torchrl_shac.envs.fused`, :mod:`~torchrl_shac.envs.fused_levels`).

:class:`RobotModel` holds the constants of one robot (built with Newton's MJCF importer) that a
generated kernel bakes in; the ``emit_*`` functions write the Warp source of one pass of the
articulated-body algorithm for one body (kinematics, inertia and contacts, joint forces,
articulated inertia, accelerations, the semi-implicit Euler update), reading the names of its
parent's values and writing its own (``X_b``, ``v_b``, ``IA_b``, ...). The ``lit_*`` functions write
a constant as a float32 literal, or a :class:`Code` expression (a table read) as it is.
"""

from __future__ import annotations

from collections.abc import Sequence

import newton
import numpy as np

from torchrl_shac.envs.articulation import contact_points_from_shapes

__all__ = ["Code", "RobotModel"]


class Code(str):
    """A constant of the generated code given as an expression (e.g. a table read) instead of a
    value: the literal formatters below emit it as it is."""


def lit_f(x: float) -> str:
    if isinstance(x, Code):
        return x
    return repr(float(np.float32(x)))


def snap(a) -> np.ndarray:
    """``a`` with the entries below float32's resolution of its largest entry set to zero.

    Such entries are rounding noise of the model's float64 arithmetic (a body inertia rotated into
    its frame has off-diagonal terms of ~1e-19 whose value, even whose sign, differs between CPUs),
    and float32 arithmetic cannot tell them from zero. Without this the generated source, and so
    the kernel's cache hash, would differ between machines: a cubin compiled ahead of time on one
    (``benchmarks/precompile_cuda.py``) would not be found on the other.
    """
    a = np.array(a, dtype=np.float64)
    scale = float(np.abs(a).max(initial=0.0))
    a[np.abs(a) <= np.finfo(np.float32).eps * scale] = 0.0
    return a


def lit_vec3(v) -> str:
    if isinstance(v, Code):
        return v
    v = snap(np.asarray(v)[:3])
    return f"wp.vec3({lit_f(v[0])}, {lit_f(v[1])}, {lit_f(v[2])})"


def lit_quat(q) -> str:
    if isinstance(q, Code):
        return q
    q = snap(np.asarray(q)[:4])
    return f"wp.quat({lit_f(q[0])}, {lit_f(q[1])}, {lit_f(q[2])}, {lit_f(q[3])})"


def lit_transform(t) -> str:
    if isinstance(t, Code):
        return t
    t = np.asarray(t, dtype=np.float64)
    return f"wp.transform({lit_vec3(t[:3])}, {lit_quat(t[3:7])})"


def lit_mat33(m) -> str:
    if isinstance(m, Code):
        return m
    m = snap(np.asarray(m).reshape(3, 3))
    return "wp.mat33(" + ", ".join(lit_f(x) for x in m.reshape(-1)) + ")"


def quat_inverse(q) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    return np.array([-q[0], -q[1], -q[2], q[3]]) / float(np.dot(q, q))


def transform_inverse(t) -> np.ndarray:
    t = np.asarray(t, dtype=np.float64)
    qi = quat_inverse(t[3:7])
    u, w = qi[:3], qi[3]
    p = -t[:3]
    p = p + 2.0 * np.cross(u, np.cross(u, p) + w * p)
    return np.concatenate([p, qi])


class RobotModel:
    """The constants of one robot that the generated kernel bakes in."""

    def __init__(self, builder: newton.ModelBuilder, gear: Sequence[float], act_offset: int) -> None:
        b = builder
        JT = newton.JointType
        self.nb = b.body_count
        self.nq = b.joint_coord_count
        self.nd = b.joint_dof_count
        if list(b.joint_child) != list(range(self.nb)):
            raise NotImplementedError("expects joint i to be the inbound joint of body i")
        if int(b.joint_parent[0]) != -1:
            raise NotImplementedError("expects the root joint (joint 0, attached to the world) on body 0")
        self.parent = [int(p) for p in b.joint_parent]
        if any(self.parent[i] >= i for i in range(1, self.nb)):
            raise NotImplementedError("expects parents to precede their children")
        self.q_start = [int(x) for x in b.joint_q_start]
        self.qd_start = [int(x) for x in b.joint_qd_start]
        #: per joint: ("free", 3, 3) for a FREE root, else ("joint", lin, ang): ``lin`` prismatic
        #: then ``ang`` rotational axes (REVOLUTE = (0, 1), PRISMATIC = (1, 0), D6 as imported)
        self.kind: list[tuple[str, int, int]] = []
        for j in range(b.joint_count):
            t = int(b.joint_type[j])
            lin, ang = (int(x) for x in b.joint_dof_dim[j])
            if j == 0 and t == int(JT.FREE):
                self.kind.append(("free", 3, 3))
            elif t in (int(JT.REVOLUTE), int(JT.PRISMATIC)) or (t == int(JT.D6) and 1 <= lin + ang <= 3):
                if lin > 0 and j > 0:
                    raise NotImplementedError(f"joint {j}: prismatic axes are only supported on the root joint")
                self.kind.append(("joint", lin, ang))
            else:
                raise NotImplementedError(
                    f"joint {j}: type {JT(t).name} with dof dims {(lin, ang)} is not supported (expected a FREE "
                    "or world-attached root, then REVOLUTE or D6 joints with 1-3 rotational axes)"
                )
        self.floating = self.kind[0][0] == "free"
        self.axis = np.asarray(b.joint_axis, dtype=np.float64).reshape(-1, 3)
        self.X_p = [np.asarray(x, dtype=np.float64) for x in b.joint_X_p]
        self.X_c_inv = [transform_inverse(x) for x in b.joint_X_c]
        root_xc = np.asarray(b.joint_X_c[0], dtype=np.float64)
        identity = [0, 0, 0, 0, 0, 0, 1]
        if self.floating and (not np.allclose(root_xc, identity) or not np.allclose(self.X_p[0], identity)):
            raise NotImplementedError("expects identity joint frames on a FREE root")
        self.mass = np.asarray(b.body_mass, dtype=np.float64)
        self.com = np.asarray(b.body_com, dtype=np.float64).reshape(-1, 3)
        self.inertia = np.asarray(b.body_inertia, dtype=np.float64).reshape(-1, 3, 3)
        self.gravity = np.asarray(b.gravity, dtype=np.float64).reshape(3)
        self.armature = np.asarray(b.joint_armature, dtype=np.float64)
        self.damping = np.asarray(b.joint_damping, dtype=np.float64)
        self.stiffness = np.asarray(b.joint_stiffness, dtype=np.float64)
        self.rest_q = np.asarray(b.joint_rest_q, dtype=np.float64)
        self.lower = np.asarray(b.joint_limit_lower, dtype=np.float64)
        self.upper = np.asarray(b.joint_limit_upper, dtype=np.float64)
        self.limit_ke = np.asarray(b.joint_limit_ke, dtype=np.float64)
        self.limit_kd = np.asarray(b.joint_limit_kd, dtype=np.float64)
        first = 6 if self.kind[0][0] == "free" else 0  # a FREE root has no drive; any other dof might
        if np.any(np.asarray(b.joint_target_ke)[first:] != 0) or np.any(np.asarray(b.joint_target_kd)[first:] != 0):
            raise NotImplementedError(
                "joint drive targets (builder.joint_target_ke / joint_target_kd) are not supported by the fused "
                "solver: set them to 0 (actuate through the action and gear instead), or use solver='newton'."
            )
        self.gear = [float(g) for g in gear]
        self.act_offset = int(act_offset)
        self.contacts = contact_points_from_shapes(b)

    def contacts_of(self, b: int) -> list[int]:
        """The contact points on body ``b``."""
        ct = self.contacts
        return [i for i in range(ct.count) if int(ct.body[i]) == b]


def emit_free_root_kinematics(m: RobotModel, emit, I8: str) -> None:
    """The FREE root's pose, the solve frame's origin ``o`` at its COM, its twist and bias acceleration."""
    emit(f"{I8}# FREE root: origin of the solve frame at its COM, twist (v_com, w)")
    emit(f"{I8}X_0 = wp.transform(wp.vec3(q_0, q_1, q_2), wp.quat(q_3, q_4, q_5, q_6))")
    emit(f"{I8}o = wp.transform_point(X_0, {lit_vec3(m.com[0])})")
    emit(f"{I8}v_0 = wp.spatial_vector(wp.vec3(qd_0, qd_1, qd_2), wp.vec3(qd_3, qd_4, qd_5))")
    emit(f"{I8}ab_0 = wp.spatial_vector()")


def emit_body_kinematics(m: RobotModel, emit, I8: str, b: int, *, qv: str = "q", qdv: str = "qd") -> list[str]:
    """Jointed body ``b``'s pose ``X_b``, motion subspace columns (returned, by name), twist ``v_b``,
    velocity-product term ``c_b`` and bias acceleration ``ab_b``, from its parent's ``X_p``,
    ``v_p``, ``ab_p``, the origin ``o`` and its coordinates ``{qv}_i``, ``{qdv}_i`` (names in scope)."""
    kind, lin, ang = m.kind[b]
    k = lin + ang
    p = m.parent[b]
    qs, ds = m.q_start[b], m.qd_start[b]
    ax = [m.axis[ds + i] for i in range(k)]
    ql = [f"{qv}_{qs + i}" for i in range(k)]
    qdl = [f"{qdv}_{ds + i}" for i in range(k)]
    emit(f"{I8}# body {b} (joint with {lin} prismatic and {ang} rotational axes, parent {p})")
    # forward kinematics
    parent_X = f"X_{p}" if p >= 0 else None
    emit(f"{I8}Xj_{b} = " + (f"wp.transform_multiply({parent_X}, {lit_transform(m.X_p[b])})" if parent_X
                              else lit_transform(m.X_p[b])))  # fmt: skip
    emit(f"{I8}Rj_{b} = wp.transform_get_rotation(Xj_{b})")
    if lin:
        emit(f"{I8}pos_{b} = " + " + ".join(f"{lit_vec3(ax[i])} * {ql[i]}" for i in range(lin)))
    else:
        emit(f"{I8}pos_{b} = wp.vec3()")
    axa, qa, qda = ax[lin:], ql[lin:], qdl[lin:]
    if ang == 0:
        emit(f"{I8}rot_{b} = wp.quat_identity()")
    elif ang == 1:
        emit(f"{I8}rot_{b} = wp.quat_from_axis_angle({lit_vec3(axa[0])}, {qa[0]})")
        emit(f"{I8}l_{b}_0 = {lit_vec3(axa[0])}")
    elif ang == 2:
        emit(f"{I8}rot_{b}, _unused_{b} = compute_2d_rotational_dofs({lit_vec3(axa[0])}, {lit_vec3(axa[1])}, "
             f"{qa[0]}, {qa[1]}, 0.0, 0.0)")  # fmt: skip
        emit(f"{I8}l_{b}_0, l_{b}_1 = transform_2d_rotational_axes({lit_vec3(axa[0])}, {lit_vec3(axa[1])}, {qa[0]})")
    else:
        emit(f"{I8}rot_{b}, _unused_{b} = compute_3d_rotational_dofs({lit_vec3(axa[0])}, {lit_vec3(axa[1])}, "
             f"{lit_vec3(axa[2])}, {qa[0]}, {qa[1]}, {qa[2]}, 0.0, 0.0, 0.0)")  # fmt: skip
        emit(f"{I8}l_{b}_0, l_{b}_1, l_{b}_2 = transform_3d_rotational_axes({lit_vec3(axa[0])}, {lit_vec3(axa[1])}, "
             f"{lit_vec3(axa[2])}, {qa[0]}, {qa[1]})")  # fmt: skip
    emit(f"{I8}X_{b} = wp.transform_multiply(wp.transform_multiply(Xj_{b}, wp.transform(pos_{b}, rot_{b})), "
         f"{lit_transform(m.X_c_inv[b])})")  # fmt: skip
    if b == 0:  # world-attached root: the solve frame's origin at the root body's COM
        emit(f"{I8}o = wp.transform_point(X_0, {lit_vec3(m.com[0])})")
    # motion subspace (world axes, about the solve origin) and velocity-product terms
    emit(f"{I8}ra_{b} = wp.transform_get_translation(Xj_{b}) + wp.quat_rotate(Rj_{b}, pos_{b}) - o")
    S: list[str] = []
    for i in range(lin):
        emit(f"{I8}S_{b}_{i} = wp.spatial_vector(wp.quat_rotate(Rj_{b}, {lit_vec3(ax[i])}), wp.vec3())")
        S.append(f"S_{b}_{i}")
    for i in range(ang):
        emit(f"{I8}a_{b}_{i} = wp.quat_rotate(Rj_{b}, l_{b}_{i})")
        emit(f"{I8}S_{b}_{lin + i} = wp.spatial_vector(wp.cross(ra_{b}, a_{b}_{i}), a_{b}_{i})")
        S.append(f"S_{b}_{lin + i}")
    # apparent derivative of S (Newton's jcalc_motion): angular axes moved by the preceding
    # angular dofs and carried by the prismatic ones
    capp_ang = [
        f"wp.cross(a_{b}_{i}, a_{b}_{j}) * ({qda[i]} * {qda[j]})" for i in range(ang) for j in range(i + 1, ang)
    ]
    emit(f"{I8}cw_{b} = " + (" + ".join(capp_ang) if capp_ang else "wp.vec3()"))
    if lin and ang:
        v_lin = " + ".join(f"wp.quat_rotate(Rj_{b}, {lit_vec3(ax[i])}) * {ql_d}" for i, ql_d in enumerate(qdl[:lin]))
        w_ang = " + ".join(f"a_{b}_{i} * {qda[i]}" for i in range(ang))
        emit(f"{I8}capp_{b} = wp.spatial_vector(wp.cross({v_lin}, {w_ang}) + wp.cross(ra_{b}, cw_{b}), cw_{b})")
    else:
        emit(f"{I8}capp_{b} = wp.spatial_vector(wp.cross(ra_{b}, cw_{b}), cw_{b})")
    vj = " + ".join(f"S_{b}_{i} * {qdl[i]}" for i in range(k))
    emit(f"{I8}vj_{b} = {vj}")
    emit(f"{I8}v_{b} = " + (f"v_{p} + vj_{b}" if p >= 0 else f"vj_{b}"))
    emit(f"{I8}c_{b} = crm(v_{b}, vj_{b}) + capp_{b}")
    emit(f"{I8}ab_{b} = " + (f"ab_{p} + c_{b}" if p >= 0 else f"c_{b}"))
    return S


def emit_body_dynamics(m: RobotModel, emit, I8: str, b: int, *, dynamics: bool) -> None:
    """Body ``b``'s rigid inertia ``I_b`` and bias force ``p_b`` (gravity ``g`` included) with its
    contact points' wrenches and implicit terms; without ``dynamics``, its contact wrench about its
    COM, written to ``wrench``."""
    if not dynamics:
        emit(f"{I8}cm_{b} = wp.transform_point(X_{b}, {lit_vec3(m.com[b])}) - o")
    else:
        # inertia and bias force
        emit(f"{I8}R_{b} = wp.quat_to_matrix(wp.transform_get_rotation(X_{b}))")
        emit(f"{I8}cm_{b} = wp.transform_point(X_{b}, {lit_vec3(m.com[b])}) - o")
        emit(f"{I8}I_{b} = spatial_inertia_at({lit_f(m.mass[b])}, cm_{b}, "
             f"R_{b} @ {lit_mat33(m.inertia[b])} @ wp.transpose(R_{b}))")  # fmt: skip
        emit(f"{I8}fg_{b} = g * {lit_f(m.mass[b])}")
        emit(f"{I8}p_{b} = crf(v_{b}, I_{b} @ v_{b}) - wp.spatial_vector(fg_{b}, wp.cross(cm_{b}, fg_{b}))")
    # contacts of this body
    ct = m.contacts
    pts = m.contacts_of(b)
    for i in pts:
        emit(f"{I8}fc_{i}, cc_{i}, rc_{i} = ground_contact(X_{b}, {lit_vec3(ct.point[i])}, {lit_f(ct.radius[i])}, o, "
             f"v_{b}, ab_{b}, ke, kd, kf, mu, dt_imp)")  # fmt: skip
    if not dynamics:
        f = " + ".join(f"fc_{i}" for i in pts) if pts else "wp.spatial_vector()"
        emit(f"{I8}f_{b} = {f}")
        emit(f"{I8}wrench[w * NB + {b}] = wp.spatial_vector(wp.spatial_top(f_{b}), "
             f"wp.spatial_bottom(f_{b}) - wp.cross(cm_{b}, wp.spatial_top(f_{b})))")  # fmt: skip
    elif pts:
        emit(f"{I8}p_{b} = p_{b} - (" + " + ".join(f"fc_{i}" for i in pts) + ")")
        if m.implicit:
            for i in pts:
                emit(f"{I8}Bc_{i}, Dc_{i} = contact_inertia_blocks(cc_{i}, rc_{i})")
            emit(f"{I8}I_{b} = I_{b} + spatial_from_blocks(" + " + ".join(f"cc_{i}" for i in pts) + ", "
                 + " + ".join(f"Bc_{i}" for i in pts) + ", " + " + ".join(f"Dc_{i}" for i in pts) + ")")


def emit_kinematics(m: RobotModel, emit, I8: str, *, dynamics: bool) -> dict[int, list[str]]:
    """Pass 1: forward kinematics, twists, bias accelerations and contacts, root to leaves; with
    ``dynamics`` also the body inertias and bias forces (``I_b``, ``p_b``), else the contact
    wrenches about each body's COM (written to ``wrench``)."""
    S_names: dict[int, list[str]] = {}  # body -> motion subspace column names
    if m.floating:
        emit_free_root_kinematics(m, emit, I8)
    for b in range(m.nb):
        if m.kind[b][0] != "free":
            S_names[b] = emit_body_kinematics(m, emit, I8, b)
    for b in range(m.nb):
        emit_body_dynamics(m, emit, I8, b, dynamics=dynamics)
    return S_names


def emit_joint_forces(
    m: RobotModel, emit, I8: str, b: int, act_dof: dict[int, str], *, qv: str = "q", qdv: str = "qd"
) -> None:
    """Jointed body ``b``'s generalized forces ``tau_d`` (from ``{qv}_c``, ``{qdv}_d``): passive
    forces plus the actuation ``act_dof[d]`` of its actuated dofs."""
    _, lin, ang = m.kind[b]
    qs, ds = m.q_start[b], m.qd_start[b]
    for i in range(lin + ang):
        d, c = ds + i, qs + i
        terms = [
            f"joint_passive_force({qv}_{c}, {qdv}_{d}, {lit_f(m.lower[d])}, {lit_f(m.upper[d])}, "
            f"{lit_f(m.limit_ke[d])}, {lit_f(m.limit_kd[d])}, {lit_f(m.damping[d])}, {lit_f(m.stiffness[d])}, "
            f"{lit_f(m.rest_q[c])})"
        ]
        if d in act_dof:
            terms.append(act_dof[d])
        emit(f"{I8}tau_{d} = " + " + ".join(terms))


def emit_body_articulate(m: RobotModel, emit, I8: str, b: int, kids: Sequence[int], S: Sequence[str]) -> None:
    """Body ``b``'s articulated inertia ``IA_b`` and bias force ``pA_b`` (its own plus its children's
    ``Ia_c``, ``pa_c``), then for a jointed body ``U_b_i``, ``u_b_i``, ``Dinv_b``, ``V_b_i`` and, but
    for a world-attached root, the parts its parent gets, ``Ia_b`` and ``pa_b``."""
    if kids:
        emit(f"{I8}IA_{b} = I_{b} + " + " + ".join(f"Ia_{c}" for c in kids))
        emit(f"{I8}pA_{b} = p_{b} + " + " + ".join(f"pa_{c}" for c in kids))
    else:
        emit(f"{I8}IA_{b} = I_{b}")
        emit(f"{I8}pA_{b} = p_{b}")
    if m.kind[b][0] == "free":
        return
    _, lin, ang = m.kind[b]
    k = lin + ang
    ds = m.qd_start[b]
    for i in range(k):
        emit(f"{I8}U_{b}_{i} = IA_{b} @ {S[i]}")
        emit(f"{I8}u_{b}_{i} = tau_{ds + i} - wp.dot({S[i]}, pA_{b})")
    diag = [f"{lit_f(m.armature[ds + i])} + dt_imp * {lit_f(m.damping[ds + i])}" for i in range(k)]
    if k == 1:
        emit(f"{I8}Dinv_{b} = 1.0 / (wp.dot({S[0]}, U_{b}_0) + {diag[0]})")
        emit(f"{I8}V_{b}_0 = U_{b}_0 * Dinv_{b}")
    else:
        entries = []
        for r in range(k):
            for c in range(k):
                e = f"wp.dot({S[r]}, U_{b}_{c})"
                if r == c:
                    e += f" + {diag[r]}"
                entries.append(e)
        emit(f"{I8}Dinv_{b} = wp.inverse(wp.mat{k}{k}({', '.join(entries)}))")
        for r in range(k):
            emit(f"{I8}V_{b}_{r} = " + " + ".join(f"U_{b}_{c} * Dinv_{b}[{r}, {c}]" for c in range(k)))
    if b == 0:
        return  # a world-attached root: nothing to pass on
    emit(f"{I8}Ia_{b} = IA_{b} - (" + " + ".join(f"wp.outer(U_{b}_{r}, V_{b}_{r})" for r in range(k)) + ")")
    emit(f"{I8}pa_{b} = pA_{b} + Ia_{b} @ c_{b} + " + " + ".join(f"V_{b}_{r} * u_{b}_{r}" for r in range(k)))


def emit_body_accel(m: RobotModel, emit, I8: str, b: int, S: Sequence[str], *, pre: str = "") -> None:
    """Jointed body ``b``'s joint accelerations ``qdd_d`` and spatial acceleration ``acc_b`` from its
    parent's ``acc_p`` (the world's is zero) and its ``{pre}c_b``, ``{pre}U_b_i``, ``{pre}u_b_i``,
    ``{pre}Dinv_b``."""
    _, lin, ang = m.kind[b]
    k = lin + ang
    ds = m.qd_start[b]
    p = m.parent[b]
    emit(f"{I8}ap_{b} = " + (f"acc_{p} + {pre}c_{b}" if p >= 0 else f"{pre}c_{b}"))  # the world does not accelerate
    if k == 1:
        emit(f"{I8}qdd_{ds} = {pre}Dinv_{b} * ({pre}u_{b}_0 - wp.dot({pre}U_{b}_0, ap_{b}))")
    else:
        for r in range(k):
            emit(f"{I8}e_{b}_{r} = {pre}u_{b}_{r} - wp.dot({pre}U_{b}_{r}, ap_{b})")
        for r in range(k):
            emit(f"{I8}qdd_{ds + r} = " + " + ".join(f"{pre}Dinv_{b}[{r}, {c}] * e_{b}_{c}" for c in range(k)))
    emit(f"{I8}acc_{b} = ap_{b} + " + " + ".join(f"{S[r]} * qdd_{ds + r}" for r in range(k)))


def emit_free_root_update(m: RobotModel, emit, I8: str) -> tuple[list[str], list[str]]:
    """Semi-implicit Euler of a FREE root at its COM; returns the new coordinates' and rates' expressions."""
    emit(f"{I8}# semi-implicit Euler; the FREE root at its COM (Newton's FREE joint)")
    emit(f"{I8}w0 = wp.vec3(qd_3, qd_4, qd_5)")
    emit(f"{I8}vc0 = wp.vec3(qd_0, qd_1, qd_2)")
    emit(f"{I8}w_new = w0 + wp.spatial_bottom(acc_0) * dt")
    emit(f"{I8}vc_new = vc0 + (wp.spatial_top(acc_0) + wp.cross(w0, vc0)) * dt")
    emit(f"{I8}r0 = wp.quat(q_3, q_4, q_5, q_6)")
    emit(f"{I8}r_new = wp.normalize(r0 + wp.quat(w_new, 0.0) * r0 * (0.5 * dt))")
    emit(f"{I8}x_new = o + vc_new * dt - wp.quat_rotate(r_new, {lit_vec3(m.com[0])})")
    return (["x_new[0]", "x_new[1]", "x_new[2]", "r_new[0]", "r_new[1]", "r_new[2]", "r_new[3]"],
            ["vc_new[0]", "vc_new[1]", "vc_new[2]", "w_new[0]", "w_new[1]", "w_new[2]"])  # fmt: skip


def emit_body_update(m: RobotModel, emit, I8: str, b: int) -> tuple[list[str], list[str]]:
    """Semi-implicit Euler of jointed body ``b``'s dofs (``qdn_d``, ``qn_c``); returns their names."""
    _, lin, ang = m.kind[b]
    qs, ds = m.q_start[b], m.qd_start[b]
    outs_q, outs_qd = [], []
    for i in range(lin + ang):
        emit(f"{I8}qdn_{ds + i} = qd_{ds + i} + qdd_{ds + i} * dt")
        emit(f"{I8}qn_{qs + i} = q_{qs + i} + qdn_{ds + i} * dt")
        outs_q.append(f"qn_{qs + i}")
        outs_qd.append(f"qdn_{ds + i}")
    return outs_q, outs_qd


def emit_contact_wrench_kernel(m: RobotModel, emit) -> None:
    """The diagnostics kernel ``contact_wrench_kernel``: the contact wrenches of a state (forward only)."""
    I4 = "    "
    emit("")
    emit("")
    emit("@wp.kernel(enable_backward=False)")
    emit("def contact_wrench_kernel(")
    emit("    joint_q: wp.array(dtype=wp.float32),")
    emit("    joint_qd: wp.array(dtype=wp.float32),")
    emit("    contact_ke: wp.array(dtype=wp.float32),")
    emit("    contact_kd: wp.array(dtype=wp.float32),")
    emit("    contact_kf: wp.array(dtype=wp.float32),")
    emit("    contact_mu: wp.array(dtype=wp.float32),")
    emit("    wrench: wp.array(dtype=wp.spatial_vector),")
    emit("):")
    emit(f"{I4}w = wp.tid()")
    for k in ("ke", "kd", "kf", "mu"):
        emit(f"{I4}{k} = contact_{k}[w]")
    emit(f"{I4}dt_imp = 0.0")
    for i in range(m.nq):
        emit(f"{I4}q_{i} = joint_q[w * NQ + {i}]")
    for i in range(m.nd):
        emit(f"{I4}qd_{i} = joint_qd[w * ND + {i}]")
    emit_kinematics(m, emit, I4, dynamics=False)

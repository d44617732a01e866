"""The fused solver's substep split over the root's subtrees: three kernels, several threads per world.

The fused kernel (:mod:`torchrl_shac.envs.fused`) runs a world's substep as one thread's long
dependent chain. Most of the chain's work is per body and per contact point, and the bodies of
different subtrees hanging off the root do not depend on each other, except through the root:

* **up** (one thread per subtree and world): the root's kinematics (repeated in every thread),
  then the subtree's kinematics, contacts, body inertias, joint forces and articulated-body pass
  up to the subtree's top body, whose articulated inertia and bias force (``Ia_r, pa_r``) go to a
  buffer, together with what the way down needs (``c_b``, ``S``, ``U``, ``u``, ``Dinv`` per body).
  The root's own contact points (the Ant's torso has 9 of its 25) are one more group of threads
  in this kernel, which buffers their summed force and implicit blocks;
* **root** (one thread per world): the root's kinematics and inertia, its contacts' sums and the
  subtrees' ``Ia_r, pa_r`` added, the root's acceleration (its joint's elimination for a jointed
  root), the root's integration; ``acc_0`` goes to a buffer;
* **down** (one thread per subtree and world): the accelerations down the subtree from ``acc_0``
  and the integration of its joints.

The same float32 operations as the one-thread kernel, in the same order; the sums over a body's
children and contact points are formed from buffered values (on the CPU the trajectories are
bit-identical, the gradients equal to float32 rounding: Warp's adjoints accumulate in another
order; ``tests/test_fused_subtrees.py``). The three launches per substep replace one
per control step: worth it when the subtrees are about equal (the Ant's four legs), not for a
chain (Hopper: one subtree). Threads are numbered subtree-major (``thread = subtree * num_worlds
+ world``), so with ``num_worlds`` a multiple of 32 every warp runs one subtree's code.

Differentiation: each kernel is a plain Warp kernel and the buffers of a substep are written once
while recording, so Warp's adjoints of the three launches (in reverse) are exact.
"""

from __future__ import annotations

from collections.abc import Sequence

import newton

from torchrl_shac.envs.fused import (
    _emit_accelerations,
    _emit_articulated_inertias,
    _emit_contact_wrench_kernel,
    _emit_integration,
    _emit_joint_forces,
    _emit_kinematics,
    _f,
    _Model,
    _vec3,
)

__all__ = ["generate_subtree_kernel_source", "subtrees"]

I4 = "    "


def subtrees(builder: newton.ModelBuilder) -> list[list[int]]:
    """The bodies of each subtree hanging off the root (body 0), each list in body order."""
    parent = [int(p) for p in builder.joint_parent]
    top = {}
    groups: dict[int, list[int]] = {}
    for b in range(1, builder.body_count):
        top[b] = b if parent[b] == 0 else top[parent[b]]
        groups.setdefault(top[b], []).append(b)
    return [groups[r] for r in sorted(groups)]


def _coords(m: _Model, b: int) -> tuple[range, range]:
    """Coordinate and dof indices of body ``b``'s joint."""
    kind, lin, ang = m.kind[b]
    if kind == "free":
        return range(m.q_start[b], m.q_start[b] + 7), range(m.qd_start[b], m.qd_start[b] + 6)
    return range(m.q_start[b], m.q_start[b] + lin + ang), range(m.qd_start[b], m.qd_start[b] + lin + ang)


def _emit_reads(m: _Model, emit, I: str, bodies) -> None:
    for b in sorted(bodies):
        qs, ds = _coords(m, b)
        for i in qs:
            emit(f"{I}q_{i} = q_in[w * NQ + {i}]")
        for i in ds:
            emit(f"{I}qd_{i} = qd_in[w * ND + {i}]")


def _emit_actuation(m: _Model, emit, I: str, bodies) -> dict[int, str]:
    act_dof = {}
    for b in sorted(bodies):
        if m.kind[b][0] == "free":
            continue
        for d in _coords(m, b)[1]:
            k = d - m.act_offset
            if 0 <= k < len(m.gear):
                emit(f"{I}tau_act_{k} = action[w * NA + {k}] * ({_f(m.gear[k])} * strength)")
                act_dof[d] = f"tau_act_{k}"
    return act_dof


def _down_fields(m: _Model, b: int) -> list[tuple[str, tuple[int, ...]]]:
    """What the way down needs of body ``b``: (variable, shape) in buffer order."""
    _, lin, ang = m.kind[b]
    k = lin + ang
    fields: list[tuple[str, tuple[int, ...]]] = [(f"c_{b}", (6,))]
    for i in range(k):
        fields += [(f"S_{b}_{i}", (6,)), (f"U_{b}_{i}", (6,)), (f"u_{b}_{i}", ())]
    fields.append((f"Dinv_{b}", () if k == 1 else (k, k)))
    return fields


def _size(shape: tuple[int, ...]) -> int:
    n = 1
    for x in shape:
        n *= x
    return n


def _store(emit, I: str, buf: str, off: int, name: str, shape: tuple[int, ...]) -> None:
    """``buf[w, off:off + size] = name`` (row-major for a matrix)."""
    if not shape:
        emit(f"{I}{buf}[w, {off}] = {name}")
    elif len(shape) == 1:
        for j in range(shape[0]):
            emit(f"{I}{buf}[w, {off + j}] = {name}[{j}]")
    else:
        for r in range(shape[0]):
            for c in range(shape[1]):
                emit(f"{I}{buf}[w, {off + r * shape[1] + c}] = {name}[{r}, {c}]")


def _load(emit, I: str, buf: str, off: int, name: str, shape: tuple[int, ...]) -> None:
    """``name = buf[w, off:off + size]`` as a float, spatial vector or matrix."""
    if not shape:
        emit(f"{I}{name} = {buf}[w, {off}]")
        return
    ctor = {(6,): "wp.spatial_vector", (6, 6): "wp.spatial_matrix", (3,): "wp.vec3"}.get(
        shape, f"wp.mat{shape[0]}{shape[0]}")
    args = ", ".join(f"{buf}[w, {off + j}]" for j in range(_size(shape)))
    emit(f"{I}{name} = {ctor}({args})")


def generate_subtree_kernel_source(
    builder: newton.ModelBuilder, *, gear: Sequence[float], act_offset: int = 6, implicit: bool = True
) -> str:
    """Warp source of the subtree-split substep (module docstring) for one robot: kernels
    ``subtree_up_kernel``, ``root_kernel``, ``subtree_down_kernel`` and the diagnostics'
    ``contact_wrench_kernel`` (the fused module's)."""
    m = _Model(builder, gear, act_offset)
    m.implicit = bool(implicit)
    groups = subtrees(builder)
    if not groups:
        raise NotImplementedError("the subtree split needs a root with at least one child body")
    root_pts = [i for i in range(m.contacts.count) if int(m.contacts.body[i]) == 0]
    root_width = (27 if m.implicit else 6) if root_pts else 0  # sum of f (6), then of c, B, D (3 + 9 + 9)
    L: list[str] = []
    emit = L.append
    I8 = I4 * 2
    # buffer layout per world: up = (Ia_r, pa_r) per subtree; down = the fields of every non-root body
    up_off = {r[0]: 42 * i for i, r in enumerate(groups)}
    down_off: dict[str, int] = {}
    n = 0
    for b in range(1, m.nb):
        for name, shape in _down_fields(m, b):
            down_off[name] = n
            n += _size(shape)
    emit("import warp as wp")
    emit("from torchrl_shac.envs.fused import (")
    emit("    crm, crf, spatial_inertia_at, solve6, ground_contact, contact_inertia_blocks, spatial_from_blocks,")
    emit("    joint_passive_force,")
    emit(")")
    emit("from newton._src.sim.articulation import (")
    emit("    transform_2d_rotational_axes, compute_2d_rotational_dofs,")
    emit("    transform_3d_rotational_axes, compute_3d_rotational_dofs,")
    emit(")")
    emit("")
    emit(f"NQ = {m.nq}")
    emit(f"ND = {m.nd}")
    emit(f"NA = {len(m.gear)}")
    emit(f"NB = {m.nb}")
    n_up = len(groups) + (1 if root_pts else 0)  # the root's contacts: a group of their own
    emit(f"NG = {n_up}")
    emit(f"UP = {42 * len(groups) + root_width}")
    emit(f"DOWN = {max(n, 1)}")
    common = ("q_in: wp.array(dtype=wp.float32), qd_in: wp.array(dtype=wp.float32), "
              "action: wp.array(dtype=wp.float32), w: int, strength: float, ke: float, kd: float, kf: float, "
              "mu: float, dt: float, dt_imp: float")  # fmt: skip
    f32_2d = "wp.array2d(dtype=wp.float32)"
    # ---- up: one function per subtree
    for gi, group in enumerate(groups):
        r = group[0]
        emit("")
        emit("")
        emit("@wp.func")
        emit(f"def up_{gi}({common}, up: {f32_2d}, down: {f32_2d}):")
        _emit_reads(m, emit, I4, [0, *group])
        act = _emit_actuation(m, emit, I4, group)
        emit(f"{I4}g = {_vec3(m.gravity)}")
        S_names = _emit_kinematics(m, emit, I4, dynamics=True, bodies=[0, *group], loaded_bodies=group)
        _emit_joint_forces(m, emit, I4, group, act)
        _emit_articulated_inertias(m, emit, I4, group, S_names)
        _store(emit, I4, "up", up_off[r], f"Ia_{r}", (6, 6))
        _store(emit, I4, "up", up_off[r] + 36, f"pa_{r}", (6,))
        for b in group:
            assert S_names[b] == [f"S_{b}_{i}" for i in range(len(S_names[b]))]
            for name, shape in _down_fields(m, b):
                _store(emit, I4, "down", down_off[name], name, shape)
    if root_pts:  # the root's contact points, summed as the one-thread kernel sums them
        root_off = 42 * len(groups)
        emit("")
        emit("")
        emit("@wp.func")
        emit(f"def up_{len(groups)}({common}, up: {f32_2d}, down: {f32_2d}):")
        _emit_reads(m, emit, I4, [0])
        _emit_kinematics(m, emit, I4, dynamics=True, bodies=[0], loaded_bodies=[])
        ct = m.contacts
        for i in root_pts:
            emit(f"{I4}fc_{i}, cc_{i}, rc_{i} = ground_contact(X_0, {_vec3(ct.point[i])}, {_f(ct.radius[i])}, o, "
                 f"v_0, ab_0, ke, kd, kf, mu, dt_imp)")  # fmt: skip
        emit(f"{I4}fsum = " + " + ".join(f"fc_{i}" for i in root_pts))
        _store(emit, I4, "up", root_off, "fsum", (6,))
        if m.implicit:
            for i in root_pts:
                emit(f"{I4}Bc_{i}, Dc_{i} = contact_inertia_blocks(cc_{i}, rc_{i})")
            for var, shape, off in (("cc", (3,), 6), ("Bc", (3, 3), 9), ("Dc", (3, 3), 18)):
                emit(f"{I4}{var}sum = " + " + ".join(f"{var}_{i}" for i in root_pts))
                _store(emit, I4, "up", root_off + off, f"{var}sum", shape)
    emit("")
    emit("")
    emit("@wp.kernel")
    emit("def subtree_up_kernel(")
    for a in ("q_in", "qd_in", "action", "action_strength", "contact_ke", "contact_kd", "contact_kf", "contact_mu"):
        emit(f"    {a}: wp.array(dtype=wp.float32),")
    emit("    dt: float,")
    emit("    num_worlds: int,")
    emit(f"    up: {f32_2d},")
    emit(f"    down: {f32_2d},")
    emit("):")
    _emit_thread_prologue(emit, implicit, grouped=True)
    for gi in range(n_up):
        emit(f"{I4}if grp == {gi}:")
        emit(f"{I8}up_{gi}(q_in, qd_in, action, w, strength, ke, kd, kf, mu, dt, dt_imp, up, down)")
    # ---- root: one thread per world
    emit("")
    emit("")
    emit("@wp.kernel")
    emit("def root_kernel(")
    for a in ("q_in", "qd_in", "action", "action_strength", "contact_ke", "contact_kd", "contact_kf", "contact_mu"):
        emit(f"    {a}: wp.array(dtype=wp.float32),")
    emit("    dt: float,")
    emit(f"    up: {f32_2d},")
    emit(f"    acc: {f32_2d},")
    emit("    q_out: wp.array(dtype=wp.float32),")
    emit("    qd_out: wp.array(dtype=wp.float32),")
    emit("):")
    _emit_thread_prologue(emit, implicit, grouped=False)
    _emit_reads(m, emit, I4, [0])
    act = _emit_actuation(m, emit, I4, [0])
    emit(f"{I4}g = {_vec3(m.gravity)}")
    S_names = _emit_kinematics(m, emit, I4, dynamics=True, bodies=[0], contact_bodies=[])
    if root_pts:  # the root's contacts from their group, added as the one-thread kernel adds them
        _load(emit, I4, "up", root_off, "fsum", (6,))
        emit(f"{I4}p_0 = p_0 - fsum")
        if m.implicit:
            _load(emit, I4, "up", root_off + 6, "ccsum", (3,))
            _load(emit, I4, "up", root_off + 9, "Bcsum", (3, 3))
            _load(emit, I4, "up", root_off + 18, "Dcsum", (3, 3))
            emit(f"{I4}I_0 = I_0 + spatial_from_blocks(ccsum, Bcsum, Dcsum)")
    _emit_joint_forces(m, emit, I4, [0], act)
    for group in groups:
        r = group[0]
        _load(emit, I4, "up", up_off[r], f"Ia_{r}", (6, 6))
        _load(emit, I4, "up", up_off[r] + 36, f"pa_{r}", (6,))
    _emit_articulated_inertias(m, emit, I4, [0], S_names)
    _emit_accelerations(m, emit, I4, [0], S_names)
    _store(emit, I4, "acc", 0, "acc_0", (6,))
    _emit_outputs(emit, I4, _emit_integration(m, emit, I4, [0]))
    # ---- down: one function per subtree
    for gi, group in enumerate(groups):
        emit("")
        emit("")
        emit("@wp.func")
        emit(f"def down_{gi}(q_in: wp.array(dtype=wp.float32), qd_in: wp.array(dtype=wp.float32), w: int, dt: float, "
             f"down: {f32_2d}, acc: {f32_2d}, q_out: wp.array(dtype=wp.float32), "
             "qd_out: wp.array(dtype=wp.float32)):")  # fmt: skip
        _emit_reads(m, emit, I4, group)
        _load(emit, I4, "acc", 0, "acc_0", (6,))
        S_down: dict[int, list[str]] = {}
        for b in group:
            S_down[b] = [f"S_{b}_{i}" for i in range(sum(m.kind[b][1:]))]
            for name, shape in _down_fields(m, b):
                _load(emit, I4, "down", down_off[name], name, shape)
        _emit_accelerations(m, emit, I4, group, S_down)
        _emit_outputs(emit, I4, _emit_integration(m, emit, I4, group))
    emit("")
    emit("")
    emit("@wp.kernel")
    emit("def subtree_down_kernel(")
    emit("    q_in: wp.array(dtype=wp.float32),")
    emit("    qd_in: wp.array(dtype=wp.float32),")
    emit("    dt: float,")
    emit("    num_worlds: int,")
    emit(f"    down: {f32_2d},")
    emit(f"    acc: {f32_2d},")
    emit("    q_out: wp.array(dtype=wp.float32),")
    emit("    qd_out: wp.array(dtype=wp.float32),")
    emit("):")
    emit(f"{I4}tid = wp.tid()")
    emit(f"{I4}grp = tid // num_worlds")
    emit(f"{I4}w = tid - grp * num_worlds")
    for gi in range(len(groups)):
        emit(f"{I4}if grp == {gi}:")
        emit(f"{I8}down_{gi}(q_in, qd_in, w, dt, down, acc, q_out, qd_out)")
    _emit_contact_wrench_kernel(m, emit)
    return "\n".join(L) + "\n"


def _emit_thread_prologue(emit, implicit: bool, *, grouped: bool) -> None:
    if grouped:
        emit(f"{I4}tid = wp.tid()")
        emit(f"{I4}grp = tid // num_worlds")
        emit(f"{I4}w = tid - grp * num_worlds")
    else:
        emit(f"{I4}w = wp.tid()")
    for k in ("ke", "kd", "kf", "mu"):
        emit(f"{I4}{k} = contact_{k}[w]")
    emit(f"{I4}strength = action_strength[w]")
    emit(f"{I4}dt_imp = dt" if implicit else f"{I4}dt_imp = 0.0")


def _emit_outputs(emit, I: str, outs: tuple[list[tuple[int, str]], list[tuple[int, str]]]) -> None:
    for i, e in outs[0]:
        emit(f"{I}q_out[w * NQ + {i}] = {e}")
    for i, e in outs[1]:
        emit(f"{I}qd_out[w * ND + {i}] = {e}")

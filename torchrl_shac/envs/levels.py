"""A level-parallel, differentiable articulated-body solver: a thread per segment, a launch per level.

:class:`LevelArticulatedSim` integrates the model of the table-driven solver
(:mod:`torchrl_shac.envs.table`: the same :class:`~torchrl_shac.envs.table.RobotTables`, the
articulated-body algorithm in world-aligned coordinates about the root's centre of mass, dflex's
penalty contact, semi-implicit Euler) with the work of one world **spread over threads**: one
thread per (segment, world), and one launch per segment level and pass. A *segment* is a chain of
bodies whose bodies, but the last, have one child each: an Ant's leg (hip, ankle), a Humanoid's
leg (three virtual bodies of the hip, knee, two of the ankle). The one-thread-per-world kernels
are a long dependent chain per world (64 worlds are two warps of a GPU with 132
multiprocessors); here a launch runs the segments of one level of every world at once, and the
chain of launches is as long as the tree has segment levels. What it costs instead is launches:
on a GPU, a short launch replayed from a CUDA graph costs a few microseconds
(``benchmarks/graph_node_latency.py``), so this solver is meant for CUDA graphs (the SHAC
trainer's window graph); eagerly, the host's launch cost dominates. A launch whose threads fill
several warps of one multiprocessor costs far more than the launch itself, so its blocks are
small (8 threads by default, one partly filled warp per multiprocessor). **Measured on an H100
with a thread per segment** (34 launches per Ant control step, 147 per Humanoid one), it is the
fastest solver for SHAC with the window graph: Ant epochs 0.107 s against the fused solver's
0.127 s, Humanoid 0.600 s against 0.703 s (a thread per body, ``segments=False``: Ant 0.123 s;
docs/solvers.md, *The level-parallel solver*). Its launches with the fused solver's generated code
in each thread (:mod:`torchrl_shac.envs.fused_levels`) are faster still (session 27: Ant 0.0765 s,
Humanoid 0.497 s), so that is what the SHAC trainer picks on CUDA
(``torchrl_shac.trainers.GRAPH_WINDOW_SOLVERS``); the envs' CUDA default stays the fused solver,
which is faster eagerly.

**The passes of a substep.** Bodies are grouped by *level*: level 0 is the *root group* (the FREE
root, or the virtual bodies of a world-attached root's dofs up to the real root body), level
``k`` the bodies ``k`` joints below it; segments by the level of their first body's parent
segment plus one. Per substep:

1. **Up** (one launch per segment *height* 1, 2, ..., leaves to root, for the segments that do
   not end in a leaf): bottom to top along its segment, a body adds its children's articulated
   inertias and bias forces to its own (rigid inertia, bias force and contact terms) and forms its
   ``U = I^A S``, ``D^-1`` and ``u``, and the parts its parent gets. The children's parts are
   read from their rows, not added atomically, so the result does not depend on the order in
   which threads run (it is deterministic); a body above its segment's last reads its one child's
   row, a leaf none, and only a segment's last body reads all (zero-padded) child rows.
2. **Root** (one launch, a thread per world): the root group's articulated inertias, its solve
   (a 6x6 solve for a FREE root), its accelerations and semi-implicit Euler update, and its
   kinematics, inertias and contacts for the next substep.
3. **Down** (one launch per segment level 1, 2, ...): top to bottom along its segment, a body's
   joint acceleration from its parent's spatial acceleration, the semi-implicit Euler update of
   its dof, then its kinematics (pose, motion subspace, twist, velocity-product acceleration) for
   the next substep, its rigid inertia, bias force and contacts; then, for a segment ending in a
   leaf, its up pass of the next substep.

So a substep is ``(segment heights - 1) + 1 + segment levels`` launches, less the last up launches
of one segment each, whose up passes the root launch's thread walks before its own (the same work
per thread: the Humanoid's abdomen). Ant: 2; Humanoid: 3; with a segment per body,
``segments=False`` (nothing folded): 4 and 18. A control step adds one launch per segment level
for the first substep's kinematics.

**Differentiation.** Every launch is recorded on the env's ``wp.Tape``. While recording, each
substep's intermediates have a row of their own (a fresh ``[substeps, ...]`` set per control
step), so that no launch overwrites what an earlier launch's adjoint reads; without recording
two rows alternate. Inside a thread, no local crosses a dynamic loop (the table solver's rule:
a segment's bodies, the contact points and the root group's chain are loops over array rows, a
body's dof read back from the state buffer it was written to, with atomic adds only into the
thread's own rows), and the children's sums are unrolled loops or a branch. Gradients reach the action, the
incoming state and the per-world parameters.
"""

from __future__ import annotations

import newton
import numpy as np
import warp as wp

from torchrl_shac.envs.fused import (
    contact_inertia_blocks,
    ground_contact,
    read_state,
    solve6,
    spatial_from_blocks,
    substep_buffers,
)
from torchrl_shac.envs.table import (
    Robot,
    RobotTables,
    TableArticulatedSim,
    body_rigid,
    free_root_read,
    free_root_update,
    joint_accel,
    joint_articulate,
    joint_force,
    joint_motion,
    joint_pose,
    typed_arrays,
    write_state,
)

__all__ = ["LevelArticulatedSim", "LevelTables", "row_sets"]

#: most children a body may have (the children's sums are unrolled to this many)
MAX_CHILDREN = wp.constant(4)

# slots of the spatial-vector rows ``SV[set, slot, body, world]``
_S, _V, _C, _AB, _U, _ACC, _PA, _PC = range(8)
_NSV = 8
# slots of the spatial-matrix rows ``SM[set, slot, body, world]``: own (rigid + contact) and the parent's part
_IA, _IC = 0, 1
_NSM = 2
# slots of the float rows ``SF[set, slot, body, world]``
_UU, _DINV = 0, 1
_NSF = 2


class LevelTables:
    """The level structure of a :class:`~torchrl_shac.envs.table.RobotTables` robot (host arrays).

    Outside the root group, the bodies are cut into *segments*: chains whose bodies, but the
    last, have one child each (the next). A segment is walked by one thread, top to bottom in the
    down pass and bottom to top in the up pass, so a launch covers one *segment level*.

    Args:
        t: the robot's tables.
        segments: ``True`` (the default) for maximal chains (each virtual body of a multi-dof joint,
            and a body with a single child, joins the segment above it); ``False`` for a segment
            per body (a thread per body and a launch per body level).

    Attributes:
        level: per virtual body, 0 for the root group (the virtual bodies ``0..origin_body``),
            else the number of joints below it.
        height: per virtual body, 0 for a leaf, else one more than its highest child.
        children: ``[nb, MAX_CHILDREN]`` child indices, padded with ``nb`` (the world row, whose
            parts are zero).
        segments: the bodies of each segment, top to bottom.
        seg_level: per segment, one more than its parent segment's (the root group is 0).
        seg_height: per segment, 0 if it ends in a leaf, else one more than its highest child segment.
        down: the segments of level ``k`` (``k >= 1``) for each down launch, as ``(offset, count)``
            into ``order``.
        up: the segments of height ``h >= 1`` (not ending in a leaf) for each up launch, but for
            those folded into the root launch.
        root_up: ``(start, end)`` into ``order``: the segments whose up passes the root launch's
            thread walks before its own, in height order (with ``segments``, the last up launches
            of a single segment each; the Humanoid's abdomen).
        order: the segment indices of the launches, ``down``'s then ``up``'s.
        seg_body, seg_start: the segments' bodies end to end; segment ``g``'s are
            ``seg_body[seg_start[g]:seg_start[g + 1]]``.
        seg_leaf: per segment, 1 if it ends in a leaf (its up pass runs in the down launch).
    """

    def __init__(self, t: RobotTables, *, segments: bool = True) -> None:
        nb = t.nb
        parent = t.parent
        root = set(range(t.origin_body + 1))
        for b in range(1, t.origin_body + 1):
            if parent[b] != b - 1:
                raise NotImplementedError(f"virtual body {b}: the root group must be a chain for solver='levels'")
        children = [[c for c in range(nb) if parent[c] == b] for b in range(nb)]
        most = max(len(c) for c in children)
        if most > MAX_CHILDREN:
            raise NotImplementedError(
                f"a body has {most} children; solver='levels' supports at most {MAX_CHILDREN} (use solver='table')"
            )
        self.children = np.full((nb, MAX_CHILDREN), nb, dtype=np.int32)
        for b, cs in enumerate(children):
            self.children[b, : len(cs)] = cs
        level = np.zeros(nb, dtype=np.int32)
        for b in range(nb):
            if b not in root:
                level[b] = level[parent[b]] + 1
        height = np.zeros(nb, dtype=np.int32)
        for b in reversed(range(nb)):  # parents come before their children
            if children[b]:
                height[b] = 1 + max(height[c] for c in children[b])
        self.level, self.height = level, height
        # segments: a body starts one unless it is the only child of a body outside the root group
        seg_of = np.full(nb, -1, dtype=np.int64)
        self.segments: list[list[int]] = []
        for b in range(nb):  # parents come before their children
            if b in root:
                continue
            p = parent[b]
            if segments and p not in root and len(children[p]) == 1:
                seg_of[b] = seg_of[p]
                self.segments[seg_of[b]].append(b)
            else:
                seg_of[b] = len(self.segments)
                self.segments.append([b])
        ns = len(self.segments)
        seg_level = np.zeros(ns, dtype=np.int32)
        for g, bodies in enumerate(self.segments):  # parent segments come first
            p = parent[bodies[0]]
            seg_level[g] = 1 if p in root else seg_level[seg_of[p]] + 1
        seg_height = np.zeros(ns, dtype=np.int32)
        for g in reversed(range(ns)):
            below = [seg_height[seg_of[c]] for c in children[self.segments[g][-1]]]
            seg_height[g] = 1 + max(below) if below else 0
        self.seg_level, self.seg_height = seg_level, seg_height
        order: list[int] = []
        self.down: list[tuple[int, int]] = []
        for k in range(1, int(seg_level.max(initial=0)) + 1):
            segs = [g for g in range(ns) if seg_level[g] == k]
            self.down.append((len(order), len(segs)))
            order += segs
        self.up: list[tuple[int, int]] = []
        for h in range(1, int(seg_height.max(initial=0)) + 1):
            segs = [g for g in range(ns) if seg_height[g] == h]
            if segs:
                self.up.append((len(order), len(segs)))
                order += segs
        # the last up launches of one segment each (one thread per world, as the root launch) are
        # walked by the root launch's thread instead: the same work per thread, fewer launches
        self.root_up = (len(order), len(order))
        if segments:
            while self.up and self.up[-1][1] == 1:
                off, _ = self.up.pop()
                self.root_up = (off, self.root_up[1])
        self.order = np.array(order or [0], dtype=np.int32)
        flat = [b for bodies in self.segments for b in bodies]
        self.seg_body = np.array(flat or [0], dtype=np.int32)
        lengths = [len(s) for s in self.segments]
        self.seg_start = np.concatenate([[0], np.cumsum(lengths, dtype=np.int64)]).astype(np.int32)
        self.seg_leaf = np.array([int(h == 0) for h in seg_height] or [0], dtype=np.int32)
        # the contact points sorted by body: body b's are c_order[c_start[b]:c_start[b + 1]]
        nc = t.nc
        cb = t.cbody[:nc]
        self.c_order = np.argsort(cb, kind="stable").astype(np.int32) if nc else np.zeros(1, np.int32)
        counts = np.bincount(cb, minlength=nb) if nc else np.zeros(nb, dtype=np.int64)
        self.c_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)


@wp.struct
class Levels:
    """:class:`LevelTables` on the device, with the contact tables in body order."""

    children: wp.array2d(dtype=wp.int32)
    order: wp.array(dtype=wp.int32)
    root_up_start: int
    root_up_end: int
    seg_start: wp.array(dtype=wp.int32)
    seg_body: wp.array(dtype=wp.int32)
    seg_leaf: wp.array(dtype=wp.int32)
    c_start: wp.array(dtype=wp.int32)
    cpoint: wp.array(dtype=wp.vec3)
    cradius: wp.array(dtype=wp.float32)


@wp.struct
class Step:
    """What every launch of one control step reads: the robot, the state buffers, the action and
    the per-world parameters (the arrays carry their gradients)."""

    q_in: wp.array(dtype=wp.float32)
    qd_in: wp.array(dtype=wp.float32)
    q_buf: wp.array2d(dtype=wp.float32)
    qd_buf: wp.array2d(dtype=wp.float32)
    q_out: wp.array(dtype=wp.float32)
    qd_out: wp.array(dtype=wp.float32)
    action: wp.array(dtype=wp.float32)
    strength: wp.array(dtype=wp.float32)
    ke: wp.array(dtype=wp.float32)
    kd: wp.array(dtype=wp.float32)
    kf: wp.array(dtype=wp.float32)
    mu: wp.array(dtype=wp.float32)
    num_substeps: int
    num_slots: int
    dt: float
    implicit: int


# ---------------------------------------------------------------------------------------------
# per-body functions (rows of set ``t``: X[t, body, world], SV[t, slot, body, world], ...)


@wp.func
def _slot_in(st: Step, s: int):
    """The buffer slot holding the state substep ``s`` starts from (for ``s > 0``)."""
    return (s + st.num_slots - 1) % st.num_slots


@wp.func
def _state(x_in: wp.array(dtype=wp.float32), x_buf: wp.array2d(dtype=wp.float32), st: Step, s: int, i: int):
    """Entry ``i`` of the state substep ``s`` starts from."""
    return read_state(x_in, x_buf, s, _slot_in(st, s), i)


@wp.func
def _joint_motion_rows(
    r: Robot, b: int, w: int, t: int, o: wp.vec3, qv: float, qdv: float,
    X: wp.array3d(dtype=wp.transform), SV: wp.array4d(dtype=wp.spatial_vector),
):  # fmt: skip
    """Motion subspace, twist, velocity-product acceleration and acceleration at ``qdd = 0`` of
    (one-dof) body ``b`` in set ``t``, from its parent's rows (about the origin ``o``); returns
    the twist and that acceleration (as written)."""
    p = r.parent[b]
    Sb, vb, cb = joint_motion(r, b, X[t, p, w], o, qv, qdv, SV[t, _V, p, w])
    ab = SV[t, _AB, p, w] + cb
    SV[t, _S, b, w] = Sb
    SV[t, _V, b, w] = vb
    SV[t, _C, b, w] = cb
    SV[t, _AB, b, w] = ab
    return vb, ab


@wp.func
def _joint_frame(
    r: Robot, b: int, w: int, t: int, o: wp.vec3, qv: float, qdv: float,
    X: wp.array3d(dtype=wp.transform), SV: wp.array4d(dtype=wp.spatial_vector),
):  # fmt: skip
    """Kinematics of (one-dof) body ``b`` in set ``t`` from its parent's rows: its pose, then
    :func:`_joint_motion_rows`; returns the pose, twist and acceleration at ``qdd = 0`` (as
    written, so that :func:`_body_forces` need not read them back)."""
    Xb = joint_pose(r, b, X[t, r.parent[b], w], qv)
    X[t, b, w] = Xb
    vb, ab = _joint_motion_rows(r, b, w, t, o, qv, qdv, X, SV)
    return Xb, vb, ab


@wp.func
def _body_forces(
    r: Robot, lv: Levels, st: Step, b: int, w: int, t: int, o: wp.vec3,
    Xb: wp.transform, vb: wp.spatial_vector, ab: wp.spatial_vector,
    SV: wp.array4d(dtype=wp.spatial_vector), SM: wp.array4d(dtype=wp.spatial_matrix),
):  # fmt: skip
    """Body ``b``'s own rows in set ``t`` from its pose ``Xb``, twist ``vb`` and acceleration at
    ``qdd = 0`` ``ab``: its rigid inertia and bias force (gravity included), then its contact
    points' wrenches and implicit terms added (atomically, by this thread only)."""
    Ib = wp.spatial_matrix()
    pb = wp.spatial_vector()
    if r.mass[b] > 0.0:
        Ib, pb = body_rigid(r, b, Xb, o, vb)
    SM[t, _IA, b, w] = Ib
    SV[t, _PA, b, w] = pb
    dt_imp = st.dt * float(st.implicit)
    for i in range(lv.c_start[b], lv.c_start[b + 1]):
        fc, cc, rc = ground_contact(Xb, lv.cpoint[i], lv.cradius[i], o, vb, ab,
                                    st.ke[w], st.kd[w], st.kf[w], st.mu[w], dt_imp)  # fmt: skip
        wp.atomic_sub(SV, t, _PA, b, w, fc)
        if st.implicit != 0:
            Bc, Dc = contact_inertia_blocks(cc, rc)
            wp.atomic_add(SM, t, _IA, b, w, spatial_from_blocks(cc, Bc, Dc))


@wp.func
def _plus_children(
    lv: Levels, b: int, w: int, t: int, IA: wp.spatial_matrix, pA: wp.spatial_vector,
    SV: wp.array4d(dtype=wp.spatial_vector), SM: wp.array4d(dtype=wp.spatial_matrix),
):  # fmt: skip
    """``IA``, ``pA`` (body ``b``'s own rows in set ``t``) plus all its children's parts
    (unrolled; padding rows are zero)."""
    for k in range(MAX_CHILDREN):
        c = lv.children[b, k]
        IA = IA + SM[t, _IC, c, w]
        pA = pA + SV[t, _PC, c, w]
    return IA, pA


@wp.func
def _articulated(
    lv: Levels, b: int, w: int, t: int,
    SV: wp.array4d(dtype=wp.spatial_vector), SM: wp.array4d(dtype=wp.spatial_matrix),
):  # fmt: skip
    """Body ``b``'s articulated inertia and bias force in set ``t``: its own rows plus all its
    children's parts. :func:`_segment_up` reads only the one child of a body inside a segment,
    and none for a leaf."""
    return _plus_children(lv, b, w, t, SM[t, _IA, b, w], SV[t, _PA, b, w], SV, SM)


@wp.func
def _joint_up(
    r: Robot, st: Step, b: int, w: int, t: int, qv: float, qdv: float, IA: wp.spatial_matrix,
    pA: wp.spatial_vector, SV: wp.array4d(dtype=wp.spatial_vector), SM: wp.array4d(dtype=wp.spatial_matrix),
    SF: wp.array4d(dtype=wp.float32),
):  # fmt: skip
    """The up pass of (one-dof) body ``b`` in set ``t`` from its articulated inertia and bias force
    ``IA``, ``pA``: ``U``, ``u``, ``D^-1`` and its parent's parts."""
    tau = joint_force(r, b, qv, qdv, st.action[w * r.na + r.aidx[b]], st.strength[w])
    Ub, ub, Dinv, Ia, pa = joint_articulate(r, b, IA, pA, SV[t, _S, b, w], SV[t, _C, b, w], tau,
                                            st.dt * float(st.implicit))  # fmt: skip
    SV[t, _U, b, w] = Ub
    SF[t, _UU, b, w] = ub
    SF[t, _DINV, b, w] = Dinv
    SM[t, _IC, b, w] = Ia
    SV[t, _PC, b, w] = pa


@wp.func
def _joint_down(
    r: Robot, st: Step, b: int, w: int, t: int, s: int,
    SV: wp.array4d(dtype=wp.spatial_vector), SF: wp.array4d(dtype=wp.float32),
):  # fmt: skip
    """Body ``b``'s joint acceleration and spatial acceleration in set ``t``, and the semi-implicit
    Euler update of its dof after substep ``s``; returns the new ``(q, qd)``."""
    qdd, ab = joint_accel(SV[t, _ACC, r.parent[b], w] + SV[t, _C, b, w], SV[t, _S, b, w], SV[t, _U, b, w],
                          SF[t, _UU, b, w], SF[t, _DINV, b, w])  # fmt: skip
    SV[t, _ACC, b, w] = ab
    iq = w * r.nq + r.qidx[b]
    idd = w * r.nd + r.didx[b]
    qdn = _state(st.qd_in, st.qd_buf, st, s, idd) + qdd * st.dt
    qn = _state(st.q_in, st.q_buf, st, s, iq) + qdn * st.dt
    so = s % st.num_slots
    write_state(st.qd_out, st.qd_buf, s, st.num_substeps, so, idd, qdn)
    write_state(st.q_out, st.q_buf, s, st.num_substeps, so, iq, qn)
    return qn, qdn


@wp.func
def _world_rows(
    r: Robot, w: int, t: int,
    X: wp.array3d(dtype=wp.transform), SV: wp.array4d(dtype=wp.spatial_vector),
    SM: wp.array4d(dtype=wp.spatial_matrix),
):  # fmt: skip
    """The world's row of set ``t`` (identity pose, at rest, no parts): the parent of a
    world-attached root and the padding of the children's sums."""
    nb = r.nb
    X[t, nb, w] = wp.transform_identity()
    SV[t, _V, nb, w] = wp.spatial_vector()
    SV[t, _AB, nb, w] = wp.spatial_vector()
    SV[t, _ACC, nb, w] = wp.spatial_vector()
    SV[t, _PC, nb, w] = wp.spatial_vector()
    SM[t, _IC, nb, w] = wp.spatial_matrix()


@wp.func
def _root_frames(
    r: Robot, lv: Levels, st: Step, w: int, t: int, s: int,
    X: wp.array3d(dtype=wp.transform), SV: wp.array4d(dtype=wp.spatial_vector),
    SM: wp.array4d(dtype=wp.spatial_matrix), O: wp.array2d(dtype=wp.vec3),
):  # fmt: skip
    """The root group's kinematics, inertias and contacts in set ``t``, from the state substep
    ``s`` starts from, and the solve frame's origin ``O[t, w]`` (the real root body's COM)."""
    _world_rows(r, w, t, X, SV, SM)
    if r.floating != 0:
        X0, V0 = free_root_read(st.q_in, st.qd_in, st.q_buf, st.qd_buf, s, _slot_in(st, s), w * r.nq, w * r.nd)
        X[t, 0, w] = X0
        SV[t, _V, 0, w] = V0
        SV[t, _AB, 0, w] = wp.spatial_vector()
        SV[t, _C, 0, w] = wp.spatial_vector()
    else:
        # the chain's poses first (the origin is the last one's COM), then its twists
        for b in range(r.origin_body + 1):
            X[t, b, w] = joint_pose(r, b, X[t, r.parent[b], w], _state(st.q_in, st.q_buf, st, s, w * r.nq + r.qidx[b]))
    o = wp.transform_point(X[t, r.origin_body, w], r.com[r.origin_body])
    O[t, w] = o
    if r.floating == 0:
        for b in range(r.origin_body + 1):
            qv = _state(st.q_in, st.q_buf, st, s, w * r.nq + r.qidx[b])
            qdv = _state(st.qd_in, st.qd_buf, st, s, w * r.nd + r.didx[b])
            _joint_motion_rows(r, b, w, t, o, qv, qdv, X, SV)
    for b in range(r.origin_body + 1):
        _body_forces(r, lv, st, b, w, t, o, X[t, b, w], SV[t, _V, b, w], SV[t, _AB, b, w], SV, SM)


# ---------------------------------------------------------------------------------------------
# the launches


@wp.kernel
def levels_first_root_kernel(
    r: Robot, lv: Levels, st: Step,
    X: wp.array3d(dtype=wp.transform), SV: wp.array4d(dtype=wp.spatial_vector),
    SM: wp.array4d(dtype=wp.spatial_matrix), O: wp.array2d(dtype=wp.vec3),
):  # fmt: skip
    """The root group of the first substep (set 0): kinematics, inertias, contacts, origin."""
    w = wp.tid()
    _root_frames(r, lv, st, w, 0, 0, X, SV, SM, O)


@wp.func
def _segment_up(
    r: Robot, lv: Levels, st: Step, g: int, w: int, t: int, s: int,
    SV: wp.array4d(dtype=wp.spatial_vector), SM: wp.array4d(dtype=wp.spatial_matrix),
    SF: wp.array4d(dtype=wp.float32),
):  # fmt: skip
    """The up pass of segment ``g`` in set ``t``, bottom to top, each body's dof read from the
    state substep ``s`` starts from (its children's parts from their rows: the segment's own, or
    child segments' of an earlier launch)."""
    start = lv.seg_start[g]
    end = lv.seg_start[g + 1]
    for j in range(end - start):
        b = lv.seg_body[end - 1 - j]
        qv = _state(st.q_in, st.q_buf, st, s, w * r.nq + r.qidx[b])
        qdv = _state(st.qd_in, st.qd_buf, st, s, w * r.nd + r.didx[b])
        # a body above the segment's last has one child, the body below it; the last one has the
        # child segments' first bodies, or none in a leaf segment (reads of zero rows skipped)
        IA = SM[t, _IA, b, w]
        pA = SV[t, _PA, b, w]
        if j > 0:
            c = lv.seg_body[end - j]
            IA = IA + SM[t, _IC, c, w]
            pA = pA + SV[t, _PC, c, w]
        elif lv.seg_leaf[g] == 0:
            IA, pA = _plus_children(lv, b, w, t, IA, pA, SV, SM)
        _joint_up(r, st, b, w, t, qv, qdv, IA, pA, SV, SM, SF)


@wp.kernel
def levels_first_level_kernel(
    r: Robot, lv: Levels, st: Step, offset: int,
    X: wp.array3d(dtype=wp.transform), SV: wp.array4d(dtype=wp.spatial_vector),
    SM: wp.array4d(dtype=wp.spatial_matrix), SF: wp.array4d(dtype=wp.float32), O: wp.array2d(dtype=wp.vec3),
):  # fmt: skip
    """The segments of one level in the first substep, top to bottom: kinematics, inertias and
    contacts (and a leaf segment's up pass)."""
    i, w = wp.tid()
    g = lv.order[offset + i]
    o = O[0, w]
    for j in range(lv.seg_start[g], lv.seg_start[g + 1]):
        b = lv.seg_body[j]
        qv = st.q_in[w * r.nq + r.qidx[b]]
        qdv = st.qd_in[w * r.nd + r.didx[b]]
        Xb, vb, ab = _joint_frame(r, b, w, 0, o, qv, qdv, X, SV)
        _body_forces(r, lv, st, b, w, 0, o, Xb, vb, ab, SV, SM)
    if lv.seg_leaf[g] != 0:
        _segment_up(r, lv, st, g, w, 0, 0, SV, SM, SF)


@wp.kernel
def levels_up_kernel(
    r: Robot, lv: Levels, st: Step, offset: int, t: int, s: int,
    SV: wp.array4d(dtype=wp.spatial_vector), SM: wp.array4d(dtype=wp.spatial_matrix),
    SF: wp.array4d(dtype=wp.float32),
):  # fmt: skip
    """The up pass of the segments of one height (not ending in a leaf) in substep ``s`` (set ``t``)."""
    i, w = wp.tid()
    _segment_up(r, lv, st, lv.order[offset + i], w, t, s, SV, SM, SF)


@wp.kernel
def levels_root_kernel(
    r: Robot, lv: Levels, st: Step, t: int, tn: int, s: int,
    X: wp.array3d(dtype=wp.transform), SV: wp.array4d(dtype=wp.spatial_vector),
    SM: wp.array4d(dtype=wp.spatial_matrix), SF: wp.array4d(dtype=wp.float32), O: wp.array2d(dtype=wp.vec3),
):  # fmt: skip
    """Substep ``s`` of the root group (set ``t``): the up passes of the segments folded into it
    (one per world each, in height order), its own up pass, solve, accelerations and update, then
    its rows of the next substep (set ``tn``)."""
    w = wp.tid()
    for k in range(lv.root_up_start, lv.root_up_end):
        _segment_up(r, lv, st, lv.order[k], w, t, s, SV, SM, SF)
    if r.floating != 0:
        IA, pA = _articulated(lv, 0, w, t, SV, SM)
        acc0 = solve6(IA + r.root_arm[0], -pA)
        SV[t, _ACC, 0, w] = acc0
        X0, V0 = free_root_read(st.q_in, st.qd_in, st.q_buf, st.qd_buf, s, _slot_in(st, s), w * r.nq, w * r.nd)
        free_root_update(r, X0, V0, acc0, O[t, w], st.dt, st.q_out, st.qd_out, st.q_buf, st.qd_buf, s,
                         st.num_substeps, s % st.num_slots, w * r.nq, w * r.nd)  # fmt: skip
    else:
        # a world-attached chain: up from its last body, then down (no local crosses an iteration)
        for j in range(r.origin_body + 1):
            b = r.origin_body - j
            qv = _state(st.q_in, st.q_buf, st, s, w * r.nq + r.qidx[b])
            qdv = _state(st.qd_in, st.qd_buf, st, s, w * r.nd + r.didx[b])
            IA, pA = _articulated(lv, b, w, t, SV, SM)
            _joint_up(r, st, b, w, t, qv, qdv, IA, pA, SV, SM, SF)
        for b in range(r.origin_body + 1):
            _joint_down(r, st, b, w, t, s, SV, SF)
    if s < st.num_substeps - 1:
        _root_frames(r, lv, st, w, tn, s + 1, X, SV, SM, O)


@wp.kernel
def levels_down_kernel(
    r: Robot, lv: Levels, st: Step, offset: int, t: int, tn: int, s: int,
    X: wp.array3d(dtype=wp.transform), SV: wp.array4d(dtype=wp.spatial_vector),
    SM: wp.array4d(dtype=wp.spatial_matrix), SF: wp.array4d(dtype=wp.float32), O: wp.array2d(dtype=wp.vec3),
):  # fmt: skip
    """Substep ``s`` of the segments of one level (set ``t``), top to bottom: accelerations and
    update, then their rows of the next substep (set ``tn``), a leaf segment's up pass included."""
    i, w = wp.tid()
    g = lv.order[offset + i]
    last = s == st.num_substeps - 1
    for j in range(lv.seg_start[g], lv.seg_start[g + 1]):
        b = lv.seg_body[j]
        qn, qdn = _joint_down(r, st, b, w, t, s, SV, SF)
        if not last:
            o = O[tn, w]
            Xb, vb, ab = _joint_frame(r, b, w, tn, o, qn, qdn, X, SV)
            _body_forces(r, lv, st, b, w, tn, o, Xb, vb, ab, SV, SM)
    if not last and lv.seg_leaf[g] != 0:
        _segment_up(r, lv, st, g, w, tn, s + 1, SV, SM, SF)


# ---------------------------------------------------------------------------------------------


def row_sets(sim, record: bool) -> tuple[wp.array, ...]:
    """The row arrays of one control step of a level-parallel solver (``sim._rows(sets)``): a set
    per substep, fresh, while recording (no launch overwrites what an earlier launch's adjoint
    reads), else two sets that alternate, kept on ``sim`` (``sim._sets``)."""
    if record:
        return sim._rows(sim.substeps)
    if sim._sets is None:
        sim._sets = sim._rows(2)
    return sim._sets


class LevelArticulatedSim(TableArticulatedSim):
    """``num_envs`` copies of one robot, a thread per segment and a launch per segment level and pass.

    The table solver's robot tables and model (and its :meth:`contact_wrenches`), stepped by the
    launches of the module docstring instead of one table-driven kernel; the same
    :class:`~torchrl_shac.envs.articulation.ArticulationSolver` arguments and contract. Meant for
    CUDA graphs: a control step is tens (Ant: 34) to hundreds (Humanoid: 147) of launches.

    Keyword Args:
        block_dim: CUDA threads per block of every launch (``None``: :attr:`DEFAULT_BLOCK_DIM`, 8;
            ignored on the CPU). Small blocks spread a launch's warps over many multiprocessors:
            Ant SHAC epochs on an H100 took 0.117 s at 8, 0.120 s at 16, 0.138 s at 32 and 0.29 s
            at Warp's 256 (docs/benchmarks.md, sessions 19-20).
        segments: ``True`` (the default): a thread walks a chain of bodies with one child each
            (:class:`LevelTables`); ``False``: a thread per body and a launch per body level (Ant:
            67 launches per control step, Humanoid: 874; no up pass folded into the root launch), as
            measured in sessions 19-20.
        **kwargs: :class:`~torchrl_shac.envs.articulation.ArticulationSolver`'s.
    """

    options: tuple[str, ...] = ("block_dim", "segments")
    name = "levels"
    #: CUDA threads per block when ``block_dim`` is ``None`` (the fastest of 8, 16, 32 and 256
    #: measured on an H100, Ant SHAC epochs with the window graph; smaller sizes not measured)
    DEFAULT_BLOCK_DIM = 8

    def __init__(
        self, template: newton.ModelBuilder, *, block_dim: int | None = None, segments: bool = True, **kwargs
    ) -> None:
        if not isinstance(segments, bool):
            raise TypeError(f"segments must be True or False, got {segments!r}.")
        super().__init__(template, block_dim=block_dim, **kwargs)
        self.levels = LevelTables(self.tables, segments=segments)
        t, lt, dev = self.tables, self.levels, self.device
        lv = Levels()
        lv.children = wp.array(lt.children, dtype=wp.int32, device=dev)
        lv.order = wp.array(lt.order, dtype=wp.int32, device=dev)
        lv.root_up_start, lv.root_up_end = lt.root_up
        lv.seg_start = wp.array(lt.seg_start, dtype=wp.int32, device=dev)
        lv.seg_body = wp.array(lt.seg_body, dtype=wp.int32, device=dev)
        lv.seg_leaf = wp.array(lt.seg_leaf, dtype=wp.int32, device=dev)
        lv.c_start = wp.array(lt.c_start, dtype=wp.int32, device=dev)
        lv.cpoint = wp.array(t.cpoint[lt.c_order], dtype=wp.vec3, device=dev)
        lv.cradius = wp.array(t.cradius[lt.c_order], dtype=wp.float32, device=dev)
        self._levels = lv
        self._sets: tuple[wp.array, ...] | None = None  # the two alternating sets (not recording)

    @property
    def launches_per_step(self) -> int:
        """Kernel launches of one control step (forward)."""
        lt = self.levels
        return 1 + len(lt.down) + self.substeps * (len(lt.up) + 1 + len(lt.down))

    # rows --------------------------------------------------------------------------------------

    def _rows(self, sets: int) -> tuple[wp.array, ...]:
        """``X, SV, SM, SF, O`` with ``sets`` rows each (the world's row included), uninitialised
        (every entry a launch reads is written first), with zeroed gradients."""
        n, b1 = self.num_envs, self.tables.nb + 1
        shapes = [(wp.transform, (sets, b1, n), 7), (wp.spatial_vector, (sets, _NSV, b1, n), 6),
                  (wp.spatial_matrix, (sets, _NSM, b1, n), 36), (wp.float32, (sets, _NSF, b1, n), 1),
                  (wp.vec3, (sets, n), 3)]  # fmt: skip
        return typed_arrays(shapes, self.device, world_major=False, zero_data=False)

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
        """One control step (see :meth:`ArticulationSolver.simulate`): the launches of the module docstring."""
        qb, qdb = substep_buffers(self, record)
        X, SV, SM, SF, O = row_sets(self, record)
        nsets = X.shape[0]
        st = Step()
        st.q_in, st.qd_in, st.q_buf, st.qd_buf = joint_q, joint_qd, qb, qdb
        st.q_out, st.qd_out, st.action = joint_q_out, joint_qd_out, action
        st.strength = params["action_strength"]
        st.ke, st.kd, st.kf, st.mu = (params[k] for k in ("contact_ke", "contact_kd", "contact_kf", "contact_mu"))
        st.num_substeps, st.num_slots = self.substeps, qb.shape[0]
        st.dt, st.implicit = self.dt, int(self.implicit_contact)
        r, lv, lt, n, dev = self._robot, self._levels, self.levels, self.num_envs, self.device
        bd = self.block_dim or self.DEFAULT_BLOCK_DIM
        wp.launch(levels_first_root_kernel, dim=n, inputs=[r, lv, st, X, SV, SM, O], device=dev, block_dim=bd)
        for off, cnt in lt.down:
            wp.launch(levels_first_level_kernel, dim=(cnt, n), inputs=[r, lv, st, off, X, SV, SM, SF, O],
                      device=dev, block_dim=bd)  # fmt: skip
        for s in range(self.substeps):
            t, tn = s % nsets, (s + 1) % nsets
            for off, cnt in lt.up:
                wp.launch(levels_up_kernel, dim=(cnt, n), inputs=[r, lv, st, off, t, s, SV, SM, SF], device=dev,
                          block_dim=bd)  # fmt: skip
            wp.launch(levels_root_kernel, dim=n, inputs=[r, lv, st, t, tn, s, X, SV, SM, SF, O],
                      device=dev, block_dim=bd)  # fmt: skip
            for off, cnt in lt.down:
                wp.launch(levels_down_kernel, dim=(cnt, n), inputs=[r, lv, st, off, t, tn, s, X, SV, SM, SF, O],
                          device=dev, block_dim=bd)  # fmt: skip

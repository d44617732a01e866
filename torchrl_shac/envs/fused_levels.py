"""Generated level kernels: the fused solver's per-robot code, spread over a thread per segment.

:class:`FusedLevelSim` integrates the fused solver's model (:mod:`torchrl_shac.envs.fused`: the
articulated-body algorithm in world-aligned coordinates about the root's centre of mass, a
multi-dof joint as one body with a 6xk motion subspace, dflex's penalty contact, semi-implicit
Euler) with the launch structure of the level solver (:mod:`torchrl_shac.envs.levels`): one
thread per (segment, world), a launch per segment level. Its kernels are generated per robot,
like the fused kernel, so a segment's joint axes, offsets, masses, inertias and contact points are
constants and its intermediates are locals; what crosses launches goes through rows of
per-substep sets (``RX``, ``RV``, ``RM``, ``RF``: transforms, spatial vectors, spatial matrices,
floats; ``[set, slot, segment of its level, world]``, worlds fastest).

**Shared code.** The segments of a level that have the same shape (joints, contact points,
actuation and leafness per position, and the same parent: an Ant's four legs, a Humanoid's two
legs, its two arms) run one code path, written once for a canonical chain; the constants that
differ between them (joint frames and axes, here) are read from a small per-level table
(``CF``, ``CI``: a row per segment), the others stay literals. A launch's threads then share their
instructions: Nsight Compute showed the fused kernel waiting mostly on instruction fetch, and a
split of it into per-subtree code paths (session 16) was slower for that reason
(docs/solvers.md). ``shared_code=False`` gives each segment a code path of its own.

Against the level solver (whose per-body values all go through global rows, each read an atomic
add in Warp's adjoint), on an H100 with the SHAC trainer's window graph (session 27): Ant epochs
0.0765 s against 0.1016 s, Humanoid 0.497 s against 0.571 s, and 2,000 Ant epochs in 153.5 s
(docs/benchmarks.md). So the SHAC trainer picks it for both robots when it replays the window from
a CUDA graph (``torchrl_shac.trainers.GRAPH_WINDOW_SOLVERS``). Eagerly its launches are paid from
Python (not timed; the level solver at 67 launches per Ant control step was 6.4x slower than the
fused solver there, session 19), so the envs' CUDA default stays the fused solver. On the CPU it
is checked (``tests/test_fused_levels.py``) but slow: 715 Ant env-steps/s forward+backward at 64
worlds against the table solver's 5,363 (docs/benchmarks.md, session 23).

**Segments.** Outside the root (a FREE root, like the Ant's and the Humanoid's, or one jointed to
the world, like the planar robots' x, z, pitch), the bodies are cut into chains whose bodies, but the last,
have one child each (an Ant's leg: hip, ankle; a Humanoid's leg: thigh, shin, foot; its abdomen:
waist, pelvis). A segment's *level* is one more than its parent segment's (1 below the root). A
segment that ends in a leaf is a *leaf segment*.

**The launches of a substep ``s``** (set ``t`` holds substep ``s``'s rows, ``tn`` substep ``s + 1``'s):

1. **Root** (a thread per world): the root's kinematics and dynamics at ``s``; the up passes of
   the segments that do not end in a leaf, bottom to top (their bodies' inertias, bias forces and
   motion subspaces from rows, their children's parts from rows or from this thread); the root's
   articulated inertia, its solve (6x6 for a FREE root; a world-attached root's joint is eliminated
   like any other), its acceleration (a row) and its semi-implicit Euler update.
2. **Down**, one launch per segment level: a segment's joint accelerations from its parent's
   acceleration (a row), the semi-implicit Euler update of its dofs, then (but after the last
   substep) its kinematics, inertias and contacts at ``s + 1``, from the root's new state (read from
   the substep buffer) or the parent segment's rows; a leaf segment then runs its up pass at
   ``s + 1`` in the same thread, all in locals, and writes only what the next launches read: per
   body its motion subspace, velocity-product term, ``U``, ``u`` and ``D^-1``, and its first body's
   articulated inertia and bias force for the parent.

A control step adds one launch per segment level for substep 0's kinematics (``first`` kernels).
Ant: 2 launches per substep (root, the four legs); Humanoid: 3 (root with the abdomen's up pass,
abdomen and arms, legs).

**One down launch** (``down="leaves"``): the down launches become one, a thread per *leaf* segment
that first walks the down pass and the kinematics of the segments above its own (a Humanoid leg's
thread its abdomen's) in locals, so a substep is 2 launches for any tree. What an inner segment
passes on once per substep (its new coordinates; its inertias, contacts and rows for the root
launch) is written by one *owner* thread, chosen so that the longest thread's body steps stay
fewest; an owner that is not below the segment (a Humanoid arm's thread, for the abdomen) walks
its chain again in a block of its own. A robot of one level keeps its level kernels.

**Differentiation** as in the level solver: every launch is recorded on the env's ``wp.Tape``;
while recording each substep has a set of rows of its own (fresh per control step), otherwise two
sets alternate. Every row entry of a set is written once per control step.

The generated source is cached under ``$TORCHRL_SHAC_CACHE/kernels`` like the fused kernel's.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import newton
import numpy as np
import warp as wp

from torchrl_shac.envs.articulation import ArticulationSolver
from torchrl_shac.envs.codegen import (
    Code,
    RobotModel,
    emit_body_accel,
    emit_body_articulate,
    emit_body_dynamics,
    emit_body_kinematics,
    emit_body_update,
    emit_contact_wrench_kernel,
    emit_free_root_kinematics,
    emit_free_root_update,
    emit_joint_forces,
    lit_f,
    lit_vec3,
    snap,
)
from torchrl_shac.envs.fused import (
    check_block_dim,
    check_fast_math,
    generated_contact_wrenches,
    kernel_module,
    substep_buffers,
)
from torchrl_shac.envs.levels import row_sets
from torchrl_shac.envs.table import typed_arrays

__all__ = ["FusedLevelSim", "LevelKernels", "SegmentPlan", "generate_level_kernels_source"]

I4 = "    "


class SegmentPlan:
    """The segments of a tree (fused model: one body per joint), outside its root.

    Args:
        parent: per body, its parent (``-1`` for the root, body 0); parents precede children.

    Attributes:
        children: per body, its children.
        segments: the segments' bodies, top to bottom, parents' segments first.
        seg_of: per body (but the root), its segment.
        level: per segment, 1 below the root, else one more than its parent segment's.
        leaf: per segment, whether its last body has no children.
        levels: per level ``1, 2, ...``, its segments (launch order: thread ``i`` runs ``levels[k][i]``).
    """

    def __init__(self, parent: Sequence[int]) -> None:
        nb = len(parent)
        self.children = [[c for c in range(1, nb) if parent[c] == b] for b in range(nb)]
        self.seg_of = [-1] * nb
        self.segments: list[list[int]] = []
        for b in range(1, nb):
            p = parent[b]
            if p > 0 and len(self.children[p]) == 1:
                self.seg_of[b] = self.seg_of[p]
                self.segments[self.seg_of[b]].append(b)
            else:
                self.seg_of[b] = len(self.segments)
                self.segments.append([b])
        self.level = []
        for seg in self.segments:
            p = parent[seg[0]]
            self.level.append(1 if p == 0 else self.level[self.seg_of[p]] + 1)
        self.leaf = [not self.children[seg[-1]] for seg in self.segments]
        top = max(self.level, default=0)
        self.levels = [[g for g in range(len(self.segments)) if self.level[g] == k] for k in range(1, top + 1)]


class _Slots:
    """Row slots of the generated kernels, handed out by key: ``RX`` transforms, ``RV`` spatial
    vectors, ``RM`` spatial matrices, ``RF`` floats (``[set, slot, segment of its level, world]``)."""

    def __init__(self) -> None:
        self.index: dict[str, dict[object, int]] = {"RX": {}, "RV": {}, "RM": {}, "RF": {}}

    def __call__(self, array: str, key: object) -> int:
        d = self.index[array]
        return d.setdefault(key, len(d))

    def counts(self) -> dict[str, int]:
        return {k: max(len(v), 1) for k, v in self.index.items()}


class _Table:
    """The constants of one level's kernels that differ between the segments of a shape group:
    ``CF[i, column]`` (floats) and ``CI[i, column]`` (ints), ``i`` the segment's thread index."""

    def __init__(self, count: int) -> None:
        self.count = count
        self.floats: list[dict[int, float]] = []
        self.ints: list[dict[int, int]] = []

    def float_columns(self, rows: dict[int, np.ndarray]) -> int:
        """New columns holding ``rows[i]`` (equal lengths) for each thread ``i``; returns the first."""
        first = len(self.floats)
        width = len(next(iter(rows.values())))
        for c in range(width):
            self.floats.append({i: float(v[c]) for i, v in rows.items()})
        return first

    def int_column(self, rows: dict[int, int]) -> int:
        self.ints.append(dict(rows))
        return len(self.ints) - 1

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        cf = np.zeros((self.count, max(len(self.floats), 1)), dtype=np.float32)
        ci = np.zeros((self.count, max(len(self.ints), 1)), dtype=np.int32)
        for c, col in enumerate(self.floats):
            for i, v in col.items():
                cf[i, c] = v
        for c, col in enumerate(self.ints):
            for i, v in col.items():
                ci[i, c] = v
        return cf, ci


#: canonical indices of the first shape group's chain: its parent (its first body is the next), its
#: first coordinate, dof and contact point (names of the generated code; far from the real bodies' and
#: dofs'); group ``n`` of a launch has them times ``n + 1``, so that the locals of two code paths of
#: one kernel never meet (Warp types a name once per kernel)
_P, _Q0 = 100, 1000


class _Contacts:
    def __init__(self) -> None:
        self.point: dict[int, object] = {}
        self.radius: dict[int, object] = {}


class _Canon:
    """The segments of one shape group (same joints, contact points and actuation per position) as
    one canonical chain: the attributes the fused solver's emitters read, with the constants that
    differ between the segments as reads of the level's table (:class:`~torchrl_shac.envs.codegen.Code`)
    and the others as values (literals in the code)."""

    def __init__(self, m: RobotModel, segs: dict[int, list[int]], table: _Table, group: int = 0) -> None:
        self.table = table
        self.P, self.B0, self.Q0 = _P * (group + 1), _P * (group + 1) + 1, _Q0 * (group + 1)
        ref = next(iter(segs.values()))
        self.bodies = [self.B0 + j for j in range(len(ref))]
        self.implicit = m.implicit
        self.parent = {self.B0 + j: (self.P if j == 0 else self.B0 + j - 1) for j in range(len(ref))}
        self.kind, self.q_start, self.qd_start = {}, {}, {}
        attrs = ("axis", "X_p", "X_c_inv", "com", "mass", "inertia", "armature", "damping", "stiffness", "rest_q",
                 "lower", "upper", "limit_ke", "limit_kd")  # fmt: skip
        for a in attrs:
            setattr(self, a, {})
        self.contacts = _Contacts()
        self._contacts_of: dict[int, list[int]] = {}
        self.gear: dict[int, object] = {}
        self.act_dof: dict[int, str] = {}
        q0 = {i: m.q_start[seg[0]] for i, seg in segs.items()}
        d0 = {i: m.qd_start[seg[0]] for i, seg in segs.items()}
        self.q_index = self._int(q0)
        self.d_index = self._int(d0)
        self.a_index = self._int({i: d - m.act_offset for i, d in d0.items()})
        ci = self.Q0
        for j, cb in enumerate(self.bodies):
            real = {i: seg[j] for i, seg in segs.items()}
            b = real[next(iter(real))]
            kind, lin, ang = m.kind[b]
            k = lin + ang
            self.kind[cb] = m.kind[b]
            cq = self.Q0 + m.q_start[b] - m.q_start[ref[0]]
            cd = self.Q0 + m.qd_start[b] - m.qd_start[ref[0]]
            self.q_start[cb], self.qd_start[cb] = cq, cd
            for x in range(k):
                self.axis[cd + x] = self._const({i: m.axis[m.qd_start[r] + x] for i, r in real.items()}, "vec3")
                for a in ("armature", "damping", "stiffness", "lower", "upper", "limit_ke", "limit_kd"):
                    vals = {i: getattr(m, a)[m.qd_start[r] + x] for i, r in real.items()}
                    getattr(self, a)[cd + x] = self._const(vals)
                self.rest_q[cq + x] = self._const({i: m.rest_q[m.q_start[r] + x] for i, r in real.items()})
                if m.qd_start[b] + x >= m.act_offset:
                    self.act_dof[cd + x] = f"tau_act_{cd + x}"
                    self.gear[cd + x] = self._const({i: m.gear[m.qd_start[r] + x - m.act_offset]
                                                     for i, r in real.items()})  # fmt: skip
            self.X_p[cb] = self._const({i: m.X_p[r] for i, r in real.items()}, "transform")
            self.X_c_inv[cb] = self._const({i: m.X_c_inv[r] for i, r in real.items()}, "transform")
            self.com[cb] = self._const({i: m.com[r] for i, r in real.items()}, "vec3")
            self.mass[cb] = self._const({i: m.mass[r] for i, r in real.items()})
            self.inertia[cb] = self._const({i: m.inertia[r] for i, r in real.items()}, "mat33")
            pts = {i: m.contacts_of(r) for i, r in real.items()}
            self._contacts_of[cb] = []
            for n in range(len(pts[next(iter(pts))])):
                ct = m.contacts
                self.contacts.point[ci] = self._const({i: ct.point[p[n]] for i, p in pts.items()}, "vec3")
                self.contacts.radius[ci] = self._const({i: ct.radius[p[n]] for i, p in pts.items()})
                self._contacts_of[cb].append(ci)
                ci += 1

    def contacts_of(self, b: int) -> list[int]:
        return self._contacts_of[b]

    def _int(self, rows: dict[int, int]) -> str:
        vals = set(rows.values())
        if len(vals) == 1:
            return str(vals.pop())
        return f"CI[i, {self.table.int_column(rows)}]"

    def _const(self, rows: dict[int, object], kind: str = "float"):
        """One constant per segment: the value if they are all equal, else a table read."""
        vals = {i: np.asarray(v, dtype=np.float64) for i, v in rows.items()}
        first = next(iter(vals.values()))
        if all(np.array_equal(v, first) for v in vals.values()):
            return first if kind != "float" else float(first)
        if kind == "vec3":
            c = self.table.float_columns({i: snap(v[:3]) for i, v in vals.items()})
            return Code(f"wp.vec3({', '.join(f'CF[i, {c + x}]' for x in range(3))})")
        if kind == "transform":
            c = self.table.float_columns({i: np.concatenate([snap(v[:3]), snap(v[3:7])]) for i, v in vals.items()})
            return Code(f"wp.transform(wp.vec3({', '.join(f'CF[i, {c + x}]' for x in range(3))}), "
                        f"wp.quat({', '.join(f'CF[i, {c + x}]' for x in range(3, 7))}))")  # fmt: skip
        if kind == "mat33":
            c = self.table.float_columns({i: snap(v.reshape(3, 3)).reshape(-1) for i, v in vals.items()})
            return Code(f"wp.mat33({', '.join(f'CF[i, {c + x}]' for x in range(9))})")
        c = self.table.float_columns({i: v.reshape(1) for i, v in vals.items()})
        return Code(f"CF[i, {c}]")


class _Gen:
    """The generator of one robot's level kernels (:func:`generate_level_kernels_source`)."""

    def __init__(self, m: RobotModel, *, shared_code: bool, down: str = "levels") -> None:
        self.m = m
        self.plan = SegmentPlan(m.parent)
        self.down = down if len(self.plan.levels) > 1 else "levels"  # one level: the same launches
        self.slots = _Slots()
        self.lines: list[str] = []
        self.emit = self.lines.append
        self.act_dof = {m.act_offset + k: f"tau_act_{k}" for k in range(len(m.gear))}
        plan = self.plan
        # the down launches: a launch per segment level, or one launch of the leaf segments
        if self.down == "levels":
            self.launches = [list(segs) for segs in plan.levels]
            self.keys: list[object] = list(range(1, len(plan.levels) + 1))
        else:
            self.launches = [[g for g in range(len(plan.segments)) if plan.leaf[g]]]
            self.keys = ["leaves"]
        shape = {g: self._shape(g) for g in range(len(plan.segments))}
        if shared_code:  # a launch's segments of one shape side by side (stable: first occurrence first)
            for segs in self.launches:
                first: dict[tuple, int] = {}
                for idx, g in enumerate(segs):
                    first.setdefault(shape[g], idx)
                segs.sort(key=lambda g: first[shape[g]])
        self.where: dict[int, tuple[object, int, int]] = {}  # body -> (row key, position in segment, thread index)
        for key, segs in zip(self.keys, self.launches, strict=True):
            for idx, g in enumerate(segs):
                for j, b in enumerate(plan.segments[g]):
                    self.where[b] = (key, j, idx)
        # with one leaf launch: an inner segment's rows at (its level, position, its index among the
        # level's inner segments), written by its owner thread
        self.owner: dict[int, int] = {}
        if self.down == "leaves":
            for k, segs in enumerate(plan.levels, start=1):
                for idx, g in enumerate([g for g in segs if not plan.leaf[g]]):
                    for j, b in enumerate(plan.segments[g]):
                        self.where[b] = (k, j, idx)
            self._choose_owners()
        self.where[0] = (0, 0, 0)
        # per launch: its shape groups as (first thread, thread count, canonical chain, segment), and its table
        self.tables = [_Table(len(segs)) for segs in self.launches]
        self.groups: list[list[tuple[int, int, _Canon, int]]] = []
        for k, segs in enumerate(self.launches):
            runs: list[list[int]] = []
            for idx, g in enumerate(segs):
                if shared_code and runs and shape[segs[runs[-1][0]]] == shape[g]:
                    runs[-1].append(idx)
                else:
                    runs.append([idx])
            groups = []
            for n, run in enumerate(runs):
                canon = _Canon(m, {idx: plan.segments[segs[idx]] for idx in run}, self.tables[k], group=n)
                groups.append((run[0], len(run), canon, segs[run[0]]))
            self.groups.append(groups)

    def _work(self, bodies: Sequence[int], *, down: bool, kin: bool, dyn: bool, up: bool) -> float:
        """A rough count of a thread's body steps (a contact point half a step): what the owners are
        balanced on."""
        steps = sum(down + kin + up + dyn * (1 + 0.5 * len(self.m.contacts_of(b))) for b in bodies)
        return float(steps)

    def _choose_owners(self) -> None:
        """Per inner segment (top first), the thread of the leaf launch that computes its inertias,
        contacts and rows and writes its new coordinates: the one whose work ends first with it. A
        thread below it walks its down pass and kinematics anyway; another thread (a Humanoid's arm
        for its abdomen) walks them too, in a block of its own."""
        plan, segs = self.plan, self.launches[0]
        anc = [self.ancestors(g) for g in segs]
        work = [self._work(plan.segments[g], down=True, kin=True, dyn=True, up=True)
                + sum(self._work(plan.segments[a], down=True, kin=True, dyn=False, up=False) for a in anc[i])
                for i, g in enumerate(segs)]  # fmt: skip
        inner = [g for level in plan.levels for g in level if not plan.leaf[g]]
        for a in inner:
            extra = [self._owner_work(a, anc[i]) for i in range(len(segs))]
            best = min(range(len(segs)), key=lambda i: (work[i] + extra[i], i))
            work[best] += extra[best]
            self.owner[a] = best

    def _owner_work(self, a: int, above: Sequence[int]) -> float:
        """What owning inner segment ``a`` adds to a thread below the segments ``above``: ``a``'s
        inertias and contacts, and the down pass and kinematics of its chain that the thread does
        not walk already."""
        chain = [x for x in [*self.ancestors(a), a] if x not in above]
        return sum(self._work(self.plan.segments[x], down=x not in above, kin=x not in above, dyn=x == a, up=False)
                   for x in chain)  # fmt: skip

    def foreign(self, g: int, lo: int, count: int) -> list[int]:
        """The inner segments that a thread of code path ``lo .. lo + count - 1`` (segment ``g``'s
        shape group) owns but is not below."""
        return [a for a, idx in self.owner.items() if lo <= idx < lo + count and a not in self.ancestors(g)]

    def owned_block(self, I: str, a: int, lo: int, count: int, *, first: bool) -> None:
        """Inner segment ``a``'s work in the thread that owns it but is not below it: its chain's
        down pass and Euler update (``first``: not), then its kinematics, inertias, contacts and rows
        in the next set (``first``: from the control step's input, in set ``t``)."""
        m, e = self.m, self.emit
        J = self.owned(I, a, lo, count)
        chain = self.bodies([*self.ancestors(a), a])
        if first:
            self.read_root(J, "input")
            self.read_real(J, chain, "input", qv="qn", qdv="qdn")
            self.inner_frames(J, a, chain, "t")
            return
        self.read_real(J, chain, "start")
        e(f"{J}acc_0 = {self.row('RV', 'acc', 0, 't')}")
        for b in chain:
            S = self.load_joint_rows(J, m, b, "t", {"b": b}, pre="o", kin=True, art=True)
            emit_body_accel(m, e, J, b, S, pre="o")
        for b in chain:
            emit_body_update(m, e, J, b)
        e(f"{J}if s < num_substeps - 1:")
        self.write_inner(J + I4, a, "buf")
        self.read_root(J + I4, "next")
        self.inner_frames(J + I4, a, chain, "tn")
        e(f"{J}else:")
        self.write_inner(J + I4, a, "out")

    def inner_frames(self, I: str, a: int, chain: Sequence[int], st: str) -> None:
        """The root's pose and the kinematics of ``chain`` (bodies from the root down to inner segment
        ``a``'s last), then ``a``'s inertias, contacts and rows in set ``st``."""
        m, e = self.m, self.emit
        self.root_pose(I)
        for b in chain:
            emit_body_kinematics(m, e, I, b, qv="qn", qdv="qdn")
        self.inner_rows(I, a, st)

    def inner_rows(self, I: str, a: int, st: str) -> None:
        """Inner segment ``a``'s inertias, contacts and the rows of the root launch's up pass in set ``st``."""
        m, e = self.m, self.emit
        for b in self.plan.segments[a]:
            emit_body_dynamics(m, e, I, b, dynamics=True)
            self.store_joint_rows(I, m, b, st, {"b": b}, kin=True, art=False)
            e(f"{I}{self.row('RM', 'I', b, st)} = I_{b}")
            e(f"{I}{self.row('RV', 'p', b, st)} = p_{b}")

    def write_inner(self, I: str, a: int, dest: str) -> None:
        """Inner segment ``a``'s new coordinates and rates into the substep buffer or the output."""
        m = self.m
        for b in self.plan.segments[a]:
            for x in range(self.k(b)):
                cq, cd = m.q_start[b] + x, m.qd_start[b] + x
                self.emit(f"{I}{self._target('q', dest, cq)} = qn_{cq}")
                self.emit(f"{I}{self._target('qd', dest, cd)} = qdn_{cd}")

    def bodies(self, segments: Sequence[int]) -> list[int]:
        """The bodies of ``segments``, in order."""
        return [b for x in segments for b in self.plan.segments[x]]

    def ancestors(self, g: int) -> list[int]:
        """The segments above segment ``g``, top first."""
        plan, out = self.plan, []
        p = self.m.parent[plan.segments[g][0]]
        while p > 0:
            out.insert(0, plan.seg_of[p])
            p = self.m.parent[plan.segments[plan.seg_of[p]][0]]
        return out

    def _shape(self, g: int) -> tuple:
        """What the segments of a shape group share: leafness, parent, and per position the joint,
        the coordinate offset, the contact points and the actuated dofs."""
        m, plan = self.m, self.plan
        seg = plan.segments[g]
        P = m.parent[seg[0]]
        per = tuple((m.kind[b], m.q_start[b] - m.q_start[seg[0]], m.qd_start[b] - m.qd_start[seg[0]],
                     len(m.contacts_of(b)), tuple(m.qd_start[b] + x >= m.act_offset for x in range(self.k(b))))
                    for b in seg)  # fmt: skip
        return plan.leaf[g], (P if P != 0 else 0), per

    # rows -----------------------------------------------------------------------------------
    def row(self, array: str, item: str, b: int, st: str, *, j: int | None = None, x: int | None = None,
            idx: str | None = None) -> str:
        """Row entry ``item`` of real body ``b`` (or, with ``j``, of position ``j`` of the current
        group's segments, thread ``idx``) in set ``st``."""
        if j is None:
            level, j, thread = self.where[b]
            idx = str(thread)
        else:
            level = b
        return f"{array}[{st}, {self.slots(array, (level, j, item, x))}, {idx}, w]"

    def k(self, b: int, m=None) -> int:
        _, lin, ang = (m or self.m).kind[b]
        return lin + ang

    def joint_rows(self, m, b: int, st: str, loc: dict, *, pre: str, kin: bool, art: bool) -> list[tuple[str, str]]:
        """``(row entry, local name)`` of body ``b`` (of model ``m``, its rows at ``loc``) in set
        ``st``: its motion subspace and velocity-product term (``kin``), its ``U``, ``u`` and
        ``D^-1`` (``art``; a k x k ``D^-1`` entry by entry), the locals named ``{pre}S_b_i``,
        ``{pre}c_b``, ...; the order in which both the loads and the stores are written."""
        k = self.k(b, m)
        pairs = []
        if kin:
            pairs += [(self.row("RV", "S", **loc, st=st, x=i), f"{pre}S_{b}_{i}") for i in range(k)]
            pairs.append((self.row("RV", "c", **loc, st=st), f"{pre}c_{b}"))
        if art:
            for i in range(k):
                pairs.append((self.row("RV", "U", **loc, st=st, x=i), f"{pre}U_{b}_{i}"))
                pairs.append((self.row("RF", "u", **loc, st=st, x=i), f"{pre}u_{b}_{i}"))
            if k == 1:
                pairs.append((self.row("RF", "Dinv", **loc, st=st, x=0), f"{pre}Dinv_{b}"))
            else:
                pairs += [(self.row("RF", "Dinv", **loc, st=st, x=r * k + c), f"{pre}Dinv_{b}[{r}, {c}]")
                          for r in range(k) for c in range(k)]  # fmt: skip
        return pairs

    def load_joint_rows(self, I: str, m, b: int, st: str, loc: dict, *, pre: str, kin: bool, art: bool) -> list[str]:
        """Load :meth:`joint_rows` into their locals (a k x k ``D^-1`` as one matrix); returns the S names."""
        k = self.k(b, m)
        entries = []
        for row, name in self.joint_rows(m, b, st, loc, pre=pre, kin=kin, art=art):
            if name.endswith("]"):
                entries.append(row)
            else:
                self.emit(f"{I}{name} = {row}")
        if entries:
            self.emit(f"{I}{pre}Dinv_{b} = wp.mat{k}{k}({', '.join(entries)})")
        return [f"{pre}S_{b}_{i}" for i in range(k)]

    def store_joint_rows(self, I: str, m, b: int, st: str, loc: dict, *, kin: bool, art: bool) -> None:
        """Store :meth:`joint_rows` from their locals (the emitters' names: ``S_b_i``, ``c_b``, ...)."""
        for row, name in self.joint_rows(m, b, st, loc, pre="", kin=kin, art=art):
            self.emit(f"{I}{row} = {name}")

    def read_root(self, I: str, src: str) -> None:
        """The root's ``q_*``, ``qd_*`` from ``src``: ``"input"`` (the control step's input),
        ``"start"`` (the state substep ``s`` starts from) or ``"next"`` (what substep ``s`` wrote)."""
        self.read_real(I, [0], src)

    def read_real(self, I: str, bodies: Sequence[int], src: str, *, qv: str = "q", qdv: str = "qd") -> None:
        m = self.m
        for b in bodies:
            kind, lin, ang = m.kind[b]
            nq = 7 if kind == "free" else lin + ang
            nd = 6 if kind == "free" else lin + ang
            for i in range(nq):
                self.emit(f"{I}{qv}_{m.q_start[b] + i} = {self._state('q', src, str(m.q_start[b] + i))}")
            for i in range(nd):
                self.emit(f"{I}{qdv}_{m.qd_start[b] + i} = {self._state('qd', src, str(m.qd_start[b] + i))}")

    def read_canon(self, I: str, c: _Canon, src: str, *, qv: str, qdv: str) -> None:
        """A group's coordinates and rates (canonical names ``{qv}_*``, ``{qdv}_*``) from ``src``."""
        for cb in c.bodies:
            for x in range(self.k(cb, c)):
                cq, cd = c.q_start[cb] + x, c.qd_start[cb] + x
                self.emit(f"{I}{qv}_{cq} = {self._state('q', src, f'{c.q_index} + {cq - c.Q0}')}")
                self.emit(f"{I}{qdv}_{cd} = {self._state('qd', src, f'{c.d_index} + {cd - c.Q0}')}")

    @staticmethod
    def _state(x: str, src: str, index: str) -> str:
        width = "NQ" if x == "q" else "ND"
        idx = f"w * {width} + {index}"
        if src == "input":
            return f"{x}_in[{idx}]"
        if src == "start":
            return f"read_state({x}_in, {x}_buf, s, si, {idx})"
        return f"{x}_buf[so, {idx}]"

    @staticmethod
    def _target(x: str, dest: str, index: object) -> str:
        """Where entry ``index`` of a world's new ``x`` (``"q"`` or ``"qd"``) goes: the substep buffer
        (``dest="buf"``) or the control step's output (``"out"``)."""
        width = "NQ" if x == "q" else "ND"
        return f"{x}_buf[so, w * {width} + {index}]" if dest == "buf" else f"{x}_out[w * {width} + {index}]"

    def write_canon(self, I: str, c: _Canon, dest: str) -> None:
        """A group's new coordinates and rates (``qn_*``, ``qdn_*``) into the substep buffer or the output."""
        for cb in c.bodies:
            for x in range(self.k(cb, c)):
                cq, cd = c.q_start[cb] + x, c.qd_start[cb] + x
                self.emit(f"{I}{self._target('q', dest, f'{c.q_index} + {cq - c.Q0}')} = qn_{cq}")
                self.emit(f"{I}{self._target('qd', dest, f'{c.d_index} + {cd - c.Q0}')} = qdn_{cd}")

    def owned(self, I: str, a: int, lo: int, count: int) -> str | None:
        """The indentation of inner segment ``a``'s owner's code in the code path of threads
        ``lo .. lo + count - 1`` (a branch on ``i`` if the path has other threads), or ``None``
        if its owner runs another path."""
        idx = self.owner[a]
        if not lo <= idx < lo + count:
            return None
        if count == 1:
            return I
        self.emit(f"{I}if i == {idx}:")
        return I + I4

    def write_owned(self, I: str, anc: Sequence[int], lo: int, count: int, dest: str) -> None:
        """The new coordinates and rates of the inner segments ``anc`` (above these threads) that they own."""
        for a in anc:
            J = self.owned(I, a, lo, count)
            if J is not None:
                self.write_inner(J, a, dest)

    def act_real(self, I: str, bodies: Sequence[int]) -> None:
        m = self.m
        for b in bodies:
            ds = m.qd_start[b]
            for i in range(self.k(b)):
                name = self.act_dof.get(ds + i)
                if name is not None:
                    kk = ds + i - m.act_offset
                    self.emit(f"{I}{name} = action[w * NA + {kk}] * ({lit_f(m.gear[kk])} * strength)")

    def act_canon(self, I: str, c: _Canon) -> None:
        for cd, name in c.act_dof.items():
            self.emit(f"{I}{name} = action[w * NA + {c.a_index} + {cd - c.Q0}] * ({lit_f(c.gear[cd])} * strength)")

    def header(self, name: str, *, first: bool, table: bool) -> None:
        e = self.emit
        e("")
        e("")
        e("@wp.kernel")
        e(f"def {name}(")
        args = ["q_in: wp.array(dtype=wp.float32)", "qd_in: wp.array(dtype=wp.float32)"]
        if not first:
            args += ["q_buf: wp.array2d(dtype=wp.float32)", "qd_buf: wp.array2d(dtype=wp.float32)",
                     "q_out: wp.array(dtype=wp.float32)", "qd_out: wp.array(dtype=wp.float32)"]  # fmt: skip
        args += ["action: wp.array(dtype=wp.float32)", "action_strength: wp.array(dtype=wp.float32)",
                 "contact_ke: wp.array(dtype=wp.float32)", "contact_kd: wp.array(dtype=wp.float32)",
                 "contact_kf: wp.array(dtype=wp.float32)", "contact_mu: wp.array(dtype=wp.float32)",
                 "num_substeps: int", "num_slots: int", "dt: float", "s: int", "t: int", "tn: int",
                 "RX: wp.array4d(dtype=wp.transform)", "RV: wp.array4d(dtype=wp.spatial_vector)",
                 "RM: wp.array4d(dtype=wp.spatial_matrix)", "RF: wp.array4d(dtype=wp.float32)"]  # fmt: skip
        if table:
            args += ["CF: wp.array2d(dtype=wp.float32)", "CI: wp.array2d(dtype=wp.int32)"]
        for a in args:
            e(f"    {a},")
        e("):")

    def params(self, I: str) -> None:
        e = self.emit
        for k in ("ke", "kd", "kf", "mu"):
            e(f"{I}{k} = contact_{k}[w]")
        e(f"{I}strength = action_strength[w]")
        e(f"{I}dt_imp = dt" if self.m.implicit else f"{I}dt_imp = 0.0")
        e(f"{I}g = {lit_vec3(self.m.gravity)}")
        e(f"{I}si = (s + num_slots - 1) % num_slots")
        e(f"{I}so = s % num_slots")

    def root_pose(self, I: str) -> list[str]:
        """The root's pose ``X_0``, the solve frame's origin ``o``, its twist ``v_0`` and bias
        acceleration ``ab_0`` from ``q_*``, ``qd_*``; returns a world-attached root's motion
        subspace columns (none for a FREE root)."""
        if self.m.floating:
            emit_free_root_kinematics(self.m, self.emit, I)
            return []
        return emit_body_kinematics(self.m, self.emit, I, 0)

    def branch(self, lo: int, count: int) -> str:
        return f"if i == {lo}:" if count == 1 else f"if i >= {lo} and i < {lo + count}:"

    # a group's kinematics and (leaf) up pass ---------------------------------------------------
    def frames(self, I: str, level: object, c: _Canon, g: int, st: str, *, lo: int = 0, count: int = 1) -> None:
        """A group's kinematics, inertias and contacts in set ``st`` from ``qn_*``, ``qdn_*`` (its dofs)
        and ``q_*``, ``qd_*`` (the root's); then a leaf group's up pass, else its rows for the root
        launch's up pass and its children. With one leaf launch, first the kinematics of the
        segments above (their ``qn_*``, ``qdn_*``) and, in their owner's thread, their inertias,
        contacts and rows."""
        m, e, plan = self.m, self.emit, self.plan
        seg = plan.segments[g]
        P = m.parent[seg[0]]
        self.root_pose(I)
        anc = self.ancestors(g) if self.down == "leaves" else []
        for b in self.bodies(anc):
            emit_body_kinematics(m, e, I, b, qv="qn", qdv="qdn")
        for a in anc:
            J = self.owned(I, a, lo, count)
            if J is not None:
                self.inner_rows(J, a, st)
        if P == 0:
            e(f"{I}X_{c.P} = X_0")
            e(f"{I}v_{c.P} = v_0")
            e(f"{I}ab_{c.P} = ab_0")
        elif anc:
            e(f"{I}X_{c.P} = X_{P}")
            e(f"{I}v_{c.P} = v_{P}")
            e(f"{I}ab_{c.P} = ab_{P}")
        else:
            e(f"{I}X_{c.P} = {self.row('RX', 'X', P, st)}")
            e(f"{I}v_{c.P} = {self.row('RV', 'v', P, st)}")
            e(f"{I}ab_{c.P} = {self.row('RV', 'ab', P, st)}")
        S = {cb: emit_body_kinematics(c, e, I, cb, qv="qn", qdv="qdn") for cb in c.bodies}
        for cb in c.bodies:
            emit_body_dynamics(c, e, I, cb, dynamics=True)
        here = {j: {"b": level, "j": j, "idx": "i"} for j in range(len(c.bodies))}
        if plan.leaf[g]:
            for j in range(len(c.bodies) - 1, -1, -1):
                cb = c.bodies[j]
                emit_joint_forces(c, e, I, cb, c.act_dof, qv="qn", qdv="qdn")
                emit_body_articulate(c, e, I, cb, [cb + 1] if j + 1 < len(c.bodies) else [], S[cb])
                self.store_joint_rows(I, c, cb, st, here[j], kin=True, art=True)
            e(f"{I}{self.row('RM', 'Ia', **here[0], st=st)} = Ia_{c.B0}")
            e(f"{I}{self.row('RV', 'pa', **here[0], st=st)} = pa_{c.B0}")
        else:
            for j, cb in enumerate(c.bodies):
                self.store_joint_rows(I, c, cb, st, here[j], kin=True, art=False)
                e(f"{I}{self.row('RM', 'I', **here[j], st=st)} = I_{cb}")
                e(f"{I}{self.row('RV', 'p', **here[j], st=st)} = p_{cb}")
            last = c.bodies[-1]
            j = len(c.bodies) - 1
            e(f"{I}{self.row('RX', 'X', **here[j], st=st)} = X_{last}")
            e(f"{I}{self.row('RV', 'v', **here[j], st=st)} = v_{last}")
            e(f"{I}{self.row('RV', 'ab', **here[j], st=st)} = ab_{last}")

    # the kernels ----------------------------------------------------------------------------
    def kernel_name(self, kind: str, launch: int) -> str:
        """``first`` or ``down`` kernel of down launch ``launch`` (0-based)."""
        return f"{kind}_level_{self.keys[launch]}_kernel" if self.down == "levels" else f"{kind}_leaves_kernel"

    def first_kernel(self, launch: int) -> None:
        """Substep 0's kinematics (set 0) of the segments of down launch ``launch``, from the control step's input."""
        key = self.keys[launch]
        self.header(self.kernel_name("first", launch), first=True, table=True)
        e, I8 = self.emit, I4 * 2
        e(f"{I4}i, w = wp.tid()")
        self.params(I4)
        for lo, count, c, g in self.groups[launch]:
            e(f"{I4}{self.branch(lo, count)}")
            for a in self.foreign(g, lo, count):
                self.owned_block(I8, a, lo, count, first=True)
            self.act_canon(I8, c)
            self.read_root(I8, "input")
            if self.down == "leaves":
                self.read_real(I8, self.bodies(self.ancestors(g)), "input", qv="qn", qdv="qdn")
            self.read_canon(I8, c, "input", qv="qn", qdv="qdn")
            self.frames(I8, key, c, g, "t", lo=lo, count=count)

    def root_kernel(self) -> None:
        """Substep ``s`` of the root (set ``t``), the up passes of the segments not ending in a leaf first."""
        m, e, plan = self.m, self.emit, self.plan
        self.header("root_kernel", first=False, table=False)
        e(f"{I4}w = wp.tid()")
        self.params(I4)
        inner = [g for g in range(len(plan.segments)) if not plan.leaf[g]]
        bodies = [0, *(b for g in inner for b in plan.segments[g])]  # the root's and the up passes'
        self.act_real(I4, bodies)
        self.read_real(I4, bodies, "start")
        S0 = self.root_pose(I4)
        emit_body_dynamics(m, e, I4, 0, dynamics=True)

        def kids(b: int) -> list[int]:
            # a child that starts a leaf segment hands its part over in rows; the others are locals here
            for c in plan.children[b]:
                gc = plan.seg_of[c]
                if plan.leaf[gc] and plan.segments[gc][0] == c:
                    e(f"{I4}Ia_{c} = {self.row('RM', 'Ia', c, 't')}")
                    e(f"{I4}pa_{c} = {self.row('RV', 'pa', c, 't')}")
            return plan.children[b]

        for g in reversed(inner):  # child segments come after their parents
            for b in reversed(plan.segments[g]):
                loc = {"b": b}
                S = self.load_joint_rows(I4, m, b, "t", loc, pre="", kin=True, art=False)
                e(f"{I4}I_{b} = {self.row('RM', 'I', b, 't')}")
                e(f"{I4}p_{b} = {self.row('RV', 'p', b, 't')}")
                emit_joint_forces(m, e, I4, b, self.act_dof)
                emit_body_articulate(m, e, I4, b, kids(b), S)
                self.store_joint_rows(I4, m, b, "t", loc, kin=False, art=True)
        if m.floating:
            emit_body_articulate(m, e, I4, 0, kids(0), ())
            arm0 = [lit_f(m.armature[i]) for i in range(6)]
            e(f"{I4}D_0 = IA_0 + wp.spatial_matrix("
              f"{', '.join(arm0[r] if r == c else '0.0' for r in range(6) for c in range(6))})")  # fmt: skip
            e(f"{I4}acc_0 = solve6(D_0, -pA_0)")
        else:  # a world-attached root: its joint eliminated like any other (the world does not accelerate)
            emit_joint_forces(m, e, I4, 0, self.act_dof)
            emit_body_articulate(m, e, I4, 0, kids(0), S0)
            emit_body_accel(m, e, I4, 0, S0)
        e(f"{I4}{self.row('RV', 'acc', 0, 't')} = acc_0")
        outs_q, outs_qd = emit_free_root_update(m, e, I4) if m.floating else emit_body_update(m, e, I4, 0)
        for k, dest in enumerate(("buf", "out")):
            e(f"{I4}if s < num_substeps - 1:" if k == 0 else f"{I4}else:")
            for i, x in enumerate(outs_q):
                e(f"{I4}{I4}{self._target('q', dest, i)} = {x}")
            for i, x in enumerate(outs_qd):
                e(f"{I4}{I4}{self._target('qd', dest, i)} = {x}")

    def down_kernel(self, launch: int) -> None:
        """Substep ``s`` of the segments of down launch ``launch`` (set ``t``), then their rows of
        ``s + 1`` (set ``tn``). With one leaf launch, a thread first runs the down pass of the
        segments above its own (their accelerations and Euler updates, their owner writing their
        new coordinates)."""
        m, e, plan = self.m, self.emit, self.plan
        level = self.keys[launch]
        self.header(self.kernel_name("down", launch), first=False, table=True)
        I8, I12 = I4 * 2, I4 * 3
        e(f"{I4}i, w = wp.tid()")
        self.params(I4)
        for lo, count, c, g in self.groups[launch]:
            seg = plan.segments[g]
            P = m.parent[seg[0]]
            anc = self.ancestors(g) if self.down == "leaves" else []
            above = self.bodies(anc)
            e(f"{I4}{self.branch(lo, count)}")
            for a in self.foreign(g, lo, count):
                self.owned_block(I8, a, lo, count, first=False)
            self.act_canon(I8, c)
            self.read_canon(I8, c, "start", qv="q", qdv="qd")
            if above:
                self.read_real(I8, above, "start")
                e(f"{I8}acc_0 = {self.row('RV', 'acc', 0, 't')}")
                for b in above:
                    S = self.load_joint_rows(I8, m, b, "t", {"b": b}, pre="o", kin=True, art=True)
                    emit_body_accel(m, e, I8, b, S, pre="o")
                e(f"{I8}acc_{c.P} = acc_{P}")
            else:
                e(f"{I8}acc_{c.P} = {self.row('RV', 'acc', P, 't')}")
            for j, cb in enumerate(c.bodies):
                S = self.load_joint_rows(I8, c, cb, "t", {"b": level, "j": j, "idx": "i"}, pre="o", kin=True, art=True)
                emit_body_accel(c, e, I8, cb, S, pre="o")
            if not plan.leaf[g]:
                j = len(c.bodies) - 1
                e(f"{I8}{self.row('RV', 'acc', level, 't', j=j, idx='i')} = acc_{c.bodies[-1]}")
            for b in above:
                emit_body_update(m, e, I8, b)
            for cb in c.bodies:
                emit_body_update(c, e, I8, cb)
            e(f"{I8}if s < num_substeps - 1:")
            self.write_owned(I12, anc, lo, count, "buf")
            self.write_canon(I12, c, "buf")
            self.read_root(I12, "next")
            self.frames(I12, level, c, g, "tn", lo=lo, count=count)
            e(f"{I8}else:")
            self.write_owned(I12, anc, lo, count, "out")
            self.write_canon(I12, c, "out")


@dataclass
class LevelKernels:
    """What :func:`generate_level_kernels_source` generates for one robot."""

    source: str
    """The Warp module's source."""
    plan: SegmentPlan
    """The robot's segments and levels."""
    slot_counts: dict[str, int]
    """Row slots per row array (``RX``, ``RV``, ``RM``, ``RF``)."""
    tables: list[tuple[np.ndarray, np.ndarray]]
    """Per level, its constant tables ``(CF, CI)`` (a row per segment of the level)."""
    groups: list[list[tuple[int, int]]]
    """Per down launch, its code paths as ``(first thread, thread count)``: one per shape group."""
    launches: list[list[int]]
    """Per down launch, its threads' segments (a launch per level, or the leaf segments)."""
    first_kernels: list[str]
    """Per down launch, the name of its kernel of substep 0's kinematics."""
    down_kernels: list[str]
    """Per down launch, the name of its down kernel."""
    owners: dict[int, int]
    """With one leaf launch: per inner segment, the thread (of the launch) that owns it."""


def generate_level_kernels_source(
    builder: newton.ModelBuilder,
    *,
    gear: Sequence[float],
    act_offset: int = 6,
    implicit: bool = True,
    shared_code: bool = True,
    down: str = "levels",
) -> LevelKernels:
    """Warp source of one robot's level kernels (see the module docstring), with its segment plan,
    row slots, constant tables and code paths.

    With ``shared_code``, the segments of a level that have the same shape (joints, contact
    points, actuation and leafness per position, and the same parent) run one code path whose
    differing constants are read from the level's tables; otherwise each segment has code of its
    own with every constant a literal. ``down="leaves"`` gives one down launch per substep instead of
    one per level (see :class:`FusedLevelSim`)."""
    m = RobotModel(builder, gear, act_offset)
    m.implicit = bool(implicit)
    gen = _Gen(m, shared_code=shared_code, down=down)
    e = gen.emit
    e("import warp as wp")
    e("from torchrl_shac.envs.fused import (")
    e("    crm, crf, spatial_inertia_at, solve6, ground_contact, contact_inertia_blocks, spatial_from_blocks,")
    e("    joint_passive_force, read_state,")
    e(")")
    e("from newton._src.sim.articulation import (")
    e("    transform_2d_rotational_axes, compute_2d_rotational_dofs,")
    e("    transform_3d_rotational_axes, compute_3d_rotational_dofs,")
    e(")")
    e("")
    e(f"NQ = {m.nq}")
    e(f"ND = {m.nd}")
    e(f"NA = {len(m.gear)}")
    e(f"NB = {m.nb}")
    for k in range(len(gen.launches)):
        gen.first_kernel(k)
    gen.root_kernel()
    for k in range(len(gen.launches)):
        gen.down_kernel(k)
    emit_contact_wrench_kernel(m, e)
    groups = [[(lo, count) for lo, count, _, _ in level] for level in gen.groups]
    return LevelKernels("\n".join(gen.lines) + "\n", gen.plan, gen.slots.counts(), [t.arrays() for t in gen.tables],
                        groups, gen.launches, [gen.kernel_name("first", k) for k in range(len(gen.launches))],
                        [gen.kernel_name("down", k) for k in range(len(gen.launches))], dict(gen.owner))


class FusedLevelSim(ArticulationSolver):
    """``num_envs`` copies of one robot: generated kernels, a thread per segment and a
    launch per segment level (see the module docstring).

    The same :class:`~torchrl_shac.envs.articulation.ArticulationSolver` arguments and contract,
    and the fused solver's model (its states agree with :class:`~torchrl_shac.envs.fused.FusedArticulatedSim`
    to float32 rounding). Meant for CUDA graphs (the SHAC trainer's window graph): a control step
    is ``levels + substeps * (1 + levels)`` launches (Ant 33, Humanoid 146).

    Keyword Args:
        block_dim: CUDA threads per block (``None``: 8, as the level solver; ignored on the CPU).
        shared_code: ``True`` (the default): the segments of a level with the same shape (an Ant's
            four legs, a Humanoid's two legs or two arms) run one code path, their differing
            constants (joint axes and frames, ...) read from a small table, so that a launch's
            threads share their instructions; ``False``: code of its own per segment, every constant
            a literal (a kernel's code is then as large as its level's share of the fused kernel).
        down: ``"levels"`` (the default): a down launch per segment level; ``"leaves"``: one down
            launch per substep, a thread per leaf segment that first runs the down pass and the
            kinematics of the segments above its own (a Humanoid's leg thread its abdomen's; one
            owner thread per such segment, chosen on a count of body steps, also its inertias,
            contacts, rows for the root launch and new coordinates), so a substep is two launches
            for any tree, and a leaf segment under the root (an arm) no
            longer waits for a deeper level's parent (the abdomen). The same model; for robots of
            one level (the Ant) the same kernels.
        fast_math: compile the CUDA kernels with NVRTC's ``--use_fast_math``, as
            :class:`~torchrl_shac.envs.fused.FusedArticulatedSim`'s option (approximate division,
            square root and transcendentals, flush-to-zero; ignored on the CPU). Off by default.
        **kwargs: :class:`~torchrl_shac.envs.articulation.ArticulationSolver`'s.
    """

    options: tuple[str, ...] = ("block_dim", "shared_code", "down", "fast_math")
    DOWN = ("levels", "leaves")
    name = "fused_levels"
    DEFAULT_BLOCK_DIM = 8

    def __init__(self, template: newton.ModelBuilder, *, block_dim: int | None = None, shared_code: bool = True,
                 down: str = "levels", fast_math: bool = False, **kwargs) -> None:
        check_block_dim(block_dim)
        if not isinstance(shared_code, bool):
            raise TypeError(f"shared_code must be True or False, got {shared_code!r}.")
        check_fast_math(fast_math)
        if down not in self.DOWN:
            raise ValueError(f"down must be one of {self.DOWN}, got {down!r}: 'levels' for a down launch per "
                             f"segment level, 'leaves' for one down launch per substep.")
        super().__init__(template, **kwargs)
        self.block_dim = block_dim
        self.shared_code = shared_code
        self.down = down
        self.fast_math = fast_math
        gen = generate_level_kernels_source(template, gear=kwargs["gear"], act_offset=self.act_offset,
                                            implicit=self.implicit_contact, shared_code=shared_code, down=down)
        self.source, self.plan, self.slot_counts, self.groups = gen.source, gen.plan, gen.slot_counts, gen.groups
        self.launches, self.owners = gen.launches, gen.owners
        tables = gen.tables
        dev = self.device
        self._tables = [(wp.array(cf, dtype=wp.float32, device=dev), wp.array(ci, dtype=wp.int32, device=dev))
                        for cf, ci in tables]  # fmt: skip
        bd = None if dev.is_cpu else (block_dim or self.DEFAULT_BLOCK_DIM)
        self._module = kernel_module(self.source, cpu=dev.is_cpu, block_dim=bd, fast_math=fast_math)
        mod = self._module
        self._first = [getattr(mod, n) for n in gen.first_kernels]
        self._counts = [len(segs) for segs in self.launches]  # threads per world of each down launch
        self._down = [getattr(mod, n) for n in gen.down_kernels]
        self._root = mod.root_kernel
        self._sets: tuple[wp.array, ...] | None = None

    @property
    def launches_per_step(self) -> int:
        """Kernel launches of one control step (forward)."""
        nl = len(self.launches)
        return nl + self.substeps * (1 + nl)

    def _rows(self, sets: int) -> tuple[wp.array, ...]:
        """``RX, RV, RM, RF`` with ``sets`` sets each (``[set, slot, segment of its level, world]``),
        uninitialised (every entry a launch reads is written first), with zeroed gradients."""
        n, c = self.num_envs, self.slot_counts
        most = max(self._counts)
        shapes = [(wp.transform, (sets, c["RX"], most, n), 7), (wp.spatial_vector, (sets, c["RV"], most, n), 6),
                  (wp.spatial_matrix, (sets, c["RM"], most, n), 36), (wp.float32, (sets, c["RF"], most, n), 1)]
        return typed_arrays(shapes, self.device, world_major=False, zero_data=False)

    def contact_wrenches(self, joint_q: wp.array, joint_qd: wp.array, params: dict[str, wp.array]) -> wp.array:
        """Ground-contact wrenches ``[num_envs * bodies]`` (force, torque about the body COM; world
        frame) of a state. Forward only (diagnostics)."""
        return generated_contact_wrenches(self, self._module, joint_q, joint_qd, params)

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
        rows = row_sets(self, record)
        nsets = rows[0].shape[0]
        n, dev = self.num_envs, self.device
        bd = self.block_dim or self.DEFAULT_BLOCK_DIM
        ps = [params[k] for k in ("action_strength", "contact_ke", "contact_kd", "contact_kf", "contact_mu")]
        for kern, cnt, table in zip(self._first, self._counts, self._tables, strict=True):
            wp.launch(kern, dim=(cnt, n), inputs=[joint_q, joint_qd, action, *ps, self.substeps, qb.shape[0],
                                                  self.dt, 0, 0, 0, *rows, *table], device=dev, block_dim=bd)
        state = [joint_q, joint_qd, qb, qdb, joint_q_out, joint_qd_out, action, *ps]
        for s in range(self.substeps):
            t, tn = s % nsets, (s + 1) % nsets
            common = [*state, self.substeps, qb.shape[0], self.dt, s, t, tn, *rows]
            wp.launch(self._root, dim=n, inputs=common, device=dev, block_dim=bd)
            for kern, cnt, table in zip(self._down, self._counts, self._tables, strict=True):
                wp.launch(kern, dim=(cnt, n), inputs=[*common, *table], device=dev, block_dim=bd)

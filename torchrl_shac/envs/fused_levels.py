"""Generated level kernels: the fused solver's per-robot code, spread over a thread per segment.

:class:`FusedLevelSim` integrates the fused solver's model (:mod:`torchrl_shac.envs.fused`: the
articulated-body algorithm in world-aligned coordinates about the root's centre of mass, a
multi-dof joint as one body with a 6xk motion subspace, dflex's penalty contact, semi-implicit
Euler) with the launch structure of the level solver (:mod:`torchrl_shac.envs.levels`): one
thread per (segment, world), a launch per segment level. Its kernels are generated per robot,
like the fused kernel, so a segment's joint axes, offsets, masses, inertias and contact points are
constants and its intermediates are locals; what crosses launches goes through rows of
per-substep sets (``RX``, ``RV``, ``RM``, ``RF``: transforms, spatial vectors, spatial matrices,
floats; ``[set, slot, world]``, worlds fastest).

It exists to be measured against the level solver (whose per-body values all go through global
rows, each read an atomic add in Warp's adjoint) and the fused solver (one thread per world); on
the CPU it is only checked, not fast (``tests/test_fused_levels.py``).

**Segments.** Outside the FREE root, the bodies are cut into chains whose bodies, but the last,
have one child each (an Ant's leg: hip, ankle; a Humanoid's leg: thigh, shin, foot; its abdomen:
waist, pelvis). A segment's *level* is one more than its parent segment's (1 below the root). A
segment that ends in a leaf is a *leaf segment*.

**The launches of a substep ``s``** (set ``t`` holds substep ``s``'s rows, ``tn`` substep ``s + 1``'s):

1. **Root** (a thread per world): the root's kinematics and dynamics at ``s``; the up passes of
   the segments that do not end in a leaf, bottom to top (their bodies' inertias, bias forces and
   motion subspaces from rows, their children's parts from rows or from this thread); the root's
   articulated inertia, its 6x6 solve, its acceleration (a row) and its semi-implicit Euler update.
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

**Differentiation** as in the level solver: every launch is recorded on the env's ``wp.Tape``;
while recording each substep has a set of rows of its own (fresh per control step), otherwise two
sets alternate. Every row entry of a set is written once per control step.

The generated source is cached under ``$TORCHRL_SHAC_CACHE/kernels`` like the fused kernel's.
"""

from __future__ import annotations

from collections.abc import Sequence

import newton
import warp as wp

from torchrl_shac.envs.articulation import ArticulationSolver
from torchrl_shac.envs.fused import (
    _emit_body_accel,
    _emit_body_articulate,
    _emit_body_dynamics,
    _emit_body_kinematics,
    _emit_body_update,
    _emit_contact_wrench_kernel,
    _emit_free_root_kinematics,
    _emit_free_root_update,
    _emit_joint_forces,
    _f,
    _Model,
    _vec3,
    check_block_dim,
    generated_contact_wrenches,
    kernel_module,
    substep_buffers,
)
from torchrl_shac.envs.levels import row_sets
from torchrl_shac.envs.table import typed_arrays

__all__ = ["FusedLevelSim", "SegmentPlan", "generate_level_kernels_source"]

I4 = "    "


class SegmentPlan:
    """The segments of a FREE-rooted tree (fused model: one body per joint).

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
    """Row slots of the generated kernels, handed out by name: ``RX`` transforms, ``RV`` spatial
    vectors, ``RM`` spatial matrices, ``RF`` floats."""

    def __init__(self) -> None:
        self.index: dict[str, dict[object, int]] = {"RX": {}, "RV": {}, "RM": {}, "RF": {}}

    def __call__(self, array: str, key: object) -> int:
        d = self.index[array]
        return d.setdefault(key, len(d))

    def counts(self) -> dict[str, int]:
        return {k: max(len(v), 1) for k, v in self.index.items()}


class _Gen:
    """The generator of one robot's level kernels (:func:`generate_level_kernels_source`)."""

    def __init__(self, m: _Model) -> None:
        self.m = m
        self.plan = SegmentPlan(m.parent)
        self.slots = _Slots()
        self.lines: list[str] = []
        self.emit = self.lines.append
        self.act_dof = {m.act_offset + k: f"tau_act_{k}" for k in range(len(m.gear))}

    # rows -----------------------------------------------------------------------------------
    def row(self, array: str, key: object, st: str) -> str:
        return f"{array}[{st}, {self.slots(array, key)}, w]"

    def k(self, b: int) -> int:
        _, lin, ang = self.m.kind[b]
        return lin + ang

    def load_joint_rows(self, I: str, b: int, st: str, *, pre: str, S: bool, U: bool) -> list[str]:
        """Load body ``b``'s motion subspace and velocity-product term (``S``), and its ``U``, ``u``,
        ``D^-1`` (``U``) from set ``st`` as ``{pre}S_b_i``, ``{pre}c_b``, ...; returns the S names."""
        e, k = self.emit, self.k(b)
        names = [f"{pre}S_{b}_{i}" for i in range(k)]
        if S:
            for i in range(k):
                e(f"{I}{names[i]} = {self.row('RV', ('S', b, i), st)}")
            e(f"{I}{pre}c_{b} = {self.row('RV', ('c', b), st)}")
        if U:
            for i in range(k):
                e(f"{I}{pre}U_{b}_{i} = {self.row('RV', ('U', b, i), st)}")
                e(f"{I}{pre}u_{b}_{i} = {self.row('RF', ('u', b, i), st)}")
            if k == 1:
                e(f"{I}{pre}Dinv_{b} = {self.row('RF', ('Dinv', b, 0), st)}")
            else:
                entries = ", ".join(self.row("RF", ("Dinv", b, j), st) for j in range(k * k))
                e(f"{I}{pre}Dinv_{b} = wp.mat{k}{k}({entries})")
        return names

    def store_joint_rows(self, I: str, b: int, st: str, S: Sequence[str], *, kin: bool, art: bool) -> None:
        """Store body ``b``'s ``S``, ``c`` (``kin``) and ``U``, ``u``, ``D^-1`` (``art``) into set ``st``."""
        e, k = self.emit, self.k(b)
        if kin:
            for i in range(k):
                e(f"{I}{self.row('RV', ('S', b, i), st)} = {S[i]}")
            e(f"{I}{self.row('RV', ('c', b), st)} = c_{b}")
        if art:
            for i in range(k):
                e(f"{I}{self.row('RV', ('U', b, i), st)} = U_{b}_{i}")
                e(f"{I}{self.row('RF', ('u', b, i), st)} = u_{b}_{i}")
            if k == 1:
                e(f"{I}{self.row('RF', ('Dinv', b, 0), st)} = Dinv_{b}")
            else:
                for r in range(k):
                    for c in range(k):
                        e(f"{I}{self.row('RF', ('Dinv', b, r * k + c), st)} = Dinv_{b}[{r}, {c}]")

    def read_dofs(self, I: str, bodies: Sequence[int], src: str, *, qv: str = "q", qdv: str = "qd") -> None:
        """``{qv}_c``, ``{qdv}_d`` of ``bodies`` from ``src``: ``"input"`` (the control step's input),
        ``"start"`` (the state substep ``s`` starts from) or ``"next"`` (what substep ``s`` wrote)."""
        m, e = self.m, self.emit
        for b in bodies:
            kind, lin, ang = m.kind[b]
            nq = 7 if kind == "free" else lin + ang
            nd = 6 if kind == "free" else lin + ang
            for x, n, start, width, buf, inp in ((qv, nq, m.q_start[b], "NQ", "q_buf", "q_in"),
                                                 (qdv, nd, m.qd_start[b], "ND", "qd_buf", "qd_in")):  # fmt: skip
                for i in range(n):
                    idx = f"w * {width} + {start + i}"
                    if src == "input":
                        e(f"{I}{x}_{start + i} = {inp}[{idx}]")
                    elif src == "start":
                        e(f"{I}{x}_{start + i} = read_state({inp}, {buf}, s, si, {idx})")
                    else:
                        e(f"{I}{x}_{start + i} = {buf}[so, {idx}]")

    def act(self, I: str, bodies: Sequence[int]) -> None:
        m = self.m
        for b in bodies:
            ds = m.qd_start[b]
            for i in range(self.k(b)):
                name = self.act_dof.get(ds + i)
                if name is not None:
                    kk = ds + i - m.act_offset
                    self.emit(f"{I}{name} = action[w * NA + {kk}] * ({_f(m.gear[kk])} * strength)")

    def header(self, name: str, *, first: bool) -> None:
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
                 "RX: wp.array3d(dtype=wp.transform)", "RV: wp.array3d(dtype=wp.spatial_vector)",
                 "RM: wp.array3d(dtype=wp.spatial_matrix)", "RF: wp.array3d(dtype=wp.float32)"]  # fmt: skip
        for a in args:
            e(f"    {a},")
        e("):")

    def params(self, I: str) -> None:
        e = self.emit
        for k in ("ke", "kd", "kf", "mu"):
            e(f"{I}{k} = contact_{k}[w]")
        e(f"{I}strength = action_strength[w]")
        e(f"{I}dt_imp = dt" if self.m.implicit else f"{I}dt_imp = 0.0")
        e(f"{I}g = {_vec3(self.m.gravity)}")
        e(f"{I}si = (s + num_slots - 1) % num_slots")
        e(f"{I}so = s % num_slots")

    # a segment's kinematics and (leaf) up pass --------------------------------------------------
    def frames(self, I: str, g: int, st: str) -> None:
        """Segment ``g``'s kinematics, inertias and contacts in set ``st`` from ``qn_*``, ``qdn_*``
        (its dofs) and ``q_*``, ``qd_*`` (the root's); then a leaf segment's up pass, else its rows
        for the root launch's up pass and its children."""
        m, e, plan = self.m, self.emit, self.plan
        seg = plan.segments[g]
        P = m.parent[seg[0]]
        _emit_free_root_kinematics(m, e, I)
        if P != 0:
            e(f"{I}X_{P} = {self.row('RX', ('X', P), st)}")
            e(f"{I}v_{P} = {self.row('RV', ('v', P), st)}")
            e(f"{I}ab_{P} = {self.row('RV', ('ab', P), st)}")
        S = {b: _emit_body_kinematics(m, e, I, b, qv="qn", qdv="qdn") for b in seg}
        for b in seg:
            _emit_body_dynamics(m, e, I, b, dynamics=True)
        if plan.leaf[g]:
            for j in range(len(seg) - 1, -1, -1):
                b = seg[j]
                _emit_joint_forces(m, e, I, b, self.act_dof, qv="qn", qdv="qdn")
                _emit_body_articulate(m, e, I, b, [seg[j + 1]] if j + 1 < len(seg) else [], S[b])
                self.store_joint_rows(I, b, st, S[b], kin=True, art=True)
            e(f"{I}{self.row('RM', ('Ia', seg[0]), st)} = Ia_{seg[0]}")
            e(f"{I}{self.row('RV', ('pa', seg[0]), st)} = pa_{seg[0]}")
        else:
            for b in seg:
                self.store_joint_rows(I, b, st, S[b], kin=True, art=False)
                e(f"{I}{self.row('RM', ('I', b), st)} = I_{b}")
                e(f"{I}{self.row('RV', ('p', b), st)} = p_{b}")
            last = seg[-1]
            e(f"{I}{self.row('RX', ('X', last), st)} = X_{last}")
            e(f"{I}{self.row('RV', ('v', last), st)} = v_{last}")
            e(f"{I}{self.row('RV', ('ab', last), st)} = ab_{last}")

    # the kernels ----------------------------------------------------------------------------
    def first_kernel(self, level: int) -> None:
        """Substep 0's kinematics (set 0) of the segments of ``level``, from the control step's input."""
        self.header(f"first_level_{level}_kernel", first=True)
        e, plan, I8 = self.emit, self.plan, I4 * 2
        e(f"{I4}i, w = wp.tid()")
        self.params(I4)
        for idx, g in enumerate(plan.levels[level - 1]):
            seg = plan.segments[g]
            e(f"{I4}if i == {idx}:")
            self.act(I8, seg)
            self.read_dofs(I8, [0], "input")
            self.read_dofs(I8, seg, "input", qv="qn", qdv="qdn")
            self.frames(I8, g, "t")

    def root_kernel(self) -> None:
        """Substep ``s`` of the root (set ``t``), the up passes of the segments not ending in a leaf first."""
        m, e, plan = self.m, self.emit, self.plan
        self.header("root_kernel", first=False)
        e(f"{I4}w = wp.tid()")
        self.params(I4)
        inner = [g for g in range(len(plan.segments)) if not plan.leaf[g]]
        self.act(I4, [b for g in inner for b in plan.segments[g]])
        self.read_dofs(I4, [0, *(b for g in inner for b in plan.segments[g])], "start")
        _emit_free_root_kinematics(m, e, I4)
        _emit_body_dynamics(m, e, I4, 0, dynamics=True)

        def kids(b: int) -> list[int]:
            # a child that starts a leaf segment hands its part over in rows; the others are locals here
            for c in plan.children[b]:
                gc = plan.seg_of[c]
                if plan.leaf[gc] and plan.segments[gc][0] == c:
                    e(f"{I4}Ia_{c} = {self.row('RM', ('Ia', c), 't')}")
                    e(f"{I4}pa_{c} = {self.row('RV', ('pa', c), 't')}")
            return plan.children[b]

        for g in reversed(inner):  # child segments come after their parents
            for b in reversed(plan.segments[g]):
                S = self.load_joint_rows(I4, b, "t", pre="", S=True, U=False)
                e(f"{I4}I_{b} = {self.row('RM', ('I', b), 't')}")
                e(f"{I4}p_{b} = {self.row('RV', ('p', b), 't')}")
                _emit_joint_forces(m, e, I4, b, self.act_dof)
                _emit_body_articulate(m, e, I4, b, kids(b), S)
                self.store_joint_rows(I4, b, "t", S, kin=False, art=True)
        _emit_body_articulate(m, e, I4, 0, kids(0), ())
        arm0 = [_f(m.armature[i]) for i in range(6)]
        e(f"{I4}D_0 = IA_0 + wp.spatial_matrix("
          f"{', '.join(arm0[r] if r == c else '0.0' for r in range(6) for c in range(6))})")  # fmt: skip
        e(f"{I4}acc_0 = solve6(D_0, -pA_0)")
        e(f"{I4}{self.row('RV', ('acc', 0), 't')} = acc_0")
        outs_q, outs_qd = _emit_free_root_update(m, e, I4)
        self.write_state(I4, 0, outs_q, outs_qd)

    def write_state(self, I: str, b: int, outs_q: Sequence[str], outs_qd: Sequence[str]) -> None:
        m, e = self.m, self.emit
        qs, ds = m.q_start[b], m.qd_start[b]
        e(f"{I}if s < num_substeps - 1:")
        for i, x in enumerate(outs_q):
            e(f"{I}{I4}q_buf[so, w * NQ + {qs + i}] = {x}")
        for i, x in enumerate(outs_qd):
            e(f"{I}{I4}qd_buf[so, w * ND + {ds + i}] = {x}")
        e(f"{I}else:")
        for i, x in enumerate(outs_q):
            e(f"{I}{I4}q_out[w * NQ + {qs + i}] = {x}")
        for i, x in enumerate(outs_qd):
            e(f"{I}{I4}qd_out[w * ND + {ds + i}] = {x}")

    def down_kernel(self, level: int) -> None:
        """Substep ``s`` of the segments of ``level`` (set ``t``), then their rows of ``s + 1`` (set ``tn``)."""
        m, e, plan = self.m, self.emit, self.plan
        self.header(f"down_level_{level}_kernel", first=False)
        I8, I12 = I4 * 2, I4 * 3
        e(f"{I4}i, w = wp.tid()")
        self.params(I4)
        for idx, g in enumerate(plan.levels[level - 1]):
            seg = plan.segments[g]
            P = m.parent[seg[0]]
            e(f"{I4}if i == {idx}:")
            self.act(I8, seg)
            self.read_dofs(I8, seg, "start")
            e(f"{I8}acc_{P} = {self.row('RV', ('acc', P), 't')}")
            for b in seg:
                S = self.load_joint_rows(I8, b, "t", pre="o", S=True, U=True)
                _emit_body_accel(m, e, I8, b, S, pre="o")
            if not plan.leaf[g]:
                e(f"{I8}{self.row('RV', ('acc', seg[-1]), 't')} = acc_{seg[-1]}")
            outs_q: list[str] = []
            outs_qd: list[str] = []
            for b in seg:
                bq, bqd = _emit_body_update(m, e, I8, b)
                outs_q += bq
                outs_qd += bqd
            e(f"{I8}if s < num_substeps - 1:")
            for b in seg:  # a body's coordinates and rates are contiguous
                qs, ds = m.q_start[b], m.qd_start[b]
                for i in range(self.k(b)):
                    e(f"{I12}q_buf[so, w * NQ + {qs + i}] = qn_{qs + i}")
                    e(f"{I12}qd_buf[so, w * ND + {ds + i}] = qdn_{ds + i}")
            self.read_dofs(I12, [0], "next")
            self.frames(I12, g, "tn")
            e(f"{I8}else:")
            for b in seg:
                qs, ds = m.q_start[b], m.qd_start[b]
                for i in range(self.k(b)):
                    e(f"{I12}q_out[w * NQ + {qs + i}] = qn_{qs + i}")
                    e(f"{I12}qd_out[w * ND + {ds + i}] = qdn_{ds + i}")


def generate_level_kernels_source(
    builder: newton.ModelBuilder, *, gear: Sequence[float], act_offset: int = 6, implicit: bool = True
) -> tuple[str, SegmentPlan, dict[str, int]]:
    """Warp source of one robot's level kernels (see the module docstring), its segment plan and
    the number of row slots per row array."""
    m = _Model(builder, gear, act_offset)
    m.implicit = bool(implicit)
    if not m.floating:
        raise NotImplementedError("solver='fused_levels' needs a FREE root (use solver='levels' or 'fused').")
    gen = _Gen(m)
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
    for k in range(1, len(gen.plan.levels) + 1):
        gen.first_kernel(k)
    gen.root_kernel()
    for k in range(1, len(gen.plan.levels) + 1):
        gen.down_kernel(k)
    _emit_contact_wrench_kernel(m, e)
    return "\n".join(gen.lines) + "\n", gen.plan, gen.slots.counts()


class FusedLevelSim(ArticulationSolver):
    """``num_envs`` copies of one FREE-rooted robot: generated kernels, a thread per segment and a
    launch per segment level (see the module docstring).

    The same :class:`~torchrl_shac.envs.articulation.ArticulationSolver` arguments and contract,
    and the fused solver's model (its states agree with :class:`~torchrl_shac.envs.fused.FusedArticulatedSim`
    to float32 rounding). Meant for CUDA graphs (the SHAC trainer's window graph): a control step
    is ``levels + substeps * (1 + levels)`` launches (Ant 33, Humanoid 146).

    Keyword Args:
        block_dim: CUDA threads per block (``None``: 8, as the level solver; ignored on the CPU).
        **kwargs: :class:`~torchrl_shac.envs.articulation.ArticulationSolver`'s.
    """

    options: tuple[str, ...] = ("block_dim",)
    name = "fused_levels"
    DEFAULT_BLOCK_DIM = 8

    def __init__(self, template: newton.ModelBuilder, *, block_dim: int | None = None, **kwargs) -> None:
        check_block_dim(block_dim)
        super().__init__(template, **kwargs)
        self.block_dim = block_dim
        self.source, self.plan, self.slot_counts = generate_level_kernels_source(
            template, gear=kwargs["gear"], act_offset=self.act_offset, implicit=self.implicit_contact
        )
        bd = None if self.device.is_cpu else (block_dim or self.DEFAULT_BLOCK_DIM)
        self._module = kernel_module(self.source, cpu=self.device.is_cpu, block_dim=bd)
        mod, nl = self._module, len(self.plan.levels)
        self._first = [getattr(mod, f"first_level_{k}_kernel") for k in range(1, nl + 1)]
        self._down = [getattr(mod, f"down_level_{k}_kernel") for k in range(1, nl + 1)]
        self._root = mod.root_kernel
        self._sets: tuple[wp.array, ...] | None = None

    @property
    def launches_per_step(self) -> int:
        """Kernel launches of one control step (forward)."""
        nl = len(self.plan.levels)
        return nl + self.substeps * (1 + nl)

    def _rows(self, sets: int) -> tuple[wp.array, ...]:
        """``RX, RV, RM, RF`` with ``sets`` sets each, uninitialised (every entry a launch reads is
        written first), with zeroed gradients."""
        n, c = self.num_envs, self.slot_counts
        shapes = [(wp.transform, (sets, c["RX"], n), 7), (wp.spatial_vector, (sets, c["RV"], n), 6),
                  (wp.spatial_matrix, (sets, c["RM"], n), 36), (wp.float32, (sets, c["RF"], n), 1)]  # fmt: skip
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
        counts = [len(level) for level in self.plan.levels]
        for kern, cnt in zip(self._first, counts, strict=True):
            wp.launch(kern, dim=(cnt, n), inputs=[joint_q, joint_qd, action, *ps, self.substeps, qb.shape[0],
                                                  self.dt, 0, 0, 0, *rows], device=dev, block_dim=bd)  # fmt: skip
        state = [joint_q, joint_qd, qb, qdb, joint_q_out, joint_qd_out, action, *ps]
        for s in range(self.substeps):
            t, tn = s % nsets, (s + 1) % nsets
            common = [*state, self.substeps, qb.shape[0], self.dt, s, t, tn, *rows]
            wp.launch(self._root, dim=n, inputs=common, device=dev, block_dim=bd)
            for kern, cnt in zip(self._down, counts, strict=True):
                wp.launch(kern, dim=(cnt, n), inputs=common, device=dev, block_dim=bd)

"""A fused, differentiable articulated-body solver: one Warp kernel per control step.

:class:`FusedArticulatedSim` steps ``num_envs`` copies of one tree (built with Newton's MJCF
importer; a FREE root like Ant's and Humanoid's, or a root jointed to the world like the planar
robots' x, z, pitch) with **one thread per world** and **one kernel launch per control step**
(all substeps in the kernel, forward and adjoint). Newton's generic Featherstone path launches
about seven kernels per substep, each one thread per articulation walking its bodies through
global memory, so at 64 worlds a control step is a long chain of latency-bound launches (871
env-steps/s forward+backward on an H100, see ``docs/benchmarks.md``). Here the robot's
topology, joint axes, masses, inertias and contact points are compile-time constants of a
kernel generated for that robot, so the whole substep runs in registers:

1. forward kinematics, body twists and the velocity-product accelerations (root to leaves);
2. dflex's penalty ground contact at every contact sphere (per-world ``ke, kd, kf, mu``);
3. the articulated-body algorithm (ABA, Featherstone 2008, ch. 7) in world-aligned coordinates
   with the origin at the root body's centre of mass, which solves ``(H + dt C) qdd = tau`` in
   ``O(bodies)`` without forming ``H``;
4. semi-implicit Euler, a FREE root integrated at its centre of mass like Newton's FREE joint.

The generalized coordinates are Newton's public ones (``joint_q``: root position, xyzw
quaternion, joint angles; ``joint_qd``: root COM velocity and angular velocity in the world
frame, joint rates), joint coordinates and axes follow Newton's ``jcalc`` (its D6 axis transport
functions are called directly), and the forces are those of :mod:`torchrl_shac.envs.articulation`:
the two solvers integrate the same model (with one substep per control step and no root
armature they agree to float32 rounding, ``tests/test_fused_solver.py``). Differences:

* the articulated inertia is refreshed at every substep (the Newton path forms ``H`` once per
  control step, dflex's mass-matrix caching);
* the FREE root's armature (DiffRL's Ant puts 0.05 on every dof, root included) is added in
  twist coordinates at the root's COM. Newton and dflex add it in their root coordinates, twists
  at the world origin, where a diagonal armature ``a`` becomes an extra rotational inertia of
  about ``a |x|^2`` at a distance ``|x|`` from the origin: 20 kg m^2 on a 2.2 kg m^2 torso once the
  Ant has walked 20 m. Here the dynamics do not depend on where the robot is;
* the same (not a difference): with ``implicit_contact`` the stiff velocity terms (contact
  dampers while approaching, sticking friction, joint damping) enter the solve backward-Euler as
  in the Newton path; a contact term ``c d d^T`` at a point becomes the rank-one spatial inertia
  ``dt c w w^T`` (``w`` the unit force ``d`` at the point) of its body, so ABA solves the same
  linear system.

Differentiation: substep ``s`` starts from the control step's input (``s = 0``) or from
``q_buf[s - 1]`` and writes ``q_buf[s]`` (the last one writes the output instead); while
recording every slot is written once, so Warp's adjoint (which replays each iteration of the
substep loop backwards) is exact. Without recording the buffer has two slots (ping-pong).
Gradients flow to the action, the incoming state and the per-world parameters
(``action_strength``, ``contact_ke``, ``contact_kd``, ``contact_kf``, ``contact_mu``); the
robot's constants are baked in and receive none.

The generated source is written once per robot and setting under
``$TORCHRL_SHAC_CACHE/kernels`` (default ``~/.cache/torchrl_shac/kernels``); Warp caches its binaries
as usual.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
from collections.abc import Sequence

import newton
import torch
import warp as wp

from torchrl_shac._validation import is_int
from torchrl_shac.envs._bridge import warp_view
from torchrl_shac.envs.articulation import ArticulationSolver
from torchrl_shac.envs.codegen import (
    RobotModel,
    emit_body_accel,
    emit_body_articulate,
    emit_body_update,
    emit_contact_wrench_kernel,
    emit_free_root_update,
    emit_joint_forces,
    emit_kinematics,
    lit_f,
    lit_vec3,
)

__all__ = ["FusedArticulatedSim", "generate_kernel_source"]

GENERATOR_VERSION = 5


# ---------------------------------------------------------------------------------------------
# spatial algebra (Newton's ordering: linear on top, angular below; world-aligned axes)


@wp.func
def crm(a: wp.spatial_vector, b: wp.spatial_vector):
    """Motion cross product ``a x b`` of two twists."""
    va = wp.spatial_top(a)
    wa = wp.spatial_bottom(a)
    vb = wp.spatial_top(b)
    wb = wp.spatial_bottom(b)
    return wp.spatial_vector(wp.cross(wa, vb) + wp.cross(va, wb), wp.cross(wa, wb))


@wp.func
def crf(a: wp.spatial_vector, f: wp.spatial_vector):
    """Force cross product ``a x* f`` of a twist and a wrench (force on top, moment below)."""
    va = wp.spatial_top(a)
    wa = wp.spatial_bottom(a)
    fl = wp.spatial_top(f)
    fm = wp.spatial_bottom(f)
    return wp.spatial_vector(wp.cross(wa, fl), wp.cross(wa, fm) + wp.cross(va, fl))


@wp.func
def spatial_inertia_at(m: float, c: wp.vec3, I_com: wp.mat33):
    """Spatial inertia about the origin of a body of mass ``m`` with COM ``c`` and rotational
    inertia ``I_com`` about the COM (world axes): ``(v, w) -> (m (v + w x c), I w + c x f)``."""
    C = wp.skew(c)
    tr = -m * C
    bl = m * C
    br = I_com - m * (C @ C)
    # fmt: off
    return wp.spatial_matrix(
        m, 0.0, 0.0, tr[0, 0], tr[0, 1], tr[0, 2],
        0.0, m, 0.0, tr[1, 0], tr[1, 1], tr[1, 2],
        0.0, 0.0, m, tr[2, 0], tr[2, 1], tr[2, 2],
        bl[0, 0], bl[0, 1], bl[0, 2], br[0, 0], br[0, 1], br[0, 2],
        bl[1, 0], bl[1, 1], bl[1, 2], br[1, 0], br[1, 1], br[1, 2],
        bl[2, 0], bl[2, 1], bl[2, 2], br[2, 0], br[2, 1], br[2, 2],
    )
    # fmt: on


@wp.func
def _block(M: wp.spatial_matrix, r: int, c: int):
    return wp.mat33(
        M[r, c], M[r, c + 1], M[r, c + 2],
        M[r + 1, c], M[r + 1, c + 1], M[r + 1, c + 2],
        M[r + 2, c], M[r + 2, c + 1], M[r + 2, c + 2],
    )  # fmt: skip


@wp.func
def solve6(M: wp.spatial_matrix, b: wp.spatial_vector):
    """``M^-1 b`` for a symmetric positive definite 6x6 ``M`` (block elimination)."""
    A = _block(M, 0, 0)
    B = _block(M, 0, 3)
    C = _block(M, 3, 0)
    D = _block(M, 3, 3)
    Ai = wp.inverse(A)
    b1 = wp.spatial_top(b)
    b2 = wp.spatial_bottom(b)
    S = D - C @ Ai @ B
    x2 = wp.inverse(S) @ (b2 - C @ (Ai @ b1))
    x1 = Ai @ (b1 - B @ x2)
    return wp.spatial_vector(x1, x2)


@wp.func
def ground_contact(
    X: wp.transform,
    point: wp.vec3,
    radius: float,
    origin: wp.vec3,
    v: wp.spatial_vector,
    abar: wp.spatial_vector,
    ke: float,
    kd: float,
    kf: float,
    mu: float,
    dt_implicit: float,
):
    """dflex's penalty contact of one sphere with the plane ``z = 0``.

    Returns ``(f, c, r)``: the contact wrench about the origin (plus, when ``dt_implicit > 0``,
    ``dt K abar``, see the module docstring), the implicit coefficients ``c = dt (kf_x, kf_y, kd)``
    of the terms that are active (zero otherwise) and the point ``r`` relative to the origin, from
    which :func:`contact_inertia_blocks` forms ``dt K``. ``v`` is the body's twist, ``abar`` its
    acceleration at ``qdd = 0``.
    """
    p = wp.transform_point(X, point) - wp.vec3(0.0, 0.0, radius)
    f_out = wp.spatial_vector()
    c = wp.vec3()
    r = p - origin
    if p[2] < 0.0:
        vp = wp.spatial_top(v) + wp.cross(wp.spatial_bottom(v), r)
        fn = p[2] * ke
        fd = wp.min(vp[2], 0.0) * kd
        lower = mu * (fn + fd)
        upper = -lower
        ftx_raw = kf * vp[0]
        fty_raw = kf * vp[1]
        f = wp.vec3(-wp.clamp(ftx_raw, lower, upper), -wp.clamp(fty_raw, lower, upper), -(fn + fd))
        if dt_implicit > 0.0:
            # typed locals: Warp reassigns them in the branches below
            cx = float(0.0)  # noqa: UP018
            cy = float(0.0)  # noqa: UP018
            cz = float(0.0)  # noqa: UP018
            if ftx_raw > lower and ftx_raw < upper:
                cx = dt_implicit * kf
            if fty_raw > lower and fty_raw < upper:
                cy = dt_implicit * kf
            if vp[2] < 0.0:
                cz = dt_implicit * kd
            c = wp.vec3(cx, cy, cz)
            # dt K abar = sum_d c_d w_d (w_d . abar) with w_d = (d, r x d): the point's acceleration
            a_p = wp.spatial_top(abar) + wp.cross(wp.spatial_bottom(abar), r)
            f = f + wp.cw_mul(c, a_p)
        f_out = wp.spatial_vector(f, wp.cross(r, f))
    return f_out, c, r


@wp.func
def contact_inertia_blocks(c: wp.vec3, r: wp.vec3):
    """Blocks of one point's implicit term ``dt K = sum_d c_d w_d w_d^T`` (``w_d = (d, r x d)``):
    ``K = [[diag(c), -B], [-B^T, D]]`` with ``B = diag(c) [r]x`` and ``D = -[r]x B``."""
    R = wp.skew(r)
    B = wp.diag(c) @ R
    return B, -(R @ B)


@wp.func
def spatial_from_blocks(c: wp.vec3, B: wp.mat33, D: wp.mat33):
    """``[[diag(c), -B], [-B^T, D]]`` as a spatial matrix (summed contact terms of a body)."""
    # fmt: off
    return wp.spatial_matrix(
        c[0], 0.0, 0.0, -B[0, 0], -B[0, 1], -B[0, 2],
        0.0, c[1], 0.0, -B[1, 0], -B[1, 1], -B[1, 2],
        0.0, 0.0, c[2], -B[2, 0], -B[2, 1], -B[2, 2],
        -B[0, 0], -B[1, 0], -B[2, 0], D[0, 0], D[0, 1], D[0, 2],
        -B[0, 1], -B[1, 1], -B[2, 1], D[1, 0], D[1, 1], D[1, 2],
        -B[0, 2], -B[1, 2], -B[2, 2], D[2, 0], D[2, 1], D[2, 2],
    )
    # fmt: on


@wp.func
def joint_passive_force(
    q: float,
    qd: float,
    lower: float,
    upper: float,
    limit_ke: float,
    limit_kd: float,
    damping: float,
    stiffness: float,
    rest: float,
):
    """Newton's ``joint_force`` without drive targets: limit spring/damper, damping, stiffness."""
    f = -damping * qd + stiffness * (rest - q)
    if q < lower:
        f += limit_ke * (lower - q) - limit_kd * qd
    elif q > upper:
        f += limit_ke * (upper - q) - limit_kd * qd
    return f


@wp.func
def read_state(x_in: wp.array(dtype=wp.float32), x_buf: wp.array2d(dtype=wp.float32), s: int, slot: int, i: int):
    """Entry ``i`` of the state a substep ``s`` starts from: the control step's input at ``s = 0``,
    else what substep ``s - 1`` wrote to ``x_buf[slot]``."""
    if s == 0:
        return x_in[i]
    return x_buf[slot, i]


def generate_kernel_source(
    builder: newton.ModelBuilder, *, gear: Sequence[float], act_offset: int = 6, implicit: bool = True
) -> str:
    """Warp source of the fused control-step kernel for one robot (see the module docstring)."""
    m = RobotModel(builder, gear, act_offset)
    m.implicit = bool(implicit)
    nb, nq, nd = m.nb, m.nq, m.nd
    na = len(m.gear)
    L: list[str] = []
    emit = L.append
    I4 = "    "
    I8 = I4 * 2

    emit("import warp as wp")
    emit("from torchrl_shac.envs.fused import (")
    emit("    crm, crf, spatial_inertia_at, solve6, ground_contact, contact_inertia_blocks, spatial_from_blocks,")
    emit("    joint_passive_force, read_state,")
    emit(")")
    emit("from newton._src.sim.articulation import (")
    emit("    transform_2d_rotational_axes, compute_2d_rotational_dofs,")
    emit("    transform_3d_rotational_axes, compute_3d_rotational_dofs,")
    emit(")")
    emit("")
    emit(f"NQ = {nq}")
    emit(f"ND = {nd}")
    emit(f"NA = {na}")
    emit(f"NB = {nb}")
    emit("")
    emit("")
    emit("@wp.kernel")
    emit("def control_step_kernel(")
    emit("    q_in: wp.array(dtype=wp.float32),")
    emit("    qd_in: wp.array(dtype=wp.float32),")
    emit("    q_buf: wp.array2d(dtype=wp.float32),")
    emit("    qd_buf: wp.array2d(dtype=wp.float32),")
    emit("    action: wp.array(dtype=wp.float32),")
    emit("    action_strength: wp.array(dtype=wp.float32),")
    emit("    contact_ke: wp.array(dtype=wp.float32),")
    emit("    contact_kd: wp.array(dtype=wp.float32),")
    emit("    contact_kf: wp.array(dtype=wp.float32),")
    emit("    contact_mu: wp.array(dtype=wp.float32),")
    emit("    num_substeps: int,")
    emit("    num_slots: int,")
    emit("    dt: float,")
    emit("    q_out: wp.array(dtype=wp.float32),")
    emit("    qd_out: wp.array(dtype=wp.float32),")
    emit("):")
    emit(f"{I4}w = wp.tid()")
    emit(f"{I4}ke = contact_ke[w]")
    emit(f"{I4}kd = contact_kd[w]")
    emit(f"{I4}kf = contact_kf[w]")
    emit(f"{I4}mu = contact_mu[w]")
    emit(f"{I4}strength = action_strength[w]")
    emit(f"{I4}dt_imp = dt" if implicit else f"{I4}dt_imp = 0.0")
    # actuation (constant over the control step)
    act_dof = {}
    for k in range(na):
        emit(f"{I4}tau_act_{k} = action[w * NA + {k}] * ({lit_f(m.gear[k])} * strength)")
        act_dof[m.act_offset + k] = f"tau_act_{k}"
    emit(f"{I4}g = {lit_vec3(m.gravity)}")
    emit(f"{I4}for s in range(num_substeps):")
    emit(f"{I8}si = (s + num_slots - 1) % num_slots")
    emit(f"{I8}so = s % num_slots")
    for i in range(nq):
        emit(f"{I8}q_{i} = read_state(q_in, q_buf, s, si, w * NQ + {i})")
    for i in range(nd):
        emit(f"{I8}qd_{i} = read_state(qd_in, qd_buf, s, si, w * ND + {i})")

    S_names = emit_kinematics(m, emit, I8, dynamics=True)

    jointed = [b for b in range(nb) if m.kind[b][0] != "free"]  # bodies whose joint ABA eliminates
    # ---- joint forces
    emit(f"{I8}# generalized forces of the joints")
    for b in jointed:
        emit_joint_forces(m, emit, I8, b, act_dof)

    # ---- pass 2: articulated inertias, leaves to root
    children = {b: [c for c in range(1, nb) if m.parent[c] == b] for b in range(nb)}
    emit(f"{I8}# articulated-body inertias, leaves to root")
    for b in range(nb - 1, -1, -1):
        emit_body_articulate(m, emit, I8, b, children[b], S_names.get(b, ()))

    # ---- pass 3: accelerations, root to leaves
    emit(f"{I8}# accelerations, root to leaves")
    if m.floating:
        arm0 = [lit_f(m.armature[i]) for i in range(6)]
        emit(f"{I8}D_0 = IA_0 + wp.spatial_matrix("
             f"{', '.join(arm0[r] if r == c else '0.0' for r in range(6) for c in range(6))})")  # fmt: skip
        emit(f"{I8}acc_0 = solve6(D_0, -pA_0)")
    for b in jointed:
        emit_body_accel(m, emit, I8, b, S_names[b])

    # ---- integration
    outs_q: list[str] = []
    outs_qd: list[str] = []
    if m.floating:
        outs_q, outs_qd = emit_free_root_update(m, emit, I8)
    else:
        emit(f"{I8}# semi-implicit Euler")
    for b in jointed:
        bq, bqd = emit_body_update(m, emit, I8, b)
        outs_q += bq
        outs_qd += bqd
    assert len(outs_q) == nq and len(outs_qd) == nd
    emit(f"{I8}if s < num_substeps - 1:")
    for i, e in enumerate(outs_q):
        emit(f"{I8}{I4}q_buf[so, w * NQ + {i}] = {e}")
    for i, e in enumerate(outs_qd):
        emit(f"{I8}{I4}qd_buf[so, w * ND + {i}] = {e}")
    emit(f"{I8}else:")
    for i, e in enumerate(outs_q):
        emit(f"{I8}{I4}q_out[w * NQ + {i}] = {e}")
    for i, e in enumerate(outs_qd):
        emit(f"{I8}{I4}qd_out[w * ND + {i}] = {e}")
    emit_contact_wrench_kernel(m, emit)
    return "\n".join(L) + "\n"


def _cache_dir() -> str:
    d = os.environ.get("TORCHRL_SHAC_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "torchrl_shac")
    d = os.path.join(d, "kernels")
    os.makedirs(d, exist_ok=True)
    return d


#: CPU builds: LLVM's default inlining at -O1 compiles the Ant kernel in ~13 s instead of ~33 s
#: (Warp's default -O2 with raised inlining thresholds) and runs it at about the same speed
CPU_MODULE_OPTIONS = {"optimization_level": 1, "cpu_compiler_flags": "-march=native"}
#: CUDA builds: NVRTC at -O2 instead of Warp's -O3. Compiling the Ant module to an sm_90 cubin
#: (``wp.compile_aot_module``, 2-core CPU) took 42 s at -O2 and 172 s at -O3; the Humanoid 130 s
#: at -O2, and more than 200 s at -O3 on the H100 host (it never finished its first step there)
CUDA_MODULE_OPTIONS = {"optimization_level": 2}


def _load_generated(source: str, tag: str, options: dict):
    """Import the generated ``source`` (with Warp module ``options``) as a module, writing it to
    the cache directory once."""
    source = source.replace("import warp as wp\n", f"import warp as wp\nwp.set_module_options({options!r})\n", 1)
    digest = hashlib.sha1(f"{GENERATOR_VERSION}\n{source}".encode()).hexdigest()[:16]
    name = f"torchrl_shac_fused_{tag}_{digest}"
    if name in sys.modules:
        return sys.modules[name]
    path = os.path.join(_cache_dir(), name + ".py")
    if not os.path.exists(path):
        tmp = f"{path}.{os.getpid()}.tmp"
        with open(tmp, "w") as f:
            f.write(source)
        os.replace(tmp, path)
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        sys.modules.pop(name, None)  # no half-built module for a later call to find
        raise
    return module


def kernel_module(source: str, *, cpu: bool, block_dim: int | None = None, fast_math: bool = False):
    """The Python module (a Warp module) of a generated source, for CPU or for CUDA builds
    (``block_dim``: CUDA threads per block, Warp's default 256 when ``None``; ``fast_math``:
    NVRTC's ``--use_fast_math``; a module is compiled per combination; both are ignored for the CPU).

    ``benchmarks/precompile_cuda.py`` uses it to compile the CUDA module ahead of time into a
    Warp kernel cache that a GPU machine can then load without compiling.
    """
    head = source.split("\n", 20)
    nb = next(int(x.split("=")[1]) for x in head if x.startswith("NB = "))
    nd = next(int(x.split("=")[1]) for x in head if x.startswith("ND = "))
    tag = f"{nb}b{nd}d_{'cpu' if cpu else 'cuda'}"
    options = dict(CPU_MODULE_OPTIONS if cpu else CUDA_MODULE_OPTIONS)
    if block_dim is not None and not cpu:
        options["block_dim"] = int(block_dim)
        tag += f"_b{int(block_dim)}"
    if fast_math and not cpu:
        options["fast_math"] = True
        tag += "_fm"
    return _load_generated(source, tag, options)


def check_fast_math(fast_math: bool) -> None:
    """The ``fast_math`` option of the generated solvers (fused, fused_levels): ``True`` or ``False``."""
    if not isinstance(fast_math, bool):
        raise ValueError(f"fast_math must be True or False, got {fast_math!r}.")


def check_block_dim(block_dim: int | None) -> None:
    """The ``block_dim`` option of the one-thread-per-world solvers (fused, table): ``None`` or
    an int in ``[1, 1024]``."""
    if block_dim is not None and (not is_int(block_dim) or not 1 <= block_dim <= 1024):
        raise ValueError(f"block_dim must be None or an int in [1, 1024], got {block_dim!r}.")


def substep_buffers(sim: ArticulationSolver, record: bool) -> tuple[wp.array, wp.array]:
    """The substep states between a control step's input and output, as the control-step kernels
    read them (:func:`read_state`): ``substeps - 1`` fresh slots (with zeroed gradients) while
    recording, so that the tape's backward is exact, else two slots reused (ping-pong; kept on
    ``sim``)."""
    n = sim.num_envs
    if record:
        slots = max(sim.substeps - 1, 1)
        nq, nd = slots * n * sim.coords_per_world, slots * n * sim.dofs_per_world
        dev = wp.device_to_torch(sim.device)
        data = torch.empty(nq + nd, dtype=torch.float32, device=dev)
        grad = torch.zeros(nq + nd, dtype=torch.float32, device=dev)
        return (warp_view(data[:nq].view(slots, -1), grad[:nq].view(slots, -1)),
                warp_view(data[nq:].view(slots, -1), grad[nq:].view(slots, -1)))  # fmt: skip
    pair = getattr(sim, "_ping_pong", None)
    if pair is None:
        pair = sim._ping_pong = (wp.zeros((2, n * sim.coords_per_world), dtype=wp.float32, device=sim.device),
                                 wp.zeros((2, n * sim.dofs_per_world), dtype=wp.float32, device=sim.device))
    return pair


def generated_contact_wrenches(
    sim: ArticulationSolver, module, joint_q: wp.array, joint_qd: wp.array, params: dict[str, wp.array]
) -> wp.array:
    """``sim.contact_wrenches`` of a solver whose generated ``module`` has the ``contact_wrench_kernel``
    of :func:`generate_kernel_source` (one thread per world)."""
    f = wp.zeros(sim.num_envs * sim.bodies_per_world, dtype=wp.spatial_vector, device=sim.device)
    wp.launch(
        module.contact_wrench_kernel,
        dim=sim.num_envs,
        inputs=[joint_q, joint_qd, params["contact_ke"], params["contact_kd"], params["contact_kf"],
                params["contact_mu"]],
        outputs=[f],
        device=sim.device,
    )  # fmt: skip
    return f


class FusedArticulatedSim(ArticulationSolver):
    """``num_envs`` copies of one robot, one fused Warp kernel per control step.

    The drop-in alternative to :class:`~torchrl_shac.envs.articulation.ArticulatedSim` (the
    same :class:`~torchrl_shac.envs.articulation.ArticulationSolver` arguments and contract); see
    the module docstring for the method and how it differs.

    Keyword Args:
        block_dim: CUDA threads per block of the control-step kernel (``None``: Warp's 256; ignored
            on the CPU). With one thread per world and few worlds, smaller blocks spread the
            worlds over more streaming multiprocessors, each with its own L1 cache for the
            kernel's large per-thread stack (measure with ``benchmarks/env_throughput.py
            --block-dims``). Each value compiles its own CUDA module.
        fast_math: compile the CUDA kernel with NVRTC's ``--use_fast_math`` (approximate division,
            square root and transcendentals, flush-to-zero; ignored on the CPU). The kernel is one
            thread's long dependent chain per world, so these instructions' latency is much of its
            time; the results differ from the default build by float32 approximation error
            (measure with ``benchmarks/env_throughput.py --fast-math``). Off by default.
        **kwargs: :class:`~torchrl_shac.envs.articulation.ArticulationSolver`'s.
    """

    #: keyword arguments beyond :class:`~torchrl_shac.envs.articulation.ArticulationSolver`'s (the
    #: envs' ``solver_options``)
    options: tuple[str, ...] = ("block_dim", "fast_math")

    def __init__(self, template: newton.ModelBuilder, *, block_dim: int | None = None, fast_math: bool = False,
                 **kwargs) -> None:
        check_block_dim(block_dim)
        check_fast_math(fast_math)
        super().__init__(template, **kwargs)
        self.block_dim = block_dim
        self.fast_math = fast_math
        gear, act_offset = kwargs["gear"], self.act_offset
        self.source = generate_kernel_source(template, gear=gear, act_offset=act_offset, implicit=self.implicit_contact)
        self._module = kernel_module(self.source, cpu=self.device.is_cpu, block_dim=block_dim, fast_math=fast_math)
        self._kernel = self._module.control_step_kernel

    def contact_wrenches(self, joint_q: wp.array, joint_qd: wp.array, params: dict[str, wp.array]) -> wp.array:
        """Ground-contact wrenches ``[num_envs * bodies]`` (force, torque about the body COM;
        world frame) of a state: the forces of the next substep. Forward only (diagnostics)."""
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
        """One control step: ``(joint_q, joint_qd) -> (joint_q_out, joint_qd_out)`` (flat arrays,
        world-major, Newton's public convention), one kernel launch. With ``record`` (under a
        ``wp.Tape``) the substep states go to fresh buffers so that the tape's backward pass is
        exact."""
        qb, qdb = substep_buffers(self, record)
        wp.launch(
            self._kernel,
            dim=self.num_envs,
            inputs=[joint_q, joint_qd, qb, qdb, action, params["action_strength"], params["contact_ke"],
                    params["contact_kd"], params["contact_kf"], params["contact_mu"], self.substeps, qb.shape[0],
                    self.dt],
            outputs=[joint_q_out, joint_qd_out],
            device=self.device,
        )  # fmt: skip

"""CUDA tests (skipped without a GPU): the env, its gradients and a trainer epoch on the device."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import check_env_specs, step_mdp

from torchrl_shac.envs import list_envs, make_env

pytestmark = [pytest.mark.gpu, pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")]


def _reward_and_action_gradient(env, start):
    """The summed reward of 4 steps from ``start`` (the first action 0.3, then zeros) and its gradient
    w.r.t. the first action, both on the CPU."""
    td = start.clone().to(env.device)
    a = torch.full((env.num_envs, env.action_dim), 0.3, device=env.device, requires_grad=True)
    total = 0.0
    for t in range(4):
        td["action"] = a if t == 0 else torch.zeros_like(a)
        td = env.step(td)
        total = total + td["next", "reward"].sum()
        td = step_mdp(td)
    (g,) = torch.autograd.grad(total, a)
    return total.detach().cpu(), g.cpu()


#: (env, solver): the same solver on both devices (the robots' default differs: table on the CPU, fused on CUDA)
_DEVICE_CASES = [("cartpole_swingup", None)] + [
    (n, s) for n in ("ant", "humanoid") for s in ("fused", "table", "levels", "fused_levels")
]


@pytest.mark.parametrize("name, solver", [c for c in _DEVICE_CASES if c[0] in list_envs()])
def test_cuda_matches_cpu_forward_and_gradient(name, solver):
    kw = {} if solver is None else {"solver": solver}
    # the same start state on both devices (CPU and CUDA generators draw different numbers)
    start = make_env(name, num_envs=4, device="cpu", seed=0, **kw).reset()
    r_cpu, g_cpu = _reward_and_action_gradient(make_env(name, num_envs=4, device="cpu", seed=0, **kw), start)
    r_gpu, g_gpu = _reward_and_action_gradient(make_env(name, num_envs=4, device="cuda:0", seed=0, **kw), start)
    torch.testing.assert_close(r_gpu, r_cpu, rtol=1e-3, atol=1e-3)
    torch.testing.assert_close(g_gpu, g_cpu, rtol=2e-2, atol=1e-3 * g_cpu.abs().max().item() + 1e-5)


def _variant_and_default(name, solver="fused", base=None, **solver_options):
    """``_reward_and_action_gradient`` of a ``solver`` build with ``base`` and ``solver_options``
    and of the build with ``base`` alone, from the same start: ``(reward, gradient, default reward,
    default gradient)``."""
    base = base or {}
    start = make_env(name, num_envs=4, device="cpu", seed=0).reset()
    env_variant = make_env(name, num_envs=4, device="cuda:0", seed=0, solver=solver,
                           solver_options={**base, **solver_options})
    env_default = make_env(name, num_envs=4, device="cuda:0", seed=0, solver=solver, solver_options=base)
    assert env_variant.sim._module is not env_default.sim._module  # a module of its own
    return *_reward_and_action_gradient(env_variant, start), *_reward_and_action_gradient(env_default, start)


@pytest.mark.parametrize("name", ["ant", "humanoid"])
def test_fast_math_kernel_matches_the_default_kernel(name):
    # solver_options={"fast_math": True}: approximate division, sqrt and transcendentals in the fused
    # kernel; over a few steps the reward and its gradient stay within float32 approximation error
    r_fm, g_fm, r, g = _variant_and_default(name, fast_math=True)
    torch.testing.assert_close(r_fm, r, rtol=1e-3, atol=1e-3)
    torch.testing.assert_close(g_fm, g, rtol=2e-2, atol=1e-3 * g.abs().max().item() + 1e-5)


@pytest.mark.parametrize("down", ["levels", "leaves"])
def test_fused_levels_fast_math_matches_the_default_build(down):
    # the generated level kernels with --use_fast_math, the Humanoid (whose epoch it is meant to
    # shorten): the same tolerance as the fused kernel's fast-math build
    r_fm, g_fm, r, g = _variant_and_default("humanoid", "fused_levels", {"down": down}, fast_math=True)
    torch.testing.assert_close(r_fm, r, rtol=1e-3, atol=1e-3)
    torch.testing.assert_close(g_fm, g, rtol=2e-2, atol=1e-3 * g.abs().max().item() + 1e-5)


@pytest.mark.parametrize(("name", "block_dim"), [("ant", 16), ("humanoid", 8)])
def test_block_dim_does_not_change_the_results(name, block_dim):
    # solver_options={"block_dim": B}: one thread per world either way, only how the worlds are grouped
    # into blocks (and so spread over the SMs) changes; the generated source differs only in the block
    # size, so rewards and gradients must be bit-identical (then a run may resume with another size)
    r_b, g_b, r, g = _variant_and_default(name, block_dim=block_dim)
    assert torch.equal(r_b, r) and torch.equal(g_b, g)


def test_levels_block_dim_does_not_change_the_results():
    # the level solver's default 8 threads per block against Warp's 256: a thread's work is the same,
    # only the grouping of a launch's threads into blocks changes, so the forward pass is bit-identical.
    # The gradient is not: in Warp's adjoint every read of a row shared between threads (a parent's
    # motion read by each child segment) is an atomic add into the row's adjoint, whose order follows
    # the thread schedule, so the two agree to float32 rounding (H100, session 27: 1.5e-8 of 0.18)
    start = make_env("ant", num_envs=4, device="cpu", seed=0).reset()
    runs = [_reward_and_action_gradient(make_env("ant", num_envs=4, device="cuda:0", seed=0, solver="levels",
                                                 solver_options=options), start)
            for options in ({}, {"block_dim": 256})]  # fmt: skip
    assert torch.equal(runs[0][0], runs[1][0])
    g, g_256 = runs[0][1], runs[1][1]
    torch.testing.assert_close(g_256, g, rtol=1e-5, atol=1e-6 * g.abs().max().item())


@pytest.mark.parametrize("name", ["ant", "humanoid"])
def test_levels_segments_match_a_thread_per_body(name):
    # a thread per segment (the default) does each body's arithmetic of a thread per body, in one thread
    start = make_env(name, num_envs=4, device="cpu", seed=0).reset()
    runs = [_reward_and_action_gradient(make_env(name, num_envs=4, device="cuda:0", seed=0, solver="levels",
                                                 solver_options={"segments": s}), start)
            for s in (True, False)]  # fmt: skip
    torch.testing.assert_close(runs[0][0], runs[1][0], rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(runs[0][1], runs[1][1], rtol=1e-4, atol=1e-5 * runs[1][1].abs().max().item())


@pytest.mark.parametrize("solver", ["table", "levels", "fused_levels", "fused_levels-leaves"])
@pytest.mark.parametrize("name", ["ant", "humanoid"])
def test_table_and_levels_solvers_match_the_fused_solver_on_cuda(name, solver):
    # the same model in one table-driven kernel, or a launch per tree level, or the fused solver's code
    # per segment level, or with one down launch per substep ("-leaves"; tests/test_table_solver.py,
    # tests/test_levels_solver.py, tests/test_fused_levels.py on the CPU): on the card too
    solver, _, down = solver.partition("-")
    kw = {"solver_options": {"down": down}} if down else {}
    start = make_env(name, num_envs=4, device="cpu", seed=0).reset()
    r_t, g_t = _reward_and_action_gradient(make_env(name, num_envs=4, device="cuda:0", seed=0, solver=solver, **kw),
                                           start)
    r_f, g_f = _reward_and_action_gradient(make_env(name, num_envs=4, device="cuda:0", seed=0), start)
    torch.testing.assert_close(r_t, r_f, rtol=1e-3, atol=1e-3)
    torch.testing.assert_close(g_t, g_f, rtol=2e-2, atol=1e-3 * g_f.abs().max().item() + 1e-5)


@pytest.mark.parametrize("name", [n for n in ["cartpole_swingup", "ant", "humanoid"] if n in list_envs()])
def test_cuda_specs(name):
    check_env_specs(make_env(name, num_envs=8, device="cuda:0", seed=0))


def test_cuda_trainer_epoch(tmp_path):
    from torchrl_shac.trainers import SHACConfig, SHACTrainer

    cfg = SHACConfig.for_env("cartpole_swingup", num_envs=16, horizon=8, epochs=2, eval_envs=4,
                             critic_minibatches=2, device="cuda:0", optimizer="asam", logger="none",
                             progress_bar=False, out_dir=str(tmp_path), eval_interval=0)
    summary = SHACTrainer(cfg).train()
    assert summary["epochs"] == 2 and summary["device"] == "cuda:0"


def test_cuda_trainer_runs_the_ant_on_the_generated_level_kernels(tmp_path):
    """With the window replayed from a CUDA graph, the Ant trains and evaluates on the generated level
    kernels (``GRAPH_WINDOW_SOLVERS``), and the summary says so."""
    from torchrl_shac.trainers import SHACConfig, SHACTrainer

    cfg = SHACConfig.for_env("ant", num_envs=8, horizon=4, epochs=3, eval_envs=2, critic_minibatches=2,
                             device="cuda:0", logger="none", progress_bar=False, out_dir=str(tmp_path),
                             eval_interval=0, env_kwargs={"episode_length": 16})
    trainer = SHACTrainer(cfg)
    assert trainer.env.base_env.solver == "fused_levels" and trainer.eval_env.base_env.solver == "fused_levels"
    summary = trainer.train()
    assert summary["solver"] == "fused_levels" and summary["epochs"] == 3
    assert trainer.window._graph is not None, trainer.window.capture_error


def _window_parts(name: str):
    from test_actor_window import _parts

    # short episodes and early termination: worlds reset inside every window; "ant-levels": solver="levels"
    # (the part after the first "-" names the solver)
    name, _, solver = name.partition("-")
    kw = {"solver": solver} if solver else {}
    return _parts(name, num_envs=64, episode_length=12, device="cuda:0", hidden=(64, 64), **kw)


def _eager_then_rewind(eager, start, actor, dev, gen):
    """The eager window from ``start``, its gradients, and the random state and ``.grad`` put back
    as they were, so that the window under test starts from the same point."""
    from torchrl_shac.trainers.checkpoint import rng_state, set_rng_state

    state = rng_state(dev, gen)
    for p in actor.parameters():
        p.grad = None
    ref, ref_loss, ref_last = eager(start)
    ref_grads = [p.grad.clone() for p in actor.parameters()]
    set_rng_state(state, dev, gen)
    for p in actor.parameters():
        p.grad = None
    return ref, ref_loss, ref_last, ref_grads


_WINDOW_CASES = [n for n in ("cartpole_swingup", "ant", "ant-levels", "ant-fused_levels", "humanoid-fused_levels")
                 if n.split("-")[0] in list_envs()]


@pytest.mark.parametrize("name", _WINDOW_CASES)
def test_captured_window_replays_the_eager_window(name):
    """The window replayed from a CUDA graph (resets inside it, exploration noise, backward) equals the
    eager window from the same start and random state, and restoring the random state replays the
    same noise (what SHAC-ASAM's second pass needs)."""
    from torchrl_shac.trainers.actor_window import ActorWindow

    env, actor, loss = _window_parts(name)
    gen = env.base_env._generator
    dev = torch.device("cuda:0")
    eager = ActorWindow(env, actor, loss, horizon=16)
    graphed = ActorWindow(env, actor, loss, horizon=16, cuda_graph=True)
    start = env.reset()
    for _ in range(3):  # warm-up, capture, replay
        ref, ref_loss, ref_last, ref_grads = _eager_then_rewind(eager, start, actor, dev, gen)
        out, out_loss, out_last = graphed(start)
        torch.cuda.synchronize()
        assert graphed.capture_error is None, graphed.capture_error
        assert bool(ref["next", "done"].any())
        torch.testing.assert_close(out["next", "reward"], ref["next", "reward"])
        torch.testing.assert_close(out["action"], ref["action"])
        torch.testing.assert_close(out_last["observation"], ref_last["observation"])
        torch.testing.assert_close(out_loss, ref_loss)
        for p, g in zip(actor.parameters(), ref_grads, strict=True):
            torch.testing.assert_close(p.grad, g, rtol=1e-4, atol=1e-6)
        start = ref_last
    assert graphed._graph is not None, f"the window was not captured:\n{graphed.capture_error}"


@pytest.mark.parametrize("optimizer", ["adam", "asam"])
def test_trainer_with_the_captured_window_matches_the_eager_trainer(tmp_path, optimizer):
    from torchrl_shac.trainers import SHACConfig, SHACTrainer

    def run(graph: bool):
        cfg = SHACConfig.for_env("cartpole_swingup", num_envs=16, horizon=8, epochs=5, eval_envs=4,
                                 critic_minibatches=2, device="cuda:0", optimizer=optimizer, rho=0.1,
                                 logger="none", progress_bar=False, out_dir=str(tmp_path / str(graph)),
                                 eval_interval=0, window_cuda_graph=graph, env_kwargs={"episode_length": 6})
        tr = SHACTrainer(cfg)
        tr.train()
        assert (tr.window._graph is not None) == graph, tr.window.capture_error
        return torch.cat([p.detach().reshape(-1) for p in tr.actor.parameters()])

    torch.testing.assert_close(run(True), run(False), rtol=1e-4, atol=1e-5)


def test_failed_capture_falls_back_to_the_eager_window():
    """A capture that fails (here: a host read inside the window) warns, records why, and leaves the
    random generators usable: the eager fallback then equals the eager window from the same state."""
    from torchrl_shac.trainers.actor_window import ActorWindow

    env, actor, loss = _window_parts("cartpole_swingup")
    gen = env.base_env._generator
    dev = torch.device("cuda:0")
    eager = ActorWindow(env, actor, loss, horizon=8)
    graphed = ActorWindow(env, actor, loss, horizon=8, cuda_graph=True)
    clean_pass = graphed._pass

    def pass_with_a_host_read(start):
        out = clean_pass(start)
        if torch.cuda.is_current_stream_capturing():
            out[1].item()  # not permitted while capturing: the capture fails
        return out

    graphed._pass = pass_with_a_host_read
    start = env.reset()
    for call in range(3):  # warm-up, failed capture (eager fallback), eager
        ref, ref_loss, _, ref_grads = _eager_then_rewind(eager, start, actor, dev, gen)
        if call == 1:
            with pytest.warns(RuntimeWarning, match="could not be captured"):
                out, out_loss, last = graphed(start)
        else:
            out, out_loss, last = graphed(start)
        torch.testing.assert_close(out["action"], ref["action"])
        torch.testing.assert_close(out_loss, ref_loss)
        for p, g in zip(actor.parameters(), ref_grads, strict=True):
            torch.testing.assert_close(p.grad, g, rtol=1e-4, atol=1e-6)
        start = last
    assert graphed._graph is None and not graphed.cuda_graph and graphed.capture_error
    torch.randn(4, device=dev, generator=gen)  # both generators draw outside a capture again
    torch.randn(4, device=dev)


def test_one_warp_wrapper_per_torch_stream():
    """The env's Warp stream wrappers are cached: a wrapper dropped during a capture would make Warp
    forget the capture (its garbage collection unregisters the stream)."""
    from torchrl_shac.envs._bridge import warp_stream

    side = torch.cuda.Stream()
    assert warp_stream(side) is warp_stream(side)
    assert warp_stream(torch.cuda.current_stream()) is warp_stream(torch.cuda.current_stream())

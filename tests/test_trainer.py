"""SHACTrainer on Cartpole (CPU): learning, resume, SHAC-ASAM's re-simulation, the CLI."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest
import torch
from subprocesses import run_ok

from torchrl_shac.trainers import GRAPH_WINDOW_SOLVERS, SHACConfig, SHACTrainer, config_from_args
from torchrl_shac.trainers.shac import OBS_NORM_KEY

ROOT = Path(__file__).resolve().parents[1]


def _cfg(tmp_path, **kw) -> SHACConfig:
    base = dict(num_envs=8, horizon=8, epochs=4, eval_envs=4, critic_iterations=2, critic_minibatches=2,
                logger="none", progress_bar=False, out_dir=str(tmp_path / "run"), eval_interval=0)
    base.update(kw)
    return SHACConfig.for_env("cartpole_swingup", **base)


def _actor_vector(trainer: SHACTrainer) -> torch.Tensor:
    return torch.cat([p.detach().reshape(-1) for p in trainer.actor.parameters()])


@pytest.mark.parametrize("optimizer", ["adam"])
def test_cartpole_learns(tmp_path, optimizer):
    """SHAC ends far better than it started (test-sized budget); SHAC-ASAM: the example-script test."""
    cfg = SHACConfig.for_env("cartpole_swingup", num_envs=32, epochs=30, eval_envs=8, logger="csv",
                             progress_bar=False, out_dir=str(tmp_path / optimizer), optimizer=optimizer, rho=0.1,
                             eval_interval=10)
    summary = SHACTrainer(cfg).train()
    assert summary["epochs"] == 30 and summary["env_steps"] == 30 * 32 * 32
    assert summary["skipped_updates"] == 0
    init, final = summary["initial_eval_reward"], summary["final_eval_reward"]
    # a random-initialised policy scores about -1e4 over 240 steps; learning reaches ~-2e3
    assert final > 0.4 * init, (init, final)
    on_disk = json.loads((tmp_path / optimizer / "summary.json").read_text())
    for key in ["initial_eval_reward", "final_eval_reward", "env_steps", "wall_clock_s", "epochs"]:
        assert key in on_disk
    assert (tmp_path / optimizer / "checkpoints" / "best_policy.pt").is_file()
    assert any((tmp_path / optimizer / "logs").rglob("*.csv"))


@pytest.mark.parametrize("optimizer", ["adam", "asam", "looksam"])
def test_resume_equals_uninterrupted_run(tmp_path, optimizer):
    full = SHACTrainer(_cfg(tmp_path / "a", optimizer=optimizer, looksam_k=2, checkpoint_interval=2, resume=False))
    full.train()
    # the same run, killed after its epoch-2 checkpoint (the evaluation state is restored too)
    first = SHACTrainer(_cfg(tmp_path / "b", optimizer=optimizer, looksam_k=2, checkpoint_interval=2, epochs=4))
    first.initial_eval_reward = first.evaluate()
    first._save_best(first.initial_eval_reward)
    first.last_eval_reward = first.initial_eval_reward
    for _ in range(2):
        first.train_epoch()
    first.save()
    first.train_epoch()  # work after the checkpoint is lost in the "crash"
    del first
    resumed = SHACTrainer(_cfg(tmp_path / "b", optimizer=optimizer, looksam_k=2, checkpoint_interval=2, epochs=4))
    resumed.train()
    assert resumed.epoch == 4 and resumed.env_steps == full.env_steps
    assert torch.equal(_actor_vector(full), _actor_vector(resumed))
    for (n, a), (_, b) in zip(full.loss.state_dict().items(), resumed.loss.state_dict().items(), strict=True):
        assert torch.equal(a, b), n


def _csv_steps(run_dir: Path) -> dict[str, list[float]]:
    return {f.name: [float(ln.split(",")[0]) for ln in f.read_text().splitlines() if ln]
            for f in sorted(run_dir.rglob("scalars/*.csv"))}


def test_resume_after_a_kill_drops_the_csv_rows_of_the_lost_epochs(tmp_path):
    """A run killed between checkpoints logged an epoch it repeats on resume: its CSVs end up with
    the rows of an uninterrupted run, each step once."""
    kw = dict(logger="csv", checkpoint_interval=2, eval_interval=2)
    SHACTrainer(_cfg(tmp_path / "a", **kw)).train()
    first = SHACTrainer(_cfg(tmp_path / "b", **kw))
    train_epoch = first.train_epoch

    def killed_in_epoch_4():
        if first.epoch == 3:  # epoch 3 is logged, its checkpoint (epoch 2) is older
            raise RuntimeError("machine lost")
        return train_epoch()

    first.train_epoch = killed_in_epoch_4
    with pytest.raises(RuntimeError, match="machine lost"):
        first.train()
    logged = _csv_steps(tmp_path / "b")
    assert len(set(logged["epoch_time_s.csv"])) == 3  # epochs 1-3 were logged before the kill
    with next((tmp_path / "b").rglob("scalars/loss_actor.csv")).open("a") as f:
        f.write("51")  # a row the kill cut off mid-write
    resumed = SHACTrainer(_cfg(tmp_path / "b", **kw))
    resumed.train()
    assert resumed.epoch == 4
    full, after = _csv_steps(tmp_path / "a"), _csv_steps(tmp_path / "b")
    assert after == full and len(after["epoch_time_s.csv"]) == 4


def test_a_fresh_start_drops_the_csv_rows_of_an_earlier_run(tmp_path):
    """A run killed before its first checkpoint, rerun, starts afresh: its CSVs hold each step once."""
    kw = dict(logger="csv", checkpoint_interval=10, epochs=2)
    SHACTrainer(_cfg(tmp_path, **kw)).train()
    (tmp_path / "run" / "checkpoints" / "last.pt").unlink()  # as if killed before the checkpoint
    SHACTrainer(_cfg(tmp_path, **kw)).train()
    steps = _csv_steps(tmp_path)["epoch_time_s.csv"]
    assert steps == sorted(set(steps)) and len(steps) == 2, steps


def test_resume_refuses_a_checkpoint_of_another_run(tmp_path):
    """Another seed (or env, or size) into the same out_dir does not silently continue the first run."""
    SHACTrainer(_cfg(tmp_path, epochs=2, checkpoint_interval=2)).train()
    with pytest.raises(ValueError, match=r"another run: its seed is 0, this run's is 1.*--out-dir.*--resume false"):
        SHACTrainer(_cfg(tmp_path, epochs=2, seed=1)).train()
    with pytest.raises(ValueError, match="actor_hidden"):
        SHACTrainer(_cfg(tmp_path, epochs=2, actor_hidden=(16,))).train()
    with pytest.raises(ValueError, match="its optimizer is 'adam', this run's is 'asam'"):
        SHACTrainer(_cfg(tmp_path, epochs=2, optimizer="asam")).train()
    assert SHACTrainer(_cfg(tmp_path, epochs=2, rho=0.3)).train()["epochs"] == 2, "Adam does not use rho"
    fresh = SHACTrainer(_cfg(tmp_path, epochs=2, seed=1, resume=False)).train()
    assert fresh["seed"] == 1 and fresh["epochs"] == 2
    resumed = SHACTrainer(_cfg(tmp_path, epochs=3, seed=1, eval_interval=5)).train()  # other epochs: resumes
    assert resumed["epochs"] == 3 and resumed["initial_eval_reward"] == fresh["initial_eval_reward"]


def test_keyboard_interrupt_mid_epoch_keeps_the_last_checkpoint(tmp_path):
    """Ctrl-C in the middle of an epoch (here in the critic fit, after the actor's step) does not
    overwrite the last checkpoint with a half-done epoch: the resumed run equals an uninterrupted one."""
    full = SHACTrainer(_cfg(tmp_path / "a", checkpoint_interval=2))
    full.train()
    first = SHACTrainer(_cfg(tmp_path / "b", checkpoint_interval=2))
    fit = first._fit_critic

    def interrupted(data):
        if first.epoch == 2:
            raise KeyboardInterrupt
        return fit(data)

    first._fit_critic = interrupted
    with pytest.raises(KeyboardInterrupt):
        first.train()
    ckpt = torch.load(tmp_path / "b" / "run" / "checkpoints" / "last.pt", weights_only=False)
    assert ckpt["epoch"] == 2
    resumed = SHACTrainer(_cfg(tmp_path / "b", checkpoint_interval=2))
    resumed.train()
    assert resumed.epoch == 4 and torch.equal(_actor_vector(resumed), _actor_vector(full))


def test_nonfinite_reset_count_survives_a_resume(tmp_path):
    first = SHACTrainer(_cfg(tmp_path, epochs=1))
    first.train()
    # as if three worlds had been reset for a non-finite state
    getattr(first.env, "base_env", first.env)._nonfinite_resets.fill_(3)
    first.save()
    resumed = SHACTrainer(_cfg(tmp_path, epochs=2))
    summary = resumed.train()
    assert resumed.nonfinite_resets == 3 and summary["nonfinite_resets"] == 3


def test_resume_of_a_checkpoint_from_another_device_type(tmp_path):
    """A GPU run's checkpoint resumes on the CPU: the env generator's CUDA state (a seed and an
    offset) cannot be loaded into a CPU generator, so it is re-seeded from it, with a warning, and
    the resumed run is reproducible."""
    short = {"env_kwargs": {"episode_length": 16}}  # the evaluations are most of the time
    SHACTrainer(_cfg(tmp_path / "gpu_run", epochs=2, checkpoint_interval=2, **short)).train()
    ckpt = tmp_path / "gpu_run" / "run" / "checkpoints" / "last.pt"
    state = torch.load(ckpt, weights_only=False)
    # what a CUDA generator's get_state() returns: 16 bytes (seed, offset), and the device's own state
    rng = state["ranks"][0]["rng"]
    rng["env"] = torch.arange(16, dtype=torch.uint8)
    rng["cuda"] = torch.arange(16, dtype=torch.uint8)
    torch.save(state, ckpt)
    vectors = []
    for copy in ("a", "b"):
        out = tmp_path / copy
        (out / "run" / "checkpoints").mkdir(parents=True)
        (out / "run" / "checkpoints" / "last.pt").write_bytes(ckpt.read_bytes())
        with pytest.warns(RuntimeWarning, match="another device type.*env's cpu generator"):
            resumed = SHACTrainer(_cfg(out, epochs=3, **short))
            resumed.train()
        assert resumed.epoch == 3
        vectors.append(_actor_vector(resumed))
    assert torch.equal(vectors[0], vectors[1])


def test_asam_resimulates_the_same_window(tmp_path):
    trainer = SHACTrainer(_cfg(tmp_path, optimizer="asam", rho=0.5))
    calls = []
    original = trainer.window.rollout
    env_generator = trainer.env.base_env._generator

    def spy(start):
        calls.append((start.clone(), torch.get_rng_state().clone(), env_generator.get_state()))
        return original(start)

    trainer.window.rollout = spy
    trainer.train_epoch()
    assert len(calls) == 2, "SHAC-ASAM simulates the window twice"
    (s1, rng1, env1), (s2, rng2, env2) = calls
    assert torch.equal(rng1, rng2), "the second pass must replay the same exploration noise"
    assert torch.equal(env1, env2), "and the same initial states of the worlds reset inside the window"
    for key in s1.keys(True, True):
        assert torch.equal(s1[key], s2[key]), key
    assert trainer.env_steps == 8 * 8, "the window is counted once"


def test_asam_with_zero_rho_replays_bitwise(tmp_path):
    """With rho = 0 the perturbed rollout is the first one again, bit for bit."""
    trainer = SHACTrainer(_cfg(tmp_path, optimizer="asam", rho=0.0))
    outs = []
    original = trainer.window.rollout
    trainer.window.rollout = lambda start: outs.append(original(start)) or outs[-1]
    trainer.train_epoch()
    (a, last_a), (b, last_b) = outs
    assert torch.equal(a["action"], b["action"])
    assert torch.equal(a["next", "reward"], b["next", "reward"])
    assert torch.equal(last_a["state", "joint_q"], last_b["state", "joint_q"])


def test_asam_replays_the_action_noise_of_a_noisy_env(tmp_path):
    """Training under NoisyActionTransform: SHAC-ASAM's second pass (rho = 0: the same weights) draws
    the same executed-action noise as the first, and a checkpoint carries the noise generator."""
    from torchrl.envs import TransformedEnv

    from torchrl_shac.envs import make_env
    from torchrl_shac.transforms import NoisyActionTransform

    def noisy_env():
        return TransformedEnv(make_env("cartpole_swingup", num_envs=8, seed=0), NoisyActionTransform(0.3, seed=0))

    trainer = SHACTrainer(_cfg(tmp_path, optimizer="asam", rho=0.0), env=noisy_env())
    outs = []
    original = trainer.window.rollout
    trainer.window.rollout = lambda start: outs.append(original(start)) or outs[-1]
    trainer.train_epoch()
    (a, _), (b, _) = outs
    assert torch.equal(a["action"], b["action"]) and torch.equal(a["next", "reward"], b["next", "reward"])
    trainer.save()
    state = torch.load(trainer.checkpoint_path, weights_only=False)["ranks"][0]["rng"]
    assert "transform_0" in state, "the noise generator is checkpointed"
    trainer.train_epoch()
    resumed = SHACTrainer(_cfg(tmp_path, optimizer="asam", rho=0.0), env=noisy_env())
    resumed.load_state_dict(torch.load(trainer.checkpoint_path, weights_only=False))
    resumed.train_epoch()
    assert torch.equal(_actor_vector(resumed), _actor_vector(trainer)), "the resumed run draws the same noise"


def test_looksam_does_the_second_pass_every_k_epochs(tmp_path):
    trainer = SHACTrainer(_cfg(tmp_path, optimizer="looksam", looksam_k=3))
    n = []
    original = trainer.window.rollout
    trainer.window.rollout = lambda start: n.append(1) or original(start)
    for _ in range(4):
        trainer.train_epoch()
    assert len(n) == 4 + 2  # ascent passes at epochs 0 and 3


def test_nonfinite_perturbed_gradient_skips_the_update(tmp_path):
    trainer = SHACTrainer(_cfg(tmp_path, optimizer="asam", rho=0.5))
    calls = []

    def poison_second_gradient(params):  # runs right after each actor backward
        calls.append(1)
        if len(calls) == 2:
            for p in params:
                p.grad.fill_(float("nan"))

    trainer.dist.average_gradients = poison_second_gradient
    before = _actor_vector(trainer)
    metrics = trainer.train_epoch()
    assert trainer.skipped_updates == 1 and math.isnan(metrics["actor_grad_norm"])
    assert torch.equal(before, _actor_vector(trainer)), "the weights are back at theta, unchanged"


def test_bptt_mode_trains_no_critic(tmp_path):
    trainer = SHACTrainer(_cfg(tmp_path, critic=False, horizon=16, critic_minibatches=1))
    before = [p.detach().clone() for p in trainer.critic_params]
    actor_before = _actor_vector(trainer)
    metrics = trainer.train_epoch()
    assert "loss_value" not in metrics
    assert all(torch.equal(a, b) for a, b in zip(before, trainer.critic_params, strict=True))
    assert not torch.equal(actor_before, _actor_vector(trainer))


def test_config_cli_and_validation(tmp_path, capsys):
    cfg = config_from_args(["--env", "ant", "--epochs", "7", "--actor-hidden", "32,16", "--obs-norm", "false",
                            "--env-kwargs", '{"episode_length": 50}'])
    assert cfg.env == "ant" and cfg.epochs == 7 and cfg.actor_hidden == (32, 16) and cfg.obs_norm is False
    assert cfg.critic_hidden == (64, 64) and cfg.actor_lr == 2e-3, "DiffRL's Ant defaults apply"
    assert cfg.env_kwargs == {"episode_length": 50}
    with pytest.raises(SystemExit):
        config_from_args(["--critic-minibatches", "3", "--num-envs", "5", "--horizon", "1"])
    assert "critic_minibatches=3 must divide num_envs * horizon = 5" in capsys.readouterr().err
    with pytest.raises(ValueError, match="optimizer"):
        SHACConfig(optimizer="lbfgs")
    with pytest.raises(ValueError, match="num_envs"):
        SHACConfig(num_envs=0)
    with pytest.raises(ValueError, match="rho must be a finite float >= 0"):
        SHACConfig(rho=math.nan)
    with pytest.raises(ValueError, match="min_lr=0.1 is above actor_lr"):
        SHACConfig(min_lr=0.1)
    SHACConfig(min_lr=0.1, lr_schedule="constant")  # no decay: min_lr is not used


def test_config_cli_names_the_expected_type(capsys):
    with pytest.raises(SystemExit):
        config_from_args(["--rho", "big"])
    assert "invalid float value: 'big'" in capsys.readouterr().err


def test_config_cli_help_prints_every_field(capsys):
    """``--help`` renders every field's docstring, '%' signs included (argparse formats help strings)."""
    with pytest.raises(SystemExit) as exit_info:
        config_from_args(["--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert "--window-cuda-graph" in out and "~1 %" in out


def test_main_job_learns_cartpole(tmp_path):
    """The main job, ``examples/train_shac_asam.py``, learns Cartpole on the CPU (test-sized budget)."""
    out = tmp_path / "ex"
    cmd = [sys.executable, str(ROOT / "examples" / "train_shac_asam.py"), "--epochs", "30", "--eval-interval", "10",
           "--eval-envs", "8", "--seed", "3", "--device", "cpu", "--out", str(out), "--progress-bar", "false"]
    run_ok(cmd, cwd=ROOT, timeout=900)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["optimizer"] == "asam" and summary["epochs"] == 30 and summary["seed"] == 3
    assert summary["config"]["rho"] == 0.1 and summary["config"]["num_envs"] == 32, "the CPU defaults of the main job"
    init, final = summary["initial_eval_reward"], summary["final_eval_reward"]
    assert final > 0.4 * init, (init, final)


def test_sigterm_checkpoints_summarises_and_resumes(tmp_path):
    """A SIGTERM (``timeout``, a scheduler) ends the run after the current epoch with an evaluation,
    a checkpoint and a summary; rerunning the command resumes from there."""
    import os
    import signal
    import threading

    trainer = SHACTrainer(_cfg(tmp_path, epochs=10_000, checkpoint_interval=10_000))
    original = trainer.train_epoch

    def epoch_then_signal():
        metrics = original()
        if trainer.epoch == 3:
            os.kill(os.getpid(), signal.SIGTERM)
        return metrics

    trainer.train_epoch = epoch_then_signal
    previous = signal.getsignal(signal.SIGTERM)
    summary = trainer.train()
    assert threading.current_thread() is threading.main_thread()
    assert signal.getsignal(signal.SIGTERM) is previous, "the handler is restored"
    assert summary["epochs"] == 3 and summary["target_epochs"] == 10_000
    assert summary["final_eval_reward"] is not None
    resumed = SHACTrainer(_cfg(tmp_path, epochs=5)).train()
    assert resumed["epochs"] == 5 and resumed["initial_eval_reward"] == summary["initial_eval_reward"]



def test_episode_tracker_counts_returns_across_windows():
    from torchrl_shac.trainers.loop import EpisodeTracker

    tr = EpisodeTracker(2, keep=3)
    reward = torch.tensor([[1.0, 2.0, 3.0], [1.0, 1.0, 1.0]])
    done = torch.tensor([[False, True, False], [False, False, False]])
    tr.update(reward, done)
    assert tr.finished == [3.0] and tr.running.tolist() == [3.0, 3.0]
    tr.update(torch.ones(2, 2), torch.tensor([[True, False], [False, True]]))
    assert tr.finished == [3.0, 4.0, 5.0] and tr.mean == pytest.approx(4.0)
    state = tr.state_dict()
    other = EpisodeTracker(2, keep=3)
    other.load_state_dict(state)
    assert other.finished == tr.finished and torch.equal(other.running, tr.running)


def test_rng_state_round_trip_through_a_checkpoint(tmp_path):
    """rng_state/set_rng_state restore torch's and an env generator's streams, also from a checkpoint
    file (on a GPU machine the file is loaded with map_location="cuda", which moves the byte tensors;
    set_rng_state brings them back to the CPU — that path is covered by the GPU resume tests)."""
    from torchrl_shac.trainers.checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state

    gen = torch.Generator().manual_seed(5)
    state = rng_state(torch.device("cpu"), gen)
    want = (torch.rand(3), torch.rand(3, generator=gen))
    save_checkpoint({"rng": state}, tmp_path / "c.pt")
    torch.rand(7), torch.rand(7, generator=gen)  # move both streams on
    set_rng_state(load_checkpoint(tmp_path / "c.pt", map_location="cpu")["rng"], torch.device("cpu"), gen)
    got = (torch.rand(3), torch.rand(3, generator=gen))
    assert all(torch.equal(a, b) for a, b in zip(want, got, strict=True))


@pytest.mark.parametrize("optimizer", ["adam", "asam"])
def test_window_graph_is_released_before_the_critic_fit(tmp_path, optimizer):
    """The window's rollout, its actor-loss TensorDict and so its autograd graph (whose nodes hold
    the Warp tapes of every step until the backward) are gone when the critic fit starts: a
    CUDA-graph capture of the fit failed while they were alive (H100, session 5)."""
    import gc
    import weakref

    tr = SHACTrainer(_cfg(tmp_path, optimizer=optimizer, rho=0.1))
    refs = []
    rollout, fit = tr.window.rollout, tr._fit_critic

    def tracked_rollout(start):
        out, last = rollout(start)
        refs.append(weakref.ref(out))
        refs.append(weakref.ref(out.get(("next", "reward"))))  # a non-leaf tensor of the window's graph
        return out, last

    alive = []

    def checked_fit(data):
        alive.append([r() is not None for r in refs])
        return fit(data)

    tr.window.rollout, tr._fit_critic = tracked_rollout, checked_fit
    gc.disable()  # released by reference counting, not by a collection that happens to run
    try:
        for _ in range(2):
            refs.clear()
            tr.train_epoch()
    finally:
        gc.enable()
    assert alive and all(len(a) == (4 if optimizer == "asam" else 2) and not any(a) for a in alive), alive


def test_window_makes_no_host_reads(tmp_path):
    """On a GPU every device-to-host read stalls the host until the device drains, and none can be
    captured in a CUDA graph. The SHAC window (actor, observation normalisation, env steps, the
    resets of done worlds, the actor loss and its backward) reads nothing; the only reads left in an
    epoch's actor part are TorchRL's TD(lambda) targets."""
    from host_reads import HostReads

    trainer = SHACTrainer(_cfg(tmp_path, horizon=8, env_kwargs={"episode_length": 5}))  # episodes end in the window
    trainer.train_epoch()  # warm-up (lazy initialisations)
    with HostReads() as in_window:
        data, _, last = trainer.window(trainer._window_start())
    assert in_window.count == 0, in_window.sites
    assert in_window.uploads == 0, in_window.upload_sites  # nor any tensor built from host data
    assert bool(data["next", "done"].any()), "the window must have reset worlds for the test to mean anything"
    with HostReads() as in_targets:
        trainer.loss.value_targets(data)
    assert all(site.split(":")[0] in ("functional.py", "utils.py") for site in in_targets.sites), in_targets.sites


if __name__ == "__main__":
    pytest.main([__file__, "-q"])


@pytest.mark.parametrize("optimizer", ["sam", "asam"])
def test_sharpness_aware_step_perturbs_then_descends_with_the_perturbed_gradient(tmp_path, optimizer):
    """Pass 2 runs at theta + eps(g1) with g1 the clipped first gradient; the update is the base Adam
    step from theta with the clipped pass-2 gradient."""
    cfg = _cfg(tmp_path, optimizer=optimizer, rho=0.3, eta=0.05, grad_norm=0.5)
    trainer = SHACTrainer(cfg)
    opt, params = trainer.actor_opt, trainer.actor_params
    seen = {"rollout": []}
    original = trainer.window.rollout

    def spy(start):
        seen["rollout"].append([p.detach().clone() for p in params])
        return original(start)

    first_step, second_step = opt.first_step, opt.second_step

    def first(*a, **k):
        seen["g1"] = [p.grad.detach().clone() for p in params]
        return first_step(*a, **k)

    def second(*a, **k):
        seen["g2"] = [p.grad.detach().clone() for p in params]
        return second_step(*a, **k)

    trainer.window.rollout, opt.first_step, opt.second_step = spy, first, second
    metrics = trainer.train_epoch()
    theta1, theta2 = seen["rollout"]
    g1, g2 = seen["g1"], seen["g2"]
    for g in (g1, g2):  # both gradients were clipped to grad_norm
        assert torch.sqrt(sum((x**2).sum() for x in g)).item() <= 0.5 + 1e-5
    t = [(th.abs() + 0.05) if optimizer == "asam" else torch.ones_like(th) for th in theta1]
    norm = torch.sqrt(sum(((ti * gi) ** 2).sum() for ti, gi in zip(t, g1, strict=True)))
    eps = [0.3 * ti**2 * gi / norm for ti, gi in zip(t, g1, strict=True)]
    for a, b, e in zip(theta1, theta2, eps, strict=True):
        torch.testing.assert_close(b - a, e, rtol=1e-4, atol=1e-6)
    eps_norm = torch.sqrt(sum((e**2).sum() for e in eps)).item()
    assert metrics["perturbation_norm"] == pytest.approx(eps_norm, rel=1e-4)
    assert not any(torch.equal(a, b) for a, b in zip(g1, g2, strict=True)), "pass 2 has its own gradient"
    # the update: one base Adam step from theta1 with g2
    ref = [a.clone().requires_grad_(True) for a in theta1]
    adam = torch.optim.Adam(ref, lr=cfg.actor_lr, betas=cfg.betas)
    for r, g in zip(ref, g2, strict=True):
        r.grad = g.clone()
    adam.step()
    for p, r in zip(params, ref, strict=True):
        torch.testing.assert_close(p.detach(), r.detach(), rtol=1e-5, atol=1e-7)


def test_target_critic_follows_diffrl_alpha(tmp_path):
    trainer = SHACTrainer(_cfg(tmp_path, target_critic_alpha=0.2))

    def named(prefix):
        return {k[len(prefix):]: v.detach().clone() for k, v in
                [*trainer.loss.named_parameters(), *trainer.loss.named_buffers()] if k.startswith(prefix)}

    before = named("target_critic_network_params")
    trainer.train_epoch()
    after, critic = named("target_critic_network_params"), named("critic_network_params")
    assert before.keys() == after.keys() == critic.keys() and len(critic) > 0
    for k in after:  # target <- alpha target + (1 - alpha) critic
        torch.testing.assert_close(after[k], 0.2 * before[k] + 0.8 * critic[k])


@pytest.mark.parametrize("schedule", ["linear", "constant"])
def test_learning_rate_schedule(tmp_path, schedule):
    cfg = _cfg(tmp_path, epochs=4, lr_schedule=schedule, actor_lr=1e-2, critic_lr=4e-3, min_lr=1e-4)
    trainer = SHACTrainer(cfg)
    for e in range(3):
        metrics = trainer.train_epoch()
        frac = e / 4 if schedule == "linear" else 0.0
        assert metrics["actor_lr"] == pytest.approx(1e-2 + (1e-4 - 1e-2) * frac)
        assert trainer.actor_opt.param_groups[0]["lr"] == pytest.approx(1e-2 + (1e-4 - 1e-2) * frac)
        assert trainer.critic_opt.param_groups[0]["lr"] == pytest.approx(4e-3 + (1e-4 - 4e-3) * frac)


@pytest.mark.parametrize("obs_norm", [True, False])
def test_observation_normalisation_follows_the_running_statistics(tmp_path, obs_norm):
    trainer = SHACTrainer(_cfg(tmp_path, obs_norm=obs_norm))
    starts = []
    original = trainer.window.rollout
    trainer.window.rollout = lambda start: starts.append(start.clone()) or original(start)
    trainer.train_epoch()
    loc, scale = trainer.obs_norm.loc, trainer.obs_norm.scale
    if obs_norm:
        torch.testing.assert_close(loc, trainer.obs_rms.mean.float())
        torch.testing.assert_close(scale, trainer.obs_rms.std())
        assert not torch.allclose(loc, torch.zeros_like(loc)), "updated from the window's observations"
    else:
        assert torch.equal(loc, torch.zeros_like(loc)) and torch.equal(scale, torch.ones_like(scale))
    torch.testing.assert_close(trainer.eval_obs_norm.loc, loc)
    torch.testing.assert_close(trainer.eval_obs_norm.scale, scale)
    loc, scale = loc.clone(), scale.clone()  # updated in place by the next epoch, after its window
    trainer.train_epoch()  # the next window's start is normalised with these (frozen) statistics
    s = starts[-1]
    torch.testing.assert_close(s[OBS_NORM_KEY], (s["observation"] - loc) / scale)


def test_running_mean_std_merges_batches_and_ignores_nonfinite_rows():
    from torchrl_shac.trainers.running_stats import RunningMeanStd

    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(7, 3, generator=g) * 2 + 1, torch.randn(5, 3, generator=g) - 3
    two, one = RunningMeanStd(3, epsilon=1e-12), RunningMeanStd(3, epsilon=1e-12)
    two.update(a)
    two.update(torch.cat([b, torch.full((1, 3), float("nan"))]))  # the NaN row is dropped
    one.update(torch.cat([a, b]))
    both = torch.cat([a, b]).double()
    torch.testing.assert_close(two.mean, both.mean(0))
    torch.testing.assert_close(two.var, both.var(0, unbiased=False))
    torch.testing.assert_close(two.mean, one.mean)
    assert two.count.item() == pytest.approx(12.0)


def test_bptt_example_takes_the_horizon_of_the_env_on_the_command_line():
    import importlib.util

    spec = importlib.util.spec_from_file_location("train_bptt", ROOT / "examples" / "train_bptt.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    from torchrl_shac.envs import get_env_class

    ant = get_env_class("ant").default_episode_length
    assert mod.episode_horizon([]) == {"horizon": get_env_class("cartpole_swingup").default_episode_length}
    assert mod.episode_horizon(["--env=ant"]) == {"horizon": ant}
    assert mod.episode_horizon(["--env", "cartpole_swingup", "--env", "ant"]) == {"horizon": ant}, "the last wins"
    assert mod.episode_horizon(["--env", "ant", "--env-kwargs", '{"episode_length": 50}']) == {"horizon": 50}
    assert mod.episode_horizon(["--env", "no_such_env"]) == {}, "left to the trainer to report"
    assert mod.episode_horizon(["--env-kwargs", '{"episode_length": 0}']) == {}, "reported as episode_length"


def test_a_graph_window_picks_the_generated_level_kernels_for_ant_and_humanoid(monkeypatch):
    """On CUDA with the window replayed from a graph, the trainer asks for ``GRAPH_WINDOW_SOLVERS``'
    solver unless ``env_kwargs`` names one; eagerly (CPU, no window graph, torchrun) it asks for none."""
    from types import SimpleNamespace

    def env_kwargs(env, device="cuda:0", world_size=1, **overrides):
        cfg = SHACConfig.for_env(env, **overrides)
        trainer = SimpleNamespace(config=cfg, device=torch.device(device), dist=SimpleNamespace(world_size=world_size))
        trainer._replays_window = lambda: SHACTrainer._replays_window(trainer)
        return SHACTrainer._env_kwargs(trainer)

    assert env_kwargs("ant") == {"solver": "fused_levels"}
    assert env_kwargs("humanoid", env_kwargs={"episode_length": 100}) == {"episode_length": 100,
                                                                          "solver": "fused_levels"}
    assert env_kwargs("ant", env_kwargs={"solver": "fused"}) == {"solver": "fused"}
    assert env_kwargs("ant", window_cuda_graph=False) == {}
    assert env_kwargs("ant", device="cpu") == {}
    assert env_kwargs("ant", world_size=2) == {}
    assert env_kwargs("cartpole_swingup") == {}
    # an entry's solver options come under the user's own
    monkeypatch.setitem(GRAPH_WINDOW_SOLVERS, "humanoid", {"solver": "fused_levels",
                                                         "solver_options": {"down": "leaves", "fast_math": True}})
    assert env_kwargs("humanoid") == {"solver": "fused_levels", "solver_options": {"down": "leaves",
                                                                                    "fast_math": True}}
    assert env_kwargs("humanoid", env_kwargs={"solver_options": {"fast_math": False, "block_dim": 16}}) == {
        "solver": "fused_levels", "solver_options": {"down": "leaves", "fast_math": False, "block_dim": 16}}

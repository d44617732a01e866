"""The PPO baseline on Cartpole (CPU): learning, resume, checkpoints and policy loading, the CLI."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import torch
from subprocesses import run_ok
from torchrl.testing.mocking_classes import ContinuousActionVecMockEnv

from torchrl_shac.envs import make_env
from torchrl_shac.trainers import PPOConfig, PPOTrainer, config_from_args, evaluate_policy, load_ppo_policy
from torchrl_shac.trainers.ppo import PPOPolicy

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def one_thread():
    """Small matmuls on a shared 2-core machine are far faster on one thread."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _cfg(tmp_path, **kw) -> PPOConfig:
    base = dict(num_envs=8, horizon=8, epochs=4, eval_envs=4, mini_epochs=2, num_minibatches=2, logger="none",
                progress_bar=False, out_dir=str(tmp_path / "run"), eval_interval=0)
    base.update(kw)
    return PPOConfig.for_env("cartpole_swingup", **base)


def _param_vector(trainer: PPOTrainer) -> torch.Tensor:
    return torch.cat([p.detach().reshape(-1) for p in trainer.nets.parameters()])


def test_cartpole_learns_and_saves_a_loadable_policy(tmp_path):
    """PPO ends far better than it started (test-sized budget: 30 epochs x 8192 steps, ~15 s)."""
    out = tmp_path / "ppo"
    cfg = PPOConfig.for_env("cartpole_swingup", epochs=30, eval_envs=8, eval_interval=10, logger="csv",
                            progress_bar=False, out_dir=str(out), seed=0)
    summary = PPOTrainer(cfg).train()
    assert summary["epochs"] == 30 and summary["env_steps"] == 30 * 256 * 32
    assert summary["skipped_updates"] == 0
    init, final = summary["initial_eval_reward"], summary["final_eval_reward"]
    # the random-initialised policy scores about -1e4 over 240 steps; 30 epochs reach about -1.3e3
    assert final > max(0.4 * init, -3000.0), (init, final)
    on_disk = json.loads((out / "summary.json").read_text())
    for key in ["initial_eval_reward", "final_eval_reward", "env_steps", "wall_clock_s", "epochs", "algorithm"]:
        assert key in on_disk
    assert any((out / "logs").rglob("*.csv"))
    # the saved policies reproduce the trainer's evaluations: same normaliser, deterministic actions
    eval_env = make_env("cartpole_swingup", num_envs=8, seed=1, requires_grad=False)
    for name, expected in [("best_policy.pt", summary["best_eval_reward"]), ("last.pt", final)]:
        policy = load_ppo_policy(out / "checkpoints" / name, eval_env)
        assert isinstance(policy, PPOPolicy)
        eval_env.set_seed(cfg.seed + 10_000)
        assert float(evaluate_policy(eval_env, policy).mean()) == pytest.approx(expected, rel=1e-5), name


@pytest.mark.parametrize("shared_network", [True, False])
def test_resume_equals_uninterrupted_run(tmp_path, shared_network):
    kw = dict(shared_network=shared_network, checkpoint_interval=2, eval_interval=2)
    full = PPOTrainer(_cfg(tmp_path / "a", resume=False, **kw))
    full_summary = full.train()
    # the same run, killed in the middle of epoch 4's update: the work after the epoch-2 checkpoint is lost
    crashed = PPOTrainer(_cfg(tmp_path / "b", **kw))
    original, calls = crashed._update, []

    def crash(data):
        calls.append(1)
        if len(calls) == 4:
            raise KeyboardInterrupt
        return original(data)

    crashed._update = crash
    with pytest.raises(KeyboardInterrupt):
        crashed.train()
    del crashed
    resumed = PPOTrainer(_cfg(tmp_path / "b", **kw))
    summary = resumed.train()
    assert resumed.epoch == 4 and resumed.env_steps == full.env_steps == 4 * 64
    assert torch.equal(_param_vector(full), _param_vector(resumed))
    for (n, a), (_, b) in zip(full.nets.state_dict().items(), resumed.nets.state_dict().items(), strict=True):
        assert torch.equal(a, b), n  # parameters and the observation / value statistics
    assert resumed.lr == full.lr
    for key in ["initial_eval_reward", "final_eval_reward", "best_eval_reward", "env_steps", "epochs"]:
        assert summary[key] == full_summary[key], key


def test_collection_has_no_gradients_and_the_first_ratio_is_one(tmp_path):
    trainer = PPOTrainer(_cfg(tmp_path))
    assert trainer.env.requires_grad is False
    data = trainer.collector.next()
    assert not data["action"].requires_grad and not data["action_log_prob"].requires_grad
    data = trainer._advantages(data)
    assert data["advantage"].mean().abs() < 1e-5  # standardised over the batch
    out = trainer.loss(data.reshape(-1))
    # the normaliser is frozen between collection and update, so the policy is still the behaviour policy
    assert float(out["kl_approx"]).__abs__() < 1e-5
    assert float(out["mean_ratio"]) == pytest.approx(1.0, abs=1e-5)


def test_time_limit_stops_with_a_summary_and_resumes(tmp_path):
    summary = PPOTrainer(_cfg(tmp_path, epochs=50, time_limit_s=1e-9)).train()
    assert summary["epochs"] == 1 and summary["target_epochs"] == 50 and summary["final_eval_reward"] is not None
    resumed = PPOTrainer(_cfg(tmp_path, epochs=2)).train()
    assert resumed["epochs"] == 2 and resumed["initial_eval_reward"] == summary["initial_eval_reward"]


def test_policy_module_is_deterministic_and_checked(tmp_path):
    trainer = PPOTrainer(_cfg(tmp_path, epochs=1))
    trainer.train()
    path = tmp_path / "run" / "checkpoints" / "last.pt"
    policy = load_ppo_policy(path, "cpu")
    td = make_env("cartpole_swingup", num_envs=4, seed=0, requires_grad=False).reset()
    a1 = policy(td.clone())["action"]
    a2 = policy(td.clone())["action"]
    assert torch.equal(a1, a2) and a1.abs().max() <= 1.0
    # the trainer's final evaluation policy gives the same actions
    assert torch.equal(trainer.policy(td.clone())["action"], a1)
    ckpt = torch.load(path, weights_only=False)
    assert ckpt["algorithm"] == "ppo" and {"actor", "obs_rms", "config"} <= set(ckpt)
    with pytest.raises(ValueError, match="obs_dim"):
        load_ppo_policy(path, ContinuousActionVecMockEnv())  # 7 observations, 7 actions
    torch.save({**ckpt, "algorithm": "shac"}, tmp_path / "shac.pt")
    with pytest.raises(ValueError, match="algorithm"):
        load_ppo_policy(tmp_path / "shac.pt")


def test_config_cli_and_validation(capsys):
    cfg = config_from_args(["--env", "ant", "--epochs", "7", "--hidden", "32,16", "--obs-clip", "none",
                            "--shared-network", "false", "--env-kwargs", '{"episode_length": 50}'],
                           config_cls=PPOConfig)
    assert isinstance(cfg, PPOConfig)
    assert cfg.env == "ant" and cfg.epochs == 7 and cfg.hidden == (32, 16) and cfg.obs_clip is None
    assert cfg.shared_network is False and cfg.env_kwargs == {"episode_length": 50}
    # DiffRL's rl_games Ant settings
    assert cfg.num_envs == 2048 and cfg.horizon == 32 and cfg.minibatch_size == 16384 and cfg.mini_epochs == 5
    assert (cfg.lr, cfg.kl_threshold, cfg.clip_epsilon, cfg.critic_coef) == (3e-4, 0.008, 0.2, 4.0)
    assert (cfg.gamma, cfg.lmbda, cfg.reward_scale, cfg.bounds_loss_coef, cfg.entropy_coef) == (
        0.99, 0.95, 0.01, 1e-4, 0.0)
    hum = PPOConfig.for_env("humanoid")
    assert hum.hidden == (256, 128, 64) and hum.num_envs == 1024 and hum.minibatch_size == 8192
    with pytest.raises(SystemExit):
        config_from_args(["--num-minibatches", "3", "--num-envs", "5", "--horizon", "1"], config_cls=PPOConfig)
    assert "num_minibatches=3 must divide num_envs * horizon = 5" in capsys.readouterr().err
    for bad, field in [(dict(num_minibatches=3, num_envs=5, horizon=1), "num_minibatches"),
                       (dict(num_envs=0), "num_envs"), (dict(lr=-1.0), "lr"), (dict(gamma=1.5), "gamma"),
                       (dict(lr_schedule="cosine"), "lr_schedule"), (dict(obs_clip=0.0), "obs_clip"),
                       (dict(hidden=()), "hidden"), (dict(min_lr=1.0, max_lr=0.1), "min_lr"),
                       (dict(critic_coef=float("nan")), "critic_coef"), (dict(clip_epsilon=1.5), "clip_epsilon"),
                       (dict(lr=1e-7), r"lr must lie in \[min_lr, max_lr\]"), (dict(hidden=64), "hidden"),
                       (dict(hidden=(64.7,)), "hidden"), (dict(gamma="0.9"), "gamma"),
                       (dict(init_log_std=True), "init_log_std"), (dict(obs_clip="5"), "obs_clip")]:
        with pytest.raises(ValueError, match=field):
            PPOConfig(**bad)


def test_example_script_writes_summary(tmp_path):
    out = tmp_path / "ex"
    cmd = [sys.executable, str(ROOT / "examples" / "train_ppo.py"), "--epochs", "2", "--num-envs", "8",
           "--horizon", "4", "--num-minibatches", "2", "--eval-envs", "2", "--seed", "3", "--device", "cpu",
           "--out", str(out), "--progress-bar", "false"]
    proc = run_ok(cmd, cwd=ROOT, timeout=600)
    printed = json.loads(proc.stdout)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["algorithm"] == "ppo" and summary["epochs"] == 2 and summary["seed"] == 3
    assert printed["final_eval_reward"] == summary["final_eval_reward"]
    assert summary["env_steps"] == 2 * 8 * 4 and summary["wall_clock_s"] > 0
    assert (out / "checkpoints" / "last.pt").is_file() and (out / "checkpoints" / "best_policy.pt").is_file()


if __name__ == "__main__":
    pytest.main([__file__, "-q"])

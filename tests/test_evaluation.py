"""Robustness evaluation on Cartpole (CPU): policy loading, sweeps, sharpness, the study and its CLI."""

from __future__ import annotations

import json
import re

import pytest
import torch
from subprocesses import run_ok

from torchrl_shac.envs import make_env
from torchrl_shac.evaluation import (
    action_noise_sweep,
    load_policy,
    physics_sweep,
    policy_sharpness,
    robustness_study,
    summarize,
)
from torchrl_shac.evaluation.__main__ import main as cli_main
from torchrl_shac.trainers import SHACConfig, SHACTrainer, evaluate_policy


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("policy")
    cfg = SHACConfig.for_env("cartpole_swingup", num_envs=8, horizon=8, epochs=3, eval_envs=4,
                             critic_minibatches=2, critic_iterations=2, logger="none", progress_bar=False,
                             out_dir=str(out), eval_interval=0)
    trainer = SHACTrainer(cfg)
    trainer.train()
    return trainer, out / "checkpoints" / "last.pt"


def test_loaded_policy_matches_the_trainers_deterministic_policy(trained):
    trainer, path = trained
    policy = load_policy(path)
    env_a = make_env("cartpole_swingup", num_envs=4, seed=5, requires_grad=False)
    env_b = make_env("cartpole_swingup", num_envs=4, seed=5, requires_grad=False)
    from torchrl.envs import TransformedEnv

    ret_loaded = evaluate_policy(env_a, policy, max_steps=30)
    trainer_env = TransformedEnv(env_b, trainer.eval_obs_norm.clone())
    ret_trainer = evaluate_policy(trainer_env, trainer.actor, max_steps=30)
    torch.testing.assert_close(ret_loaded, ret_trainer)


def test_noise_sweep_zero_noise_equals_plain_evaluation(trained):
    _, path = trained
    policy = load_policy(path)
    sweep = action_noise_sweep("cartpole_swingup", policy, [0.0, 0.3], rollouts=4, seed=2, max_steps=25)
    assert sweep.shape == (2, 4)
    plain = evaluate_policy(make_env("cartpole_swingup", num_envs=8, seed=2, requires_grad=False), policy,
                            max_steps=25)
    torch.testing.assert_close(sweep[0], plain[:4])
    assert not torch.equal(sweep[1], plain[4:]), "noise must change the returns"


def test_physics_sweep_grid_shape_and_effect(trained):
    _, path = trained
    policy = load_policy(path)
    grid = {"gravity": [0.0, 9.81], "pole_mass": [5.0, 10.0, 20.0]}
    out = physics_sweep("cartpole_swingup", policy, grid, rollouts=2, max_steps=20)
    assert out.shape == (2, 3, 2)
    assert not torch.allclose(out[0], out[1])
    # each cell is the plain evaluation of the env at that cell's parameters (the axes are not
    # swapped): without initial-state noise every rollout of a cell is the same episode
    fixed = physics_sweep("cartpole_swingup", policy, grid, rollouts=2, max_steps=20,
                          env_kwargs={"stochastic_init": False})
    for i in range(2):
        for j in range(3):
            env = make_env("cartpole_swingup", num_envs=2, requires_grad=False, stochastic_init=False)
            env.set_physics_params(gravity=grid["gravity"][i], pole_mass=grid["pole_mass"][j])
            torch.testing.assert_close(fixed[i, j], evaluate_policy(env, policy, max_steps=20), msg=str((i, j)))
    assert len({round(v, 3) for v in fixed[..., 0].flatten().tolist()}) == 6, "the six cells differ"
    with pytest.raises(ValueError, match="contact_mu"):
        physics_sweep("cartpole_swingup", policy, {"contact_mu": [0.5]}, rollouts=1, max_steps=2)


def test_summarize():
    a = torch.tensor([[1.0, 3.0]])  # one point, two rollouts
    b = torch.tensor([[5.0, 7.0]])
    s = summarize([a, b])
    assert s["mean"].tolist() == [4.0]
    assert s["std"].item() == pytest.approx(torch.tensor([1.0, 3, 5, 7]).std(unbiased=False).item())
    assert s["std_of_policy_means"].item() == pytest.approx(2.0)


def test_sharpness_is_zero_at_rho_zero_and_adversarial_beats_random(trained):
    _, path = trained
    policy = load_policy(path)
    before = [p.detach().clone() for p in policy.actor.parameters()]
    zero = policy_sharpness("cartpole_swingup", policy, rho=0.0, horizon=8, warmup=4, num_envs=8, num_random=2,
                            ascent_steps=1)
    assert zero["random_worst_increase"] == pytest.approx(0.0, abs=1e-6)
    assert zero["adversarial_increase"] == pytest.approx(0.0, abs=1e-6)
    out = policy_sharpness("cartpole_swingup", policy, rho=0.1, horizon=8, warmup=4, num_envs=8, num_random=8,
                           ascent_steps=2)
    assert out["adversarial_increase"] > out["random_mean_increase"]
    assert out["adversarial_increase"] > 0
    for p, q in zip(policy.actor.parameters(), before, strict=True):
        assert torch.equal(p, q), "the policy's weights are restored"


def test_robustness_study_and_cli(trained, tmp_path, capsys):
    _, path = trained
    res = robustness_study("cartpole_swingup", {"SHAC": [path, path]}, tmp_path / "study", rollouts=3,
                           noise_levels=[0.0, 0.25, 0.5], sharpness_rho=0.05, max_steps=15, progress_bar=False)
    assert len(res["algorithms"]["SHAC"]["noise"]["mean"]) == 3
    # the study's numbers are the sweeps' (same seed), summarised over its policies
    sweep = action_noise_sweep("cartpole_swingup", load_policy(path), [0.0, 0.25, 0.5], rollouts=3, seed=0,
                               max_steps=15)
    want = summarize([sweep, sweep])
    assert res["algorithms"]["SHAC"]["noise"]["mean"] == pytest.approx(want["mean"].tolist(), rel=1e-5)
    assert res["algorithms"]["SHAC"]["noise"]["std"] == pytest.approx(want["std"].tolist(), rel=1e-5, abs=1e-6)
    sharp = policy_sharpness("cartpole_swingup", load_policy(path), rho=0.05, seed=0)
    assert res["algorithms"]["SHAC"]["sharpness"]["adversarial_increase"] == pytest.approx(
        sharp["adversarial_increase"], rel=1e-4, abs=1e-7)
    for name in ["results.json", "report.md", "cartpole_swingup_action_noise.png", "cartpole_swingup_action_noise.csv"]:
        assert (tmp_path / "study" / name).is_file(), name
    report = (tmp_path / "study" / "report.md").read_text()
    assert "Reward vs action noise" in report and "Measured sharpness" in report
    cli_main(["--env", "cartpole_swingup", "--policy", f"SHAC={path}", "--out", str(tmp_path / "cli"),
              "--rollouts", "2", "--noise-levels", "0,0.5", "--max-steps", "10", "--sharpness-rho", "-1",
              "--no-progress-bar"])
    data = json.loads((tmp_path / "cli" / "results.json").read_text())
    assert data["noise_levels"] == [0.0, 0.5]
    with pytest.raises(SystemExit):
        cli_main(["--env", "cartpole_swingup", "--policy", "no_equals_sign", "--out", str(tmp_path / "x")])
    assert "--policy 'no_equals_sign': expected LABEL=PATH" in capsys.readouterr().err
    # a machine without matplotlib still writes results and a report; figures are redrawn later
    import sys

    study = tmp_path / "study"
    (study / "cartpole_swingup_action_noise.png").unlink()
    code = ("import sys; sys.modules['matplotlib'] = None\n"
            "from torchrl_shac.evaluation import write_figures_and_report\n"
            f"write_figures_and_report({str(study)!r})")
    done = run_ok([sys.executable, "-c", code], timeout=300)
    assert "no figures" in done.stderr and not (study / "cartpole_swingup_action_noise.png").exists()
    assert "Reward vs action noise" in (study / "report.md").read_text()
    from torchrl_shac.evaluation.__main__ import console_main

    assert console_main(["--replot", str(study)]) is None  # the console script exits with status 0
    assert (study / "cartpole_swingup_action_noise.png").is_file()
    assert "![noise]" in (study / "report.md").read_text()


def test_reproduce_paper_quick_end_to_end(tmp_path, monkeypatch, capsys):
    """One command trains SHAC, SHAC-ASAM, PPO (and a rho sweep), runs the study and writes the report."""
    import os
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "paper"
    args = ["--env", "cartpole_swingup", "--quick", "--seeds", "1", "--rho-sweep", "0.5", "--out", str(out),
            "--jobs", "2"]
    # two trainings at once on a 2-core machine: one torch thread each (with two each, they ran ~20x slower)
    run_ok([sys.executable, str(root / "examples" / "reproduce_paper.py"), *args], cwd=root, timeout=900,
           env={**os.environ, "OMP_NUM_THREADS": "1"})
    report = (out / "report.md").read_text()
    for section in ["Reward vs action noise", "Measured sharpness", "rho sweep", "Training time", "PPO", "SHAC-ASAM"]:
        assert section in report, section
    results = json.loads((out / "results.json").read_text())
    assert set(results["algorithms"]) == {"SHAC", "SHAC-ASAM (rho=0.75)", "PPO"}
    # a second call finds every run finished and retrains nothing: the same command, in this process, up to
    # the end of its training step (run_all prints "+ <command>" for each run it starts; the study that
    # follows is the one checked above)
    mod = _reproduce_paper_module()
    summaries, train = [], mod.run_all

    class Trained(Exception):
        pass

    def run_all_then_stop(jobs, max_parallel):
        summaries.extend(train(jobs, max_parallel))
        raise Trained

    monkeypatch.setattr(mod, "run_all", run_all_then_stop)
    capsys.readouterr()
    with pytest.raises(Trained):
        mod.main(args)
    assert "train_shac" not in capsys.readouterr().out
    assert len(summaries) == 4 and all(s["epochs"] == s["target_epochs"] for s in summaries)


def test_degradation_is_relative_to_each_algorithms_nominal_cell():
    from torchrl_shac.evaluation import degradation

    grid = [[50.0, 60.0, 70.0], [80.0, 100.0, 90.0], [40.0, 95.0, 85.0]]
    results = {"env": "ant", "noise_levels": [0.0, 0.25, 0.5], "friction": [0.25, 0.75, 1.5],
               "ke": [2e4, 4e4, 8e4], "kd": [5e3, 1e4, 2e4],
               "algorithms": {"A": {"noise": {"mean": [200.0, 150.0, 100.0]},
                                    "friction": {"mean": [150.0, 200.0, 190.0]}, "contact": {"mean": grid}},
                              "B": {"noise": {"mean": [10.0, 10.0, 11.0]}}}}
    d = degradation(results)  # no "nominal" stored: Ant's class constants (ke 4e4, kd 1e4, mu 0.75)
    assert d["A"] == pytest.approx({"noise_max": -0.5, "friction_worst": -0.25, "contact_mean": 670 / 900 - 1,
                                    "contact_worst": -0.6})
    assert d["B"] == pytest.approx({"noise_max": 0.1})


def test_reproduce_paper_reports_failed_runs(tmp_path):
    """A training run that fails is named in the error (the others still run)."""
    mod = _reproduce_paper_module()
    jobs = [("train_shac.py", tmp_path / "bad", ["--env", "cartpole_swingup", "--num-envs", "0"])]
    with pytest.raises(RuntimeError, match="num-envs 0"):
        mod.run_all(jobs, 2)


def test_reproduce_paper_shares_the_cpu_threads_between_its_runs(monkeypatch):
    mod = _reproduce_paper_module()
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setattr(mod.os, "cpu_count", lambda: 8)
    assert mod.child_env(2)["OMP_NUM_THREADS"] == "4" and mod.child_env(16)["OMP_NUM_THREADS"] == "1"
    monkeypatch.setenv("OMP_NUM_THREADS", "3")  # the user's choice is kept
    assert mod.child_env(2)["OMP_NUM_THREADS"] == "3"


def test_reproduce_paper_mps_without_the_service_says_so(monkeypatch):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / "reproduce_paper.py"
    spec = importlib.util.spec_from_file_location("reproduce_paper", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    monkeypatch.setattr(mod.shutil, "which", lambda name: None)
    with pytest.raises(SystemExit, match="nvidia-cuda-mps-control is not on PATH"), mod.mps_service(True):
        pass
    with mod.mps_service(False):  # off: nothing to start
        pass



def test_plot_noise_curves_script(tmp_path):
    """docs/data/plot_noise_curves.py draws the stored studies' noise curves under chosen labels."""
    import importlib.util
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("plot_noise_curves", root / "docs/data/plot_noise_curves.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    s9 = root / "docs/data/h200_2026-12-13_s9/study_rho"
    out = script.main(["--results", str(root / "docs/data/h200_2026-12-12_s7/study_ant/results.json"), "SHAC=SHAC",
                       "--results", str(s9 / "b/results.json"), "--out", str(tmp_path / "n.png")])
    assert Path(out).is_file()
    out = script.main(["--sweep", "friction", "--results", str(s9 / "b/results.json"),
                       "--out", str(tmp_path / "f.png")])
    assert Path(out).is_file()
    s10 = root / "docs/data/h100_2026-12-13_s10"  # a study's CSVs in place of its results.json
    out = script.main(["--sweep", "friction", "--results", str(s10 / "study_humanoid_ppo/humanoid_friction.csv"),
                       "--results", str(s10 / "study_humanoid_shac/humanoid_friction.csv"), "SHAC=SHAC (GPU)",
                       "--out", str(tmp_path / "c.png")])
    assert Path(out).is_file()
    with pytest.raises(SystemExit, match="contact_mu"):
        script.main(["--sweep", "friction", "--results", str(s10 / "study_humanoid_ppo/humanoid_action_noise.csv"),
                     "--out", str(tmp_path / "x.png")])


if __name__ == "__main__":
    pytest.main([__file__, "-q"])


def test_degradation_takes_the_noise_levels_by_value():
    """``noise_max`` compares the largest noise with the smallest, whatever their order."""
    from torchrl_shac.evaluation import degradation

    results = {"env": "cartpole_swingup", "noise_levels": [0.5, 0.0, 0.25], "friction": [], "ke": [], "kd": [],
               "algorithms": {"A": {"noise": {"mean": [100.0, 200.0, 150.0]}}}}
    assert degradation(results)["A"] == pytest.approx({"noise_max": -0.5})


def test_robustness_study_checks_its_arguments_before_any_sweep(tmp_path):
    """Bad arguments fail at once, naming the argument, not after the sweeps (no checkpoint is read)."""
    ok = {"SHAC": [tmp_path / "never_loaded.pt"]}
    cases = [({"SHAC": []}, {}, r"policies\['SHAC'\] must be a non-empty list"),
             (ok, {"friction": [0.0, 0.5]}, "friction values must be finite and > 0"),
             (ok, {"contact_factors": [-1.0, 1.0]}, "contact_factors values"),
             (ok, {"noise_levels": [0.0, 1.5]}, r"noise_levels must be .* in \[0, 1\]"),
             (ok, {"rollouts": 0}, "rollouts must be a positive int"),
             (ok, {"sharpness_rho": float("nan")}, "sharpness_rho must be a finite float >= 0 or None")]
    for policies, kw, match in cases:
        with pytest.raises(ValueError, match=match):
            robustness_study("cartpole_swingup", policies, tmp_path / "study", progress_bar=False, **kw)
    assert not (tmp_path / "study").exists()


def test_cli_collects_the_paths_of_a_repeated_label(monkeypatch, tmp_path, capsys):
    import torchrl_shac.evaluation.__main__ as cli

    seen = {}
    monkeypatch.setattr(cli, "robustness_study", lambda env, policies, out, **kw: seen.update(policies))
    monkeypatch.chdir(tmp_path)
    for name in ("s0.pt", "s1.pt", "s2.pt", "p0.pt"):
        (tmp_path / name).write_bytes(b"")
    cli_main(["--env", "cartpole_swingup", "--policy", "SHAC=s0.pt", "--policy", "SHAC=s1.pt,s2.pt",
              "--policy", "PPO=p0.pt", "--out", str(tmp_path)])
    assert seen == {"SHAC": ["s0.pt", "s1.pt", "s2.pt"], "PPO": ["p0.pt"]}
    with pytest.raises(SystemExit):
        cli_main(["--env", "cartpole_swingup", "--policy", "SHAC=", "--out", str(tmp_path)])
    assert "--policy 'SHAC=': needs a label and at least one path" in capsys.readouterr().err
    # what would otherwise fail only when the sweeps reach it is a usage error up front
    seen.clear()
    for argv, match in [(["--env", "no_such_env"], "unknown env 'no_such_env'"),
                        (["--device", "tpu"], "device='tpu' is not a valid torch device"),
                        (["--max-steps", "0"], "--max-steps must be >= 1"),
                        (["--sharpness-rho", "nan"], "--sharpness-rho must be finite"),
                        (["--policy", "SHAC=missing.pt"], r"--policy: no checkpoint file at \['missing.pt'\]")]:
        base = {"--env": "cartpole_swingup", "--policy": "SHAC=s0.pt", "--out": str(tmp_path)}
        base.update(dict(zip(argv[::2], argv[1::2], strict=True)))
        with pytest.raises(SystemExit):
            cli_main([x for kv in base.items() for x in kv])
        assert re.search(match, capsys.readouterr().err), match
    assert not seen, "no study ran"


def test_sharpness_rejects_a_nan_radius():
    with pytest.raises(ValueError, match="rho must be a finite float >= 0"):
        policy_sharpness("cartpole_swingup", None, rho=float("nan"))


def test_sharpness_checks_its_arguments(trained):
    _, path = trained
    policy = load_policy(path)
    with pytest.raises(ValueError, match="eta must be > 0 with adaptive=True"):
        policy_sharpness("cartpole_swingup", policy, eta=0.0)
    with pytest.raises(ValueError, match="horizon must be an int >= 1"):
        policy_sharpness("cartpole_swingup", policy, horizon=0)
    with pytest.raises(ValueError, match="ascent_steps must be an int >= 0"):
        policy_sharpness("cartpole_swingup", policy, ascent_steps=-1)
    with pytest.raises(ValueError, match=r"env_kwargs must not set \['requires_grad', 'seed'\]"):
        policy_sharpness("cartpole_swingup", policy, env_kwargs={"seed": 3, "requires_grad": False})
    with pytest.raises(ValueError, match="policy must have an `actor` module"):
        policy_sharpness("cartpole_swingup", policy.actor)


def test_sharpness_window_counts_rewards_up_to_the_episode_end(trained):
    """A world's rewards after its episode ended inside the window do not count (as in evaluate_policy)."""
    _, path = trained
    policy = load_policy(path)
    kw = dict(rho=0.0, warmup=0, num_envs=4, num_random=0, ascent_steps=0, env_kwargs={"episode_length": 5})
    full = policy_sharpness("cartpole_swingup", policy, horizon=5, **kw)["base_loss"]
    longer = policy_sharpness("cartpole_swingup", policy, horizon=9, **kw)["base_loss"]
    assert longer == pytest.approx(full * 5 / 9, rel=1e-5)


def test_evaluate_policy_counts_the_first_episode_only(trained):
    _, path = trained
    policy = load_policy(path)
    ret = evaluate_policy(make_env("cartpole_swingup", num_envs=3, seed=4, episode_length=3, requires_grad=False),
                          policy, max_steps=10)
    env = make_env("cartpole_swingup", num_envs=3, seed=4, episode_length=3, requires_grad=False)
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        roll = env.rollout(3, policy, break_when_any_done=False)
    assert roll["next", "done"][:, -1].all()
    torch.testing.assert_close(ret, roll["next", "reward"].sum((1, 2)))


def _reproduce_paper_module():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / "reproduce_paper.py"
    spec = importlib.util.spec_from_file_location("reproduce_paper", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_reproduce_paper_skips_only_runs_trained_as_asked(tmp_path):
    """A finished run counts only if it was trained with the job's arguments (a --quick run, or
    another rho, in the same folder is not the run asked for)."""
    mod = _reproduce_paper_module()
    summary = {"epochs": 3, "target_epochs": 3, "config": {"env": "cartpole_swingup", "epochs": 3, "rho": 0.75,
                                                           "num_envs": 8, "obs_norm": True, "actor_hidden": [64, 64],
                                                           "device": "cuda:0"}}
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    asked = ["--env", "cartpole_swingup", "--device", "cpu", "--epochs", "3", "--rho", "0.75", "--num-envs", "8",
             "--obs-norm", "true", "--actor-hidden", "64,64"]
    assert mod.finished(tmp_path, asked) == summary, "the device may differ"
    for name, value in [("--epochs", "2000"), ("--rho", "0.5"), ("--num-envs", "64"), ("--obs-norm", "false"),
                        ("--actor-hidden", "32,32")]:
        other = [*asked]
        other[other.index(name) + 1] = value
        assert mod.finished(tmp_path, other) is None, name


def test_reproduce_paper_checks_its_arguments_first(capsys):
    mod = _reproduce_paper_module()
    for argv, match in [(["--seeds", "0"], "--seeds must be >= 1"), (["--rollouts", "0"], "--rollouts must be >= 1"),
                        (["--epochs", "0"], "--epochs must be >= 1"), (["--rho-sweep", "0.5", "0.5"], "twice"),
                        (["--rho", "inf"], "must be finite and >= 0"), (["--env", "antt"], "unknown env 'antt'"),
                        (["--device", "cuda:0"] if not torch.cuda.is_available() else ["--device", "tpu"], "device="),
                        (["--mps"], "--mps shares one GPU")]:
        with pytest.raises(SystemExit):
            mod.main(["--env", "cartpole_swingup", *argv])
        assert match in capsys.readouterr().err, argv


def test_wrong_checkpoint_files_are_named_in_the_error(tmp_path):
    from torchrl_shac.trainers.checkpoint import load_checkpoint, save_checkpoint

    truncated = tmp_path / "truncated.pt"
    save_checkpoint({"x": torch.zeros(100)}, truncated)
    truncated.write_bytes(truncated.read_bytes()[:50])
    with pytest.raises(ValueError, match=r"truncated\.pt is not a readable checkpoint"):
        load_checkpoint(truncated)
    tensor = tmp_path / "tensor.pt"
    torch.save(torch.zeros(3), tensor)
    with pytest.raises(ValueError, match=r"tensor\.pt holds a Tensor"):
        load_checkpoint(tensor)
    plain = tmp_path / "plain.pt"
    save_checkpoint({"weight": torch.zeros(3)}, plain)
    with pytest.raises(ValueError, match=r"plain\.pt is not a policy checkpoint.*best_policy\.pt"):
        load_policy(plain)
    assert not list(tmp_path.glob("*.tmp")), "no temporary file is left behind"

"""ActorWindow: SHAC's actor pass without host synchronisation (CPU; the CUDA-graph replay is in test_gpu.py)."""

from __future__ import annotations

import pytest
import torch
from host_reads import HostReads
from tensordict import TensorDict
from torchrl.envs import TransformedEnv
from torchrl.objectives import ValueEstimators

from torchrl_shac.envs import list_envs, make_env
from torchrl_shac.modules import make_shac_actor, make_shac_critic
from torchrl_shac.objectives import SHACLoss
from torchrl_shac.trainers.actor_window import ActorWindow, _load_static, _static_copy
from torchrl_shac.transforms import StandardObservationNorm


def _parts(name: str, num_envs: int = 4, episode_length: int = 3, *, device: str = "cpu", hidden=(16,), **env_kwargs):
    """A normalised env, SHAC actor and loss, as the trainer builds them (also used by test_gpu.py)."""
    base = make_env(name, num_envs=num_envs, device=device, seed=0, episode_length=episode_length, **env_kwargs)
    obs_dim = base.observation_spec["observation"].shape[-1]
    norm = StandardObservationNorm(torch.zeros(obs_dim, device=device), torch.ones(obs_dim, device=device),
                                   in_keys=["observation"], out_keys=["observation_norm"])
    env = TransformedEnv(base, norm)
    actor = make_shac_actor(obs_dim, base.action_dim, hidden, obs_key="observation_norm").to(device)
    loss = SHACLoss(actor, make_shac_critic(obs_dim, hidden, obs_key="observation_norm")).to(device)
    loss.make_value_estimator(ValueEstimators.TDLambda, gamma=0.99, lmbda=0.95)
    return env, actor, loss


@pytest.mark.parametrize("name", [n for n in ["cartpole_swingup", "ant", "humanoid", "hopper", "cheetah"]
                                  if n in list_envs()])
def test_window_neither_reads_nor_uploads(name):
    """No device-to-host read and no tensor from host data in a window with resets inside it (either
    would stall the GPU, and a CUDA graph can capture neither), on every env."""
    env, actor, loss = _parts(name, num_envs=2, episode_length=2)
    window = ActorWindow(env, actor, loss, horizon=4)
    start = env.reset()
    window(start)  # lazy initialisations
    with HostReads() as reads:
        data, _, last = window(start)
    assert reads.count == 0, reads.sites
    assert reads.uploads == 0, reads.upload_sites
    assert bool(data["next", "truncated"].any()), "the window must reset worlds for the test to mean anything"


def test_window_resets_done_worlds_and_matches_its_loss():
    env, actor, loss = _parts("cartpole_swingup", num_envs=4, episode_length=3)
    window = ActorWindow(env, actor, loss, horizon=8)
    start = env.reset()
    gen = env.base_env._generator
    cpu, env_state = torch.get_rng_state(), gen.get_state()
    data, loss_actor, last = window(start)
    grads = [p.grad.clone() for p in actor.parameters()]
    # episodes of 3 steps: truncated at steps 3 and 6, and the step count restarts after each
    assert data["next", "truncated"][:, [2, 5], 0].all() and not data["next", "truncated"][:, [0, 1, 3, 4], 0].any()
    assert torch.equal(data["step_count"][:, :4, 0], torch.tensor([[0, 1, 2, 0]] * 4))
    assert not bool(last["done"].any()) and torch.equal(last["step_count"], torch.full((4, 1), 2))
    assert "observation_norm" in last.keys(), "the reset worlds' observations are normalised too"
    # the pass is the actor loss of its own rollout, backpropagated
    torch.set_rng_state(cpu)
    gen.set_state(env_state)
    actor.zero_grad(set_to_none=True)
    rollout, _ = window.rollout(start)
    again = loss.loss_actor(rollout)
    again.backward()
    assert torch.equal(again.detach(), loss_actor)
    for p, g in zip(actor.parameters(), grads, strict=True):
        assert torch.equal(p.grad, g) and g.abs().sum() > 0


def test_window_replays_its_noise_from_the_same_random_state():
    """What SHAC-ASAM's second pass relies on: the same start and random state, the same window."""
    env, actor, loss = _parts("cartpole_swingup", episode_length=3)
    window = ActorWindow(env, actor, loss, horizon=6)
    start = env.reset()
    gen = env.base_env._generator
    cpu, env_state = torch.get_rng_state(), gen.get_state()
    a, _, last_a = window(start)
    torch.set_rng_state(cpu)
    gen.set_state(env_state)
    b, _, last_b = window(start)
    assert torch.equal(a["action"], b["action"]) and torch.equal(last_a["observation"], last_b["observation"])


def test_window_start_with_extra_entries():
    """A start that carries other entries (e.g. an older checkpoint's policy outputs) is accepted; every
    step of the rollout then has the same entries."""
    env, actor, loss = _parts("cartpole_swingup")
    window = ActorWindow(env, actor, loss, horizon=4)
    start = env.reset()
    start["value_target"] = torch.zeros(4, 1)
    data, _, last = window(start)
    assert data.batch_size == (4, 4) and "value_target" not in data.keys()
    assert set(window.start_keys) <= set(last.keys(True, True)), "a window's end is the next one's start"


def test_window_argument_errors():
    env, actor, loss = _parts("cartpole_swingup")
    with pytest.raises(ValueError, match="horizon"):
        ActorWindow(env, actor, loss, horizon=0)
    from torchrl.testing.mocking_classes import ContinuousActionVecMockEnv  # an EnvBase without reset_done

    with pytest.raises(TypeError, match="WarpEnv"):
        ActorWindow(ContinuousActionVecMockEnv(), actor, loss, horizon=4)


def _replay_on_the_cpu(window: ActorWindow) -> None:
    """Make ``window`` take its CUDA-graph path on the CPU: the "capture" runs the pass on static
    buffers, and each "replay" re-runs it and writes the results into those same buffers, as a
    replayed graph does. What this checks is the path's bookkeeping (static start, gradients
    re-attached after an optimiser dropped them, outputs copied out, SHAC-ASAM's second pass)."""

    def capture(start):
        static_start = _static_copy(start.select(*window.start_keys))
        for p in window.params:
            p.grad = None
        # a capture draws no random numbers (graph-safe generators advance only when it is replayed)
        gen = window.base_env._generator
        cpu, env_state = torch.get_rng_state(), gen.get_state()
        rollout, loss, last = window._pass(static_start)
        torch.set_rng_state(cpu)
        gen.set_state(env_state)
        grads = [p.grad for p in window.params]

        class Replay:
            def replay(self):
                for p in window.params:
                    p.grad = None
                r, l_, la = window._pass(static_start)
                rollout.update_(r)
                loss.copy_(l_)
                last.update_(la)
                for buf, p in zip(grads, window.params, strict=True):
                    buf.copy_(p.grad)
                    p.grad = buf

        window._graph = Replay()
        window._static = {"start": static_start, "rollout": rollout, "loss": loss, "last": last, "grads": grads}

    window.cuda_graph = True
    window._warm_up = window._pass
    window._capture = capture


@pytest.mark.parametrize("optimizer", ["adam", "asam"])
def test_trainer_on_the_graph_path_equals_the_eager_trainer(tmp_path, optimizer):
    """The trainer through the window's replay path (emulated on the CPU) ends bit for bit where the
    eager trainer ends, SHAC-ASAM's second pass and episode ends inside the windows included."""
    from torchrl_shac.trainers import SHACConfig, SHACTrainer

    def run(graph_path: bool):
        cfg = SHACConfig.for_env("cartpole_swingup", num_envs=4, horizon=6, epochs=5, eval_envs=2,
                                 critic_minibatches=2, optimizer=optimizer, rho=0.2, logger="none",
                                 progress_bar=False, out_dir=str(tmp_path / str(graph_path)), eval_interval=0,
                                 env_kwargs={"episode_length": 5})
        tr = SHACTrainer(cfg)
        if graph_path:
            _replay_on_the_cpu(tr.window)
        tr.train()
        assert (tr.window._graph is not None) == graph_path
        return torch.cat([p.detach().reshape(-1) for p in tr.actor.parameters()]), tr._carried

    (a, carried_a), (b, carried_b) = run(True), run(False)
    assert torch.equal(a, b)
    assert torch.equal(carried_a["observation"], carried_b["observation"])


def test_static_buffers_are_dense_and_checked():
    expanded = torch.zeros(3).expand(4, 3)
    td = TensorDict({"a": expanded, "b": {"c": torch.arange(4)}}, [4])
    static = _static_copy(td)
    assert static["a"].is_contiguous() and static["a"].data_ptr() != expanded.data_ptr()
    _load_static(static, TensorDict({"a": torch.ones(4, 3), "b": {"c": torch.ones(4, dtype=torch.int64)}}, [4]))
    assert torch.equal(static["a"], torch.ones(4, 3))
    assert torch.equal(static["b", "c"], torch.ones(4, dtype=torch.int64))
    with pytest.raises(KeyError, match="lacks"):
        _load_static(static, TensorDict({"a": torch.ones(4, 3)}, [4]))


if __name__ == "__main__":
    pytest.main([__file__, "-q"])

"""The Gymnasium adapter: registration, spaces, arrays, seeding and the exact autoreset semantics.

Autoreset is checked two ways: against hand-written expectations on a deterministic Cartpole
(``stochastic_init=False``), and step by step against Gymnasium's own ``SyncVectorEnv`` of
one-world envs (``gymnasium.make_vec(..., vectorization_mode="sync")``), which is Gymnasium's
reference implementation of each :class:`gymnasium.vector.AutoresetMode`.
"""

from __future__ import annotations

import math
import sys
import warnings

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env, data_equivalence
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from subprocesses import run_ok
from torchrl.envs import TransformedEnv

import torchrl_shac  # noqa: F401  (registers the ids)
from torchrl_shac.envs import make_env
from torchrl_shac.gym import GYMNASIUM_IDS, WarpGymEnv, WarpVectorEnv
from torchrl_shac.transforms import NoisyActionTransform

CARTPOLE = "torchrl_shac/CartpoleSwingUp-v0"
# the nominal start of Cartpole (x, x_dot, sin(theta), cos(theta), theta_dot) with theta = pi
START_OBS = np.array([0.0, 0.0, math.sin(math.pi), -1.0, 0.0], dtype=np.float32)


def _det_vec(num_envs: int = 3, episode_length: int = 2, **kwargs) -> WarpVectorEnv:
    return gymnasium.make_vec(
        CARTPOLE, num_envs=num_envs, episode_length=episode_length, stochastic_init=False, seed=0, **kwargs
    )


# ---------------------------------------------------------------------------------------------- registration
def test_import_registers_ids_without_heavy_imports():
    # the registration itself imports only gymnasium (this checks the package import, which at the time of
    # writing imports nothing else; Newton in particular must stay lazy: Ant and Humanoid load on first use)
    code = (
        "import sys, gymnasium, torchrl_shac\n"
        "ids = [i for i in gymnasium.registry if i.startswith('torchrl_shac/')]\n"
        "print(sorted(ids), 'newton' in sys.modules, 'torchrl_shac.gym.vector_env' in sys.modules)\n"
    )
    out = run_ok([sys.executable, "-c", code], timeout=120)
    assert out.stdout.strip() == f"{sorted(GYMNASIUM_IDS)} False False"
    assert set(GYMNASIUM_IDS) == {"torchrl_shac/CartpoleSwingUp-v0", "torchrl_shac/Ant-v0", "torchrl_shac/Humanoid-v0"}


def test_specs_point_to_lazy_entry_points():
    for env_id, name in GYMNASIUM_IDS.items():
        spec = gymnasium.spec(env_id)
        assert spec.vector_entry_point == "torchrl_shac.gym.vector_env:make_vector_env"
        assert spec.entry_point == "torchrl_shac.gym.vector_env:make_gym_env"
        assert spec.kwargs == {"env_name": name}
        assert spec.max_episode_steps is None  # the env truncates by itself


def test_make_vec_builds_the_batched_env():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # make_vec warns on a missing/invalid autoreset_mode
        envs = gymnasium.make_vec(CARTPOLE, num_envs=4, seed=0)
    assert isinstance(envs, WarpVectorEnv) and envs.num_envs == 4
    assert envs.torchrl_env.batch_size == torch.Size([4])
    assert envs.torchrl_env.requires_grad is False
    assert envs.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert envs.spec.id == CARTPOLE and envs.spec.kwargs["num_envs"] == 4
    assert "CartpoleSwingUp" in repr(envs)
    envs.close()
    assert envs.closed


# ---------------------------------------------------------------------------------------------- spaces and arrays
def test_spaces_and_numpy_arrays():
    envs = gymnasium.make_vec(CARTPOLE, num_envs=3, seed=0)
    assert envs.single_observation_space == gymnasium.spaces.Box(-np.inf, np.inf, (5,), np.float32)
    assert envs.single_action_space == gymnasium.spaces.Box(-1.0, 1.0, (1,), np.float32)
    assert envs.observation_space.shape == (3, 5) and envs.action_space.shape == (3, 1)
    assert envs.observation_space.dtype == np.float32 and envs.action_space.dtype == np.float32
    obs, info = envs.reset(seed=0)
    assert info == {}
    assert isinstance(obs, np.ndarray) and obs.dtype == np.float32 and obs in envs.observation_space
    obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())
    assert obs in envs.observation_space
    assert reward.shape == (3,) and reward.dtype == np.float32
    assert terminated.shape == truncated.shape == (3,)
    assert terminated.dtype == truncated.dtype == np.bool_
    assert info == {}
    # returned arrays are copies: editing them does not touch the env
    obs[:] = 123.0
    assert not np.allclose(envs.tensordict["observation"].numpy(), 123.0)


def test_torch_arrays():
    envs = gymnasium.make_vec(CARTPOLE, num_envs=3, seed=0, array_type="torch")
    obs, _ = envs.reset(seed=0)
    assert isinstance(obs, torch.Tensor) and obs.dtype == torch.float32 and obs.device == envs.device
    out = envs.step(torch.zeros(3, 1))
    obs, reward, terminated, truncated, info = out
    assert all(isinstance(x, torch.Tensor) for x in out[:4])
    assert reward.shape == (3,) and terminated.dtype == torch.bool and truncated.dtype == torch.bool
    assert not obs.requires_grad
    # numpy actions work in torch mode too, and both modes agree
    np_envs = gymnasium.make_vec(CARTPOLE, num_envs=3, seed=0)
    np_obs, _ = np_envs.reset(seed=0)
    np_out = np_envs.step(np.zeros((3, 1), dtype=np.float32))
    torch.testing.assert_close(obs, torch.from_numpy(np_out[0]))
    obs2, *_ = envs.step(np.full((3, 1), 0.5, dtype=np.float32))
    np_obs2, *_ = np_envs.step([[0.5], [0.5], [0.5]])  # nested lists are accepted
    torch.testing.assert_close(obs2, torch.from_numpy(np_obs2))


def test_seeding_is_deterministic():
    envs = gymnasium.make_vec(CARTPOLE, num_envs=4)
    actions = np.linspace(-1, 1, 4, dtype=np.float32)[:, None]

    def episode(seed):
        obs, _ = envs.reset(seed=seed)
        steps = [envs.step(actions) for _ in range(3)]
        return [obs, *[s[:4] for s in steps]]

    first, again, other = episode(7), episode(7), episode(8)
    assert data_equivalence(first, again, exact=True)
    assert not data_equivalence(first[0], other[0])
    # reset() without a seed continues the stream deterministically
    envs.reset(seed=3)
    a, _ = envs.reset()
    envs.reset(seed=3)
    b, _ = envs.reset()
    assert data_equivalence(a, b, exact=True)
    assert envs.np_random_seed == 3


# ---------------------------------------------------------------------------------------------- autoreset semantics
def test_next_step_autoreset_exact():
    envs = _det_vec(num_envs=3, episode_length=2)
    assert envs.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    obs, _ = envs.reset()
    np.testing.assert_allclose(obs, np.tile(START_OBS, (3, 1)), atol=1e-6)
    push = np.array([[1.0], [-1.0], [0.0]], dtype=np.float32)
    o1, r1, te1, tr1, _ = envs.step(push)
    assert not te1.any() and not tr1.any() and (r1 != 0).all()
    o2, r2, te2, tr2, _ = envs.step(push)
    # the last step of the episode: its own observation and reward, truncated
    assert not te2.any() and tr2.all() and (r2 != 0).all()
    assert not np.allclose(o2, START_OBS)
    assert envs.tensordict["step_count"].flatten().tolist() == [2, 2, 2]
    # the next step ignores the actions and resets: first observation, reward 0, not done
    o3, r3, te3, tr3, _ = envs.step(np.array([[1.0], [0.3], [-1.0]], dtype=np.float32))
    np.testing.assert_allclose(o3, np.tile(START_OBS, (3, 1)), atol=1e-6)
    assert (r3 == 0).all() and not te3.any() and not tr3.any()
    assert envs.tensordict["step_count"].flatten().tolist() == [0, 0, 0]
    # and the episode after it is the same as the first one
    o4, r4, *_ = envs.step(push)
    np.testing.assert_allclose(o4, o1, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(r4, r1, rtol=1e-6)


def test_next_step_with_worlds_ending_at_different_steps():
    envs = _det_vec(num_envs=2, episode_length=3)
    envs.reset()
    a = np.full((2, 1), 0.5, dtype=np.float32)
    envs.step(a)
    # restart world 1 only: it is now one step behind world 0
    obs, _ = envs.reset(options={"reset_mask": np.array([False, True])})
    np.testing.assert_allclose(obs[1], START_OBS, atol=1e-6)
    assert envs.tensordict["step_count"].flatten().tolist() == [1, 0]
    dones = []
    for _ in range(5):
        obs, rew, te, tr, _ = envs.step(a)
        dones.append(tr.tolist())
    # world 0 ends at its step 3 (call 2), restarts at call 3; world 1 ends at call 3, restarts at call 4
    assert dones == [[False, False], [True, False], [False, True], [False, False], [False, False]]


def test_nonfinite_world_terminates_then_resets():
    envs = _det_vec(num_envs=3, episode_length=50)
    envs.reset()
    actions = np.zeros((3, 1), dtype=np.float32)
    actions[1] = np.nan
    obs, rew, te, tr, info = envs.step(actions)
    assert te.tolist() == [False, True, False] and not tr.any()
    assert rew[1] == 0.0 and np.isfinite(obs).all()
    assert info["nonfinite"].tolist() == [False, True, False] and info["_nonfinite"].tolist() == [False, True, False]
    obs, rew, te, tr, info = envs.step(np.zeros((3, 1), dtype=np.float32))
    np.testing.assert_allclose(obs[1], START_OBS, atol=1e-6)
    assert rew[1] == 0.0 and not te.any() and "nonfinite" not in info


def test_same_step_autoreset_exact():
    envs = _det_vec(num_envs=2, episode_length=2, autoreset_mode="SameStep")
    assert envs.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP
    envs.reset()
    push = np.ones((2, 1), dtype=np.float32)
    o1, r1, te1, tr1, info1 = envs.step(push)
    assert info1 == {} and not tr1.any()
    o2, r2, te2, tr2, info2 = envs.step(push)
    # the ending step already shows the next episode's first observation; the last one is in info
    assert tr2.all() and (r2 != 0).all()
    np.testing.assert_allclose(o2, np.tile(START_OBS, (2, 1)), atol=1e-6)
    assert info2["_final_obs"].tolist() == [True, True] and info2["_final_info"].tolist() == [True, True]
    final = np.stack(info2["final_obs"])
    assert not np.allclose(final, START_OBS)
    # the step after it is an ordinary first step of the new episode
    o3, r3, te3, tr3, info3 = envs.step(push)
    np.testing.assert_allclose(o3, o1, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(r3, r1, rtol=1e-6)
    assert info3 == {} and not tr3.any()
    # the final observation is the one a NEXT_STEP env returns on that step
    ref = _det_vec(num_envs=2, episode_length=2)
    ref.reset()
    ref.step(push)
    np.testing.assert_allclose(final, ref.step(push)[0], rtol=1e-6, atol=1e-6)


def test_disabled_autoreset_needs_masked_reset():
    envs = _det_vec(num_envs=2, episode_length=1, autoreset_mode=AutoresetMode.DISABLED)
    envs.reset()
    a = np.zeros((2, 1), dtype=np.float32)
    assert envs.step(a)[3].all()
    with pytest.raises(RuntimeError, match=r"worlds \[0, 1\] ended and were not reset"):
        envs.step(a)
    envs.reset(options={"reset_mask": np.array([True, False])})
    with pytest.raises(RuntimeError, match=r"worlds \[1\]"):
        envs.step(a)
    envs.reset(options={"reset_mask": np.array([False, True])})
    assert envs.step(a)[3].all()


@pytest.mark.parametrize("mode", list(AutoresetMode))
def test_matches_gymnasium_sync_vector_env(mode):
    """Step for step equal to Gymnasium's SyncVectorEnv of one-world envs, in every autoreset mode."""
    n, kw = 3, dict(episode_length=3, stochastic_init=False)
    ours = gymnasium.make_vec(CARTPOLE, num_envs=n, autoreset_mode=mode, **kw)
    ref = gymnasium.make_vec(CARTPOLE, num_envs=n, vectorization_mode="sync", vector_kwargs={"autoreset_mode": mode},
                             **kw)
    assert isinstance(ref, SyncVectorEnv) and ref.metadata["autoreset_mode"] == ours.metadata["autoreset_mode"]
    assert ref.single_observation_space == ours.single_observation_space
    assert ref.single_action_space == ours.single_action_space
    assert ref.action_space == ours.action_space
    rng = np.random.default_rng(0)
    o_a, _ = ours.reset(seed=0)
    o_b, _ = ref.reset(seed=0)
    np.testing.assert_allclose(o_a, o_b, rtol=1e-6, atol=1e-6)
    ended = np.zeros(n, dtype=bool)
    for t in range(10):
        if mode is AutoresetMode.DISABLED and ended.any():
            o_a, _ = ours.reset(options={"reset_mask": ended.copy()})
            o_b, _ = ref.reset(options={"reset_mask": ended.copy()})
            np.testing.assert_allclose(o_a, o_b, rtol=1e-6, atol=1e-6)
        if t == 1:  # desynchronise the episodes of the worlds
            mask = np.array([True, False, False])
            np.testing.assert_allclose(ours.reset(options={"reset_mask": mask.copy()})[0],
                                       ref.reset(options={"reset_mask": mask.copy()})[0], rtol=1e-6, atol=1e-6)
        actions = rng.uniform(-1, 1, size=(n, 1)).astype(np.float32)
        a = ours.step(actions)
        b = ref.step(actions)
        np.testing.assert_allclose(a[0], b[0], rtol=1e-5, atol=1e-5, err_msg=f"obs at step {t}")
        np.testing.assert_allclose(a[1], b[1], rtol=1e-5, atol=1e-5, err_msg=f"reward at step {t}")
        np.testing.assert_array_equal(a[2], b[2])
        np.testing.assert_array_equal(a[3], b[3])
        assert set(a[4]) == set(b[4]), f"info keys at step {t}"
        if "final_obs" in b[4]:
            np.testing.assert_array_equal(a[4]["_final_obs"], b[4]["_final_obs"])
            for x, y in zip(a[4]["final_obs"], b[4]["final_obs"], strict=True):
                assert (x is None) == (y is None)
                if x is not None:
                    np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-5)
        ended = a[2] | a[3]
    ours.close()
    ref.close()


# ---------------------------------------------------------------------------------------------- Gymnasium's tools
def test_check_env_on_the_single_env():
    env = gymnasium.make(CARTPOLE)
    assert isinstance(env.unwrapped, WarpGymEnv)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=True)
    msgs = [str(w.message) for w in caught if "gymnasium" in w.filename or "Gymnasium" in str(w.message)]
    # the observations are unbounded (as in Gymnasium's MuJoCo envs): the checker's only remarks
    unbounded = [m for m in msgs if "Box observation space m" in m and "infinity" in m]
    assert len(unbounded) == 2
    assert [m for m in msgs if m not in unbounded] == []
    env.close()


def test_plain_gymnasium_loop_with_vector_wrappers():
    envs = gymnasium.make_vec(CARTPOLE, num_envs=4, episode_length=5, seed=0)
    envs = gymnasium.wrappers.vector.ClipAction(envs)
    envs = gymnasium.wrappers.vector.RecordEpisodeStatistics(envs)
    envs.action_space.seed(0)
    obs, info = envs.reset(seed=0)
    episodes = []
    for _ in range(12):
        actions = 2.0 * envs.action_space.sample()  # out of bounds on purpose: ClipAction
        obs, reward, terminated, truncated, info = envs.step(actions)
        assert obs in envs.observation_space
        if "episode" in info:
            episodes.extend(info["episode"]["l"][info["_episode"]].tolist())
    # 12 calls = two 5-step episodes plus the reset step between them, in every world
    assert episodes == [5] * 8
    envs.close()


def test_transformed_env_and_physics_params_option():
    base = make_env("cartpole_swingup", num_envs=4, seed=0, requires_grad=False)
    envs = WarpVectorEnv(TransformedEnv(base, NoisyActionTransform(0.5, seed=0)))
    envs.reset(options={"params": {"gravity": [1.0, 2.0, 3.0, 4.0], "pole_mass": 5.0}})
    assert envs.tensordict["params", "gravity"].tolist() == [1.0, 2.0, 3.0, 4.0]
    assert envs.tensordict["params", "pole_mass"].tolist() == [5.0] * 4
    envs.reset(options={"reset_mask": np.array([True, False, False, True]), "params": {"gravity": 9.0}})
    assert envs.tensordict["params", "gravity"].tolist() == [9.0, 2.0, 3.0, 9.0]
    for _ in range(3):
        envs.step(np.zeros((4, 1), dtype=np.float32))
    assert envs.tensordict["params", "gravity"].tolist() == [9.0, 2.0, 3.0, 9.0]
    # a full reset without params goes back to the env's defaults
    envs.reset()
    assert envs.tensordict["params", "gravity"].tolist() == [pytest.approx(9.81)] * 4


# ---------------------------------------------------------------------------------------------- errors
def test_clear_errors():
    envs = gymnasium.make_vec(CARTPOLE, num_envs=2, seed=0)
    with pytest.raises(RuntimeError, match="reset"):
        envs.step(np.zeros((2, 1)))
    envs.reset()
    with pytest.raises(ValueError, match=r"actions must have shape \(2, 1\)"):
        envs.step(np.zeros(2))
    with pytest.raises(TypeError, match="seed must be an int"):
        envs.reset(seed=[1, 2])
    with pytest.raises(ValueError, match="unknown keys"):
        envs.reset(options={"bogus": 1})
    with pytest.raises(ValueError, match="unknown physics parameter 'mass'"):
        envs.reset(options={"params": {"mass": 1.0}})
    with pytest.raises(TypeError, match="reset_mask"):
        envs.reset(options={"reset_mask": np.array([1, 0])})
    with pytest.raises(ValueError, match="at least one True"):
        envs.reset(options={"reset_mask": np.array([False, False])})
    with pytest.raises(ValueError, match="array_type"):
        gymnasium.make_vec(CARTPOLE, num_envs=2, array_type="jax")
    with pytest.raises(ValueError, match="autoreset_mode"):
        gymnasium.make_vec(CARTPOLE, num_envs=2, autoreset_mode="sometimes")
    with pytest.raises(ValueError, match="max_episode_steps=5 and episode_length=6"):
        gymnasium.make_vec(CARTPOLE, num_envs=2, max_episode_steps=5, episode_length=6)
    with pytest.raises(ValueError, match="batch_size=\\[1\\]"):
        WarpGymEnv(make_env("cartpole_swingup", num_envs=2))
    with pytest.raises(TypeError, match="EnvBase"):
        WarpVectorEnv(object())
    single = gymnasium.make(CARTPOLE, episode_length=1)
    single.reset(seed=0)
    single.step(np.zeros(1, dtype=np.float32))
    with pytest.raises(RuntimeError, match="call reset"):
        single.unwrapped.step(np.zeros(1, dtype=np.float32))


def test_max_episode_steps_is_episode_length():
    envs = gymnasium.make_vec(CARTPOLE, num_envs=2, max_episode_steps=4, seed=0)
    assert envs.torchrl_env.episode_length == 4


# ---------------------------------------------------------------------------------------------- Ant and Humanoid
@pytest.mark.slow
@pytest.mark.parametrize("env_id", ["torchrl_shac/Ant-v0", "torchrl_shac/Humanoid-v0"])
def test_locomotion_ids(env_id):
    pytest.importorskip("newton")
    name = GYMNASIUM_IDS[env_id]
    from torchrl_shac.envs import list_envs

    if name not in list_envs():
        pytest.skip(f"env {name!r} is not available in this checkout")
    envs = gymnasium.make_vec(env_id, num_envs=2, seed=0)
    obs, _ = envs.reset(seed=0)
    assert obs in envs.observation_space
    assert envs.single_action_space.shape == (envs.torchrl_env.action_dim,)
    for _ in range(2):
        obs, reward, terminated, truncated, _ = envs.step(envs.action_space.sample())
        assert obs in envs.observation_space and np.isfinite(reward).all()
    envs.close()

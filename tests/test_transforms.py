"""Tests of ``torchrl_shac.transforms``, laid out like TorchRL's transform tests (``TransformBase``).

Each class covers: single env, serial env of transformed envs, transformed serial env, the same
with ``ParallelEnv`` (``fork`` workers, CPU only), no env, ``Compose``, env rollouts, the inverse
path, an ``nn`` model and a replay buffer, plus the transform's own semantics.
"""

from __future__ import annotations

import functools
import math
import multiprocessing as mp
import warnings

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import Compose, ParallelEnv, SerialEnv, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs, step_mdp
from torchrl.testing.mocking_classes import ContinuousActionVecMockEnv

from torchrl_shac.envs import make_env
from torchrl_shac.transforms import NoisyActionTransform, PhysicsVariation

_HAS_FORK = "fork" in mp.get_all_start_methods()
_skip_no_fork = pytest.mark.skipif(
    not _HAS_FORK, reason="ParallelEnv tests use fork workers (fast, CPU only); this platform has no fork"
)


def _cartpole(num_envs: int = 3, **kw):
    kw.setdefault("seed", 0)
    return make_env("cartpole_swingup", num_envs=num_envs, device="cpu", **kw)


def _mock_env():
    return ContinuousActionVecMockEnv()


def _constant_policy(value: torch.Tensor, key: str = "action") -> TensorDictModule:
    """A policy writing ``value`` (expanded to the batch) under ``key``."""

    class _Const(nn.Module):
        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            return value.expand(*obs.shape[:-1], value.shape[-1]).clone()

    return TensorDictModule(_Const(), in_keys=["observation"], out_keys=[key])


def _expected_noisy(a: torch.Tensor, lam: float, seed: int, low=-1.0, high=1.0) -> torch.Tensor:
    """Reference implementation: the paper's formula with the transform's seeded stream."""
    gen = torch.Generator().manual_seed(seed)
    n = low + (high - low) * torch.rand(a.shape, generator=gen, dtype=a.dtype)
    return ((1 - lam) * a.clamp(low, high) + lam * n).clamp(low, high)


def _make_noisy_mock_env():
    return TransformedEnv(_mock_env(), NoisyActionTransform(0.3, seed=0))


def _make_physics_cartpole_env():
    return TransformedEnv(_cartpole(2), PhysicsVariation.grid(gravity=[0.0, 5.0]))


# ====================================================================== NoisyActionTransform
class TestNoisyActionTransform:
    def test_single_trans_env_check(self):
        env = TransformedEnv(_mock_env(), NoisyActionTransform(0.3, seed=0))
        check_env_specs(env)

    def test_single_trans_env_check_warp(self):
        env = TransformedEnv(_cartpole(), NoisyActionTransform(0.3, seed=0, executed_action_key="executed_action"))
        check_env_specs(env)

    def test_serial_trans_env_check(self):
        env = SerialEnv(2, _make_noisy_mock_env)
        check_env_specs(env)

    @_skip_no_fork
    def test_parallel_trans_env_check(self):
        env = ParallelEnv(2, _make_noisy_mock_env, mp_start_method="fork")
        try:
            check_env_specs(env)
        finally:
            env.close()

    def test_trans_serial_env_check(self):
        env = TransformedEnv(SerialEnv(2, _mock_env), NoisyActionTransform(0.3, seed=0))
        check_env_specs(env)

    @_skip_no_fork
    def test_trans_parallel_env_check(self):
        env = TransformedEnv(ParallelEnv(2, _mock_env, mp_start_method="fork"), NoisyActionTransform(0.3, seed=0))
        try:
            check_env_specs(env)
        finally:
            env.close()

    @pytest.mark.parametrize("lam", [0.0, 0.4, 1.0])
    def test_transform_no_env(self, lam):
        t = NoisyActionTransform(lam, seed=1)
        a = torch.tensor([[-3.0, -1.0, 0.2, 0.9, 5.0]])
        td = TensorDict(action=a.clone(), batch_size=[1])
        out = t.inv(td)
        torch.testing.assert_close(out["action"], _expected_noisy(a, lam, seed=1))
        assert torch.equal(td["action"], a), "inv must not modify its input"
        assert torch.equal(t(td.clone())["action"], a), "the forward path is a no-op"

    def test_transform_compose(self):
        t = Compose(StepCounter(), NoisyActionTransform(0.5, seed=2))
        a = torch.full((4, 2), 0.5)
        out = t.inv(TensorDict(action=a, batch_size=[4]))
        torch.testing.assert_close(out["action"], _expected_noisy(a, 0.5, seed=2))
        env = TransformedEnv(_mock_env(), Compose(StepCounter(), NoisyActionTransform(0.5, seed=2)))
        check_env_specs(env)

    def test_transform_env(self):
        """The rollout stores the policy's action; the env executes the noisy one."""
        lam, seed = 0.5, 3
        env = TransformedEnv(
            _cartpole(3), NoisyActionTransform(lam, seed=seed, executed_action_key="executed_action")
        )
        policy_action = torch.tensor([2.0])  # out of the box: stored as is, executed clipped + noise
        r = env.rollout(4, _constant_policy(policy_action))
        assert torch.equal(r["action"], torch.full((3, 4, 1), 2.0))
        executed = r["next", "executed_action"]
        # Noise is drawn per step with batch [3, 1]: replay the stream step by step.
        gen = torch.Generator().manual_seed(seed)
        for k in range(4):
            n = -1 + 2 * torch.rand((3, 1), generator=gen)
            torch.testing.assert_close(executed[:, k], ((1 - lam) * 1.0 + lam * n).clamp(-1, 1))
        # The executed action is an observation of the next step, zeros after the reset.
        assert torch.equal(r["executed_action"][:, 0], torch.zeros(3, 1))
        torch.testing.assert_close(r["executed_action"][:, 1:], executed[:, :-1])

    def test_transform_inverse(self):
        """What the base env executes is the inverse-transformed action (checked through the physics)."""
        lam, seed = 0.3, 4
        actions = torch.linspace(-1.5, 1.5, 3).reshape(3, 1)
        noisy_env = TransformedEnv(_cartpole(3), NoisyActionTransform(lam, seed=seed))
        td = noisy_env.reset()
        td["action"] = actions.clone()
        out = noisy_env.step(td)
        base = _cartpole(3)
        td_b = base.reset()
        td_b["action"] = _expected_noisy(actions, lam, seed)
        out_b = base.step(td_b)
        torch.testing.assert_close(out["next", "state"], out_b["next", "state"])
        assert torch.equal(out["action"], actions)

    def test_transform_model(self):
        t = NoisyActionTransform(0.5, seed=0)
        model = nn.Sequential(t, nn.Identity())
        td = TensorDict(action=torch.full((2, 3), 4.0), batch_size=[2])
        assert torch.equal(model(td)["action"], torch.full((2, 3), 4.0)), "forward is a no-op"

    @pytest.mark.parametrize("lam", [0.0, 0.6])
    def test_transform_rb(self, lam):
        """``ReplayBuffer.extend`` applies the inverse path: stored actions are the executed ones."""
        rb = ReplayBuffer(storage=LazyTensorStorage(10), batch_size=5)
        rb.append_transform(NoisyActionTransform(lam, seed=5))
        a = torch.linspace(-2, 2, 10).reshape(10, 1)
        rb.extend(TensorDict(action=a, batch_size=[10]))
        stored = rb[:]["action"]
        torch.testing.assert_close(stored, _expected_noisy(a, lam, seed=5))
        assert stored.abs().max() <= 1.0
        assert rb.sample()["action"].shape == (5, 1)

    @pytest.mark.parametrize("lam", [0.0, 0.25, 0.8])
    def test_gradient_is_one_minus_lam_inside_the_box(self, lam):
        t = NoisyActionTransform(lam, seed=0)
        a = torch.tensor([[-2.0, -0.5, 0.0, 0.3, 0.99, 1.5]], requires_grad=True)
        t.inv(TensorDict(action=a, batch_size=[1]))["action"].sum().backward()
        expected = torch.tensor([[0.0, 1 - lam, 1 - lam, 1 - lam, 1 - lam, 0.0]])
        torch.testing.assert_close(a.grad, expected)

    def test_gradient_through_warp_env(self):
        """d reward / d a through the noisy env is (1 - lam) times d reward / d a' of the base env."""
        lam, seed = 0.4, 6
        a = torch.tensor([[0.3], [-0.2]])
        noisy_env = TransformedEnv(_cartpole(2), NoisyActionTransform(lam, seed=seed))
        td = noisy_env.reset()
        td["action"] = a.clone().requires_grad_(True)
        noisy_env.step(td)["next", "reward"].sum().backward()
        base = _cartpole(2)
        td_b = base.reset()
        executed = _expected_noisy(a, lam, seed).requires_grad_(True)
        td_b["action"] = executed
        base.step(td_b)["next", "reward"].sum().backward()
        assert executed.grad.abs().sum() > 0
        torch.testing.assert_close(td["action"].grad, (1 - lam) * executed.grad, rtol=1e-4, atol=1e-6)

    def test_lam0_is_exactly_the_clipped_action(self):
        actions = torch.tensor([1.7])
        noisy = TransformedEnv(_cartpole(2), NoisyActionTransform(0.0, seed=0)).rollout(5, _constant_policy(actions))
        base = _cartpole(2).rollout(5, _constant_policy(actions.clamp(-1, 1)))
        assert torch.equal(noisy["next", "observation"], base["next", "observation"])
        assert torch.equal(noisy["action"], torch.full((2, 5, 1), 1.7))

    def test_clone_does_not_share_the_generator(self):
        td = TensorDict(action=torch.zeros(8, 2), batch_size=[8])
        t = NoisyActionTransform(0.5, seed=11)
        first = t.inv(td)["action"]
        ref = NoisyActionTransform(0.5, seed=11)
        ref.inv(td)
        c = t.clone()
        c.set_seed(123)  # re-seeds the copy only
        assert torch.equal(t.inv(td)["action"], ref.inv(td)["action"]), "the original's stream goes on untouched"
        assert torch.equal(t.clone().inv(td)["action"], first), "a clone restarts from the seed"

    def test_seeded_determinism(self):
        td = TensorDict(action=torch.zeros(8, 2), batch_size=[8])
        a1 = NoisyActionTransform(0.5, seed=11).inv(td)["action"]
        a2 = NoisyActionTransform(0.5, seed=11).inv(td)["action"]
        a3 = NoisyActionTransform(0.5, seed=12).inv(td)["action"]
        assert torch.equal(a1, a2) and not torch.equal(a1, a3)
        t = NoisyActionTransform(0.5, seed=11)
        first = t.inv(td)["action"]
        assert not torch.equal(t.inv(td)["action"], first), "the stream advances"
        assert t.set_seed(11) == 11 and t.seed == 11
        assert torch.equal(t.inv(td)["action"], first), "set_seed restarts the stream"
        torch.manual_seed(0)
        b1 = NoisyActionTransform(0.5).inv(td)["action"]
        torch.manual_seed(0)
        b2 = NoisyActionTransform(0.5).inv(td)["action"]
        assert torch.equal(b1, b2), "seed=None follows torch's global seed"
        gen = torch.Generator().manual_seed(11)
        c = NoisyActionTransform(0.5, generator=gen).inv(td)["action"]
        assert torch.equal(c, a1), "a user generator is used as given"

    @pytest.mark.parametrize("bad", [float("nan"), -0.1, 1.1, float("inf")])
    def test_noise_strength_validation(self, bad):
        with pytest.raises(ValueError, match="noise_strength"):
            NoisyActionTransform(bad)
        t = NoisyActionTransform(0.1)
        with pytest.raises(ValueError, match="noise_strength"):
            t.noise_strength = bad
        assert t.noise_strength == 0.1

    def test_other_validation_errors(self):
        with pytest.raises(TypeError, match="noise_strength"):
            NoisyActionTransform("0.5")
        with pytest.raises(TypeError, match="noise_strength"):
            NoisyActionTransform(True)
        with pytest.raises(ValueError, match="low must be < high"):
            NoisyActionTransform(0.1, low=1.0, high=1.0)
        with pytest.raises(ValueError, match="low must be < high"):
            NoisyActionTransform(0.1, low=torch.tensor([-1.0, 2.0]), high=torch.tensor([1.0, 1.0]))
        with pytest.raises(ValueError, match="finite"):
            NoisyActionTransform(0.1, high=float("inf"))
        with pytest.raises(TypeError, match="generator"):
            NoisyActionTransform(0.1, generator=0)
        with pytest.raises(ValueError, match="executed_action_key"):
            NoisyActionTransform(0.1, in_keys_inv=["a", "b"], executed_action_key="x")
        with pytest.raises(ValueError, match="executed_action_key"):
            NoisyActionTransform(0.1, executed_action_key="action")

    def test_per_world_noise_strength(self):
        """A 1-D noise_strength gives every world its own lam (a whole sweep in one rollout)."""
        lam = torch.tensor([0.0, 0.5, 1.0])
        t = NoisyActionTransform(lam, seed=0)
        a = torch.full((3, 2), 0.4, requires_grad=True)
        out = t.inv(TensorDict({"action": a}, [3]))["action"]
        assert torch.equal(out[0], a[0].detach())
        assert not torch.allclose(out[1], a[1].detach())
        (g,) = torch.autograd.grad(out.sum(), a)
        torch.testing.assert_close(g, (1 - lam).unsqueeze(-1).expand(3, 2))
        ref = NoisyActionTransform(0.5, seed=0)
        for bad in (torch.tensor([0.1, 1.5]), torch.tensor([[0.1]] * 2), torch.tensor([float("nan"), 0.1])):
            with pytest.raises(ValueError, match="noise_strength"):
                NoisyActionTransform(bad)
        with pytest.raises(ValueError, match="worlds"):
            NoisyActionTransform(torch.tensor([0.1, 0.2])).inv(TensorDict({"action": torch.zeros(3, 1)}, [3]))
        assert ref.noise_strength == 0.5

    def test_noise_stays_in_the_box(self):
        low = torch.tensor([-2.0, 0.0, -0.5])
        high = torch.tensor([2.0, 0.1, 3.0])
        t = NoisyActionTransform(1.0, low=low, high=high, seed=0)
        out = t.inv(TensorDict(action=torch.zeros(20000, 3), batch_size=[20000]))["action"]
        assert (out >= low).all() and (out <= high).all()
        torch.testing.assert_close(out.mean(0), (low + high) / 2, atol=0.05 * (high - low).max().item(), rtol=0)
        assert ((out.amax(0) - high).abs() < 0.01 * (high - low)).all()
        assert ((out.amin(0) - low).abs() < 0.01 * (high - low)).all()
        t.noise_strength = 0.5
        extreme = torch.tensor([[-100.0, 100.0, 100.0]]).expand(5000, 3)
        out = t.inv(TensorDict(action=extreme, batch_size=[5000]))["action"]
        assert (out >= low).all() and (out <= high).all()

    def test_change_noise_strength_between_episodes(self):
        t = NoisyActionTransform(0.0, seed=0, executed_action_key="executed_action")
        env = TransformedEnv(_cartpole(2), t)
        policy = _constant_policy(torch.tensor([0.5]))
        r0 = env.rollout(3, policy)
        assert torch.equal(r0["next", "executed_action"], torch.full((2, 3, 1), 0.5))
        env.transform.noise_strength = 0.5
        r1 = env.rollout(3, policy)
        ex = r1["next", "executed_action"]
        assert not torch.allclose(ex, torch.full_like(ex, 0.5))
        assert ((ex >= 0.25 - 0.5 - 1e-6) & (ex <= 0.25 + 0.5 + 1e-6)).all()  # 0.5*0.5 + 0.5*U(-1, 1)
        assert torch.equal(r1["action"], torch.full((2, 3, 1), 0.5))

    def test_specs_preserved(self):
        base = _mock_env()
        env = TransformedEnv(_mock_env(), NoisyActionTransform(0.2))
        assert env.full_action_spec == base.full_action_spec
        assert env.full_observation_spec == base.full_observation_spec
        env = TransformedEnv(_mock_env(), NoisyActionTransform(0.2, executed_action_key=("noise", "executed")))
        spec = env.full_observation_spec["noise", "executed"]
        assert spec.shape == base.action_spec.shape
        assert torch.equal(spec.space.low, torch.full((7,), -1.0))

    def test_non_warp_gym_env(self):
        """Pendulum-v1 (action in [-2, 2]): pass its bounds; the default box warns."""
        gym = pytest.importorskip("gymnasium")  # noqa: F841
        from torchrl.envs import GymEnv

        env = TransformedEnv(GymEnv("Pendulum-v1"), NoisyActionTransform(0.3, low=-2.0, high=2.0, seed=0))
        with warnings.catch_warnings():
            warnings.simplefilter("error", UserWarning)
            check_env_specs(env)
        r = env.rollout(5, _constant_policy(torch.tensor([3.0])))
        assert torch.equal(r["action"], torch.full((5, 1), 3.0))
        env = TransformedEnv(GymEnv("Pendulum-v1"), NoisyActionTransform(0.3))
        with pytest.warns(UserWarning, match="low=/high="):
            _ = env.action_spec


# ====================================================================== PhysicsVariation
_MODES = {
    "fixed": lambda: PhysicsVariation.fixed(gravity=0.0, pole_mass=2.0),
    "grid": lambda: PhysicsVariation.grid(gravity=[0.0, 9.81], pole_mass=[1.0, 10.0]),
    "random": lambda: PhysicsVariation.random(gravity=(1.0, 20.0), pole_mass=(1.0, 10.0), log_uniform=["pole_mass"]),
}


class TestPhysicsVariation:
    @pytest.mark.parametrize("mode", sorted(_MODES))
    def test_single_trans_env_check(self, mode):
        env = TransformedEnv(_cartpole(4), _MODES[mode]())
        check_env_specs(env)

    def test_serial_trans_env_check(self):
        env = SerialEnv(2, _make_physics_cartpole_env)
        check_env_specs(env)
        assert torch.equal(env.reset()["params", "gravity"], torch.tensor([[0.0, 5.0], [0.0, 5.0]]))

    @_skip_no_fork
    def test_parallel_trans_env_check(self):
        # CPU Warp envs in fork workers; CUDA envs would need spawn workers (a fresh Warp runtime each).
        env = ParallelEnv(2, _make_physics_cartpole_env, mp_start_method="fork")
        try:
            check_env_specs(env)
            assert torch.equal(env.reset()["params", "gravity"], torch.tensor([[0.0, 5.0], [0.0, 5.0]]))
        finally:
            env.close()

    def test_trans_serial_env_check(self):
        t = PhysicsVariation.grid(gravity=[1.0, 2.0], pole_mass=[3.0, 4.0])
        env = TransformedEnv(SerialEnv(2, functools.partial(_cartpole, 2)), t)
        check_env_specs(env)
        td = env.reset()
        assert torch.equal(td["params", "gravity"], torch.tensor([[1.0, 1.0], [2.0, 2.0]]))
        assert torch.equal(td["params", "pole_mass"], torch.tensor([[3.0, 4.0], [3.0, 4.0]]))

    @_skip_no_fork
    def test_trans_parallel_env_check(self):
        t = PhysicsVariation.grid(gravity=[1.0, 2.0], pole_mass=[3.0, 4.0])
        env = TransformedEnv(ParallelEnv(2, functools.partial(_cartpole, 2), mp_start_method="fork"), t)
        try:
            check_env_specs(env)
            assert torch.equal(env.reset()["params", "pole_mass"], torch.tensor([[3.0, 4.0], [3.0, 4.0]]))
        finally:
            env.close()

    def test_transform_no_env(self):
        t = PhysicsVariation.grid(contact_ke=[1e3, 1e4, 1e5], contact_kd=[10.0, 100.0], repeats=4)
        assert t.grid_shape == (3, 2) and t.num_grid_points == 6 and t.num_worlds == 24 and t.repeats == 4
        pts = t.grid_points
        assert torch.equal(pts["contact_ke"], torch.tensor([1e3, 1e3, 1e4, 1e4, 1e5, 1e5]))
        assert torch.equal(pts["contact_kd"], torch.tensor([10.0, 100.0] * 3))
        assert torch.equal(t.assignment(), torch.arange(6).repeat_interleave(4))
        grouped = t.group_by_point(torch.arange(24.0))
        assert grouped.shape == (6, 4) and torch.equal(grouped[1], torch.tensor([4.0, 5.0, 6.0, 7.0]))
        with pytest.raises(ValueError, match="24 worlds"):
            t.group_by_point(torch.zeros(10))
        with pytest.raises(ValueError, match="num_envs=24"):
            t.assignment(num_worlds=12)
        no_grid = PhysicsVariation.fixed(gravity=0.0)
        assert torch.equal(no_grid.assignment(num_worlds=3), torch.zeros(3, dtype=torch.long))

    def test_transform_compose(self):
        env = TransformedEnv(
            _cartpole(4),
            Compose(StepCounter(), PhysicsVariation.fixed(gravity=0.0), NoisyActionTransform(0.2, seed=0)),
        )
        check_env_specs(env)
        r = env.rollout(3)
        assert torch.equal(r["params", "gravity"], torch.zeros(4, 3))

    def test_transform_model_and_rb(self):
        """Not a data transform: the forward and inverse paths leave a TensorDict untouched."""
        t = PhysicsVariation.fixed(gravity=0.0)
        td = TensorDict({"params": {"gravity": torch.ones(3)}}, batch_size=[3])
        assert torch.equal(nn.Sequential(t)(td.clone())["params", "gravity"], torch.ones(3))
        rb = ReplayBuffer(storage=LazyTensorStorage(5))
        rb.append_transform(PhysicsVariation.fixed(gravity=0.0))
        rb.extend(td)
        assert torch.equal(rb[:]["params", "gravity"], torch.ones(3))

    def test_fixed_values_drive_the_physics(self):
        """gravity=0 changes the trajectory, and matches the env's own set_physics_params(gravity=0)."""
        policy = _constant_policy(torch.tensor([0.3]))  # rollout's default random actions are not seeded
        zero = TransformedEnv(_cartpole(3), PhysicsVariation.fixed(gravity=0.0)).rollout(10, policy)
        nominal = _cartpole(3).rollout(10, policy)
        assert torch.equal(zero["params", "gravity"], torch.zeros(3, 10))
        assert torch.equal(zero["next", "params", "gravity"], torch.zeros(3, 10))
        assert torch.equal(zero["observation"][:, 0], nominal["observation"][:, 0]), "same seeded initial state"
        assert not torch.allclose(zero["next", "observation"], nominal["next", "observation"])
        ref_env = _cartpole(3)
        ref_env.set_physics_params(gravity=0.0)
        ref = ref_env.rollout(10, policy)
        assert torch.equal(zero["next", "observation"], ref["next", "observation"])

    def test_unnamed_params_keep_env_defaults(self):
        base = _cartpole(2)
        base.set_physics_params(pole_mass=3.0)
        td = TransformedEnv(base, PhysicsVariation.fixed(gravity=1.0)).reset()
        assert torch.equal(td["params", "pole_mass"], torch.full((2,), 3.0))
        assert torch.equal(td["params", "gravity"], torch.full((2,), 1.0))

    def test_fixed_per_world_tensor(self):
        env = TransformedEnv(_cartpole(3), PhysicsVariation(fixed={"gravity": torch.tensor([1.0, 2.0, 3.0])}))
        assert torch.equal(env.reset()["params", "gravity"], torch.tensor([1.0, 2.0, 3.0]))

    def test_grid_one_batched_rollout(self):
        t = PhysicsVariation.grid(gravity=[0.0, 5.0, 9.81], pole_mass=[1.0, 10.0], repeats=2)
        env = TransformedEnv(_cartpole(12), t)
        policy = _constant_policy(torch.tensor([-0.4]))
        r = env.rollout(4, policy)
        idx = t.assignment()
        for name, values in t.grid_points.items():
            per_world = values[idx]
            assert torch.equal(r["params", name], per_world.unsqueeze(-1).expand(12, 4))
            assert torch.equal(r["next", "params", name], per_world.unsqueeze(-1).expand(12, 4))
        ret = t.group_by_point(r["next", "reward"].sum((1, 2)))
        assert ret.shape == (6, 2) and torch.isfinite(ret).all()
        # The physics uses the grid: same trajectories as the env with these per-world defaults.
        ref_env = _cartpole(12)
        ref_env.set_physics_params(**{k: v[idx] for k, v in t.grid_points.items()})
        assert torch.equal(r["next", "observation"], ref_env.rollout(4, policy)["next", "observation"])

    def test_grid_size_mismatch(self):
        env = TransformedEnv(_cartpole(5), PhysicsVariation.grid(gravity=[1.0, 2.0], pole_mass=[1.0, 2.0], repeats=2))
        with pytest.raises(ValueError, match=r"2 x 2 = 4 points x repeats=2 = 8 worlds.*5 worlds.*num_envs=8"):
            env.reset()
        env = TransformedEnv(_cartpole(6), PhysicsVariation.grid(gravity=[1.0, 2.0], repeats=2))
        with pytest.raises(ValueError, match="repeats=3"):
            check_env_specs(env)

    def test_grid_axis_must_be_one_dimensional(self):
        with pytest.raises(ValueError, match=r"grid\['gravity'\] must be a 1-D axis.*shape \(2, 2\)"):
            PhysicsVariation.grid(gravity=torch.ones(2, 2))
        assert PhysicsVariation.grid(gravity=torch.tensor([1.0, 2.0])).grid_shape == (2,)

    def test_random_ranges(self):
        t = PhysicsVariation.random(gravity=(2.0, 4.0), pole_mass=(0.1, 100.0), log_uniform=["pole_mass"], seed=0)
        env = TransformedEnv(_cartpole(64), t)
        td1 = env.reset()
        g, m = td1["params", "gravity"], td1["params", "pole_mass"]
        assert ((g >= 2.0) & (g <= 4.0)).all() and ((m >= 0.1) & (m <= 100.0)).all()
        logm = m.log10()
        assert logm.min() < -0.3 and logm.max() > 1.3, "log-uniform spans the decades"
        assert (m < 1.0).float().mean() > 0.15, "log-uniform puts ~1/3 of the mass below 1"
        td2 = env.reset()
        assert not torch.equal(td2["params", "gravity"], g), "resampled at every reset"
        r = env.rollout(3)
        assert (r["params", "gravity"] == r["params", "gravity"][:, :1]).all(), "constant within an episode"
        same = TransformedEnv(_cartpole(64), PhysicsVariation.random(
            gravity=(2.0, 4.0), pole_mass=(0.1, 100.0), log_uniform=["pole_mass"], seed=0
        ))
        assert torch.equal(same.reset()["params", "gravity"], g), "seeded"
        t.set_seed(0)
        assert torch.equal(env.reset()["params", "pole_mass"], m), "set_seed restarts the stream"

    def test_partial_reset_resamples_only_reset_worlds(self):
        env = TransformedEnv(_cartpole(4), PhysicsVariation.random(gravity=(5.0, 15.0), seed=0))
        td = env.reset()
        before = td["params", "gravity"].clone()
        td["_reset"] = torch.tensor([[True], [False], [True], [False]])
        after = env.reset(td)["params", "gravity"]
        keep = torch.tensor([False, True, False, True])
        assert torch.equal(after[keep], before[keep])
        assert (after[~keep] != before[~keep]).all()
        assert ((after >= 5.0) & (after <= 15.0)).all()

    def test_partial_reset_direct_call_keeps_other_worlds(self):
        """``_reset`` itself respects the mask, whatever the caller does afterwards."""
        t = PhysicsVariation.fixed(gravity=0.0)
        tensordict = TensorDict(
            {"_reset": torch.tensor([[True], [False]]), "params": {"gravity": torch.tensor([7.0, 8.0])}},
            batch_size=[2],
        )
        reset_out = TensorDict({"params": {"gravity": torch.tensor([9.81, 9.81])}}, batch_size=[2])
        out = t._reset(tensordict, reset_out)
        assert torch.equal(out["params", "gravity"], torch.tensor([0.0, 8.0]))

    def test_auto_reset_in_rollout(self):
        env = TransformedEnv(_cartpole(2, episode_length=2), PhysicsVariation.random(gravity=(1.0, 20.0), seed=1))
        r = env.rollout(6, break_when_any_done=False)
        g = r["params", "gravity"]
        for start in (0, 2, 4):
            assert torch.equal(g[:, start], g[:, start + 1]), "constant within an episode"
        assert not torch.equal(g[:, 0], g[:, 2]) and not torch.equal(g[:, 2], g[:, 4]), "resampled at each reset"
        assert torch.equal(r["next", "params", "gravity"][:, 1], g[:, 1]), "'next' keeps the pre-reset params"

    def test_errors(self):
        env = TransformedEnv(_cartpole(2), PhysicsVariation.fixed(contact_ke=1e4))
        with pytest.raises(ValueError, match=r"contact_ke.*'gravity'.*'pole_mass'"):
            env.reset()
        env = TransformedEnv(_mock_env(), PhysicsVariation.fixed(gravity=0.0))
        with pytest.raises(ValueError, match="per-world physics parameters"):
            check_env_specs(env)
        with pytest.raises(ValueError, match="at least one parameter"):
            PhysicsVariation()
        with pytest.raises(ValueError, match="both fixed= and ranges="):
            PhysicsVariation(fixed={"gravity": 1.0}, ranges={"gravity": (0.0, 1.0)})
        with pytest.raises(ValueError, match="empty"):
            PhysicsVariation.grid(gravity=[])
        with pytest.raises(ValueError, match="low > high"):
            PhysicsVariation.random(gravity=(2.0, 1.0))
        with pytest.raises(ValueError, match="low > 0"):
            PhysicsVariation.random(gravity=(0.0, 1.0), log_uniform=True)
        with pytest.raises(ValueError, match="not in ranges"):
            PhysicsVariation.random(gravity=(1.0, 2.0), log_uniform=["pole_mass"])
        with pytest.raises(ValueError, match="repeats"):
            PhysicsVariation.grid(gravity=[1.0], repeats=0)
        with pytest.raises(ValueError, match="only applies to a grid"):
            PhysicsVariation(fixed={"gravity": 1.0}, repeats=2)
        with pytest.raises(ValueError, match="finite"):
            PhysicsVariation.fixed(gravity=math.nan)
        with pytest.raises(ValueError, match="pair"):
            PhysicsVariation.random(gravity=(1.0, 2.0, 3.0))


# ---------------------------------------------------------------- StandardObservationNorm
def test_standard_observation_norm_equals_torchrl_observation_norm():
    from torchrl.envs import ObservationNorm

    from torchrl_shac.transforms import StandardObservationNorm

    g = torch.Generator().manual_seed(0)
    loc, scale = torch.randn(5, generator=g), 0.5 + torch.rand(5, generator=g)
    kw = dict(in_keys=["observation"], out_keys=["observation_norm"])
    ours = TransformedEnv(make_env("cartpole_swingup", num_envs=3, seed=0),
                          StandardObservationNorm(loc.clone(), scale.clone(), **kw))
    theirs = TransformedEnv(make_env("cartpole_swingup", num_envs=3, seed=0),
                            ObservationNorm(loc=loc.clone(), scale=scale.clone(), standard_normal=True, **kw))
    assert ours.observation_spec == theirs.observation_spec
    a, b = ours.reset(), theirs.reset()
    for _ in range(3):
        assert torch.equal(a["observation_norm"], b["observation_norm"])
        a["action"] = b["action"] = torch.full((3, 1), 0.5)
        a, b = step_mdp(ours.step(a)), step_mdp(theirs.step(b))
    x = torch.randn(4, 5, generator=g)
    t_ours, t_theirs = ours.transform, theirs.transform
    assert torch.equal(t_ours._apply_transform(x), t_theirs._apply_transform(x))
    assert torch.allclose(t_ours._inv_apply_transform(t_ours._apply_transform(x)), x, atol=1e-6)
    assert torch.equal(t_ours._inv_apply_transform(x), t_theirs._inv_apply_transform(x))
    check_env_specs(ours)
    # new statistics are copied in place, as the SHAC trainer does between windows
    t_ours.loc.copy_(torch.zeros(5))
    t_ours.scale.copy_(torch.full((5,), 2.0))
    assert torch.equal(t_ours._apply_transform(x), x / 2)


def test_standard_observation_norm_reads_nothing_back_from_the_device():
    from host_reads import HostReads
    from torchrl.envs import ObservationNorm

    from torchrl_shac.transforms import StandardObservationNorm

    x = torch.randn(4, 5)
    kw = dict(in_keys=["observation"])
    with HostReads() as ours:
        StandardObservationNorm(torch.zeros(5), torch.ones(5), **kw)._apply_transform(x)
    with HostReads() as theirs:  # TorchRL's branches on its ``standard_normal`` buffer (this is the point)
        ObservationNorm(loc=torch.zeros(5), scale=torch.ones(5), standard_normal=True, **kw)._apply_transform(x)
    assert ours.count == 0, ours.sites
    assert theirs.count >= 1


if __name__ == "__main__":
    pytest.main([__file__, "-q"])

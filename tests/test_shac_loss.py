"""SHACLoss on hand-computable rollouts."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.objectives import SoftUpdate
from torchrl.objectives.utils import ValueEstimators

from torchrl_shac.objectives import SHACLoss

GAMMA = 0.9


class ConstValue(torch.nn.Module):
    """V(s) = c + 0 * s (so the gradient path through the observation exists)."""

    def __init__(self, c: float) -> None:
        super().__init__()
        self.c = torch.nn.Parameter(torch.tensor(c))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.c + 0.0 * obs[..., :1]


def _loss(c=2.0, obs_key="observation", value_key="state_value"):
    actor = TensorDictModule(torch.nn.Linear(1, 1), in_keys=[obs_key], out_keys=["action"])
    critic = TensorDictModule(ConstValue(c), in_keys=[obs_key], out_keys=[value_key])
    loss = SHACLoss(actor, critic)
    loss.make_value_estimator(ValueEstimators.TDLambda, gamma=GAMMA, lmbda=0.5)
    return loss


def _rollout(rewards, done=None, terminated=None, reward_key="reward"):
    r = torch.tensor(rewards, dtype=torch.float32).unsqueeze(-1)
    n, h, _ = r.shape
    done = torch.zeros(n, h, 1, dtype=torch.bool) if done is None else torch.tensor(done).unsqueeze(-1)
    term = torch.zeros_like(done) if terminated is None else torch.tensor(terminated).unsqueeze(-1)
    return TensorDict(
        {
            "observation": torch.zeros(n, h, 1),
            "next": {"observation": torch.zeros(n, h, 1), reward_key: r, "done": done, "terminated": term,
                     "truncated": done & ~term},
        },
        batch_size=[n, h],
    )


def test_actor_loss_without_episode_end():
    loss = _loss(c=2.0)
    rewards = [[1.0, 2.0, 3.0], [0.0, -1.0, 4.0]]
    out = loss(_rollout(rewards))
    h, n = 3, 2
    expected = 0.0
    for r in rewards:
        expected += sum(GAMMA**t * r[t] for t in range(h)) + GAMMA**h * 2.0
    expected = -expected / (n * h)
    assert out["loss_actor"].item() == pytest.approx(expected, rel=1e-6)


def test_actor_loss_with_termination_and_truncation_inside_the_window():
    loss = _loss(c=2.0)
    rewards = [[1.0, 2.0, 3.0, 4.0], [1.0, 1.0, 1.0, 1.0]]
    done = [[False, True, False, False], [False, True, False, False]]
    term = [[False, True, False, False], [False, False, False, False]]  # world 1 truncated at t=1
    out = loss(_rollout(rewards, done, term))
    # world 0: segment [0,1] terminated (no bootstrap); segment [2,3] bootstraps gamma^2 * V
    w0 = (1.0 + GAMMA * 2.0) + (3.0 + GAMMA * 4.0 + GAMMA**2 * 2.0)
    # world 1: segment [0,1] truncated: bootstrap gamma^2 * V; segment [2,3] the same
    w1 = (1.0 + GAMMA + GAMMA**2 * 2.0) + (1.0 + GAMMA + GAMMA**2 * 2.0)
    assert out["loss_actor"].item() == pytest.approx(-(w0 + w1) / (2 * 4), rel=1e-6)


def test_no_bootstrap_is_the_bptt_objective():
    loss = _loss(c=5.0)
    loss.bootstrap = False
    rewards = [[1.0, 2.0, 3.0]]
    out = loss(_rollout(rewards))
    assert out["loss_actor"].item() == pytest.approx(-(1.0 + GAMMA * 2.0 + GAMMA**2 * 3.0) / 3, rel=1e-6)


def test_value_targets_are_td_lambda_and_loss_value_regresses_on_them():
    loss = _loss(c=0.0)
    td = _rollout([[1.0, 1.0]])
    out = loss(td)
    # V = 0 everywhere: TD(lambda) targets reduce to discounted reward-to-go inside the window
    target = td["value_target"].squeeze(-1)
    torch.testing.assert_close(target, torch.tensor([[1.0 + 0.5 * GAMMA * 1.0, 1.0]]))
    assert not target.requires_grad
    expected = ((0 - target) ** 2).mean()
    assert out["loss_value"].item() == pytest.approx(expected.item(), rel=1e-6)
    assert loss.loss_value(td).item() == pytest.approx(expected.item(), rel=1e-6)


def test_actor_loss_gradient_reaches_rewards_and_bootstrap_observations_not_critic():
    loss = _loss(c=1.0)
    td = _rollout([[1.0, 2.0]])
    r = td["next", "reward"].clone().requires_grad_(True)
    td["next", "reward"] = r
    out = loss(td)
    out["loss_actor"].backward()
    torch.testing.assert_close(r.grad.squeeze(), torch.tensor([-1.0, -GAMMA]) / 2)
    critic_c = next(p for n, p in loss.named_parameters() if n.startswith("critic_network_params"))
    assert critic_c.grad is None, "the actor loss must not train the critic"


def test_set_keys_with_nested_keys():
    loss = _loss(obs_key=("agent", "obs"))
    loss.set_keys(reward=("agent", "reward"), value_target=("agent", "vt"))
    td = _rollout([[1.0, 2.0]], reward_key=("agent", "reward"))
    td["agent", "obs"] = torch.zeros(1, 2, 1)
    td["next", "agent", "obs"] = torch.zeros(1, 2, 1)
    out = loss(td)
    assert ("agent", "vt") in td.keys(True)
    assert ("next", "agent", "reward") in loss.in_keys
    # the renamed reward is the one read: V' = 2 bootstraps the window's end
    assert out["loss_actor"].item() == pytest.approx(-(1.0 + GAMMA * 2.0 + GAMMA**2 * 2.0) / 2, rel=1e-6)
    with pytest.raises(ValueError):
        loss.set_keys(no_such_key="x")


def test_errors_name_the_problem():
    loss = _loss()
    with pytest.raises(ValueError, match="time last"):
        loss(TensorDict({"observation": torch.zeros(2, 1)}, [2]))
    with pytest.raises(KeyError, match="value_target"):
        loss.loss_value(TensorDict({"observation": torch.zeros(2, 1)}, [2]))
    actor = TensorDictModule(torch.nn.Linear(1, 1), in_keys=["observation"], out_keys=["action"])
    critic = TensorDictModule(ConstValue(0.0), in_keys=["observation"], out_keys=["state_value"])
    with pytest.raises(TypeError, match="make_value_estimator"):
        SHACLoss(actor, critic, gamma=0.9)
    with pytest.raises(ValueError, match="reduction"):
        SHACLoss(actor, critic, reduction="max")
    # one world, a done mask without its trailing dim: it would broadcast to [h, h] and mark every step
    td = _rollout([[1.0, 2.0, 3.0]], done=[[False, True, False]])
    td["next", "done"] = td["next", "done"].squeeze(-1)
    with pytest.raises(ValueError, match=r"\('next', 'done'\) must have shape \[1, 3, 1\].*unsqueeze"):
        loss.loss_actor(td)
    td = _rollout([[1.0, 2.0, 3.0]])
    td["next", "reward"] = td["next", "reward"].squeeze(-1)
    with pytest.raises(ValueError, match=r"\('next', 'reward'\) must have shape"):
        loss(td)


def test_state_dict_round_trip_and_soft_update():
    loss = _loss(c=3.0)
    updater = SoftUpdate(loss, tau=0.8)  # tau weights the online critic (a 0.5 would not tell)
    crit = next(p for n, p in loss.named_parameters() if n.startswith("critic_network_params"))
    with torch.no_grad():
        crit.fill_(5.0)
    updater.step()
    target = next(b for n, b in loss.named_buffers() if n.startswith("target_critic_network_params"))
    assert target.item() == pytest.approx(0.2 * 3.0 + 0.8 * 5.0)  # DiffRL: alpha target + (1 - alpha) critic
    sd = loss.state_dict()
    other = _loss(c=0.0)
    other.load_state_dict(sd)
    for (n1, t1), (n2, t2) in zip(loss.state_dict().items(), other.state_dict().items(), strict=True):
        assert n1 == n2 and torch.equal(t1, t2)


def test_reduction_none_gives_per_world_losses():
    loss = _loss(c=0.0)
    loss.reduction = "none"
    out = loss(_rollout([[1.0], [2.0]]))
    torch.testing.assert_close(out["loss_actor"], torch.tensor([-1.0, -2.0]))


def test_actor_objective_matches_the_step_by_step_recursion_on_random_episode_ends():
    loss = _loss()
    g = torch.Generator().manual_seed(0)
    n, h = 6, 12
    reward = torch.randn(n, h, 1, generator=g)
    value = torch.randn(n, h, 1, generator=g)
    done = torch.rand(n, h, 1, generator=g) < 0.25
    term = done & (torch.rand(n, h, 1, generator=g) < 0.5)
    got = loss._actor_objective(reward, done, term, value)
    # the recursion of DiffRL's actor loss, one step at a time
    v = torch.where(term, 0.0, value)
    disc, total = torch.ones(n, 1), torch.zeros(n, 1)
    for t in range(h):
        total = total + disc * reward[:, t]
        if t == h - 1:
            total = total + GAMMA * disc * v[:, t]
        else:
            total = total + torch.where(done[:, t], GAMMA * disc * v[:, t], 0.0)
        disc = torch.where(done[:, t], 1.0, disc * GAMMA)
    torch.testing.assert_close(got, (-total.squeeze(-1) / h).mean(), rtol=1e-5, atol=1e-6)


def _linear_loss(w):
    critic_net = torch.nn.Linear(3, 1, bias=False)
    with torch.no_grad():
        critic_net.weight.copy_(torch.tensor([w]))
    actor = TensorDictModule(torch.nn.Linear(3, 1), in_keys=["observation"], out_keys=["action"])
    critic = TensorDictModule(critic_net, in_keys=["observation"], out_keys=["state_value"])
    loss = SHACLoss(actor, critic)
    loss.make_value_estimator(ValueEstimators.TDLambda, gamma=GAMMA, lmbda=0.5)
    return loss


def test_the_actor_loss_bootstraps_through_the_pre_reset_next_observation():
    """d loss / d s'_t = -gamma g_t w / (n h) at a truncation and at the window's end, 0 elsewhere."""
    w = [0.5, -1.0, 2.0]
    loss = _linear_loss(w)
    n, h = 2, 4
    done = [[False, True, False, False], [False, True, False, False]]
    term = [[False, True, False, False], [False, False, False, False]]  # world 0 terminates, world 1 truncates
    td = _rollout([[1.0] * h] * n, done, term)
    td["observation"] = torch.randn(n, h, 3)
    next_obs = torch.randn(n, h, 3, requires_grad=True)
    td["next", "observation"] = next_obs
    loss.loss_actor(td).backward()
    # g_t restarts after each episode end: t = 0, 1, 2, 3 -> 1, gamma, 1, gamma
    coeff = torch.zeros(n, h)
    coeff[0, 3] = GAMMA * GAMMA  # world 0: the terminated step (t=1) does not bootstrap
    coeff[1, 1] = GAMMA * GAMMA  # world 1: the truncation bootstraps from its pre-reset observation
    coeff[1, 3] = GAMMA * GAMMA
    expected = -coeff.unsqueeze(-1) * torch.tensor(w) / (n * h)
    torch.testing.assert_close(next_obs.grad, expected)


def test_actor_uses_the_target_critic_and_the_critic_loss_the_online_one():
    loss = _loss(c=2.0)  # the target critic is a copy taken at construction: V' = 2
    online = next(p for k, p in loss.named_parameters() if k.startswith("critic_network_params"))
    with torch.no_grad():
        online.fill_(5.0)  # the online critic moves, the target does not
    rewards = [[1.0, 2.0, 3.0], [1.0, 1.0, 1.0]]
    done = [[False, True, False], [True, False, False]]
    term = [[False, True, False], [False, False, False]]  # world 0 terminates at t=1, world 1 truncates at t=0
    td = _rollout(rewards, done, term)
    out = loss(td)
    w0 = (1.0 + GAMMA * 2.0) + (3.0 + GAMMA * 2.0)
    w1 = (1.0 + GAMMA * 2.0) + (1.0 + GAMMA * 1.0 + GAMMA**2 * 2.0)
    assert out["loss_actor"].item() == pytest.approx(-(w0 + w1) / (2 * 3), rel=1e-6)
    # TD(lambda = 0.5) with V' = 2: G_t = r_t + gamma (1 - term_t) [(1 - l) V' + l G_{t+1}], l = 0 at an episode end
    lam = 0.5
    g02 = 3.0 + GAMMA * 2.0
    g01 = 2.0
    g00 = 1.0 + GAMMA * ((1 - lam) * 2.0 + lam * g01)
    g12 = 1.0 + GAMMA * 2.0
    g11 = 1.0 + GAMMA * ((1 - lam) * 2.0 + lam * g12)
    g10 = 1.0 + GAMMA * 2.0
    target = torch.tensor([[g00, g01, g02], [g10, g11, g12]])
    torch.testing.assert_close(td["value_target"].squeeze(-1), target)
    assert out["loss_value"].item() == pytest.approx(((5.0 - target) ** 2).mean().item(), rel=1e-6)


@pytest.mark.parametrize("kind", ["l1", "smooth_l1"])
def test_other_critic_losses(kind):
    actor = TensorDictModule(torch.nn.Linear(1, 1), in_keys=["observation"], out_keys=["action"])
    critic = TensorDictModule(ConstValue(0.0), in_keys=["observation"], out_keys=["state_value"])
    loss = SHACLoss(actor, critic, loss_critic_type=kind)
    td = _rollout([[1.0, 2.0]])
    td["value_target"] = torch.tensor([[[0.5], [3.0]]])
    err = torch.tensor([0.5, 3.0])
    expected = err.abs() if kind == "l1" else torch.where(err < 1, 0.5 * err**2, err - 0.5)
    assert loss.loss_value(td).item() == pytest.approx(expected.mean().item(), rel=1e-6)
    with pytest.raises(ValueError, match="loss_critic_type"):
        SHACLoss(actor, critic, loss_critic_type="huber")


def test_reductions_sum_and_none():
    loss = _loss(c=0.0)
    td = _rollout([[1.0, 2.0], [3.0, 4.0]])
    per_world = torch.tensor([-(1.0 + GAMMA * 2.0) / 2, -(3.0 + GAMMA * 4.0) / 2])
    loss.reduction = "sum"
    assert loss(td.clone())["loss_actor"].item() == pytest.approx(per_world.sum().item(), rel=1e-6)
    loss.reduction = "none"
    out = loss(td)
    torch.testing.assert_close(out["loss_actor"], per_world)
    assert out["loss_value"].shape == (2, 2)  # per world and step
    torch.testing.assert_close(out["loss_value"], td["value_target"].squeeze(-1) ** 2)


def test_td0_estimator_targets():
    loss = _loss(c=2.0)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=GAMMA)
    td = _rollout([[1.0, 2.0, 3.0]], done=[[False, True, False]], terminated=[[False, True, False]])
    loss(td)
    expected = torch.tensor([[1.0 + GAMMA * 2.0, 2.0, 3.0 + GAMMA * 2.0]])  # r + gamma (1 - term) V'
    torch.testing.assert_close(td["value_target"].squeeze(-1), expected)


def test_no_bootstrap_gives_zero_bootstrapped_targets():
    loss = _loss(c=5.0)
    loss.bootstrap = False
    td = _rollout([[1.0, 2.0]])
    loss(td)
    torch.testing.assert_close(td["value_target"].squeeze(-1), torch.tensor([[1.0 + 0.5 * GAMMA * 2.0, 2.0]]))

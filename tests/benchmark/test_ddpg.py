"""DDPG pieces on hand cases: TD target and clipping, actor loss, exploration, the
shared backward pass, target averaging."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from benchmark.core.config import DDPGConfig
from benchmark.core.ddpg import (
    DDPGAgent,
    EnvDims,
    deterministic_policy_loss,
    exploration_actions,
    exploration_actions_and_sources,
    td_target,
)
from benchmark.core.replay import TransitionBatch


def test_td_target_and_clipping_on_a_hand_case() -> None:
    gamma = 0.98
    clip = 1.0 / (1.0 - gamma)  # 50
    reward = torch.tensor([-1.0, 0.0, -1.0, 0.0])
    next_q = torch.tensor([-10.0, 5.0, -60.0, -0.5])
    # -1 - 9.8 = -10.8; 0 + 4.9 -> clipped to 0; -1 - 58.8 = -59.8 -> -50; -0.49
    expected = torch.tensor([-10.8, 0.0, -50.0, -0.49])
    torch.testing.assert_close(td_target(reward, next_q, gamma, clip), expected)
    unclipped_above = td_target(reward, next_q, gamma, clip, clip_positive=False)
    torch.testing.assert_close(unclipped_above, torch.tensor([-10.8, 4.9, -50.0, -0.49]))
    assert DDPGConfig().clip_return == pytest.approx(50.0)


def test_actor_loss_on_a_hand_case() -> None:
    q_pi = torch.tensor([-1.0, -3.0])
    pi = torch.tensor([[0.5, 0.0], [1.0, -1.0]])
    # -mean(Q) = 2; mean((pi/1)^2) = (0.25 + 0 + 1 + 1) / 4 = 0.5625
    loss = deterministic_policy_loss(q_pi, pi, max_action=1.0, action_l2=1.0)
    assert float(loss) == pytest.approx(2.5625)
    loss_scaled = deterministic_policy_loss(q_pi, 2 * pi, max_action=2.0, action_l2=0.5)
    assert float(loss_scaled) == pytest.approx(2.0 + 0.5 * 0.5625)


def test_exploration_noise_and_random_actions() -> None:
    greedy = np.full((4000, 4), 0.9, np.float32)
    rng = np.random.default_rng(0)
    np.testing.assert_allclose(exploration_actions(greedy, 0.0, 0.0, 1.0, rng), greedy)
    noisy = exploration_actions(greedy, 0.2, 0.0, 1.0, rng)
    assert noisy.max() == 1.0  # clipped to the action bound (0.9 + noise often exceeds it)
    centred = exploration_actions(np.zeros_like(greedy), 0.2, 0.0, 1.0, rng)
    assert np.std(centred) == pytest.approx(0.2, abs=0.005)
    mixed = exploration_actions(greedy, 0.0, 0.3, 1.0, rng)
    replaced = np.any(mixed != greedy, axis=1)
    assert replaced.mean() == pytest.approx(0.3, abs=0.03)
    assert mixed[replaced].min() < -0.5  # uniform on [-1, 1], unlike the greedy 0.9


def _batch(rng: np.random.Generator, size: int = 32) -> TransitionBatch:
    def f(*shape: int) -> np.ndarray:
        return rng.standard_normal((size, *shape)).astype(np.float32)

    return TransitionBatch(
        obs=f(5), action=np.clip(f(2), -1, 1), next_obs=f(5), achieved_goal=f(3),
        next_achieved_goal=f(3), goal=f(3), reward=-np.ones(size, np.float32),
        relabelled=np.zeros(size, bool), is_demo=np.zeros(size, bool),
        episode_index=np.zeros(size, np.int64), step=np.zeros(size, np.int64),
        random_action=np.zeros(size, bool),
    )


def _agent(**overrides: object) -> DDPGAgent:
    config = DDPGConfig(hidden_sizes=(16, 16), **overrides)  # type: ignore[arg-type]
    return DDPGAgent(EnvDims(5, 3, 2), config, torch.Generator().manual_seed(0))


def test_actor_loss_does_not_leak_into_the_critic_gradient() -> None:
    agent = _agent()
    batch = _batch(np.random.default_rng(0))
    agent.update_normalizers(batch)
    t = agent.to_torch(batch)
    with torch.no_grad():
        next_q = agent.critic_target(t.next_obs_goal, agent.actor_target(t.next_obs_goal))
        target = td_target(t.reward, next_q, 0.98, 50.0)
    critic_only = (agent.critic(t.obs_goal, t.action) - target).square().mean()
    expected = torch.autograd.grad(critic_only, list(agent.critic.parameters()))
    before = [p.detach().clone() for p in agent.critic.parameters()]
    agent.train_step(batch)
    for gradient, parameter in zip(expected, agent.critic.parameters(), strict=True):
        torch.testing.assert_close(parameter.grad, gradient)
    # Adam's first step moves each weight by about lr * sign(grad).
    moved = [(p.detach() - b).abs().max() for p, b in zip(agent.critic.parameters(), before,
                                                            strict=True)]
    assert max(moved) == pytest.approx(1e-3, rel=0.05)


def test_actor_gradient_is_that_of_the_pre_update_critic() -> None:
    agent = _agent()
    batch = _batch(np.random.default_rng(1))
    agent.update_normalizers(batch)
    t = agent.to_torch(batch)
    pi = agent.actor(t.obs_goal)
    loss = deterministic_policy_loss(agent.critic(t.obs_goal, pi), pi, 1.0, 1.0)
    expected = torch.autograd.grad(loss, list(agent.actor.parameters()))
    agent.train_step(batch)
    for gradient, parameter in zip(expected, agent.actor.parameters(), strict=True):
        torch.testing.assert_close(parameter.grad, gradient)


def test_reward_hook_replaces_the_task_reward() -> None:
    seen = {}

    def hook(t):
        seen["relabelled"] = t.relabelled
        return torch.full_like(t.reward, 7.0)

    agent = _agent(clip_positive_returns=False)
    diagnostics = agent.train_step(_batch(np.random.default_rng(2)), reward_hook=hook)
    assert diagnostics["reward_mean"] == pytest.approx(7.0)
    assert seen["relabelled"].dtype == torch.bool
    plain = _agent(clip_positive_returns=False).train_step(_batch(np.random.default_rng(2)))
    assert plain["reward_mean"] == pytest.approx(-1.0)


def test_polyak_update_on_a_hand_case() -> None:
    agent = _agent(polyak=0.95)
    with torch.no_grad():
        for p in agent.critic.parameters():
            p.fill_(1.0)
        for p in agent.critic_target.parameters():
            p.fill_(0.0)
    agent.update_targets()
    for p in agent.critic_target.parameters():
        torch.testing.assert_close(p, torch.full_like(p, 0.05))


def test_acting_follows_the_latest_weights() -> None:
    agent = _agent()
    obs, goal = np.ones((2, 5)), np.zeros((2, 3))
    before = agent.act(obs, goal)
    agent.train_step(_batch(np.random.default_rng(3)))
    after = agent.act(obs, goal)
    x = torch.from_numpy(agent.normalized_inputs(obs, goal))
    np.testing.assert_allclose(after, agent.actor(x).detach().numpy(), rtol=1e-5, atol=1e-6)
    assert not np.allclose(before, after)
    with pytest.raises(ValueError, match="Generator"):
        agent.act(obs, goal, explore=True)


def test_exploration_sources_mark_the_random_rows() -> None:
    from benchmark.core.ddpg import exploration_actions, exploration_actions_and_sources

    greedy = np.full((200, 2), 0.9, np.float32)
    plain = exploration_actions(greedy, 0.0, 0.3, 1.0, np.random.default_rng(3))
    actions, random_rows = exploration_actions_and_sources(greedy, 0.0, 0.3, 1.0,
                                                           np.random.default_rng(3))
    np.testing.assert_array_equal(actions, plain)  # the same draws, the same actions
    np.testing.assert_array_equal(actions[~random_rows], np.float32(0.9))  # the policy's own
    assert (actions[random_rows] != np.float32(0.9)).all() and 30 < random_rows.sum() < 90


def _zero_target_critic(agent: DDPGAgent) -> None:
    """Q'(s', g, a) = 0 everywhere, so the TD target is the (clipped) reward itself."""
    with torch.no_grad():
        for parameter in agent.critic_target.parameters():
            parameter.zero_()


def test_the_hooks_reward_is_the_td_target() -> None:
    # With Q' = 0 and no clipping above, y = r: the critic's loss and gradient must be those
    # of mean((Q(s, g, a) - r_hook)^2), with the hook's per-row reward, not the task's.
    agent = _agent(clip_positive_returns=False)
    _zero_target_critic(agent)
    batch = _batch(np.random.default_rng(4), size=6)
    agent.update_normalizers(batch)
    hooked = torch.tensor([3.0, -1.0, 0.5, 2.0, -0.25, 7.0])
    t = agent.to_torch(batch)
    hand_loss = (agent.critic(t.obs_goal, t.action) - hooked).square().mean()
    expected = torch.autograd.grad(hand_loss, list(agent.critic.parameters()))
    diagnostics = agent.train_step(batch, reward_hook=lambda _: hooked.clone())
    assert diagnostics["target_mean"] == pytest.approx(float(hooked.mean()))
    assert diagnostics["critic_loss"] == pytest.approx(float(hand_loss.detach()))
    for gradient, parameter in zip(expected, agent.critic.parameters(), strict=True):
        torch.testing.assert_close(parameter.grad, gradient)


def test_the_td_target_clips_the_hooks_reward() -> None:
    # The same with the default clip to [-1/(1-gamma), 0]: y = clip(r_hook, -50, 0).
    agent = _agent()
    _zero_target_critic(agent)
    batch = _batch(np.random.default_rng(5), size=4)
    agent.update_normalizers(batch)
    hooked = torch.tensor([3.0, -1.0, -80.0, -0.5])
    clipped = torch.tensor([0.0, -1.0, -50.0, -0.5])
    t = agent.to_torch(batch)
    hand_loss = (agent.critic(t.obs_goal, t.action) - clipped).square().mean()
    diagnostics = agent.train_step(batch, reward_hook=lambda _: hooked.clone())
    assert diagnostics["target_mean"] == pytest.approx(float(clipped.mean()))
    assert diagnostics["critic_loss"] == pytest.approx(float(hand_loss.detach()))


def test_env_dims_from_a_goal_env() -> None:
    import gymnasium as gym

    class Env:
        observation_space = gym.spaces.Dict({
            "observation": gym.spaces.Box(-1, 1, (7,)),
            "achieved_goal": gym.spaces.Box(-1, 1, (3,)),
            "desired_goal": gym.spaces.Box(-1, 1, (2,))})
        action_space = gym.spaces.Box(np.array([-2.0, -0.5], np.float32),
                                     np.array([2.0, 0.5], np.float32))

    assert EnvDims.from_env(Env()) == EnvDims(obs_size=7, goal_size=2, action_size=2,
                                              max_action=2.0)
    assert EnvDims(1, 1, 1).max_action == 1.0


def test_inputs_are_clipped_then_normalised() -> None:
    agent = _agent(obs_clip=3.0)
    batch = _batch(np.random.default_rng(6), size=4)
    batch.obs[0, 0], batch.goal[0, 0] = 100.0, -100.0  # clipped to +-3 before the statistics
    agent.update_normalizers(batch)
    obs = np.clip(batch.obs, -3, 3)
    goal = np.clip(batch.goal, -3, 3)
    np.testing.assert_allclose(agent.obs_normalizer.mean, obs.mean(axis=0), rtol=1e-6)
    np.testing.assert_allclose(agent.goal_normalizer.mean, goal.mean(axis=0), rtol=1e-6)
    raw_obs, raw_goal = np.array([[50.0, 0, 0, 0, 0]]), np.array([[0.0, -50.0, 0]])
    expected = np.concatenate([
        np.clip((np.clip(raw_obs, -3, 3) - obs.mean(0)) / obs.std(0), -5, 5),
        np.clip((np.clip(raw_goal, -3, 3) - goal.mean(0)) / goal.std(0), -5, 5)], axis=-1)
    np.testing.assert_allclose(agent.normalized_inputs(raw_obs, raw_goal), expected, rtol=1e-5)
    torch_inputs = agent.normalized_inputs_torch(torch.from_numpy(raw_obs).float(),
                                                 torch.from_numpy(raw_goal).float())
    np.testing.assert_allclose(torch_inputs.numpy(), expected, rtol=1e-5, atol=1e-6)
    t = agent.to_torch(batch)
    np.testing.assert_allclose(t.obs_goal.numpy(), agent.normalized_inputs(batch.obs, batch.goal),
                               rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(t.next_obs_goal.numpy(),
                               agent.normalized_inputs(batch.next_obs, batch.goal),
                               rtol=1e-5, atol=1e-6)
    assert t.relabelled.dtype == torch.bool and t.is_demo.dtype == torch.bool
    assert t.source is batch


def test_explore_with_a_generator_is_exploration_of_the_greedy_action() -> None:
    agent = _agent(noise_std=0.1, random_action_probability=0.5)
    obs, goal = np.ones((6, 5)), np.zeros((6, 3))
    greedy = agent.act(obs, goal)
    actions, random_rows = agent.explore(obs, goal, np.random.default_rng(8))
    expected, expected_rows = exploration_actions_and_sources(
        greedy, 0.1, 0.5, 1.0, np.random.default_rng(8))
    np.testing.assert_array_equal(actions, expected)
    np.testing.assert_array_equal(random_rows, expected_rows)
    np.testing.assert_array_equal(agent.act(obs, goal, np.random.default_rng(8), explore=True),
                                  expected)
    assert agent.act(obs, goal).dtype == np.float32


def test_exploration_scales_with_the_action_bound() -> None:
    rng = np.random.default_rng(0)
    actions, random_rows = exploration_actions_and_sources(np.zeros((4000, 2)), 0.2, 0.0, 2.0,
                                                           rng)
    assert not random_rows.any() and actions.dtype == np.float32
    assert np.std(actions) == pytest.approx(0.4, abs=0.01)  # 0.2 * max_action
    uniform, rows = exploration_actions_and_sources(np.zeros((4000, 2)), 0.0, 1.0, 2.0, rng)
    assert rows.all() and uniform.min() < -1.9 and uniform.max() > 1.9
    assert np.abs(uniform).max() <= 2.0


def test_a_checkpoint_restores_the_whole_agent() -> None:
    agent = _agent()
    batch = _batch(np.random.default_rng(7))
    agent.update_normalizers(batch)
    agent.train_step(batch)
    agent.update_targets()
    state = agent.state_dict()
    restored = DDPGAgent(EnvDims(5, 3, 2), DDPGConfig(hidden_sizes=(16, 16)),
                         torch.Generator().manual_seed(1))
    restored.load_state_dict(state)
    assert restored.updates == agent.updates == 1
    obs, goal = np.ones((3, 5)), np.zeros((3, 3))
    np.testing.assert_array_equal(restored.act(obs, goal), agent.act(obs, goal))
    for name in ("actor", "critic", "actor_target", "critic_target"):
        for a, b in zip(getattr(agent, name).parameters(), getattr(restored, name).parameters(),
                        strict=True):
            torch.testing.assert_close(a, b)
    # The same next update: optimiser moments and normaliser statistics came along.
    after = agent.train_step(batch)
    assert restored.train_step(batch) == after


def test_diagnostics_of_a_step_by_hand() -> None:
    agent = _agent()
    _zero_target_critic(agent)
    batch = _batch(np.random.default_rng(9), size=4)
    agent.update_normalizers(batch)
    t = agent.to_torch(batch)
    q = agent.critic(t.obs_goal, t.action).detach()
    pi = agent.actor(t.obs_goal).detach()
    q_pi = agent.critic(t.obs_goal, pi).detach()
    diagnostics = agent.train_step(batch)  # task reward -1, Q' = 0: y = -1
    assert set(diagnostics) == {"critic_loss", "actor_loss", "q_mean", "target_mean",
                                "reward_mean"}
    assert diagnostics["q_mean"] == pytest.approx(float(q.mean()), rel=1e-5)
    assert diagnostics["target_mean"] == pytest.approx(-1.0)
    assert diagnostics["critic_loss"] == pytest.approx(float(((q + 1) ** 2).mean()), rel=1e-5)
    assert diagnostics["actor_loss"] == pytest.approx(
        float(-q_pi.mean() + (pi ** 2).mean()), rel=1e-5)
    assert agent.updates == 1


def test_an_update_times_each_of_its_phases() -> None:
    from benchmark.core.phases import timing_phases

    agent = _agent()
    with timing_phases() as totals:
        agent.train_step(_batch(np.random.default_rng(10)))
        agent.update_targets()
    assert set(totals) == {"ddpg.inputs", "ddpg.reward", "ddpg.target", "ddpg.critic_forward",
                           "ddpg.actor_forward", "ddpg.backward", "ddpg.optimizer",
                           "ddpg.target_update"}


def test_inputs_are_clipped_on_both_sides_and_keep_leading_dims() -> None:
    agent = _agent(obs_clip=3.0, norm_clip=2.0)
    assert agent.obs_normalizer.clip == agent.goal_normalizer.clip == 2.0
    batch = _batch(np.random.default_rng(11), size=4)
    batch.obs[1, 1], batch.goal[1, 2] = -100.0, 100.0
    agent.update_normalizers(batch)
    obs, goal = np.clip(batch.obs, -3, 3), np.clip(batch.goal, -3, 3)
    np.testing.assert_allclose(agent.obs_normalizer.sum, obs.astype(np.float64).sum(0),
                               rtol=1e-6)
    np.testing.assert_allclose(agent.goal_normalizer.sum, goal.astype(np.float64).sum(0),
                               rtol=1e-6)
    raw_obs = np.full((2, 3, 5), -50.0)  # leading dims [2, 3]
    raw_goal = np.full((2, 3, 3), 50.0)
    expected = np.concatenate([
        np.clip((-3.0 - obs.mean(0)) / obs.std(0), -2, 2) * np.ones((2, 3, 5)),
        np.clip((3.0 - goal.mean(0)) / goal.std(0), -2, 2) * np.ones((2, 3, 3))], axis=-1)
    np.testing.assert_allclose(agent.normalized_inputs(raw_obs, raw_goal), expected, rtol=1e-5)
    torch_inputs = agent.normalized_inputs_torch(torch.full((2, 3, 5), -50.0),
                                                 torch.full((2, 3, 3), 50.0))
    np.testing.assert_allclose(torch_inputs.numpy(), expected, rtol=1e-5, atol=1e-6)
    t = agent.to_torch(batch)
    np.testing.assert_array_equal(t.obs.numpy(), batch.obs)  # raw values, unclipped
    np.testing.assert_array_equal(t.next_obs.numpy(), batch.next_obs)
    np.testing.assert_array_equal(t.goal.numpy(), batch.goal)
    np.testing.assert_array_equal(t.action.numpy(), batch.action)


def test_agent_construction_by_hand() -> None:
    from benchmark.core.networks import Actor, Critic

    config = DDPGConfig(hidden_sizes=(8,), actor_lr=1e-2, critic_lr=3e-2)
    agent = DDPGAgent(EnvDims(5, 3, 2, max_action=2.0), config, torch.Generator().manual_seed(4))
    # Actor then critic, both drawn from the run's generator; targets start as copies.
    generator = torch.Generator().manual_seed(4)
    actor = Actor(8, 2, (8,), 2.0, generator)
    critic = Critic(8, 2, (8,), 2.0, generator)
    for mine, theirs in ((agent.actor, actor), (agent.critic, critic),
                         (agent.actor_target, actor), (agent.critic_target, critic)):
        assert mine.max_action == 2.0
        for a, b in zip(mine.parameters(), theirs.parameters(), strict=True):
            torch.testing.assert_close(a, b)
    assert not any(p.requires_grad for p in [*agent.actor_target.parameters(),
                                              *agent.critic_target.parameters()])
    before = [p.detach().clone() for p in [*agent.actor.parameters(),
                                            *agent.critic.parameters()]]
    agent.train_step(_batch(np.random.default_rng(12)))
    moved = [(p.detach() - b).abs().max().item() for p, b in zip(
        [*agent.actor.parameters(), *agent.critic.parameters()], before, strict=True)]
    n_actor = len(list(agent.actor.parameters()))
    assert max(moved[:n_actor]) == pytest.approx(1e-2, rel=0.05)  # Adam: about lr per weight
    assert max(moved[n_actor:]) == pytest.approx(3e-2, rel=0.05)
    agent.train_step(_batch(np.random.default_rng(13)))
    assert agent.updates == 2
    with pytest.raises(ValueError, match=r"^exploration needs an explicit numpy Generator$"):
        agent.act(np.zeros((1, 5)), np.zeros((1, 3)), explore=True)


def test_the_actor_loss_sees_the_batch_and_the_detached_q() -> None:
    agent = _agent()
    batch = _batch(np.random.default_rng(14), size=5)
    seen = {}

    def actor_loss(inputs):
        seen["inputs"] = inputs
        return deterministic_policy_loss(inputs.q_pi, inputs.pi, inputs.max_action,
                                         inputs.action_l2), {"extra": inputs.q_data.mean()}

    t = agent.to_torch(batch)
    q = agent.critic(t.obs_goal, t.action).detach()
    diagnostics = agent.train_step(batch, actor_loss=actor_loss)
    inputs = seen["inputs"]
    assert inputs.batch.source is batch
    torch.testing.assert_close(inputs.q_data, q)
    assert not inputs.q_data.requires_grad
    assert diagnostics["extra"] == pytest.approx(float(q.mean()), rel=1e-5)


def test_target_max_bounds_the_td_target() -> None:
    agent = _agent(clip_positive_returns=False)
    with torch.no_grad():
        for parameter in agent.critic_target.parameters():
            parameter.zero_()
        agent.critic_target.body.layers[-1].bias.fill_(100.0)  # Q' = 100: y = -1 + 98
    batch = _batch(np.random.default_rng(15), size=4)
    assert agent.train_step(batch)["target_mean"] == pytest.approx(97.0)
    assert agent.train_step(batch, target_max=10.0)["target_mean"] == pytest.approx(10.0)


def test_exploration_noise_is_added_and_clipped_on_both_sides() -> None:
    greedy = np.array([[0.5, -0.95], [-0.95, 0.0]] * 50, np.float32)
    actions = exploration_actions(greedy, 0.3, 0.0, 1.0, np.random.default_rng(3))
    noise = 0.3 * np.random.default_rng(3).standard_normal(greedy.shape)
    np.testing.assert_allclose(actions, np.clip(greedy + noise, -1.0, 1.0), rtol=1e-6)
    assert actions.min() == -1.0 and actions.max() == 1.0

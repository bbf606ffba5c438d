"""RAIL's pieces (reconstruction) against hand-computed cases, and its ablation switches."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

import tasks
from benchmark.core.config import config_to_dict
from benchmark.core.evaluation import EvaluationConfig
from benchmark.core.replay import EpisodeArrays, EpisodeReplayBuffer, sample_her_transitions
from benchmark.methods import rail
from benchmark.methods.registry import get_method, method_names
from tasks.demonstrator import expert_policy, run_episode

RAIL_NAMES = ("rail", "rail-no-vr", "rail-no-hc", "rail-no-vr-no-hc", "rail-fixed-w",
              "rail-no-disc")
HORIZON = 6


def _never_reached(achieved: np.ndarray, desired: np.ndarray) -> np.ndarray:
    return np.where(np.all(achieved == desired, axis=-1), 0.0, -1.0).astype(np.float32)


def _tagged_demos(n: int = 3) -> EpisodeArrays:
    """Achieved goal of demo e at step s is (e, s, 7); desired goals are (-e, -1, -1)."""
    episode = np.arange(n, dtype=np.float32)[:, None].repeat(HORIZON + 1, axis=1)
    step = np.arange(HORIZON + 1, dtype=np.float32)[None, :].repeat(n, axis=0)
    achieved = np.stack([episode, step, np.full_like(step, 7.0)], axis=-1)
    desired = np.stack([-episode[:, :HORIZON], -np.ones((n, HORIZON), np.float32),
                        -np.ones((n, HORIZON), np.float32)], axis=-1)
    return EpisodeArrays(observations=np.concatenate([achieved, achieved], axis=-1),
                         achieved_goals=achieved, desired_goals=desired,
                         actions=np.zeros((n, HORIZON, 4), np.float32))


def _demo_buffer(demos: EpisodeArrays) -> EpisodeReplayBuffer:
    buffer = EpisodeReplayBuffer(demos.n_episodes, HORIZON, 6, 3, 4, _never_reached, 0.8)
    buffer.store(demos, is_demo=True, permanent=True)
    return buffer


def test_variable_reward_weight_by_hand() -> None:
    assert rail.variable_reward_weight(0.0, 1.0, 0.1) == pytest.approx(1.0)
    assert rail.variable_reward_weight(1.0, 1.0, 0.1) == pytest.approx(0.1)
    assert rail.variable_reward_weight(0.5, 1.0, 0.1) == pytest.approx(0.55)
    assert rail.variable_reward_weight(0.25, 2.0, 0.0) == pytest.approx(1.5)
    # Out-of-range success rates are clamped, never extrapolated.
    assert rail.variable_reward_weight(-0.5, 1.0, 0.1) == pytest.approx(1.0)
    assert rail.variable_reward_weight(1.5, 1.0, 0.1) == pytest.approx(0.1)


def test_smoothed_success_by_hand() -> None:
    assert rail.smoothed_success(0.2, 1.0, 0.9) == pytest.approx(0.28)
    assert rail.smoothed_success(0.5, 0.0, 0.0) == pytest.approx(0.0)


def test_combined_reward_by_hand() -> None:
    task = torch.tensor([-1.0, 0.0, -1.0])
    imitation = torch.tensor([0.5, 2.0, 0.0])
    vr = rail.combined_reward(task, imitation, 0.4, variable_reward=True)
    torch.testing.assert_close(vr, torch.tensor([-0.8, 0.8, -1.0]))
    imitation_only = rail.combined_reward(task, imitation, 0.4, variable_reward=False)
    torch.testing.assert_close(imitation_only, torch.tensor([0.2, 0.8, 0.0]))


def test_hc_gives_the_discriminator_hindsight_copies_of_the_demos() -> None:
    demos = _tagged_demos()
    config = rail.RAILConfig()
    batch = rail.discriminator_demo_batch(_demo_buffer(demos), config, np.random.default_rng(0))
    assert len(batch) == config.discriminator.batch_size
    assert batch.relabelled.all() and batch.is_demo.all()
    # Each goal is the achieved goal of the same demo at a later step in [t+1, T].
    np.testing.assert_array_equal(batch.goal[:, 0], batch.episode_index)
    assert np.all(batch.goal[:, 1] >= batch.step + 1) and np.all(batch.goal[:, 1] <= HORIZON)
    np.testing.assert_array_equal(batch.goal[:, 2], 7.0)
    # ... and the task reward is recomputed for it (our reward: 0 only on exact arrival).
    np.testing.assert_array_equal(batch.reward, _never_reached(batch.next_achieved_goal,
                                                               batch.goal))


def test_without_hc_the_discriminator_sees_the_original_goals() -> None:
    config = get_method("rail-no-hc").config_type()
    batch = rail.discriminator_demo_batch(_demo_buffer(_tagged_demos()), config,
                                          np.random.default_rng(0))
    assert not batch.relabelled.any()
    np.testing.assert_array_equal(batch.goal[:, 0], -batch.episode_index)
    np.testing.assert_array_equal(batch.goal[:, 1:], -1.0)


def test_hc_copies_original_demos_into_the_critic_batch() -> None:
    demos = _tagged_demos()
    buffer = _demo_buffer(demos)
    rng = np.random.default_rng(1)
    agent = sample_her_transitions(_tagged_demos(2), 5, 0.8, _never_reached, rng)
    config = dataclasses.replace(rail.RAILConfig(), demo_batch_size=7)
    batch = rail.critic_batch(agent, buffer, config, rng)
    assert len(batch) == 5 + 7
    np.testing.assert_array_equal(batch.goal[:5], agent.goal)  # agent rows untouched, first
    demo_rows = slice(5, None)
    assert batch.is_demo[demo_rows].all() and not batch.is_demo[:5].any()
    assert not batch.relabelled[demo_rows].any()
    np.testing.assert_array_equal(batch.goal[demo_rows, 0], -batch.episode_index[demo_rows])


def test_without_hc_the_critic_never_sees_demos() -> None:
    rng = np.random.default_rng(1)
    agent = sample_her_transitions(_tagged_demos(2), 5, 0.8, _never_reached, rng)
    config = get_method("rail-no-hc").config_type()
    assert rail.critic_batch(agent, _demo_buffer(_tagged_demos()), config, rng) is agent


def test_each_ablation_changes_only_its_switch() -> None:
    assert set(RAIL_NAMES) <= set(method_names())
    reference = config_to_dict(rail.RAILConfig())
    expected = {
        "rail": {},
        "rail-no-vr": {"variable_reward": False},
        "rail-no-hc": {"hindsight_copy": False},
        "rail-no-vr-no-hc": {"variable_reward": False, "hindsight_copy": False},
        "rail-fixed-w": {"weight_schedule": False},
        "rail-no-disc": {"adversarial": False},
    }
    for name, switched in expected.items():
        method = get_method(name)
        config = config_to_dict(method.config_type())
        differing = {k: v for k, v in config.items() if reference[k] != v}
        assert differing == switched, name
        assert config_to_dict(method.default_config()) == config


def test_parts_kept_by_hand() -> None:
    parts = {name: rail.parts_kept(get_method(name).config_type()) for name in RAIL_NAMES}
    assert parts["rail"] == set(rail.PARTS)
    assert parts["rail-no-vr"] == {"discriminator", "hindsight copy"}
    assert parts["rail-no-vr-no-hc"] == {"discriminator"}
    assert parts["rail-fixed-w"] == {"task reward", "discriminator", "hindsight copy"}
    assert parts["rail-no-disc"] == {"task reward", "hindsight copy"}  # no weight to schedule


def test_one_part_pairs_differ_in_their_part_and_none_is_missing() -> None:
    from benchmark.report.tables import ONE_PART_PAIRS

    parts = {name: rail.parts_kept(get_method(name).config_type()) for name in RAIL_NAMES}
    for with_, without, part in ONE_PART_PAIRS:
        assert parts[with_] - parts[without] == {part}, (with_, without)
        assert parts[without] < parts[with_], (with_, without)
    one_apart = {(a, b) for a in RAIL_NAMES for b in RAIL_NAMES
                 if parts[b] < parts[a] and len(parts[a] - parts[b]) == 1}
    assert one_apart == {(a, b) for a, b, _ in ONE_PART_PAIRS}


class _FixedRewardTrainer:
    """Stands in for the discriminator: r_D of the i-th row is ``rewards[i]``."""

    def __init__(self, rewards: list[float]) -> None:
        self.rewards = torch.tensor(rewards)
        self.calls = 0

    def reward(self, inputs: torch.Tensor) -> torch.Tensor:
        self.calls += 1
        return self.rewards


def _variant_reward(name: str, success_rate: float | None) -> tuple[torch.Tensor, int]:
    """Each variant's critic reward on a hand-made batch (task rewards -1, 0, -1; r_D 0.5,
    2, 6 where 6 is clipped to max_imitation_reward 4) with w_max 2, w_min 0.1, w_fixed
    0.5; ``success_rate`` is one cycle's success folded into the schedule (smoothing 0)."""
    config = dataclasses.replace(get_method(name).config_type(), imitation_weight_max=2.0,
                                 imitation_weight_min=0.1, fixed_imitation_weight=0.5,
                                 success_smoothing=0.0)
    schedule = rail.VariableRewardSchedule(config)
    if success_rate is not None:
        schedule.update(success_rate)
    trainer = _FixedRewardTrainer([0.5, 2.0, 6.0])
    agent = type("Agent", (), {"dims": type("Dims", (), {"max_action": 1.0})()})()
    learner = rail.RAILLearner(agent, trainer, schedule, None, None, config, None)
    batch = type("Batch", (), {"reward": torch.tensor([-1.0, 0.0, -1.0]),
                               "obs_goal": torch.zeros(3, 2), "action": torch.zeros(3, 4)})()
    return learner.reward_hook(batch), trainer.calls


@pytest.mark.parametrize(("name", "success_rate", "expected"), [
    ("rail", None, [-1.0 + 2.0 * 0.5, 0.0 + 2.0 * 2.0, -1.0 + 2.0 * 4.0]),  # w = w_max
    ("rail", 1.0, [-1.0 + 0.1 * 0.5, 0.0 + 0.1 * 2.0, -1.0 + 0.1 * 4.0]),  # w = w_min
    ("rail", 0.5, [-1.0 + 1.05 * 0.5, 0.0 + 1.05 * 2.0, -1.0 + 1.05 * 4.0]),
    ("rail-fixed-w", 1.0, [-1.0 + 0.5 * 0.5, 0.0 + 0.5 * 2.0, -1.0 + 0.5 * 4.0]),
    ("rail-no-vr", 1.0, [0.5 * 0.5, 0.5 * 2.0, 0.5 * 4.0]),
    ("rail-no-hc", 1.0, [-1.0 + 0.1 * 0.5, 0.0 + 0.1 * 2.0, -1.0 + 0.1 * 4.0]),
    ("rail-no-disc", 0.0, [-1.0, 0.0, -1.0]),
])
def test_each_variant_rewards_a_hand_made_batch(name: str, success_rate: float | None,
                                                expected: list[float]) -> None:
    reward, calls = _variant_reward(name, success_rate)
    torch.testing.assert_close(reward, torch.tensor(expected))
    assert calls == (0 if name == "rail-no-disc" else 1)  # no discriminator is asked


def test_imitation_weight_of_each_variant() -> None:
    def weight(name: str, success: float) -> float:
        config = dataclasses.replace(get_method(name).config_type(), success_smoothing=0.0,
                                     fixed_imitation_weight=0.5)
        schedule = rail.VariableRewardSchedule(config)
        return schedule.update(success)

    assert weight("rail", 1.0) == pytest.approx(0.1)
    assert weight("rail-fixed-w", 1.0) == pytest.approx(0.5)
    assert weight("rail-no-vr", 1.0) == pytest.approx(0.5)
    assert weight("rail-no-disc", 0.0) == 0.0


def test_return_upper_bound_by_hand() -> None:
    config = rail.RAILConfig()  # max_imitation_reward 4, gamma 0.98
    assert rail.return_upper_bound(0.5, config) == pytest.approx(0.5 * 4.0 / 0.02)
    assert rail.return_upper_bound(0.0, config) == 0.0


def test_bounded_targets_clip_at_the_bound() -> None:
    from benchmark.core.ddpg import td_target

    reward = torch.tensor([1.0, 0.5, -1.0])
    next_q = torch.tensor([200.0, 10.0, -100.0])
    unbounded = td_target(reward, next_q, 0.98, 50.0, clip_positive=False)
    torch.testing.assert_close(unbounded, torch.tensor([197.0, 10.3, -50.0]))
    bounded = td_target(reward, next_q, 0.98, 50.0, clip_positive=False, target_max=100.0)
    torch.testing.assert_close(bounded, torch.tensor([100.0, 10.3, -50.0]))


def test_no_disc_trains_no_discriminator() -> None:
    env = tasks.make("Reach")
    demos = [run_episode(env, expert_policy("Reach"), seed=1000 + i) for i in range(2)]
    env.close()
    records = get_method("rail-no-disc").train(
        lambda: tasks.make("Reach"), demos, 200, 0,
        evaluation=EvaluationConfig(every_env_steps=100, episodes=1))
    diagnostics = records[-1].diagnostics
    assert diagnostics["imitation_weight"] == 0.0
    assert diagnostics["imitation_reward_mean"] == 0.0 and diagnostics["q_upper_bound"] == 0.0
    assert not any(name.startswith(("d_", "discriminator")) for name in diagnostics)
    assert "critic_loss" in diagnostics


def test_a_control_without_vr_and_without_d_is_refused() -> None:
    with pytest.raises(ValueError, match="adversarial"):
        rail.RAILConfig(adversarial=False, variable_reward=False)


def test_a_config_contradicting_the_method_name_is_refused() -> None:
    with pytest.raises(ValueError, match=r"^config field 'variable_reward' is True but method "
                                         r"'rail-no-vr' fixes it to False$"):
        get_method("rail-no-vr").train(lambda: tasks.make("Reach"), [], 100, 0,
                                       rail.RAILConfig())
    # An unregistered RAIL (no name yet) is called rail.
    with pytest.raises(ValueError, match=r"^config field 'variable_reward' is False but method "
                                         r"'rail' fixes it to True$"):
        rail.RAIL().train(lambda: tasks.make("Reach"), [], 100, 0,
                          rail.RAILConfig(variable_reward=False))


def test_rail_without_demonstrations_is_refused() -> None:
    with pytest.raises(ValueError, match=r"^RAIL needs demonstrations$"):
        get_method("rail").train(lambda: tasks.make("Reach"), None, 100, 0)


def test_bad_config_fields_name_themselves() -> None:
    with pytest.raises(ValueError, match="imitation_weight_min"):
        rail.RAILConfig(imitation_weight_min=2.0, imitation_weight_max=1.0)
    with pytest.raises(ValueError, match="success_smoothing"):
        rail.RAILConfig(success_smoothing=1.0)


@pytest.mark.slow
def test_rail_learns_reach_from_ten_expert_demos() -> None:
    """Learning check: measured 1.0 success after 2000 env steps (10 demos, seed 0; 0.15 at
    1000, imitation weight 0.81 at 2000 and 0.47 at 3000)."""
    env = tasks.make("Reach")
    policy = expert_policy("Reach")
    demos = [run_episode(env, policy, seed=1000 + i) for i in range(10)]
    env.close()
    records = get_method("rail").train(
        lambda: tasks.make("Reach"), demos, 3000, 0,
        evaluation=EvaluationConfig(every_env_steps=1000, episodes=20),
        recorder=lambda record: record.success_rate >= 0.8,  # stop once solved
    )
    assert records[0].success_rate < 0.5
    assert max(r.success_rate for r in records[-2:]) >= 0.8
    diagnostics = records[-1].diagnostics
    # D separates demos from the agent, and VR lowered w as the agent began to succeed.
    assert diagnostics["d_expert"] > diagnostics["d_agent"]
    assert diagnostics["imitation_weight"] < 1.0


def test_discriminator_outputs_split_by_goal_and_action_source() -> None:
    batch = sample_her_transitions(_tagged_demos(2), 6, 0.5, _never_reached,
                                   np.random.default_rng(0))
    batch = dataclasses.replace(batch, relabelled=np.array([1, 1, 0, 0, 0, 1], bool),
                                random_action=np.array([1, 0, 0, 0, 1, 0], bool))
    d = np.array([0.9, 0.8, 0.1, 0.2, 0.3, 0.7])
    split = rail.source_split_outputs(d, batch, "d_agent")
    assert split == pytest.approx({"d_agent_relabelled": 0.8, "d_agent_original_goal": 0.2,
                                   "d_agent_random_action": 0.6,
                                   "d_agent_policy_action": 0.45})
    demo = dataclasses.replace(batch, is_demo=np.ones(6, bool),
                               relabelled=np.ones(6, bool))
    assert rail.source_split_outputs(d, demo, "d_expert") == pytest.approx(
        {"d_expert_relabelled": d.mean()})  # demos have no exploration, no original goal here


def test_discriminator_sees_only_policy_actions_when_asked() -> None:
    demos = _tagged_demos(4)
    random_actions = np.zeros((4, HORIZON), bool)
    random_actions[:, ::2] = True  # half the agent's actions were uniform random draws
    buffer = EpisodeReplayBuffer(4, HORIZON, 6, 3, 4, _never_reached, 0.8)
    buffer.store(dataclasses.replace(demos, random_actions=random_actions), is_demo=False)
    base = rail.RAILConfig(discriminator=rail.DiscriminatorConfig(batch_size=16))
    policy_only = dataclasses.replace(base, discriminator_agent_actions="policy")

    everything = rail.discriminator_agent_batch(buffer, base, np.random.default_rng(3))
    assert everything.random_action.any()  # the default keeps exploration's rows

    batch = rail.discriminator_agent_batch(buffer, policy_only, np.random.default_rng(3))
    assert len(batch) == 16 and not batch.random_action.any()
    # The rows are the policy rows of successive ordinary draws, in order.
    rng = np.random.default_rng(3)
    draws = [buffer.sample(16, rng) for _ in range(3)]
    expected = np.concatenate([d.step[~d.random_action] for d in draws])[:16]
    np.testing.assert_array_equal(batch.step, expected)
    assert np.all(batch.step % 2 == 1)


def test_policy_only_discriminator_rows_need_policy_actions() -> None:
    with pytest.raises(ValueError, match="discriminator_agent_actions"):
        rail.RAILConfig(discriminator_agent_actions="policy", random_action_probability=1.0)
    with pytest.raises(ValueError, match="discriminator_agent_actions"):
        rail.RAILConfig(discriminator_agent_actions="noise")


CriticStepCase = tuple[dict[str, float], torch.Tensor, list[torch.Tensor], list[torch.Tensor]]


def _critic_step_case(bound: bool, target_q: float) -> CriticStepCase:
    """One ``RAILLearner.critic_step`` with a real agent and discriminator, the target
    critic made to output ``target_q`` everywhere; returns the diagnostics, the reward
    computed by hand (r_task + w * min(softplus(D), max_r_D) on the very rows the learner
    samples), the gradient of the hand-built critic loss with TD target
    ``clip(r + gamma * target_q, -50, upper)`` and the critic's actual gradient."""
    from benchmark.core.ddpg import DDPGAgent, EnvDims
    from benchmark.core.discriminator import DiscriminatorTrainer, discriminator_inputs

    config = dataclasses.replace(
        rail.RAILConfig(), hidden_sizes=(16, 16), batch_size=5, demo_batch_size=3,
        max_imitation_reward=0.7, bound_positive_returns=bound,
        discriminator=rail.DiscriminatorConfig(hidden_sizes=(8,)))
    generator = torch.Generator().manual_seed(0)
    agent = DDPGAgent(EnvDims(6, 3, 4), config, generator)
    with torch.no_grad():
        for parameter in agent.critic_target.parameters():
            parameter.zero_()
        agent.critic_target.body.layers[-1].bias.fill_(target_q)
    trainer = DiscriminatorTrainer(6 + 3 + 4, config.discriminator, generator)
    schedule = rail.VariableRewardSchedule(config)
    schedule.update(0.5)  # w = 0.1 + 0.9 * (1 - 0.05) = 0.955
    agent_buffer = EpisodeReplayBuffer(2, HORIZON, 6, 3, 4, _never_reached, 0.8)
    agent_buffer.store(dataclasses.replace(_tagged_demos(2), actions=np.full(
        (2, HORIZON, 4), 0.3, np.float32)))
    demo_buffer = _demo_buffer(_tagged_demos(3))
    agent.update_normalizers(demo_buffer.sample(32, np.random.default_rng(1)))
    learner = rail.RAILLearner(agent, trainer, schedule, agent_buffer, demo_buffer, config,
                               np.random.default_rng(9))
    # The rows critic_step will draw, from a generator in the same state.
    rng = np.random.default_rng(9)
    rows = rail.critic_batch(agent_buffer.sample(config.batch_size, rng), demo_buffer, config,
                             rng)
    t = agent.to_torch(rows)
    imitation = trainer.reward(discriminator_inputs(t.obs_goal, t.action)).clamp(max=0.7)
    reward = t.reward + schedule.weight * imitation
    upper = rail.return_upper_bound(schedule.weight, config) if bound else None
    target = (reward + config.gamma * target_q).clamp(-config.clip_return, upper)
    loss = (agent.critic(t.obs_goal, t.action) - target).square().mean()
    expected = list(torch.autograd.grad(loss, list(agent.critic.parameters())))
    diagnostics = learner.critic_step()
    return diagnostics, reward, expected, [p.grad for p in agent.critic.parameters()]


def test_the_critic_learns_from_the_variable_reward() -> None:
    # Q' = 0: the TD target is RAIL's reward r_task + w * r_D itself, row by row.
    diagnostics, reward, expected, actual = _critic_step_case(bound=False, target_q=0.0)
    assert diagnostics["reward_mean"] == pytest.approx(float(reward.mean()))
    assert diagnostics["target_mean"] == pytest.approx(float(reward.mean()))
    assert torch.unique(reward).numel() > 2  # per-row rewards, not one constant
    for gradient, got in zip(expected, actual, strict=True):
        torch.testing.assert_close(got, gradient)


def test_bound_positive_returns_clips_targets_at_the_return_bound() -> None:
    # Q' = 1000: y = r + 980 exceeds w * 0.7 / 0.02 = 33.4 on every row, so the bounded
    # target is the bound; unbounded, it is r + 980.
    bounded, _, expected, actual = _critic_step_case(bound=True, target_q=1000.0)
    bound = 0.955 * 0.7 / (1 - 0.98)
    assert bounded["q_upper_bound"] == pytest.approx(bound)
    assert bounded["target_mean"] == pytest.approx(bound)
    for gradient, got in zip(expected, actual, strict=True):
        torch.testing.assert_close(got, gradient)
    unbounded, reward, expected, actual = _critic_step_case(bound=False, target_q=1000.0)
    assert unbounded["target_mean"] == pytest.approx(float(reward.mean()) + 980.0, rel=1e-5)
    for gradient, got in zip(expected, actual, strict=True):
        torch.testing.assert_close(got, gradient)


@pytest.mark.parametrize(("fields", "good", "field", "message"), [
    ({"discriminator_updates_per_cycle": -1}, {"discriminator_updates_per_cycle": 0},
     "discriminator_updates_per_cycle", "must be >= 0; got -1"),
    ({"imitation_weight_min": -0.1}, {"imitation_weight_min": 0.0}, "imitation_weight_min",
     "need 0 <= imitation_weight_min <= imitation_weight_max; got -0.1, 1.0"),
    ({"imitation_weight_min": 1.5}, {"imitation_weight_min": 1.0}, "imitation_weight_min",
     "need 0 <= imitation_weight_min <= imitation_weight_max; got 1.5, 1.0"),
    ({"fixed_imitation_weight": -1.0}, {"fixed_imitation_weight": 0.0},
     "fixed_imitation_weight", "must be >= 0; got -1.0"),
    ({"success_smoothing": -0.1}, {"success_smoothing": 0.0}, "success_smoothing",
     "must be in [0, 1); got -0.1"),
    ({"success_smoothing": 1.0}, {"success_smoothing": 0.99}, "success_smoothing",
     "must be in [0, 1); got 1.0"),
    ({"max_imitation_reward": 0.0}, {"max_imitation_reward": 1e-6}, "max_imitation_reward",
     "must be > 0; got 0.0"),
    ({"demo_batch_size": 0}, {"demo_batch_size": 1}, "demo_batch_size",
     "must be >= 1; got 0"),
    ({"adversarial": False, "variable_reward": False}, {"adversarial": False},
     "adversarial", "adversarial = false needs variable_reward = true (the task reward is "
     "then the whole reward; without it the reward would be 0)"),
    ({"discriminator_agent_actions": "noise"}, {"discriminator_agent_actions": "policy"},
     "discriminator_agent_actions", "must be 'all' or 'policy'; got 'noise'"),
    ({"discriminator_agent_actions": "policy", "random_action_probability": 1.0},
     {"discriminator_agent_actions": "all", "random_action_probability": 1.0},
     "discriminator_agent_actions",
     "'policy' needs random_action_probability < 1 (no policy actions otherwise)"),
    ({"discriminator_demo_relabel_probability": -0.5},
     {"discriminator_demo_relabel_probability": 0.0},
     "discriminator_demo_relabel_probability", "must be in [0, 1]; got -0.5"),
    ({"discriminator_demo_relabel_probability": 1.5},
     {"discriminator_demo_relabel_probability": 1.0},
     "discriminator_demo_relabel_probability", "must be in [0, 1]; got 1.5"),
])
def test_config_bounds_and_messages(fields, good, field, message) -> None:
    with pytest.raises(ValueError) as error:
        rail.RAILConfig(**fields)
    assert str(error.value) == f"config field {field!r}: {message}"
    config = rail.RAILConfig(**good)
    assert all(getattr(config, k) == v for k, v in good.items())


def test_config_defaults() -> None:
    c = rail.RAILConfig()
    assert (c.variable_reward, c.weight_schedule, c.adversarial, c.hindsight_copy) == (
        True, True, True, True)
    assert (c.discriminator_updates_per_cycle, c.imitation_weight_max, c.imitation_weight_min,
            c.fixed_imitation_weight, c.success_smoothing, c.max_imitation_reward,
            c.demo_batch_size, c.discriminator_demo_relabel_probability,
            c.clip_positive_returns, c.discriminator_agent_actions,
            c.bound_positive_returns) == (10, 1.0, 0.1, 1.0, 0.9, 4.0, 128, 1.0, False, "all",
                                          False)


def test_initial_weight_and_schedule_state() -> None:
    config = dataclasses.replace(rail.RAILConfig(), imitation_weight_max=2.0,
                                 fixed_imitation_weight=0.7)
    assert rail.initial_imitation_weight(config) == 2.0
    assert rail.initial_imitation_weight(dataclasses.replace(config, weight_schedule=False)) \
        == 0.7
    assert rail.initial_imitation_weight(dataclasses.replace(config, variable_reward=False)) \
        == 0.7
    schedule = rail.VariableRewardSchedule(config)
    assert (schedule.smoothed_success, schedule.weight) == (0.0, 2.0)
    schedule.update(1.0)  # smoothing 0.9: 0.1; w = 0.1 + 1.9 * 0.9 = 1.81
    assert schedule.state_dict() == pytest.approx({"smoothed_success": 0.1, "weight": 1.81})
    restored = rail.VariableRewardSchedule(config)
    restored.load_state_dict({"smoothed_success": 0.5, "weight": 0.3})
    assert (restored.smoothed_success, restored.weight) == (0.5, 0.3)
    assert restored.update(0.5) == pytest.approx(0.1 + 1.9 * 0.5)


def test_discriminator_relabel_probability_follows_hc() -> None:
    config = dataclasses.replace(rail.RAILConfig(), discriminator_demo_relabel_probability=0.3)
    assert rail.discriminator_demo_relabel_probability(config) == 0.3
    no_hc = dataclasses.replace(config, hindsight_copy=False)
    assert rail.discriminator_demo_relabel_probability(no_hc) == 0.0


def test_policy_rows_run_out_with_a_clear_error() -> None:
    demos = _tagged_demos(2)
    buffer = EpisodeReplayBuffer(2, HORIZON, 6, 3, 4, _never_reached, 0.8)
    buffer.store(dataclasses.replace(demos, random_actions=np.ones((2, HORIZON), bool)))
    config = rail.RAILConfig(discriminator=rail.DiscriminatorConfig(batch_size=4),
                             discriminator_agent_actions="policy")
    with pytest.raises(RuntimeError, match=r"^discriminator_agent_actions = 'policy': the "
                                           r"agent's replay holds too few policy actions"):
        rail.discriminator_agent_batch(buffer, config, np.random.default_rng(0))


def test_the_variants_are_registered_with_their_switches() -> None:
    assert get_method("rail-no-vr-no-hc").default_switches == {
        "variable_reward": False, "hindsight_copy": False, "weight_schedule": True,
        "adversarial": True}
    assert type(get_method("rail-fixed-w")).__name__ == "RAIL_rail_fixed_w"
    assert type(get_method("rail-no-hc")).__doc__ == "RAIL with hindsight_copy off."
    assert type(get_method("rail")).__doc__ == "RAIL with every switch on."
    assert get_method("rail").uses_demos and get_method("rail").supports_checkpointing


def test_a_discriminator_step_trains_on_the_rows_it_draws() -> None:
    from benchmark.core.ddpg import DDPGAgent, EnvDims
    from benchmark.core.discriminator import DiscriminatorTrainer, discriminator_inputs

    config = dataclasses.replace(rail.RAILConfig(), hidden_sizes=(8,),
                                 discriminator=rail.DiscriminatorConfig(hidden_sizes=(8,),
                                                                        batch_size=6))
    agent = DDPGAgent(EnvDims(6, 3, 4, max_action=2.0), config, torch.Generator().manual_seed(0))
    demo_buffer = _demo_buffer(_tagged_demos(3))
    agent.update_normalizers(demo_buffer.sample(32, np.random.default_rng(1)))
    agent_buffer = EpisodeReplayBuffer(2, HORIZON, 6, 3, 4, _never_reached, 0.8)
    flags = np.zeros((2, HORIZON), bool)
    flags[:, ::3] = True
    agent_buffer.store(dataclasses.replace(_tagged_demos(2), actions=np.full(
        (2, HORIZON, 4), 1.5, np.float32), random_actions=flags))
    trainer = DiscriminatorTrainer(13, config.discriminator, torch.Generator().manual_seed(2))
    twin = DiscriminatorTrainer(13, config.discriminator, torch.Generator().manual_seed(2))
    learner = rail.RAILLearner(agent, trainer, rail.VariableRewardSchedule(config),
                               agent_buffer, demo_buffer, config, np.random.default_rng(4))
    diagnostics = learner.discriminator_step()
    # The same rows by hand: HC demo copies, then agent rows, from a generator in that state;
    # inputs [s_norm, g_norm, a / max_action] with the agent's statistics.
    rng = np.random.default_rng(4)
    expert = rail.discriminator_demo_batch(demo_buffer, config, rng)
    agent_rows = rail.discriminator_agent_batch(agent_buffer, config, rng)

    def inputs(batch):
        obs_goal = agent.normalized_inputs_torch(torch.from_numpy(batch.obs),
                                                 torch.from_numpy(batch.goal))
        return discriminator_inputs(obs_goal, torch.from_numpy(batch.action), 2.0)

    torch.testing.assert_close(rail.discriminator_batch_inputs(agent, agent_rows),
                               inputs(agent_rows))
    assert float(inputs(agent_rows)[0, -1]) == pytest.approx(0.75)  # 1.5 / max_action
    expected = twin.train_step(inputs(expert), inputs(agent_rows))
    assert {k: diagnostics[k] for k in expected} == expected
    d_expert = twin.discriminator.probability(inputs(expert)).numpy()
    d_agent = twin.discriminator.probability(inputs(agent_rows)).numpy()
    split = {**rail.source_split_outputs(d_expert, expert, "d_expert"),
             **rail.source_split_outputs(d_agent, agent_rows, "d_agent")}
    assert {"d_expert_relabelled", "d_agent_random_action", "d_agent_policy_action"} <= \
        set(split)
    assert {k: diagnostics[k] for k in split} == pytest.approx(split)
    assert set(diagnostics) == set(expected) | set(split)


def test_policy_rows_stop_drawing_once_enough_are_found() -> None:
    # Every action the policy's: the first batch has exactly enough rows, so no second
    # batch is drawn (the generator then goes on as after one draw).
    buffer = EpisodeReplayBuffer(2, HORIZON, 6, 3, 4, _never_reached, 0.8)
    buffer.store(_tagged_demos(2))
    config = rail.RAILConfig(discriminator=rail.DiscriminatorConfig(batch_size=5),
                             discriminator_agent_actions="policy")
    rng, reference = np.random.default_rng(6), np.random.default_rng(6)
    batch = rail.discriminator_agent_batch(buffer, config, rng)
    expected = buffer.sample(5, reference)
    np.testing.assert_array_equal(batch.step, expected.step)
    assert rng.random() == reference.random()


def test_the_reward_hook_scales_actions_by_the_action_bound() -> None:
    seen = []

    class Trainer:
        def reward(self, inputs: torch.Tensor) -> torch.Tensor:
            seen.append(inputs)
            return torch.zeros(len(inputs))

    config = rail.RAILConfig()
    agent = type("Agent", (), {"dims": type("Dims", (), {"max_action": 2.0})()})()
    learner = rail.RAILLearner(agent, Trainer(), rail.VariableRewardSchedule(config), None,
                               None, config, None)
    batch = type("Batch", (), {"reward": torch.tensor([-1.0]), "obs_goal": torch.zeros(1, 2),
                               "action": torch.tensor([[1.0, -2.0]])})()
    learner.reward_hook(batch)
    torch.testing.assert_close(seen[0], torch.tensor([[0.0, 0.0, 0.5, -1.0]]))

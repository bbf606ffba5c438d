"""Episode replay and hindsight relabelling against hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest

import tasks
from benchmark.core.config import DDPGConfig, future_probability
from benchmark.core.replay import (
    EpisodeArrays,
    EpisodeReplayBuffer,
    TransitionBatch,
    env_reward_function,
    sample_her_transitions,
    sample_hindsight_indices,
)

T = 50


def _tagged_episodes(n: int, horizon: int = T) -> EpisodeArrays:
    """Achieved goal of episode e at step s is (e, s, 0); desired goals are (-1, -1, -1)
    (never achieved), observations carry the same tags."""
    episode = np.arange(n, dtype=np.float32)[:, None].repeat(horizon + 1, axis=1)
    step = np.arange(horizon + 1, dtype=np.float32)[None, :].repeat(n, axis=0)
    achieved = np.stack([episode, step, np.zeros_like(step)], axis=-1)
    return EpisodeArrays(
        observations=np.concatenate([achieved, achieved], axis=-1),
        achieved_goals=achieved,
        desired_goals=np.full((n, horizon, 3), -1.0, np.float32),
        actions=np.zeros((n, horizon, 4), np.float32),
    )


def _line_episode(horizon: int = T) -> EpisodeArrays:
    """One episode whose achieved goal moves 0.1 m along x per step (2x the threshold)."""
    x = 0.1 * np.arange(horizon + 1, dtype=np.float32)
    achieved = np.stack([x, np.zeros_like(x), np.zeros_like(x)], axis=-1)[None]
    return EpisodeArrays(
        observations=np.zeros((1, horizon + 1, 10), np.float32),
        achieved_goals=achieved,
        desired_goals=np.full((1, horizon, 3), 10.0, np.float32),
        actions=np.zeros((1, horizon, 4), np.float32),
    )


@pytest.fixture(scope="module")
def reach_reward():
    env = tasks.make("Reach")
    yield env_reward_function(env)
    env.close()


def test_relabelled_rewards_equal_compute_reward_for_the_new_goals(reach_reward) -> None:
    rng = np.random.default_rng(0)
    batch = sample_her_transitions(_line_episode(), 4000, 0.8, reach_reward, rng)
    # Against the env's own function, for the goals actually used ...
    np.testing.assert_array_equal(batch.reward,
                                  reach_reward(batch.next_achieved_goal, batch.goal))
    # ... and by hand: the next achieved goal is at x = 0.1 (t + 1); a hindsight goal at
    # step j is at x = 0.1 j, so the reward is 0 exactly when j == t + 1, and the original
    # goal (10, 10, 10) is never reached.
    hit = batch.relabelled & np.isclose(batch.goal[:, 0], 0.1 * (batch.step + 1))
    np.testing.assert_array_equal(batch.reward, np.where(hit, 0.0, -1.0))
    assert 0 < hit.sum() < batch.relabelled.sum()  # both outcomes occur
    np.testing.assert_array_equal(batch.goal[~batch.relabelled], 10.0)


def test_future_goals_come_from_the_same_episode_at_or_after_t_plus_1() -> None:
    rng = np.random.default_rng(1)
    episodes = _tagged_episodes(7)
    batch = sample_her_transitions(episodes, 20000, 0.8, lambda a, g: np.zeros(len(a)), rng)
    relabelled = batch.relabelled
    goal_episode, goal_step = batch.goal[relabelled, 0], batch.goal[relabelled, 1]
    np.testing.assert_array_equal(goal_episode, batch.episode_index[relabelled])
    assert np.all(goal_step >= batch.step[relabelled] + 1)
    assert np.all(goal_step <= T)
    # Observations and next observations are those of step t and t + 1.
    np.testing.assert_array_equal(batch.obs[:, 1], batch.step)
    np.testing.assert_array_equal(batch.next_obs[:, 1], batch.step + 1)
    # Not relabelled: the episode's own desired goal.
    np.testing.assert_array_equal(batch.goal[~relabelled], -1.0)


def test_future_offset_is_uniform_over_the_remaining_steps() -> None:
    # Baselines: goal step = t + 1 + floor(U * (T - t)), uniform on {t+1, ..., T}.
    rng = np.random.default_rng(2)
    indices = sample_hindsight_indices(1, 4, 40000, 1.0, rng)
    for step in range(4):
        goal_steps = indices.goal_step[indices.step == step]
        values, counts = np.unique(goal_steps, return_counts=True)
        np.testing.assert_array_equal(values, np.arange(step + 1, 5))
        np.testing.assert_allclose(counts / counts.sum(), 1.0 / (4 - step), atol=0.02)


@pytest.mark.parametrize(("k", "expected"), [(4, 0.8), (0, 0.0), (1, 0.5)])
def test_relabel_fraction_follows_k(k: int, expected: float) -> None:
    assert future_probability(k) == pytest.approx(expected)
    assert DDPGConfig(replay_k=k).relabel_probability == pytest.approx(expected)
    rng = np.random.default_rng(3)
    batch = sample_her_transitions(_tagged_episodes(3), 50000, future_probability(k),
                                   lambda a, g: np.zeros(len(a)), rng)
    assert batch.relabelled.mean() == pytest.approx(expected, abs=0.01)


def test_no_her_strategy_never_relabels() -> None:
    assert DDPGConfig(relabel_strategy="none").relabel_probability == 0.0


def test_sampling_is_a_function_of_the_generator() -> None:
    buffer = EpisodeReplayBuffer(10, T, 6, 3, 4, lambda a, g: np.zeros(len(a)), 0.8)
    buffer.store(_tagged_episodes(5))
    first = buffer.sample(64, np.random.default_rng(9))
    second = buffer.sample(64, np.random.default_rng(9))
    third = buffer.sample(64, np.random.default_rng(10))
    np.testing.assert_array_equal(first.goal, second.goal)
    np.testing.assert_array_equal(first.obs, second.obs)
    assert not np.array_equal(first.obs, third.obs)


def test_ring_buffer_overwrites_the_oldest_but_keeps_permanent_episodes() -> None:
    buffer = EpisodeReplayBuffer(4, T, 6, 3, 4, lambda a, g: np.zeros(len(a)), 0.8)
    tagged = _tagged_episodes(10)

    def take(indices: list[int]) -> EpisodeArrays:
        return EpisodeArrays(tagged.observations[indices], tagged.achieved_goals[indices],
                             tagged.desired_goals[indices], tagged.actions[indices])

    buffer.store(take([9]), is_demo=True, permanent=True)
    buffer.store(take([0, 1]))
    buffer.store(take([2, 3, 4]))  # 4 slots, 1 permanent: episodes 2, 3, 4 remain
    held = sorted(buffer.episodes.achieved_goals[:, 0, 0].astype(int).tolist())
    assert held == [2, 3, 4, 9]
    assert buffer.is_demo.sum() == 1
    assert buffer.is_demo[buffer.episodes.achieved_goals[:, 0, 0] == 9].all()
    assert buffer.episodes_stored == 6
    batch = buffer.sample(500, np.random.default_rng(0))
    np.testing.assert_array_equal(batch.is_demo, batch.obs[:, 0] == 9)
    with pytest.raises(ValueError, match="permanent"):
        buffer.store(take([5]), permanent=True)


def test_concatenate_keeps_row_order() -> None:
    rng = np.random.default_rng(0)
    reward = lambda a, g: np.zeros(len(a), np.float32)  # noqa: E731
    a = sample_her_transitions(_tagged_episodes(2), 3, 0.8, reward, rng)
    b = sample_her_transitions(_tagged_episodes(2), 2, 0.8, reward, rng,
                               is_demo_episode=np.ones(2, bool))
    both = TransitionBatch.concatenate([a, b])
    assert len(both) == 5
    np.testing.assert_array_equal(both.is_demo, [False] * 3 + [True] * 2)
    np.testing.assert_array_equal(both.obs[3:], b.obs)


def test_stacking_run_episode_dicts_drops_the_last_desired_goal() -> None:
    from tasks.demonstrator import expert_policy, run_episode

    env = tasks.make("Reach")
    episodes = [run_episode(env, expert_policy("Reach"), seed=s) for s in (0, 1)]
    env.close()
    arrays = EpisodeArrays.from_episodes(episodes)
    assert arrays.observations.shape == (2, T + 1, 10)
    assert arrays.desired_goals.shape == (2, T, 3)
    assert arrays.actions.dtype == np.float32
    np.testing.assert_allclose(arrays.achieved_goals[1], episodes[1]["achieved_goals"],
                               rtol=1e-6)
    stacked = EpisodeArrays.from_stacked({k: np.stack([e[k] for e in episodes])
                                          for k in ("observations", "achieved_goals",
                                                    "desired_goals", "actions")})
    np.testing.assert_array_equal(stacked.desired_goals, arrays.desired_goals)


def test_random_action_flags_are_stored_sampled_and_checkpointed() -> None:
    n, horizon = 3, 4
    observations = np.zeros((n, horizon + 1, 2), np.float32)
    flags = np.zeros((n, horizon), bool)
    flags[1, 2] = True
    episodes = EpisodeArrays(observations, np.zeros((n, horizon + 1, 1), np.float32),
                             np.zeros((n, horizon, 1), np.float32),
                             np.zeros((n, horizon, 1), np.float32), flags)
    buffer = EpisodeReplayBuffer(5, horizon, 2, 1, 1, lambda a, d: np.zeros(len(a)), 0.0)
    buffer.store(episodes)
    batch = buffer.sample(400, np.random.default_rng(0))
    np.testing.assert_array_equal(batch.random_action,
                                  (batch.episode_index == 1) & (batch.step == 2))
    restored = EpisodeReplayBuffer(5, horizon, 2, 1, 1, lambda a, d: np.zeros(len(a)), 0.0)
    restored.load_state_dict(buffer.state_dict())
    np.testing.assert_array_equal(restored.episodes.random_actions, flags)
    old = {k: v for k, v in buffer.state_dict().items() if k != "random_actions"}
    restored.load_state_dict(old)  # a checkpoint from before the flags: none random
    assert not restored.episodes.random_actions.any()


def _zero_reward(achieved: np.ndarray, desired: np.ndarray) -> np.ndarray:
    return np.zeros(len(achieved))  # float64: the batch must still hold float32 rewards


def _buffer(capacity: int = 5, horizon: int = 3, **kwargs) -> EpisodeReplayBuffer:
    return EpisodeReplayBuffer(capacity, horizon, 6, 3, 4, _zero_reward, **kwargs)


def _tags(tags: list[int], horizon: int = 3) -> EpisodeArrays:
    """Episodes whose every entry is their tag (observations, goals and actions)."""
    base = np.asarray(tags, np.float32)[:, None, None]
    return EpisodeArrays(observations=np.broadcast_to(base, (len(tags), horizon + 1, 6)).copy(),
                         achieved_goals=np.broadcast_to(base, (len(tags), horizon + 1, 3)).copy(),
                         desired_goals=np.broadcast_to(base, (len(tags), horizon, 3)).copy(),
                         actions=np.broadcast_to(base, (len(tags), horizon, 4)).copy())


def _held(buffer: EpisodeReplayBuffer) -> list[int]:
    """Tags in slot order, checked to agree across every stored array."""
    episodes = buffer.episodes
    tags = episodes.observations[:, 0, 0]
    for array in (episodes.observations, episodes.achieved_goals, episodes.desired_goals,
                  episodes.actions):
        np.testing.assert_array_equal(array, np.broadcast_to(
            tags.reshape(-1, *([1] * (array.ndim - 1))), array.shape))
    return tags.astype(int).tolist()


def test_storage_and_batches_are_float32_and_bool() -> None:
    buffer = _buffer()
    assert buffer.relabel_probability == 0.8  # the default: baselines' replay_k = 4
    buffer.store(_tags([1, 2]), is_demo=True)
    episodes = buffer.episodes
    for array in (episodes.observations, episodes.achieved_goals, episodes.desired_goals,
                  episodes.actions):
        assert array.dtype == np.float32
    assert episodes.random_actions.dtype == bool and buffer.is_demo.dtype == bool
    batch = buffer.sample(8, np.random.default_rng(0))
    for name in ("obs", "action", "next_obs", "achieved_goal", "next_achieved_goal", "goal",
                 "reward"):
        assert getattr(batch, name).dtype == np.float32, name
    for name in ("relabelled", "is_demo", "random_action"):
        assert getattr(batch, name).dtype == bool, name
    assert batch.is_demo.all() and not batch.random_action.any()
    plain = sample_her_transitions(_tags([1]), 4, 0.5, _zero_reward, np.random.default_rng(0))
    assert plain.is_demo.dtype == bool and not plain.is_demo.any()
    assert plain.random_action.dtype == bool and not plain.random_action.any()


def test_bad_buffers_and_episodes_are_refused_with_their_numbers() -> None:
    with pytest.raises(ValueError, match=r"^capacity_episodes must be >= 1; got 0$"):
        _buffer(capacity=0)
    with pytest.raises(ValueError, match=r"^relabel_probability must be in \[0, 1\]; got 1.5$"):
        _buffer(relabel_probability=1.5)
    one = _buffer(capacity=1, relabel_probability=1.0)  # both bounds are allowed
    one.store(_tags([7]))
    assert _held(one) == [7] and one.sample(4, np.random.default_rng(0)).relabelled.all()
    with pytest.raises(ValueError, match=r"^episodes have 2 steps, buffer expects 3$"):
        one.store(_tags([1], horizon=2))
    with pytest.raises(ValueError, match=r"^cannot sample from an empty replay$"):
        _buffer().sample(1, np.random.default_rng(0))


def test_permanent_episodes_fill_a_prefix_up_to_the_capacity() -> None:
    buffer = _buffer(capacity=4)
    buffer.store(_tags([1, 2]), permanent=True)
    buffer.store(_tags([3]), permanent=True)  # a second permanent block follows the first
    buffer.store(_tags([10]))  # the last free slot
    assert _held(buffer) == [1, 2, 3, 10]
    buffer.store(_tags([11, 12]))  # a ring of one slot: only the newest stays
    assert _held(buffer) == [1, 2, 3, 12]
    assert buffer.episodes_stored == 6
    with pytest.raises(ValueError, match=r"^permanent episodes must be stored before any "
                                         r"other episode$"):
        buffer.store(_tags([4]), permanent=True)
    full = _buffer(capacity=2)
    full.store(_tags([1, 2]), permanent=True)  # exactly the capacity is allowed
    with pytest.raises(ValueError, match=r"^the buffer holds only permanent episodes$"):
        full.store(_tags([3]))
    with pytest.raises(ValueError, match=r"^permanent episodes exceed the buffer's capacity$"):
        full.store(_tags([3]), permanent=True)


def test_the_ring_after_a_permanent_prefix_by_hand() -> None:
    buffer = _buffer(capacity=5)
    buffer.store(_tags([1, 2]), permanent=True)  # slots 0, 1 for good; a ring of 3
    buffer.store(_tags([10, 11]))  # slots 2, 3
    assert _held(buffer) == [1, 2, 10, 11]
    buffer.store(_tags([12, 13]))  # slots 4, then 2 (the oldest)
    assert _held(buffer) == [1, 2, 13, 11, 12]
    buffer.store(_tags([14]))  # slot 3
    assert _held(buffer) == [1, 2, 13, 14, 12]
    buffer.store(_tags([15, 16, 17, 18]))  # 4, 2, 3, 4: the newest three stay
    assert _held(buffer) == [1, 2, 16, 17, 18]
    buffer.store(_tags([19]))  # the ring goes on at slot 2
    assert _held(buffer) == [1, 2, 19, 17, 18]


def test_a_checkpoint_restores_the_ring_where_it_stood() -> None:
    buffer = _buffer(capacity=5)
    buffer.store(_tags([1]), is_demo=True, permanent=True)
    buffer.store(_tags([10, 11, 12, 13, 14]))  # wrapped once: next slot is 2
    state = buffer.state_dict()
    restored = _buffer(capacity=5)
    restored.load_state_dict(state)
    assert _held(restored) == _held(buffer) == [1, 14, 11, 12, 13]
    assert restored.is_demo.tolist() == [True, False, False, False, False]
    assert restored.episodes_stored == 6 and len(restored) == 5
    for held in (buffer, restored):
        held.store(_tags([20]))
    assert _held(restored) == _held(buffer) == [1, 14, 20, 12, 13]
    with pytest.raises(ValueError, match=r"^permanent episodes must be stored before"):
        restored.store(_tags([2]), permanent=True)
    exact = _buffer(capacity=4)
    small = _buffer(capacity=4)
    small.store(_tags([1, 2, 3, 4]))
    exact.load_state_dict(small.state_dict())  # a full buffer fits one of its capacity
    assert _held(exact) == [1, 2, 3, 4]
    with pytest.raises(ValueError, match=r"^checkpointed replay holds 5 episodes; capacity "
                                         r"is 4$"):
        exact.load_state_dict(restored.state_dict())


def test_sample_uses_the_buffers_relabel_probability_unless_told() -> None:
    buffer = _buffer(relabel_probability=1.0)
    buffer.store(_tags([1, 2]))
    assert buffer.sample(50, np.random.default_rng(0)).relabelled.all()
    assert not buffer.sample(50, np.random.default_rng(0), relabel_probability=0.0
                             ).relabelled.any()
    from benchmark.core.phases import timing_phases

    with timing_phases() as totals:
        buffer.sample(5, np.random.default_rng(0))
    assert set(totals) == {"replay.sample"}


def test_env_reward_function_is_float32_compute_reward(reach_reward) -> None:
    achieved = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    reward = reach_reward(achieved, np.zeros((2, 3)))
    assert reward.dtype == np.float32
    np.testing.assert_array_equal(reward, [0.0, -1.0])


def test_env_reward_function_passes_info_and_casts_to_float32() -> None:
    # Gymnasium-Robotics' compute_reward takes info positionally (no default); ours must
    # pass it and return float32 whatever the env returns.
    seen = []

    class Env:
        @property
        def unwrapped(self):
            return self

        def compute_reward(self, achieved, desired, info):
            seen.append(info)
            return -np.any(achieved != desired, axis=-1).astype(np.float64)

    reward = env_reward_function(Env())(np.array([[0.0], [1.0]]), np.zeros((2, 1)))
    assert reward.dtype == np.float32 and seen == [None]
    np.testing.assert_array_equal(reward, [0.0, -1.0])


def test_episode_arrays_refuse_mismatched_shapes_naming_the_array() -> None:
    good = _tags([1, 2])
    with pytest.raises(ValueError, match=r"^episode arrays: achieved_goals has leading shape "
                                         r"\(2, 3\), expected \(2, 4\)$"):
        EpisodeArrays(good.observations, good.achieved_goals[:, :3], good.desired_goals,
                      good.actions)
    with pytest.raises(ValueError, match=r"^episode arrays: random_actions has leading shape "
                                         r"\(2, 2\), expected \(2, 3\)$"):
        EpisodeArrays(good.observations, good.achieved_goals, good.desired_goals,
                      good.actions, np.zeros((2, 2), bool))


def test_stacking_casts_to_float32_and_needs_an_episode() -> None:
    episode = {"observations": np.zeros((4, 6)), "achieved_goals": np.ones((4, 3)),
               "desired_goals": np.full((4, 3), 2.0), "actions": np.full((3, 4), 3.0)}
    one = EpisodeArrays.from_episodes([episode])  # a single episode is enough
    stacked = EpisodeArrays.from_stacked({k: v[None] for k, v in episode.items()})
    for arrays in (one, stacked):
        assert arrays.n_episodes == 1 and arrays.horizon == 3
        for name in ("observations", "achieved_goals", "desired_goals", "actions"):
            assert getattr(arrays, name).dtype == np.float32, name
        assert arrays.desired_goals.shape == (1, 3, 3)  # the T+1-th desired goal dropped
        np.testing.assert_array_equal(arrays.achieved_goals, 1.0)
    with pytest.raises(ValueError, match=r"^no episodes to stack$"):
        EpisodeArrays.from_episodes([])


def test_batch_rows_by_mask_and_by_index() -> None:
    batch = sample_her_transitions(_tagged_episodes(3), 6, 0.5, _zero_reward,
                                   np.random.default_rng(4))
    mask = np.array([True, False, True, False, False, True])
    picked = batch.rows(mask)
    assert len(picked) == 3
    np.testing.assert_array_equal(picked.obs, batch.obs[mask])
    np.testing.assert_array_equal(picked.step, batch.step[mask])
    reordered = batch.rows(np.array([5, 0]))
    np.testing.assert_array_equal(reordered.goal, batch.goal[[5, 0]])
    np.testing.assert_array_equal(reordered.relabelled, batch.relabelled[[5, 0]])

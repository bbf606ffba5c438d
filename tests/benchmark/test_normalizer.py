"""Running mean/std normaliser on small hand cases."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from benchmark.core.normalizer import ObsGoalNormalizer, RunningNormalizer, running_mean_std


def test_statistics_floor_and_clip_on_a_hand_case() -> None:
    normalizer = RunningNormalizer(2, eps=1e-2, clip=5.0)
    normalizer.update(np.array([[1.0, 10.0], [3.0, 10.0]]))
    # mean (2, 10); variance (1, 0) -> std (1, eps floor 0.01)
    np.testing.assert_allclose(normalizer.mean, [2.0, 10.0])
    np.testing.assert_allclose(normalizer.std, [1.0, 0.01])
    np.testing.assert_allclose(normalizer.normalize(np.array([[4.0, 10.03]])), [[2.0, 3.0]],
                               rtol=1e-5)
    # (10 - 2) / 1 = 8 -> 5; (9 - 10) / 0.01 = -100 -> -5
    np.testing.assert_allclose(normalizer.normalize(np.array([[10.0, 9.0]])), [[5.0, -5.0]])
    torch_out = normalizer.normalize_torch(torch.tensor([[4.0, 10.03], [10.0, 9.0]]))
    np.testing.assert_allclose(torch_out.numpy(), [[2.0, 3.0], [5.0, -5.0]], rtol=1e-4)


def test_incremental_updates_equal_one_batch() -> None:
    rng = np.random.default_rng(0)
    data = rng.normal(3.0, 2.0, size=(1000, 4))
    whole, parts = RunningNormalizer(4), RunningNormalizer(4)
    whole.update(data)
    for chunk in np.array_split(data, 7):
        parts.update(chunk)
    np.testing.assert_allclose(parts.mean, data.mean(axis=0))
    np.testing.assert_allclose(parts.std, data.std(axis=0))
    np.testing.assert_allclose(parts.std, whole.std)
    assert parts.count == 1000


def test_empty_statistics_are_the_identity_and_sums_are_float64() -> None:
    mean, std = running_mean_std(np.zeros(3), np.zeros(3), 0, 1e-2)
    np.testing.assert_array_equal(mean, 0.0)
    np.testing.assert_array_equal(std, 1.0)
    normalizer = RunningNormalizer(1)
    # float32 sums would lose the 1e-3 spread around 1e4 (float32 spacing there is 1e-3).
    normalizer.update(np.array([[1e4 - 0.05], [1e4 + 0.05]], np.float32))
    assert normalizer.sum.dtype == np.float64
    assert normalizer.std[0] == pytest.approx(0.05, rel=0.05)


def test_state_dict_round_trip() -> None:
    source, restored = RunningNormalizer(2), RunningNormalizer(2)
    source.update(np.array([[0.0, 1.0], [2.0, 5.0]]))
    restored.load_state_dict(source.state_dict())
    np.testing.assert_array_equal(restored.mean, source.mean)
    np.testing.assert_array_equal(restored.std, source.std)


def test_obs_goal_normalizer_concatenates_the_two_normalised_parts() -> None:
    normalizer = ObsGoalNormalizer(2, 1, eps=1e-2, clip=5.0, obs_clip=10.0)
    normalizer.update(np.array([[0.0, 1.0], [2.0, 3.0]]), np.array([[1.0], [3.0]]))
    # obs mean (1, 2), std (1, 1); goal mean 2, std 1; 50 is clipped to 10 first, then to 5.
    out = normalizer(np.array([[1.0, 50.0]]), np.array([[1.0]]))
    np.testing.assert_allclose(out, [[0.0, 5.0, -1.0]])
    assert out.dtype == np.float32
    np.testing.assert_allclose(normalizer.torch(np.array([[2.0, 2.0]]), np.array([[2.0]])).numpy(),
                               [[1.0, 0.0, 0.0]])
    restored = ObsGoalNormalizer(2, 1, eps=1e-2, clip=5.0, obs_clip=10.0)
    restored.load_state_dict(normalizer.state_dict())
    np.testing.assert_allclose(restored(np.array([[3.0, 0.0]]), np.array([[0.0]])),
                               normalizer(np.array([[3.0, 0.0]]), np.array([[0.0]])))


def test_defaults_are_baselines_norm_eps_and_clip() -> None:
    normalizer = RunningNormalizer(1)
    assert (normalizer.eps, normalizer.clip) == (1e-2, 5.0)
    both = ObsGoalNormalizer(1, 1)
    assert (both.obs.eps, both.obs.clip, both.goal.eps, both.goal.clip, both.obs_clip) == (
        1e-2, 5.0, 1e-2, 5.0, 200.0)


def test_before_any_update_inputs_pass_through_clipped() -> None:
    normalizer = RunningNormalizer(2, clip=5.0)
    x = np.array([[1.5, -7.0]])
    np.testing.assert_array_equal(normalizer.normalize(x), [[1.5, -5.0]])
    out = normalizer.normalize_torch(torch.tensor([[1.5, -7.0]]))
    assert out.dtype == torch.float32
    np.testing.assert_array_equal(out.numpy(), [[1.5, -5.0]])
    assert normalizer.normalize(x).dtype == np.float32
    restored = RunningNormalizer(2)
    restored.load_state_dict(normalizer.state_dict())  # count 0: still the identity
    np.testing.assert_array_equal(restored.mean, [0.0, 0.0])
    np.testing.assert_array_equal(restored.std, [1.0, 1.0])


def test_torch_view_follows_the_statistics_exactly() -> None:
    normalizer = RunningNormalizer(2, eps=1e-2, clip=100.0)
    normalizer.update(np.array([[1.0, -2.0], [3.0, 6.0]]))  # mean (2, 2), std (1, 4)
    out = normalizer.normalize_torch(torch.tensor([[5.0, 2.0], [-1.0, -10.0]]))
    np.testing.assert_allclose(out.numpy(), [[3.0, 0.0], [-3.0, -3.0]])
    state = normalizer.state_dict()
    assert state["count"] == 2
    np.testing.assert_array_equal(state["sum"], [4.0, 4.0])
    np.testing.assert_array_equal(state["sum_sq"], [10.0, 40.0])
    restored = RunningNormalizer(2, eps=1e-2, clip=100.0)
    restored.load_state_dict(state)
    np.testing.assert_array_equal(restored.normalize_torch(torch.tensor([[5.0, 2.0]])).numpy(),
                                  [[3.0, 0.0]])
    restored.update(np.array([[2.0, 2.0]]))  # the sums go on from the checkpoint
    assert restored.count == 3
    np.testing.assert_allclose(restored.mean, [2.0, 2.0])


def test_obs_goal_statistics_see_clipped_raw_values() -> None:
    normalizer = ObsGoalNormalizer(1, 1, obs_clip=10.0)
    normalizer.update(np.array([[-50.0], [50.0], [0.0]]), np.array([[-50.0], [0.0], [20.0]]))
    np.testing.assert_allclose(normalizer.obs.sum, [0.0])  # -10 + 10 + 0
    np.testing.assert_allclose(normalizer.goal.sum, [0.0])  # -10 + 0 + 10
    np.testing.assert_allclose(normalizer.goal.sum_sq, [200.0])


def test_obs_goal_inputs_are_clipped_on_both_sides_with_leading_dims() -> None:
    normalizer = ObsGoalNormalizer(1, 1, eps=1e-2, clip=2.0, obs_clip=1.0)
    assert normalizer.obs.clip == normalizer.goal.clip == 2.0
    # No statistics yet: raw values clipped to +-1, then the identity (within +-2).
    obs = np.array([[[-5.0], [0.5]], [[5.0], [-0.5]]])  # leading dims [2, 2]
    goal = np.array([[[5.0], [-5.0]], [[0.25], [-3.0]]])
    out = normalizer(obs, goal)
    assert out.shape == (2, 2, 2)
    np.testing.assert_array_equal(out[..., 0], [[-1.0, 0.5], [1.0, -0.5]])
    np.testing.assert_array_equal(out[..., 1], [[1.0, -1.0], [0.25, -1.0]])


def test_statistics_stay_vectors_and_torch_stays_float32() -> None:
    mean, std = running_mean_std(np.zeros(3), np.zeros(3), 0, 1e-2)
    assert mean.shape == std.shape == (3,)
    normalizer = RunningNormalizer(2)
    normalizer.update(np.zeros((0, 2)))  # an empty batch: still no statistics
    assert normalizer.mean.shape == (2,) and normalizer.count == 0
    normalizer.update(np.array([[1.0, 2.0], [3.0, 4.0]]))
    assert normalizer.normalize_torch(torch.ones(1, 2)).dtype == torch.float32


def test_a_checkpoint_of_plain_numbers_restores_float64_sums() -> None:
    restored = RunningNormalizer(2, clip=100.0)
    restored.load_state_dict({"sum": [4, 4], "sum_sq": [10, 40], "count": 2})
    assert restored.sum.dtype == restored.sum_sq.dtype == np.float64
    np.testing.assert_allclose(restored.std, [1.0, 4.0])
    restored.update(np.array([[2.5, 2.5]]))  # adding floats to what were integers
    np.testing.assert_allclose(restored.sum, [6.5, 6.5])

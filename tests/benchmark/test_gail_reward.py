"""GAIL's reward and advantage path on hand-computed numbers: the imitation reward's sign,
its clipping and scaling, GAE over whole truncated episodes, per-rollout reward
standardisation, the value function's explained variance."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from benchmark.methods import gail


def test_rollout_advantages_by_hand() -> None:
    # gamma = lam = 0.5, two episodes of two steps, V(s_T) last in each row of values.
    rewards = np.array([[1.0, 2.0], [0.0, 1.0]])
    values = np.array([[0.5, 1.0, 4.0], [2.0, 1.0, 3.0]])
    advantages, returns = gail.rollout_advantages(rewards, values, gamma=0.5, lam=0.5)
    # Episode 0: deltas 1 + .5 * 1 - .5 = 1 and 2 + .5 * 4 - 1 = 3 (bootstrapped by V(s_T));
    # A_1 = 3, A_0 = 1 + .25 * 3 = 1.75. Episode 1: deltas 0 + .5 - 2 = -1.5 and
    # 1 + 1.5 - 1 = 1.5; A_1 = 1.5, A_0 = -1.5 + .25 * 1.5 = -1.125.
    np.testing.assert_allclose(advantages, [[1.75, 3.0], [-1.125, 1.5]])
    np.testing.assert_allclose(returns, [[2.25, 4.0], [0.875, 2.5]])
    assert advantages.shape == rewards.shape == returns.shape


def test_standardize_uses_the_population_std_of_all_entries() -> None:
    rewards = np.array([[1.0, 2.0], [3.0, 4.0]])
    expected = (rewards - 2.5) / math.sqrt(1.25)
    np.testing.assert_allclose(gail.standardize(rewards), expected, rtol=1e-7)
    # Constant rewards: zeros, not a division by zero.
    np.testing.assert_array_equal(gail.standardize(np.full(3, 7.0)), np.zeros(3))
    # The eps is added to the std: (2e-8 - 1e-8) / (1e-8 + 1e-8) = 0.5.
    assert gail.standardize(np.array([0.0, 2e-8]))[1] == pytest.approx(0.5, rel=1e-6)


def test_explained_variance_by_hand() -> None:
    target = np.array([1.0, 2.0, 4.0])
    # Var(target) = 42/27, Var(target - predicted) = Var([0, 0, 1]) = 6/27: 1 - 6/42.
    assert gail.explained_variance(np.array([1.0, 2.0, 3.0]), target) == pytest.approx(6 / 7)
    assert gail.explained_variance(target, target) == 1.0
    assert gail.explained_variance(np.zeros(3), target) == pytest.approx(0.0, abs=1e-12)
    assert math.isnan(gail.explained_variance(np.zeros(2), np.ones(2)))


def test_advantage_normalisation_by_hand() -> None:
    import torch

    from benchmark.core.onpolicy import normalize_advantages

    # Two rows: mean 2, unbiased std sqrt(2).
    np.testing.assert_allclose(normalize_advantages(torch.tensor([1.0, 3.0])).numpy(),
                               [-1 / math.sqrt(2), 1 / math.sqrt(2)], rtol=1e-6)
    assert normalize_advantages(torch.tensor([5.0])).tolist() == [0.0]  # only centred
    np.testing.assert_array_equal(normalize_advantages(torch.full((3,), 2.0)).numpy(), 0.0)
    # The eps is added to the std: 1e-8 / (1.414e-8 + 1e-8).
    small = normalize_advantages(torch.tensor([0.0, 2e-8], dtype=torch.float64))
    assert float(small[1]) == pytest.approx(1e-8 / (math.sqrt(2) * 1e-8 + 1e-8), rel=1e-6)


def test_gae_refusals_and_float64_output() -> None:
    from benchmark.core.onpolicy import gae_advantages

    ones, no = np.ones(4, np.float32), np.zeros(4, bool)
    advantages, returns = gae_advantages(ones, ones, ones, no, no, 0.5, 0.5)
    assert advantages.dtype == returns.dtype == np.float64
    with pytest.raises(ValueError, match=r"^rewards, values, next_values, terminated and "
                                         r"episode_end need one shape; got \(4,\), \(3,\), "
                                         r"\(4,\), \(4,\), \(4,\)$"):
        gae_advantages(ones, ones[:3], ones, no, no, 0.5, 0.5)
    ended = np.array([False, True, False, False])
    with pytest.raises(ValueError, match=r"^a terminated step must also be an episode end$"):
        gae_advantages(ones, ones, ones, ended, no, 0.5, 0.5)
    gae_advantages(ones, ones, ones, ended, ended, 0.5, 0.5)  # terminated and ended: fine


def test_ppo_diagnostics_carry_no_gradient_and_count_strictly_beyond_the_clip() -> None:
    import torch

    from benchmark.core.onpolicy import ppo_clipped_loss

    log_prob = torch.log(torch.tensor([1.0, 1.5, 0.5, 1.1])).requires_grad_(True)
    loss, diagnostics = ppo_clipped_loss(log_prob, torch.zeros(4), torch.ones(4), clip=0.2)
    assert loss.requires_grad
    assert not any(value.requires_grad for value in diagnostics.values())
    assert float(diagnostics["clip_fraction"]) == pytest.approx(0.5)  # 1.5 and 0.5


def test_ppo_ratio_is_against_the_old_log_probabilities() -> None:
    import torch

    from benchmark.core.onpolicy import ppo_clipped_loss

    old = torch.tensor([-1.0, -2.0, -0.5])
    new = old + torch.log(torch.tensor([1.0, 1.1, 2.0]))
    loss, diagnostics = ppo_clipped_loss(new, old, torch.ones(3), clip=0.2)
    # min(rho, clip(rho, .8, 1.2)) with rho = 1, 1.1, 2: 1, 1.1, 1.2
    assert float(loss) == pytest.approx(-(1.0 + 1.1 + 1.2) / 3, rel=1e-6)
    assert float(diagnostics["clip_fraction"]) == pytest.approx(1 / 3)
    # At clip 0 a ratio of exactly 1 is not beyond the clip.
    _, at_one = ppo_clipped_loss(old, old, torch.ones(3), clip=0.0)
    assert float(at_one["clip_fraction"]) == 0.0


def test_rollout_advantages_of_more_episodes_than_steps_and_longer_ones() -> None:
    # Three episodes of four steps: each row is its own GAE recursion over all its steps,
    # bootstrapped by V(s_T) at the end (the reference runs one episode at a time).
    from benchmark.core.onpolicy import gae_advantages

    rng = np.random.default_rng(0)
    rewards, values = rng.normal(size=(3, 4)), rng.normal(size=(3, 5))
    advantages, returns = gail.rollout_advantages(rewards, values, gamma=0.9, lam=0.7)
    assert advantages.shape == returns.shape == (3, 4)
    for e in range(3):
        no = np.zeros(4, bool)
        expected, expected_returns = gae_advantages(rewards[e], values[e, :-1], values[e, 1:],
                                                    no, no, 0.9, 0.7)
        np.testing.assert_allclose(advantages[e], expected)
        np.testing.assert_allclose(returns[e], expected_returns)


# --- the generator's reward: sign, clipping, scaling ------------------------------------------


def test_the_imitation_reward_is_minus_log_one_minus_d_by_hand() -> None:
    from benchmark.core.discriminator import imitation_reward_from_logits

    logits = torch.tensor([0.0, 2.0, -2.0, 40.0])
    # D = sigmoid(l): 0.5, 0.8808, 0.1192; -log(1 - D) = log 2, 2.1269, 0.1269; softplus(40)
    # = 40 (no overflow where 1 - D underflows).
    expected = [math.log(2.0), math.log(1 + math.e ** 2), math.log(1 + math.e ** -2), 40.0]
    assert imitation_reward_from_logits(logits).tolist() == pytest.approx(expected, rel=1e-6)
    # The sign: a transition the discriminator takes for a demonstration's pays more.
    assert (imitation_reward_from_logits(logits[:3]) > 0).all()


def test_the_generator_reward_is_clipped_then_standardised_by_hand() -> None:
    from benchmark.methods.gail import GAILConfig, generator_rewards

    raw = np.array([1.0, 2.0, 3.0, 20.0])
    clipped, rewards = generator_rewards(raw, GAILConfig(max_imitation_reward=10.0,
                                                         normalize_rewards=False))
    assert clipped.tolist() == [1.0, 2.0, 3.0, 10.0] and rewards.tolist() == clipped.tolist()
    clipped, rewards = generator_rewards(raw, GAILConfig(max_imitation_reward=10.0,
                                                         normalize_rewards=True))
    # Clipped first: [1, 2, 3, 10], mean 4, population std sqrt(50 / 4) = 3.5355.
    assert clipped.tolist() == [1.0, 2.0, 3.0, 10.0]
    assert rewards.tolist() == pytest.approx([-0.848528, -0.565685, -0.282843, 1.697056],
                                             abs=1e-6)

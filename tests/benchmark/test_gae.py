"""GAE, returns and the PPO losses against hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from benchmark.core.onpolicy import (
    gae_advantages,
    normalize_advantages,
    ppo_clipped_loss,
    value_loss,
)

# One env, four steps: episode A is steps 0-1 and ends by its time limit at step 1
# (next_values[1] = V of A's real final state), episode B starts at step 2 and is cut
# by the end of the rollout after step 3 (bootstrapped by next_values[3]).
REWARDS = np.array([1.0, 2.0, 3.0, 4.0])
VALUES = np.array([0.5, 1.0, 2.0, 1.0])
NEXT_VALUES = np.array([1.0, 4.0, 1.0, 2.0])
NOT_TERMINATED = np.zeros(4, dtype=bool)
TRUNCATED_AT_1 = np.array([False, True, False, False])


def test_gae_with_a_truncation_by_hand() -> None:
    advantages, returns = gae_advantages(REWARDS, VALUES, NEXT_VALUES, NOT_TERMINATED,
                                         TRUNCATED_AT_1, gamma=0.5, lam=0.5)
    # deltas: 1 + .5*1 - .5 = 1;  2 + .5*4 - 1 = 3;  3 + .5*1 - 2 = 1.5;  4 + .5*2 - 1 = 4
    # A3 = 4;  A2 = 1.5 + .25*4 = 2.5;  A1 = 3 (the recursion stops at A's end);
    # A0 = 1 + .25*3 = 1.75
    np.testing.assert_allclose(advantages, [1.75, 3.0, 2.5, 4.0])
    np.testing.assert_allclose(returns, [2.25, 4.0, 4.5, 5.0])


def test_truncation_bootstraps_but_termination_does_not() -> None:
    truncated, _ = gae_advantages(REWARDS, VALUES, NEXT_VALUES, NOT_TERMINATED,
                                  TRUNCATED_AT_1, 0.5, 0.5)
    terminated, _ = gae_advantages(REWARDS, VALUES, NEXT_VALUES, TRUNCATED_AT_1,
                                   TRUNCATED_AT_1, 0.5, 0.5)
    # Terminal at step 1: delta1 = 2 - 1 = 1 (no V(s_2)), A0 = 1 + .25*1 = 1.25.
    np.testing.assert_allclose(terminated, [1.25, 1.0, 2.5, 4.0])
    assert truncated[1] - terminated[1] == pytest.approx(0.5 * 4.0)  # gamma * V(s_final)
    # Episode B is untouched by how A ended.
    np.testing.assert_allclose(truncated[2:], terminated[2:])


def test_lambda_one_gives_bootstrapped_discounted_returns() -> None:
    rewards = np.ones(3)
    values = np.array([10.0, -3.0, 7.0])  # irrelevant to the returns when lambda = 1
    next_values = np.array([-3.0, 7.0, 8.0])
    ends = np.zeros(3, dtype=bool)
    _, returns = gae_advantages(rewards, values, next_values, ends, ends, 0.5, 1.0)
    # R2 = 1 + .5*8 = 5;  R1 = 1 + .5*5 = 3.5;  R0 = 1 + .5*3.5 = 2.75
    np.testing.assert_allclose(returns, [2.75, 3.5, 5.0])


def test_lambda_zero_gives_one_step_td_errors() -> None:
    advantages, _ = gae_advantages(REWARDS, VALUES, NEXT_VALUES, NOT_TERMINATED,
                                   NOT_TERMINATED, 0.5, 0.0)
    np.testing.assert_allclose(advantages, [1.0, 3.0, 1.5, 4.0])


def test_envs_along_axis_one_are_independent() -> None:
    other_rewards = np.array([0.0, 0.0, 1.0, 0.0])
    stacked = [np.stack([a, b], axis=1) for a, b in [
        (REWARDS, other_rewards), (VALUES, VALUES), (NEXT_VALUES, NEXT_VALUES),
        (NOT_TERMINATED, NOT_TERMINATED), (TRUNCATED_AT_1, NOT_TERMINATED)]]
    advantages, returns = gae_advantages(*stacked, gamma=0.5, lam=0.5)
    first, first_returns = gae_advantages(REWARDS, VALUES, NEXT_VALUES, NOT_TERMINATED,
                                          TRUNCATED_AT_1, 0.5, 0.5)
    second, _ = gae_advantages(other_rewards, VALUES, NEXT_VALUES, NOT_TERMINATED,
                               NOT_TERMINATED, 0.5, 0.5)
    np.testing.assert_allclose(advantages[:, 0], first)
    np.testing.assert_allclose(advantages[:, 1], second)
    np.testing.assert_allclose(returns[:, 0], first_returns)


def test_gae_rejects_inconsistent_inputs() -> None:
    with pytest.raises(ValueError, match="one shape"):
        gae_advantages(REWARDS, VALUES[:3], NEXT_VALUES, NOT_TERMINATED, TRUNCATED_AT_1,
                       0.5, 0.5)
    with pytest.raises(ValueError, match="terminated step must also be an episode end"):
        gae_advantages(REWARDS, VALUES, NEXT_VALUES, TRUNCATED_AT_1, NOT_TERMINATED, 0.5, 0.5)


def test_ppo_clipping_by_hand() -> None:
    ratios = torch.tensor([0.5, 1.0, 1.5, 1.5, 0.5])
    advantages = torch.tensor([1.0, 1.0, 1.0, -1.0, -1.0])
    log_prob = ratios.log().requires_grad_(True)
    loss, diagnostics = ppo_clipped_loss(log_prob, torch.zeros(5), advantages, clip=0.2)
    # min(rho A, clip(rho, .8, 1.2) A): 0.5, 1.0, 1.2, -1.5, -0.8 -> mean 0.08
    assert float(loss.detach()) == pytest.approx(-0.08)
    loss.backward()
    # Clipped rows (rho = 1.5 with A > 0, rho = 0.5 with A < 0) get no gradient; the
    # others d(-rho A / 5)/d log rho = -rho A / 5.
    np.testing.assert_allclose(log_prob.grad.numpy(), [-0.1, -0.2, 0.0, 0.3, 0.0], atol=1e-7)
    assert float(diagnostics["clip_fraction"]) == pytest.approx(0.8)
    expected_kl = float(((ratios - 1) - ratios.log()).mean())
    assert float(diagnostics["approx_kl"]) == pytest.approx(expected_kl)


def test_ppo_loss_at_ratio_one_is_minus_the_mean_advantage() -> None:
    advantages = torch.tensor([2.0, -1.0, 0.5])
    loss, diagnostics = ppo_clipped_loss(torch.zeros(3), torch.zeros(3), advantages, 0.2)
    assert float(loss) == pytest.approx(-0.5)
    assert float(diagnostics["clip_fraction"]) == 0.0
    assert float(diagnostics["approx_kl"]) == 0.0


def test_value_loss_and_advantage_normalisation_by_hand() -> None:
    assert float(value_loss(torch.tensor([1.0, 2.0]), torch.tensor([0.0, 4.0]))) == \
        pytest.approx(0.5 * (1.0 + 4.0) / 2)
    normalized = normalize_advantages(torch.tensor([1.0, 2.0, 3.0]))
    np.testing.assert_allclose(normalized.numpy(), [-1.0, 0.0, 1.0], atol=1e-6)
    assert float(normalize_advantages(torch.tensor([3.0]))) == 0.0

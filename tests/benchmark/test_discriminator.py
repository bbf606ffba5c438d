"""Discriminator: gradient penalties on a linear D computed by hand, the reward's sign
and its stable form, and that it learns to separate."""

from __future__ import annotations

import math

import pytest
import torch

from benchmark.core.config import DiscriminatorConfig
from benchmark.core.discriminator import (
    Discriminator,
    DiscriminatorTrainer,
    discriminator_inputs,
    discriminator_loss,
    gradient_penalty,
    imitation_reward_from_logits,
)


def _linear(weights: list[float], bias: float = 0.0) -> Discriminator:
    discriminator = Discriminator(len(weights), hidden_sizes=())
    with torch.no_grad():
        discriminator.body.layers[0].weight.copy_(torch.tensor([weights]))
        discriminator.body.layers[0].bias.fill_(bias)
    return discriminator


def test_gradient_penalties_of_a_linear_discriminator() -> None:
    # logit = 3 x0 + 4 x1: the input gradient is (3, 4, 0) everywhere, norm 5.
    discriminator = _linear([3.0, 4.0, 0.0])
    expert = torch.randn(8, 3, generator=torch.Generator().manual_seed(0))
    agent = torch.randn(8, 3, generator=torch.Generator().manual_seed(1))
    wgan = gradient_penalty(discriminator, expert, agent, "wgan-gp", torch.Generator())
    assert wgan.item() == pytest.approx((5.0 - 1.0) ** 2)  # 16
    r1 = gradient_penalty(discriminator, expert, agent, "r1")
    assert r1.item() == pytest.approx(25.0)
    assert float(gradient_penalty(discriminator, expert, agent, "none")) == 0.0
    # The penalty is differentiable w.r.t. D's weights: d/dw (|w| - 1)^2 = 2 (|w| - 1) w/|w|.
    wgan.backward()
    torch.testing.assert_close(discriminator.body.layers[0].weight.grad,
                               torch.tensor([[2 * 4 * 3 / 5, 2 * 4 * 4 / 5, 0.0]]))


def test_loss_is_bce_plus_coefficient_times_penalty() -> None:
    discriminator = _linear([1.0, 0.0], bias=0.0)
    expert = torch.tensor([[2.0, 0.0]])  # logit 2
    agent = torch.tensor([[-1.0, 0.0]])  # logit -1
    config = DiscriminatorConfig(hidden_sizes=(), gradient_penalty="r1",
                                 gradient_penalty_coef=0.5)
    loss, diagnostics = discriminator_loss(discriminator, expert, agent, config)
    bce = math.log(1 + math.exp(-2.0)) + math.log(1 + math.exp(-1.0))
    assert loss.item() == pytest.approx(bce + 0.5 * 1.0)  # |grad|^2 = 1
    assert float(diagnostics["d_expert"]) == pytest.approx(1 / (1 + math.exp(-2.0)))
    assert float(diagnostics["d_agent"]) == pytest.approx(1 / (1 + math.exp(1.0)))


def test_imitation_reward_is_softplus_and_grows_with_d() -> None:
    logits = torch.tensor([-20.0, -3.0, -0.5, 0.0, 0.5, 3.0, 20.0], dtype=torch.float64)
    naive = -torch.log(1.0 - torch.sigmoid(logits))
    torch.testing.assert_close(imitation_reward_from_logits(logits), naive)
    # Stable where the naive form overflows: 1 - sigmoid(100) is 0 in float32.
    big = imitation_reward_from_logits(torch.tensor([100.0]))
    assert math.isfinite(float(big)) and float(big) == pytest.approx(100.0)
    rewards = imitation_reward_from_logits(logits)
    assert torch.all(rewards[1:] > rewards[:-1])
    # A discriminator that scores a transition as expert-like rewards it more.
    discriminator = _linear([1.0, 0.0])
    expert_like, agent_like = torch.tensor([[2.0, 0.0]]), torch.tensor([[-2.0, 0.0]])
    assert discriminator.probability(expert_like) > discriminator.probability(agent_like)
    assert discriminator.reward(expert_like) > discriminator.reward(agent_like) > 0


def test_training_separates_expert_from_agent_inputs() -> None:
    generator = torch.Generator().manual_seed(0)
    config = DiscriminatorConfig(hidden_sizes=(32,), lr=1e-2, gradient_penalty_coef=1.0)
    trainer = DiscriminatorTrainer(4, config, generator)
    expert = discriminator_inputs(torch.randn(128, 3, generator=generator) + 1.0,
                                  torch.full((128, 1), 0.5))
    agent = discriminator_inputs(torch.randn(128, 3, generator=generator) - 1.0,
                                 torch.full((128, 1), -0.5))
    first = trainer.train_step(expert, agent)
    for _ in range(100):
        last = trainer.train_step(expert, agent)
    assert last["d_expert"] > 0.8 > 0.2 > last["d_agent"]
    assert last["discriminator_bce"] < first["discriminator_bce"]
    assert (trainer.reward(expert).mean() > trainer.reward(agent).mean()).item()


class _Quadratic(torch.nn.Module):
    """logit = a * sum(x^2): the input gradient 2 a x differs at every point."""

    def __init__(self, a: float) -> None:
        super().__init__()
        self.a = torch.nn.Parameter(torch.tensor(a))

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        return self.a * inputs.square().sum(dim=-1)


def test_wgan_gp_is_taken_at_the_interpolates() -> None:
    expert = torch.tensor([[1.0, 0.0], [0.0, 2.0], [3.0, 1.0], [-1.0, -1.0]])
    agent = torch.tensor([[0.0, 0.5], [1.0, 1.0], [-2.0, 0.0], [0.5, 0.25]])
    discriminator = _Quadratic(0.75)
    penalty = gradient_penalty(discriminator, expert, agent, "wgan-gp",
                               torch.Generator().manual_seed(3))
    # The same draw: one u per pair, x_hat = u x_E + (1 - u) x_A, |grad| = 2 a |x_hat|.
    u = torch.rand(4, 1, generator=torch.Generator().manual_seed(3))
    assert len(set(u.flatten().tolist())) == 4
    norms = (u * expert + (1 - u) * agent).norm(dim=-1)
    assert penalty.item() == pytest.approx(((2 * 0.75 * norms - 1) ** 2).mean().item())
    # Not the expert inputs' gradient (the penalty there is another number).
    at_expert = ((2 * 0.75 * expert.norm(dim=-1) - 1) ** 2).mean().item()
    assert abs(penalty.item() - at_expert) > 1.0
    # Differentiable w.r.t. D's weights: d/da mean((2a|x|-1)^2) = mean(2 (2a|x|-1) 2|x|).
    penalty.backward()
    assert discriminator.a.grad.item() == pytest.approx(
        (2 * (2 * 0.75 * norms - 1) * 2 * norms).mean().item())


def test_r1_is_taken_at_the_expert_inputs() -> None:
    expert = torch.tensor([[1.0, 0.0], [0.0, 2.0], [3.0, 1.0]])
    agent = torch.tensor([[5.0, 5.0], [4.0, 4.0], [6.0, 6.0]])
    discriminator = _Quadratic(0.5)
    penalty = gradient_penalty(discriminator, expert, agent, "r1")
    # |grad|^2 = |2 a x_E|^2 = |x_E|^2 at a = 0.5: 1, 4, 10.
    assert penalty.item() == pytest.approx(5.0)
    penalty.backward()  # d/da mean(4 a^2 |x|^2) = mean(8 a |x|^2) = 4 * 5
    assert discriminator.a.grad.item() == pytest.approx(20.0)


def test_gradient_penalty_refuses_bad_input() -> None:
    with pytest.raises(ValueError, match=r"^wgan-gp interpolates need equal expert and "
                                         r"agent batch shapes$"):
        gradient_penalty(_Quadratic(1.0), torch.zeros(3, 2), torch.zeros(2, 2), "wgan-gp")
    with pytest.raises(ValueError, match=r"^unknown gradient penalty 'l2'; expected "
                                         r"'wgan-gp', 'r1' or 'none'$"):
        gradient_penalty(_Quadratic(1.0), torch.zeros(3, 2), torch.zeros(3, 2), "l2")


def test_discriminator_inputs_scale_the_action() -> None:
    obs_goal = torch.tensor([[1.0, 2.0]])
    action = torch.tensor([[2.0, -1.0]])
    torch.testing.assert_close(discriminator_inputs(obs_goal, action, max_action=2.0),
                               torch.tensor([[1.0, 2.0, 1.0, -0.5]]))
    torch.testing.assert_close(discriminator_inputs(obs_goal, action),
                               torch.tensor([[1.0, 2.0, 2.0, -1.0]]))


def test_probability_and_reward_of_a_linear_discriminator_carry_no_gradient() -> None:
    discriminator = _linear([1.0, -1.0], bias=0.5)
    inputs = torch.tensor([[1.0, 0.0], [0.0, 2.0]])  # logits 1.5, -1.5
    probability = discriminator.probability(inputs)
    reward = discriminator.reward(inputs)
    torch.testing.assert_close(probability, torch.sigmoid(torch.tensor([1.5, -1.5])))
    torch.testing.assert_close(reward, torch.nn.functional.softplus(torch.tensor([1.5, -1.5])))
    assert not probability.requires_grad and not reward.requires_grad
    assert discriminator(inputs).shape == (2,)


def test_no_penalty_is_a_zero_scalar() -> None:
    penalty = gradient_penalty(_linear([3.0, 4.0]), torch.ones(2, 2), torch.ones(2, 2), "none")
    assert penalty.shape == () and float(penalty) == 0.0


def test_loss_diagnostics_by_hand() -> None:
    discriminator = _linear([1.0, 0.0])
    expert, agent = torch.tensor([[2.0, 0.0]]), torch.tensor([[-1.0, 0.0]])
    config = DiscriminatorConfig(hidden_sizes=(), gradient_penalty="wgan-gp",
                                 gradient_penalty_coef=10.0)
    loss, diagnostics = discriminator_loss(discriminator, expert, agent, config,
                                           torch.Generator().manual_seed(0))
    bce = math.log(1 + math.exp(-2.0)) + math.log(1 + math.exp(-1.0))
    # A linear D of gradient norm 1: the WGAN-GP penalty (|grad| - 1)^2 is 0.
    assert float(diagnostics["discriminator_bce"]) == pytest.approx(bce)
    assert float(diagnostics["gradient_penalty"]) == pytest.approx(0.0)
    assert float(diagnostics["discriminator_loss"]) == pytest.approx(bce)
    assert loss.item() == pytest.approx(bce) and loss.requires_grad
    assert set(diagnostics) == {"discriminator_loss", "discriminator_bce", "gradient_penalty",
                                "d_expert", "d_agent"}


def test_trainer_steps_are_reproducible_and_checkpointed() -> None:
    config = DiscriminatorConfig(hidden_sizes=(8,), lr=1e-2)
    expert = torch.randn(16, 3, generator=torch.Generator().manual_seed(1)) + 1.0
    agent = torch.randn(16, 3, generator=torch.Generator().manual_seed(2)) - 1.0
    first = DiscriminatorTrainer(3, config, torch.Generator().manual_seed(5))
    second = DiscriminatorTrainer(3, config, torch.Generator().manual_seed(5))
    a, b = first.train_step(expert, agent), second.train_step(expert, agent)
    assert a == b and all(isinstance(v, float) for v in a.values())
    # Adam's first step moves each weight by about lr.
    fresh = DiscriminatorTrainer(3, config, torch.Generator().manual_seed(5))
    moved = max((p - q).abs().max().item() for p, q in zip(
        first.discriminator.parameters(), fresh.discriminator.parameters(), strict=True))
    assert moved == pytest.approx(1e-2, rel=0.05)
    restored = DiscriminatorTrainer(3, config, torch.Generator().manual_seed(9))
    restored.load_state_dict(first.state_dict())
    torch.testing.assert_close(restored.reward(expert), first.reward(expert))
    restored.generator, first.generator = (torch.Generator().manual_seed(3),
                                           torch.Generator().manual_seed(3))
    assert restored.train_step(expert, agent) == first.train_step(expert, agent)
    from benchmark.core.phases import timing_phases

    with timing_phases() as totals:
        first.train_step(expert, agent)
    assert set(totals) == {"discriminator.step"}

"""The adversarial discriminator D(s, a, g) shared by RAIL and GAIL (reconstruction).

D is an MLP on ``[s_norm, g_norm, a / max_action]`` returning a logit ``l``;
``D = sigmoid(l)`` is the probability that a transition is a demonstration's.
It is trained with binary cross-entropy (demonstrations labelled 1, agent
transitions 0) plus a gradient penalty on the logit:

- ``"wgan-gp"`` (default): ``mean((|grad_x l(x_hat)| - 1)^2)`` on random
  interpolates ``x_hat = u x_E + (1-u) x_A``, ``u ~ U(0, 1)`` per pair
  (Gulrajani et al. 2017; the off-policy AIL choice of DAC, Kostrikov et al. 2019);
- ``"r1"``: zero-centred ``mean(|grad_x l(x_E)|^2)`` on demonstration inputs
  (Mescheder et al. 2018), the conventional gamma/2 folded into the coefficient.

The imitation reward is ``r_D = -log(1 - D) = softplus(l)``, computed from the
logit so it is finite for any logit (it grows with D: expert-like transitions
earn more).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F  # noqa: N812 - the usual alias

from benchmark.core.config import DiscriminatorConfig
from benchmark.core.networks import MLP
from benchmark.core.phases import phase


def discriminator_inputs(obs_goal: torch.Tensor, action: torch.Tensor,
                         max_action: float = 1.0) -> torch.Tensor:
    """``[s_norm, g_norm, a / max_action]``, the discriminator's input rows."""
    return torch.cat([obs_goal, action / max_action], dim=-1)


def imitation_reward_from_logits(logits: torch.Tensor) -> torch.Tensor:
    """``-log(1 - sigmoid(l)) = softplus(l)``, stable for large |l|."""
    return F.softplus(logits)


class Discriminator(torch.nn.Module):
    """Logit of "this transition is a demonstration's"."""

    def __init__(self, input_size: int, hidden_sizes: Sequence[int],
                 generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.body = MLP(input_size, hidden_sizes, 1, generator)

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        """Logits [B]."""
        return self.body(inputs).squeeze(-1)

    def probability(self, inputs: torch.Tensor) -> torch.Tensor:
        """D = sigmoid(logit) [B], no gradient."""
        with torch.no_grad():
            return torch.sigmoid(self(inputs))

    def reward(self, inputs: torch.Tensor) -> torch.Tensor:
        """Imitation reward ``-log(1 - D)`` [B], no gradient."""
        with torch.no_grad():
            return imitation_reward_from_logits(self(inputs))


def _input_gradient(discriminator: Discriminator, inputs: torch.Tensor) -> torch.Tensor:
    inputs = inputs.detach().requires_grad_(True)
    logits = discriminator(inputs)
    (gradient,) = torch.autograd.grad(logits.sum(), inputs, create_graph=True)
    return gradient


def gradient_penalty(discriminator: Discriminator, expert_inputs: torch.Tensor,
                     agent_inputs: torch.Tensor, kind: str,
                     generator: torch.Generator | None = None) -> torch.Tensor:
    """The penalty term (before its coefficient); differentiable w.r.t. D's weights."""
    if kind == "none":
        return expert_inputs.new_zeros(())
    if kind == "r1":
        return _input_gradient(discriminator, expert_inputs).square().sum(dim=-1).mean()
    if kind == "wgan-gp":
        if expert_inputs.shape != agent_inputs.shape:
            raise ValueError("wgan-gp interpolates need equal expert and agent batch shapes")
        mix = torch.rand(expert_inputs.shape[0], 1, generator=generator)
        interpolates = mix * expert_inputs + (1.0 - mix) * agent_inputs
        gradient = _input_gradient(discriminator, interpolates)
        return (gradient.norm(dim=-1) - 1.0).square().mean()
    raise ValueError(f"unknown gradient penalty {kind!r}; expected 'wgan-gp', 'r1' or 'none'")


def discriminator_loss(discriminator: Discriminator, expert_inputs: torch.Tensor,
                       agent_inputs: torch.Tensor, config: DiscriminatorConfig,
                       generator: torch.Generator | None = None,
                       ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """BCE (expert 1, agent 0) + coefficient * gradient penalty, and diagnostics."""
    expert_logits = discriminator(expert_inputs)
    agent_logits = discriminator(agent_inputs)
    bce = (F.binary_cross_entropy_with_logits(expert_logits, torch.ones_like(expert_logits))
           + F.binary_cross_entropy_with_logits(agent_logits, torch.zeros_like(agent_logits)))
    penalty = gradient_penalty(discriminator, expert_inputs, agent_inputs,
                               config.gradient_penalty, generator)
    loss = bce + config.gradient_penalty_coef * penalty
    with torch.no_grad():
        diagnostics = {
            "discriminator_loss": loss.detach(), "discriminator_bce": bce.detach(),
            "gradient_penalty": penalty.detach(),
            "d_expert": torch.sigmoid(expert_logits).mean(),
            "d_agent": torch.sigmoid(agent_logits).mean(),
        }
    return loss, diagnostics


class DiscriminatorTrainer:
    """A discriminator with its Adam optimiser and penalty settings."""

    def __init__(self, input_size: int, config: DiscriminatorConfig,
                 generator: torch.Generator) -> None:
        self.config = config
        self.generator = generator
        self.discriminator = Discriminator(input_size, config.hidden_sizes, generator)
        self.optimizer = torch.optim.Adam(self.discriminator.parameters(), lr=config.lr)

    def train_step(self, expert_inputs: torch.Tensor,
                   agent_inputs: torch.Tensor) -> dict[str, float]:
        """One Adam step on the discriminator loss; returns diagnostics as floats."""
        with phase("discriminator.step"):
            loss, diagnostics = discriminator_loss(self.discriminator, expert_inputs,
                                                   agent_inputs, self.config, self.generator)
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            return {name: float(value) for name, value in diagnostics.items()}

    def reward(self, inputs: torch.Tensor) -> torch.Tensor:
        """Imitation reward ``-log(1 - D)`` [B]."""
        return self.discriminator.reward(inputs)

    def state_dict(self) -> dict[str, object]:
        """Weights and optimiser state (the generator belongs to the run's checkpoint)."""
        return {"discriminator": self.discriminator.state_dict(),
                "optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict[str, object]) -> None:
        """Restore :meth:`state_dict` output."""
        self.discriminator.load_state_dict(state["discriminator"])  # type: ignore[arg-type]
        self.optimizer.load_state_dict(state["optimizer"])  # type: ignore[arg-type]

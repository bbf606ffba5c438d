"""Actor and critic MLPs on (observation, goal), as in baselines HER.

- actor ``pi(s, g) = max_action * tanh(MLP([s, g]))``;
- critic ``Q(s, g, a) = MLP([s, g, a / max_action])``;
- hidden layers ReLU (3 x 256 by default), Xavier-uniform weights and zero
  biases (baselines' ``tf.contrib.layers.xavier_initializer`` dense layers),
  drawn from an explicit ``torch.Generator``.

``forward(..., frozen=True)`` uses detached weights: gradients flow to the
inputs only. The DDPG update uses it to back-propagate the actor loss through
the critic without touching the critic's gradients, so actor and critic losses
share one backward pass.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812 - the usual alias
from torch import nn


class MLP(nn.Module):
    """Linear layers with ReLU between them (no activation on the output)."""

    def __init__(self, input_size: int, hidden_sizes: Sequence[int], output_size: int,
                 generator: torch.Generator | None = None) -> None:
        super().__init__()
        sizes = [input_size, *hidden_sizes, output_size]
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise(sizes))
        self.reset_parameters(generator)

    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        """Xavier-uniform weights, zero biases."""
        with torch.no_grad():
            for layer in self.layers:
                nn.init.xavier_uniform_(layer.weight, generator=generator)
                layer.bias.zero_()

    def forward(self, x: torch.Tensor, frozen: bool = False) -> torch.Tensor:
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            weight, bias = (layer.weight.detach(), layer.bias.detach()) if frozen else \
                (layer.weight, layer.bias)
            x = F.linear(x, weight, bias)
            if i < last:
                # In place: the linear layer's backward needs its input, not its output, so
                # overwriting the output is safe, and it saves a fresh [B, width] tensor per
                # layer (measured 5-15% of a DDPG update on one CPU core).
                x = F.relu(x, inplace=True)
        return x


class Actor(nn.Module):
    """Deterministic policy on normalised (observation, goal) inputs."""

    def __init__(self, input_size: int, action_size: int, hidden_sizes: Sequence[int],
                 max_action: float = 1.0, generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.max_action = max_action
        self.body = MLP(input_size, hidden_sizes, action_size, generator)

    def forward(self, obs_goal: torch.Tensor) -> torch.Tensor:
        return self.max_action * torch.tanh(self.body(obs_goal))

    def numpy_snapshot(self) -> NumpyActor:
        """A copy of the current weights for fast one-sample inference in rollouts."""
        return NumpyActor([(layer.weight.detach().numpy().T.copy(),
                            layer.bias.detach().numpy().copy()) for layer in self.body.layers],
                          self.max_action)


class Critic(nn.Module):
    """Q(s, g, a) on normalised (observation, goal) and scaled action."""

    def __init__(self, input_size: int, action_size: int, hidden_sizes: Sequence[int],
                 max_action: float = 1.0, generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.max_action = max_action
        self.body = MLP(input_size + action_size, hidden_sizes, 1, generator)

    def forward(self, obs_goal: torch.Tensor, action: torch.Tensor,
                frozen: bool = False) -> torch.Tensor:
        """Q values, shape [B]."""
        x = torch.cat([obs_goal, action / self.max_action], dim=-1)
        return self.body(x, frozen=frozen).squeeze(-1)


class NumpyActor:
    """The actor's forward pass in numpy (small batches: far less overhead than torch)."""

    def __init__(self, layers: list[tuple[np.ndarray, np.ndarray]], max_action: float) -> None:
        self.layers = layers
        self.max_action = max_action

    def __call__(self, obs_goal: np.ndarray) -> np.ndarray:
        x = np.asarray(obs_goal, np.float32)
        last = len(self.layers) - 1
        for i, (weight_t, bias) in enumerate(self.layers):
            x = x @ weight_t + bias
            if i < last:
                np.maximum(x, 0.0, out=x)
        return self.max_action * np.tanh(x)


def soft_update(target: nn.Module, source: nn.Module, polyak: float) -> None:
    """``target <- polyak * target + (1 - polyak) * source``, in place."""
    with torch.no_grad():
        target_params = list(target.parameters())
        source_params = list(source.parameters())
        torch._foreach_mul_(target_params, polyak)
        torch._foreach_add_(target_params, source_params, alpha=1.0 - polyak)

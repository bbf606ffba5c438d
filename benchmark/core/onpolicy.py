"""The maths of on-policy actor-critic methods (PPO, Schulman et al. 2017), as pure functions.

- :func:`gae_advantages`: generalised advantage estimation (Schulman et al. 2016)
  and the value targets (returns) ``A + V``, with time limits handled as
  truncation, never as termination: a step that ends an episode by its time
  limit is bootstrapped with ``V(s_T)`` of the real final state, and only the
  recursion across the episode boundary is cut. Fetch-style goal episodes
  only ever truncate, so treating the 50th step as terminal would teach the
  value function that the world ends there (Pardo et al. 2018).
- :func:`ppo_clipped_loss`: the clipped surrogate objective, negated for minimisation;
- :func:`value_loss`: ``0.5 * mean((V - R)^2)``;
- :func:`normalize_advantages`: zero mean, unit std per (mini)batch.

Arrays are time-major: axis 0 is the step ``t``, further axes (envs) are independent.
"""

from __future__ import annotations

import numpy as np
import torch


def gae_advantages(rewards: np.ndarray, values: np.ndarray, next_values: np.ndarray,
                   terminated: np.ndarray, episode_end: np.ndarray, gamma: float,
                   lam: float) -> tuple[np.ndarray, np.ndarray]:
    """GAE(gamma, lambda) advantages and returns of a rollout ``[T, ...]``.

    - ``rewards[t]``: reward of step ``t``;
    - ``values[t]``: ``V(s_t)``; ``next_values[t]``: ``V(s_{t+1})`` of the state the
      step actually reached (at an episode end: the final state, before any reset);
    - ``terminated[t]``: the step reached a terminal state (no bootstrap: ``V = 0`` there);
    - ``episode_end[t]``: the episode ended at this step, by termination *or* truncation
      (the next row belongs to a new episode: the GAE recursion is cut).

    ``delta_t = r_t + gamma * (1 - terminated_t) * next_values_t - values_t`` and
    ``A_t = delta_t + gamma * lam * (1 - episode_end_t) * A_{t+1}``, with ``A_T = 0``
    after the last row (a rollout cut mid-episode is bootstrapped by its last
    ``next_values``). Returns ``(advantages, returns = advantages + values)``, float64.
    """
    rewards = np.asarray(rewards, np.float64)
    values = np.asarray(values, np.float64)
    next_values = np.asarray(next_values, np.float64)
    bootstrap = 1.0 - np.asarray(terminated, np.float64)
    carry = 1.0 - np.asarray(episode_end, np.float64)
    if not (rewards.shape == values.shape == next_values.shape == bootstrap.shape
            == carry.shape):
        raise ValueError("rewards, values, next_values, terminated and episode_end need one "
                         f"shape; got {rewards.shape}, {values.shape}, {next_values.shape}, "
                         f"{bootstrap.shape}, {carry.shape}")
    if np.any((bootstrap == 0.0) & (carry == 1.0)):
        raise ValueError("a terminated step must also be an episode end")
    deltas = rewards + gamma * bootstrap * next_values - values
    advantages = np.zeros_like(deltas)
    next_advantage = np.zeros(deltas.shape[1:])
    for t in range(deltas.shape[0] - 1, -1, -1):
        next_advantage = deltas[t] + gamma * lam * carry[t] * next_advantage
        advantages[t] = next_advantage
    return advantages, advantages + values


def normalize_advantages(advantages: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """``(A - mean) / (std + eps)`` (unbiased std; a single row is only centred)."""
    if advantages.numel() < 2:
        return advantages - advantages.mean()
    return (advantages - advantages.mean()) / (advantages.std() + eps)


def ppo_clipped_loss(log_prob: torch.Tensor, old_log_prob: torch.Tensor,
                     advantages: torch.Tensor, clip: float,
                     ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """PPO's clipped surrogate, negated: ``-mean(min(rho A, clip(rho, 1-eps, 1+eps) A))``
    with ``rho = exp(log_prob - old_log_prob)``; and diagnostics (no gradient):
    ``clip_fraction`` (share of rows with ``|rho - 1| > eps``) and ``approx_kl``
    (``mean((rho - 1) - log rho)``, the low-variance estimator of KL(old || new))."""
    log_ratio = log_prob - old_log_prob
    ratio = log_ratio.exp()
    unclipped = ratio * advantages
    clipped = ratio.clamp(1.0 - clip, 1.0 + clip) * advantages
    loss = -torch.minimum(unclipped, clipped).mean()
    with torch.no_grad():
        diagnostics = {
            "clip_fraction": ((ratio - 1.0).abs() > clip).float().mean(),
            "approx_kl": ((ratio - 1.0) - log_ratio).mean(),
        }
    return loss, diagnostics


def value_loss(values: torch.Tensor, returns: torch.Tensor) -> torch.Tensor:
    """``0.5 * mean((V - R)^2)``."""
    return 0.5 * (values - returns).square().mean()

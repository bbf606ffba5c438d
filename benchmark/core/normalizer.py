"""Running mean/std normalisation of network inputs (baselines HER ``Normalizer``).

Sums are kept in float64 so that millions of updates do not lose precision;
the std has a floor ``eps`` (baselines' ``norm_eps = 0.01``) so that constant
inputs (e.g. blocked finger joints) are not blown up, and normalised values
are clipped to ``[-clip, clip]`` (baselines' ``norm_clip = 5``).
"""

from __future__ import annotations

import numpy as np
import torch


class RunningNormalizer:
    """Per-feature running statistics of a vector input, with numpy and torch views."""

    def __init__(self, size: int, eps: float = 1e-2, clip: float = 5.0) -> None:
        self.size = size
        self.eps = eps
        self.clip = clip
        self.sum = np.zeros(size, np.float64)
        self.sum_sq = np.zeros(size, np.float64)
        self.count = 0
        self.mean = np.zeros(size, np.float64)
        self.std = np.ones(size, np.float64)
        self._torch_mean = torch.zeros(size)
        self._torch_std = torch.ones(size)

    def update(self, values: np.ndarray) -> None:
        """Add a batch ``[N, size]`` (any leading shape) to the statistics."""
        values = np.asarray(values, np.float64).reshape(-1, self.size)
        self.sum += values.sum(axis=0)
        self.sum_sq += np.square(values).sum(axis=0)
        self.count += values.shape[0]
        self.mean, self.std = running_mean_std(self.sum, self.sum_sq, self.count, self.eps)
        self._torch_mean = torch.from_numpy(self.mean.astype(np.float32))
        self._torch_std = torch.from_numpy(self.std.astype(np.float32))

    def normalize(self, values: np.ndarray) -> np.ndarray:
        """``clip((x - mean) / std, -clip, clip)`` in numpy (float32 out)."""
        out = (np.asarray(values, np.float64) - self.mean) / self.std
        return np.clip(out, -self.clip, self.clip).astype(np.float32)

    def normalize_torch(self, values: torch.Tensor) -> torch.Tensor:
        """The same in torch (float32), for training batches."""
        return ((values - self._torch_mean) / self._torch_std).clamp_(-self.clip, self.clip)

    def state_dict(self) -> dict[str, object]:
        """Sums and count, enough to restore the statistics exactly."""
        return {"sum": self.sum.copy(), "sum_sq": self.sum_sq.copy(), "count": self.count}

    def load_state_dict(self, state: dict[str, object]) -> None:
        """Restore :meth:`state_dict` output."""
        self.sum = np.asarray(state["sum"], np.float64).copy()
        self.sum_sq = np.asarray(state["sum_sq"], np.float64).copy()
        self.count = int(state["count"])  # type: ignore[arg-type]
        if self.count:
            self.update(np.zeros((0, self.size)))


def running_mean_std(total: np.ndarray, total_sq: np.ndarray, count: int,
                     eps: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean and floored std from sums: ``std = sqrt(max(eps^2, E[x^2] - E[x]^2))``.

    With no data the statistics are the identity (mean 0, std 1), as baselines
    initialises them.
    """
    if count == 0:
        return np.zeros_like(total), np.ones_like(total)
    mean = total / count
    var = total_sq / count - np.square(mean)
    return mean, np.sqrt(np.maximum(eps * eps, var))


class ObsGoalNormalizer:
    """Normalised ``[s, g]`` network inputs: one :class:`RunningNormalizer` for observations,
    one for goals, raw values clipped to ``+-obs_clip`` first (as ``DDPGAgent``'s inputs)."""

    def __init__(self, obs_size: int, goal_size: int, eps: float = 1e-2, clip: float = 5.0,
                 obs_clip: float = 200.0) -> None:
        self.obs = RunningNormalizer(obs_size, eps, clip)
        self.goal = RunningNormalizer(goal_size, eps, clip)
        self.obs_clip = obs_clip

    def update(self, obs: np.ndarray, goal: np.ndarray) -> None:
        """Add observations ``[..., O]`` and goals ``[..., G]`` to the statistics."""
        self.obs.update(np.clip(obs, -self.obs_clip, self.obs_clip))
        self.goal.update(np.clip(goal, -self.obs_clip, self.obs_clip))

    def __call__(self, obs: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Normalised ``[s, g]`` ``[..., O+G]`` (float32, numpy)."""
        clip = self.obs_clip
        return np.concatenate([self.obs.normalize(np.clip(obs, -clip, clip)),
                               self.goal.normalize(np.clip(goal, -clip, clip))], axis=-1)

    def torch(self, obs: np.ndarray, goal: np.ndarray) -> torch.Tensor:
        """The same as a torch tensor."""
        return torch.from_numpy(self(obs, goal))

    def state_dict(self) -> dict[str, object]:
        """Both normalisers' statistics."""
        return {"obs": self.obs.state_dict(), "goal": self.goal.state_dict()}

    def load_state_dict(self, state: dict[str, object]) -> None:
        """Restore :meth:`state_dict` output."""
        self.obs.load_state_dict(state["obs"])  # type: ignore[arg-type]
        self.goal.load_state_dict(state["goal"])  # type: ignore[arg-type]

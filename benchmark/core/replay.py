"""Episode replay with hindsight relabelling (HER, Andrychowicz et al. 2017).

Whole episodes are stored as arrays ``[capacity_episodes, T+1, ...]``
(observations and achieved goals; desired goals and actions have T steps).
Sampling is uniform over stored transitions (episode, then step) and fully
vectorised.

The "future" convention is exactly OpenAI baselines' ``her.py``: for a sampled
step ``t`` in ``[0, T)``, with probability ``1 - 1/(1+k)`` the goal is replaced
by ``ag[t + 1 + future_offset]`` where ``future_offset = floor(U[0,1) * (T - t))``
is uniform over ``{0, ..., T-t-1}``; the new goal is therefore an achieved goal
of the same episode at a step in ``[t+1, T]``. The reward is recomputed for the
goal actually used, from the *next* achieved goal: ``r = compute_reward(ag[t+1], g)``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from benchmark.core.phases import phase

RewardFunction = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""Vectorised goal reward ``(achieved_goal [B, G], desired_goal [B, G]) -> [B]``."""


def env_reward_function(env) -> RewardFunction:
    """The env's own vectorised ``compute_reward`` as a :data:`RewardFunction`."""
    compute_reward = env.unwrapped.compute_reward
    return lambda achieved, desired: np.asarray(compute_reward(achieved, desired, None),
                                                dtype=np.float32)


@dataclasses.dataclass(frozen=True)
class EpisodeArrays:
    """A stack of N equal-length episodes (T steps), float32.

    ``observations`` [N, T+1, O], ``achieved_goals`` [N, T+1, G],
    ``desired_goals`` [N, T, G], ``actions`` [N, T, A]; optionally ``random_actions``
    [N, T] bool, where exploration replaced the policy's action by a uniform random one
    (None: no such actions, e.g. demonstrations).
    """

    observations: np.ndarray
    achieved_goals: np.ndarray
    desired_goals: np.ndarray
    actions: np.ndarray
    random_actions: np.ndarray | None = None

    def __post_init__(self) -> None:
        n, t_plus_1 = self.observations.shape[:2]
        expected = {"achieved_goals": (n, t_plus_1), "desired_goals": (n, t_plus_1 - 1),
                    "actions": (n, t_plus_1 - 1)}
        if self.random_actions is not None:
            expected["random_actions"] = (n, t_plus_1 - 1)
        for name, shape in expected.items():
            if getattr(self, name).shape[:2] != shape:
                raise ValueError(f"episode arrays: {name} has leading shape "
                                 f"{getattr(self, name).shape[:2]}, expected {shape}")

    @property
    def n_episodes(self) -> int:
        """Number of episodes N."""
        return int(self.observations.shape[0])

    @property
    def horizon(self) -> int:
        """Steps per episode T."""
        return int(self.actions.shape[1])

    @classmethod
    def from_stacked(cls, arrays: Mapping[str, np.ndarray]) -> EpisodeArrays:
        """From stacked arrays with the names of ``benchmark.demos.datasets`` (``observations``,
        ``achieved_goals``, ``desired_goals`` (T or T+1 steps), ``actions``); other
        arrays are ignored."""
        horizon = np.asarray(arrays["actions"]).shape[1]
        return cls(
            observations=np.ascontiguousarray(arrays["observations"], np.float32),
            achieved_goals=np.ascontiguousarray(arrays["achieved_goals"], np.float32),
            desired_goals=np.ascontiguousarray(
                np.asarray(arrays["desired_goals"])[:, :horizon], np.float32),
            actions=np.ascontiguousarray(arrays["actions"], np.float32),
        )

    @classmethod
    def from_episodes(cls, episodes: Sequence[Mapping[str, np.ndarray]]) -> EpisodeArrays:
        """Stack per-episode dicts as written by ``tasks.demonstrator.run_episode``
        (desired goals of length T or T+1; a T+1-th desired goal is dropped)."""
        if len(episodes) == 0:
            raise ValueError("no episodes to stack")
        horizon = len(episodes[0]["actions"])
        return cls(
            observations=np.stack([e["observations"] for e in episodes]).astype(np.float32),
            achieved_goals=np.stack([e["achieved_goals"] for e in episodes]).astype(np.float32),
            desired_goals=np.stack([np.asarray(e["desired_goals"])[:horizon]
                                    for e in episodes]).astype(np.float32),
            actions=np.stack([e["actions"] for e in episodes]).astype(np.float32),
        )


@dataclasses.dataclass(frozen=True)
class TransitionBatch:
    """Sampled transitions, float32 numpy arrays with leading batch dimension B.

    ``goal`` is the goal used for training (hindsight or original) and ``reward``
    the task reward ``compute_reward(next_achieved_goal, goal)``; ``relabelled``
    marks hindsight goals, ``is_demo`` transitions from demonstration episodes and
    ``random_action`` actions that exploration drew uniformly at random.
    """

    obs: np.ndarray
    action: np.ndarray
    next_obs: np.ndarray
    achieved_goal: np.ndarray
    next_achieved_goal: np.ndarray
    goal: np.ndarray
    reward: np.ndarray
    relabelled: np.ndarray
    is_demo: np.ndarray
    episode_index: np.ndarray
    step: np.ndarray
    random_action: np.ndarray

    def __len__(self) -> int:
        return int(self.reward.shape[0])

    @staticmethod
    def concatenate(batches: Sequence[TransitionBatch]) -> TransitionBatch:
        """Rows of several batches, in order (e.g. agent samples, then demo samples)."""
        return TransitionBatch(**{
            field.name: np.concatenate([getattr(b, field.name) for b in batches])
            for field in dataclasses.fields(TransitionBatch)
        })

    def rows(self, mask_or_index: np.ndarray) -> TransitionBatch:
        """The rows a boolean mask or an index array selects, in order."""
        return TransitionBatch(**{
            field.name: getattr(self, field.name)[mask_or_index]
            for field in dataclasses.fields(TransitionBatch)
        })


@dataclasses.dataclass(frozen=True)
class HindsightIndices:
    """Which transitions a batch takes and which goals it uses (see module docstring)."""

    episode_index: np.ndarray
    """Episode of each sample, uniform over the stored episodes."""
    step: np.ndarray
    """Step t of each sample, uniform over [0, T)."""
    relabelled: np.ndarray
    """True where the goal is replaced by a future achieved goal."""
    goal_step: np.ndarray
    """Index into achieved goals of the hindsight goal, t + 1 + future_offset in [t+1, T]
    (defined for every sample, used only where ``relabelled``)."""


def sample_hindsight_indices(n_episodes: int, horizon: int, batch_size: int,
                             relabel_probability: float,
                             rng: np.random.Generator) -> HindsightIndices:
    """Draw episode, step, relabel flag and future goal step of each sample (baselines HER)."""
    if n_episodes < 1:
        raise ValueError("cannot sample from an empty replay")
    episode_index = rng.integers(0, n_episodes, size=batch_size)
    step = rng.integers(0, horizon, size=batch_size)
    relabelled = rng.random(batch_size) < relabel_probability
    future_offset = (rng.random(batch_size) * (horizon - step)).astype(np.int64)
    return HindsightIndices(episode_index, step, relabelled, step + 1 + future_offset)


def gather_transitions(episodes: EpisodeArrays, indices: HindsightIndices,
                       reward_function: RewardFunction,
                       is_demo_episode: np.ndarray | None = None) -> TransitionBatch:
    """The transitions named by ``indices``, with hindsight goals and recomputed rewards."""
    ep, t = indices.episode_index, indices.step
    achieved = episodes.achieved_goals
    goal = episodes.desired_goals[ep, t]
    hindsight_goal = achieved[ep, indices.goal_step]
    goal = np.where(indices.relabelled[:, None], hindsight_goal, goal)
    next_achieved = achieved[ep, t + 1]
    reward = np.asarray(reward_function(next_achieved, goal), dtype=np.float32)
    is_demo = (np.zeros(len(ep), dtype=bool) if is_demo_episode is None
               else is_demo_episode[ep])
    return TransitionBatch(
        obs=episodes.observations[ep, t],
        action=episodes.actions[ep, t],
        next_obs=episodes.observations[ep, t + 1],
        achieved_goal=achieved[ep, t],
        next_achieved_goal=next_achieved,
        goal=goal,
        reward=reward,
        relabelled=indices.relabelled.copy(),
        is_demo=is_demo,
        episode_index=ep,
        step=t,
        random_action=(np.zeros(len(ep), dtype=bool) if episodes.random_actions is None
                       else episodes.random_actions[ep, t]),
    )


def sample_her_transitions(episodes: EpisodeArrays, batch_size: int, relabel_probability: float,
                           reward_function: RewardFunction, rng: np.random.Generator,
                           is_demo_episode: np.ndarray | None = None) -> TransitionBatch:
    """A HER-relabelled batch drawn uniformly from all transitions of ``episodes``."""
    indices = sample_hindsight_indices(episodes.n_episodes, episodes.horizon, batch_size,
                                       relabel_probability, rng)
    return gather_transitions(episodes, indices, reward_function, is_demo_episode)


class EpisodeReplayBuffer:
    """Ring buffer of whole episodes with HER sampling.

    Episodes stored with ``permanent=True`` (e.g. demonstrations copied into
    the policy's replay) occupy a prefix that is never overwritten; the others
    replace the oldest non-permanent episode once the buffer is full.
    """

    def __init__(self, capacity_episodes: int, horizon: int, obs_size: int, goal_size: int,
                 action_size: int, reward_function: RewardFunction,
                 relabel_probability: float = 0.8) -> None:
        if capacity_episodes < 1:
            raise ValueError(f"capacity_episodes must be >= 1; got {capacity_episodes}")
        if not 0.0 <= relabel_probability <= 1.0:
            raise ValueError(f"relabel_probability must be in [0, 1]; got {relabel_probability}")
        self.capacity_episodes = capacity_episodes
        self.horizon = horizon
        self.reward_function = reward_function
        self.relabel_probability = relabel_probability
        # np.zeros maps pages lazily: an unfilled 1e6-transition buffer costs no memory.
        self._storage = EpisodeArrays(
            observations=np.zeros((capacity_episodes, horizon + 1, obs_size), np.float32),
            achieved_goals=np.zeros((capacity_episodes, horizon + 1, goal_size), np.float32),
            desired_goals=np.zeros((capacity_episodes, horizon, goal_size), np.float32),
            actions=np.zeros((capacity_episodes, horizon, action_size), np.float32),
            random_actions=np.zeros((capacity_episodes, horizon), bool),
        )
        self._is_demo = np.zeros(capacity_episodes, dtype=bool)
        self._size = 0
        self._n_permanent = 0
        self._next = 0
        self.episodes_stored = 0
        """Episodes ever stored (including overwritten ones)."""

    def __len__(self) -> int:
        """Episodes currently held."""
        return self._size

    @property
    def n_transitions(self) -> int:
        """Transitions currently held."""
        return self._size * self.horizon

    @property
    def episodes(self) -> EpisodeArrays:
        """Views of the filled part of the storage."""
        s = self._storage
        n = self._size
        return EpisodeArrays(s.observations[:n], s.achieved_goals[:n], s.desired_goals[:n],
                             s.actions[:n], s.random_actions[:n])

    @property
    def is_demo(self) -> np.ndarray:
        """Per stored episode: whether it came from a demonstration."""
        return self._is_demo[: self._size]

    def store(self, episodes: EpisodeArrays, is_demo: bool = False,
              permanent: bool = False) -> None:
        """Append episodes (overwriting the oldest non-permanent ones when full)."""
        if episodes.horizon != self.horizon:
            raise ValueError(f"episodes have {episodes.horizon} steps, buffer expects "
                             f"{self.horizon}")
        n = episodes.n_episodes
        if permanent:
            if self._size != self._n_permanent:
                raise ValueError("permanent episodes must be stored before any other episode")
            if self._n_permanent + n > self.capacity_episodes:
                raise ValueError("permanent episodes exceed the buffer's capacity")
            slots = np.arange(self._n_permanent, self._n_permanent + n)
            self._n_permanent += n
            self._next = self._n_permanent
        else:
            ring = self.capacity_episodes - self._n_permanent
            if ring < 1:
                raise ValueError("the buffer holds only permanent episodes")
            offsets = (self._next - self._n_permanent + np.arange(n)) % ring
            slots = self._n_permanent + offsets
            self._next = self._n_permanent + int((offsets[-1] + 1) % ring)
        s = self._storage
        s.observations[slots] = episodes.observations
        s.achieved_goals[slots] = episodes.achieved_goals
        s.desired_goals[slots] = episodes.desired_goals
        s.actions[slots] = episodes.actions
        s.random_actions[slots] = False if episodes.random_actions is None \
            else episodes.random_actions
        self._is_demo[slots] = is_demo
        self._size = min(self.capacity_episodes, max(self._size, int(slots.max()) + 1))
        self.episodes_stored += n

    def state_dict(self) -> dict[str, object]:
        """The filled storage and ring counters (for checkpoints)."""
        n = self._size
        s = self._storage
        return {
            "observations": s.observations[:n].copy(),
            "achieved_goals": s.achieved_goals[:n].copy(),
            "desired_goals": s.desired_goals[:n].copy(),
            "actions": s.actions[:n].copy(), "random_actions": s.random_actions[:n].copy(),
            "is_demo": self._is_demo[:n].copy(), "size": n, "n_permanent": self._n_permanent,
            "next": self._next, "episodes_stored": self.episodes_stored,
        }

    def load_state_dict(self, state: dict[str, object]) -> None:
        """Restore :meth:`state_dict` output into a buffer of the same shape."""
        n = int(state["size"])  # type: ignore[arg-type]
        if n > self.capacity_episodes:
            raise ValueError(f"checkpointed replay holds {n} episodes; capacity is "
                             f"{self.capacity_episodes}")
        s = self._storage
        for name in ("observations", "achieved_goals", "desired_goals", "actions"):
            getattr(s, name)[:n] = state[name]
        # Checkpoints before action sources were stored have none: unknown counts as policy.
        s.random_actions[:n] = state.get("random_actions", False)
        self._is_demo[:n] = state["is_demo"]
        self._size = n
        self._n_permanent = int(state["n_permanent"])  # type: ignore[arg-type]
        self._next = int(state["next"])  # type: ignore[arg-type]
        self.episodes_stored = int(state["episodes_stored"])  # type: ignore[arg-type]

    def sample(self, batch_size: int, rng: np.random.Generator,
               relabel_probability: float | None = None) -> TransitionBatch:
        """A HER batch; ``relabel_probability`` overrides the buffer's (0: original goals)."""
        probability = self.relabel_probability if relabel_probability is None \
            else relabel_probability
        with phase("replay.sample"):
            return sample_her_transitions(self.episodes, batch_size, probability,
                                          self.reward_function, rng, self.is_demo)

"""Goal-conditioned DDPG (Lillicrap et al. 2016) as configured by baselines HER.

One update (:meth:`DDPGAgent.train_step`) on a sampled batch:

- critic: ``L_Q = mean((Q(s,g,a) - y)^2)`` with the TD target
  ``y = clip(r + gamma * Q'(s',g,pi'(s',g)), -1/(1-gamma), 0)`` (no terminal
  mask: episodes are truncated, never terminated);
- actor: ``L_pi = -mean(Q(s,g,pi(s,g))) + action_l2 * mean((pi/max_action)^2)``.

Both losses use the critic *before* this update (as baselines, which builds
both from one graph), so they share one backward pass: the actor's path
through the critic uses detached critic weights.

Plug-in points for methods built on top (RAIL, BC):

- ``reward_hook(batch) -> reward``: replaces the task reward of a sampled
  batch before the TD target, e.g. ``r_task + w * r_D`` on relabelled rows;
  it sees raw and normalised inputs, the relabelled mask and the demo mask;
- ``actor_loss(inputs) -> (loss, diagnostics)``: replaces the actor loss, e.g.
  the Q-filtered behaviour-cloning loss of Nair et al. (2018).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import torch

from benchmark.core.config import DDPGConfig
from benchmark.core.networks import Actor, Critic, NumpyActor, soft_update
from benchmark.core.normalizer import RunningNormalizer
from benchmark.core.phases import phase
from benchmark.core.policy import TANH_NUMPY, policy_payload
from benchmark.core.replay import TransitionBatch


@dataclasses.dataclass(frozen=True)
class EnvDims:
    """Sizes of a goal env's spaces."""

    obs_size: int
    """Length of the flat observation."""
    goal_size: int
    """Length of achieved/desired goals."""
    action_size: int
    """Length of the action."""
    max_action: float = 1.0
    """Largest absolute action (the Box bound)."""

    @classmethod
    def from_env(cls, env) -> EnvDims:
        """Read the sizes from a Gymnasium goal env's spaces."""
        space = env.observation_space
        return cls(obs_size=int(space["observation"].shape[0]),
                   goal_size=int(space["desired_goal"].shape[0]),
                   action_size=int(env.action_space.shape[0]),
                   max_action=float(np.max(env.action_space.high)))


@dataclasses.dataclass
class TorchBatch:
    """A :class:`TransitionBatch` as float32 torch tensors, plus normalised network inputs."""

    obs: torch.Tensor
    action: torch.Tensor
    next_obs: torch.Tensor
    goal: torch.Tensor
    reward: torch.Tensor
    """Task reward ``compute_reward(next_achieved_goal, goal)`` [B]."""
    relabelled: torch.Tensor
    """Bool [B]: the goal is a hindsight goal."""
    is_demo: torch.Tensor
    """Bool [B]: the transition comes from a demonstration episode."""
    obs_goal: torch.Tensor
    """Normalised ``[s, g]`` [B, O+G] (the actor's input)."""
    next_obs_goal: torch.Tensor
    """Normalised ``[s', g]``."""
    source: TransitionBatch
    """The numpy batch this was made from."""


RewardHook = Callable[[TorchBatch], torch.Tensor]
"""Reward used in the TD target for a batch, shape [B] (default: ``batch.reward``)."""


@dataclasses.dataclass
class ActorLossInputs:
    """What an actor loss may use."""

    batch: TorchBatch
    pi: torch.Tensor
    """pi(s, g) [B, A], differentiable w.r.t. the actor."""
    q_pi: torch.Tensor
    """Q(s, g, pi(s, g)) [B], differentiable w.r.t. pi only (critic weights frozen)."""
    q_data: torch.Tensor
    """Q(s, g, a) of the stored actions [B], detached."""
    max_action: float
    action_l2: float


ActorLoss = Callable[[ActorLossInputs], tuple[torch.Tensor, dict[str, torch.Tensor]]]
"""``inputs -> (loss, extra diagnostics)``."""


def td_target(reward: torch.Tensor, next_q: torch.Tensor, gamma: float, clip_return: float,
              clip_positive: bool = True, target_max: float | None = None) -> torch.Tensor:
    """``clip(r + gamma * Q'(s', g, pi'(s', g)), -clip_return, upper)`` (baselines HER), the
    upper clip 0 with ``clip_positive``, else ``target_max`` (None: unbounded above)."""
    target = reward + gamma * next_q
    return target.clamp(-clip_return, 0.0 if clip_positive else target_max)


def deterministic_policy_loss(q_pi: torch.Tensor, pi: torch.Tensor, max_action: float,
                              action_l2: float) -> torch.Tensor:
    """``-mean(Q(s,g,pi)) + action_l2 * mean((pi / max_action)^2)``."""
    return -q_pi.mean() + action_l2 * (pi / max_action).square().mean()


def default_actor_loss(inputs: ActorLossInputs) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The DDPG actor loss (:func:`deterministic_policy_loss`)."""
    return deterministic_policy_loss(inputs.q_pi, inputs.pi, inputs.max_action,
                                     inputs.action_l2), {}


def exploration_actions(greedy: np.ndarray, noise_std: float, random_action_probability: float,
                        max_action: float, rng: np.random.Generator) -> np.ndarray:
    """Baselines HER exploration: Gaussian noise (std ``noise_std * max_action``), clip,
    then each row replaced by a uniform random action with probability
    ``random_action_probability``."""
    return exploration_actions_and_sources(greedy, noise_std, random_action_probability,
                                           max_action, rng)[0]


def exploration_actions_and_sources(greedy: np.ndarray, noise_std: float,
                                    random_action_probability: float, max_action: float,
                                    rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """:func:`exploration_actions` and, per row, whether it is a uniform random action
    (the same draws, so both give the same actions)."""
    actions = greedy + noise_std * max_action * rng.standard_normal(greedy.shape)
    actions = np.clip(actions, -max_action, max_action)
    random_actions = rng.uniform(-max_action, max_action, size=greedy.shape)
    use_random = rng.random(greedy.shape[0]) < random_action_probability
    return np.where(use_random[:, None], random_actions, actions).astype(np.float32), use_random


class DDPGAgent:
    """Actor, critic, their targets, input normalisers and optimisers."""

    def __init__(self, dims: EnvDims, config: DDPGConfig, generator: torch.Generator) -> None:
        self.dims = dims
        self.config = config
        input_size = dims.obs_size + dims.goal_size
        self.obs_normalizer = RunningNormalizer(dims.obs_size, config.norm_eps, config.norm_clip)
        self.goal_normalizer = RunningNormalizer(dims.goal_size, config.norm_eps,
                                                 config.norm_clip)
        self.actor = Actor(input_size, dims.action_size, config.hidden_sizes, dims.max_action,
                           generator)
        self.critic = Critic(input_size, dims.action_size, config.hidden_sizes,
                             dims.max_action, generator)
        self.actor_target = Actor(input_size, dims.action_size, config.hidden_sizes,
                                  dims.max_action)
        self.critic_target = Critic(input_size, dims.action_size, config.hidden_sizes,
                                    dims.max_action)
        self.actor_target.load_state_dict(self.actor.state_dict())
        self.critic_target.load_state_dict(self.critic.state_dict())
        for parameter in [*self.actor_target.parameters(), *self.critic_target.parameters()]:
            parameter.requires_grad_(False)
        # The fused (single-kernel) Adam: same update, ~0.6 ms less per step on one CPU core.
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=config.actor_lr,
                                                fused=True)
        self.critic_optimizer = torch.optim.Adam(self.critic.parameters(), lr=config.critic_lr,
                                                 fused=True)
        self.updates = 0
        self._policy: NumpyActor = self.actor.numpy_snapshot()
        self._policy_updates = 0

    # ----- inputs -------------------------------------------------------------------------
    def normalized_inputs(self, obs: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Normalised ``[s, g]`` in numpy (raw inputs clipped to +-obs_clip first)."""
        clip = self.config.obs_clip
        return np.concatenate([self.obs_normalizer.normalize(np.clip(obs, -clip, clip)),
                               self.goal_normalizer.normalize(np.clip(goal, -clip, clip))],
                              axis=-1)

    def normalized_inputs_torch(self, obs: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """Normalised ``[s, g]`` in torch."""
        return torch.cat([self._normalized_obs_torch(obs), self._normalized_goal_torch(goal)],
                         dim=-1)

    def _normalized_obs_torch(self, obs: torch.Tensor) -> torch.Tensor:
        clip = self.config.obs_clip
        return self.obs_normalizer.normalize_torch(obs.clamp(-clip, clip))

    def _normalized_goal_torch(self, goal: torch.Tensor) -> torch.Tensor:
        clip = self.config.obs_clip
        return self.goal_normalizer.normalize_torch(goal.clamp(-clip, clip))

    def update_normalizers(self, batch: TransitionBatch) -> None:
        """Add a batch's observations and (training) goals to the statistics (baselines
        feeds HER-relabelled transitions of the newest episodes)."""
        clip = self.config.obs_clip
        self.obs_normalizer.update(np.clip(batch.obs, -clip, clip))
        self.goal_normalizer.update(np.clip(batch.goal, -clip, clip))

    def to_torch(self, batch: TransitionBatch) -> TorchBatch:
        """Tensors sharing memory with the batch's arrays, and the normalised inputs."""
        obs = torch.from_numpy(batch.obs)
        next_obs = torch.from_numpy(batch.next_obs)
        goal = torch.from_numpy(batch.goal)
        goal_normalized = self._normalized_goal_torch(goal)  # shared by s and s'
        return TorchBatch(
            obs=obs, action=torch.from_numpy(batch.action), next_obs=next_obs, goal=goal,
            reward=torch.from_numpy(batch.reward),
            relabelled=torch.from_numpy(batch.relabelled),
            is_demo=torch.from_numpy(batch.is_demo),
            obs_goal=torch.cat([self._normalized_obs_torch(obs), goal_normalized], dim=-1),
            next_obs_goal=torch.cat([self._normalized_obs_torch(next_obs), goal_normalized],
                                    dim=-1),
            source=batch,
        )

    # ----- acting -------------------------------------------------------------------------
    def refresh_policy(self) -> None:
        """Copy the actor's weights into the numpy policy used for acting (done lazily by
        :meth:`act` after updates; call it after changing the actor's weights by hand)."""
        self._policy = self.actor.numpy_snapshot()
        self._policy_updates = self.updates

    def act(self, obs: np.ndarray, goal: np.ndarray, rng: np.random.Generator | None = None,
            explore: bool = False) -> np.ndarray:
        """Actions [n, A] for observations [n, O] and goals [n, G]; exploratory needs ``rng``."""
        if not explore:
            return self._greedy(obs, goal)
        if rng is None:
            raise ValueError("exploration needs an explicit numpy Generator")
        return self.explore(obs, goal, rng)[0]

    def explore(self, obs: np.ndarray, goal: np.ndarray,
                rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Exploratory actions [n, A] and which rows are uniform random actions [n]."""
        c = self.config
        return exploration_actions_and_sources(self._greedy(obs, goal), c.noise_std,
                                               c.random_action_probability,
                                               self.dims.max_action, rng)

    def _greedy(self, obs: np.ndarray, goal: np.ndarray) -> np.ndarray:
        if self._policy_updates != self.updates:
            self.refresh_policy()
        return self._policy(self.normalized_inputs(obs, goal)).astype(np.float32)

    # ----- learning -----------------------------------------------------------------------
    def train_step(self, batch: TransitionBatch, reward_hook: RewardHook | None = None,
                   actor_loss: ActorLoss | None = None,
                   target_max: float | None = None) -> dict[str, float]:
        """One critic and one actor Adam step on ``batch``; returns diagnostics.
        ``target_max`` bounds TD targets above where ``clip_positive_returns`` is off."""
        # The phases are what benchmark.measure.profile times (nothing is timed outside a profile).
        c = self.config
        with phase("ddpg.inputs"):
            t = self.to_torch(batch)
        with phase("ddpg.reward"):
            reward = t.reward if reward_hook is None else reward_hook(t)
        with torch.no_grad(), phase("ddpg.target"):
            next_action = self.actor_target(t.next_obs_goal)
            next_q = self.critic_target(t.next_obs_goal, next_action)
            target = td_target(reward, next_q, c.gamma, c.clip_return, c.clip_positive_returns,
                               target_max)
        with phase("ddpg.critic_forward"):
            q_data = self.critic(t.obs_goal, t.action)
            critic_loss = (q_data - target).square().mean()
        with phase("ddpg.actor_forward"):
            pi = self.actor(t.obs_goal)
            q_pi = self.critic(t.obs_goal, pi, frozen=True)
            inputs = ActorLossInputs(batch=t, pi=pi, q_pi=q_pi, q_data=q_data.detach(),
                                     max_action=self.dims.max_action, action_l2=c.action_l2)
            pi_loss, extra = (actor_loss or default_actor_loss)(inputs)
        with phase("ddpg.backward"):
            self.critic_optimizer.zero_grad(set_to_none=True)
            self.actor_optimizer.zero_grad(set_to_none=True)
            (critic_loss + pi_loss).backward()
        with phase("ddpg.optimizer"):
            self.critic_optimizer.step()
            self.actor_optimizer.step()
        self.updates += 1
        diagnostics = {"critic_loss": critic_loss, "actor_loss": pi_loss,
                       "q_mean": q_data.detach().mean(), "target_mean": target.mean(),
                       "reward_mean": reward.detach().mean(), **extra}
        return {name: float(value.detach()) for name, value in diagnostics.items()}

    def update_targets(self) -> None:
        """Polyak-average the target networks (baselines: once per cycle)."""
        with phase("ddpg.target_update"):
            soft_update(self.actor_target, self.actor, self.config.polyak)
            soft_update(self.critic_target, self.critic, self.config.polyak)

    # ----- checkpoints --------------------------------------------------------------------
    def state_dict(self) -> dict[str, object]:
        """Everything needed to resume or evaluate."""
        return {
            "actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
            "actor_target": self.actor_target.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
            "obs_normalizer": self.obs_normalizer.state_dict(),
            "goal_normalizer": self.goal_normalizer.state_dict(),
            "updates": self.updates,
        }

    def load_state_dict(self, state: dict[str, object]) -> None:
        """Restore :meth:`state_dict` output."""
        for name in ("actor", "critic", "actor_target", "critic_target", "actor_optimizer",
                     "critic_optimizer", "obs_normalizer", "goal_normalizer"):
            getattr(self, name).load_state_dict(state[name])
        self.updates = int(state["updates"])  # type: ignore[arg-type]
        self.refresh_policy()


class GreedyPolicy:
    """The agent's deterministic test policy on one Dict observation, exportable as a
    policy file (:mod:`benchmark.core.policy`, kind ``tanh-actor/numpy``)."""

    def __init__(self, agent: DDPGAgent) -> None:
        self.agent = agent

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return self.agent.act(obs["observation"][None], obs["desired_goal"][None])[0]

    def export(self) -> dict[str, object]:
        agent = self.agent
        return policy_payload(TANH_NUMPY, agent.actor, agent.config.hidden_sizes, agent.dims,
                              agent.obs_normalizer, agent.goal_normalizer,
                              agent.config.obs_clip)

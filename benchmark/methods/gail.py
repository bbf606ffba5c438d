"""GAIL: generative adversarial imitation learning (Ho & Ermon 2016), goal-conditioned.

The generator is PPO (Schulman et al. 2017) in the CleanRL layout (Huang et al. 2022):
config, networks, update, train loop, top to bottom.

- *Inputs.* Policy, value function and discriminator see the observation and
  the desired goal, ``[s_norm, g_norm]``, normalised by running statistics
  (clip 5) that start from the demonstrations and are then fed with every
  rollout (after its update, so a rollout's log-probabilities stay valid).
- *Rollouts.* ``num_envs`` envs are stepped in lock-step in this process, each
  for ``episodes_per_env`` whole episodes per rollout. Fetch episodes only
  truncate (50 steps): the last step of each episode is bootstrapped with
  ``V(s_T)`` of its real final state and is never terminal
  (:func:`benchmark.core.onpolicy.gae_advantages`).
- *Policy.* Gaussian with a state-dependent mean (an MLP) and a
  state-independent log-std (a learned vector, CleanRL's ``actor_logstd``).
  A sample is *clipped* to ``[-max_action, max_action]`` before the env (the
  clipping belongs to the env: log-probabilities are those of the unclipped
  sample, as CleanRL); the test-time action is the clipped mean.
- *Discriminator.* The shared ``D(s, a, g)`` (:mod:`benchmark.core.discriminator`)
  learns demonstration transitions (label 1) against transitions of the latest
  rollout (label 0), on the executed (clipped) actions; the generator's reward
  is ``r = -log(1 - D(s, a, g))`` (clipped above at ``max_imitation_reward``), then
  standardised per rollout. No task reward is used.
- *gail-her.* The same, except that the discriminator's demonstration rows are
  hindsight-relabelled copies ("future" goals achieved later in the same demo,
  as goal-conditioned GAIL, Ding et al. 2019): a failed demo still shows how to
  reach *some* goal.
- *Checkpoints.* With a ``checkpointer``, the whole state (networks, optimisers,
  normaliser, discriminator, random generators, evaluator, diagnostics so far,
  counters) is saved after each evaluation, and between rollouts when the
  checkpointer says time is due, and loaded on start, so a resumed run's records
  equal an uninterrupted run's. The envs need no saving: every episode is reset
  with its own seed, and a reset restores the whole simulation.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping
from typing import Any, Literal

import numpy as np
import torch
from torch import nn

from benchmark.common.seeding import numpy_generator, torch_generator, training_episode_seed
from benchmark.core.config import DiscriminatorConfig, config_to_dict, require
from benchmark.core.ddpg import EnvDims
from benchmark.core.discriminator import DiscriminatorTrainer, discriminator_inputs
from benchmark.core.evaluation import (
    EvaluationConfig,
    EvaluationRecord,
    Evaluator,
    MeanAccumulator,
    Recorder,
)
from benchmark.core.networks import MLP
from benchmark.core.normalizer import ObsGoalNormalizer
from benchmark.core.onpolicy import (
    gae_advantages,
    normalize_advantages,
    ppo_clipped_loss,
    value_loss,
)
from benchmark.core.policy import GAUSSIAN_MEAN, policy_payload
from benchmark.core.replay import EpisodeArrays, env_reward_function, sample_her_transitions
from benchmark.core.training import (
    Checkpointer,
    Demos,
    EnvFactory,
    Stateful,
    announce_resume,
    as_episode_arrays,
    checkpoint_due,
    episode_horizon,
)
from benchmark.methods.registry import register_method


# ----- config --------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class GAILConfig:
    """PPO generator and discriminator settings (CleanRL PPO defaults where not stated)."""

    hidden_sizes: tuple[int, ...] = (256, 256)
    """Widths of the hidden ReLU layers of the policy mean and of the value function (units)."""
    num_envs: int = 10
    """Envs stepped in lock-step in the training process."""
    episodes_per_env: int = 2
    """Whole episodes per env per rollout (rollout = num_envs * episodes_per_env * 50 steps)."""
    gamma: float = 0.99
    """Discount factor per env step."""
    gae_lambda: float = 0.95
    """GAE lambda (bias-variance trade-off of the advantage estimate)."""
    learning_rate: float = 3e-4
    """Adam learning rate of policy and value function (per minibatch step)."""
    adam_eps: float = 1e-5
    """Adam epsilon (CleanRL's 1e-5)."""
    update_epochs: int = 10
    """Passes over each rollout in the PPO update."""
    minibatch_size: int = 250
    """Transitions per PPO minibatch (the rollout is shuffled and cut into minibatches)."""
    clip_coef: float = 0.2
    """PPO ratio clipping epsilon: ratios outside [1 - eps, 1 + eps] get no gradient."""
    value_coef: float = 0.5
    """Weight of the value loss 0.5 * (V - R)^2 in the total loss."""
    entropy_coef: float = 0.0
    """Weight of the policy entropy bonus (nats) in the total loss."""
    max_grad_norm: float = 0.5
    """Global L2 norm to which the gradient of each minibatch step is clipped."""
    target_kl: float | None = 0.03
    """Trust-region guard: the update stops before any minibatch step at which the approximate
    KL from the rollout's policy already exceeds this (nats); None: never. Without it, PPO on
    Push took ever larger steps (approx KL 0.02 at 200k env steps, above 1 after 1M)."""
    initial_log_std: float = -0.5
    """Initial log-std of the Gaussian policy, per action component (log of action units)."""
    min_log_std: float = -2.0
    """Floor of the log-std (std 0.135 action units). Without it the std collapsed under 0.01
    on Push and every small change of the mean became a huge KL step."""
    anneal_lr: bool = False
    """Decay the learning rate linearly from ``learning_rate`` towards 0 over the budget
    (CleanRL's PPO default). Off: it makes a curve depend on its budget, and on Reach (seed 0,
    60k env steps) it halved the success at 48k (0.75 -> 0.5)."""
    norm_clip: float = 5.0
    """Normalised inputs are clipped to [-norm_clip, norm_clip] (units of std)."""
    norm_eps: float = 1e-2
    """Floor of the normaliser's std (input units)."""
    obs_clip: float = 200.0
    """Raw observations and goals are clipped to [-obs_clip, obs_clip] before normalising."""
    discriminator: DiscriminatorConfig = dataclasses.field(
        default_factory=lambda: DiscriminatorConfig(gradient_penalty_coef=1.0))
    """The discriminator D(s, a, g) and its optimiser (the module RAIL uses). The WGAN-GP
    coefficient is 1, not the shared default 10: on Reach (seeds 0-3, 60k env steps) the
    softer penalty let D resolve the last centimetres to the goal, and GAIL learned faster."""
    discriminator_updates_per_rollout: int = 10
    """Discriminator Adam steps after each rollout, before its rewards are computed."""
    max_imitation_reward: float = 10.0
    """r = -log(1 - D) is clipped to [0, this] (D -> 1 would make it unbounded)."""
    normalize_rewards: bool = True
    """Standardise each rollout's imitation rewards to zero mean and unit std (episodes have a
    fixed length, so a constant shift does not change which policy is best)."""
    demo_relabel_probability: float = 0.0
    """Fraction of D's demo rows given a hindsight goal achieved later in the demo (gail-her)."""
    feed_demos_to_normalizer: bool = True
    """Start the input statistics from the demonstrations' observations and goals."""
    torch_threads: int = 1
    """Intra-op threads for torch in the training process (1: one core per run)."""
    matmul_precision: Literal["ieee", "bf16"] = "ieee"
    """float32 matrix products on CPU (as DDPGConfig.matmul_precision); set process-wide."""

    def __post_init__(self) -> None:
        require(len(self.hidden_sizes) > 0 and all(w > 0 for w in self.hidden_sizes),
                 "hidden_sizes", f"need positive widths; got {self.hidden_sizes}")
        for name in ("num_envs", "episodes_per_env", "update_epochs", "minibatch_size",
                     "torch_threads"):
            require(getattr(self, name) >= 1, name, f"must be >= 1; got {getattr(self, name)}")
        for name in ("learning_rate", "adam_eps", "clip_coef", "max_grad_norm", "norm_clip",
                     "norm_eps", "obs_clip", "max_imitation_reward"):
            require(getattr(self, name) > 0, name, f"must be > 0; got {getattr(self, name)}")
        for name in ("value_coef", "entropy_coef", "discriminator_updates_per_rollout"):
            require(getattr(self, name) >= 0, name, f"must be >= 0; got {getattr(self, name)}")
        require(0.0 <= self.gamma < 1.0, "gamma", f"must be in [0, 1); got {self.gamma}")
        require(0.0 <= self.gae_lambda <= 1.0, "gae_lambda",
                 f"must be in [0, 1]; got {self.gae_lambda}")
        require(self.target_kl is None or self.target_kl > 0, "target_kl",
                 f"must be > 0 or None; got {self.target_kl}")
        require(self.min_log_std <= self.initial_log_std, "min_log_std",
                 f"must be <= initial_log_std ({self.initial_log_std}); got {self.min_log_std}")
        require(0.0 <= self.demo_relabel_probability <= 1.0, "demo_relabel_probability",
                 f"must be in [0, 1]; got {self.demo_relabel_probability}")
        require(self.matmul_precision in ("ieee", "bf16"), "matmul_precision",
                 f"must be 'ieee' or 'bf16'; got {self.matmul_precision!r}")


@dataclasses.dataclass(frozen=True)
class GAILHERConfig(GAILConfig):
    """GAIL with hindsight-relabelled demonstrations for the discriminator."""

    demo_relabel_probability: float = 0.8
    """Fraction of D's demo rows with a hindsight goal ("future", k = 4 as HER)."""


# ----- networks ------------------------------------------------------------------------------
class GaussianPolicy(nn.Module):
    """``N(mean(x), diag(exp(log_std)^2))``: MLP mean, state-independent learned log-std,
    used clamped to ``min_log_std`` (no gradient pushes it below the floor)."""

    def __init__(self, input_size: int, action_size: int, hidden_sizes: tuple[int, ...],
                 initial_log_std: float, generator: torch.Generator | None = None,
                 min_log_std: float = -math.inf) -> None:
        super().__init__()
        self.mean = MLP(input_size, hidden_sizes, action_size, generator)
        with torch.no_grad():  # near-zero initial means (CleanRL: last layer gain 0.01)
            self.mean.layers[-1].weight.mul_(0.01)
        self.log_std = nn.Parameter(torch.full((action_size,), float(initial_log_std)))
        self.min_log_std = float(min_log_std)

    def effective_log_std(self) -> torch.Tensor:
        """The log-std the distribution uses: the parameter, floored at ``min_log_std``."""
        return torch.clamp(self.log_std, min=self.min_log_std)

    def log_prob(self, inputs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Log-density of (unclipped) ``actions`` [B, A] under the policy at ``inputs``, [B]."""
        log_std = self.effective_log_std()
        z = (actions - self.mean(inputs)) * torch.exp(-log_std)
        return (-0.5 * z.square() - log_std).sum(-1) \
            - 0.5 * math.log(2.0 * math.pi) * actions.shape[-1]

    def entropy(self) -> torch.Tensor:
        """Entropy of the Gaussian (nats), the same in every state."""
        return (self.effective_log_std() + 0.5 * math.log(2.0 * math.pi * math.e)).sum()


class GaussianMeanPolicy:
    """The deterministic test policy: the Gaussian's mean, clipped to the action bound;
    exportable as a policy file (:mod:`benchmark.core.policy`, ``gaussian-mean/torch``)."""

    def __init__(self, policy: GaussianPolicy, normalizer: ObsGoalNormalizer, dims: EnvDims,
                 hidden_sizes: tuple[int, ...]) -> None:
        self.policy, self.normalizer, self.dims = policy, normalizer, dims
        self.hidden_sizes = hidden_sizes

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        x = self.normalizer.torch(obs["observation"][None], obs["desired_goal"][None])
        with torch.no_grad():
            mean = self.policy.mean(x)[0].numpy()
        bound = self.dims.max_action
        return np.clip(mean, -bound, bound).astype(np.float32)

    def export(self) -> dict[str, object]:
        n = self.normalizer
        return policy_payload(GAUSSIAN_MEAN, self.policy.mean, self.hidden_sizes,
                              self.dims, n.obs, n.goal, n.obs_clip)


class ValueFunction(nn.Module):
    """``V(s, g)`` on normalised inputs."""

    def __init__(self, input_size: int, hidden_sizes: tuple[int, ...],
                 generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.body = MLP(input_size, hidden_sizes, 1, generator)

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        """Values [B]."""
        return self.body(inputs).squeeze(-1)


# ----- rollouts ------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Rollout:
    """E = num_envs * episodes_per_env whole episodes of T steps."""

    episodes: EpisodeArrays
    """Raw observations, achieved and desired goals, and the executed (clipped) actions."""
    inputs: np.ndarray
    """Normalised ``[s_t, g]`` as the policy saw them, [E, T+1, O+G] (T+1: the final state)."""
    samples: np.ndarray
    """Unclipped Gaussian samples, [E, T, A] (what the log-probabilities are of)."""
    successes: np.ndarray
    """Success at the last step, [E]."""


def collect_rollout(envs: list, policy: GaussianPolicy, normalizer: ObsGoalNormalizer,
                    episodes_per_env: int, horizon: int, dims: EnvDims, run_seed: int,
                    first_episode: int, generator: torch.Generator) -> Rollout:
    """``episodes_per_env`` episodes per env, all envs in lock-step, one batched policy
    forward pass per step. Episode ``first_episode + k`` is reset with the k-th training
    seed of the run, so episodes do not depend on the number of envs."""
    n = len(envs)
    count = n * episodes_per_env
    observations = np.zeros((count, horizon + 1, dims.obs_size), np.float32)
    achieved = np.zeros((count, horizon + 1, dims.goal_size), np.float32)
    desired = np.zeros((count, horizon, dims.goal_size), np.float32)
    actions = np.zeros((count, horizon, dims.action_size), np.float32)
    samples = np.zeros((count, horizon, dims.action_size), np.float32)
    inputs = np.zeros((count, horizon + 1, dims.obs_size + dims.goal_size), np.float32)
    successes = np.zeros(count, dtype=bool)
    std = torch.exp(policy.effective_log_std().detach())
    for block in range(episodes_per_env):
        rows = slice(block * n, (block + 1) * n)
        obs_now = np.zeros((n, dims.obs_size))
        goal_now = np.zeros((n, dims.goal_size))
        achieved_now = np.zeros((n, dims.goal_size))
        for i, env in enumerate(envs):
            obs, _ = env.reset(seed=training_episode_seed(run_seed,
                                                          first_episode + block * n + i))
            obs_now[i], goal_now[i], achieved_now[i] = (obs["observation"],
                                                        obs["desired_goal"],
                                                        obs["achieved_goal"])
        for t in range(horizon + 1):
            x = normalizer(obs_now, goal_now)
            inputs[rows, t] = x
            observations[rows, t], achieved[rows, t] = obs_now, achieved_now
            if t == horizon:
                break
            with torch.no_grad():
                mean = policy.mean(torch.from_numpy(x))
                sample = mean + std * torch.randn(mean.shape, generator=generator)
            sample_np = sample.numpy()
            action = np.clip(sample_np, -dims.max_action, dims.max_action)
            samples[rows, t], actions[rows, t], desired[rows, t] = sample_np, action, goal_now
            for i, env in enumerate(envs):
                obs, _, terminated, truncated, info = env.step(action[i])
                if terminated or (truncated and t < horizon - 1):
                    raise RuntimeError("episode ended before its time limit; rollouts hold "
                                       "fixed-length episodes")
                obs_now[i], goal_now[i], achieved_now[i] = (obs["observation"],
                                                            obs["desired_goal"],
                                                            obs["achieved_goal"])
                successes[block * n + i] = info["is_success"]
    return Rollout(EpisodeArrays(observations, achieved, desired, actions), inputs, samples,
                   successes)


def rollout_advantages(rewards: np.ndarray, values: np.ndarray, gamma: float,
                       lam: float) -> tuple[np.ndarray, np.ndarray]:
    """GAE over whole truncated episodes: ``rewards`` [E, T], ``values`` [E, T+1] with
    ``V(s_T)`` of the final state last; returns advantages and returns, [E, T]. Each
    episode's last step ends its episode by truncation: bootstrapped, never terminal."""
    horizon = rewards.shape[1]
    episode_end = np.zeros((horizon, rewards.shape[0]), dtype=bool)
    episode_end[-1] = True
    advantages, returns = gae_advantages(rewards.T, values[:, :-1].T, values[:, 1:].T,
                                         np.zeros_like(episode_end), episode_end, gamma, lam)
    return advantages.T, returns.T


def generator_rewards(imitation: np.ndarray, config: GAILConfig
                      ) -> tuple[np.ndarray, np.ndarray]:
    """The discriminator's reward ``-log(1 - D)`` (>= 0) clipped above at
    ``max_imitation_reward``, and what the policy optimises: that, standardised over the
    rollout when ``normalize_rewards``."""
    clipped = np.minimum(imitation, config.max_imitation_reward)
    return clipped, standardize(clipped) if config.normalize_rewards else clipped


def standardize(values: np.ndarray, eps: float = 1e-8) -> np.ndarray:
    """``(x - mean) / (std + eps)`` over all entries."""
    return (values - values.mean()) / (values.std() + eps)


# ----- update --------------------------------------------------------------------------------
def ppo_update(policy: GaussianPolicy, value_function: ValueFunction,
               optimizer: torch.optim.Optimizer, inputs: torch.Tensor, samples: torch.Tensor,
               advantages: torch.Tensor, returns: torch.Tensor, config: GAILConfig,
               rng: np.random.Generator) -> list[dict[str, float]]:
    """``update_epochs`` shuffled passes of clipped-PPO minibatch steps over one rollout
    (flat rows); advantages normalised per minibatch (CleanRL). The update ends early, before
    the step, at the first minibatch whose approximate KL from the rollout's policy is above
    ``config.target_kl``. Diagnostics per step taken."""
    with torch.no_grad():
        old_log_prob = policy.log_prob(inputs, samples)
    parameters = [*policy.parameters(), *value_function.parameters()]
    rows = inputs.shape[0]
    logs: list[dict[str, float]] = []
    for _ in range(config.update_epochs):
        order = torch.from_numpy(rng.permutation(rows))
        for start in range(0, rows, config.minibatch_size):
            index = order[start:start + config.minibatch_size]
            log_prob = policy.log_prob(inputs[index], samples[index])
            policy_loss, extra = ppo_clipped_loss(log_prob, old_log_prob[index],
                                                  normalize_advantages(advantages[index]),
                                                  config.clip_coef)
            if config.target_kl is not None and float(extra["approx_kl"]) > config.target_kl:
                return logs
            v_loss = value_loss(value_function(inputs[index]), returns[index])
            entropy = policy.entropy()
            loss = policy_loss + config.value_coef * v_loss - config.entropy_coef * entropy
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            grad_norm = nn.utils.clip_grad_norm_(parameters, config.max_grad_norm)
            optimizer.step()
            logs.append({"policy_loss": float(policy_loss.detach()),
                         "value_loss": float(v_loss.detach()),
                         "entropy": float(entropy.detach()), "grad_norm": float(grad_norm),
                         **{name: float(value) for name, value in extra.items()}})
    return logs


def annealed_learning_rate(config: GAILConfig, env_steps: int, budget_env_steps: int) -> float:
    """The learning rate of the update after a rollout that starts at ``env_steps``: linear
    from ``learning_rate`` at 0 towards 0 at the budget (constant without ``anneal_lr``)."""
    if not config.anneal_lr or budget_env_steps <= 0:
        return config.learning_rate
    return config.learning_rate * max(1.0 - env_steps / budget_env_steps, 0.0)


def explained_variance(predicted: np.ndarray, target: np.ndarray) -> float:
    """``1 - Var(target - predicted) / Var(target)`` (nan if the target is constant)."""
    variance = float(np.var(target))
    return float("nan") if variance == 0 else 1.0 - float(np.var(target - predicted)) / variance


# ----- checkpoints ---------------------------------------------------------------------------
CHECKPOINT_SCHEMA_VERSION = 2
"""2: the diagnostics since the last evaluation are saved (a checkpoint may be taken
between evaluations)."""


def gather_state(counters: Mapping[str, int], modules: Mapping[str, Stateful],
                 torch_generators: Mapping[str, torch.Generator],
                 numpy_generators: Mapping[str, np.random.Generator]) -> dict[str, Any]:
    """Everything a run needs to continue exactly where it is (the envs need nothing: every
    episode is reset with its own seed, and a reset restores the whole simulation)."""
    return {"schema_version": CHECKPOINT_SCHEMA_VERSION, "counters": dict(counters),
            "modules": {name: module.state_dict() for name, module in modules.items()},
            "torch_generators": {name: generator.get_state()
                                 for name, generator in torch_generators.items()},
            "numpy_generators": {name: generator.bit_generator.state
                                 for name, generator in numpy_generators.items()}}


def restore_state(state: Mapping[str, Any], modules: Mapping[str, Stateful],
                  torch_generators: Mapping[str, torch.Generator],
                  numpy_generators: Mapping[str, np.random.Generator]) -> dict[str, int]:
    """Load :func:`gather_state` output into the run's objects; returns its counters."""
    if state.get("schema_version") != CHECKPOINT_SCHEMA_VERSION:
        raise ValueError(f"checkpoint schema_version {state.get('schema_version')!r}; this "
                         f"GAIL reads {CHECKPOINT_SCHEMA_VERSION}")
    for part, objects in (("modules", modules), ("torch_generators", torch_generators),
                          ("numpy_generators", numpy_generators)):
        if set(state[part]) != set(objects):
            raise ValueError(f"checkpoint holds {part} {sorted(state[part])}, this run has "
                             f"{sorted(objects)}")
    for name, module in modules.items():
        module.load_state_dict(state["modules"][name])
    for name, generator in torch_generators.items():
        generator.set_state(state["torch_generators"][name])
    for name, generator in numpy_generators.items():
        generator.bit_generator.state = state["numpy_generators"][name]
    return {name: int(value) for name, value in state["counters"].items()}


# ----- train loop ----------------------------------------------------------------------------
@register_method("gail")
class GAIL:
    """Goal-conditioned GAIL with a PPO generator (D's demo rows keep their own goals)."""

    name = "gail"
    config_type: type[GAILConfig] = GAILConfig
    uses_demos = True
    supports_checkpointing = True

    def search_space(self, trial: Any) -> dict[str, object]:
        """Optuna space (benchmark.tune): PPO's learning rate, ratio clip, epochs, minibatch,
        entropy bonus and initial action noise (log-std), D's learning rate and
        gradient-penalty weight and its updates per rollout; each range holds this method's
        reference value (CleanRL's PPO where not stated) with the reach of the DDPG-based
        methods' (learning rates x0.1 to x3, penalty /5 to x5)."""
        discriminator = dataclasses.replace(
            self.config_type().discriminator,
            lr=trial.suggest_float("discriminator.lr", 1e-4, 3e-3, log=True),
            gradient_penalty_coef=trial.suggest_float("discriminator.gradient_penalty_coef",
                                                      0.2, 5.0, log=True))
        return {
            "learning_rate": trial.suggest_float("learning_rate", 3e-5, 1e-3, log=True),
            "clip_coef": trial.suggest_float("clip_coef", 0.1, 0.3),
            "update_epochs": trial.suggest_categorical("update_epochs", [5, 10, 20]),
            "minibatch_size": trial.suggest_categorical("minibatch_size", [125, 250, 500]),
            "entropy_coef": trial.suggest_float("entropy_coef", 0.0, 0.01),
            "initial_log_std": trial.suggest_float("initial_log_std", -1.5, 0.0),
            "discriminator_updates_per_rollout": trial.suggest_categorical(
                "discriminator_updates_per_rollout", [5, 10, 20]),
            # The whole table, with this method's own D defaults.
            "discriminator": config_to_dict(discriminator),
        }

    def train(self, env_factory: EnvFactory, demos: Demos | None, budget_env_steps: int,
              seed: int, config: GAILConfig | None = None, *,
              evaluation: EvaluationConfig | None = None,
              recorder: Recorder | None = None,
              checkpointer: Checkpointer | None = None) -> list[EvaluationRecord]:
        """Train for ``budget_env_steps`` env steps (rounded up to whole rollouts); resume
        from ``checkpointer``'s state if it has one, and save there after each evaluation
        (and between rollouts when it says time is due)."""
        config = config or self.config_type()
        if demos is None:
            raise ValueError("GAIL needs demonstrations")
        if budget_env_steps < 0:
            raise ValueError(f"budget_env_steps must be >= 0; got {budget_env_steps}")
        torch.set_num_threads(config.torch_threads)
        torch.backends.mkldnn.matmul.fp32_precision = config.matmul_precision
        start_time = time.perf_counter()
        demo_episodes = as_episode_arrays(demos)
        envs = [env_factory() for _ in range(config.num_envs)]
        eval_env = env_factory()
        dims = EnvDims.from_env(envs[0])
        horizon = episode_horizon(envs[0])
        reward_function = env_reward_function(envs[0])
        sampling_generator = torch_generator(seed, "exploration")
        replay_rng = numpy_generator(seed, "replay")
        init_generator = torch_generator(seed, "network_init")

        input_size = dims.obs_size + dims.goal_size
        normalizer = ObsGoalNormalizer(dims.obs_size, dims.goal_size, config.norm_eps,
                                       config.norm_clip, config.obs_clip)
        if config.feed_demos_to_normalizer:
            normalizer.update(demo_episodes.observations[:, :-1], demo_episodes.desired_goals)
        policy = GaussianPolicy(input_size, dims.action_size, config.hidden_sizes,
                                config.initial_log_std, init_generator, config.min_log_std)
        value_function = ValueFunction(input_size, config.hidden_sizes, init_generator)
        optimizer = torch.optim.Adam([*policy.parameters(), *value_function.parameters()],
                                     lr=config.learning_rate, eps=config.adam_eps)
        trainer = DiscriminatorTrainer(input_size + dims.action_size, config.discriminator,
                                       torch_generator(seed, "method"))

        def d_inputs(obs: np.ndarray, goal: np.ndarray, action: np.ndarray) -> torch.Tensor:
            return discriminator_inputs(normalizer.torch(obs, goal), torch.from_numpy(action),
                                        dims.max_action)

        test_policy = GaussianMeanPolicy(policy, normalizer, dims, config.hidden_sizes)

        evaluator = Evaluator(eval_env, seed, evaluation or EvaluationConfig(), recorder,
                              start_time, budget_env_steps)
        diagnostics = MeanAccumulator()
        env_steps = episodes = updates = 0
        modules = {"policy": policy, "value_function": value_function, "optimizer": optimizer,
                   "normalizer": normalizer, "discriminator": trainer, "evaluator": evaluator,
                   "diagnostics": diagnostics}
        torch_generators = {"exploration": sampling_generator, "network_init": init_generator,
                            "method": trainer.generator}
        numpy_generators = {"replay": replay_rng}
        state = checkpointer.load() if checkpointer is not None else None
        if state is not None:
            counters = restore_state(state, modules, torch_generators, numpy_generators)
            env_steps, episodes, updates = (counters["env_steps"], counters["episodes"],
                                            counters["updates"])
            announce_resume(recorder, env_steps, time.perf_counter() - evaluator.start_time)

        def save() -> None:
            # Between rollouts: nothing else is in flight (the diagnostics so far are
            # saved too), so a run resumed from here continues exactly as this one does.
            if checkpointer is not None:
                checkpointer.save(gather_state(
                    {"env_steps": env_steps, "episodes": episodes, "updates": updates},
                    modules, torch_generators, numpy_generators))

        def evaluate() -> None:
            means = diagnostics.pop_means()
            means.update({"updates": float(updates), "collected_episodes": float(episodes)})
            evaluator.evaluate(env_steps, test_policy, means)
            save()

        if evaluator.due(env_steps):
            evaluate()
        while env_steps < budget_env_steps and not evaluator.stop_requested:
            learning_rate = annealed_learning_rate(config, env_steps, budget_env_steps)
            for group in optimizer.param_groups:
                group["lr"] = learning_rate
            rollout = collect_rollout(envs, policy, normalizer, config.episodes_per_env,
                                      horizon, dims, seed, episodes, sampling_generator)
            count = rollout.episodes.n_episodes
            episodes += count
            env_steps += count * horizon
            flat_obs = rollout.episodes.observations[:, :-1].reshape(count * horizon, -1)
            flat_goal = rollout.episodes.desired_goals.reshape(count * horizon, -1)
            flat_action = rollout.episodes.actions.reshape(count * horizon, -1)

            # Discriminator: demonstrations (label 1) against this rollout (label 0).
            for _ in range(config.discriminator_updates_per_rollout):
                expert = sample_her_transitions(demo_episodes, config.discriminator.batch_size,
                                                config.demo_relabel_probability,
                                                reward_function, replay_rng)
                agent = replay_rng.integers(0, count * horizon,
                                            size=config.discriminator.batch_size)
                diagnostics.add(trainer.train_step(
                    d_inputs(expert.obs, expert.goal, expert.action),
                    d_inputs(flat_obs[agent], flat_goal[agent], flat_action[agent])))

            # Generator reward and GAE (values of the inputs the policy saw).
            imitation, rewards = generator_rewards(
                trainer.reward(d_inputs(flat_obs, flat_goal, flat_action)).numpy(), config)
            inputs = torch.from_numpy(rollout.inputs)
            with torch.no_grad():
                values = value_function(inputs).numpy()
            advantages, returns = rollout_advantages(rewards.reshape(count, horizon),
                                                     values, config.gamma, config.gae_lambda)

            logs = ppo_update(policy, value_function, optimizer,
                              inputs[:, :-1].reshape(count * horizon, -1),
                              torch.from_numpy(rollout.samples.reshape(count * horizon, -1)),
                              torch.from_numpy(advantages.reshape(-1).astype(np.float32)),
                              torch.from_numpy(returns.reshape(-1).astype(np.float32)),
                              config, replay_rng)
            updates += len(logs)
            for log in logs:
                diagnostics.add(log)
            full_update = config.update_epochs * -(-count * horizon // config.minibatch_size)
            diagnostics.add({
                "update_fraction": len(logs) / full_update,
                "learning_rate": learning_rate,
                "train_success_rate": float(rollout.successes.mean()),
                "imitation_reward_mean": float(imitation.mean()),
                "explained_variance": explained_variance(values[:, :-1].reshape(-1),
                                                         returns.reshape(-1)),
                "log_std_mean": float(policy.effective_log_std().detach().mean()),
            })
            # After the update: the rollout's log-probabilities were of these statistics.
            normalizer.update(rollout.episodes.observations[:, :-1],
                              rollout.episodes.desired_goals)
            if evaluator.due(env_steps):
                evaluate()
            elif env_steps < budget_env_steps and checkpoint_due(checkpointer):
                save()
        if not evaluator.records or evaluator.records[-1].env_steps != env_steps:
            evaluate()
        for env in [*envs, eval_env]:
            env.close()
        return list(evaluator.records)


@register_method("gail-her")
class GAILHER(GAIL):
    """GAIL with hindsight-relabelled demonstrations for the discriminator."""

    name = "gail-her"
    config_type = GAILHERConfig


__all__ = ["GAIL", "GAILHER", "GAILConfig", "GAILHERConfig", "GaussianPolicy",
           "ValueFunction", "annealed_learning_rate", "collect_rollout", "ppo_update",
           "rollout_advantages"]

"""RAIL: robust adversarial imitation learning (Zuo et al. 2020) and its ablations.

**Reconstruction.** The paper's full text is not available to us; this is our
reading of its abstract (docs/design.md section 4) on the shared DDPG + HER core.

- *Off-policy AIL.* A discriminator D(s, a, g) learns to tell demonstration
  transitions (label 1) from the agent's replayed transitions (label 0):
  BCE plus a gradient penalty (``benchmark.core.discriminator``). The critic
  is trained on the imitation reward ``r_D = -log(1 - D)`` of replayed
  transitions, so the policy is pulled towards demonstrated behaviour.
- *VR, variable reward in hindsight.* Every replayed transition, with its
  hindsight goal g' where relabelled, gets ``r = r_task(ag', g') + w * r_D(s, a, g')``:
  the sparse task reward keeps the agent's own objective in view, and the
  weight ``w`` falls as the agent's own success rises
  (:func:`variable_reward_weight`), so a sub-optimal demonstrator stops
  binding the agent once it does better. Without VR: ``r = w_fixed * r_D``
  (imitation reward only, fixed weight).
- *HC, hindsight copy of demonstrations.* Each demonstration is used in two
  forms: hindsight-relabelled copies (goals replaced by goals the demo itself
  achieved later) train the discriminator, so a failed demo still shows how
  to reach *some* goal; the original demos are copied into the policy's
  replay (appended to every critic batch with their own goals) so the critic
  learns from them directly. Without HC: the demos are used once, by the
  discriminator only, with their original goals.

The ablations flip the two switches (``variable_reward``, ``hindsight_copy``):
``rail``, ``rail-no-vr``, ``rail-no-hc``, ``rail-no-vr-no-hc``. "No VR" removes the task
reward *and* the schedule at once, so two controls isolate the parts, each one switch away
from ``rail``:

- ``rail-fixed-w`` (``weight_schedule = False``): ``r = r_task + w_fixed * r_D``, the task
  reward kept, the schedule off;
- ``rail-no-disc`` (``adversarial = False``): no discriminator at all (w = 0):
  ``r = r_task``, HER plus the HC demo copies in the critic's batches. If it matches
  ``rail``, the gain comes from replaying demonstrations, not from adversarial imitation.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, ClassVar, Literal

import numpy as np
import torch

from benchmark.core.config import DDPGConfig, DiscriminatorConfig, config_to_dict, require
from benchmark.core.ddpg import DDPGAgent, TorchBatch
from benchmark.core.discriminator import DiscriminatorTrainer, discriminator_inputs
from benchmark.core.evaluation import EvaluationConfig, EvaluationRecord, Recorder
from benchmark.core.replay import EpisodeReplayBuffer, TransitionBatch
from benchmark.core.training import (
    Checkpointer,
    Demos,
    EnvFactory,
    OffPolicyRun,
    as_episode_arrays,
)
from benchmark.methods.registry import register_method

if TYPE_CHECKING:  # optuna is the optional "tune" extra; a trial is only passed in
    import optuna


# ----- config --------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class RAILConfig(DDPGConfig):
    """DDPG + HER defaults plus RAIL's discriminator, VR and HC settings."""

    variable_reward: bool = True
    """VR switch: r = r_task + w * r_D with a success-driven w (False: r = w_fixed * r_D)."""
    weight_schedule: bool = True
    """With VR: w follows the success-driven schedule (False: w = fixed_imitation_weight, the
    ``rail-fixed-w`` control). Without VR the weight is fixed anyway."""
    adversarial: bool = True
    """Train D and add w * r_D to the reward (False: no discriminator, w = 0, r = r_task:
    the ``rail-no-disc`` control; needs VR on, or the reward would be 0)."""
    hindsight_copy: bool = True
    """HC switch: relabelled demo copies train D, original demos join the critic's batches
    (False: demos train D once, with their original goals, and never reach the critic)."""
    discriminator: DiscriminatorConfig = dataclasses.field(default_factory=DiscriminatorConfig)
    """The discriminator D(s, a, g) and its optimiser."""
    discriminator_updates_per_cycle: int = 10
    """Discriminator Adam steps per cycle (after the cycle's episodes, before the critic's)."""
    imitation_weight_max: float = 1.0
    """VR weight w while the agent never succeeds (reward units per unit of r_D)."""
    imitation_weight_min: float = 0.1
    """VR weight w once the agent always succeeds."""
    fixed_imitation_weight: float = 1.0
    """Weight of r_D when VR is off."""
    success_smoothing: float = 0.9
    """EMA factor per cycle of the agent's training success rate that drives w."""
    max_imitation_reward: float = 4.0
    """r_D is clipped to [0, this] (D -> 1 would make it unbounded)."""
    demo_batch_size: int = 128
    """HC: original demo transitions appended to each 256-row agent batch of the critic."""
    discriminator_demo_relabel_probability: float = 1.0
    """HC: fraction of D's demo rows given a hindsight goal achieved later in the demo."""
    clip_positive_returns: bool = False
    """r_D >= 0, so TD targets may be positive (only the -1/(1-gamma) floor is kept)."""
    discriminator_agent_actions: Literal["all", "policy"] = "all"
    """Which of the agent's replayed transitions D sees as its agent rows: 'all', or
    'policy': only those whose action came from the policy (with its Gaussian noise), not
    exploration's uniform random actions (a diagnosis of what D separates)."""
    bound_positive_returns: bool = False
    """Clip TD targets above at the largest return the reward allows,
    ``w * max_imitation_reward / (1 - gamma)`` (False: unbounded above)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        require(self.discriminator_updates_per_cycle >= 0, "discriminator_updates_per_cycle",
                 f"must be >= 0; got {self.discriminator_updates_per_cycle}")
        require(0.0 <= self.imitation_weight_min <= self.imitation_weight_max,
                 "imitation_weight_min", "need 0 <= imitation_weight_min <= "
                 f"imitation_weight_max; got {self.imitation_weight_min}, "
                 f"{self.imitation_weight_max}")
        require(self.fixed_imitation_weight >= 0, "fixed_imitation_weight",
                 f"must be >= 0; got {self.fixed_imitation_weight}")
        require(0.0 <= self.success_smoothing < 1.0, "success_smoothing",
                 f"must be in [0, 1); got {self.success_smoothing}")
        require(self.max_imitation_reward > 0, "max_imitation_reward",
                 f"must be > 0; got {self.max_imitation_reward}")
        require(self.demo_batch_size >= 1, "demo_batch_size",
                 f"must be >= 1; got {self.demo_batch_size}")
        require(self.adversarial or self.variable_reward, "adversarial",
                 "adversarial = false needs variable_reward = true (the task reward is then "
                 "the whole reward; without it the reward would be 0)")
        require(self.discriminator_agent_actions in ("all", "policy"),
                 "discriminator_agent_actions",
                 f"must be 'all' or 'policy'; got {self.discriminator_agent_actions!r}")
        require(self.discriminator_agent_actions == "all" or self.random_action_probability < 1,
                 "discriminator_agent_actions",
                 "'policy' needs random_action_probability < 1 (no policy actions otherwise)")
        require(0.0 <= self.discriminator_demo_relabel_probability <= 1.0,
                 "discriminator_demo_relabel_probability",
                 f"must be in [0, 1]; got {self.discriminator_demo_relabel_probability}")


# ----- tuning (benchmark.tune) ---------------------------------------------------------------
def search_space(trial: optuna.Trial, *, variable_reward: bool = True,
                 hindsight_copy: bool = True, weight_schedule: bool = True,
                 adversarial: bool = True) -> dict[str, object]:
    """Config overrides of one Optuna trial: the DDPG core as every DDPG-based method
    (``ddpg_her.search_space_core``), D's learning rate and gradient-penalty weight, and
    what RAIL adds: the weight of r_D (VR with its schedule: the schedule's two ends,
    ``imitation_weight_min <= 0.3 <= imitation_weight_max`` so every draw is valid;
    otherwise the fixed weight) and, with HC, the original demo rows per critic batch. A
    variant searches only the fields its switches leave in use (no D: no discriminator or
    weight fields)."""
    from benchmark.methods.ddpg_her import search_space_core

    overrides: dict[str, object] = search_space_core(trial)
    if adversarial:
        discriminator = dataclasses.replace(
            RAILConfig().discriminator,
            lr=trial.suggest_float("discriminator.lr", 1e-4, 3e-3, log=True),
            gradient_penalty_coef=trial.suggest_float("discriminator.gradient_penalty_coef",
                                                      2.0, 50.0, log=True))
        # The whole table: RunSpec merges overrides one top-level field at a time.
        overrides["discriminator"] = config_to_dict(discriminator)
        if variable_reward and weight_schedule:
            overrides["imitation_weight_max"] = trial.suggest_float("imitation_weight_max",
                                                                    0.3, 3.0, log=True)
            overrides["imitation_weight_min"] = trial.suggest_float("imitation_weight_min",
                                                                    0.0, 0.3)
        else:
            overrides["fixed_imitation_weight"] = trial.suggest_float(
                "fixed_imitation_weight", 0.1, 3.0, log=True)
    if hindsight_copy:
        overrides["demo_batch_size"] = trial.suggest_categorical("demo_batch_size",
                                                                 [32, 64, 128, 256])
    return overrides


# ----- pure pieces ---------------------------------------------------------------------------
def variable_reward_weight(success_rate: float, weight_max: float, weight_min: float) -> float:
    """VR weight: ``w_max`` at success 0, falling linearly to ``w_min`` at success 1."""
    success = min(1.0, max(0.0, success_rate))
    return weight_min + (weight_max - weight_min) * (1.0 - success)


def smoothed_success(previous: float, latest: float, smoothing: float) -> float:
    """One EMA step of the training success rate."""
    return smoothing * previous + (1.0 - smoothing) * latest


def combined_reward(task_reward: torch.Tensor, imitation_reward: torch.Tensor,
                    weight: float, variable_reward: bool) -> torch.Tensor:
    """VR on: ``r_task + w * r_D``; off: ``w * r_D`` (imitation only)."""
    if variable_reward:
        return task_reward + weight * imitation_reward
    return weight * imitation_reward


def scheduled_weight(config: RAILConfig) -> bool:
    """Whether w follows the success-driven schedule (VR and its schedule on, and a D)."""
    return config.adversarial and config.variable_reward and config.weight_schedule


def initial_imitation_weight(config: RAILConfig) -> float:
    """w before any episode: 0 without a discriminator, ``w_max`` under the schedule, else
    the fixed weight."""
    if not config.adversarial:
        return 0.0
    return config.imitation_weight_max if scheduled_weight(config) \
        else config.fixed_imitation_weight


def return_upper_bound(weight: float, config: RAILConfig) -> float:
    """The largest discounted return the reward allows at weight w: the task reward is at
    most 0 and r_D at most ``max_imitation_reward``, so ``w * max_r_D / (1 - gamma)``."""
    return weight * config.max_imitation_reward / (1.0 - config.gamma)


def discriminator_demo_relabel_probability(config: RAILConfig) -> float:
    """Share of D's demo rows with hindsight goals: HC's copies, or 0 without HC."""
    return config.discriminator_demo_relabel_probability if config.hindsight_copy else 0.0


def discriminator_demo_batch(demo_buffer: EpisodeReplayBuffer, config: RAILConfig,
                             rng: np.random.Generator) -> TransitionBatch:
    """The demonstration side of a D update: hindsight copies with HC, originals without."""
    return demo_buffer.sample(config.discriminator.batch_size, rng,
                              relabel_probability=discriminator_demo_relabel_probability(config))


def discriminator_agent_batch(agent_buffer: EpisodeReplayBuffer, config: RAILConfig,
                              rng: np.random.Generator) -> TransitionBatch:
    """The agent side of a D update: ``discriminator.batch_size`` replayed rows; with
    ``discriminator_agent_actions = 'policy'`` only rows whose action was the policy's
    (batches are drawn until enough such rows are found, then cut to size)."""
    size = config.discriminator.batch_size
    if config.discriminator_agent_actions == "all":
        return agent_buffer.sample(size, rng)
    kept: list[TransitionBatch] = []
    found = 0
    for _ in range(64):
        batch = agent_buffer.sample(size, rng)
        policy_rows = batch.rows(~batch.random_action)
        kept.append(policy_rows)
        found += len(policy_rows)
        if found >= size:
            return TransitionBatch.concatenate(kept).rows(np.arange(size))
    raise RuntimeError("discriminator_agent_actions = 'policy': the agent's replay holds "
                       "too few policy actions (random_action_probability near 1?)")


def critic_batch(agent_batch: TransitionBatch, demo_buffer: EpisodeReplayBuffer,
                 config: RAILConfig, rng: np.random.Generator) -> TransitionBatch:
    """The critic's batch: the agent's HER batch, plus (HC) original demo transitions."""
    if not config.hindsight_copy:
        return agent_batch
    originals = demo_buffer.sample(config.demo_batch_size, rng, relabel_probability=0.0)
    return TransitionBatch.concatenate([agent_batch, originals])


class VariableRewardSchedule:
    """The weight w of r_D, driven by the smoothed success of the agent's own episodes."""

    def __init__(self, config: RAILConfig) -> None:
        self.config = config
        self.smoothed_success = 0.0
        self.weight = initial_imitation_weight(config)

    def update(self, train_success_rate: float) -> float:
        """Fold in one cycle's success rate; the new weight (fixed unless scheduled)."""
        c = self.config
        self.smoothed_success = smoothed_success(self.smoothed_success, train_success_rate,
                                                 c.success_smoothing)
        if scheduled_weight(c):
            self.weight = variable_reward_weight(self.smoothed_success, c.imitation_weight_max,
                                                 c.imitation_weight_min)
        return self.weight

    def state_dict(self) -> dict[str, float]:
        return {"smoothed_success": self.smoothed_success, "weight": self.weight}

    def load_state_dict(self, state: dict[str, float]) -> None:
        self.smoothed_success = float(state["smoothed_success"])
        self.weight = float(state["weight"])


def source_split_outputs(probabilities: np.ndarray, batch: TransitionBatch,
                         prefix: str) -> dict[str, float]:
    """D's mean output on a batch's rows split by goal source (``_relabelled``: hindsight
    goals, ``_original_goal``) and, for agent rows, by action source (``_random_action``:
    exploration's uniform random actions, ``_policy_action``: the policy's, with its
    Gaussian noise). A subset without rows gives no entry. These show whether D tells
    demonstrations from agent rows by how goals were drawn or by exploration noise rather
    than by behaviour."""
    splits = {"relabelled": batch.relabelled, "original_goal": ~batch.relabelled}
    if not batch.is_demo.all():
        splits.update(random_action=batch.random_action, policy_action=~batch.random_action)
    return {f"{prefix}_{name}": float(probabilities[mask].mean())
            for name, mask in splits.items() if mask.any()}


# ----- update step ---------------------------------------------------------------------------
def discriminator_batch_inputs(agent: DDPGAgent, batch: TransitionBatch) -> torch.Tensor:
    """D's input rows ``[s_norm, g_norm, a / max_action]`` of a sampled batch, normalised
    with the agent's input statistics."""
    obs_goal = agent.normalized_inputs_torch(torch.from_numpy(batch.obs),
                                             torch.from_numpy(batch.goal))
    return discriminator_inputs(obs_goal, torch.from_numpy(batch.action), agent.dims.max_action)


class RAILLearner:
    """RAIL's two updates on an agent, its replay and the demo replay: the discriminator
    step, and the critic/actor step on the reward with the schedule's current weight. The
    train loop calls them; the training benchmarks time them as they are."""

    def __init__(self, agent: DDPGAgent, trainer: DiscriminatorTrainer,
                 schedule: VariableRewardSchedule, agent_buffer: EpisodeReplayBuffer,
                 demo_buffer: EpisodeReplayBuffer, config: RAILConfig,
                 rng: np.random.Generator) -> None:
        self.agent = agent
        self.trainer = trainer
        self.schedule = schedule
        self.agent_buffer = agent_buffer
        self.demo_buffer = demo_buffer
        self.config = config
        self.rng = rng

    def reward_hook(self, batch: TorchBatch) -> torch.Tensor:
        """The critic's reward of a batch (``DDPGAgent.train_step``'s ``reward_hook``)."""
        if not self.config.adversarial:
            self._imitation_reward_mean = torch.zeros(())
            return batch.reward
        inputs = discriminator_inputs(batch.obs_goal, batch.action, self.agent.dims.max_action)
        imitation = self.trainer.reward(inputs).clamp(max=self.config.max_imitation_reward)
        self._imitation_reward_mean = imitation.mean()
        return combined_reward(batch.reward, imitation, self.schedule.weight,
                               self.config.variable_reward)

    def discriminator_step(self) -> dict[str, float]:
        """One D update: demonstration rows (hindsight copies with HC) against agent rows;
        its diagnostics add D's mean output on the rows of each goal and action source."""
        expert = discriminator_demo_batch(self.demo_buffer, self.config, self.rng)
        agent = discriminator_agent_batch(self.agent_buffer, self.config, self.rng)
        expert_inputs = discriminator_batch_inputs(self.agent, expert)
        agent_inputs = discriminator_batch_inputs(self.agent, agent)
        diagnostics = self.trainer.train_step(expert_inputs, agent_inputs)
        diagnostics.update(source_split_outputs(
            self.trainer.discriminator.probability(expert_inputs).numpy(), expert, "d_expert"))
        diagnostics.update(source_split_outputs(
            self.trainer.discriminator.probability(agent_inputs).numpy(), agent, "d_agent"))
        return diagnostics

    def critic_step(self) -> dict[str, float]:
        """One critic and actor update on the agent's batch (plus original demos with HC)."""
        c = self.config
        batch = critic_batch(self.agent_buffer.sample(c.batch_size, self.rng),
                             self.demo_buffer, c, self.rng)
        bound = return_upper_bound(self.schedule.weight, c)
        diagnostics = self.agent.train_step(
            batch, reward_hook=self.reward_hook,
            target_max=bound if c.bound_positive_returns else None)
        diagnostics["imitation_reward_mean"] = float(self._imitation_reward_mean)
        diagnostics["q_upper_bound"] = bound
        return diagnostics


# ----- method --------------------------------------------------------------------------------
class RAIL:
    """Off-policy AIL with the VR and HC switches of :class:`RAILConfig`."""

    config_type = RAILConfig
    uses_demos = True
    supports_checkpointing = True
    default_switches: ClassVar[dict[str, bool]] = {
        "variable_reward": True, "hindsight_copy": True, "weight_schedule": True,
        "adversarial": True}

    def default_config(self) -> RAILConfig:
        """The reference configuration with this registered name's switches."""
        return self.config_type()

    def search_space(self, trial: optuna.Trial) -> dict[str, object]:
        """The module's :func:`search_space` for this registered name's switches."""
        return search_space(trial, **self.default_switches)  # the module-level function

    def train(self, env_factory: EnvFactory, demos: Demos | None, budget_env_steps: int,
              seed: int, config: RAILConfig | None = None, *,
              evaluation: EvaluationConfig | None = None,
              recorder: Recorder | None = None,
              checkpointer: Checkpointer | None = None) -> list[EvaluationRecord]:
        """Train for ``budget_env_steps`` env steps (rounded up to whole cycles)."""
        config = config or self.default_config()
        for switch, value in self.default_switches.items():
            if getattr(config, switch) != value:
                raise ValueError(f"config field {switch!r} is {getattr(config, switch)} but "
                                 f"method {getattr(self, 'name', 'rail')!r} fixes it to {value}")
        if demos is None:
            raise ValueError("RAIL needs demonstrations")
        demo_episodes = as_episode_arrays(demos)
        run = OffPolicyRun(env_factory, budget_env_steps, seed, config, evaluation, recorder,
                           checkpointer)
        demo_buffer: EpisodeReplayBuffer = run.make_buffer(demo_episodes.n_episodes)
        demo_buffer.store(demo_episodes, is_demo=True, permanent=True)
        run.feed_normalizers(demo_episodes, demo_buffer.n_transitions)
        trainer = DiscriminatorTrainer(
            run.dims.obs_size + run.dims.goal_size + run.dims.action_size,
            config.discriminator, run.method_torch_generator,
        )
        schedule = VariableRewardSchedule(config)
        if config.adversarial:  # rail-no-disc has no discriminator to train or checkpoint
            run.register_state("discriminator", trainer)
        run.register_state("variable_reward_schedule", schedule)
        discriminator_updates = config.discriminator_updates_per_cycle if config.adversarial \
            else 0
        learner = RAILLearner(run.agent, trainer, schedule, run.buffer, demo_buffer, config,
                              run.replay_rng)

        run.start()
        while not run.done:
            run.collect_episodes()
            weight = schedule.update(run.last_train_success_rate)
            run.log({"imitation_weight": weight,
                     "smoothed_train_success": schedule.smoothed_success})
            for _ in range(discriminator_updates):
                run.log(learner.discriminator_step())
            for _ in range(config.updates_per_cycle):
                run.log(learner.critic_step())
            run.agent.update_targets()
            run.evaluate_if_due()
        return run.finish()


@dataclasses.dataclass(frozen=True)
class RAILNoVRConfig(RAILConfig):
    """RAIL without VR: imitation reward only, fixed weight."""

    variable_reward: bool = False


@dataclasses.dataclass(frozen=True)
class RAILNoHCConfig(RAILConfig):
    """RAIL without HC: demos train D once, with their original goals."""

    hindsight_copy: bool = False


@dataclasses.dataclass(frozen=True)
class RAILNoVRNoHCConfig(RAILConfig):
    """Plain off-policy AIL: neither VR nor HC."""

    variable_reward: bool = False
    hindsight_copy: bool = False


@dataclasses.dataclass(frozen=True)
class RAILFixedWConfig(RAILConfig):
    """Control: task reward kept, the weight schedule off (r = r_task + w_fixed * r_D)."""

    weight_schedule: bool = False


@dataclasses.dataclass(frozen=True)
class RAILNoDiscConfig(RAILConfig):
    """Control: no discriminator (w = 0): HER and the HC demo copies only."""

    adversarial: bool = False


SWITCHES = ("variable_reward", "hindsight_copy", "weight_schedule", "adversarial")
"""The config fields a registered RAIL variant fixes."""
PARTS = ("task reward", "weight schedule", "discriminator", "hindsight copy")
"""RAIL's parts, by their effect on training (what a variant keeps or removes)."""


def parts_kept(config: RAILConfig) -> frozenset[str]:
    """The :data:`PARTS` a config trains with. The switches interact: without VR there is
    no task reward and no schedule (w is fixed); without the discriminator there is no
    weight to schedule. Two variants whose parts differ in one isolate that part."""
    kept = {
        "task reward": config.variable_reward,
        "weight schedule": (config.variable_reward and config.weight_schedule
                            and config.adversarial),
        "discriminator": config.adversarial,
        "hindsight copy": config.hindsight_copy,
    }
    return frozenset(part for part in PARTS if kept[part])


def _variant(name: str, config_type: type[RAILConfig]) -> type[RAIL]:
    defaults = config_type()
    switches = {switch: getattr(defaults, switch) for switch in SWITCHES}
    off = [switch for switch, value in switches.items() if not value]
    cls = type(f"RAIL_{name.replace('-', '_')}", (RAIL,), {
        "config_type": config_type, "default_switches": switches,
        "__doc__": "RAIL with " + (", ".join(f"{switch} off" for switch in off) or
                                   "every switch on") + ".",
    })
    return register_method(name)(cls)


RAILFull = _variant("rail", RAILConfig)
RAILNoVR = _variant("rail-no-vr", RAILNoVRConfig)
RAILNoHC = _variant("rail-no-hc", RAILNoHCConfig)
RAILNoVRNoHC = _variant("rail-no-vr-no-hc", RAILNoVRNoHCConfig)
RAILFixedW = _variant("rail-fixed-w", RAILFixedWConfig)
RAILNoDisc = _variant("rail-no-disc", RAILNoDiscConfig)

__all__ = ["PARTS", "RAIL", "RAILConfig", "RAILLearner", "combined_reward", "parts_kept",
           "smoothed_success", "variable_reward_weight"]

"""The plumbing every goal-conditioned off-policy method shares.

:class:`OffPolicyRun` owns one run's envs, seeds, DDPG agent, replay and
evaluator; a method's ``train`` reads as the loop of baselines HER::

    run = OffPolicyRun(env_factory, budget_env_steps, seed, config, evaluation, recorder,
                       checkpointer)
    run.start()                                # resume from the checkpoint, if any; evaluate
    while not run.done:
        run.collect_episodes()                 # 2 exploratory episodes, stored, normalisers fed
        for _ in range(config.updates_per_cycle):
            run.log(run.agent.train_step(run.sample_batch()))
        run.agent.update_targets()             # polyak, once per cycle
        run.evaluate_if_due()                  # checkpoint after it, or when time is due
    return run.finish()

A method with state of its own (a discriminator, a schedule) registers it with
:meth:`OffPolicyRun.register_state` before ``run.start()`` so it is checkpointed too.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np
import torch

from benchmark.common.seeding import numpy_generator, torch_generator, training_episode_seed
from benchmark.core.config import DDPGConfig
from benchmark.core.ddpg import DDPGAgent, EnvDims, GreedyPolicy
from benchmark.core.evaluation import (
    EvaluationConfig,
    EvaluationRecord,
    Evaluator,
    MeanAccumulator,
    Recorder,
)
from benchmark.core.phases import phase
from benchmark.core.replay import (
    EpisodeArrays,
    EpisodeReplayBuffer,
    TransitionBatch,
    env_reward_function,
    sample_her_transitions,
)

EnvFactory = Callable[[], gym.Env]
"""Makes a fresh goal env (with its 50-step time limit), e.g. ``lambda: tasks.make("Push")``."""
Demos = EpisodeArrays | Mapping[str, np.ndarray] | Sequence[Mapping[str, np.ndarray]] | Any
"""Demonstrations: :class:`EpisodeArrays`; a mapping of stacked arrays, or an object with
such an ``arrays`` mapping (``benchmark.demos.datasets.DemoDataset``); or per-episode dicts as
``tasks.demonstrator.run_episode`` returns them."""


class Checkpointer(Protocol):
    """Where a run keeps its resumable state (e.g. ``benchmark.run.checkpoint.FileCheckpointer``).

    A checkpointer may also have ``due() -> bool`` (:class:`TimedCheckpointer`): the run
    then checkpoints between evaluations too, at its next clean point, when it says so."""

    def load(self) -> dict[str, Any] | None:
        """The last saved state, or None if there is none."""
        ...

    def save(self, state: dict[str, Any]) -> None:
        """Replace the saved state (atomically)."""
        ...


@runtime_checkable
class TimedCheckpointer(Checkpointer, Protocol):
    """A :class:`Checkpointer` that says when a checkpoint between evaluations is due."""

    def due(self) -> bool:
        """Whether the run should checkpoint at its next clean point (by time)."""
        ...


def checkpoint_due(checkpointer: Checkpointer | None) -> bool:
    """Whether ``checkpointer`` asks for a checkpoint now (only a :class:`TimedCheckpointer`
    does). Asking draws no random number and changes nothing in the run."""
    return isinstance(checkpointer, TimedCheckpointer) and checkpointer.due()


@runtime_checkable
class ResumeRecorder(Protocol):
    """A :data:`Recorder` that hears where a run resumed (``benchmark.run.train.train_run``'s
    records it in the run's segments)."""

    def __call__(self, record: EvaluationRecord) -> bool | None: ...

    def resumed(self, env_steps: int, wall_s: float) -> None: ...


def announce_resume(recorder: Recorder | None, env_steps: int, wall_s: float) -> None:
    """Tell ``recorder`` (if it listens: :class:`ResumeRecorder`) that the run restored its
    checkpoint and continues from ``env_steps`` (its wall time then ``wall_s``). Every
    method that resumes calls this once its whole state is loaded."""
    if isinstance(recorder, ResumeRecorder):
        recorder.resumed(env_steps, wall_s)


class Stateful(Protocol):
    """Anything with torch-style ``state_dict`` / ``load_state_dict``."""

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


def as_episode_arrays(demos: Demos) -> EpisodeArrays:
    """Demonstrations in the stacked form the replay stores."""
    if isinstance(demos, EpisodeArrays):
        return demos
    arrays = getattr(demos, "arrays", demos)
    if isinstance(arrays, Mapping):
        return EpisodeArrays.from_stacked(arrays)
    return EpisodeArrays.from_episodes(list(arrays))


def episode_horizon(env: gym.Env) -> int:
    """Steps per episode from the env's time limit."""
    if env.spec is None or env.spec.max_episode_steps is None:
        raise ValueError("the env has no time limit (max_episode_steps); make it with "
                         "gymnasium.make / tasks.make")
    return int(env.spec.max_episode_steps)


def configure_torch(config: DDPGConfig) -> None:
    """Process-wide torch settings of a training run: intra-op threads (one core per run by
    default) and the float32 matmul precision; set at every run so none leaks into the next."""
    torch.set_num_threads(config.torch_threads)
    torch.backends.mkldnn.matmul.fp32_precision = config.matmul_precision


STATE_SCHEMA_VERSION = 2
"""Version of :meth:`OffPolicyRun.state_dict`. 2: the diagnostics accumulated since the last
evaluation are saved too (a checkpoint may be taken between evaluations)."""


class OffPolicyRun:
    """Envs, seeds, agent, replay, diagnostics and evaluation of one training run."""

    def __init__(self, env_factory: EnvFactory, budget_env_steps: int, seed: int,
                 config: DDPGConfig, evaluation: EvaluationConfig | None = None,
                 recorder: Recorder | None = None,
                 checkpointer: Checkpointer | None = None) -> None:
        if budget_env_steps < 0:
            raise ValueError(f"budget_env_steps must be >= 0; got {budget_env_steps}")
        configure_torch(config)
        self.start_time = time.perf_counter()
        self.config = config
        self.seed = seed
        self.budget_env_steps = budget_env_steps
        self.envs = [env_factory() for _ in range(config.episodes_per_cycle)]
        self.eval_env = env_factory()
        self.dims = EnvDims.from_env(self.envs[0])
        self.horizon = episode_horizon(self.envs[0])
        self.reward_function = env_reward_function(self.envs[0])
        self.exploration_rng = numpy_generator(seed, "exploration")
        self.replay_rng = numpy_generator(seed, "replay")
        self.method_rng = numpy_generator(seed, "method")
        self.method_torch_generator = torch_generator(seed, "method")
        self.agent = DDPGAgent(self.dims, config, torch_generator(seed, "network_init"))
        self.test_policy = GreedyPolicy(self.agent)
        """The deterministic policy the evaluations play (exportable as a policy file)."""
        self.buffer = self.make_buffer(max(1, config.buffer_transitions // self.horizon))
        self.evaluator = Evaluator(self.eval_env, seed, evaluation or EvaluationConfig(),
                                   recorder, self.start_time, budget_env_steps)
        self.diagnostics = MeanAccumulator()
        self.env_steps = 0
        self.episodes = 0
        self.last_train_success_rate = 0.0
        """Success (at the last step) of the most recent cycle's exploratory episodes."""
        self.checkpointer = checkpointer
        self.resumed_from_env_steps: int | None = None
        """Env steps of the checkpoint this run resumed from (None: started afresh)."""
        self._extra_state: dict[str, Stateful] = {}

    # ----- checkpoints ----------------------------------------------------------------------
    def register_state(self, name: str, obj: Stateful) -> None:
        """Checkpoint ``obj`` (a method's own state) with the run, under ``name``."""
        if name in self._extra_state:
            raise ValueError(f"state {name!r} is already registered")
        self._extra_state[name] = obj

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue this run exactly where it is."""
        return {
            "schema_version": STATE_SCHEMA_VERSION,
            "env_steps": self.env_steps, "episodes": self.episodes,
            "last_train_success_rate": self.last_train_success_rate,
            "agent": self.agent.state_dict(), "buffer": self.buffer.state_dict(),
            "evaluator": self.evaluator.state_dict(),
            "rngs": {name: getattr(self, name).bit_generator.state
                     for name in ("exploration_rng", "replay_rng", "method_rng")},
            "method_torch_generator": self.method_torch_generator.get_state(),
            "extra": {name: obj.state_dict() for name, obj in self._extra_state.items()},
            "diagnostics": self.diagnostics.state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` output (the same method, config and seed)."""
        if state.get("schema_version") != STATE_SCHEMA_VERSION:
            raise ValueError(f"checkpointed run state schema_version "
                             f"{state.get('schema_version')!r}; this run reads "
                             f"{STATE_SCHEMA_VERSION}")
        if set(state["extra"]) != set(self._extra_state):
            raise ValueError(f"checkpoint holds method state {sorted(state['extra'])}, "
                             f"this run registers {sorted(self._extra_state)}")
        self.env_steps = int(state["env_steps"])
        self.episodes = int(state["episodes"])
        self.last_train_success_rate = float(state["last_train_success_rate"])
        self.agent.load_state_dict(state["agent"])
        self.buffer.load_state_dict(state["buffer"])
        self.evaluator.load_state_dict(state["evaluator"])
        for name, rng_state in state["rngs"].items():
            getattr(self, name).bit_generator.state = rng_state
        self.method_torch_generator.set_state(state["method_torch_generator"])
        for name, obj in self._extra_state.items():
            obj.load_state_dict(state["extra"][name])
        self.diagnostics.load_state_dict(state["diagnostics"])

    def start(self) -> None:
        """Resume from the checkpointer's state if it has one (and tell the recorder where:
        :func:`announce_resume`); then evaluate if due."""
        if self.checkpointer is not None:
            state = self.checkpointer.load()
            if state is not None:
                self.load_state_dict(state)
                self.resumed_from_env_steps = self.env_steps
                announce_resume(self.evaluator.recorder, self.env_steps,
                                time.perf_counter() - self.evaluator.start_time)
        self.evaluate_if_due()

    def save_checkpoint(self) -> None:
        """Hand the current state to the checkpointer (if any)."""
        if self.checkpointer is not None:
            self.checkpointer.save(self.state_dict())

    def make_buffer(self, capacity_episodes: int) -> EpisodeReplayBuffer:
        """An episode replay for this env with the config's hindsight setting."""
        return EpisodeReplayBuffer(capacity_episodes, self.horizon, self.dims.obs_size,
                                   self.dims.goal_size, self.dims.action_size,
                                   self.reward_function, self.config.relabel_probability)

    @property
    def done(self) -> bool:
        """Budget spent, or the recorder asked to stop."""
        return self.env_steps >= self.budget_env_steps or self.evaluator.stop_requested

    # ----- data -----------------------------------------------------------------------------
    def collect_episodes(self) -> EpisodeArrays:
        """One exploratory episode per env, in lock-step; stored in the replay, fed (HER-
        relabelled, as baselines) to the normalisers. Returns the new episodes."""
        n, horizon, dims = len(self.envs), self.horizon, self.dims
        observations = np.zeros((n, horizon + 1, dims.obs_size), np.float32)
        achieved = np.zeros((n, horizon + 1, dims.goal_size), np.float32)
        desired = np.zeros((n, horizon, dims.goal_size), np.float32)
        actions = np.zeros((n, horizon, dims.action_size), np.float32)
        random_actions = np.zeros((n, horizon), bool)
        obs_now = np.zeros((n, dims.obs_size))
        goal_now = np.zeros((n, dims.goal_size))
        successes = np.zeros(n, dtype=bool)
        for i, env in enumerate(self.envs):
            obs, _ = env.reset(seed=training_episode_seed(self.seed, self.episodes + i))
            observations[i, 0], achieved[i, 0] = obs["observation"], obs["achieved_goal"]
            obs_now[i], goal_now[i] = obs["observation"], obs["desired_goal"]
        for t in range(horizon):
            with phase("rollout.act"):
                action, random_actions[:, t] = self.agent.explore(obs_now, goal_now,
                                                                  self.exploration_rng)
            actions[:, t] = action
            desired[:, t] = goal_now
            for i, env in enumerate(self.envs):
                with phase("rollout.env_step"):
                    obs, _, terminated, truncated, info = env.step(action[i])
                if terminated or (truncated and t < horizon - 1):
                    raise RuntimeError("episode ended before its time limit; the replay "
                                       "stores fixed-length episodes")
                observations[i, t + 1], achieved[i, t + 1] = obs["observation"], \
                    obs["achieved_goal"]
                obs_now[i], goal_now[i] = obs["observation"], obs["desired_goal"]
                successes[i] = info["is_success"]
        episodes = EpisodeArrays(observations, achieved, desired, actions, random_actions)
        self.buffer.store(episodes)
        with phase("normalizer.update"):
            self.feed_normalizers(episodes)
        self.episodes += n
        self.env_steps += n * horizon
        self.last_train_success_rate = float(successes.mean())
        self.diagnostics.add({"train_success_rate": self.last_train_success_rate})
        return episodes

    def feed_normalizers(self, episodes: EpisodeArrays, transitions: int | None = None) -> None:
        """Update the input statistics with HER-relabelled transitions of ``episodes``."""
        count = self.config.normalizer_transitions_per_cycle if transitions is None \
            else transitions
        if count == 0:
            return
        batch = sample_her_transitions(episodes, count, self.config.relabel_probability,
                                       self.reward_function, self.replay_rng)
        self.agent.update_normalizers(batch)

    def sample_batch(self, batch_size: int | None = None) -> TransitionBatch:
        """A HER batch from the agent's replay."""
        return self.buffer.sample(batch_size or self.config.batch_size, self.replay_rng)

    # ----- bookkeeping ----------------------------------------------------------------------
    def log(self, diagnostics: Mapping[str, float]) -> None:
        """Accumulate diagnostics until the next evaluation record."""
        self.diagnostics.add(diagnostics)

    def policy(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """The deterministic policy on one Dict observation (for test episodes)."""
        return self.test_policy(obs)

    def evaluate_if_due(self, extra: Mapping[str, float] | None = None) -> None:
        """Run the protocol's evaluation when due, with the diagnostics since the last, and
        checkpoint after it; else checkpoint if the checkpointer says time is due."""
        if self.evaluator.due(self.env_steps):
            with phase("evaluation"):
                self._evaluate(extra)
            # At a cycle boundary, just after the diagnostics were emptied: the state
            # here is complete, so a resumed run continues exactly as this one would.
            self.save_checkpoint()
        elif not self.done and checkpoint_due(self.checkpointer):
            # Also a cycle boundary (the methods call this after the target update); the
            # diagnostics so far are saved with the rest, so nothing is lost or redrawn.
            self.save_checkpoint()

    def _evaluate(self, extra: Mapping[str, float] | None) -> EvaluationRecord:
        diagnostics = self.diagnostics.pop_means()
        diagnostics.update(extra or {})
        diagnostics["updates"] = float(self.agent.updates)
        diagnostics["collected_episodes"] = float(self.episodes)
        return self.evaluator.evaluate(self.env_steps, self.test_policy, diagnostics)

    def finish(self, extra: Mapping[str, float] | None = None) -> list[EvaluationRecord]:
        """Evaluate at the final step unless just done; close the envs; the records."""
        records = self.evaluator.records
        if not records or records[-1].env_steps != self.env_steps:
            self._evaluate(extra)
            self.save_checkpoint()
        for env in [*self.envs, self.eval_env]:
            env.close()
        return list(self.evaluator.records)

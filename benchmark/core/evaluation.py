"""The evaluation protocol (docs/design.md section 5).

- Every ``every_env_steps`` training env steps (and at step 0), the current
  policy plays ``episodes`` deterministic test episodes (no exploration
  noise); success is ``info["is_success"]`` at the episode's last step. The
  protocol's defaults, :data:`DEFAULT_EVAL_EVERY_ENV_STEPS` and
  :data:`DEFAULT_EVAL_EPISODES`, are defined here once; run specs, study specs,
  tuning and the command line take them from here.
- The test episodes are the same at every evaluation of a run (lower-variance
  curves) and depend only on the run seed, so every method meets the same
  test episodes for a given seed (:func:`benchmark.common.seeding.evaluation_seeds`;
  all seeds of a run derive from its root seed there).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np

from benchmark.common.seeding import evaluation_seeds

DEFAULT_EVAL_EVERY_ENV_STEPS = 5000
"""Training env steps between evaluations (baselines: one epoch, 5000 steps)."""
DEFAULT_EVAL_EPISODES = 20
"""Deterministic test episodes per evaluation."""


@dataclasses.dataclass(frozen=True)
class EvaluationConfig:
    """When and how much to evaluate (the protocol, shared by all methods)."""

    every_env_steps: int = DEFAULT_EVAL_EVERY_ENV_STEPS
    """Training env steps between evaluations."""
    episodes: int = DEFAULT_EVAL_EPISODES
    """Deterministic test episodes per evaluation."""
    at_start: bool = True
    """Also evaluate the untrained policy at env step 0."""
    final_episodes: int | None = None
    """Test episodes of the evaluation at the end of the budget (None: ``episodes``). More
    episodes there make a run's final success less noisy; the curve keeps its points. The
    first ``episodes`` of them are the episodes of every other evaluation."""

    def __post_init__(self) -> None:
        if self.every_env_steps < 1:
            raise ValueError(f"config field 'every_env_steps': must be >= 1; "
                             f"got {self.every_env_steps}")
        if self.episodes < 1:
            raise ValueError(f"config field 'episodes': must be >= 1; got {self.episodes}")
        if self.final_episodes is not None and self.final_episodes < 1:
            raise ValueError(f"config field 'final_episodes': must be >= 1; "
                             f"got {self.final_episodes}")


@dataclasses.dataclass(frozen=True)
class EvaluationRecord:
    """One point of a learning curve."""

    env_steps: int
    """Training env steps taken before this evaluation."""
    success_rate: float
    """Fraction of test episodes successful at their last step."""
    mean_return: float
    """Mean undiscounted task return of the test episodes."""
    mean_final_distance: float
    """Mean distance achieved-to-desired goal at the last step (m)."""
    wall_s: float
    """Wall time since training started, at the start of this evaluation (s)."""
    episodes: int
    """Number of test episodes."""
    diagnostics: Mapping[str, float] = dataclasses.field(default_factory=dict)
    """Method diagnostics averaged since the previous evaluation (losses, D outputs, ...)."""

    @classmethod
    def from_dict(cls, row: Mapping[str, Any]) -> EvaluationRecord:
        """Inverse of :meth:`to_dict` (unknown keys are diagnostics)."""
        names = {f.name for f in dataclasses.fields(cls)} - {"diagnostics"}
        missing = names - set(row)
        if missing:
            raise ValueError(f"evaluation record lacks field(s) {sorted(missing)}")
        return cls(**{name: row[name] for name in names},
                   diagnostics={k: float(v) for k, v in row.items() if k not in names})

    def to_dict(self) -> dict[str, Any]:
        """Flat dict: the fields, then the diagnostics by name (a diagnostic may not take a
        field's name: it would overwrite the field)."""
        row = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
               if f.name != "diagnostics"}
        clashing = sorted(set(row) & set(self.diagnostics))
        if clashing:
            raise ValueError(f"diagnostic(s) {clashing} would overwrite the evaluation "
                             "record's field(s) of the same name; rename them")
        row.update(self.diagnostics)
        return row


Recorder = Callable[[EvaluationRecord], bool | None]
"""Called with each new record; returning True ends the run early."""


@runtime_checkable
class ProgressRecorder(Protocol):
    """A :data:`Recorder` that also hears of training progress between evaluations (the
    env steps so far, each time a training loop asks whether an evaluation is due), so a
    progress bar moves before the first evaluation."""

    def __call__(self, record: EvaluationRecord) -> bool | None: ...

    def progress(self, env_steps: int) -> None: ...

Policy = Callable[[dict[str, np.ndarray]], np.ndarray]
"""Deterministic policy on one Dict observation."""

DEFAULT_KEEP_POLICIES_AT: tuple[int, ...] = (25_000, 50_000, 100_000)
"""Env steps whose policy a run keeps as a file (the first evaluation at or past each), the
final policy besides (``keep_policies_at`` of a study's evaluation section)."""


@runtime_checkable
class PolicyKeeper(Protocol):
    """A :data:`Recorder` that also hears of each evaluation's policy before the record (the
    run recorder keeps some as files: :mod:`benchmark.core.policy`)."""

    def __call__(self, record: EvaluationRecord) -> bool | None: ...

    def keep_policy(self, env_steps: int, policy: Policy, final: bool) -> None: ...


@dataclasses.dataclass(frozen=True)
class TestEpisodesSummary:
    """Outcome of a set of test episodes."""

    success_rate: float
    mean_return: float
    mean_final_distance: float


def run_test_episodes(env, policy: Policy, seeds: Sequence[int]) -> TestEpisodesSummary:
    """Play one episode per seed (until truncation or termination) with ``policy``."""
    successes, returns, distances = [], [], []
    for seed in seeds:
        obs, info = env.reset(seed=int(seed))
        episode_return = 0.0
        done = False
        while not done:
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            episode_return += float(reward)
            done = terminated or truncated
        successes.append(bool(info["is_success"]))
        returns.append(episode_return)
        distances.append(float(np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"])))
    return TestEpisodesSummary(float(np.mean(successes)), float(np.mean(returns)),
                               float(np.mean(distances)))


class MeanAccumulator:
    """Running means of named diagnostics between evaluations."""

    def __init__(self) -> None:
        self._sums: dict[str, float] = {}
        self._counts: dict[str, int] = {}

    def add(self, values: Mapping[str, float]) -> None:
        """Add one observation of each named value."""
        for name, value in values.items():
            self._sums[name] = self._sums.get(name, 0.0) + float(value)
            self._counts[name] = self._counts.get(name, 0) + 1

    def pop_means(self) -> dict[str, float]:
        """The means so far, then reset."""
        means = {name: self._sums[name] / self._counts[name] for name in self._sums}
        self._sums.clear()
        self._counts.clear()
        return means

    def state_dict(self) -> dict[str, dict]:
        """Sums and counts so far (a checkpoint between evaluations keeps them)."""
        return {"sums": dict(self._sums), "counts": dict(self._counts)}

    def load_state_dict(self, state: Mapping[str, Mapping]) -> None:
        """Restore :meth:`state_dict` output."""
        self._sums = {str(name): float(value) for name, value in state["sums"].items()}
        self._counts = {str(name): int(value) for name, value in state["counts"].items()}


class Evaluator:
    """Runs the protocol for one training run and keeps its records."""

    def __init__(self, env, run_seed: int, config: EvaluationConfig,
                 recorder: Recorder | None = None, start_time: float | None = None,
                 budget_env_steps: int | None = None) -> None:
        self.env = env
        self.config = config
        self.seeds = evaluation_seeds(run_seed, config.episodes)
        self.final_seeds = evaluation_seeds(run_seed, config.final_episodes or config.episodes)
        """Seeds of the evaluation at (or past) ``budget_env_steps``."""
        self.budget_env_steps = budget_env_steps
        self.recorder = recorder
        self.start_time = time.perf_counter() if start_time is None else start_time
        self.records: list[EvaluationRecord] = []
        self.next_env_steps = 0 if config.at_start else config.every_env_steps
        self.stop_requested = False

    def state_dict(self) -> dict[str, object]:
        """Records, schedule and elapsed wall time (for checkpoints)."""
        return {"records": [r.to_dict() for r in self.records],
                "next_env_steps": self.next_env_steps,
                "elapsed_s": time.perf_counter() - self.start_time}

    def load_state_dict(self, state: dict[str, object]) -> None:
        """Restore :meth:`state_dict` output; wall time continues from the checkpoint."""
        self.records = [EvaluationRecord.from_dict(r) for r in state["records"]]  # type: ignore[union-attr]
        self.next_env_steps = int(state["next_env_steps"])  # type: ignore[arg-type]
        self.start_time = time.perf_counter() - float(state["elapsed_s"])  # type: ignore[arg-type]

    def due(self, env_steps: int) -> bool:
        """Whether an evaluation is due at ``env_steps`` (a :class:`ProgressRecorder` hears
        of ``env_steps`` here)."""
        if isinstance(self.recorder, ProgressRecorder):
            self.recorder.progress(env_steps)
        return env_steps >= self.next_env_steps

    def evaluate(self, env_steps: int, policy: Policy,
                 diagnostics: Mapping[str, float] | None = None) -> EvaluationRecord:
        """Evaluate now, record, and schedule the next evaluation."""
        wall_s = time.perf_counter() - self.start_time
        final = self.budget_env_steps is not None and env_steps >= self.budget_env_steps
        seeds = self.final_seeds if final else self.seeds
        summary = run_test_episodes(self.env, policy, seeds)
        record = EvaluationRecord(
            env_steps=env_steps, success_rate=summary.success_rate,
            mean_return=summary.mean_return, mean_final_distance=summary.mean_final_distance,
            wall_s=wall_s, episodes=len(seeds), diagnostics=dict(diagnostics or {}),
        )
        self.records.append(record)
        if isinstance(self.recorder, PolicyKeeper):
            self.recorder.keep_policy(env_steps, policy, final)
        every = self.config.every_env_steps
        self.next_env_steps = (env_steps // every + 1) * every
        if self.recorder is not None and self.recorder(record):
            self.stop_requested = True
        return record

"""Demonstrations at controlled quality: degradations of the scripted expert,
the quality ladder (levels kept as data) and the measured quality of a set of
episodes.

A ``Degradation`` combines three documented, seeded perturbations of the
scripted demonstrator (``tasks.demonstrator``):

- Gaussian action noise, every step;
- random actions (uniform in [-1, 1]^4) with some probability, every step;
- a behavioural flaw of the script itself, switched on for a whole episode
  with some probability: for PickAndPlace the fingers close above the cube
  centre (a shallow or missed grasp), for Push the push line runs beside the
  cube centre (an off-line contact or a missed push).

A quality level is a named ``Degradation`` per task, read from
``ablations/demo_levels.toml`` and validated with errors that name the file
and the field. Levels ``expert``, ``good``, ``medium`` and ``poor`` are
calibrated so that their measured success rates fall near 100%, 75%, 50% and
25% (docs/design.md section 3). Failed episodes are part of a level: quality is
measured, never filtered.

Randomness is explicit: ``episode_policy`` takes the episode's
``numpy.random.Generator`` and the per-step draws are the same whatever the
parameters, so two degradations that differ in one knob see the same random
numbers.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ablations import ABLATIONS_DIR
from tasks import registry as task_registry
from tasks.demonstrator import DEFAULT_PARAMS, Observation, Policy, ScriptParams, expert_policy
from tasks.task import ACTION_SIZE

LEVELS: tuple[str, ...] = ("expert", "good", "medium", "poor")
"""The quality ladder, best first."""

DEFAULT_LEVELS_PATH = ABLATIONS_DIR / "demo_levels.toml"
"""The levels file of the package: ``ablations/demo_levels.toml``."""

LEVELS_SCHEMA_VERSION = 1
"""Version of the levels file layout that ``load_levels`` reads."""

FLAW_MAGNITUDE_FIELDS: tuple[str, ...] = ("grasp_height_m", "push_lateral_offset_m")
"""The ``Degradation`` fields that set a flaw's magnitude, each the ``ScriptParams`` field of
the same name; which one applies to a task is its registration's ``flaw_field``
(``tasks.registry``)."""


def flaw_field(task: str) -> str | None:
    """The flaw-magnitude field that applies to a registered task (None: it has no flaw)."""
    return task_registry.get_registration(task).flaw_field


@dataclasses.dataclass(frozen=True)
class Degradation:
    """How the scripted expert is degraded; all zeros is the expert itself.

    Per step, in this order: the script's action (flawed or not) gets Gaussian
    noise, is replaced by a uniform random action with probability
    ``random_action_prob``, and is clipped to [-1, 1].
    """

    action_noise_std: float = 0.0
    """Standard deviation of the zero-mean Gaussian noise added to each of the 4
    action components every step, in action units (1 = a 5 cm move of the
    gripper target; the finger command has the same scale). Before clipping."""
    random_action_prob: float = 0.0
    """Probability per step that the action is replaced by one drawn uniformly
    from [-1, 1]^4 (the epsilon-random exploration of HER), in [0, 1]."""
    flaw_prob: float = 0.0
    """Probability per episode that the whole episode runs with the behavioural
    flaw below, in [0, 1]. Drawn once, at the episode's start."""
    grasp_height_m: float = 0.0
    """PickAndPlace flaw: height above the cube centre at which the fingers close
    in a flawed episode (m). ~0.03 pinches the cube's top edge and often drops it,
    >= 0.04 closes above the cube and misses it (the script then retries the same
    grasp). See ``ScriptParams.grasp_height_m``."""
    push_lateral_offset_m: float = 0.0
    """Push flaw: sideways offset of the push line from the cube centre in a
    flawed episode (m). ~0.03 is an off-line contact that turns the cube,
    >= 0.04 mostly slides past it. See ``ScriptParams.push_lateral_offset_m``."""

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{field.name} must be a number; got {value!r}")
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"{field.name} must be finite and >= 0; got {value!r}")
        for name in ("random_action_prob", "flaw_prob"):
            if getattr(self, name) > 1:
                raise ValueError(
                    f"{name} must be a probability in [0, 1]; got {getattr(self, name)!r}")

    @property
    def is_expert(self) -> bool:
        """Whether this degradation leaves the expert unchanged."""
        return self == Degradation()

    def check_task(self, task: str) -> None:
        """Raise if a flaw field that does not apply to ``task`` is set, or if
        ``flaw_prob`` > 0 with no flaw magnitude for the task."""
        applicable = flaw_field(task)
        for name in FLAW_MAGNITUDE_FIELDS:
            if name != applicable and getattr(self, name) != 0:
                raise ValueError(
                    f"{name} is a flaw of {_task_of_flaw(name)}, not of {task}; it must be 0"
                )
        if self.flaw_prob > 0 and (applicable is None or getattr(self, applicable) == 0):
            needed = f"{applicable} > 0" if applicable else "a task with a flaw"
            raise ValueError(f"flaw_prob is {self.flaw_prob} but the flaw is empty: needs {needed}")

    def script_params(self, flawed: bool, base: ScriptParams = DEFAULT_PARAMS) -> ScriptParams:
        """The script's parameters in an episode with (``flawed``) or without the flaw."""
        if not flawed:
            return base
        return dataclasses.replace(base, grasp_height_m=self.grasp_height_m,
                                   push_lateral_offset_m=self.push_lateral_offset_m)

    def to_dict(self) -> dict[str, float]:
        """The fields as a plain dict (for metadata)."""
        return {field.name: float(getattr(self, field.name)) for field in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> Degradation:
        """Build from a dict; unknown keys raise an error naming them."""
        known = {field.name for field in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown degradation field {unknown[0]!r}; "
                             f"known fields: {', '.join(sorted(known))}")
        return cls(**values)


def _task_of_flaw(name: str) -> str:
    return next((task for task in task_registry.task_names() if flaw_field(task) == name),
                "no registered task")


# ---------------------------------------------------------------------------
# Degraded policies


def degrade(policy: Policy, degradation: Degradation, rng: np.random.Generator) -> Policy:
    """Wrap ``policy`` with the per-step perturbations of ``degradation``.

    Every step draws 4 normals, 1 uniform and 4 uniforms from ``rng`` whatever
    the parameters, so the random streams line up across degradations. With
    zero noise and zero random-action probability the wrapped policy returns
    the inner policy's actions unchanged (float32).
    """
    noise_std = float(degradation.action_noise_std)
    random_prob = float(degradation.random_action_prob)

    def degraded(obs: Observation) -> np.ndarray:
        action = np.asarray(policy(obs), dtype=np.float64)
        noise = rng.standard_normal(ACTION_SIZE)
        replace = rng.random()
        random_action = rng.uniform(-1.0, 1.0, ACTION_SIZE)
        if noise_std > 0:
            action = action + noise_std * noise
        if replace < random_prob:
            action = random_action
        return np.clip(action, -1.0, 1.0).astype(np.float32)

    return degraded


def episode_policy(task: str, degradation: Degradation,
                   rng: np.random.Generator) -> tuple[Policy, bool]:
    """The degraded demonstrator for one episode, and whether it runs flawed.

    The flaw is drawn first (one uniform from ``rng``), then every step draws
    its perturbations from the same ``rng``; give each episode its own
    generator (``benchmark.demos.datasets`` derives them from one root seed).
    """
    degradation.check_task(task)
    flawed = bool(rng.random() < degradation.flaw_prob)
    script = expert_policy(task, degradation.script_params(flawed))
    return degrade(script, degradation, rng), flawed


# ---------------------------------------------------------------------------
# The quality ladder, as data


@dataclasses.dataclass(frozen=True)
class QualityLevel:
    """One rung of the ladder for one task."""

    task: str
    """Task name (the task asked for, which may read another task's ladder)."""
    name: str
    """Level name, one of ``LEVELS``."""
    target_success_rate: float
    """Success rate the level is calibrated to (fraction of episodes)."""
    description: str
    """What the degradation does, in words."""
    degradation: Degradation
    """The parameters."""


LEVEL_KEYS = ("target_success_rate", "description")
"""Keys of a level table besides the ``Degradation`` fields."""


def load_levels(path: str | Path | None = None) -> dict[str, dict[str, QualityLevel]]:
    """Read and validate a levels file: ``{task: {level: QualityLevel}}``.

    Layout: ``schema_version = 1``, then one table per task and level,
    ``[Push.good]``, with ``target_success_rate``, ``description`` and the
    fields of ``Degradation`` (missing ones are 0). Every task listed must
    define all of ``LEVELS``. Errors name the file and the field.
    """
    path = Path(path) if path is not None else DEFAULT_LEVELS_PATH
    try:
        with path.open("rb") as file:
            data = tomllib.load(file)
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: levels file not found") from None
    except tomllib.TOMLDecodeError as error:
        raise ValueError(f"{path}: not valid TOML: {error}") from None
    version = data.pop("schema_version", None)
    if version != LEVELS_SCHEMA_VERSION:
        raise ValueError(f"{path}: schema_version must be {LEVELS_SCHEMA_VERSION}; got {version!r}")
    if not data:
        raise ValueError(f"{path}: defines no task")
    levels: dict[str, dict[str, QualityLevel]] = {}
    for task, table in data.items():
        if task not in task_registry.task_names():
            raise ValueError(f"{path}: unknown task [{task}]; known tasks: "
                             f"{', '.join(task_registry.task_names())}")
        if not isinstance(table, dict):
            raise ValueError(f"{path}: [{task}] must be a table of levels")
        unknown = [name for name in table if name not in LEVELS]
        if unknown:
            raise ValueError(f"{path}: unknown level [{task}.{unknown[0]}]; "
                             f"known levels: {', '.join(LEVELS)}")
        missing = [name for name in LEVELS if name not in table]
        if missing:
            raise ValueError(f"{path}: [{task}] is missing level {missing[0]!r}")
        levels[task] = {name: _parse_level(path, task, name, table[name]) for name in LEVELS}
    return levels


def _parse_level(path: Path, task: str, name: str, table: object) -> QualityLevel:
    where = f"{path}: [{task}.{name}]"
    if not isinstance(table, dict):
        raise ValueError(f"{where} must be a table")
    values = dict(table)
    target = values.pop("target_success_rate", None)
    description = values.pop("description", None)
    if isinstance(target, bool) or not isinstance(target, int | float) or not 0 <= target <= 1:
        raise ValueError(f"{where} target_success_rate must be a number in [0, 1]; got {target!r}")
    if not isinstance(description, str) or not description.strip():
        raise ValueError(f"{where} description must be a non-empty string; got {description!r}")
    try:
        degradation = Degradation.from_dict(values)
        degradation.check_task(task)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{where} {error}") from None
    if name == "expert" and not degradation.is_expert:
        raise ValueError(f"{where} the expert level must not be degraded")
    return QualityLevel(task, name, float(target), description.strip(), degradation)


def get_level(task: str, level: str, path: str | Path | None = None) -> QualityLevel:
    """One level of one task from a levels file: the level of the ladder the task's
    registration names (its own table, or e.g. Push's for ``FetchPush-v4``); unknown names
    list the known ones."""
    if level not in LEVELS:
        raise ValueError(f"unknown level {level!r}; known levels: {', '.join(LEVELS)}")
    ladder = task_registry.get_registration(task).ladder_name
    levels = load_levels(path)
    source = Path(path) if path is not None else DEFAULT_LEVELS_PATH
    if ladder not in levels:
        via = "" if ladder == task else f" (its ladder, {ladder!r})"
        raise ValueError(f"{source}: no quality levels for task {task!r}{via}; "
                         f"tasks with levels: {', '.join(levels)}")
    found = levels[ladder][level]
    if ladder == task:
        return found
    try:
        found.degradation.check_task(task)
    except ValueError as error:
        raise ValueError(f"{source}: [{ladder}.{level}] does not apply to {task}: "
                         f"{error}") from None
    return dataclasses.replace(found, task=task)


# ---------------------------------------------------------------------------
# Measured quality


def wilson_interval(successes: int, trials: int,
                    confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (Wilson 1927).

    Better behaved than the normal approximation near 0 and 1 (it never leaves
    [0, 1] and is not empty at 0 or n successes).
    """
    if trials < 1:
        raise ValueError(f"trials must be >= 1; got {trials}")
    if not 0 <= successes <= trials:
        raise ValueError(f"successes must be in [0, {trials}]; got {successes}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1); got {confidence}")
    z = statistics.NormalDist().inv_cdf(0.5 + confidence / 2)
    p = successes / trials
    denominator = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denominator
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denominator
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclasses.dataclass(frozen=True)
class QualitySummary:
    """What a set of episodes achieved (success = success at the last step)."""

    episodes: int
    """Number of episodes."""
    successes: int
    """Episodes successful at their last step."""
    success_rate: float
    """successes / episodes."""
    success_ci95: tuple[float, float]
    """Wilson 95% interval of the success rate."""
    mean_return: float
    """Mean undiscounted sum of rewards (-1 per step away from the goal; 0 is best)."""
    mean_final_distance_m: float
    """Mean distance of the cube to the goal after the last step (m)."""
    episodes_ever_successful: int
    """Episodes successful at one step at least."""
    mean_steps_to_first_success: float | None
    """Mean number of steps until the first successful step, over the episodes
    successful at some step (None when there is none)."""
    flawed_episodes: int
    """Episodes that ran with the behavioural flaw."""

    def to_dict(self) -> dict[str, Any]:
        values = dataclasses.asdict(self)
        values["success_ci95"] = list(self.success_ci95)
        return values


def measure_quality(success: Sequence[bool] | np.ndarray, rewards: np.ndarray,
                    step_success: np.ndarray, final_distance_m: np.ndarray,
                    flawed: np.ndarray | None = None) -> QualitySummary:
    """Summarise episodes from stacked arrays: ``success`` (N,), ``rewards`` (N, T),
    ``step_success`` (N, T), ``final_distance_m`` (N,), ``flawed`` (N,)."""
    success = np.asarray(success, dtype=bool)
    episodes = int(success.shape[0])
    if episodes < 1:
        raise ValueError("no episodes to measure")
    successes = int(success.sum())
    step_success = np.asarray(step_success, dtype=bool)
    ever = step_success.any(axis=1)
    first = step_success.argmax(axis=1) + 1  # steps are counted from 1
    return QualitySummary(
        episodes=episodes,
        successes=successes,
        success_rate=successes / episodes,
        success_ci95=wilson_interval(successes, episodes),
        mean_return=float(np.asarray(rewards, dtype=np.float64).sum(axis=1).mean()),
        mean_final_distance_m=float(np.mean(final_distance_m)),
        episodes_ever_successful=int(ever.sum()),
        mean_steps_to_first_success=float(first[ever].mean()) if ever.any() else None,
        flawed_episodes=int(np.sum(flawed)) if flawed is not None else 0,
    )

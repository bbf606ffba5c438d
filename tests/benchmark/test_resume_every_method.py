"""Resume equivalence as a property of every registered method (built-ins and entry-point
plugins alike, parametrised from the registry at collection time, so a method added later
is covered without editing this file).

A short run is trained three ways: once without interruption (the reference), and as a
chain killed twice, once just after the checkpoint of an evaluation and once just after a
checkpoint by time between evaluations, each time resumed by a fresh ``train`` call from
the checkpoint file. Every checkpoint the chain writes, the curve, and the final state
(network weights, optimisers, replay, generators, method state) must be bit-identical to
the reference's (wall times aside).

That only tests something if every piece of state the method keeps has moved by the
interruption (a piece still at its initial value resumes correctly even when left out of
the checkpoint), so the test also compares the state at each interruption with the state
at env step 0, piece by piece, and requires each to have changed: :data:`CONSTANT_PIECES`
and :data:`CONSTANT_PIECES_OF` list the only exceptions, each with why it never changes.

Why the run is long enough, per method (cycles and rollouts of 100 env steps; the
evaluation interruption comes after 3 of them, the one by time after 4):

=================  =========================================================================
ddpg-her           3+ cycles of 1 DDPG update each: actor, critic, targets (polyak), both
                   Adams, update count, normalisers, replay ring, exploration and replay
                   generators, evaluator records and schedule.
ddpg-her-bc        as ddpg-her; demo sampling draws from the replay generator every update.
rail (+ -no-hc)    as ddpg-her, plus 2 discriminator steps a cycle (weights, Adam, its torch
                   generator through the gradient penalty) and the VR schedule: with success
                   counted within 0.15 m and uniformly random exploration, seed 9's two
                   exploratory episodes of every cycle include a success, so the smoothed
                   success is above 0 and the weight below its maximum from cycle 1 on.
rail-no-vr, -no-   as rail, but the weight is fixed (no schedule): only the smoothed success
vr-no-hc,          moves. rail-no-disc has no discriminator (its torch generator is never
rail-fixed-w,      drawn from) and w = 0.
rail-no-disc
gail, gail-her     3+ rollouts of PPO (policy, value function, Adam with its annealed
                   learning rate, update count), 2 discriminator steps each, normaliser,
                   sampling and replay generators, evaluator.
bc                 no checkpoints (``supports_checkpointing = False``): an interrupted run
                   starts again, so its property is that a rerun reproduces the run.
=================  =========================================================================
"""

from __future__ import annotations

import copy
import dataclasses
import fnmatch
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

import tasks
from benchmark.core.config import config_from_mapping
from benchmark.core.evaluation import EvaluationConfig
from benchmark.methods.registry import get_method, method_names
from benchmark.run.checkpoint import FileCheckpointer
from tasks.demonstrator import expert_policy, run_episode
from tests.benchmark.test_runs import Recorder, SimulatedKillError, StepClock

SHRUNK = {
    # DDPG core (every off-policy method): one tiny update per cycle of 2 x 50 env steps.
    "hidden_sizes": (8,), "batch_size": 8, "updates_per_cycle": 1, "buffer_transitions": 5000,
    "normalizer_transitions_per_cycle": 20,
    # Uniform random exploration: an untrained policy drives away from the goals, a random
    # walk ends within SUCCESS_RADIUS_M of them now and then (the VR schedule moves).
    "random_action_probability": 1.0,
    # Demonstration methods and the discriminator.
    "demo_batch_size": 8, "discriminator": {"hidden_sizes": (8,), "batch_size": 8},
    "discriminator_updates_per_cycle": 2,
    # GAIL: rollouts of 2 x 50 env steps, 2 PPO minibatches, 2 D steps.
    "num_envs": 2, "episodes_per_env": 1, "update_epochs": 1, "minibatch_size": 50,
    "discriminator_updates_per_rollout": 2,
    # BC.
    "max_epochs": 2,
}
"""Overrides of every method's config fields of these names (a field a method lacks is
skipped, so a plugin's own fields keep their defaults)."""
SUCCESS_RADIUS_M = 0.15
"""Success (and the sparse reward) within this distance of the goal, not Reach's 0.05 m, so
that exploratory episodes of a 5-cycle run succeed."""
SEED = 9
"""A seed whose exploratory episodes succeed in every cycle at that radius."""
BUDGET_ENV_STEPS = 500
EVALUATION = EvaluationConfig(every_env_steps=300, episodes=1)
CHECKPOINT_EVERY_S = 1.0
"""With the fake clock's 10 ms per env step: a checkpoint by time after every cycle."""

CONSTANT_PIECES = {
    "schema_version": "the state's format version",
    "buffer.n_permanent": "the agent's replay never holds permanent episodes (demonstrations "
                          "have a replay of their own, rebuilt from the demos at each start)",
    "rngs.method_rng": "no method draws from it",
    "torch_generators.network_init": "draws the initial weights only",
}
"""State pieces (every method's) that keep their initial value however long the run."""
_NO_SCHEDULE = "w is fixed: these variants have no success-driven schedule"
_NO_EXTRA = "no state of its own is registered: empty"
_NO_D = "draws for the discriminator's gradient penalty only; this method has no D"
CONSTANT_PIECES_OF = {
    "ddpg-her": {"method_torch_generator": _NO_D, "extra": _NO_EXTRA},
    "ddpg-her-bc": {"method_torch_generator": _NO_D, "extra": _NO_EXTRA},
    "rail-no-disc": {"method_torch_generator": _NO_D,
                     "extra.variable_reward_schedule.weight": _NO_SCHEDULE + " (w = 0)"},
    "rail-no-vr": {"extra.variable_reward_schedule.weight": _NO_SCHEDULE},
    "rail-no-vr-no-hc": {"extra.variable_reward_schedule.weight": _NO_SCHEDULE},
    "rail-fixed-w": {"extra.variable_reward_schedule.weight": _NO_SCHEDULE},
}
"""Per method: more pieces that never change, and why."""
EMPTIED_BY_AN_EVALUATION = "*diagnostics*"
"""The diagnostics accumulated since the last evaluation: empty just after one."""


def _reach() -> Any:
    env = tasks.make("Reach")
    # Reward and success both read this radius (tasks.gym_adapter.GoalEnv).
    assert env.unwrapped._threshold == 0.05  # still the attribute they read
    env.unwrapped._threshold = SUCCESS_RADIUS_M
    return env


@pytest.fixture(scope="module")
def demos() -> list[dict[str, np.ndarray]]:
    env = tasks.make("Reach")
    episodes = [run_episode(env, expert_policy("Reach"), seed=1000 + i) for i in range(2)]
    env.close()
    return episodes


def _config(method: Any) -> Any:
    fields = {field.name for field in dataclasses.fields(method.config_type)}
    return config_from_mapping(method.config_type,
                               {name: value for name, value in SHRUNK.items() if name in fields})


class KillableCheckpointer(FileCheckpointer):
    """A checkpoint file that logs a copy of every state saved, with its env steps (from the
    fake clock, which the evaluator's progress hook sets before any save) and whether it
    came with an evaluation (the recorder just heard one at those env steps); it dies just
    after the save at ``kill_at`` (env steps, "evaluation" or "time")."""

    def __init__(self, path: Path, clock: StepClock, recorder: Recorder,
                 kill_at: tuple[int, str] | None = None) -> None:
        super().__init__(path, every_s=CHECKPOINT_EVERY_S, clock=clock)
        self.recorder = recorder
        self.kill_at = kill_at
        self.saved: list[tuple[int, str, dict]] = []

    def save(self, state: dict) -> None:
        super().save(state)
        env_steps = round(self.clock() * 100)
        kind = "evaluation" if self.recorder.seen[-1:] == [env_steps] else "time"
        self.saved.append((env_steps, kind, copy.deepcopy(state)))
        if (env_steps, kind) == self.kill_at:
            raise SimulatedKillError


def _without_wall_time(value: Any) -> Any:
    """``value`` without its wall times (``wall_s``, ``elapsed_s``, ``fit_wall_s``, ...): the
    only things a resumed run may not reproduce."""
    if isinstance(value, dict):
        return {key: _without_wall_time(item) for key, item in value.items()
                if not str(key).endswith(("wall_s", "elapsed_s"))}
    if isinstance(value, list | tuple):
        return [_without_wall_time(item) for item in value]
    return value


def _first_difference(a: Any, b: Any, where: str = "state") -> str | None:
    """Where ``a`` and ``b`` first differ in type, shape or any bit (None: identical)."""
    if type(a) is not type(b):
        return f"{where}: {type(a).__name__} vs {type(b).__name__}"
    if isinstance(a, torch.Tensor):
        same = a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b)
        return None if same else f"{where}: tensors differ"
    if isinstance(a, np.ndarray | np.generic):
        same = a.dtype == b.dtype and a.shape == b.shape and \
            np.ascontiguousarray(a).tobytes() == np.ascontiguousarray(b).tobytes()
        return None if same else f"{where}: arrays differ"
    if isinstance(a, dict):
        if list(a) != list(b):
            return f"{where}: keys {sorted(map(str, a))} vs {sorted(map(str, b))}"
        return next((d for key in a if (d := _first_difference(a[key], b[key],
                                                               f"{where}.{key}"))), None)
    if isinstance(a, list | tuple):
        if len(a) != len(b):
            return f"{where}: {len(a)} vs {len(b)} items"
        return next((d for i, (x, y) in enumerate(zip(a, b, strict=True))
                     if (d := _first_difference(x, y, f"{where}[{i}]"))), None)
    return None if a == b else f"{where}: {a!r} vs {b!r}"


def _pieces(state: dict, prefix: str = "") -> Iterator[tuple[str, Any]]:
    """The pieces of a state: its plain dicts are opened down to what one object keeps as a
    whole (a module's or optimiser's state, a generator's, an array, a record list)."""
    for key, value in state.items():
        path = f"{prefix}{key}"
        whole = (not isinstance(value, dict) or type(value) is not dict or not value
                 or "param_groups" in value or "bit_generator" in value)
        if whole:
            yield path, value
        else:
            yield from _pieces(value, path + ".")


def _unchanged_pieces(initial: dict, later: dict, allowed: dict[str, str]) -> list[str]:
    """Pieces of ``initial`` that ``later`` holds bit-identical, less the ``allowed`` ones."""
    later_pieces = dict(_pieces(later))
    return [path for path, value in _pieces(initial)
            if not any(fnmatch.fnmatchcase(path, pattern) for pattern in allowed)
            and path in later_pieces and _first_difference(value, later_pieces[path]) is None]


def _train(name: str, demos: Any, checkpointer: KillableCheckpointer | None,
           recorder: Recorder | None) -> list:
    method = get_method(name)
    kwargs = {"checkpointer": checkpointer} if method.supports_checkpointing else {}
    return method.train(_reach, demos if method.uses_demos else None, BUDGET_ENV_STEPS, SEED,
                        _config(method), evaluation=EVALUATION, recorder=recorder, **kwargs)


def _curve(records: list) -> list:
    return _without_wall_time([record.to_dict() for record in records])


@pytest.mark.parametrize("name", method_names())
def test_a_resumed_run_is_bit_identical_to_the_uninterrupted_run(
        name: str, demos: list, tmp_path: Path) -> None:
    if not get_method(name).supports_checkpointing:
        # Without checkpoints an interrupted run trains again from scratch: the rerun.
        assert _curve(_train(name, demos, None, None)) == \
            _curve(_train(name, demos, None, None))
        return

    clock = StepClock()
    reference_recorder = Recorder(clock)
    reference_checkpointer = KillableCheckpointer(tmp_path / "reference.pt", clock,
                                                  reference_recorder)
    reference = _train(name, demos, reference_checkpointer, reference_recorder)
    saved = reference_checkpointer.saved
    states = {(env_steps, kind): state for env_steps, kind, state in saved}
    final = saved[-1][0]
    at_evaluation = next((env_steps, kind) for env_steps, kind, _ in saved
                         if kind == "evaluation" and 0 < env_steps < final)
    by_time = next((env_steps, kind) for env_steps, kind, _ in saved
                   if kind == "time" and env_steps > at_evaluation[0])
    assert (at_evaluation, by_time) == ((300, "evaluation"), (400, "time"))

    # Every piece of kept state has moved by each interruption.
    allowed = CONSTANT_PIECES | CONSTANT_PIECES_OF.get(name, {})
    initial = states[(0, "evaluation")]
    for interruption, also_allowed in ((at_evaluation, {EMPTIED_BY_AN_EVALUATION: "empty"}),
                                       (by_time, {})):
        unchanged = _unchanged_pieces(initial, states[interruption], allowed | also_allowed)
        assert unchanged == [], (
            f"at the interruption {interruption}, still as at env step 0: {unchanged} (a "
            "checkpoint leaving them out would pass; lengthen the run, or list them in "
            "CONSTANT_PIECES_OF saying why they never change)")

    # Killed just after each checkpoint in turn; each rerun resumes from the file.
    path = tmp_path / "chain.pt"
    chain: list[tuple[int, str, dict]] = []
    records: list = []
    for resumed_at, kill_at in ((None, at_evaluation), (at_evaluation[0], by_time),
                                (by_time[0], None)):
        recorder = Recorder(clock)
        checkpointer = KillableCheckpointer(path, clock, recorder, kill_at)
        if kill_at is not None:
            with pytest.raises(SimulatedKillError):
                _train(name, demos, checkpointer, recorder)
        else:
            records = _train(name, demos, checkpointer, recorder)
        assert recorder.resumed_at == ([] if resumed_at is None else [resumed_at])
        chain += checkpointer.saved

    assert [(env_steps, kind) for env_steps, kind, _ in chain] == \
        [(env_steps, kind) for env_steps, kind, _ in saved]
    for (env_steps, kind, state), (_, _, expected) in zip(chain, saved, strict=True):
        difference = _first_difference(_without_wall_time(state), _without_wall_time(expected))
        assert difference is None, f"checkpoint at env step {env_steps} ({kind}): {difference}"
    assert _curve(records) == _curve(reference)

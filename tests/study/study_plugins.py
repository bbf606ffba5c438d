"""A test double for the study runner: ``fake-steps``, a method that trains nothing.

It honours the method interface (records, recorder stop, checkpointer resume, saying where
it resumed) without an env, so the runner's bookkeeping (claims, failures, NaN losses, time
budget, dying workers) is tested in milliseconds. Studies load it through their ``plugins``
list, the way a third-party method joins a study.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from pathlib import Path

import numpy as np

from benchmark.core.evaluation import EvaluationConfig, EvaluationRecord
from benchmark.core.training import announce_resume
from benchmark.methods.registry import register_method


@dataclasses.dataclass(frozen=True)
class FakeStepsConfig:
    """Knobs of the test double."""

    steps_per_cycle: int = 50
    """Env steps counted per cycle."""
    sleep_per_cycle_s: float = 0.0
    """Wall time spent per cycle (s)."""
    fail_at_env_steps: int = -1
    """Raise RuntimeError at this env step (-1: never)."""
    nan_at_env_steps: int = -1
    """Report a NaN loss from this env step on (-1: never)."""
    crash_once_marker: str = ""
    """If set and the file does not exist: create it and kill this process (os._exit)
    at the first evaluation after env step 0."""
    log_file: str = ""
    """If set: append "<seed> <resumed env steps> <pid>" at each train call."""


@register_method("fake-steps")
class FakeSteps:
    name = "fake-steps"
    config_type = FakeStepsConfig
    uses_demos = False
    supports_checkpointing = True

    def train(self, env_factory, demos, budget_env_steps, seed, config=None, *,
              evaluation=None, recorder=None, checkpointer=None):
        config = config or FakeStepsConfig()
        evaluation = evaluation or EvaluationConfig()
        rng = np.random.default_rng(seed)
        env_steps, records = 0, []
        state = checkpointer.load() if checkpointer is not None else None
        if state is not None:
            env_steps = state["env_steps"]
            records = [EvaluationRecord.from_dict(r) for r in state["records"]]
            rng.bit_generator.state = state["rng"]
            announce_resume(recorder, env_steps, env_steps * 0.01)  # as every method does
        if config.log_file:
            with open(config.log_file, "a") as log:
                log.write(f"{seed} {env_steps} {os.getpid()}\n")

        def evaluate() -> bool:
            loss = math.nan if 0 <= config.nan_at_env_steps <= env_steps else float(rng.random())
            # A fake clock: 10 ms per env step (the study's time estimate reads it).
            record = EvaluationRecord(env_steps, float(rng.random()), -float(env_steps) / 50,
                                      0.0, env_steps * 0.01, evaluation.episodes,
                                      {"critic_loss": loss})
            records.append(record)
            # As OffPolicyRun: record, then checkpoint.
            stop = bool(recorder(record)) if recorder is not None else False
            if checkpointer is not None:
                checkpointer.save({"env_steps": env_steps, "rng": rng.bit_generator.state,
                                   "records": [r.to_dict() for r in records]})
            if (config.crash_once_marker and env_steps > 0
                    and not Path(config.crash_once_marker).exists()):
                Path(config.crash_once_marker).write_text("crashed once\n")
                os._exit(3)
            return stop

        if not records and evaluate():
            return records
        while env_steps < budget_env_steps:
            time.sleep(config.sleep_per_cycle_s)
            env_steps += config.steps_per_cycle
            if config.fail_at_env_steps >= 0 and env_steps >= config.fail_at_env_steps:
                raise RuntimeError(f"planned failure at env step {env_steps}")
            due = env_steps % evaluation.every_env_steps == 0 or env_steps >= budget_env_steps
            if due and evaluate():
                break
        return records


@register_method("fake-steps-b")
class FakeStepsB(FakeSteps):
    """A second name for the double, so a study has two methods to choose between."""

    name = "fake-steps-b"

"""An example third-party method: DDPG + HER with 2 x 64 hidden units.

Everything a method needs is the class below: a frozen config dataclass, whether it
uses demonstrations, whether it resumes from a checkpoint, and ``train``, which returns the
evaluation records. The shared ``OffPolicyRun`` brings the envs, seeds, replay, evaluation
protocol and checkpoints, so the loop is the whole algorithm. The package's
``pyproject.toml`` registers it under the ``railbench.methods`` entry point; ``railbench
leaderboard --method small-ddpg-her`` then trains it under the standard protocol and ranks it.
"""

from __future__ import annotations

import dataclasses

from benchmark.core.config import DDPGConfig
from benchmark.core.training import OffPolicyRun


@dataclasses.dataclass(frozen=True)
class SmallDDPGHERConfig(DDPGConfig):
    """The core's defaults with a narrower network."""

    hidden_sizes: tuple[int, ...] = (64, 64)
    """Widths of the hidden ReLU layers of actor and critic (units)."""


class SmallDDPGHER:
    """DDPG + HER with a 2 x 64 network; no demonstrations."""

    config_type = SmallDDPGHERConfig
    uses_demos = False
    supports_checkpointing = True

    def train(self, env_factory, demos, budget_env_steps, seed, config=None, *,
              evaluation=None, recorder=None, checkpointer=None):
        """Train for ``budget_env_steps`` env steps; the evaluation records."""
        config = config or SmallDDPGHERConfig()
        run = OffPolicyRun(env_factory, budget_env_steps, seed, config, evaluation, recorder,
                           checkpointer)
        run.start()
        while not run.done:
            run.collect_episodes()
            for _ in range(config.updates_per_cycle):
                run.log(run.agent.train_step(run.sample_batch()))
            run.agent.update_targets()
            run.evaluate_if_due()
        return run.finish()

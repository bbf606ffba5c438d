"""DDPG + HER without demonstrations: the RL reference (Andrychowicz et al. 2017).

As OpenAI baselines ``her`` with one worker: an epoch is 50 cycles; a cycle
collects 2 exploratory episodes (Gaussian noise 0.2, random actions with
probability 0.3), feeds the normalisers, runs 40 DDPG updates on batches of
256 HER-relabelled transitions ("future", k = 4) and polyak-averages the
target networks once. All the pieces live in ``benchmark.core``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from benchmark.core.config import DDPGConfig
from benchmark.core.evaluation import EvaluationConfig, EvaluationRecord, Recorder
from benchmark.core.training import Checkpointer, Demos, EnvFactory, OffPolicyRun
from benchmark.methods.registry import register_method

if TYPE_CHECKING:  # optuna is the optional "tune" extra; a trial is only passed in
    import optuna

# ----- config: the core's reference defaults (docs/design.md section 4), nothing added --------
DDPGHERConfig = DDPGConfig


# ----- tuning (benchmark.tune) ---------------------------------------------------------------
def search_space_core(trial: optuna.Trial) -> dict[str, object]:
    """The DDPG core's knobs, searched alike by every DDPG-based method (so none is favoured
    by a better-tuned core): the two Adam learning rates, the batch, the Polyak factor and
    exploration (Gaussian noise, random-action probability; baselines HER: 0.2 and 0.3).
    Every range holds the reference value (docs/design.md section 4)."""
    return {
        "actor_lr": trial.suggest_float("actor_lr", 1e-4, 3e-3, log=True),
        "critic_lr": trial.suggest_float("critic_lr", 1e-4, 3e-3, log=True),
        "batch_size": trial.suggest_categorical("batch_size", [128, 256, 512]),
        "polyak": trial.suggest_float("polyak", 0.9, 0.99),
        "noise_std": trial.suggest_float("noise_std", 0.05, 0.4),
        "random_action_probability": trial.suggest_float("random_action_probability",
                                                         0.0, 0.5),
    }


def search_space(trial: optuna.Trial) -> dict[str, object]:
    """Config overrides of one Optuna trial: the DDPG core (:func:`search_space_core`),
    nothing else (the method adds nothing to it)."""
    return search_space_core(trial)


# ----- train loop ----------------------------------------------------------------------------
@register_method("ddpg-her")
class DDPGHER:
    """DDPG + HER, no demonstrations (``demos`` is ignored)."""

    name = "ddpg-her"
    config_type = DDPGHERConfig
    uses_demos = False
    supports_checkpointing = True
    search_space = staticmethod(search_space)

    def train(self, env_factory: EnvFactory, demos: Demos | None, budget_env_steps: int,
              seed: int, config: DDPGHERConfig | None = None, *,
              evaluation: EvaluationConfig | None = None,
              recorder: Recorder | None = None,
              checkpointer: Checkpointer | None = None) -> list[EvaluationRecord]:
        """Train for ``budget_env_steps`` env steps (rounded up to whole cycles)."""
        config = config or DDPGHERConfig()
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

"""DDPG + HER + behaviour cloning with the Q-filter (Nair et al. 2018).

As the demonstration variant of OpenAI baselines ``her`` (``bc_loss=1,
q_filter=1``): the demonstrations live in their own replay, HER-relabelled
like the agent's; every update trains on the agent's batch (256) with a demo
batch (128) appended. The critic learns from all rows. The actor loss is

    L_pi = w_prm * (-mean_all Q(s,g,pi) + action_l2 * mean_all (pi/max_action)^2)
         + w_bc * sum_{demo rows, Q(s,g,a_demo) > Q(s,g,pi)} |pi(s,g) - a_demo|^2

(baselines' ``prm_loss_weight = 0.001``, ``aux_loss_weight = 0.0078``): the
Q-filter clones a demo action only where the critic judges it better than the
policy's own action, so sub-optimal demos stop pulling once the policy beats them.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import torch

from benchmark.core.config import DDPGConfig
from benchmark.core.ddpg import ActorLoss, ActorLossInputs, deterministic_policy_loss
from benchmark.core.evaluation import EvaluationConfig, EvaluationRecord, Recorder
from benchmark.core.replay import TransitionBatch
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
class DDPGHERBCConfig(DDPGConfig):
    """DDPG + HER defaults plus the demonstration terms of Nair et al. (2018)."""

    demo_batch_size: int = 128
    """Demo transitions appended to each agent batch (rows)."""
    primary_loss_weight: float = 0.001
    """Weight of the DDPG actor loss (baselines' prm_loss_weight)."""
    bc_loss_weight: float = 0.0078
    """Weight of the summed behaviour-cloning loss (baselines' aux_loss_weight)."""
    q_filter: bool = True
    """Clone a demo action only where Q(s,g,a_demo) > Q(s,g,pi(s,g))."""
    relabel_demos: bool = True
    """HER-relabel demo transitions like the agent's (same k); False: original goals only."""
    demos_feed_normalizers: bool = True
    """Initialise the input statistics with the demo transitions (as baselines)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.demo_batch_size < 1:
            raise ValueError(f"config field 'demo_batch_size': must be >= 1; "
                             f"got {self.demo_batch_size}")
        for name in ("primary_loss_weight", "bc_loss_weight"):
            if getattr(self, name) < 0:
                raise ValueError(f"config field {name!r}: must be >= 0; "
                                 f"got {getattr(self, name)}")


# ----- tuning (benchmark.tune) ---------------------------------------------------------------
def search_space(trial: optuna.Trial) -> dict[str, object]:
    """Config overrides of one Optuna trial: the DDPG core as every DDPG-based method
    (``ddpg_her.search_space_core``), the weight of the cloning loss around baselines'
    0.0078 (the primary weight stays 0.001: Adam is nearly invariant to the scale of the
    actor loss, so the ratio is what counts), the Q-filter on or off, and the demo rows per
    batch."""
    from benchmark.methods.ddpg_her import search_space_core

    return {
        **search_space_core(trial),
        "bc_loss_weight": trial.suggest_float("bc_loss_weight", 1e-3, 1e-1, log=True),
        "q_filter": trial.suggest_categorical("q_filter", [True, False]),
        "demo_batch_size": trial.suggest_categorical("demo_batch_size", [32, 64, 128, 256]),
    }


# ----- losses --------------------------------------------------------------------------------
def q_filter_mask(q_demo_action: torch.Tensor, q_policy_action: torch.Tensor) -> torch.Tensor:
    """True where the critic prefers the demonstrated action to the policy's (strictly)."""
    return q_demo_action > q_policy_action


def behaviour_cloning_loss(pi: torch.Tensor, demo_action: torch.Tensor,
                           mask: torch.Tensor) -> torch.Tensor:
    """``sum_{rows in mask} |pi - a_demo|^2`` (a sum, as baselines' cloning loss)."""
    return ((pi - demo_action).square().sum(dim=-1) * mask).sum()


def q_filtered_bc_actor_loss(config: DDPGHERBCConfig) -> ActorLoss:
    """The actor loss of the module docstring, for ``DDPGAgent.train_step``."""

    def actor_loss(inputs: ActorLossInputs) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        primary = deterministic_policy_loss(inputs.q_pi, inputs.pi, inputs.max_action,
                                            inputs.action_l2)
        demo = inputs.batch.is_demo
        keep = (demo & q_filter_mask(inputs.q_data, inputs.q_pi.detach())) if config.q_filter \
            else demo
        scale = inputs.max_action
        bc = behaviour_cloning_loss(inputs.pi / scale, inputs.batch.action / scale, keep)
        loss = config.primary_loss_weight * primary + config.bc_loss_weight * bc
        n_demo = demo.sum().clamp(min=1)
        return loss, {"primary_actor_loss": primary.detach(), "bc_loss": bc.detach(),
                      "q_filter_pass_rate": keep.sum() / n_demo}

    return actor_loss


# ----- train loop ----------------------------------------------------------------------------
@register_method("ddpg-her-bc")
class DDPGHERBC:
    """DDPG + HER + Q-filtered behaviour cloning on demonstrations."""

    name = "ddpg-her-bc"
    config_type = DDPGHERBCConfig
    uses_demos = True
    supports_checkpointing = True
    search_space = staticmethod(search_space)

    def train(self, env_factory: EnvFactory, demos: Demos | None, budget_env_steps: int,
              seed: int, config: DDPGHERBCConfig | None = None, *,
              evaluation: EvaluationConfig | None = None,
              recorder: Recorder | None = None,
              checkpointer: Checkpointer | None = None) -> list[EvaluationRecord]:
        """Train for ``budget_env_steps`` env steps (rounded up to whole cycles)."""
        config = config or DDPGHERBCConfig()
        if demos is None:
            raise ValueError("ddpg-her-bc needs demonstrations")
        demo_episodes = as_episode_arrays(demos)
        run = OffPolicyRun(env_factory, budget_env_steps, seed, config, evaluation, recorder,
                           checkpointer)
        demo_buffer = run.make_buffer(demo_episodes.n_episodes)
        demo_buffer.store(demo_episodes, is_demo=True, permanent=True)
        if not config.relabel_demos:
            demo_buffer.relabel_probability = 0.0
        if config.demos_feed_normalizers:
            run.feed_normalizers(demo_episodes, demo_buffer.n_transitions)
        actor_loss = q_filtered_bc_actor_loss(config)

        run.start()
        while not run.done:
            run.collect_episodes()
            for _ in range(config.updates_per_cycle):
                batch = TransitionBatch.concatenate([
                    run.sample_batch(),
                    demo_buffer.sample(config.demo_batch_size, run.replay_rng),
                ])
                run.log(run.agent.train_step(batch, actor_loss=actor_loss))
            run.agent.update_targets()
            run.evaluate_if_due()
        return run.finish()

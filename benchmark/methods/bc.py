"""BC: behaviour cloning, supervised regression of demonstration actions.

- *Model.* The deterministic goal-conditioned actor of the shared core,
  ``pi(s, g) = max_action * tanh(MLP([s_norm, g_norm]))`` (``benchmark.core.networks.Actor``),
  with input statistics of the training demonstrations (clip 5).
- *Loss.* Mean squared error between ``pi(s, g)`` and the demonstrated action,
  over rows and action components (:func:`bc_loss`), on each transition with
  the goal the demonstration was given (no relabelling).
- *Early stopping.* Whole demonstration episodes are split into training and
  validation sets (transitions of one episode are strongly correlated, so a
  split by transition would leak); after every epoch the validation loss is
  measured, training stops after ``patience`` epochs without improvement
  (:class:`EarlyStopping`) and the weights of the best epoch are kept.
- *Evaluation.* The protocol's test episodes (``benchmark.core.evaluation.Evaluator``),
  once, after training. BC takes no env steps: its single record has
  ``env_steps = 0`` and belongs on a learning curve as a horizontal line.
  ``budget_env_steps`` is accepted for the uniform interface and ignored.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
from typing import TYPE_CHECKING, Literal

import numpy as np
import torch

from benchmark.common.seeding import numpy_generator, torch_generator
from benchmark.core.config import require
from benchmark.core.ddpg import EnvDims
from benchmark.core.evaluation import EvaluationConfig, EvaluationRecord, Evaluator, Recorder
from benchmark.core.networks import Actor
from benchmark.core.normalizer import ObsGoalNormalizer
from benchmark.core.policy import TANH_TORCH, policy_payload
from benchmark.core.replay import EpisodeArrays
from benchmark.core.training import Demos, EnvFactory, as_episode_arrays
from benchmark.methods.registry import register_method

if TYPE_CHECKING:  # optuna is the optional "tune" extra; a trial is only passed in
    import optuna


# ----- config --------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class BCConfig:
    """Behaviour-cloning hyper-parameters."""

    hidden_sizes: tuple[int, ...] = (256, 256, 256)
    """Widths of the hidden ReLU layers of the policy (units; the DDPG actor's)."""
    learning_rate: float = 1e-3
    """Adam learning rate (per minibatch step)."""
    batch_size: int = 256
    """Training transitions per minibatch."""
    max_epochs: int = 500
    """Upper bound on passes over the training transitions."""
    patience: int = 20
    """Epochs without a validation improvement after which training stops."""
    min_improvement: float = 0.0
    """A validation loss counts as an improvement if below best - this (squared action
    units)."""
    validation_fraction: float = 0.2
    """Share of demonstration episodes held out for validation (at least one episode)."""
    norm_clip: float = 5.0
    """Normalised inputs are clipped to [-norm_clip, norm_clip] (units of std)."""
    norm_eps: float = 1e-2
    """Floor of the normaliser's std (input units)."""
    obs_clip: float = 200.0
    """Raw observations and goals are clipped to [-obs_clip, obs_clip] before normalising."""
    torch_threads: int = 1
    """Intra-op threads for torch in the training process (1: one core per run)."""
    matmul_precision: Literal["ieee", "bf16"] = "ieee"
    """float32 matrix products on CPU (as DDPGConfig.matmul_precision); set process-wide."""

    def __post_init__(self) -> None:
        require(len(self.hidden_sizes) > 0 and all(w > 0 for w in self.hidden_sizes),
                 "hidden_sizes", f"need positive widths; got {self.hidden_sizes}")
        for name in ("learning_rate", "norm_clip", "norm_eps", "obs_clip"):
            require(getattr(self, name) > 0, name, f"must be > 0; got {getattr(self, name)}")
        for name in ("batch_size", "max_epochs", "patience", "torch_threads"):
            require(getattr(self, name) >= 1, name, f"must be >= 1; got {getattr(self, name)}")
        require(self.min_improvement >= 0, "min_improvement",
                 f"must be >= 0; got {self.min_improvement}")
        require(0.0 < self.validation_fraction < 1.0, "validation_fraction",
                 f"must be in (0, 1); got {self.validation_fraction}")
        require(self.matmul_precision in ("ieee", "bf16"), "matmul_precision",
                 f"must be 'ieee' or 'bf16'; got {self.matmul_precision!r}")


# ----- tuning (benchmark.tune) ---------------------------------------------------------------
def search_space(trial: optuna.Trial) -> dict[str, object]:
    """Config overrides of one Optuna trial: the Adam learning rate (the reach of the other
    methods'), the width of the hidden layers (at the default depth, so the policy stays
    the DDPG actor's shape), the minibatch, and the epochs: the early-stopping patience and
    the cap on passes."""
    width = trial.suggest_categorical("hidden_width", [64, 128, 256, 512])
    return {
        "learning_rate": trial.suggest_float("learning_rate", 1e-4, 3e-3, log=True),
        "hidden_sizes": [width] * len(BCConfig().hidden_sizes),
        "batch_size": trial.suggest_categorical("batch_size", [64, 128, 256, 512]),
        "patience": trial.suggest_categorical("patience", [10, 20, 40]),
        "max_epochs": trial.suggest_categorical("max_epochs", [250, 500, 1000]),
    }


# ----- pure pieces ---------------------------------------------------------------------------
def bc_loss(predicted: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """``mean((pi(s, g) - a)^2)`` over rows and action components."""
    return (predicted - target).square().mean()


def split_episodes(n_episodes: int, validation_fraction: float,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Random (training, validation) episode indices, sorted; validation holds
    ``max(1, round(fraction * n))`` episodes and training at least one."""
    if n_episodes < 2:
        raise ValueError(f"BC needs at least 2 demonstration episodes for a training/"
                         f"validation split; got {n_episodes}")
    n_validation = min(n_episodes - 1, max(1, round(validation_fraction * n_episodes)))
    order = rng.permutation(n_episodes)
    return np.sort(order[n_validation:]), np.sort(order[:n_validation])


class EarlyStopping:
    """Stop after ``patience`` consecutive epochs whose loss is not below best - min_delta."""

    def __init__(self, patience: int, min_delta: float = 0.0) -> None:
        self.patience = patience
        self.min_delta = min_delta
        self.best_loss = math.inf
        self.best_epoch = -1
        self.epochs_without_improvement = 0
        self.epochs = 0

    def update(self, loss: float) -> bool:
        """Record the next epoch's validation loss; True if it is the new best."""
        epoch = self.epochs
        self.epochs += 1
        if loss < self.best_loss - self.min_delta:
            self.best_loss, self.best_epoch = loss, epoch
            self.epochs_without_improvement = 0
            return True
        self.epochs_without_improvement += 1
        return False

    @property
    def should_stop(self) -> bool:
        """Patience exhausted."""
        return self.epochs_without_improvement >= self.patience


def transitions(episodes: EpisodeArrays, indices: np.ndarray,
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Observations, goals and actions of the chosen episodes, flattened to rows."""
    obs = episodes.observations[indices, :-1]
    return (obs.reshape(-1, obs.shape[-1]),
            episodes.desired_goals[indices].reshape(obs.shape[0] * obs.shape[1], -1),
            episodes.actions[indices].reshape(obs.shape[0] * obs.shape[1], -1))


# ----- train loop ----------------------------------------------------------------------------
class ActorTestPolicy:
    """BC's test policy: the torch actor on normalised inputs; exportable as a policy file
    (:mod:`benchmark.core.policy`, ``tanh-actor/torch``)."""

    def __init__(self, actor: Actor, normalizer: ObsGoalNormalizer, dims: EnvDims,
                 hidden_sizes: tuple[int, ...]) -> None:
        self.actor, self.normalizer, self.dims = actor, normalizer, dims
        self.hidden_sizes = hidden_sizes

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        x = self.normalizer.torch(obs["observation"][None], obs["desired_goal"][None])
        with torch.no_grad():
            return self.actor(x)[0].numpy().astype(np.float32)

    def export(self) -> dict[str, object]:
        n = self.normalizer
        return policy_payload(TANH_TORCH, self.actor, self.hidden_sizes,
                              self.dims, n.obs, n.goal, n.obs_clip)


@register_method("bc")
class BC:
    """Behaviour cloning with held-out early stopping."""

    name = "bc"
    config_type = BCConfig
    uses_demos = True
    supports_checkpointing = False  # no checkpoint: an interrupted fit starts again
    search_space = staticmethod(search_space)

    def train(self, env_factory: EnvFactory, demos: Demos | None, budget_env_steps: int,
              seed: int, config: BCConfig | None = None, *,
              evaluation: EvaluationConfig | None = None,
              recorder: Recorder | None = None) -> list[EvaluationRecord]:
        """Fit the demos, then one evaluation at ``env_steps = 0`` (the budget is unused)."""
        config = config or BCConfig()
        if demos is None:
            raise ValueError("BC needs demonstrations")
        torch.set_num_threads(config.torch_threads)
        torch.backends.mkldnn.matmul.fp32_precision = config.matmul_precision
        start_time = time.perf_counter()
        episodes = as_episode_arrays(demos)
        eval_env = env_factory()
        dims = EnvDims.from_env(eval_env)
        rng = numpy_generator(seed, "method")
        train_index, validation_index = split_episodes(episodes.n_episodes,
                                                       config.validation_fraction, rng)
        train_obs, train_goal, train_action = transitions(episodes, train_index)
        val_obs, val_goal, val_action = transitions(episodes, validation_index)
        normalizer = ObsGoalNormalizer(dims.obs_size, dims.goal_size, config.norm_eps,
                                       config.norm_clip, config.obs_clip)
        normalizer.update(train_obs, train_goal)
        train_inputs = normalizer.torch(train_obs, train_goal)
        val_inputs = normalizer.torch(val_obs, val_goal)
        train_targets = torch.from_numpy(train_action)
        val_targets = torch.from_numpy(val_action)

        policy = Actor(dims.obs_size + dims.goal_size, dims.action_size, config.hidden_sizes,
                       dims.max_action, torch_generator(seed, "network_init"))
        optimizer = torch.optim.Adam(policy.parameters(), lr=config.learning_rate)
        stopping = EarlyStopping(config.patience, config.min_improvement)
        best_state = copy.deepcopy(policy.state_dict())
        updates = 0
        rows = train_inputs.shape[0]
        while stopping.epochs < config.max_epochs and not stopping.should_stop:
            order = torch.from_numpy(rng.permutation(rows))
            for start in range(0, rows, config.batch_size):
                index = order[start:start + config.batch_size]
                loss = bc_loss(policy(train_inputs[index]), train_targets[index])
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
                updates += 1
            with torch.no_grad():
                validation_loss = float(bc_loss(policy(val_inputs), val_targets))
            if stopping.update(validation_loss):
                best_state = copy.deepcopy(policy.state_dict())
        policy.load_state_dict(best_state)
        with torch.no_grad():
            final_train_loss = float(bc_loss(policy(train_inputs), train_targets))
        fit_s = time.perf_counter() - start_time

        test_policy = ActorTestPolicy(policy, normalizer, dims, config.hidden_sizes)

        evaluator = Evaluator(eval_env, seed, evaluation or EvaluationConfig(), recorder,
                              start_time, budget_env_steps=0)
        evaluator.evaluate(0, test_policy, {
            "train_loss": final_train_loss,
            "validation_loss": stopping.best_loss,
            "best_epoch": float(stopping.best_epoch),
            "epochs": float(stopping.epochs),
            "updates": float(updates),
            "train_episodes": float(len(train_index)),
            "validation_episodes": float(len(validation_index)),
            "fit_wall_s": fit_s,
        })
        eval_env.close()
        return list(evaluator.records)


__all__ = ["BC", "BCConfig", "EarlyStopping", "bc_loss", "split_episodes", "transitions"]

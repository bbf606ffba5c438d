"""BC: the loss and early stopping by hand, the split, the record, and a learning check."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest
import torch

import tasks
from benchmark.core.config import config_from_mapping
from benchmark.core.evaluation import EvaluationConfig
from benchmark.core.replay import EpisodeArrays
from benchmark.methods import bc
from benchmark.methods.registry import get_method
from tasks.demonstrator import expert_policy, run_episode


def test_bc_loss_by_hand() -> None:
    predicted = torch.tensor([[0.0, 1.0], [0.5, -0.5]])
    target = torch.tensor([[1.0, 1.0], [0.0, 0.5]])
    # squared errors 1, 0, .25, 1 -> mean over rows and components 2.25 / 4
    assert float(bc.bc_loss(predicted, target)) == pytest.approx(0.5625)
    assert float(bc.bc_loss(target, target)) == 0.0


def test_early_stopping_by_hand() -> None:
    stopping = bc.EarlyStopping(patience=2)
    improved = [stopping.update(loss) for loss in (1.0, 0.8, 0.9)]
    assert improved == [True, True, False] and not stopping.should_stop
    assert not stopping.update(0.8)  # equal to the best is no improvement
    assert stopping.should_stop
    assert (stopping.best_epoch, stopping.best_loss, stopping.epochs) == (1, 0.8, 4)


def test_early_stopping_min_delta_and_reset() -> None:
    stopping = bc.EarlyStopping(patience=2, min_delta=0.05)
    stopping.update(1.0)
    assert not stopping.update(0.96)  # better, but by less than min_delta
    assert stopping.update(0.9)  # an improvement resets the count
    assert stopping.epochs_without_improvement == 0 and stopping.best_epoch == 2


def test_split_is_by_whole_episodes() -> None:
    train, validation = bc.split_episodes(10, 0.2, np.random.default_rng(0))
    assert len(validation) == 2 and len(train) == 8
    assert sorted([*train, *validation]) == list(range(10))
    train, validation = bc.split_episodes(2, 0.01, np.random.default_rng(0))
    assert len(train) == len(validation) == 1  # at least one episode on each side
    with pytest.raises(ValueError, match="at least 2"):
        bc.split_episodes(1, 0.2, np.random.default_rng(0))


def test_transitions_pair_each_step_with_its_goal_and_action() -> None:
    n, horizon = 3, 4
    observations = np.arange(n * (horizon + 1), dtype=np.float32).reshape(n, horizon + 1, 1)
    episodes = EpisodeArrays(observations, observations.copy(), observations[:, :-1] + 100,
                             observations[:, :-1] + 1000)
    obs, goal, action = bc.transitions(episodes, np.array([2, 0]))
    assert obs.shape == (2 * horizon, 1)
    np.testing.assert_array_equal(obs[:, 0], [10, 11, 12, 13, 0, 1, 2, 3])  # no final states
    np.testing.assert_array_equal(goal[:, 0], obs[:, 0] + 100)
    np.testing.assert_array_equal(action[:, 0], obs[:, 0] + 1000)


def test_config_validation_names_the_field() -> None:
    with pytest.raises(ValueError, match="validation_fraction"):
        bc.BCConfig(validation_fraction=1.0)
    with pytest.raises(ValueError, match="patience"):
        config_from_mapping(bc.BCConfig, {"patience": 0})


def _reach_demos(n: int) -> list[dict[str, np.ndarray]]:
    env = tasks.make("Reach")
    return [run_episode(env, expert_policy("Reach"), seed=1000 + i) for i in range(n)]


def test_bc_record_is_at_env_step_zero_and_deterministic() -> None:
    method = get_method("bc")
    assert method.name == "bc" and method.uses_demos and method.config_type is bc.BCConfig
    demos = _reach_demos(4)
    config = dataclasses.replace(bc.BCConfig(), hidden_sizes=(32,), max_epochs=5, patience=2)
    seen = []
    evaluation = EvaluationConfig(every_env_steps=100, episodes=2)
    records = method.train(lambda: tasks.make("Reach"), demos, 10_000, 3, config,
                           evaluation=evaluation, recorder=seen.append)
    assert len(records) == 1 and seen == records
    record = records[0]
    assert record.env_steps == 0 and record.episodes == 2
    diagnostics = record.diagnostics
    assert {"train_loss", "validation_loss", "best_epoch", "epochs"} <= set(diagnostics)
    assert diagnostics["train_episodes"] == 3 and diagnostics["validation_episodes"] == 1
    # Early stopping keeps the best epoch's weights and stops patience epochs after it.
    assert diagnostics["epochs"] == min(5, diagnostics["best_epoch"] + 1 + 2)
    again = method.train(lambda: tasks.make("Reach"), demos, 0, 3, config,
                         evaluation=evaluation)
    strip = {"fit_wall_s"}
    assert again[0].success_rate == record.success_rate
    assert {k: v for k, v in again[0].diagnostics.items() if k not in strip} == \
        {k: v for k, v in diagnostics.items() if k not in strip}


def test_bc_needs_demos() -> None:
    with pytest.raises(ValueError, match="demonstrations"):
        bc.BC().train(lambda: tasks.make("Reach"), None, 0, 0)


@pytest.mark.slow
def test_bc_learns_reach_from_fifty_expert_demos() -> None:
    """Learning check: measured 1.0 success (50 test episodes), ~40 epochs, 5-15 s."""
    start = time.perf_counter()
    records = get_method("bc").train(lambda: tasks.make("Reach"), _reach_demos(50), 0, 0,
                                     evaluation=EvaluationConfig(episodes=50))
    wall_s = time.perf_counter() - start
    record = records[0]
    print(f"\nReach bc seed 0: success {record.success_rate}; {record.diagnostics}; "
          f"{wall_s:.1f} s wall")
    assert record.success_rate >= 0.8
    assert record.diagnostics["validation_loss"] < 0.01


def test_bc_evaluates_the_weights_of_its_best_validation_epoch(monkeypatch) -> None:
    # The policy BC evaluates, run again on the validation transitions (the same split,
    # from the run's "method" stream), must score the best validation loss of the fit,
    # not the loss of the last epoch it trained.
    from benchmark.common.seeding import numpy_generator

    evaluated = []

    class CapturingEvaluator(bc.Evaluator):
        def evaluate(self, env_steps, policy, diagnostics=None):
            evaluated.append(policy)
            return super().evaluate(env_steps, policy, diagnostics)

    monkeypatch.setattr(bc, "Evaluator", CapturingEvaluator)
    demos = _reach_demos(4)
    config = dataclasses.replace(bc.BCConfig(), hidden_sizes=(32,), max_epochs=60, patience=3,
                                 learning_rate=3e-2, batch_size=32)
    seed = 5
    records = bc.BC().train(lambda: tasks.make("Reach"), demos, 0, seed, config,
                            evaluation=EvaluationConfig(episodes=1))
    diagnostics = records[0].diagnostics
    # Training went on past the best epoch, so the last weights are not the best ones.
    assert diagnostics["epochs"] == diagnostics["best_epoch"] + 1 + 3 < 60
    episodes = EpisodeArrays.from_episodes(demos)
    _, validation = bc.split_episodes(4, config.validation_fraction,
                                      numpy_generator(seed, "method"))
    obs, goal, action = bc.transitions(episodes, validation)
    (policy,) = evaluated
    predicted = np.stack([policy({"observation": o, "desired_goal": g})
                          for o, g in zip(obs, goal, strict=True)])
    loss = float(np.mean((predicted - action) ** 2))
    assert loss == pytest.approx(diagnostics["validation_loss"], rel=1e-5)


@pytest.mark.parametrize(("field", "bad", "good", "message"), [
    ("hidden_sizes", (), (1,), "need positive widths; got ()"),
    ("hidden_sizes", (4, 0), (4, 1), "need positive widths; got (4, 0)"),
    ("learning_rate", 0.0, 1e-9, "must be > 0; got 0.0"),
    ("norm_clip", 0.0, 0.1, "must be > 0; got 0.0"),
    ("norm_eps", 0.0, 1e-9, "must be > 0; got 0.0"),
    ("obs_clip", 0.0, 0.5, "must be > 0; got 0.0"),
    ("batch_size", 0, 1, "must be >= 1; got 0"),
    ("max_epochs", 0, 1, "must be >= 1; got 0"),
    ("patience", 0, 1, "must be >= 1; got 0"),
    ("torch_threads", 0, 1, "must be >= 1; got 0"),
    ("min_improvement", -0.1, 0.0, "must be >= 0; got -0.1"),
    ("validation_fraction", 0.0, 0.01, "must be in (0, 1); got 0.0"),
    ("validation_fraction", 1.0, 0.99, "must be in (0, 1); got 1.0"),
    ("matmul_precision", "fp16", "bf16", "must be 'ieee' or 'bf16'; got 'fp16'"),
])
def test_config_bounds_and_messages(field, bad, good, message) -> None:
    with pytest.raises(ValueError) as error:
        bc.BCConfig(**{field: bad})
    assert str(error.value) == f"config field {field!r}: {message}"
    assert getattr(bc.BCConfig(**{field: good}), field) == good


def test_config_defaults() -> None:
    config = bc.BCConfig()
    assert (config.hidden_sizes, config.learning_rate, config.batch_size, config.max_epochs,
            config.patience, config.min_improvement, config.validation_fraction,
            config.norm_clip, config.norm_eps, config.obs_clip, config.torch_threads,
            config.matmul_precision) == ((256, 256, 256), 1e-3, 256, 500, 20, 0.0, 0.2, 5.0,
                                         1e-2, 200.0, 1, "ieee")


def test_early_stopping_starts_empty_and_counts_epochs() -> None:
    stopping = bc.EarlyStopping(patience=1)
    assert (stopping.best_loss, stopping.best_epoch, stopping.epochs,
            stopping.epochs_without_improvement) == (math.inf, -1, 0, 0)
    assert not stopping.should_stop
    assert stopping.update(5.0) and stopping.best_epoch == 0
    assert not stopping.update(6.0) and stopping.should_stop
    assert stopping.epochs_without_improvement == 1 and stopping.epochs == 2
    exactly = bc.EarlyStopping(patience=3, min_delta=0.5)
    exactly.update(1.0)
    assert not exactly.update(0.5)  # best - min_delta is not below best - min_delta
    assert exactly.update(0.49)


def test_split_sizes_by_hand() -> None:
    # round(0.25 * 10) = 2 validation episodes (not 3); round(0.35 * 10) = 4; 0.99 of 5
    # would leave no training episode: 4 validation, 1 training.
    for n, fraction, n_validation in ((10, 0.25, 2), (10, 0.35, 4), (5, 0.99, 4), (3, 0.1, 1)):
        train, validation = bc.split_episodes(n, fraction, np.random.default_rng(1))
        assert (len(train), len(validation)) == (n - n_validation, n_validation)
        assert list(train) == sorted(train) and list(validation) == sorted(validation)
    # The validation episodes are the first of one permutation of the generator.
    order = np.random.default_rng(2).permutation(6)
    train, validation = bc.split_episodes(6, 0.5, np.random.default_rng(2))
    np.testing.assert_array_equal(validation, np.sort(order[:3]))
    np.testing.assert_array_equal(train, np.sort(order[3:]))
    with pytest.raises(ValueError, match=r"^BC needs at least 2 demonstration episodes for a "
                                         r"training/validation split; got 1$"):
        bc.split_episodes(1, 0.5, np.random.default_rng(0))


def _captured_fit(monkeypatch, config: bc.BCConfig, seed: int = 2, n_demos: int = 3):
    """Train BC on Reach demos; returns its record, the fitted Actor, the evaluated policy
    and the (train, validation) transitions of its split."""
    from benchmark.common.seeding import numpy_generator

    actors, policies = [], []

    class CapturingActor(bc.Actor):
        def __init__(self, *args, **kwargs) -> None:
            super().__init__(*args, **kwargs)
            actors.append(self)

    class CapturingEvaluator(bc.Evaluator):
        def evaluate(self, env_steps, policy, diagnostics=None):
            policies.append(policy)
            return super().evaluate(env_steps, policy, diagnostics)

    monkeypatch.setattr(bc, "Actor", CapturingActor)
    monkeypatch.setattr(bc, "Evaluator", CapturingEvaluator)
    demos = _reach_demos(n_demos)
    (record,) = bc.BC().train(lambda: tasks.make("Reach"), demos, 0, seed, config,
                              evaluation=EvaluationConfig(episodes=1))
    episodes = EpisodeArrays.from_episodes(demos)
    train, validation = bc.split_episodes(n_demos, config.validation_fraction,
                                          numpy_generator(seed, "method"))
    (actor,) = actors
    (policy,) = policies
    return record, actor, policy, bc.transitions(episodes, train), \
        bc.transitions(episodes, validation)


def test_bc_inputs_follow_the_config_and_losses_are_the_fitted_policys(monkeypatch) -> None:
    from benchmark.core.normalizer import ObsGoalNormalizer

    config = dataclasses.replace(bc.BCConfig(), hidden_sizes=(16,), max_epochs=3, patience=5,
                                 batch_size=149, norm_clip=1.5, norm_eps=0.05, obs_clip=0.3)
    record, actor, policy, (obs, goal, action), (val_obs, val_goal, _) = _captured_fit(
        monkeypatch, config, n_demos=4)
    # The inputs: statistics of the training transitions, clipped as configured.
    normalizer = ObsGoalNormalizer(obs.shape[-1], goal.shape[-1], 0.05, 1.5, 0.3)
    normalizer.update(obs, goal)
    with torch.no_grad():
        expected = actor(normalizer.torch(val_obs[:5], val_goal[:5])).numpy()
        train_loss = float(bc.bc_loss(actor(normalizer.torch(obs, goal)),
                                      torch.from_numpy(action)))
    got = np.stack([policy({"observation": o, "desired_goal": g})
                    for o, g in zip(val_obs[:5], val_goal[:5], strict=True)])
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-6)
    diagnostics = record.diagnostics
    assert diagnostics["train_loss"] == pytest.approx(train_loss, rel=1e-5)
    # 3 training episodes of 50 steps: 150 rows, minibatches of 149 -> 2 updates an epoch.
    assert obs.shape[0] == 150
    assert diagnostics["updates"] == 2 * diagnostics["epochs"] == 6


def test_bc_takes_adam_steps_of_its_learning_rate(monkeypatch) -> None:
    from benchmark.common.seeding import torch_generator

    config = dataclasses.replace(bc.BCConfig(), hidden_sizes=(16,), max_epochs=1,
                                 batch_size=1000, learning_rate=0.02)
    record, actor, _, (obs, goal, _), _ = _captured_fit(monkeypatch, config, seed=3)
    fresh = bc.Actor(obs.shape[-1] + goal.shape[-1], 4, (16,), 1.0,
                     torch_generator(3, "network_init"))
    moved = max((p - q).abs().max().item()
                for p, q in zip(actor.parameters(), fresh.parameters(), strict=True))
    assert record.diagnostics["updates"] == 1
    assert moved == pytest.approx(0.02, rel=0.05)  # Adam's first step: about lr per weight


def test_bc_min_improvement_reaches_early_stopping(monkeypatch) -> None:
    # No later epoch beats the first by a whole squared action unit: stop after patience.
    config = dataclasses.replace(bc.BCConfig(), hidden_sizes=(16,), max_epochs=50,
                                 patience=2, learning_rate=1e-2, batch_size=32)
    record, *_ = _captured_fit(monkeypatch, config)
    assert record.diagnostics["best_epoch"] > 0  # without a margin, later epochs improve
    strict = dataclasses.replace(config, min_improvement=1.0)
    record, *_ = _captured_fit(monkeypatch, strict)
    assert (record.diagnostics["best_epoch"], record.diagnostics["epochs"]) == (0.0, 3.0)
    with pytest.raises(ValueError, match=r"^BC needs demonstrations$"):
        bc.BC().train(lambda: tasks.make("Reach"), None, 0, 0)


def test_bc_training_loop_by_hand(monkeypatch) -> None:
    # One epoch re-done by hand: the Actor from the run's init stream, the minibatches of one
    # permutation of the method stream (drawn after the split), Adam at the config's rate.
    from benchmark.common.seeding import numpy_generator, torch_generator
    from benchmark.core.normalizer import ObsGoalNormalizer

    config = dataclasses.replace(bc.BCConfig(), hidden_sizes=(8,), max_epochs=1,
                                 batch_size=60, learning_rate=0.01)
    record, actor, _, (obs, goal, action), _ = _captured_fit(monkeypatch, config, seed=4,
                                                            n_demos=4)
    rng = numpy_generator(4, "method")
    bc.split_episodes(4, config.validation_fraction, rng)
    order = torch.from_numpy(rng.permutation(len(obs)))
    normalizer = ObsGoalNormalizer(obs.shape[-1], goal.shape[-1], config.norm_eps,
                                   config.norm_clip, config.obs_clip)
    normalizer.update(obs, goal)
    inputs, targets = normalizer.torch(obs, goal), torch.from_numpy(action)
    mine = bc.Actor(inputs.shape[-1], 4, (8,), 1.0, torch_generator(4, "network_init"))
    optimizer = torch.optim.Adam(mine.parameters(), lr=0.01)
    for start in range(0, len(obs), 60):  # 150 rows: 60, 60, 30
        index = order[start:start + 60]
        loss = bc.bc_loss(mine(inputs[index]), targets[index])
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    for a, b in zip(actor.parameters(), mine.parameters(), strict=True):
        torch.testing.assert_close(a, b)
    assert record.diagnostics["updates"] == 3


def test_bc_evaluates_on_the_final_seeds_after_its_fit(monkeypatch) -> None:
    from benchmark.core.evaluation import evaluation_seeds, run_test_episodes

    config = dataclasses.replace(bc.BCConfig(), hidden_sizes=(8,), max_epochs=1)
    evaluation = EvaluationConfig(episodes=1, final_episodes=2)

    class Capturing(bc.Evaluator):
        def evaluate(self, env_steps, policy, diagnostics=None):
            captured.append(policy)
            return super().evaluate(env_steps, policy, diagnostics)

    captured = []
    monkeypatch.setattr(bc, "Evaluator", Capturing)
    (record,) = bc.BC().train(lambda: tasks.make("Reach"), _reach_demos(2), 0, 6, config,
                              evaluation=evaluation)
    assert record.episodes == 2  # the budget (0 env steps) is reached: the final protocol
    env = tasks.make("Reach")
    summary = run_test_episodes(env, captured[0], evaluation_seeds(6, 2))
    env.close()
    assert record.mean_final_distance == summary.mean_final_distance
    fit = record.diagnostics["fit_wall_s"]
    assert 0.0 < fit <= record.wall_s < 600.0  # both timed from the start of the fit
    action = captured[0]({"observation": np.zeros(10), "desired_goal": np.zeros(3)})
    assert action.dtype == np.float32 and action.shape == (4,)

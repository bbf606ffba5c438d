"""Each method's sampled configurations under the halving protocol
(benchmark.tune.halving.method_sampler_seed, sample_trials), in this process: the pinned
sampler seeds and first draws of the committed protocol, and the draws as a pure function
of (protocol, method). The in-process counterpart of test_tune_halving.py's
test_a_methods_sampler_seed_is_the_same_in_every_process (two other processes, other hash
salts), which the mutation run leaves out (benchmark.measure.mutation_targets
HALVING_PROCESSES): a pinned value that this process reproduces is one that any process
reproduces, since no salted ``hash()`` can give the same value under every salt."""

from __future__ import annotations

import importlib.util
import random
from pathlib import Path

import numpy as np
import pytest

from benchmark.tune import halving
from benchmark.tune.search import reference_params

pytestmark = pytest.mark.skipif(importlib.util.find_spec("optuna") is None,
                                reason="needs the 'tune' extra (optuna)")

COMMITTED = "ablations/tuning.toml"


def test_the_committed_sampler_seeds_are_pinned() -> None:
    """The seeds the committed search drew from (seed 42000 and sha256 of the method's
    name, mixed by SeedSequence): a change would redraw every method's configurations."""
    assert [halving.method_sampler_seed(42000, m) for m in ("rail", "ddpg-her-bc", "gail")] \
        == [3664468386, 3347141078, 1416541201]
    assert halving.method_sampler_seed(42000, "bc") == 3724801056
    assert halving.method_sampler_seed(7, "rail") != halving.method_sampler_seed(7, "gail")
    assert halving.method_sampler_seed(7, "rail") != halving.method_sampler_seed(8, "rail")


def test_the_committed_first_draws_are_pinned() -> None:
    """Trial 1 of rail and of bc under the committed file, as drawn when the search ran:
    the draws behind the committed tuned files, redrawn alike in any process."""
    protocol = halving.load_halving_protocol(COMMITTED)
    rail = halving.sample_trials(protocol, "rail")[1]
    assert rail.number == 1 and not rail.reference
    assert rail.params == {
        "actor_lr": 0.00013880307532922862, "critic_lr": 0.002300604759332392,
        "batch_size": 128, "polyak": 0.9012503225297203, "noise_std": 0.14019361436622318,
        "random_action_probability": 0.19107893474768672,
        "discriminator.lr": 0.001848904635139824,
        "discriminator.gradient_penalty_coef": 9.24425570959813,
        "imitation_weight_max": 0.7034129173728987,
        "imitation_weight_min": 0.2767641125006714, "demo_batch_size": 64}
    assert rail.overrides["discriminator"] == {
        "hidden_sizes": [256, 256], "lr": 0.001848904635139824, "batch_size": 256,
        "gradient_penalty": "wgan-gp", "gradient_penalty_coef": 9.24425570959813}
    bc = halving.sample_trials(protocol, "bc")
    assert bc[1].params == {"hidden_width": 128, "learning_rate": 0.0001906624806010235,
                            "batch_size": 256, "patience": 40, "max_epochs": 250}
    assert bc[1].overrides == {"learning_rate": 0.0001906624806010235,
                               "hidden_sizes": [128, 128, 128], "batch_size": 256,
                               "patience": 40, "max_epochs": 250}


def test_trial_zero_is_the_reference_parameters() -> None:
    """Trial 0 is the method's defaults in the searched fields (never sampled): its Optuna
    parameters and the config overrides they give, JSON-plain (lists, not tuples) as the
    search's state file compares them on a resume."""
    protocol = halving.load_halving_protocol(COMMITTED)
    trials = halving.sample_trials(protocol, "bc")
    assert trials[0].reference and trials[0].number == 0
    assert trials[0].params == reference_params("bc") == {
        "hidden_width": 256, "learning_rate": 0.001, "batch_size": 256, "patience": 20,
        "max_epochs": 500}
    assert trials[0].overrides == {"learning_rate": 0.001, "hidden_sizes": [256, 256, 256],
                                   "batch_size": 256, "patience": 20, "max_epochs": 500}
    assert [t.number for t in trials] == list(range(protocol.sampled + 1))
    assert all(isinstance(t.overrides["hidden_sizes"], list) for t in trials)
    assert all(isinstance(t, halving.Trial) for t in trials)


def test_the_draws_are_a_function_of_the_protocol_and_the_method_only(tmp_path: Path) -> None:
    """The same (protocol, method) draws the same trials whatever was drawn before, in any
    order, under any global seeding; another sampler seed in the file draws others."""
    protocol = halving.load_halving_protocol(COMMITTED)
    first = halving.sample_trials(protocol, "rail")
    random.seed(1)
    np.random.seed(2)  # the global states the draws must not depend on
    halving.sample_trials(protocol, "gail")
    again = halving.sample_trials(halving.load_halving_protocol(COMMITTED), "rail")
    assert again == first
    copy = tmp_path / "tuning.toml"
    copy.write_text(Path(COMMITTED).read_text().replace("seed = 42000", "seed = 42001"))
    other = halving.sample_trials(halving.load_halving_protocol(copy), "rail")
    assert other[0] == first[0]  # the reference is not drawn
    assert all(a.params != b.params for a, b in zip(other[1:], first[1:], strict=True))

"""The seeds of a run and of a demonstration dataset (benchmark.common.seeding).

The pinned values were computed with the code before the seeding moved into its own module
(``benchmark/evaluation.py`` and ``tasks/datasets.py`` of commit 1118d39): committed dataset
checksums and run curves depend on every one of them, so a change here is a change of the
benchmark's numbers, not a refactoring.
"""

from __future__ import annotations

import numpy as np
import pytest

from benchmark.common.seeding import (
    SEED_STREAMS,
    demo_episode_seeds,
    evaluation_seeds,
    numpy_generator,
    seed_sequence,
    torch_generator,
    training_episode_seed,
)


def test_run_seeds_are_pinned() -> None:
    assert [training_episode_seed(0, i) for i in range(3)] == [
        1317536309490288386, 7449029282396566744, 6732180131098485628]
    assert training_episode_seed(3, 7) == 3152296527247711946
    assert evaluation_seeds(0, 3) == [5769891174451087231, 1328479793581247105,
                                      4623916464444550639]
    assert evaluation_seeds(5, 2) == [8444537220502093073, 3957388625231936293]
    assert seed_sequence(2, "replay", 4).generate_state(2, np.uint32).tolist() == [
        2325750675, 3072559859]


def test_stream_generators_are_pinned() -> None:
    numpy_draws = {"train_episodes": [3445585646, 4049885951],
                   "eval_episodes": [2843493045, 2908538353],
                   "network_init": [2819132514, 3600347165],
                   "exploration": [3833089861, 1565229677],
                   "replay": [751395872, 2804495858],
                   "method": [335180553, 1126540447]}
    torch_seeds = {"train_episodes": 8668861027912758289, "eval_episodes": 4881901421217228719,
                   "network_init": 7229315352737646089, "exploration": 4015017263998684094,
                   "replay": 7508690062645855993, "method": 4929794538516048286}
    assert set(numpy_draws) == set(torch_seeds) == set(SEED_STREAMS)
    for stream in SEED_STREAMS:
        assert numpy_generator(0, stream).integers(0, 2**32, 2).tolist() == \
            numpy_draws[stream], stream
        assert torch_generator(0, stream).initial_seed() == torch_seeds[stream], stream
    assert torch_generator(7, "method").initial_seed() == 714302880020520422


def test_demo_episode_seeds_are_pinned() -> None:
    seeds = demo_episode_seeds(0, 3)
    assert [(env_seed, np.random.default_rng(sequence).integers(0, 2**32, 2).tolist())
            for env_seed, sequence in seeds] == [
        (4088532484, [2562720165, 1566817389]), (3953331965, [1718594616, 2530498877]),
        (1961512366, [874311214, 1258211491])]
    assert [env_seed for env_seed, _ in demo_episode_seeds(7, 2)] == [393969088, 75971499]


def test_training_and_evaluation_seeds_are_disjoint_and_reproducible() -> None:
    train = {training_episode_seed(3, i) for i in range(5000)}
    test = set(evaluation_seeds(3, 200))
    assert len(train) == 5000 and len(test) == 200
    assert not train & test
    assert all(seed % 2 == 0 for seed in train) and all(seed % 2 == 1 for seed in test)
    assert evaluation_seeds(3, 5) == evaluation_seeds(3, 20)[:5]  # prefix-stable
    assert evaluation_seeds(3, 5) != evaluation_seeds(4, 5)
    assert training_episode_seed(3, 7) == training_episode_seed(3, 7)
    # ... and across run seeds: no training seed of run 4 is a test seed of run 3
    assert not {training_episode_seed(4, i) for i in range(5000)} & test


def test_streams_are_independent_of_each_other() -> None:
    a = numpy_generator(0, "replay").random(4)
    b = numpy_generator(0, "exploration").random(4)
    assert not np.allclose(a, b)
    np.testing.assert_array_equal(a, numpy_generator(0, "replay").random(4))
    with pytest.raises(ValueError, match="unknown seed stream"):
        numpy_generator(0, "nope")


def test_demo_episode_seeds_come_from_one_seed_sequence() -> None:
    seeds = demo_episode_seeds(0, 4)
    env_seeds = [env_seed for env_seed, _ in seeds]
    assert len(set(env_seeds)) == 4
    assert env_seeds == [env_seed for env_seed, _ in demo_episode_seeds(0, 4)]
    assert env_seeds != [env_seed for env_seed, _ in demo_episode_seeds(1, 4)]
    with pytest.raises(ValueError, match="seed must be an integer >= 0"):
        demo_episode_seeds(-1, 2)

"""Every seed of the benchmark, derived from a root seed with ``numpy.random.SeedSequence``.

Two schemes, one per kind of root seed; neither depends on execution order, executor or
how many items are asked for (item i is the same whatever the count):

- **A run** (root seed = the run seed; ``benchmark.evaluation``, ``benchmark.core``,
  ``benchmark.methods``). One stream per purpose, ``SeedSequence(run_seed,
  spawn_key=(SEED_STREAMS[stream], *index))``: numpy and torch generators of the streams
  (:func:`numpy_generator`, :func:`torch_generator`), and one key per episode for the env
  reset seeds. Training episode seeds are even and test episode seeds odd
  (:func:`training_episode_seed`, :func:`evaluation_seeds`): the two sets are disjoint by
  construction, across run seeds too. Run seeds from :data:`TUNING_SEED_MIN` on belong to
  tuning.
- **A demonstration dataset** (root seed = the dataset seed; ``benchmark.demos.datasets``):
  ``SeedSequence(seed).spawn(n_episodes)[i].spawn(2)`` gives episode i its env reset seed
  and the seed sequence of its degradation RNG (:func:`demo_episode_seeds`,
  :data:`DEMO_SEEDING`, recorded in every dataset's metadata).

These derivations decide committed numbers (dataset checksums, run curves): a change here
changes them. ``tests/common/test_seeding.py`` pins derived values.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import torch

# ----- the streams of a run ------------------------------------------------------------------
SEED_STREAMS: dict[str, int] = {
    "train_episodes": 0,
    "eval_episodes": 1,
    "network_init": 2,
    "exploration": 3,
    "replay": 4,
    "method": 5,
}
"""Spawn key of each random stream of a run (a new purpose takes a new key; never reuse)."""


TUNING_SEED_MIN = 10_000
"""Run seeds from here on belong to tuning; evaluation studies use seeds below it."""


def _stream_key(stream: str) -> int:
    try:
        return SEED_STREAMS[stream]
    except KeyError:
        raise ValueError(f"unknown seed stream {stream!r}; known: {sorted(SEED_STREAMS)}") \
            from None


def seed_sequence(run_seed: int, stream: str, *index: int) -> np.random.SeedSequence:
    """The SeedSequence of a stream (and optional sub-index) of a run."""
    return np.random.SeedSequence(run_seed, spawn_key=(_stream_key(stream), *index))


def numpy_generator(run_seed: int, stream: str) -> np.random.Generator:
    """A numpy Generator for one stream of a run."""
    return np.random.default_rng(seed_sequence(run_seed, stream))


def torch_generator(run_seed: int, stream: str) -> torch.Generator:
    """A torch CPU Generator for one stream of a run."""
    import torch

    state = seed_sequence(run_seed, stream).generate_state(1, np.uint64)[0]
    return torch.Generator().manual_seed(int(state) & 0x7FFF_FFFF_FFFF_FFFF)


def _episode_seed(run_seed: int, stream: str, index: int, parity: int) -> int:
    state = seed_sequence(run_seed, stream, index).generate_state(1, np.uint64)[0]
    return (int(state) >> 2) * 2 + parity  # 62-bit, with the stream's parity


def training_episode_seed(run_seed: int, episode_index: int) -> int:
    """Env reset seed of the ``episode_index``-th training episode of a run (even)."""
    return _episode_seed(run_seed, "train_episodes", episode_index, 0)


def evaluation_seeds(run_seed: int, episodes: int) -> list[int]:
    """Env reset seeds of the test episodes of a run (odd, so disjoint from training)."""
    return [_episode_seed(run_seed, "eval_episodes", i, 1) for i in range(episodes)]


# ----- the episodes of a demonstration dataset -----------------------------------------------
DEMO_SEEDING = ("numpy.random.SeedSequence(seed).spawn(n_episodes)[i].spawn(2) -> "
                "(env seed: generate_state(1, uint32)[0], degradation rng: default_rng)")
"""How a dataset's per-episode seeds derive from its root seed (recorded in its metadata)."""


def demo_episode_seeds(seed: int, n_episodes: int) -> list[tuple[int, np.random.SeedSequence]]:
    """Per episode of a dataset: the env reset seed and the seed sequence of its degradation
    RNG (:data:`DEMO_SEEDING`)."""
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0; got {seed!r}")
    seeds = []
    for episode in np.random.SeedSequence(seed).spawn(n_episodes):
        env_sequence, policy_sequence = episode.spawn(2)
        seeds.append((int(env_sequence.generate_state(1, np.uint32)[0]), policy_sequence))
    return seeds

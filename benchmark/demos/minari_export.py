"""The demonstration datasets as Minari datasets, the field's standard offline format.

``railbench demos export --format minari --out DIR`` writes each task x level dataset of
:mod:`benchmark.demos.datasets` (from the cache, generated on first use) as the Minari
dataset ``railbench/<task>/<level>-v0`` under ``DIR`` (a Minari datasets folder: set
``MINARI_DATASETS_PATH=DIR`` and ``minari.load_dataset("railbench/Push/poor-v0")`` reads
it). Datasets of another size or seed than the studies' (100 episodes, seed 0) are named
``<level>-n<episodes>-s<seed>-v0``.

Each episode is the ``.npz`` episode as it is: observations as the goal env's dict
(``observation``, ``achieved_goal``, ``desired_goal``, T + 1 entries each), the T actions
and rewards, ``infos["is_success"]`` per step (T + 1 entries, the reset's False first, as
Minari stores infos), no termination, truncation at the 50-step time limit, and the env
seed the episode was reset with. The dataset's metadata carries the level, its measured
success (with its Wilson 95% interval), the commit and generator hash that produced the
``.npz`` and its checksum, and the env id (``railbench/<task>-v0``, whose spec Minari
records, so ``dataset.recover_environment()`` works where ``tasks`` is imported).

The hdf5 backend (Minari's default) needs the ``minari`` extra:
``pip install -c constraints.txt -e ".[minari]"``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import tempfile
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmark.common.extras import require_extra

NAMESPACE = "railbench"
"""The Minari namespace of every exported dataset."""
DEFAULT_EPISODES = 100
DEFAULT_SEED = 0
"""The studies' datasets (``demo_episodes``, ``demo_seed`` of ablations/*.toml): their
Minari ids carry no size or seed."""
EXTRA = "minari"
METADATA_PREFIX = "railbench_"
"""The prefix of the metadata keys this module adds to Minari's own."""


def require_minari() -> Any:
    """The ``minari`` module, or :class:`benchmark.common.extras.MissingExtraError` naming
    the extra and its install command: h5py (its hdf5 backend) and Minari are both checked
    before anything runs, so a missing one never surfaces deep inside Minari."""
    require_extra("h5py", EXTRA, "the hdf5 backend of the Minari export")
    return require_extra("minari", EXTRA)


def dataset_id(task: str, level: str, episodes: int = DEFAULT_EPISODES,
               seed: int = DEFAULT_SEED) -> str:
    """``railbench/<task>/<level>-v0``, or ``.../<level>-n<episodes>-s<seed>-v0``."""
    name = level if (episodes, seed) == (DEFAULT_EPISODES, DEFAULT_SEED) \
        else f"{level}-n{episodes}-s{seed}"
    return f"{NAMESPACE}/{task}/{name}-v0"


def episode_buffers(dataset: Any) -> list[Any]:
    """The episodes of a :class:`benchmark.demos.datasets.DemoDataset` as Minari
    ``EpisodeBuffer`` objects (the arrays as they are; see the module docstring)."""
    from minari.data_collector.episode_buffer import EpisodeBuffer

    arrays = dataset.arrays
    steps = arrays["actions"].shape[1]
    buffers = []
    for index in range(dataset.n_episodes):
        truncations = np.zeros(steps, dtype=bool)
        truncations[-1] = True  # the time limit ends every episode
        buffers.append(EpisodeBuffer(
            id=index, seed=int(arrays["env_seeds"][index]),
            observations={"observation": arrays["observations"][index],
                          "achieved_goal": arrays["achieved_goals"][index],
                          "desired_goal": arrays["desired_goals"][index]},
            actions=arrays["actions"][index],
            rewards=arrays["rewards"][index],  # arrays, not lists: dtypes kept (float32)
            terminations=np.zeros(steps, dtype=bool),
            truncations=truncations,
            infos={"is_success": np.concatenate([[False], arrays["step_success"][index]])},
        ))
    return buffers


def dataset_metadata(dataset: Any, env_id: str) -> dict[str, Any]:
    """What the Minari dataset records about where its episodes came from."""
    measured, code = dataset.quality, dataset.metadata["code_version"]
    low, high = measured["success_ci95"]
    return {
        f"{METADATA_PREFIX}task": dataset.task,
        f"{METADATA_PREFIX}level": dataset.level,
        f"{METADATA_PREFIX}level_description": dataset.metadata["level_description"],
        f"{METADATA_PREFIX}success_rate": float(measured["success_rate"]),
        f"{METADATA_PREFIX}success_ci95": [float(low), float(high)],
        f"{METADATA_PREFIX}seed": int(dataset.metadata["seed"]),
        f"{METADATA_PREFIX}generator_commit": code.get("git_commit"),
        f"{METADATA_PREFIX}generator_dirty": code.get("git_dirty"),
        f"{METADATA_PREFIX}generator_sha256": code.get("generator_sha256"),
        f"{METADATA_PREFIX}npz_sha256": dataset.checksum,
        f"{METADATA_PREFIX}env_id": env_id,
    }


@dataclasses.dataclass(frozen=True)
class Exported:
    """One dataset written."""

    dataset_id: str
    path: Path
    """The dataset's folder under the datasets folder."""
    episodes: int
    success_rate: float


def export_dataset(dataset: Any, out: Path | str, episodes: int = DEFAULT_EPISODES,
                   seed: int = DEFAULT_SEED) -> Exported:
    """Write one ``DemoDataset`` as a Minari dataset under the datasets folder ``out``,
    replacing an earlier export of the same id: it is built in a scratch folder inside
    ``out`` and renamed into place, so a reader never sees half a dataset."""
    import tasks

    minari = require_minari()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    out = out.resolve()  # Minari joins MINARI_DATASETS_PATH with its own relative paths
    identifier = dataset_id(dataset.task, dataset.level, episodes, seed)
    env_id = tasks.gym_id(dataset.task)
    final = out / identifier
    with tempfile.TemporaryDirectory(prefix=".export-", dir=out) as scratch:
        previous = os.environ.get("MINARI_DATASETS_PATH")
        os.environ["MINARI_DATASETS_PATH"] = scratch  # where Minari writes, by its design
        try:
            with warnings.catch_warnings():
                # Minari asks for a contact e-mail; the dataset names its code instead.
                warnings.filterwarnings("ignore", message=".*author_email.*",
                                        category=UserWarning)
                written = minari.create_dataset_from_buffers(
                    identifier, episode_buffers(dataset), env=env_id, eval_env=env_id,
                    algorithm_name=f"railbench scripted demonstrator, {dataset.level} level",
                    author="railbench", code_permalink="benchmark/demos/minari_export.py",
                    description=f"{dataset.n_episodes} {dataset.task} demonstrations at "
                                f"quality level {dataset.level!r} "
                                f"({dataset.metadata['level_description']}), measured "
                                f"success {dataset.quality['success_rate']:.3f}.")
            written.storage.update_metadata(dataset_metadata(dataset, env_id))
        finally:
            if previous is None:
                os.environ.pop("MINARI_DATASETS_PATH", None)
            else:
                os.environ["MINARI_DATASETS_PATH"] = previous
        for parent in Path(identifier).parents:  # the namespaces' metadata files
            if parent != Path("."):
                (out / parent).mkdir(parents=True, exist_ok=True)
                meta = Path(scratch) / parent / "namespace_metadata.json"
                if meta.exists() and not (out / parent / meta.name).exists():
                    shutil.copy2(meta, out / parent / meta.name)
        if final.exists():
            shutil.rmtree(final)
        os.replace(Path(scratch) / identifier, final)
    return Exported(identifier, final, dataset.n_episodes, float(dataset.quality["success_rate"]))


def export_datasets(task_names: Sequence[str], levels: Sequence[str], out: Path | str, *,
                    episodes: int = DEFAULT_EPISODES, seed: int = DEFAULT_SEED,
                    progress: bool = False) -> Iterator[Exported]:
    """Each task x level dataset (from the cache, generated on first use), exported."""
    from benchmark.demos.datasets import get_or_generate

    require_minari()  # before generating anything
    for task in task_names:
        for level in levels:
            dataset = get_or_generate(task, level, episodes, seed, progress=progress).dataset
            yield export_dataset(dataset, out, episodes, seed)


def read_metadata(path: Path | str) -> dict[str, Any]:
    """A dataset folder's metadata as Minari wrote it (``data/metadata.json``)."""
    return json.loads((Path(path) / "data" / "metadata.json").read_text())

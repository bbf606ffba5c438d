"""Demonstration datasets: generation, the file format, the cache.

One file per (task, level, n_episodes, seed). The format is a single ``.npz``
(a zip of ``.npy`` arrays, readable by ``numpy.load``) holding:

- per-episode arrays stacked over a fixed T = 50 steps (``ARRAYS``);
- ``metadata.json``: task, level, degradation parameters, seed, the measured
  quality (success rate with its Wilson 95% interval, mean return, mean final
  distance, ...), package versions and code version, ``schema_version``;
- ``checksum.sha256``: SHA-256 over the arrays (name, dtype, shape, bytes, in
  ``ARRAYS`` order) and the canonical metadata JSON.

The file is written deterministically (fixed zip timestamps, no wall-clock
time in the metadata), so the same seed on the same code and machine gives a
byte-identical file, and atomically (a temp file in the target directory, then
``os.replace``), so no partial file is ever left at the target path.
``load_dataset`` validates the schema, the shapes, the task, the checksum and
the measured quality, with errors that name the file.

Seeds: one root ``numpy.random.SeedSequence(seed)`` spawns one child per
episode, and each child spawns the episode's env seed and its degradation
RNG (``benchmark.common.seeding.demo_episode_seeds``). Episode i is the same
whatever ``n_episodes`` is, and whatever order episodes are generated in.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
import os
import platform
import zipfile
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

import tasks
from benchmark.common import provenance
from benchmark.common.fileio import atomic_output
from benchmark.common.seeding import DEMO_SEEDING, demo_episode_seeds
from benchmark.demos import quality
from tasks import registry as task_registry
from tasks.demonstrator import run_episode

FORMAT_NAME = "railbench-demos"
"""Value of ``metadata["format"]``."""
SCHEMA_VERSION = 1
"""Version of the file layout; ``load_dataset`` reads this version only."""
METADATA_ENTRY = "metadata.json"
CHECKSUM_ENTRY = "checksum.sha256"
GOAL_SIZE = 3
ACTION_SIZE = 4

ShapeFn = Callable[[int, int, int], tuple[int, ...]]
ARRAYS: dict[str, tuple[str, ShapeFn]] = {
    "observations": ("float64", lambda n, t, obs: (n, t + 1, obs)),
    "achieved_goals": ("float64", lambda n, t, obs: (n, t + 1, GOAL_SIZE)),
    "desired_goals": ("float64", lambda n, t, obs: (n, t + 1, GOAL_SIZE)),
    "actions": ("float32", lambda n, t, obs: (n, t, ACTION_SIZE)),
    "rewards": ("float32", lambda n, t, obs: (n, t)),
    "step_success": ("bool", lambda n, t, obs: (n, t)),
    "success": ("bool", lambda n, t, obs: (n,)),
    "flawed": ("bool", lambda n, t, obs: (n,)),
    "env_seeds": ("int64", lambda n, t, obs: (n,)),
}
"""Every array of a dataset: dtype and shape as a function of (episodes, T, observation size).
Observations and goals have T + 1 entries (the last is after the last action);
``success`` is success at the last step; ``flawed`` marks episodes run with the
behavioural flaw; ``env_seeds`` are the seeds passed to ``env.reset``."""

METADATA_FIELDS: dict[str, type | tuple[type, ...]] = {
    "format": str,
    "schema_version": int,
    "task": str,
    "level": str,
    "level_description": str,
    "target_success_rate": (int, float),
    "degradation": dict,
    "n_episodes": int,
    "episode_steps": int,
    "seed": int,
    "seeding": str,
    "quality": dict,
    "package_versions": dict,
    "code_version": dict,
}
"""Required metadata fields and their JSON types."""

GENERATOR_SOURCES: tuple[str, ...] = (
    *(f"tasks/{name}" for name in (
        "__init__.py", "arena.py", "demonstrator.py", "gripper.py", "gym_adapter.py",
        "initializers.py", "props.py", "registry.py", "rotations.py", "spec.py", "task.py")),
    "benchmark/common/seeding.py", "benchmark/demos/datasets.py", "benchmark/demos/quality.py",
)
"""Source files (relative to the folder holding ``tasks/`` and ``benchmark/``) whose content
decides what a dataset contains: the environments and their demonstrator, the seeding, the
degradations and this module; their hash is the code version a cached dataset must match."""

PACKAGES = ("numpy", "mujoco", "dm_control", "gymnasium")

_ZIP_DATE = (1980, 1, 1, 0, 0, 0)


class DatasetError(ValueError):
    """A dataset file that cannot be used; the message names the file and the problem."""

    def __init__(self, path: str | Path, problem: str) -> None:
        super().__init__(f"{path}: {problem}")
        self.path = Path(path)
        self.problem = problem


@dataclasses.dataclass(frozen=True)
class DemoDataset:
    """A dataset in memory: arrays (see ``ARRAYS``) and metadata."""

    metadata: dict[str, Any]
    """Everything in ``metadata.json``."""
    arrays: dict[str, np.ndarray]
    """Per-episode arrays, stacked on the first axis."""
    checksum: str
    """SHA-256 hex digest of arrays + metadata."""
    path: Path | None = None
    """Where it was loaded from or saved to."""

    @property
    def task(self) -> str:
        return self.metadata["task"]

    @property
    def level(self) -> str:
        return self.metadata["level"]

    @property
    def n_episodes(self) -> int:
        return self.metadata["n_episodes"]

    @property
    def quality(self) -> dict[str, Any]:
        """The measured quality (``QualitySummary.to_dict``)."""
        return self.metadata["quality"]

    def episode(self, index: int) -> dict[str, np.ndarray]:
        """The arrays of one episode."""
        return {name: array[index] for name, array in self.arrays.items()}


# ---------------------------------------------------------------------------
# Versions


def package_versions(task: str | None = None) -> dict[str, str]:
    """Versions of Python and of the packages that shape the data (with the package a
    ``task``'s env comes from, e.g. gymnasium_robotics for ``FetchPush-v4``)."""
    requires = task_registry.get_registration(task).requires if task is not None else None
    found = provenance.package_versions(PACKAGES + ((requires[0],) if requires else ()))
    return {"python": platform.python_version(),
            **{name: version or "not installed" for name, version in found.items()}}


def generator_sha256() -> str:
    """SHA-256 of the ``GENERATOR_SOURCES`` (paths and contents)."""
    return provenance.sources_sha256(GENERATOR_SOURCES)


def code_version() -> dict[str, Any]:
    """Package version, git state (``provenance.code_version``) and the generator hash."""
    return {**provenance.code_version(), "generator_sha256": generator_sha256()}


# ---------------------------------------------------------------------------
# Generation


def generate_dataset(task: str, level: str, episodes: int, seed: int,
                     levels_path: str | Path | None = None,
                     progress: bool = False) -> DemoDataset:
    """Roll out ``episodes`` episodes of the degraded demonstrator of ``level``
    (every episode kept, failed ones included) and measure their quality."""
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1; got {episodes!r}")
    quality_level = quality.get_level(task, level, levels_path)
    spec = task_registry.get_spec(task)
    env = tasks.make(task)
    rollouts, flawed, env_seeds = [], [], []
    try:
        for env_seed, policy_sequence in tqdm(demo_episode_seeds(seed, episodes),
                                              desc=f"{task} {level}", unit="episode",
                                              disable=not progress):
            policy, is_flawed = quality.episode_policy(
                task, quality_level.degradation, np.random.default_rng(policy_sequence))
            rollouts.append(run_episode(env, policy, seed=env_seed))
            flawed.append(is_flawed)
            env_seeds.append(env_seed)
    finally:
        env.close()
    arrays = {name: np.stack([rollout[name] for rollout in rollouts]) for name in ARRAYS
              if name not in ("flawed", "env_seeds")}
    arrays["flawed"] = np.asarray(flawed, dtype=bool)
    arrays["env_seeds"] = np.asarray(env_seeds, dtype=np.int64)
    arrays = {name: np.ascontiguousarray(arrays[name], dtype=dtype)
              for name, (dtype, _) in ARRAYS.items()}
    metadata = {
        "format": FORMAT_NAME,
        "schema_version": SCHEMA_VERSION,
        "task": task,
        "level": level,
        "level_description": quality_level.description,
        "target_success_rate": quality_level.target_success_rate,
        "degradation": quality_level.degradation.to_dict(),
        "n_episodes": episodes,
        "episode_steps": spec.episode_steps,
        "seed": seed,
        "seeding": DEMO_SEEDING,
        "quality": measure(arrays).to_dict(),
        "package_versions": package_versions(task),
        "code_version": code_version(),
    }
    return DemoDataset(metadata, arrays, compute_checksum(arrays, metadata))


def measure(arrays: dict[str, np.ndarray]) -> quality.QualitySummary:
    """The measured quality of stacked episode arrays."""
    final_offset = arrays["achieved_goals"][:, -1] - arrays["desired_goals"][:, -1]
    final_distance = np.linalg.norm(final_offset, axis=-1)
    return quality.measure_quality(arrays["success"], arrays["rewards"], arrays["step_success"],
                                   final_distance, arrays["flawed"])


# ---------------------------------------------------------------------------
# The file format


def canonical_json(metadata: dict[str, Any]) -> str:
    """Metadata as canonical JSON (sorted keys, no spaces, ASCII)."""
    return json.dumps(metadata, sort_keys=True, separators=(",", ":"), ensure_ascii=True,
                      allow_nan=False)


def compute_checksum(arrays: dict[str, np.ndarray], metadata: dict[str, Any]) -> str:
    """SHA-256 over each array (name, dtype, shape, C-order bytes, in ``ARRAYS``
    order) and the canonical metadata JSON."""
    digest = hashlib.sha256()
    for name in ARRAYS:
        array = np.ascontiguousarray(arrays[name])
        digest.update(f"{name}|{array.dtype.str}|{array.shape}|".encode())
        digest.update(array.tobytes())
    digest.update(canonical_json(metadata).encode())
    return digest.hexdigest()


def _zip_info(name: str) -> zipfile.ZipInfo:
    info = zipfile.ZipInfo(name, date_time=_ZIP_DATE)
    info.compress_type = zipfile.ZIP_DEFLATED
    info.create_system = 3
    info.external_attr = 0o644 << 16
    return info


def _write_npz(file: io.BufferedIOBase, arrays: dict[str, np.ndarray],
               metadata_text: str, checksum: str) -> None:
    with zipfile.ZipFile(file, "w") as archive:
        for name in ARRAYS:
            buffer = io.BytesIO()
            np.lib.format.write_array(buffer, np.ascontiguousarray(arrays[name]),
                                      allow_pickle=False)
            archive.writestr(_zip_info(f"{name}.npy"), buffer.getvalue(), compresslevel=6)
        archive.writestr(_zip_info(METADATA_ENTRY), metadata_text.encode(), compresslevel=6)
        archive.writestr(_zip_info(CHECKSUM_ENTRY), (checksum + "\n").encode(), compresslevel=6)


def save_dataset(dataset: DemoDataset, path: str | Path) -> Path:
    """Write ``dataset`` to ``path`` atomically; returns the path.

    The file appears complete at ``path`` or not at all: it is written to a
    temp file in the same directory, synced, then renamed over ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    metadata_text = json.dumps(dataset.metadata, sort_keys=True, indent=1, ensure_ascii=True,
                               allow_nan=False) + "\n"
    with atomic_output(path) as temp, open(temp, "wb") as file:
        _write_npz(file, dataset.arrays, metadata_text, dataset.checksum)
    return path


def load_dataset(path: str | Path, expected_task: str | None = None) -> DemoDataset:
    """Read and validate a dataset file.

    Checks, each failing with a ``DatasetError`` naming the file: a readable
    zip (not truncated, CRCs intact), the metadata (every field of
    ``METADATA_FIELDS`` with its type, format, schema version, known task and
    level), every array of ``ARRAYS`` with its dtype and shape, the checksum,
    ``expected_task`` when given, and that the recorded quality is what the
    arrays show.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: dataset file not found")
    entries = _read_entries(path)
    metadata = _parse_metadata(path, entries)
    spec = task_registry.get_spec(metadata["task"])
    n_episodes, steps = metadata["n_episodes"], metadata["episode_steps"]
    expected_entries = {f"{name}.npy" for name in ARRAYS} | {METADATA_ENTRY, CHECKSUM_ENTRY}
    unexpected = sorted(set(entries) - expected_entries)
    if unexpected:
        raise DatasetError(path, f"unexpected entry {unexpected[0]!r} in the file")
    arrays = {}
    for name, (dtype, shape_of) in ARRAYS.items():
        entry = f"{name}.npy"
        if entry not in entries:
            raise DatasetError(path, f"missing array {name!r}")
        try:
            array = np.lib.format.read_array(io.BytesIO(entries[entry]), allow_pickle=False)
        except (ValueError, OSError, EOFError) as error:
            raise DatasetError(path, f"array {name!r} is unreadable: {error}") from None
        if array.dtype != np.dtype(dtype):
            raise DatasetError(path, f"array {name!r} has dtype {array.dtype}, expected {dtype}")
        shape = shape_of(n_episodes, steps, spec.observation_size)
        if array.shape != shape:
            raise DatasetError(path, f"array {name!r} has shape {array.shape}, expected {shape} "
                                     f"for {n_episodes} episodes of {steps} steps of {spec.name}")
        arrays[name] = array
    if CHECKSUM_ENTRY not in entries:
        raise DatasetError(path, "missing checksum entry")
    stored = entries[CHECKSUM_ENTRY].decode("ascii", errors="replace").strip()
    actual = compute_checksum(arrays, metadata)
    if stored != actual:
        raise DatasetError(path, f"checksum mismatch (stored {stored[:12]}..., content "
                                 f"{actual[:12]}...): the file was modified or corrupted")
    if expected_task is not None and metadata["task"] != expected_task:
        raise DatasetError(path, f"dataset is for task {metadata['task']!r}, "
                                 f"expected {expected_task!r}")
    _check_consistency(path, arrays, metadata)
    return DemoDataset(metadata, arrays, actual, path)


def _read_entries(path: Path) -> dict[str, bytes]:
    try:
        with zipfile.ZipFile(path) as archive:
            return {info.filename: archive.read(info) for info in archive.infolist()}
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError) as error:
        raise DatasetError(path, f"not a readable dataset file (truncated or corrupted?): "
                                 f"{error}") from None


def _parse_metadata(path: Path, entries: dict[str, bytes]) -> dict[str, Any]:
    if METADATA_ENTRY not in entries:
        raise DatasetError(path, f"missing {METADATA_ENTRY} (not a {FORMAT_NAME} file?)")
    try:
        metadata = json.loads(entries[METADATA_ENTRY].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise DatasetError(path, f"{METADATA_ENTRY} is not valid JSON: {error}") from None
    if not isinstance(metadata, dict):
        raise DatasetError(path, f"{METADATA_ENTRY} must be a JSON object")
    for field, kind in METADATA_FIELDS.items():
        if field not in metadata:
            raise DatasetError(path, f"metadata is missing field {field!r}")
        value = metadata[field]
        if isinstance(value, bool) or not isinstance(value, kind):
            raise DatasetError(path, f"metadata field {field!r} has the wrong type "
                                     f"({type(value).__name__}): {value!r}")
    if metadata["format"] != FORMAT_NAME:
        raise DatasetError(path, f"metadata format is {metadata['format']!r}, "
                                 f"expected {FORMAT_NAME!r}")
    if metadata["schema_version"] != SCHEMA_VERSION:
        raise DatasetError(path, f"schema_version {metadata['schema_version']} is not supported "
                                 f"(this code reads version {SCHEMA_VERSION})")
    if metadata["task"] not in task_registry.task_names():
        raise DatasetError(path, f"unknown task {metadata['task']!r}; known tasks: "
                                 f"{', '.join(task_registry.task_names())}")
    if metadata["level"] not in quality.LEVELS:
        raise DatasetError(path, f"unknown level {metadata['level']!r}; known levels: "
                                 f"{', '.join(quality.LEVELS)}")
    if metadata["n_episodes"] < 1:
        raise DatasetError(path, f"n_episodes must be >= 1; got {metadata['n_episodes']}")
    steps = task_registry.get_spec(metadata["task"]).episode_steps
    if metadata["episode_steps"] != steps:
        raise DatasetError(path, f"episode_steps is {metadata['episode_steps']}, the task has "
                                 f"{steps}")
    try:
        quality.Degradation.from_dict(metadata["degradation"]).check_task(metadata["task"])
    except (TypeError, ValueError) as error:
        raise DatasetError(path, f"metadata field 'degradation' is invalid: {error}") from None
    return metadata


def _check_consistency(path: Path, arrays: dict[str, np.ndarray],
                       metadata: dict[str, Any]) -> None:
    if not np.array_equal(arrays["success"], arrays["step_success"][:, -1]):
        raise DatasetError(path, "array 'success' disagrees with the last step of 'step_success'")
    for name in ("observations", "achieved_goals", "desired_goals", "actions", "rewards"):
        if not np.isfinite(arrays[name]).all():
            raise DatasetError(path, f"array {name!r} has non-finite values")
    recorded = metadata["quality"]
    measured = measure(arrays).to_dict()
    for key, value in measured.items():
        if key not in recorded:
            raise DatasetError(path, f"metadata quality is missing field {key!r}")
        if not _same(recorded[key], value):
            raise DatasetError(path, f"metadata quality {key!r} is {recorded[key]!r} but the "
                                     f"arrays give {value!r}")


def _same(recorded: object, measured: object) -> bool:
    if isinstance(measured, list):
        return (isinstance(recorded, list) and len(recorded) == len(measured)
                and all(_same(a, b) for a, b in zip(recorded, measured, strict=True)))
    if measured is None or recorded is None:
        return recorded is measured
    if isinstance(recorded, bool) or not isinstance(recorded, int | float):
        return False
    return math.isclose(float(recorded), float(measured), rel_tol=1e-9, abs_tol=1e-12)


# ---------------------------------------------------------------------------
# The cache


def cache_dir() -> Path:
    """The railbench cache directory: ``$RAILBENCH_CACHE`` if set, else
    ``$XDG_CACHE_HOME/railbench`` (default ``~/.cache/railbench``)."""
    override = os.environ.get("RAILBENCH_CACHE")
    if override:
        return Path(override).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base).expanduser() / "railbench"


def default_path(task: str, level: str, episodes: int, seed: int) -> Path:
    """Where a dataset lives in the cache: ``<cache>/demos/<task>-<level>-n<N>-s<seed>.npz``."""
    return cache_dir() / "demos" / f"{task}-{level}-n{episodes}-s{seed}.npz"


def identity(metadata: dict[str, Any]) -> dict[str, Any]:
    """What must match for a cached dataset to stand for a request: task, level,
    degradation, episodes, seed, episode length, schema and code version (the
    package version and the generator source hash; not the git commit, so a
    commit that leaves the generator alone keeps the cache)."""
    code = metadata.get("code_version", {})
    return {
        "task": metadata.get("task"),
        "level": metadata.get("level"),
        "degradation": metadata.get("degradation"),
        "n_episodes": metadata.get("n_episodes"),
        "seed": metadata.get("seed"),
        "episode_steps": metadata.get("episode_steps"),
        "schema_version": metadata.get("schema_version"),
        "railbench": code.get("railbench"),
        "generator_sha256": code.get("generator_sha256"),
    }


def expected_identity(task: str, level: str, episodes: int, seed: int,
                      levels_path: str | Path | None = None) -> dict[str, Any]:
    """The ``identity`` a freshly generated dataset would have."""
    quality_level = quality.get_level(task, level, levels_path)
    return identity({
        "task": task, "level": level, "degradation": quality_level.degradation.to_dict(),
        "n_episodes": episodes, "seed": seed,
        "episode_steps": task_registry.get_spec(task).episode_steps,
        "schema_version": SCHEMA_VERSION, "code_version": code_version(),
    })


@dataclasses.dataclass(frozen=True)
class CacheResult:
    """What ``get_or_generate`` returned and why."""

    dataset: DemoDataset
    path: Path
    reused: bool
    """True: the cached file matched; False: it was (re)generated."""
    reason: str
    """Why it was reused or generated."""


def get_or_generate(task: str, level: str, episodes: int, seed: int,
                    levels_path: str | Path | None = None, path: str | Path | None = None,
                    progress: bool = False) -> CacheResult:
    """The dataset of a request, from the cache when a file there matches it.

    A cached file is reused only if it loads and validates and its ``identity``
    equals the request's (same degradation parameters, episodes, seed, schema
    and generator code); otherwise it is regenerated and replaced atomically.
    """
    path = Path(path) if path is not None else default_path(task, level, episodes, seed)
    wanted = expected_identity(task, level, episodes, seed, levels_path)
    reason = "no cached file"
    if path.exists():
        try:
            cached = load_dataset(path, expected_task=task)
        except (DatasetError, FileNotFoundError) as error:
            reason = f"cached file unusable ({error})"
        else:
            found = identity(cached.metadata)
            if found == wanted:
                return CacheResult(cached, path, True, "cached file matches")
            differing = [key for key in wanted if found.get(key) != wanted[key]]
            reason = f"cached file differs in {', '.join(differing)}"
    dataset = generate_dataset(task, level, episodes, seed, levels_path, progress)
    save_dataset(dataset, path)
    return CacheResult(dataclasses.replace(dataset, path=path), path, False, reason)


def describe(dataset: DemoDataset) -> str:
    """A human-readable summary of a dataset's metadata and measured quality."""
    meta, measured = dataset.metadata, dataset.quality
    low, high = measured["success_ci95"]
    steps = measured["mean_steps_to_first_success"]
    code = meta["code_version"]
    lines = [
        f"file:              {dataset.path}",
        f"format:            {meta['format']} schema {meta['schema_version']}",
        f"task / level:      {meta['task']} / {meta['level']} ({meta['level_description']})",
        f"episodes / seed:   {meta['n_episodes']} x {meta['episode_steps']} steps, "
        f"seed {meta['seed']}",
        "degradation:       " + ", ".join(f"{key}={value:g}"
                                          for key, value in meta["degradation"].items()),
        f"success rate:      {measured['success_rate']:.3f} "
        f"(95% CI {low:.3f}-{high:.3f}; {measured['successes']}/{measured['episodes']}; "
        f"target {meta['target_success_rate']:.2f})",
        f"mean return:       {measured['mean_return']:.2f}",
        f"mean final dist.:  {measured['mean_final_distance_m']:.4f} m",
        "steps to success:  " + (f"{steps:.1f} (mean over {measured['episodes_ever_successful']} "
                                 "episodes ever successful)" if steps is not None else "never"),
        f"flawed episodes:   {measured['flawed_episodes']}",
        "packages:          " + ", ".join(f"{key} {value}"
                                          for key, value in meta["package_versions"].items()),
        f"code:              railbench {code.get('railbench')}, git {code.get('git_commit')}"
        f"{' (dirty)' if code.get('git_dirty') else ''}, generator "
        f"{str(code.get('generator_sha256'))[:12]}",
        f"checksum sha256:   {dataset.checksum}",
    ]
    return "\n".join(lines)

"""Demonstration dataset files: determinism, round trip, validation, atomic writes, the cache."""

from __future__ import annotations

import io
import itertools
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from benchmark.demos import datasets, quality
from benchmark.demos.datasets import DatasetError

TASK, LEVEL, EPISODES, SEED = "Push", "poor", 5, 3


@pytest.fixture(scope="module")
def dataset() -> datasets.DemoDataset:
    return datasets.generate_dataset(TASK, LEVEL, EPISODES, SEED)


@pytest.fixture
def saved(dataset: datasets.DemoDataset, tmp_path: Path) -> Path:
    return datasets.save_dataset(dataset, tmp_path / "push-poor.npz")


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("RAILBENCH_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def _entries(path: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as archive:
        return {name: archive.read(name) for name in archive.namelist()}


def _rewrite(source: Path, target: Path, *, arrays: dict[str, np.ndarray] | None = None,
             metadata: dict | None = None, drop: str | None = None,
             rechecksum: bool = False) -> Path:
    """Copy a dataset file with some arrays or the metadata replaced."""
    entries = _entries(source)
    new_arrays = {name[:-4]: np.load(io.BytesIO(data)) for name, data in entries.items()
                  if name.endswith(".npy")}
    new_arrays.update(arrays or {})
    new_metadata = metadata if metadata is not None else json.loads(
        entries[datasets.METADATA_ENTRY])
    checksum = entries[datasets.CHECKSUM_ENTRY].decode().strip()
    if rechecksum:
        checksum = datasets.compute_checksum(new_arrays, new_metadata)
    with zipfile.ZipFile(target, "w") as archive:
        for name, array in new_arrays.items():
            if name != drop:
                buffer = io.BytesIO()
                np.save(buffer, array)
                archive.writestr(f"{name}.npy", buffer.getvalue())
        if drop != "metadata":
            archive.writestr(datasets.METADATA_ENTRY, json.dumps(new_metadata))
        archive.writestr(datasets.CHECKSUM_ENTRY, checksum)
    return target


# ---------------------------------------------------------------------------
# Content and determinism


def test_arrays_have_the_documented_shapes_and_dtypes(dataset: datasets.DemoDataset) -> None:
    steps = 50
    expected = {
        "observations": ((EPISODES, steps + 1, 25), np.float64),
        "achieved_goals": ((EPISODES, steps + 1, 3), np.float64),
        "desired_goals": ((EPISODES, steps + 1, 3), np.float64),
        "actions": ((EPISODES, steps, 4), np.float32),
        "rewards": ((EPISODES, steps), np.float32),
        "step_success": ((EPISODES, steps), np.bool_),
        "success": ((EPISODES,), np.bool_),
        "flawed": ((EPISODES,), np.bool_),
        "env_seeds": ((EPISODES,), np.int64),
    }
    assert set(dataset.arrays) == set(expected)
    for name, (shape, dtype) in expected.items():
        assert dataset.arrays[name].shape == shape, name
        assert dataset.arrays[name].dtype == dtype, name


def test_metadata_records_the_request_and_the_measured_quality(
        dataset: datasets.DemoDataset) -> None:
    meta = dataset.metadata
    level = quality.get_level(TASK, LEVEL)
    assert (meta["task"], meta["level"], meta["n_episodes"], meta["seed"]) == (
        TASK, LEVEL, EPISODES, SEED)
    assert meta["degradation"] == level.degradation.to_dict()
    assert meta["schema_version"] == datasets.SCHEMA_VERSION
    assert {"numpy", "mujoco", "dm_control", "gymnasium", "python"} <= set(
        meta["package_versions"])
    assert {"railbench", "git_commit", "generator_sha256"} <= set(meta["code_version"])
    measured = meta["quality"]
    success = dataset.arrays["success"]
    assert measured["episodes"] == EPISODES  # failed episodes are kept
    assert measured["success_rate"] == pytest.approx(success.mean())
    assert measured["success_ci95"] == list(quality.wilson_interval(int(success.sum()), EPISODES))
    assert measured["mean_return"] == pytest.approx(dataset.arrays["rewards"].sum(axis=1).mean())
    final = np.linalg.norm(dataset.arrays["achieved_goals"][:, -1]
                           - dataset.arrays["desired_goals"][:, -1], axis=-1)
    assert measured["mean_final_distance_m"] == pytest.approx(final.mean())
    assert measured["flawed_episodes"] == int(dataset.arrays["flawed"].sum())
    np.testing.assert_array_equal(success, dataset.arrays["step_success"][:, -1])


def test_the_same_seed_gives_a_byte_identical_file(dataset: datasets.DemoDataset,
                                                   saved: Path, tmp_path: Path) -> None:
    again = datasets.generate_dataset(TASK, LEVEL, EPISODES, SEED)
    second = datasets.save_dataset(again, tmp_path / "again.npz")
    assert saved.read_bytes() == second.read_bytes()
    other = datasets.generate_dataset(TASK, LEVEL, EPISODES, SEED + 1)
    assert other.checksum != dataset.checksum
    assert not np.array_equal(other.arrays["actions"], dataset.arrays["actions"])


def test_episodes_do_not_depend_on_how_many_are_generated(
        dataset: datasets.DemoDataset) -> None:
    fewer = datasets.generate_dataset(TASK, LEVEL, 2, SEED)
    for name, array in fewer.arrays.items():
        np.testing.assert_array_equal(array, dataset.arrays[name][:2], err_msg=name)


def test_expert_level_reproduces_the_expert(make_env) -> None:
    from tasks.demonstrator import expert_policy, run_episode

    expert = datasets.generate_dataset("PickAndPlace", "expert", 2, 0)
    env = make_env("PickAndPlace")
    for index, env_seed in enumerate(expert.arrays["env_seeds"]):
        rollout = run_episode(env, expert_policy("PickAndPlace"), seed=int(env_seed))
        np.testing.assert_array_equal(rollout["actions"], expert.arrays["actions"][index])
        np.testing.assert_array_equal(rollout["observations"],
                                      expert.arrays["observations"][index])
    assert not expert.arrays["flawed"].any()


def test_bad_requests_are_refused() -> None:
    with pytest.raises(ValueError, match="episodes must be an integer >= 1"):
        datasets.generate_dataset(TASK, LEVEL, 0, 0)
    with pytest.raises(ValueError, match="unknown level 'awful'"):
        datasets.generate_dataset(TASK, "awful", 1, 0)
    with pytest.raises(ValueError, match="no quality levels for task 'Reach'"):
        datasets.generate_dataset("Reach", "good", 1, 0)


# ---------------------------------------------------------------------------
# Round trip


def test_round_trip(dataset: datasets.DemoDataset, saved: Path) -> None:
    loaded = datasets.load_dataset(saved, expected_task=TASK)
    assert loaded.path == saved
    assert loaded.metadata == dataset.metadata
    assert loaded.checksum == dataset.checksum
    for name, array in dataset.arrays.items():
        np.testing.assert_array_equal(loaded.arrays[name], array, err_msg=name)
        assert loaded.arrays[name].dtype == array.dtype
    episode = loaded.episode(1)
    assert episode["actions"].shape == (50, 4)


def test_files_are_plain_npz(saved: Path, dataset: datasets.DemoDataset) -> None:
    with np.load(saved, allow_pickle=False) as archive:
        np.testing.assert_array_equal(archive["rewards"], dataset.arrays["rewards"])
        assert json.loads(archive[datasets.METADATA_ENTRY])["task"] == TASK


def test_describe_names_the_quality(saved: Path) -> None:
    text = datasets.describe(datasets.load_dataset(saved))
    assert "Push / poor" in text and "success rate:" in text and "checksum sha256:" in text


# ---------------------------------------------------------------------------
# Bad input: a clear error naming the file


def _assert_refused(path: Path, message: str, expected_task: str | None = None) -> None:
    with pytest.raises(DatasetError, match=message) as error:
        datasets.load_dataset(path, expected_task=expected_task)
    assert str(error.value).startswith(f"{path}: ")
    assert "\n" not in str(error.value)


def test_truncated_file(saved: Path, tmp_path: Path) -> None:
    data = saved.read_bytes()
    for length in (0, 100, len(data) // 2, len(data) - 10):
        truncated = tmp_path / f"truncated-{length}.npz"
        truncated.write_bytes(data[:length])
        _assert_refused(truncated, "not a readable dataset file")


def test_corrupted_file(saved: Path, tmp_path: Path) -> None:
    data = bytearray(saved.read_bytes())
    data[len(data) // 3] ^= 0xFF  # inside the compressed observations
    corrupted = tmp_path / "corrupted.npz"
    corrupted.write_bytes(bytes(data))
    _assert_refused(corrupted, "not a readable dataset file|unreadable|checksum mismatch")


def test_not_a_zip(tmp_path: Path) -> None:
    path = tmp_path / "notes.npz"
    path.write_text("hello")
    _assert_refused(path, "not a readable dataset file")


def test_tampered_arrays_fail_the_checksum(saved: Path, tmp_path: Path) -> None:
    rewards = np.load(io.BytesIO(_entries(saved)["rewards.npy"]))
    rewards[0, 0] = 0.0 if rewards[0, 0] else -1.0
    tampered = _rewrite(saved, tmp_path / "tampered.npz", arrays={"rewards": rewards})
    _assert_refused(tampered, "checksum mismatch")


def test_tampered_metadata_fails_the_checksum(saved: Path, tmp_path: Path) -> None:
    metadata = json.loads(_entries(saved)[datasets.METADATA_ENTRY])
    metadata["quality"]["success_rate"] = 1.0
    _assert_refused(_rewrite(saved, tmp_path / "boasting.npz", metadata=metadata),
                    "checksum mismatch")


def test_a_recomputed_checksum_does_not_hide_a_false_quality(saved: Path,
                                                             tmp_path: Path) -> None:
    metadata = json.loads(_entries(saved)[datasets.METADATA_ENTRY])
    metadata["quality"]["success_rate"] = 1.0
    forged = _rewrite(saved, tmp_path / "forged.npz", metadata=metadata, rechecksum=True)
    _assert_refused(forged, "metadata quality 'success_rate' is 1.0 but the arrays give")


def test_a_file_for_another_task(saved: Path) -> None:
    _assert_refused(saved, "dataset is for task 'Push', expected 'PickAndPlace'",
                    expected_task="PickAndPlace")


@pytest.mark.parametrize("field", sorted(datasets.METADATA_FIELDS))
def test_a_missing_metadata_field(saved: Path, tmp_path: Path, field: str) -> None:
    metadata = json.loads(_entries(saved)[datasets.METADATA_ENTRY])
    del metadata[field]
    path = _rewrite(saved, tmp_path / "missing.npz", metadata=metadata, rechecksum=True)
    _assert_refused(path, f"metadata is missing field '{field}'")


@pytest.mark.parametrize(("key", "value", "message"), [
    ("level", "awful", "unknown level 'awful'; known levels: expert, good"),
    ("task", "Pusj", "unknown task 'Pusj'"),
    ("schema_version", 99, "schema_version 99 is not supported"),
    ("format", "other", "metadata format is 'other'"),
    ("seed", "zero", "metadata field 'seed' has the wrong type"),
    ("n_episodes", 7, r"array 'observations' has shape \(5, 51, 25\), expected \(7, 51, 25\)"),
    ("degradation", {"noise": 1.0}, "unknown degradation field 'noise'"),
])
def test_bad_metadata_values(saved: Path, tmp_path: Path, key: str, value: object,
                             message: str) -> None:
    metadata = json.loads(_entries(saved)[datasets.METADATA_ENTRY])
    metadata[key] = value
    _assert_refused(_rewrite(saved, tmp_path / "bad.npz", metadata=metadata, rechecksum=True),
                    message)


def test_missing_array_or_metadata(saved: Path, tmp_path: Path) -> None:
    _assert_refused(_rewrite(saved, tmp_path / "no-actions.npz", drop="actions"),
                    "missing array 'actions'")
    _assert_refused(_rewrite(saved, tmp_path / "no-metadata.npz", drop="metadata"),
                    "missing metadata.json")


def test_wrong_shape_or_dtype(saved: Path, tmp_path: Path) -> None:
    actions = np.load(io.BytesIO(_entries(saved)["actions.npy"]))
    _assert_refused(_rewrite(saved, tmp_path / "short.npz", arrays={"actions": actions[:, :49]},
                             rechecksum=True), r"array 'actions' has shape \(5, 49, 4\)")
    _assert_refused(_rewrite(saved, tmp_path / "f64.npz",
                             arrays={"actions": actions.astype(np.float64)}, rechecksum=True),
                    "array 'actions' has dtype float64, expected float32")


def test_a_missing_file(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="dataset file not found"):
        datasets.load_dataset(tmp_path / "nothing.npz")


# ---------------------------------------------------------------------------
# Atomic writes


def test_a_failed_write_leaves_no_file(dataset: datasets.DemoDataset, tmp_path: Path,
                                       monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(file, arrays, metadata_text, checksum) -> None:
        file.write(b"PK\x03\x04 half a file")
        raise OSError("disk full")

    monkeypatch.setattr(datasets, "_write_npz", broken)
    target = tmp_path / "out" / "data.npz"
    with pytest.raises(OSError, match="disk full"):
        datasets.save_dataset(dataset, target)
    assert not target.exists()
    assert list(target.parent.iterdir()) == []


def test_a_failed_overwrite_keeps_the_old_file(dataset: datasets.DemoDataset, saved: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    before = saved.read_bytes()

    def interrupted(file, arrays, metadata_text, checksum) -> None:
        file.write(b"partial")
        raise KeyboardInterrupt

    monkeypatch.setattr(datasets, "_write_npz", interrupted)
    with pytest.raises(KeyboardInterrupt):
        datasets.save_dataset(dataset, saved)
    assert saved.read_bytes() == before
    assert [path.name for path in saved.parent.iterdir()] == [saved.name]


# ---------------------------------------------------------------------------
# The cache


def test_cache_dir_follows_the_environment(tmp_path: Path,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("RAILBENCH_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert datasets.cache_dir() == tmp_path / "xdg" / "railbench"
    monkeypatch.setenv("RAILBENCH_CACHE", str(tmp_path / "mine"))
    assert datasets.default_path("Push", "poor", 100, 0) == (
        tmp_path / "mine" / "demos" / "Push-poor-n100-s0.npz")


def test_get_or_generate_reuses_only_a_matching_file(cache: Path, tmp_path: Path) -> None:
    first = datasets.get_or_generate(TASK, "good", 2, 0)
    assert not first.reused and first.path.parent == cache / "demos"
    second = datasets.get_or_generate(TASK, "good", 2, 0)
    assert second.reused and second.dataset.checksum == first.dataset.checksum

    levels = quality.DEFAULT_LEVELS_PATH.read_text().replace(
        "action_noise_std = 0.05", "action_noise_std = 0.07", 1)
    changed = tmp_path / "levels.toml"
    changed.write_text(levels)
    third = datasets.get_or_generate(TASK, "good", 2, 0, levels_path=changed)
    assert not third.reused and "degradation" in third.reason
    assert third.dataset.metadata["degradation"]["action_noise_std"] == 0.07
    assert datasets.load_dataset(third.path).checksum == third.dataset.checksum


def test_get_or_generate_replaces_a_broken_or_foreign_file(cache: Path) -> None:
    path = datasets.default_path(TASK, "good", 2, 0)
    path.parent.mkdir(parents=True)
    path.write_bytes(b"garbage")
    result = datasets.get_or_generate(TASK, "good", 2, 0)
    assert not result.reused and "unusable" in result.reason
    assert datasets.load_dataset(path).checksum == result.dataset.checksum


def test_get_or_generate_regenerates_on_a_new_generator(cache: Path,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    datasets.get_or_generate(TASK, "good", 2, 0)
    real = datasets.code_version()
    monkeypatch.setattr(datasets, "code_version", lambda: {**real, "generator_sha256": "new"})
    result = datasets.get_or_generate(TASK, "good", 2, 0)
    assert not result.reused and "generator_sha256" in result.reason


# ---------------------------------------------------------------------------
# The ladder


@pytest.mark.parametrize("task", ["Push", "PickAndPlace"])
def test_success_decreases_down_the_ladder(task: str) -> None:
    rates = [datasets.generate_dataset(task, level, 40, 0).quality["success_rate"]
             for level in quality.LEVELS]
    assert rates[0] >= 0.95
    assert all(a > b for a, b in itertools.pairwise(rates)), rates

"""The demonstration datasets as Minari datasets: `minari.load_dataset` reads back the .npz's
episodes exactly, with the level, its measured success, the generator's commit and the env
id in the metadata; without the extra, one line naming it and exit status 2."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from benchmark import cli
from benchmark.demos import datasets, minari_export

HAVE_MINARI = all(importlib.util.find_spec(name) is not None for name in ("minari", "h5py"))
needs_minari = pytest.mark.skipif(not HAVE_MINARI, reason="the minari extra is not installed")


def test_dataset_ids_follow_minaris_scheme() -> None:
    assert minari_export.dataset_id("Push", "poor") == "railbench/Push/poor-v0"
    assert minari_export.dataset_id("PickAndPlace", "good", 500, 3) == \
        "railbench/PickAndPlace/good-n500-s3-v0"


@needs_minari
def test_an_exported_dataset_reads_back_as_the_npz(tmp_path: Path, monkeypatch) -> None:
    import minari

    # Expert episodes: success turns on within each, so a shifted info array would show.
    generated = datasets.generate_dataset("Push", "expert", 3, seed=4)
    assert generated.arrays["step_success"].any(axis=1).all()
    assert not generated.arrays["step_success"][:, 0].any()
    npz = datasets.load_dataset(datasets.save_dataset(generated, tmp_path / "d.npz"))
    exported = minari_export.export_dataset(npz, tmp_path / "minari", 3, 4)
    assert exported.dataset_id == "railbench/Push/expert-n3-s4-v0"
    assert exported.path == (tmp_path / "minari" / exported.dataset_id).resolve()
    again = minari_export.export_dataset(npz, tmp_path / "minari", 3, 4)  # replaces it
    assert again.path == exported.path
    assert not [p for p in (tmp_path / "minari").iterdir() if p.name.startswith(".")]
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    loaded = minari.load_dataset(exported.dataset_id)
    assert loaded.total_episodes == 3 and loaded.total_steps == 3 * 50
    arrays = npz.arrays
    for index, episode in enumerate(loaded.iterate_episodes()):
        assert episode.id == index
        for ours, theirs in (("observations", "observation"),
                             ("achieved_goals", "achieved_goal"),
                             ("desired_goals", "desired_goal")):
            assert np.array_equal(episode.observations[theirs], arrays[ours][index])
        assert episode.actions.dtype == np.float32
        assert np.array_equal(episode.actions, arrays["actions"][index])
        assert episode.rewards.dtype == np.float32
        assert np.array_equal(episode.rewards, arrays["rewards"][index])
        assert np.array_equal(episode.infos["is_success"][1:], arrays["step_success"][index])
        assert not episode.infos["is_success"][0]  # the reset's info
        assert not episode.terminations.any()
        assert episode.truncations.tolist() == [False] * 49 + [True]
    seeds = [meta["seed"] for meta in loaded.storage.get_episode_metadata(range(3))]
    assert seeds == arrays["env_seeds"].tolist()
    meta = loaded.storage.metadata
    assert meta["railbench_level"] == "expert"
    assert meta["railbench_success_rate"] == npz.quality["success_rate"]
    assert meta["railbench_generator_commit"] == npz.metadata["code_version"]["git_commit"]
    assert meta["railbench_npz_sha256"] == npz.checksum
    assert meta["railbench_env_id"] == "railbench/Push-v0" == loaded.spec.env_spec.id


@needs_minari
def test_the_command_exports_each_task_and_level(tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.setenv("RAILBENCH_CACHE", str(tmp_path / "cache"))
    assert cli.main(["demos", "export", "--format", "minari", "--tasks", "Push",
                     "--demo-levels", "expert", "poor", "--episodes", "2", "--seed", "0",
                     "--out", str(tmp_path / "m"), "--quiet"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split(":")[0] for line in lines[:2]] == ["railbench/Push/expert-n2-s0-v0",
                                                           "railbench/Push/poor-n2-s0-v0"]
    assert lines[2].startswith(f"load with: MINARI_DATASETS_PATH={tmp_path / 'm'}")
    assert sorted(p.name for p in (tmp_path / "m" / "railbench" / "Push").iterdir()
                  if p.is_dir()) == ["expert-n2-s0-v0", "poor-n2-s0-v0"]


def test_without_the_extra_one_line_names_it(monkeypatch, capsys, tmp_path: Path) -> None:
    monkeypatch.setitem(sys.modules, "h5py", None)  # `import h5py` fails as if absent
    assert cli.main(["demos", "export", "--format", "minari", "--out",
                     str(tmp_path / "m")]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and not (tmp_path / "m").exists()
    (line,) = captured.err.splitlines()
    assert line.startswith("railbench demos export: error: this needs the optional extra "
                           "'minari'") and "no module 'h5py'" in line
    assert line.endswith('pip install -c constraints.txt -e ".[minari]"')

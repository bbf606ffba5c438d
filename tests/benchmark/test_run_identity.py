"""A run's identity (benchmark/run/spec.py) held to exact values: the run id and config
digest of fixed inputs, the committed runs' recorded ids, the spec's refusals and record,
the method config's defaults and the nested merge of overrides.

Committed run records are keyed by these ids, so any change of the hash (its key names,
separators or length) orphans every finished run: the ids here are hand-written literals."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections import OrderedDict
from pathlib import Path

import pytest

from benchmark.core.config import config_to_dict
from benchmark.methods.registry import get_method
from benchmark.run.spec import (
    RunSpec,
    config_digest,
    merge_tables,
    recorded_run_id,
    run_id_of,
)

REDUCED_RUNS = Path("results/studies/reduced/runs")
"""The reduced study's committed runs, relative to the repository root."""


def committed_runs() -> Path:
    """The checkout's committed runs: above this file, in the repository or in a copy of the
    tests inside it (``nox -s mutation`` runs them in build/mutation/<target>/mutants/)."""
    for folder in Path(__file__).resolve().parents:
        if (folder / REDUCED_RUNS).is_dir():
            return folder / REDUCED_RUNS
    raise AssertionError(f"no {REDUCED_RUNS} above {__file__}")

SPEC = {"method": "ddpg-her", "seed": 0}
CONFIG = {"b": 2, "a": [1, 2]}


def sha12(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()[:12]


# --- the hashes ---------------------------------------------------------------------------


def test_the_run_id_of_a_fixed_spec_and_config_is_pinned() -> None:
    canonical = '{"method_config":{"a":[1,2],"b":2},"spec":{"method":"ddpg-her","seed":0}}'
    assert sha12(canonical) == "dca07deb1d31"
    assert run_id_of(SPEC, CONFIG) == "dca07deb1d31"
    # The neutral value of a later option is not part of the identity ...
    assert run_id_of(SPEC, {**CONFIG, "discriminator_agent_actions": "all"}) == "dca07deb1d31"
    # ... any other value is.
    assert run_id_of(SPEC, {**CONFIG, "discriminator_agent_actions": "policy"}) == sha12(
        '{"method_config":{"a":[1,2],"b":2,"discriminator_agent_actions":"policy"},'
        '"spec":{"method":"ddpg-her","seed":0}}')


def test_the_config_digest_of_a_fixed_config_is_pinned() -> None:
    assert sha12('{"a":[1,2],"b":2}') == "68b7e88ecdcf"
    assert config_digest(CONFIG) == "68b7e88ecdcf"
    assert config_digest({**CONFIG, "discriminator_agent_actions": "all"}) == "68b7e88ecdcf"
    assert config_digest({**CONFIG, "discriminator_agent_actions": "policy"}) == "92973f15432d"


def test_a_committed_run_recomputes_to_its_recorded_run_id() -> None:
    runs = committed_runs()
    record = json.loads((runs / "Push-ddpg-her-s0-c201dfa2b45f" / "run.json").read_text())
    assert record["run_id"] == "c201dfa2b45f"
    assert run_id_of(record["spec"], record["method_config"]) == "c201dfa2b45f"
    assert recorded_run_id(record) == "c201dfa2b45f"
    # A record with an optional spec field set (schema 3): the spec as recorded round-trips.
    record = json.loads((runs / "Push-rail-no-hc-expert-s0-4799927f59d7" / "run.json")
                        .read_text())
    assert record["spec"]["eval_final_episodes"] == 100
    assert recorded_run_id(record) == "4799927f59d7"
    assert RunSpec(**record["spec"]).to_dict() == record["spec"]


def test_every_committed_run_of_the_reduced_study_keeps_its_run_id() -> None:
    directories = sorted(path.parent for path in committed_runs().glob("*/run.json"))
    assert len(directories) >= 100
    for directory in directories:
        record = json.loads((directory / "run.json").read_text())
        assert recorded_run_id(record) == record["run_id"], directory.name
        assert directory.name.endswith("-" + record["run_id"]), directory.name


# --- RunSpec ------------------------------------------------------------------------------


def test_a_zero_budget_is_a_spec_and_a_negative_one_is_refused() -> None:
    assert RunSpec(method="bc", task="Push", seed=0, budget_env_steps=0,
                   demo_level="expert").budget_env_steps == 0
    assert RunSpec(method="ddpg-her", task="Reach", seed=0,
                   budget_env_steps=0).budget_env_steps == 0
    with pytest.raises(ValueError) as refused:
        RunSpec(method="ddpg-her", task="Reach", seed=0, budget_env_steps=-1)
    assert str(refused.value) == "budget_env_steps must be >= 0; got -1"


def test_demo_levels_are_checked_with_exact_messages() -> None:
    with pytest.raises(ValueError) as refused:
        RunSpec(method="bc", task="Push", seed=0, budget_env_steps=0, demo_level="perfect")
    assert str(refused.value) == ("unknown demo level 'perfect'; "
                                  "known: ['expert', 'good', 'medium', 'poor']")
    with pytest.raises(ValueError) as refused:
        RunSpec(method="bc", task="Push", seed=0, budget_env_steps=0)
    assert str(refused.value) == "method 'bc' needs demonstrations: give a demo level"
    with pytest.raises(ValueError) as refused:
        RunSpec(method="ddpg-her", task="Push", seed=0, budget_env_steps=0,
                demo_level="expert")
    assert str(refused.value) == ("method 'ddpg-her' uses no demonstrations; "
                                  "got demo level 'expert'")


def test_to_dict_is_the_exact_record() -> None:
    spec = RunSpec(method="ddpg-her", task="Reach", seed=3, budget_env_steps=500,
                   config_overrides=OrderedDict(noise_std=0.1))
    data = spec.to_dict()
    assert data == {"method": "ddpg-her", "task": "Reach", "seed": 3,
                    "budget_env_steps": 500, "demo_level": None, "demo_episodes": 100,
                    "demo_seed": 0, "config_overrides": {"noise_std": 0.1},
                    "eval_every_env_steps": 5000, "eval_episodes": 20}
    assert type(data["config_overrides"]) is dict
    assert list(data) == ["method", "task", "seed", "budget_env_steps", "demo_level",
                          "demo_episodes", "demo_seed", "config_overrides",
                          "eval_every_env_steps", "eval_episodes"]
    final = dataclasses.replace(spec, eval_final_episodes=50).to_dict()
    assert final == {**data, "eval_final_episodes": 50}


def test_the_run_id_of_a_spec_is_the_hash_of_its_record_and_config() -> None:
    spec = RunSpec(method="ddpg-her", task="Reach", seed=3, budget_env_steps=500,
                   config_overrides={"noise_std": 0.1})
    config = config_to_dict(spec.method_config())
    assert config["noise_std"] == 0.1
    assert spec.run_id == run_id_of(spec.to_dict(), config)
    canonical = json.dumps({"spec": spec.to_dict(), "method_config": config},
                           sort_keys=True, separators=(",", ":"))
    assert spec.run_id == sha12(canonical)


# --- method_config ------------------------------------------------------------------------


def test_a_method_without_default_config_starts_from_its_config_type() -> None:
    method = get_method("ddpg-her")
    assert not hasattr(method, "default_config")
    spec = RunSpec(method="ddpg-her", task="Reach", seed=0, budget_env_steps=0,
                   config_overrides={"noise_std": 0.1})
    assert spec.method_config() == dataclasses.replace(method.config_type(), noise_std=0.1)


def test_a_method_with_default_config_starts_from_it(monkeypatch) -> None:
    method = get_method("ddpg-her")
    defaults = dataclasses.replace(method.config_type(), polyak=0.5, gamma=0.9)
    monkeypatch.setattr(method, "default_config", lambda: defaults, raising=False)
    spec = RunSpec(method="ddpg-her", task="Reach", seed=0, budget_env_steps=0,
                   config_overrides={"gamma": 0.99})
    assert spec.method_config() == dataclasses.replace(defaults, gamma=0.99)
    assert spec.method_config().polyak == 0.5


def test_a_nested_override_keeps_the_other_defaults_of_its_table() -> None:
    spec = RunSpec(method="rail", task="Push", seed=0, budget_env_steps=0,
                   demo_level="expert", config_overrides={"discriminator": {"lr": 3e-4}})
    assert config_to_dict(spec.method_config())["discriminator"] == {
        "hidden_sizes": [256, 256], "lr": 3e-4, "batch_size": 256,
        "gradient_penalty": "wgan-gp", "gradient_penalty_coef": 10.0}


# --- merge_tables -------------------------------------------------------------------------


def test_merge_tables_merges_nested_tables_field_by_field() -> None:
    base = {"x": 1, "d": {"lr": 1.0, "h": [2], "inner": {"a": 1, "b": 2}}, "y": {"k": 1}}
    changes = {"d": {"lr": 3.0, "inner": {"b": 5}}, "z": 7}
    assert merge_tables(base, changes) == {
        "x": 1, "d": {"lr": 3.0, "h": [2], "inner": {"a": 1, "b": 5}}, "y": {"k": 1}, "z": 7}
    assert base == {"x": 1, "d": {"lr": 1.0, "h": [2], "inner": {"a": 1, "b": 2}},
                    "y": {"k": 1}}  # not changed in place


def test_merge_tables_replaces_where_only_one_side_is_a_table() -> None:
    assert merge_tables({"a": 1}, {"a": {"b": 2}}) == {"a": {"b": 2}}
    assert merge_tables({"a": {"b": 2}}, {"a": 5}) == {"a": 5}
    assert merge_tables({"a": {"b": 2}}, {"a": None}) == {"a": None}
    assert merge_tables({}, {"a": {"b": 2}}) == {"a": {"b": 2}}
    assert merge_tables({"a": 1}, {}) == {"a": 1}

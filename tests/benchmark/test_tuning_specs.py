"""The tuning protocol file and the `tuned` study spec, as committed in ablations/."""

from __future__ import annotations

import dataclasses
import importlib.util
from pathlib import Path

import pytest

from benchmark.study import spec as study_spec
from benchmark.tune import protocol as tune_protocol
from benchmark.tune.output import toml_dumps

requires_optuna = pytest.mark.skipif(importlib.util.find_spec("optuna") is None,
                                     reason="needs the 'tune' extra (optuna)")


@requires_optuna
def test_the_superseded_protocol_tunes_every_method_on_equal_terms() -> None:
    protocol = tune_protocol.load_protocol("ablations/tuning-equal-2026.toml")
    assert set(protocol.methods) == {"rail", "ddpg-her-bc", "gail", "bc"}
    configs = {m: tune_protocol.tune_config(protocol, m) for m in protocol.methods}
    # One fraction of each method's reduced-grid budget: 200k and 4M env steps.
    assert {m: c.budget_env_steps for m, c in configs.items()} == {
        "rail": 50_000, "ddpg-her-bc": 50_000, "gail": 1_000_000, "bc": 0}
    for config in configs.values():
        assert config.runs == [("expert", 10_000), ("poor", 10_000)]
        assert config.trials == protocol.trials >= 8
        assert config.objective == "auc" and config.enqueue_reference
        assert (config.sampler_multivariate, config.sampler_constant_liar) == (True, True)
        assert config.sampler_startup_trials == protocol.sampler_startup_trials
        assert config.pruner_startup_trials == protocol.pruner_startup_trials
    # The pruner's warm-up is the same share of every trial's evaluations: 2 runs x 11
    # evaluations (0..50k every 5k) and 2 x 41 for gail (0..1M every 25k), a quarter.
    assert configs["rail"].pruner_warmup_evaluations == 22 // 4
    assert configs["gail"].pruner_warmup_evaluations == 82 // 4
    assert "PRICE" in Path("ablations/tuning-equal-2026.toml").read_text()


def _tuned_files(root: Path) -> dict[tuple[str, str], dict]:
    params = {"rail": {"actor_lr": 5e-4}, "ddpg-her-bc": {"bc_loss_weight": 0.02},
              "gail": {"learning_rate": 1e-4}, "bc": {"learning_rate": 5e-4}}
    files = {}
    for task, methods in (("Push", params), ("PickAndPlace", ("rail", "ddpg-her-bc"))):
        for method in methods:
            tuning = {"method": method, "task": "Push", "demo_levels": ["expert", "poor"]}
            if task != "Push":
                tuning["applied_to_task"] = task
            path = root / task / f"{method}.toml"
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(toml_dumps({"schema_version": 1, "params": params[method],
                                             "tuning": tuning}))
            files[task, method] = params[method]
    return files


def test_the_tuned_study_is_the_reduced_grid_cells_with_tuned_parameters(
        tmp_path: Path, monkeypatch) -> None:
    files = _tuned_files(tmp_path)
    monkeypatch.setattr(study_spec, "TUNED_DIR", tmp_path)
    tuned = study_spec.expand_runs(study_spec.load_study_spec("ablations/tuned.toml"))
    reduced = {(r.spec.task, r.spec.method, r.spec.demo_level, r.spec.seed): r.spec
               for r in study_spec.expand_runs(study_spec.load_study_spec(
                   "ablations/reduced.toml"))}
    cells = {(r.spec.task, r.spec.method, r.spec.demo_level) for r in tuned}
    assert len(tuned) == 42 and len(cells) == 14
    assert {(t, m) for t, m, _ in cells} == set(files)
    assert {level for t, m, level in cells if m == "bc"} == {"expert", "good", "medium",
                                                             "poor"}
    for run in tuned:
        spec = run.spec
        reference = reduced[spec.task, spec.method, spec.demo_level, spec.seed]
        # The same cell as the reduced study's, but for the tuned parameters.
        assert dataclasses.replace(reference, config_overrides=files[spec.task, spec.method]) \
            == spec

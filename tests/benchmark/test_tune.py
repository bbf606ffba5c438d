"""Optuna tuning: search spaces, tuning seeds, resumable studies, pruning, tuned files."""

from __future__ import annotations

import dataclasses
import importlib.util
import math
import tomllib
from pathlib import Path

import pytest

from benchmark.cli.tune import study_main
from benchmark.common.seeding import TUNING_SEED_MIN
from benchmark.core.config import config_to_dict
from benchmark.methods import registry
from benchmark.methods.registry import get_method, method_names
from benchmark.run import train as run_train
from benchmark.run.directory import read_curve, read_status
from benchmark.run.spec import RunSpec
from benchmark.run.train import NonFiniteLossError
from benchmark.study.tuned_params import load_tuned_params
from benchmark.tune.output import toml_dumps
from benchmark.tune.search import TuneConfig, objective_value, reference_params, search_space_for
from benchmark.tune.study import StudyMismatchError, describe_storage, open_storage, tune

requires_optuna = pytest.mark.skipif(importlib.util.find_spec("optuna") is None,
                                     reason="needs the 'tune' extra (optuna)")

# Tiny runs: 100-step cycles, evaluations at 0, 100 and 200 env steps on 2 test episodes.
SMALL = {"hidden_sizes": [32, 32], "updates_per_cycle": 5}
TINY = {"method": "ddpg-her", "task": "Reach", "budget_env_steps": 200,
        "eval_every_env_steps": 100, "eval_episodes": 2, "seeds": (10_000,),
        "base_overrides": SMALL}


def _config(tmp_path: Path, **changes) -> TuneConfig:
    return TuneConfig(**{**TINY, "out_dir": tmp_path / "out",
                              "tuned_root": tmp_path / "tuned", **changes})


def _study(config: TuneConfig):
    import optuna

    return optuna.load_study(study_name=config.resolved_study_name,
                             storage=open_storage(config.resolved_storage))


def _demo_level(method: str) -> str | None:
    return "expert" if get_method(method).uses_demos else None


def _corner_trials(space) -> list:
    """FixedTrials at the low and at the high end of every distribution of ``space``."""
    import optuna

    probe = optuna.create_study().ask()
    space(probe)
    corners = []
    for end in (0, -1):
        params = {}
        for name, distribution in probe.distributions.items():
            if isinstance(distribution, optuna.distributions.CategoricalDistribution):
                params[name] = distribution.choices[end]
            else:
                params[name] = (distribution.low, distribution.high)[end]
        corners.append(optuna.trial.FixedTrial(params))
    return corners


# ----- search spaces -------------------------------------------------------------------------
@requires_optuna
@pytest.mark.parametrize("method", method_names())
def test_search_spaces_give_valid_configs_for_every_method(method: str) -> None:
    import optuna

    space = search_space_for(method)
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=1))
    trials = [study.ask() for _ in range(8)] + _corner_trials(space)
    for trial in trials:
        overrides = space(trial)
        assert overrides
        config = RunSpec(method=method, task="Push", seed=TUNING_SEED_MIN,
                              budget_env_steps=0, demo_level=_demo_level(method),
                              config_overrides=overrides).method_config()
        as_dict = config_to_dict(config)
        for name, value in overrides.items():
            assert as_dict[name] == value, (method, name)
    # The overrides are a function of the trial's parameters alone.
    assert space(optuna.trial.FixedTrial(trials[0].params)) == space(trials[0])


@requires_optuna
def test_ablations_search_only_the_fields_their_switches_use() -> None:
    import optuna

    def names(method: str) -> set[str]:
        return set(search_space_for(method)(optuna.create_study().ask()))

    vr = {"imitation_weight_max", "imitation_weight_min"}
    assert vr | {"demo_batch_size", "discriminator"} <= names("rail")
    assert "fixed_imitation_weight" not in names("rail")
    assert not vr & names("rail-no-vr") and "fixed_imitation_weight" in names("rail-no-vr")
    assert "demo_batch_size" not in names("rail-no-hc") | names("rail-no-vr-no-hc")
    assert not vr & names("rail-fixed-w") and "fixed_imitation_weight" in names("rail-fixed-w")
    no_disc = names("rail-no-disc")
    assert not (vr | {"fixed_imitation_weight", "discriminator"}) & no_disc
    assert {"actor_lr", "critic_lr", "demo_batch_size"} <= no_disc


@requires_optuna
def test_ddpg_based_methods_search_the_core_alike_and_gail_keeps_its_discriminator() -> None:
    import optuna

    def distributions(method: str) -> dict:
        trial = optuna.create_study().ask()
        search_space_for(method)(trial)
        return trial.distributions

    reference = distributions("ddpg-her")
    for method in ("ddpg-her-bc", "rail", "rail-no-vr-no-hc"):
        for name in ("actor_lr", "critic_lr"):
            assert distributions(method)[name] == reference[name]
    # Overrides replace whole top-level fields: GAIL's D table keeps its own penalty (1, not 10).
    trial = optuna.trial.FixedTrial({**reference_params("gail"), "discriminator.lr": 5e-4})
    overrides = search_space_for("gail")(trial)
    config = RunSpec(method="gail", task="Push", seed=TUNING_SEED_MIN,
                          budget_env_steps=0, demo_level="expert",
                          config_overrides=overrides).method_config()
    defaults = get_method("gail").config_type()
    assert config.discriminator == dataclasses.replace(defaults.discriminator, lr=5e-4)


def test_a_method_without_a_search_space_is_a_clear_error(monkeypatch) -> None:
    class Bare:
        config_type = TuneConfig  # any dataclass: never trained here
        uses_demos = False

        def train(self, *args, **kwargs):
            raise AssertionError("not called")

    monkeypatch.setitem(registry._REGISTRY, "bare", Bare())
    with pytest.raises(ValueError, match="method 'bare' declares no search space"):
        search_space_for("bare")
    with pytest.raises(ValueError, match="unknown method"):
        search_space_for("no-such-method")


# ----- config --------------------------------------------------------------------------------
def test_tuning_seeds_must_lie_outside_the_evaluation_seeds(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"'seeds'.*>= 10000.*\[0, 99\]"):
        _config(tmp_path, seeds=(10_000, 99, 0))
    with pytest.raises(ValueError, match="'seeds': need distinct"):
        _config(tmp_path, seeds=(10_000, 10_000))
    with pytest.raises(ValueError, match="needs demonstrations"):
        _config(tmp_path, method="rail")
    with pytest.raises(ValueError, match="no quality levels for task 'Reach'"):
        _config(tmp_path, method="rail", demo_levels=("expert",))
    with pytest.raises(ValueError, match="not_a_field"):
        _config(tmp_path, base_overrides={"not_a_field": 1})
    assert _config(tmp_path, seeds=[10_000, 12_345]).seeds == (10_000, 12_345)


def test_objective_is_the_mean_of_the_last_evaluations_over_seeds() -> None:
    # seed A: last 3 of [0, .5, 1, .5] -> 2/3; seed B has only 2 evaluations -> 0.125.
    value = objective_value([[0.0, 0.5, 1.0, 0.5], [0.0, 0.25]], last_evaluations=3)
    assert value == pytest.approx((2 / 3 + 0.125) / 2)
    with pytest.raises(ValueError, match="at least one evaluation"):
        objective_value([[0.5], []])


@requires_optuna
def test_storage_is_a_journal_file_or_an_rdb_url(tmp_path: Path) -> None:
    import optuna

    assert isinstance(open_storage(tmp_path / "j.log"), optuna.storages.JournalStorage)
    rdb = open_storage(f"sqlite:///{tmp_path / 'tune.db'}")
    assert isinstance(rdb, optuna.storages.RDBStorage)
    masked = describe_storage("postgresql://tuner:secret@db.example/optuna")
    assert "secret" not in masked and "tuner" in masked and "db.example" in masked
    config = _config(tmp_path)
    assert config.resolved_storage == str(tmp_path / "out" / "ddpg-her-Reach" / "journal.log")


# ----- studies -------------------------------------------------------------------------------
@requires_optuna
def test_a_study_writes_the_best_params_and_a_rerun_continues_it(tmp_path: Path) -> None:
    from optuna.trial import TrialState

    config = _config(tmp_path, trials=2)
    result = tune(config, progress=False, command=["pytest"])
    study = _study(config)
    assert [t.state for t in study.trials] == [TrialState.COMPLETE] * 2
    first_params = [t.params for t in study.trials]
    for trial in study.trials:  # each trial's value is its run's curve, as the protocol says
        curve = read_curve(config.trial_directory(trial.number) / "seed10000")
        assert [r.env_steps for r in curve] == [0, 100, 200]
        assert trial.intermediate_values == {i: r.success_rate for i, r in enumerate(curve)}
        assert trial.value == pytest.approx(objective_value([[r.success_rate
                                                                   for r in curve]]))
    document = tomllib.loads(result.tuned_file.read_text())
    assert result.tuned_file == tmp_path / "tuned" / "Reach" / "ddpg-her.toml"
    assert document["params"] == study.best_params == result.best_params
    assert document["tuning"]["optuna_params"] == study.best_params
    assert document["tuning"]["best_value"] == study.best_value
    assert document["tuning"]["best_trial"] == study.best_trial.number
    assert document["tuning"]["trials_complete"] == 2
    assert document["tuning"]["seeds"] == [10_000]
    assert document["tuning"]["provenance"]["command"] == "pytest"
    assert load_tuned_params("Reach", "ddpg-her", root=tmp_path / "tuned") \
        == study.best_params
    assert result.importance_plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert set(result.importances) == set(study.best_params)

    again = tune(config, progress=False)  # the study is complete: nothing is redone
    assert len(_study(config).trials) == 2
    assert again.best_params == result.best_params
    assert not config.trial_directory(2).exists()

    more = tune(dataclasses.replace(config, trials=3), progress=False)
    trials = _study(config).trials
    assert [t.number for t in trials] == [0, 1, 2] and more.trials_complete == 3
    assert [t.params for t in trials[:2]] == first_params

    with pytest.raises(StudyMismatchError, match=r"budget_env_steps=200"):
        tune(dataclasses.replace(config, budget_env_steps=300), progress=False)


@requires_optuna
def test_a_resumed_study_samples_what_an_unbroken_one_does(tmp_path: Path) -> None:
    resumed = _config(tmp_path / "a", trials=1)
    tune(resumed, progress=False)
    tune(dataclasses.replace(resumed, trials=2), progress=False)
    unbroken = _config(tmp_path / "b", trials=2)
    tune(unbroken, progress=False)
    assert [t.params for t in _study(resumed).trials] \
        == [t.params for t in _study(unbroken).trials]
    other = _config(tmp_path / "c", trials=1, sampler_seed=1)
    tune(other, progress=False)
    assert _study(other).trials[0].params != _study(unbroken).trials[0].params


@requires_optuna
def test_the_pruner_stops_a_trial_which_is_recorded_as_pruned(tmp_path: Path) -> None:
    import optuna
    from optuna.trial import TrialState

    config = _config(tmp_path, trials=1, seeds=(10_000, 10_001))
    # No success rate reaches 1.1: pruned at its first report.
    result = tune(config, progress=False,
                       pruner=optuna.pruners.ThresholdPruner(lower=1.1))
    (trial,) = _study(config).trials
    assert trial.state == TrialState.PRUNED and list(trial.intermediate_values) == [0]
    first_seed = config.trial_directory(0) / "seed10000"
    assert [r.env_steps for r in read_curve(first_seed)] == [0]  # training stopped
    assert read_status(first_seed)["state"] == "running"  # stopped early, not done
    assert not (config.trial_directory(0) / "seed10001").exists()  # nor run the next seed
    assert (result.trials_pruned, result.trials_complete, result.tuned_file) == (1, 0, None)
    assert not (tmp_path / "tuned").exists()
    tune(config, progress=False)  # a pruned trial counts toward the budget
    assert len(_study(config).trials) == 1


@requires_optuna
def test_a_trial_whose_losses_diverge_scores_zero(tmp_path: Path, monkeypatch) -> None:
    real_check = run_train.check_finite_losses

    def nan_at_100_steps(record) -> None:  # as if a loss had become NaN by env step 100
        if record.env_steps == 100:
            raise NonFiniteLossError("non-finite critic_loss at env step 100")
        real_check(record)

    monkeypatch.setattr(run_train, "check_finite_losses", nan_at_100_steps)
    config = _config(tmp_path, trials=1)
    result = tune(config, progress=False)
    (trial,) = _study(config).trials
    assert trial.value == 0.0 and "seed10000: non-finite" in trial.user_attrs["diverged"]
    assert (result.trials_complete, result.trials_diverged) == (1, 1)
    assert read_status(config.trial_directory(0) / "seed10000")["state"] == "failed"


@requires_optuna
def test_the_command_line_runs_a_study(tmp_path: Path, capsys) -> None:
    argv = ["--method", "ddpg-her", "--task", "Reach", "--trials", "1", "--steps", "100",
            "--eval-every", "100", "--eval-episodes", "1", "--seeds", "10000",
            "--out", str(tmp_path / "out"), "--tuned-dir", str(tmp_path / "tuned"), "--quiet"]
    assert study_main(argv) == 0
    output = capsys.readouterr().out
    assert "1 complete, 0 pruned" in output and "ddpg-her.toml" in output
    params = load_tuned_params("Reach", "ddpg-her", root=tmp_path / "tuned")
    assert set(params) == {"actor_lr", "critic_lr", "batch_size", "polyak", "noise_std",
                           "random_action_probability"}
    assert study_main([*argv[:4], "--seeds", "3"]) == 2
    assert "tuning seeds must be >= 10000" in capsys.readouterr().err


# ----- tuned files ---------------------------------------------------------------------------
def _write(root: Path, name: str, text: str) -> Path:
    path = root / "Push" / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def test_tuned_files_round_trip_and_bad_ones_name_the_file_and_field(tmp_path: Path) -> None:
    params = {"actor_lr": 1e-05, "discriminator": {"hidden_sizes": [64, 64], "lr": 3e-4,
                                                   "batch_size": 256,
                                                   "gradient_penalty": "wgan-gp",
                                                   "gradient_penalty_coef": 10.0},
              "demo_batch_size": 64}
    document = {"schema_version": 1, "params": params, "tuning": {
        "method": "rail", "task": "Push", "demo_levels": ["poor"], "none_is_left_out": None,
        "optuna_params": {"discriminator.lr": 3e-4}, "empty": {},
        "note": 'quotes " and \\ and ü', "best_value": math.inf}}
    text = toml_dumps(document)
    path = _write(tmp_path, "rail-poor.toml", text)
    del document["tuning"]["none_is_left_out"]
    assert tomllib.loads(text) == document
    assert load_tuned_params("Push", "rail", "poor", root=tmp_path) == params

    with pytest.raises(FileNotFoundError,
                       match=r"no file .*rail-expert\.toml or .*/rail\.toml.*nox -s tune"):
        load_tuned_params("Push", "rail", "expert", root=tmp_path)
    with pytest.raises(ValueError, match=r"tuning\.demo_levels.*'poor'"):
        _write(tmp_path, "rail-good.toml", text)
        load_tuned_params("Push", "rail", "good", root=tmp_path)
    cases = {
        r"\[params\]: unknown config field\(s\) \['not_a_field'\]":
            text.replace("demo_batch_size = 64", "not_a_field = 64"),
        r"\[params\]: .*'actor_lr': expected a number":
            text.replace("actor_lr = 1e-05", 'actor_lr = "fast"'),
        "field 'schema_version'": text.replace("schema_version = 1", "schema_version = 7"),
        "not valid TOML": text + "[params\n",
    }
    for message, bad_text in cases.items():
        _write(tmp_path, "rail-poor.toml", bad_text)
        with pytest.raises(ValueError, match=message) as error:
            load_tuned_params("Push", "rail", "poor", root=tmp_path)
        assert str(path) in str(error.value)


def test_a_method_file_serves_every_level_and_a_transfer_file_another_task(
        tmp_path: Path) -> None:
    def document(tuning: dict) -> str:
        return toml_dumps({"schema_version": 1, "params": {"actor_lr": 2e-4},
                                 "tuning": {"method": "rail", **tuning}})

    _write(tmp_path, "rail.toml", document({"task": "Push", "demo_levels": ["expert", "poor"]}))
    for level in ("expert", "good", "poor"):  # tuned over two levels: used at every level
        assert load_tuned_params("Push", "rail", level, root=tmp_path) == {"actor_lr": 2e-4}
    # A level's own file wins over the method's.
    _write(tmp_path, "rail-good.toml", document({"task": "Push", "demo_levels": ["good"]})
           .replace("0.0002", "0.0005"))
    assert load_tuned_params("Push", "rail", "good", root=tmp_path) == {"actor_lr": 5e-4}
    assert load_tuned_params("Push", "rail", "poor", root=tmp_path) == {"actor_lr": 2e-4}
    # Parameters tuned on Push, used on PickAndPlace: the file says both.
    moved = tmp_path / "PickAndPlace" / "rail.toml"
    moved.parent.mkdir()
    moved.write_text(document({"task": "Push", "applied_to_task": "PickAndPlace"}))
    assert load_tuned_params("PickAndPlace", "rail", "poor", root=tmp_path) \
        == {"actor_lr": 2e-4}
    moved.write_text(document({"task": "Push"}))
    with pytest.raises(ValueError, match=r"'tuning\.task'.*'Push', asked for 'PickAndPlace'"):
        load_tuned_params("PickAndPlace", "rail", "poor", root=tmp_path)

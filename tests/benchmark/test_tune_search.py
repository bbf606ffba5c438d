"""One tuning study's search (:mod:`benchmark.tune.search`) without training: the study's
settings and their refusals (exact messages), the names and protocol it records, the
objectives and the pruner's step arithmetic on hand-made curves where the auc, the final
success and the success at a step rank runs differently, the trial's bookkeeping
(attributes, directories, a retry, a prune) through a stub method that plays scripted
curves, and the reference parameters of stub search spaces. Every expected number is
written by hand, its arithmetic beside it."""

from __future__ import annotations

import dataclasses
import types
from pathlib import Path
from typing import Any

import pytest

from benchmark.core.evaluation import EvaluationRecord
from benchmark.methods import registry
from benchmark.tune import search
from benchmark.tune.search import (
    ATTEMPT_WALL_ATTR,
    TuneConfig,
    evaluations_per_run,
    make_objective,
    objective_value,
    reference_params,
    run_auc,
    search_space_for,
)

optuna = pytest.importorskip("optuna", reason="needs the 'tune' extra (optuna)")

CURVES: dict[str, dict[int, list[tuple[int, float]]]] = {
    # Budget 250, evaluations every 100 env steps and the budget's at 250.
    # seed 10000 rises late: auc (0+0)/2*100 + (0+.2)/2*100 + (.2+1)/2*50 = 0+10+30 = 40
    #   -> .16; final 1.0; success at 100: 0.
    # seed 10001 rises early and falls: (0+.8)/2*100 + (.8+.8)/2*100 + (.8+.2)/2*50
    #   = 40+80+25 = 145 -> .58; final .2; success at 100: .8.
    "split": {10_000: [(0, 0.0), (100, 0.0), (200, 0.2), (250, 1.0)],
              10_001: [(0, 0.0), (100, 0.8), (200, 0.8), (250, 0.2)]},
}


@dataclasses.dataclass(frozen=True)
class Inner:
    lr: float = 3e-4


@dataclasses.dataclass(frozen=True)
class StubConfig:
    """The stub's knobs: which curve it plays, and fields for search spaces to search."""

    curve: str = "split"
    lr: float = 1e-3
    hidden_sizes: tuple[int, ...] = (64, 64)
    uneven_sizes: tuple[int, ...] = (32, 64)
    inner: Inner = dataclasses.field(default_factory=Inner)


class Scripted:
    """Trains nothing: hands the recorder its scripted evaluations, stopping when told."""

    config_type = StubConfig
    uses_demos = False
    supports_checkpointing = False

    def train(self, env_factory, demos, budget_env_steps, seed, config=None, *,
              evaluation=None, recorder=None) -> list[EvaluationRecord]:
        records = []
        for env_steps, success in CURVES[(config or StubConfig()).curve][seed]:
            records.append(EvaluationRecord(env_steps=env_steps, success_rate=success,
                                            mean_return=-50.0 * (1 - success),
                                            mean_final_distance=0.1, wall_s=0.0, episodes=10))
            if recorder is not None and recorder(records[-1]):
                break
        return records


def _good_space(trial: Any) -> dict[str, object]:
    width = trial.suggest_categorical("hidden_width", [32, 64, 128])
    return {"lr": trial.suggest_float("lr", 1e-4, 1e-2, log=True),
            "hidden_sizes": [width, width],
            "inner": {"lr": trial.suggest_float("inner.lr", 1e-4, 1e-3)}}


@pytest.fixture
def stub(monkeypatch: pytest.MonkeyPatch) -> str:
    """The stub registered as ``stub`` in a copy of the registry the test's end throws
    away."""
    registry.method_names()  # the built-ins first, so the copy holds them
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    registry.register_method("stub")(Scripted())
    return "stub"


class _Bar:
    def __init__(self) -> None:
        self.texts: list[str] = []

    def set_postfix_str(self, text: str) -> None:
        self.texts.append(text)


def _config(tmp_path: Path, **changes: Any) -> TuneConfig:
    return TuneConfig(**{"method": "stub", "task": "Reach", "budget_env_steps": 250,
                         "eval_every_env_steps": 100, "seeds": (10_000, 10_001),
                         "out_dir": tmp_path, **changes})


# ----- search spaces -------------------------------------------------------------------------
def test_a_method_without_a_callable_search_space_is_told_what_to_give(
        stub: str, monkeypatch: pytest.MonkeyPatch) -> None:
    message = ("method 'stub' declares no search space: give it a search_space(trial) -> "
               "dict of config overrides (as benchmark/methods/ddpg_her.py does)")
    with pytest.raises(ValueError) as error:
        search_space_for(stub)
    assert str(error.value) == message
    monkeypatch.setattr(Scripted, "search_space", "not callable", raising=False)
    with pytest.raises(ValueError) as error:
        search_space_for(stub)
    assert str(error.value) == message
    monkeypatch.setattr(Scripted, "search_space", staticmethod(_good_space), raising=False)
    assert search_space_for(stub) is _good_space


# ----- config --------------------------------------------------------------------------------
@pytest.mark.parametrize(("changes", "message"), [
    ({"trials": 0}, "'trials': must be >= 1; got 0"),
    ({"budget_env_steps": -1}, "'budget_env_steps': must be >= 0; got -1"),
    ({"eval_every_env_steps": 0}, "'eval_every_env_steps': must be >= 1; got 0"),
    ({"eval_episodes": 0}, "'eval_episodes': must be >= 1; got 0"),
    ({"demo_episodes": 0}, "'demo_episodes': must be >= 1; got 0"),
    ({"objective_last_evaluations": 0}, "'objective_last_evaluations': must be >= 1; got 0"),
    ({"heartbeat_interval_s": 0, "heartbeat_grace_s": 5},
     "'heartbeat_interval_s': must be >= 1; got 0"),
    ({"heartbeat_interval_s": 60, "heartbeat_grace_s": 60},
     "'heartbeat_grace_s': must exceed heartbeat_interval_s (60); got 60"),
    ({"sampler_startup_trials": -1}, "'sampler_startup_trials': must be >= 0; got -1"),
    ({"pruner_startup_trials": -1}, "'pruner_startup_trials': must be >= 0; got -1"),
    ({"pruner_warmup_evaluations": -1}, "'pruner_warmup_evaluations': must be >= 0; got -1"),
    ({"objective": "final"},
     "'objective': expected one of ['auc', 'last_evaluations']; got 'final'"),
    ({"seeds": ()}, "'seeds': need at least one tuning seed"),
    ({"seeds": (10_000, 10_001.0)}, "'seeds': need integers; got [10000, 10001.0]"),
    ({"seeds": (10_000, True)}, "'seeds': need integers; got [10000, True]"),
    ({"seeds": (10_001, 10_000, 10_001)}, "'seeds': need distinct seeds; got [10001, 10000, "
                                          "10001]"),
    ({"seeds": (10_000, 7, 3)}, "'seeds': tuning seeds must be >= 10000, disjoint from the "
                                "evaluation studies' seeds (0, 1, ...); got [3, 7]"),
    ({"study_name": "a/b"}, "'study_name': need letters, digits, '_', '.', '-' (it names a "
                            "folder); got 'a/b'"),
    ({"study_name": ""}, "'study_name': need letters, digits, '_', '.', '-' (it names a "
                         "folder); got ''"),
])
def test_each_bad_setting_is_refused_by_name(tmp_path: Path, stub: str,
                                             changes: dict[str, Any], message: str) -> None:
    with pytest.raises(ValueError) as error:
        _config(tmp_path, **changes)
    assert str(error.value) == f"config field {message}"


def test_the_lowest_allowed_settings_are_accepted(tmp_path: Path, stub: str) -> None:
    config = _config(tmp_path, trials=1, budget_env_steps=0, eval_every_env_steps=1,
                     eval_episodes=1, demo_episodes=1, objective_last_evaluations=1,
                     heartbeat_interval_s=1, heartbeat_grace_s=2, sampler_startup_trials=0,
                     pruner_startup_trials=0, pruner_warmup_evaluations=0,
                     seeds=[10_000], study_name="Az09_.-", objective="auc")
    assert config.seeds == (10_000,) and config.resolved_study_name == "Az09_.-"


def test_settings_are_stored_as_tuples_paths_and_a_copied_dict(tmp_path: Path) -> None:
    overrides = {"hidden_sizes": [32, 32]}
    config = TuneConfig(method="ddpg-her", task="Reach", seeds=[10_000],
                        out_dir=str(tmp_path / "o"), tuned_root=str(tmp_path / "t"),
                        base_overrides=overrides)
    overrides["actor_lr"] = 1.0  # the caller's dict changed afterwards
    assert config.seeds == (10_000,) and config.demo_levels == ()
    assert config.out_dir == tmp_path / "o" and config.tuned_root == tmp_path / "t"
    assert config.base_overrides == {"hidden_sizes": [32, 32]}


def test_demo_levels_must_be_distinct_and_known_for_the_task(tmp_path: Path) -> None:
    with pytest.raises(ValueError) as error:
        TuneConfig(method="rail", task="Push", demo_levels=("expert", "expert"))
    assert str(error.value) == ("config field 'demo_levels': need distinct levels; got "
                                "['expert', 'expert']")
    with pytest.raises(ValueError, match="unknown demo level 'superb'"):
        TuneConfig(method="rail", task="Push", demo_levels=("superb",))
    with pytest.raises(ValueError, match="no quality levels for task 'Reach'"):
        TuneConfig(method="rail", task="Reach", demo_levels=("expert",))
    with pytest.raises(ValueError, match="unknown config field"):
        TuneConfig(method="ddpg-her", task="Reach", base_overrides={"nope": 1})


def test_a_trial_runs_levels_outer_seeds_inner_and_names_them(tmp_path: Path) -> None:
    config = TuneConfig(method="rail", task="Push", demo_levels=("expert", "poor"),
                        seeds=(10_000, 10_001), out_dir=tmp_path)
    assert config.runs == [("expert", 10_000), ("expert", 10_001), ("poor", 10_000),
                           ("poor", 10_001)]
    assert config.file_level is None and config.resolved_study_name == "rail-Push"
    one = dataclasses.replace(config, demo_levels=("poor",))
    assert one.file_level == "poor" and one.resolved_study_name == "rail-Push-poor"
    assert one.study_dir == tmp_path / "rail-Push-poor"
    assert one.resolved_storage == str(tmp_path / "rail-Push-poor" / "journal.log")
    assert one.trial_directory(7) == tmp_path / "rail-Push-poor" / "trial-0007"
    assert one.trial_directory(12345) == tmp_path / "rail-Push-poor" / "trial-12345"
    named = dataclasses.replace(one, study_name="mine", storage="sqlite:///x.db")
    assert named.resolved_study_name == "mine" and named.study_dir == tmp_path / "mine"
    assert named.resolved_storage == "sqlite:///x.db"
    assert TuneConfig.run_directory_name("poor", 10_000) == "poor-seed10000"
    assert TuneConfig.run_directory_name(None, 10_000) == "seed10000"
    no_demos = TuneConfig(method="ddpg-her", task="Reach", seeds=(10_000, 10_001))
    assert no_demos.runs == [(None, 10_000), (None, 10_001)]
    assert no_demos.file_level is None and no_demos.resolved_study_name == "ddpg-her-Reach"


def test_a_runs_spec_lays_the_sampled_overrides_over_the_fixed_ones(tmp_path: Path) -> None:
    config = TuneConfig(method="rail", task="Push", demo_levels=("poor",), seeds=(10_001,),
                        budget_env_steps=400, eval_every_env_steps=200, eval_episodes=3,
                        demo_episodes=7, demo_seed=5,
                        base_overrides={"hidden_sizes": [32, 32]})
    spec = config.run_spec(10_001, {"actor_lr": 5e-4}, "poor")
    assert (spec.method, spec.task, spec.seed, spec.budget_env_steps, spec.demo_level,
            spec.demo_episodes, spec.demo_seed, spec.eval_every_env_steps,
            spec.eval_episodes) == ("rail", "Push", 10_001, 400, "poor", 7, 5, 200, 3)
    assert spec.config_overrides == {"hidden_sizes": [32, 32], "actor_lr": 5e-4}
    with pytest.raises(ValueError) as error:
        config.run_spec(10_001, {"hidden_sizes": [8], "actor_lr": 1.0, "batch_size": 2},
                        "poor")
    assert str(error.value) == ("sampled field(s) ['hidden_sizes'] are also fixed by "
                                "base_overrides")
    assert TuneConfig(method="ddpg-her", task="Reach").run_spec(10_000, {}).demo_level is None


def test_the_protocol_record_and_the_objective_in_words(tmp_path: Path) -> None:
    config = TuneConfig(method="rail", task="Push", demo_levels=("poor",), seeds=(10_001,),
                        budget_env_steps=400, eval_every_env_steps=200, eval_episodes=3,
                        demo_episodes=7, demo_seed=5, base_overrides={"hidden_sizes": (32,)},
                        objective_last_evaluations=4)
    assert config.protocol() == {
        "method": "rail", "task": "Push", "demo_levels": ["poor"], "budget_env_steps": 400,
        "eval_every_env_steps": 200, "eval_episodes": 3, "seeds": [10_001],
        "demo_episodes": 7, "demo_seed": 5, "base_overrides": {"hidden_sizes": [32]},
        "objective": "last_evaluations", "objective_last_evaluations": 4}
    assert list(config.protocol()) == sorted(config.protocol())
    assert config.objective_description() == (
        "mean success_rate over the last 4 evaluations of each run, averaged over the runs")
    assert dataclasses.replace(config, objective="auc").objective_description() == (
        "auc (benchmark.report.metrics: area under the success curve over [0, 400] env "
        "steps / budget; with budget 0 the single evaluation's success) of each run, "
        "averaged over the runs")


def test_the_defaults_are_the_protocols() -> None:
    config = TuneConfig(method="ddpg-her", task="Reach")
    assert (config.trials, config.budget_env_steps, config.eval_every_env_steps,
            config.eval_episodes, config.seeds) == (20, 50_000, 5_000, 10, (10_000, 10_001))
    assert (config.demo_episodes, config.demo_seed, config.objective,
            config.objective_last_evaluations) == (100, 0, "last_evaluations", 3)
    assert (config.storage, config.study_name, config.sampler_seed,
            config.sampler_startup_trials, config.sampler_multivariate,
            config.sampler_constant_liar, config.pruner_startup_trials,
            config.pruner_warmup_evaluations, config.enqueue_reference,
            config.heartbeat_interval_s, config.heartbeat_grace_s) == (
        None, None, 0, 10, False, False, 5, 2, False, 60, 300)
    assert (config.out_dir, config.tuned_root) == (Path("runs/tuning"), Path("runs/tuned"))


# ----- objectives ----------------------------------------------------------------------------
def test_last_evaluations_mean_each_runs_tail_then_the_runs() -> None:
    curves = [[0.0, 0.0, 0.2, 1.0], [0.0, 0.8, 0.8, 0.2]]
    # default 3: (0+.2+1)/3 = .4 and (.8+.8+.2)/3 = .6 -> .5
    assert objective_value(curves) == pytest.approx(0.5)
    # final success: 1.0 and .2 -> .6 (auc ranks the runs the other way: .16 < .58)
    assert objective_value(curves, 1) == pytest.approx(0.6)
    # more than a run has: all of it, (0+0+.2+1)/4 = .3 and (0+.8+.8+.2)/4 = .45 -> .375
    assert objective_value(curves, 9) == pytest.approx(0.375)
    assert type(objective_value([[1]], 1)) is float
    for bad in ([], [[0.5], []]):
        with pytest.raises(ValueError) as error:
            objective_value(bad)
        assert str(error.value) == "need at least one evaluation per run"


def test_run_auc_over_the_budget_so_far_and_offline() -> None:
    steps, late, early = [0, 100, 200, 250], [0.0, 0.0, 0.2, 1.0], [0.0, 0.8, 0.8, 0.2]
    assert run_auc(steps, late, 250) == pytest.approx(40 / 250)   # 0 + 10 + 30
    assert run_auc(steps, early, 250) == pytest.approx(145 / 250)  # 40 + 80 + 25
    # so far, through 200 env steps, still over the budget: (40 + 80) / 250
    assert run_auc(steps[:3], early[:3], 250, upto=200) == pytest.approx(120 / 250)
    # upto past the budget counts to the budget only
    assert run_auc(steps, early, 250, upto=400) == pytest.approx(145 / 250)
    assert run_auc(steps[:2], early[:2], 250, upto=100.0) == pytest.approx(40 / 250)
    assert run_auc(steps[:1], early[:1], 250, upto=0) == 0.0
    # offline (budget 0): the last evaluation's success
    assert run_auc([0, 0], [0.25, 0.75], 0) == 0.75


def test_evaluations_per_run_count_zero_each_period_and_the_budget() -> None:
    assert evaluations_per_run(300, 100) == 4   # 0, 100, 200, 300
    assert evaluations_per_run(250, 100) == 4   # 0, 100, 200, 250
    assert evaluations_per_run(299, 100) == 4
    assert evaluations_per_run(99, 100) == 2    # 0, 99
    assert evaluations_per_run(0, 100) == 1


# ----- the pruner's steps and values (the reporter, on a recording trial) ---------------------
class _Trial:
    """The trial calls the reporter makes, recorded; ``prune`` answers should_prune."""

    def __init__(self, prune: bool = False) -> None:
        self.number = 3
        self.reports: list[tuple[int, float]] = []
        self.user_attrs: dict[str, Any] = {}
        self.prune = prune

    def report(self, value: float, step: int) -> None:
        self.reports.append((step, value))

    def set_user_attr(self, key: str, value: Any) -> None:
        self.user_attrs[key] = value

    def should_prune(self) -> bool:
        return self.prune


def _record(env_steps: int, success: float) -> EvaluationRecord:
    return EvaluationRecord(env_steps=env_steps, success_rate=success, mean_return=0.0,
                            mean_final_distance=0.0, wall_s=0.0, episodes=1)


def test_evaluations_report_at_their_runs_slots_late_ones_keep_theirs(
        tmp_path: Path, stub: str) -> None:
    """Budget 250 every 100: 4 slots a run (0, 100, 200, the budget's). An evaluation late
    in its cycle keeps the slot due at or before it; any at or past the budget takes the
    last; the second run's slots are 4-7."""
    trial, bar = _Trial(), _Bar()
    reporter = search._TrialReporter(trial, bar, _config(tmp_path))
    assert reporter.per_run == 4
    reporter.start_run(0, "seed10000", [])
    for env_steps, success in ((0, 0.1), (199, 0.2), (250, 0.3)):
        reporter(_record(env_steps, success))
    reporter.finish_run(0.5)
    reporter.start_run(1, "seed10001", [])
    for env_steps, success in ((120, 0.4), (240, 0.5), (360, 0.6)):
        reporter(_record(env_steps, success))
    assert trial.reports == [(0, 0.1), (1, 0.2), (3, 0.3), (5, 0.4), (6, 0.5), (7, 0.6)]
    assert bar.texts[-1] == "trial 3 seed10001: 360 steps, success 0.60"


def test_a_resumed_runs_earlier_evaluations_are_reported_once(tmp_path: Path,
                                                              stub: str) -> None:
    """A resumed run hands its earlier records to ``start_run`` (reported at their slots)
    and may repeat its last evaluation: reported once."""
    trial = _Trial()
    reporter = search._TrialReporter(trial, _Bar(), _config(tmp_path))
    reporter.start_run(1, "seed10001", [_record(0, 0.0), _record(100, 0.8)])
    assert trial.reports == [(4, 0.0), (5, 0.8)]
    reporter(_record(100, 0.8))  # repeated at the resume
    reporter(_record(200, 0.8))
    assert trial.reports == [(4, 0.0), (5, 0.8), (6, 0.8)]


def test_under_auc_each_report_is_the_trials_objective_so_far(tmp_path: Path,
                                                              stub: str) -> None:
    """(finished runs' aucs + this run's area so far / 250) / 2 runs; the second run's area
    starts again from its own evaluations."""
    trial = _Trial()
    reporter = search._TrialReporter(trial, _Bar(), _config(tmp_path, objective="auc"))
    reporter.start_run(0, "seed10000", [])
    for env_steps, success in CURVES["split"][10_000]:
        reporter(_record(env_steps, success))
    reporter.finish_run(40 / 250)
    reporter.start_run(1, "seed10001", [])
    for env_steps, success in CURVES["split"][10_001][:3]:
        reporter(_record(env_steps, success))
    assert [step for step, _ in trial.reports] == [0, 1, 2, 3, 4, 5, 6]
    assert [value for _, value in trial.reports] == pytest.approx([
        0.0, 0.0,
        10 / 250 / 2,   # (0+.2)/2*100 = 10
        40 / 250 / 2,   # 10 + (.2+1)/2*50 = 40: the run's auc .16 -> .08
        (40 / 250 + 0) / 2,
        (40 / 250 + 40 / 250) / 2,   # (0+.8)/2*100 = 40
        (40 / 250 + 120 / 250) / 2,  # 40 + (.8+.8)/2*100 = 120
    ], abs=1e-12)


def test_the_reporter_says_when_to_prune_and_keeps_the_attempts_wall(
        tmp_path: Path, stub: str, monkeypatch: pytest.MonkeyPatch) -> None:
    clock = iter([100.0, 112.5, 130.0, 0.0, 0.0])
    monkeypatch.setattr(search, "time", types.SimpleNamespace(monotonic=lambda: next(clock)))
    trial = _Trial(prune=True)
    reporter = search._TrialReporter(trial, _Bar(), _config(tmp_path))
    assert not reporter.pruned and reporter.finished_values == []
    reporter.start_run(0, "seed10000", [])
    assert reporter(_record(0, 0.0)) is True and reporter.pruned
    assert trial.user_attrs == {ATTEMPT_WALL_ATTR: 12.5}
    reporter.record_wall()
    assert trial.user_attrs == {ATTEMPT_WALL_ATTR: 30.0}
    assert search._TrialReporter(_Trial(), _Bar(), _config(tmp_path))(
        _record(0, 0.0)) is False


# ----- a trial through the study's objective (stub runs) -------------------------------------
def _tell(config: TuneConfig, study: Any, trial: Any, bar: Any = None) -> Any:
    objective = make_objective(config, lambda t: {"curve": "split"}, bar or _Bar(), None)
    study.tell(trial, objective(trial))
    return study.trials[trial.number]


def test_a_trials_attributes_value_and_runs(tmp_path: Path, stub: str,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(search.platform, "node", lambda: "host-a")
    monkeypatch.setattr(search.os, "getpid", lambda: 4242)
    config = _config(tmp_path, objective="last_evaluations", objective_last_evaluations=3)
    study = optuna.create_study(direction="maximize", pruner=optuna.pruners.NopPruner())
    bar = _Bar()
    trial = _tell(config, study, study.ask(), bar)
    # last 3: (0+.2+1)/3 = .4 and (.8+.8+.2)/3 = .6 -> .5
    assert trial.value == pytest.approx(0.5)
    assert trial.user_attrs["value_by_run"] == pytest.approx({"seed10000": 0.4,
                                                              "seed10001": 0.6})
    assert trial.user_attrs["config_overrides"] == {"curve": "split"}
    assert trial.user_attrs["worker"] == {"host": "host-a", "pid": 4242}
    assert trial.user_attrs["directory"] == "trial-0000"
    assert trial.user_attrs[ATTEMPT_WALL_ATTR] >= 0
    assert trial.intermediate_values == {0: 0.0, 1: 0.0, 2: 0.2, 3: 1.0,
                                         4: 0.0, 5: 0.8, 6: 0.8, 7: 0.2}
    assert sorted(p.name for p in (tmp_path / "stub-Reach" / "trial-0000").iterdir()) == [
        "seed10000", "seed10001"]
    assert bar.texts[0] == "trial 0 seed10000: 0 steps, success 0.00"
    # auc ranks the same trial by the other run: (.16 + .58) / 2 = .37
    auc = _tell(dataclasses.replace(config, objective="auc", study_name="auc"), study,
                study.ask())
    assert auc.value == pytest.approx(0.37)
    assert auc.user_attrs["value_by_run"] == pytest.approx({"seed10000": 0.16,
                                                            "seed10001": 0.58})


def test_a_pruned_trial_stops_its_run_and_trains_no_other(tmp_path: Path, stub: str) -> None:
    config = _config(tmp_path)
    # pruned at the first report whose value is below .5: the second evaluation (0 at 100)
    study = optuna.create_study(direction="maximize",
                                pruner=optuna.pruners.ThresholdPruner(lower=0.5, n_warmup_steps=1))
    objective = make_objective(config, lambda t: {"curve": "split"}, _Bar(), None)
    trial = study.ask()
    with pytest.raises(optuna.TrialPruned) as error:
        objective(trial)
    assert str(error.value) == "success 0.00 at env step 100 of seed10000"
    assert not (tmp_path / "stub-Reach" / "trial-0000" / "seed10001").exists()


def test_a_directory_holding_another_storages_runs_is_refused(tmp_path: Path,
                                                              stub: str) -> None:
    config = _config(tmp_path)
    directory = tmp_path / "stub-Reach" / "trial-0000"
    directory.mkdir(parents=True)
    study = optuna.create_study(direction="maximize")
    assert _tell(config, study, study.ask()).value == pytest.approx(0.5)  # empty: used
    other = tmp_path / "other"
    (other / "stub-Reach" / "trial-0000" / "seed10000").mkdir(parents=True)
    config = dataclasses.replace(config, out_dir=other)
    study = optuna.create_study(direction="maximize")
    objective = make_objective(config, lambda t: {"curve": "split"}, _Bar(), None)
    with pytest.raises(ValueError) as error:
        objective(study.ask())
    assert str(error.value) == (
        f"{other / 'stub-Reach' / 'trial-0000'} already holds runs that the study's storage "
        f"({other / 'stub-Reach' / 'journal.log'}) does not know; delete it or use another "
        "--out or --study-name")


def test_a_retry_continues_its_failed_trials_directory(tmp_path: Path, stub: str) -> None:
    """Trial 1 re-enqueued for failed trial 0: it uses trial-0000 (its finished runs kept,
    their evaluations reported again at their slots) and makes no trial-0001."""
    config = _config(tmp_path)
    study = optuna.create_study(direction="maximize", pruner=optuna.pruners.NopPruner())
    first = _tell(config, study, study.ask())
    retry = study.ask()
    study._storage.set_trial_system_attr(retry._trial_id, "failed_trial", 0)
    retried = _tell(config, study, retry)
    assert retried.user_attrs["directory"] == "trial-0000"
    assert retried.value == first.value and retried.intermediate_values == \
        first.intermediate_values
    assert not (tmp_path / "stub-Reach" / "trial-0001").exists()


def test_a_wall_that_cannot_be_recorded_at_the_end_is_a_warning(
        tmp_path: Path, stub: str, monkeypatch: pytest.MonkeyPatch) -> None:
    config = _config(tmp_path)
    study = optuna.create_study(direction="maximize", pruner=optuna.pruners.NopPruner())
    calls = []
    real = search._TrialReporter.record_wall

    def record_wall(self) -> None:
        calls.append(1)
        if len(calls) == 10:  # the one after the run: 1 at the start, 8 evaluations
            raise RuntimeError("storage locked")
        real(self)

    monkeypatch.setattr(search._TrialReporter, "record_wall", record_wall)
    trial = study.ask()
    objective = make_objective(config, lambda t: {"curve": "split"}, _Bar(), None)
    with pytest.warns(UserWarning) as caught:
        value = objective(trial)
    assert value == pytest.approx(0.5) and len(calls) == 10
    assert [str(w.message) for w in caught] == [
        "trial 0: its attempt's wall time was not recorded at the end (RuntimeError: "
        "storage locked)"]


# ----- reference parameters ------------------------------------------------------------------
def test_reference_params_give_back_the_defaults(stub: str) -> None:
    """Each parameter is its field's default; ``hidden_width`` the common width of
    ``hidden_sizes``; ``inner.lr`` the nested table's field; the space may be given."""
    assert reference_params(stub, _good_space) == {"hidden_width": 64, "lr": 1e-3,
                                                   "inner.lr": 3e-4}


def test_reference_params_use_the_methods_default_config(stub: str,
                                                         monkeypatch: pytest.MonkeyPatch
                                                         ) -> None:
    monkeypatch.setattr(Scripted, "default_config",
                        lambda self: StubConfig(lr=2e-3), raising=False)
    monkeypatch.setattr(Scripted, "search_space", staticmethod(_good_space), raising=False)
    assert reference_params(stub) == {"hidden_width": 64, "lr": 2e-3, "inner.lr": 3e-4}


@pytest.mark.parametrize(("space", "message"), [
    (lambda t: {"uneven_sizes": [t.suggest_int("uneven_width", 8, 64)] * 2},
     "method 'stub': searched parameter 'uneven_width' names no field of its config"),
    (lambda t: {"lr": t.suggest_float("learning_rate", 1e-4, 1e-2)},
     "method 'stub': searched parameter 'learning_rate' names no field of its config"),
    (lambda t: {"lr": t.suggest_float("other_width", 1e-4, 1e-2)},
     "method 'stub': searched parameter 'other_width' names no field of its config"),
    (lambda t: {"lr": t.suggest_float("lr.deeper", 1e-4, 1e-2)},
     "method 'stub': searched parameter 'lr.deeper' names no field of its config"),
    (lambda t: {"lr": t.suggest_float("lr", 1e-2, 1e-1)},
     "method 'stub': the reference value 0.001 of 'lr' lies outside its search range "
     "FloatDistribution(high=0.1, log=False, low=0.01, step=None)"),
    (lambda t: {"lr": t.suggest_float("lr", 1e-4, 1e-2) * 2},
     "method 'stub': the reference parameters {'lr': 0.001} do not give back its default "
     "config"),
])
def test_reference_params_refuse_a_space_they_cannot_invert(stub: str, space: Any,
                                                            message: str) -> None:
    with pytest.raises(ValueError) as error:
        reference_params(stub, space)
    assert str(error.value) == message

"""``railbench tune report`` end to end on hand-made studies in a journal storage, without
training (:mod:`benchmark.tune.report`): which files a report writes and in what order, what
it says on stderr for a method without a study, an unfinished study and an unchanged one,
that a study finished without a complete trial writes no tuned file and the report goes on
to the next method, the tuned file's protocol, storage and command, the copy made for each
``transfer_to`` task (its exact text), and the history figure as drawn (kept at
``savefig``). Expected values are written by hand."""

from __future__ import annotations

import json
import struct
import tomllib
from pathlib import Path
from typing import Any

import pytest

from benchmark.tune import report as tune_report
from benchmark.tune.output import toml_dumps
from benchmark.tune.protocol import load_protocol, search_space_table
from benchmark.tune.search import ATTEMPT_WALL_ATTR
from benchmark.tune.study import open_storage

optuna = pytest.importorskip("optuna", reason="needs the 'tune' extra (optuna)")
State = optuna.trial.TrialState

GRID = """schema_version = 1
name = "tiny"
tasks = ["Push"]
seeds = [0]
demo_levels = ["expert"]
budget_env_steps = 300
[evaluation]
every_env_steps = 100
episodes = 2
[methods.ddpg-her]
[methods.bc]
"""

PROTOCOL = """schema_version = 1
task = "Push"
demo_levels = ["expert"]
seeds = [10000]
trials = 2
objective = "auc"
budget_fraction = 1.0
grid = "{grid}"
[sampler]
kind = "tpe"
seed = 5
n_startup_trials = 2
multivariate = true
constant_liar = true
[pruner]
kind = "median"
n_startup_trials = 10
warmup_fraction = 0.0
[methods.ddpg-her]
[methods.bc]
transfer_to = ["Reach"]
"""
"""Two methods on Push, two trials each; bc's parameters are also Reach's."""

DISTRIBUTIONS = {"actor_lr": optuna.distributions.FloatDistribution(1e-5, 1e-2, log=True),
                 "polyak": optuna.distributions.FloatDistribution(0.9, 0.99)}


@pytest.fixture
def setup(tmp_path: Path) -> dict[str, Any]:
    """The protocol, the journal storage and the report's folders."""
    (tmp_path / "grid.toml").write_text(GRID)
    (tmp_path / "tuning.toml").write_text(PROTOCOL.format(grid=tmp_path / "grid.toml"))
    return {"protocol": load_protocol(tmp_path / "tuning.toml"),
            "storage": str(tmp_path / "journal.log"), "runs_dir": tmp_path / "runs",
            "out_dir": tmp_path / "out", "tuned_root": tmp_path / "tuned"}


def _report(setup: dict[str, Any], command: list[str] | None = None) -> list[Path]:
    return tune_report.report(setup["protocol"], storage=setup["storage"],
                              runs_dir=setup["runs_dir"], out_dir=setup["out_dir"],
                              tuned_root=setup["tuned_root"], command=command)


def _study(setup: dict[str, Any], method: str, trials: list[tuple[Any, float | None]]) -> Any:
    """``<method>-Push`` with these (state, value) trials, trial 0 the reference; trial k
    in directory ``trial-000k``, its attempt wall 0 s, its parameters the k-th of three
    fixed pairs (also its config overrides)."""
    study = optuna.create_study(study_name=f"{method}-Push", direction="maximize",
                                storage=open_storage(setup["storage"]))
    for number, (state, value) in enumerate(trials):
        params = {"actor_lr": (1e-3, 2e-4, 5e-4)[number], "polyak": (0.95, 0.9, 0.92)[number]}
        study.add_trial(optuna.trial.create_trial(
            state=state, value=value, params=params, distributions=DISTRIBUTIONS,
            user_attrs={"config_overrides": params, "directory": f"trial-000{number}",
                        "reference": number == 0, ATTEMPT_WALL_ATTR: 0.0}))
    return study


def _run(setup: dict[str, Any], method: str, trial: int, wall_s: float) -> None:
    """One run of a trial, as its folder keeps it: a curve and a run.json."""
    run = setup["runs_dir"] / f"{method}-Push" / f"trial-000{trial}" / "expert-seed10000"
    run.mkdir(parents=True)
    (run / "curve.jsonl").write_text(json.dumps({"wall_s": wall_s}) + "\n")
    (run / "run.json").write_text(json.dumps({"provenance": {"git": {
        "commit": "c" * 40, "dirty": False}}}))


def _outputs(setup: dict[str, Any]) -> list[Path]:
    return [setup["out_dir"] / name for name in ("tuning.md", "history.png",
                                                 "search-spaces.md")]


def _row(setup: dict[str, Any], method: str) -> str:
    return next(line for line in (setup["out_dir"] / "tuning.md").read_text().splitlines()
                if line.startswith(f"| {method} |"))


def test_a_method_without_a_study_is_named_and_the_others_still_reported(
        setup: dict[str, Any], capsys: pytest.CaptureFixture[str]) -> None:
    _study(setup, "bc", [(State.COMPLETE, 0.3)])
    storage = setup["storage"]
    written = _report(setup)
    assert written == _outputs(setup)
    assert capsys.readouterr().err == (
        f"ddpg-her: no study 'ddpg-her-Push' in {storage} yet\n"
        "bc: no tuned file yet (1 of 2 trials finished)\n")
    assert not setup["tuned_root"].exists()
    assert _row(setup, "ddpg-her") == "| ddpg-her | 300 | not started | 0.00 | – | – | none yet |"
    assert _row(setup, "bc") == ("| bc | 300 | 1/0/0 | 0.00 | 0.300 | – | none yet (tuning "
                                 "unfinished: 1 of 2 trials finished; best so far 0.300 (0)) |")
    assert (setup["out_dir"] / "search-spaces.md").read_text() == \
        search_space_table(setup["protocol"])
    assert (setup["out_dir"] / "tuning.md").read_text().startswith(
        f"# Tuning on Push (`{setup['protocol'].path}`, sha256 {setup['protocol'].digest})\n"
        f"\n> Generated by `railbench tune report` from {storage}; do not edit, rerun it.\n")


def test_a_done_study_gets_its_tuned_file_and_its_transfer_after_an_unfinished_one(
        setup: dict[str, Any], capsys: pytest.CaptureFixture[str]) -> None:
    _study(setup, "ddpg-her", [(State.COMPLETE, 0.3)])
    _study(setup, "bc", [(State.COMPLETE, 0.3), (State.COMPLETE, 0.6)])
    _run(setup, "bc", 0, 1800.0)
    _run(setup, "bc", 1, 3600.0)
    tuned = setup["tuned_root"]
    written = _report(setup, command=["railbench", "tune", "report", "--x"])
    assert written == [tuned / "Push" / "bc-expert.toml",
                       tuned / "Push" / "bc-expert-importance.png",
                       tuned / "Reach" / "bc.toml", *_outputs(setup)]
    assert capsys.readouterr().err == "ddpg-her: no tuned file yet (1 of 2 trials finished)\n"
    document = tomllib.loads((tuned / "Push" / "bc-expert.toml").read_text())
    assert document["params"] == {"actor_lr": 2e-4, "polyak": 0.9}
    assert document["tuning"]["protocol"] == setup["protocol"].record()
    assert document["tuning"]["storage"] == setup["storage"]
    assert document["tuning"]["study_name"] == "bc-Push"
    assert document["tuning"]["provenance"]["command"] == "railbench tune report --x"
    # the runs' 0.5 + 1 h, read from runs_dir (the attempts recorded 0 s)
    assert _row(setup, "bc") == ("| bc | 300 | 2/0/0 | 1.50 | 0.300 | 0.600 (1) | "
                                 "`actor_lr`=0.0002, `polyak`=0.9 |")
    assert (setup["out_dir"] / "tuning.md").read_text().endswith(
        "Trial runs' code (commit of every run segment): `cccccccccccc`.\n")
    copy = tomllib.loads((tuned / "Reach" / "bc.toml").read_text())
    assert copy["params"] == document["params"]
    assert copy["tuning"]["applied_to_task"] == "Reach"
    assert copy["tuning"]["transferred_from"] == str(tuned / "Push" / "bc-expert.toml")

    files = {path: path.read_bytes() for path in tuned.rglob("*.*")}
    again = _report(setup, command=["railbench", "tune", "report", "--y"])
    assert again == [tuned / "Reach" / "bc.toml", *_outputs(setup)]
    assert capsys.readouterr().err == (
        "ddpg-her: no tuned file yet (1 of 2 trials finished)\n"
        f"bc: {tuned / 'Push' / 'bc-expert.toml'} unchanged (the study is as it was)\n")
    assert {path: path.read_bytes() for path in tuned.rglob("*.*")} == files


def test_a_study_done_without_a_complete_trial_writes_nothing_and_the_next_is_reported(
        setup: dict[str, Any], capsys: pytest.CaptureFixture[str]) -> None:
    _study(setup, "ddpg-her", [(State.PRUNED, 0.1), (State.PRUNED, 0.2)])
    _study(setup, "bc", [(State.COMPLETE, 0.3), (State.COMPLETE, 0.6)])
    tuned = setup["tuned_root"]
    assert _report(setup) == [tuned / "Push" / "bc-expert.toml",
                       tuned / "Push" / "bc-expert-importance.png",
                              tuned / "Reach" / "bc.toml", *_outputs(setup)]
    assert capsys.readouterr().err == ""
    assert sorted(p.name for p in (tuned / "Push").iterdir()) == ["bc-expert-importance.png",
                                                                  "bc-expert.toml"]
    assert _row(setup, "ddpg-her") == "| ddpg-her | 300 | 0/2/0 | 0.00 | 0.100 | – | – |"


def test_every_done_method_adds_its_files_to_those_written(setup: dict[str, Any]) -> None:
    _study(setup, "ddpg-her", [(State.COMPLETE, 0.3), (State.PRUNED, 0.1)])
    _study(setup, "bc", [(State.COMPLETE, 0.3), (State.COMPLETE, 0.6)])
    push = setup["tuned_root"] / "Push"
    assert _report(setup) == [push / "ddpg-her.toml", push / "ddpg-her-importance.png",
                              push / "bc-expert.toml", push / "bc-expert-importance.png",
                              setup["tuned_root"] / "Reach" / "bc.toml", *_outputs(setup)]


def test_the_report_goes_to_the_default_folder_unless_told(
        setup: dict[str, Any], monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.chdir(tmp_path)
    written = tune_report.report(setup["protocol"], storage=setup["storage"],
                                 runs_dir=setup["runs_dir"], tuned_root=setup["tuned_root"])
    assert written == [Path("results/tuning") / name for name in (
        "tuning.md", "history.png", "search-spaces.md")]
    assert (tmp_path / "results" / "tuning" / "tuning.md").is_file()


# ----- the copy for another task ---------------------------------------------------------------
def test_a_transfer_is_the_source_marked_for_its_task_under_a_header(tmp_path: Path) -> None:
    source = tmp_path / "tuned" / "Push" / "rail-expert.toml"
    source.parent.mkdir(parents=True)
    document = {"schema_version": 1, "params": {"actor_lr": 0.0005},
                "tuning": {"method": "rail", "task": "Push", "best_value": 0.5}}
    source.write_text("# a header that is not copied\n" + toml_dumps(document))
    path = tune_report.write_transfer(source, "rail", "PickAndPlace", tmp_path / "tuned")
    assert path == tmp_path / "tuned" / "PickAndPlace" / "rail.toml"
    assert path.read_text() == (
        "# Hyper-parameters of rail tuned on Push, used on PickAndPlace (a copy of "
        "rail-expert.toml, written by `railbench tune report`).\n"
        "schema_version = 1\n\n[params]\nactor_lr = 0.0005\n\n[tuning]\nmethod = \"rail\"\n"
        "task = \"Push\"\nbest_value = 0.5\napplied_to_task = \"PickAndPlace\"\n"
        f"transferred_from = {json.dumps(str(source))}\n")


# ----- the history figure --------------------------------------------------------------------
def _png_size(png: bytes) -> tuple[int, int]:
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", png[16:24])


@pytest.fixture
def drawn(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    """The figures ``history_png`` saves, as drawn (kept at ``savefig``)."""
    from matplotlib.figure import Figure

    figures: list[Any] = []
    real = Figure.savefig

    def keep(self: Any, *args: Any, **kwargs: Any) -> Any:
        figures.append(self)
        return real(self, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", keep)
    return figures


def _summary(method: str, history: list[tuple[int, float]]) -> Any:
    return tune_report.MethodSummary(
        method=method, complete=len(history), pruned=0, failed=0, running=0,
        core_hours=0.0, core_hours_lower_bound=False, reference_value=None, best_value=None,
        best_trial=None, best_params=None, history=history, code=[])


def test_the_history_is_each_methods_best_so_far_as_a_step_line(
        setup: dict[str, Any], drawn: list[Any]) -> None:
    png = tune_report.history_png(setup["protocol"], [
        _summary("ddpg-her", [(0, 0.25), (1, 0.5)]), _summary("bc", []),
        _summary("rail", [(0, 0.125), (1, 0.125)])])
    assert _png_size(png) == (768, 480)  # 6.4 x 4 inches at 120 dpi
    (figure,) = drawn
    assert tuple(figure.get_size_inches()) == pytest.approx((6.4, 4.0))
    assert type(figure.get_layout_engine()).__name__ == "ConstrainedLayoutEngine"
    (axes,) = figure.axes
    # bc has no complete trial: no line
    assert [line.get_label() for line in axes.lines] == ["ddpg-her", "rail"]
    first = axes.lines[0]
    assert list(first.get_xdata()) == [0, 1] and list(first.get_ydata()) == [0.25, 0.5]
    assert first.get_drawstyle() == "steps-post" and first.get_marker() == "o"
    assert list(axes.lines[1].get_ydata()) == [0.125, 0.125]
    assert axes.get_xlabel() == "trial number (0: the reference parameters)"
    assert axes.get_ylabel() == "best auc so far"
    assert axes.get_xlim() == (-0.5, 1.5)  # trials 0 and 1
    assert axes.get_ylim() == (0.0, 1.0)
    assert axes.get_title() == "Tuning on Push: 2 trials per method"
    assert axes.title.get_fontsize() == 10
    legend = axes.get_legend()
    assert [text.get_text() for text in legend.get_texts()] == ["ddpg-her", "rail"]
    assert legend.get_texts()[0].get_fontsize() == 8


def test_a_history_of_one_trial_or_none_keeps_its_axes(setup: dict[str, Any],
                                                       drawn: list[Any]) -> None:
    import dataclasses

    one = dataclasses.replace(setup["protocol"], trials=1)
    tune_report.history_png(one, [_summary("bc", [])])
    (axes,) = drawn[0].axes
    assert axes.get_xlim() == (-0.5, 0.5) and axes.get_ylim() == (0.0, 1.0)
    assert not axes.lines and axes.get_legend() is None
    assert axes.get_title() == "Tuning on Push: 1 trials per method"


def test_the_history_is_a_png_with_its_sizes_whatever_the_users_rc_says(
        setup: dict[str, Any], drawn: list[Any]) -> None:
    import matplotlib

    with matplotlib.rc_context({"savefig.format": "svg", "savefig.dpi": 72,
                                "font.size": 14}):
        png = tune_report.history_png(setup["protocol"], [_summary("bc", [(0, 0.5)])])
    assert _png_size(png) == (768, 480)
    (axes,) = drawn[0].axes
    assert axes.title.get_fontsize() == 10
    assert axes.get_legend().get_texts()[0].get_fontsize() == 8

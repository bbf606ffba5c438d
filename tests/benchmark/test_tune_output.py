"""The files a tuning study leaves beside its tuned-parameter file
(:mod:`benchmark.tune.output`), without training anything: the importances of hand-made
studies and their notes, the importance plot as drawn (captured at ``savefig``), the
rerun rule (same but provenance) and the TOML writer's exact text. Also
:func:`benchmark.tune.study.write_tuned` on a hand-made study, in-process: what the
training tests of test_tune.py check of these files (deselected from the tune/output
mutation run, where they cost half a minute per mutant)."""

from __future__ import annotations

import importlib
import math
import struct
import tomllib
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from benchmark.study.tuned_params import DEFAULT_TUNED_ROOT, load_tuned_params
from benchmark.tune.output import (
    importance_plot_path,
    importance_png,
    parameter_importances,
    same_but_provenance,
    toml_dumps,
)

optuna = pytest.importorskip("optuna", reason="needs the 'tune' extra (optuna)")

EQUAL_VALUES_NOTE = ("importances undetermined (Target and region quantiles select the same "
                     "set of trials. Parameter importances will be equal.)")
"""PED-ANOVA's warning for trials it cannot tell apart, as the note gives it."""


def _study(values: list[float], params: tuple[str, ...] = ("x", "y"),
           pruned: int = 0) -> Any:
    """A maximised study of complete trials with the given values (x rises with the trial
    number, y is shuffled), plus ``pruned`` pruned trials."""
    study = optuna.create_study(direction="maximize")
    n = len(values)
    distributions = {name: optuna.distributions.FloatDistribution(0.0, 1.0) for name in params}
    for i, value in enumerate(values):
        point = {"x": i / max(n - 1, 1), "y": (i * 7) % n / max(n - 1, 1)}
        study.add_trial(optuna.trial.create_trial(
            params={name: point[name] for name in params}, distributions=distributions,
            value=value))
    for _ in range(pruned):
        study.add_trial(optuna.trial.create_trial(
            params={name: 0.5 for name in params}, distributions=distributions,
            state=optuna.trial.TrialState.PRUNED))
    return study


# ----- importances ---------------------------------------------------------------------------
def test_importances_need_two_complete_trials_and_pruned_ones_do_not_count() -> None:
    """One complete trial (and two pruned ones): no importances, and a note saying how many
    complete trials there are."""
    assert parameter_importances(_study([0.5], pruned=2)) == (
        {}, "importances need at least 2 complete trials; the study has 1")
    assert parameter_importances(_study([], pruned=1)) == (
        {}, "importances need at least 2 complete trials; the study has 0")


def test_two_complete_trials_already_give_importances() -> None:
    importances, note = parameter_importances(_study([0.2, 0.8]))
    assert note is None
    assert set(importances) == {"x", "y"}
    assert sum(importances.values()) == pytest.approx(1.0)


def test_the_parameter_the_objective_follows_is_the_important_one() -> None:
    """The value is x: x's importance dominates; plain floats, normalised to sum 1, no note."""
    importances, note = parameter_importances(_study([i / 19 for i in range(20)]))
    assert note is None
    assert list(importances) == ["x", "y"] and importances["x"] > 0.9 > 0.1 > importances["y"]
    assert all(type(value) is float for value in importances.values())
    assert sum(importances.values()) == pytest.approx(1.0)


def test_a_single_parameter_is_noted_as_important_by_definition() -> None:
    assert parameter_importances(_study([0.1, 0.5, 0.3], params=("x",))) == (
        {"x": 1.0}, "a single searched parameter: its importance is 1 by definition")


def test_trials_that_cannot_be_told_apart_are_noted_undetermined() -> None:
    """Every trial scores the same: PED-ANOVA's warning becomes the note; the importances
    are equal."""
    importances, note = parameter_importances(_study([0.5] * 6))
    assert importances == {"x": 0.5, "y": 0.5}
    assert note == EQUAL_VALUES_NOTE


def test_only_warnings_about_importances_make_a_note(monkeypatch: pytest.MonkeyPatch) -> None:
    """Other warnings raised meanwhile (here an experimental feature's) are not the
    importances' business; two importance warnings are joined by a space, in order."""
    def evaluate(study, evaluator) -> dict[str, float]:
        warnings.warn("ExperimentalWarning: a feature is experimental", stacklevel=1)
        return {"x": np.float64(0.75), "y": 0.25}

    monkeypatch.setattr(importlib.import_module("optuna.importance"),
                        "get_param_importances", evaluate)
    assert parameter_importances(_study([0.2, 0.8])) == ({"x": 0.75, "y": 0.25}, None)

    def two_notes(study, evaluator) -> dict[str, float]:
        warnings.warn("Importance A.", stacklevel=1)
        warnings.warn("unrelated", stacklevel=1)
        warnings.warn("Importance A.", stacklevel=1)  # shown every time, not once
        warnings.warn("importances B.", stacklevel=1)
        return {"x": 0.5, "y": 0.5}

    monkeypatch.setattr(importlib.import_module("optuna.importance"),
                        "get_param_importances", two_notes)
    assert parameter_importances(_study([0.2, 0.8]))[1] == (
        "importances undetermined (Importance A. Importance A. importances B.)")


# ----- the plot ------------------------------------------------------------------------------
def _png_size(png: bytes) -> tuple[int, int]:
    """Width and height in pixels, from the PNG's IHDR chunk."""
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", png[16:24])


@pytest.fixture
def drawn(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    """The figures ``importance_png`` saves, as drawn (kept at ``savefig``)."""
    from matplotlib.figure import Figure

    figures: list[Any] = []
    real = Figure.savefig

    def keep(self, *args, **kwargs):
        figures.append(self)
        return real(self, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", keep)
    return figures


def test_the_plot_shows_the_importances_as_bars_least_important_first(
        drawn: list[Any]) -> None:
    png = importance_png({"a": 0.7, "b": 0.1, "c": 0.2}, None, "rail on Push")
    # 6.4 x (0.9 + 0.45 * 3) inches at 120 dpi
    assert _png_size(png) == (768, 270)
    (figure,) = drawn
    assert tuple(figure.get_size_inches()) == pytest.approx((6.4, 2.25))
    assert type(figure.get_layout_engine()).__name__ == "ConstrainedLayoutEngine"
    (axes,) = figure.axes
    assert [label.get_text() for label in axes.get_yticklabels()] == ["b", "c", "a"]
    assert [bar.get_width() for bar in axes.patches] == [0.1, 0.2, 0.7]
    assert axes.patches[0].get_facecolor() == pytest.approx((0.12156862745098039,
                                                            0.4666666666666667,
                                                            0.7058823529411765, 1.0))
    assert axes.get_xlim() == (0.0, 1.0)
    assert axes.get_xlabel() == "importance (PED-ANOVA, normalised to sum 1)"
    assert axes.get_title() == "rail on Push" and axes.title.get_fontsize() == 9
    assert axes.axison and not axes.texts


def test_the_axis_reaches_the_largest_importance_past_one(drawn: list[Any]) -> None:
    importance_png({"a": 1.5, "b": 0.25}, None, "t")
    assert drawn[0].axes[0].get_xlim() == (0.0, 1.5)
    # one bar is drawn as tall a figure as two
    assert _png_size(importance_png({"a": 1.0}, None, "t")) == (768, 216)


def test_a_note_beside_bars_goes_under_the_title(drawn: list[Any]) -> None:
    importance_png({"x": 0.5, "y": 0.5}, EQUAL_VALUES_NOTE, "bc on Push: 6 complete")
    (axes,) = drawn[0].axes
    # wrapped at 70 characters
    assert axes.get_title() == (
        "bc on Push: 6 complete\nimportances undetermined (Target and region quantiles "
        "select the same\nset of trials. Parameter importances will be equal.)")
    assert not axes.texts


def test_a_note_without_bars_fills_the_empty_plot_in_red(drawn: list[Any]) -> None:
    note = EQUAL_VALUES_NOTE
    png = importance_png({}, note, "gail on Push: 1 complete")
    assert _png_size(png) == (768, 216)  # 0.9 + 0.45 * 2 inches: as tall as two bars
    (axes,) = drawn[0].axes
    assert not axes.axison and not axes.patches
    assert axes.get_title() == "gail on Push: 1 complete"
    (text,) = axes.texts
    # wrapped at 60 characters, centred on the axes
    assert text.get_text() == ("importances undetermined (Target and region quantiles select\n"
                               "the same set of trials. Parameter importances will be\n"
                               "equal.)")
    assert text.get_position() == (0.5, 0.5)
    assert text.get_transform() is axes.transAxes
    assert (text.get_horizontalalignment(), text.get_verticalalignment()) == ("center",
                                                                              "center")
    assert text.get_fontsize() == 10
    assert text.get_color() == "tab:red"


def test_an_empty_plot_without_a_note_is_blank_but_titled(drawn: list[Any]) -> None:
    importance_png({}, None, "title")
    (axes,) = drawn[0].axes
    assert not axes.axison and not axes.texts and axes.get_title() == "title"


def test_the_plot_is_named_after_the_tuned_file() -> None:
    assert importance_plot_path("Push", "rail", "poor", "tuned") == Path(
        "tuned/Push/rail-poor-importance.png")
    assert importance_plot_path("Push", "rail", root="tuned") == Path(
        "tuned/Push/rail-importance.png")
    assert importance_plot_path("Reach", "bc") == DEFAULT_TUNED_ROOT / "Reach" / \
        "bc-importance.png"


# ----- the rerun rule ------------------------------------------------------------------------
def test_a_file_differing_only_in_provenance_is_the_same(tmp_path: Path) -> None:
    path = tmp_path / "rail.toml"
    text = '[params]\nactor_lr = 0.001\n\n[tuning]\nmethod = "rail"\n'
    provenance = '\n[tuning.provenance]\ncommand = "{}"\n'
    path.write_text("# old header\n" + text + provenance.format("railbench tune"))
    assert same_but_provenance(path, text + provenance.format("railbench tune report"))
    assert same_but_provenance(path, text)  # no provenance on one side
    assert not same_but_provenance(path, text.replace("0.001", "0.002"))
    assert not same_but_provenance(path, text.replace('"rail"', '"bc"'))
    # a provenance key outside [tuning] is content
    path.write_text(text + provenance.format("a") + '\n[other]\nprovenance = "x"\n')
    assert not same_but_provenance(path, text)
    # files without a [tuning] table compare as they are
    path.write_text("[params]\nactor_lr = 0.001\n")
    assert same_but_provenance(path, "[params]\nactor_lr = 0.001\n")
    assert not same_but_provenance(path, "[params]\nactor_lr = 0.01\n")


def test_a_missing_or_broken_file_is_never_the_same(tmp_path: Path) -> None:
    text = "[params]\nactor_lr = 0.001\n"
    assert not same_but_provenance(tmp_path / "missing.toml", text)
    broken = tmp_path / "broken.toml"
    broken.write_text("[params\n")
    assert not same_but_provenance(broken, text)


# ----- TOML ----------------------------------------------------------------------------------
def test_toml_scalars_come_first_then_each_table_after_a_blank_line() -> None:
    document = {"schema_version": 1, "params": {"actor_lr": 1e-05, "hidden_sizes": (64, 64),
                                                "discriminator": {"lr": 0.0003}},
                "tuning": {"method": "rail", "note": None, "empty": {},
                           "flags": [True, False], "count": np.int64(3),
                           "best": np.float32(0.5)}}
    assert toml_dumps(document) == (
        "schema_version = 1\n"
        "\n"
        "[params]\n"
        "actor_lr = 1e-05\n"
        "hidden_sizes = [64, 64]\n"
        "\n"
        "[params.discriminator]\n"
        "lr = 0.0003\n"
        "\n"
        "[tuning]\n"
        'method = "rail"\n'
        "flags = [true, false]\n"
        "count = 3\n"
        "best = 0.5\n"
        "\n"
        "[tuning.empty]\n")


def test_a_table_of_only_tables_has_no_header_of_its_own() -> None:
    assert toml_dumps({"a": {"b": {"c": 1}}}) == "[a.b]\nc = 1\n"
    assert toml_dumps({}) == "\n"


def test_toml_keys_are_bare_only_when_toml_allows() -> None:
    document = {"plain_key-1": 1, "dotted.key": 2, "spaced key": 3, "ü": 4,
                "table.name": {"x": 1}}
    assert toml_dumps(document) == ('plain_key-1 = 1\n"dotted.key" = 2\n"spaced key" = 3\n'
                                    '"ü" = 4\n\n["table.name"]\nx = 1\n')
    assert tomllib.loads(toml_dumps(document)) == document


def test_toml_strings_escape_what_toml_forbids_raw() -> None:
    text = 'a "quote", a \\ backslash, a tab\t, a newline\n, DEL \x7f and ü'
    dumped = toml_dumps({"s": text})
    assert dumped == ('s = "a \\"quote\\", a \\\\ backslash, a tab\\t, a newline\\n, DEL '
                      '\\u007f and ü"\n')
    assert tomllib.loads(dumped) == {"s": text}


def test_toml_floats_keep_every_digit_and_their_special_values() -> None:
    dumped = toml_dumps({"third": 1 / 3, "nan": math.nan, "inf": math.inf,
                         "minus_inf": -math.inf, "whole": 2.0, "np_inf": np.float64("-inf")})
    assert dumped == ("third = 0.3333333333333333\nnan = nan\ninf = inf\nminus_inf = -inf\n"
                      "whole = 2.0\nnp_inf = -inf\n")
    loaded = tomllib.loads(dumped)
    assert loaded["third"] == 1 / 3 and math.isnan(loaded["nan"])


def test_booleans_are_toml_booleans_not_integers() -> None:
    assert toml_dumps({"t": True, "f": False, "one": 1, "zero": 0}) == (
        "t = true\nf = false\none = 1\nzero = 0\n")
    assert toml_dumps({"nested": [[1, 2], ["a"]]}) == 'nested = [[1, 2], ["a"]]\n'


def test_a_value_toml_cannot_hold_is_refused_by_name() -> None:
    with pytest.raises(TypeError, match=r"^no TOML form for \{1, 2\}$"):
        toml_dumps({"a_set": {1, 2}})
    with pytest.raises(TypeError, match=r"^no TOML form for b'x'$"):
        toml_dumps({"t": {"bytes": [b"x"]}})


# ----- write_tuned on a hand-made study (what the training tests check of these files) --------
def test_write_tuned_writes_the_toml_and_plot_and_a_rerun_rewrites_nothing(
        tmp_path: Path) -> None:
    from benchmark.tune.search import TuneConfig
    from benchmark.tune.study import write_tuned

    config = TuneConfig(method="ddpg-her", task="Reach", budget_env_steps=200,
                        eval_every_env_steps=100, eval_episodes=2, seeds=(10_000,),
                        out_dir=tmp_path / "out", tuned_root=tmp_path / "tuned", trials=2)
    study = optuna.create_study(direction="maximize")
    distributions = {"actor_lr": optuna.distributions.FloatDistribution(1e-5, 1e-2, log=True),
                     "polyak": optuna.distributions.FloatDistribution(0.9, 0.99)}
    for value, actor_lr, polyak in ((0.25, 1e-3, 0.95), (0.75, 2e-4, 0.9)):
        study.add_trial(optuna.trial.create_trial(
            params={"actor_lr": actor_lr, "polyak": polyak}, distributions=distributions,
            value=value, user_attrs={"config_overrides": {"actor_lr": actor_lr,
                                                          "polyak": polyak}}))
    result = write_tuned(study, config, provenance_facts={"command": "pytest"})
    assert result.tuned_file == tmp_path / "tuned" / "Reach" / "ddpg-her.toml"
    assert result.importance_plot == tmp_path / "tuned" / "Reach" / "ddpg-her-importance.png"
    assert result.rewritten and set(result.importances) == {"actor_lr", "polyak"}
    assert result.importance_plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    document = tomllib.loads(result.tuned_file.read_text())
    assert document["params"] == {"actor_lr": 2e-4, "polyak": 0.9}
    assert document["tuning"]["optuna_params"] == {"actor_lr": 2e-4, "polyak": 0.9}
    assert document["tuning"]["best_value"] == 0.75 and document["tuning"]["best_trial"] == 1
    assert document["tuning"]["importance_plot"] == "ddpg-her-importance.png"
    assert document["tuning"]["importance"] == result.importances
    assert "importance_note" not in document["tuning"]  # None: left out
    assert document["tuning"]["provenance"] == {"command": "pytest"}
    assert load_tuned_params("Reach", "ddpg-her", root=tmp_path / "tuned") == \
        document["params"]
    files = {path: path.read_bytes() for path in (tmp_path / "tuned").rglob("*.*")}

    again = write_tuned(study, config, provenance_facts={"command": "pytest again"})
    assert not again.rewritten  # the same but its provenance: left as it was
    assert {path: path.read_bytes() for path in (tmp_path / "tuned").rglob("*.*")} == files
    result.importance_plot.unlink()  # a missing plot is written again, with its file
    assert write_tuned(study, config, provenance_facts={"command": "x"}).rewritten
    assert tomllib.loads(result.tuned_file.read_text())["tuning"]["provenance"][
        "command"] == "x"

"""The halving searches' report (benchmark.tune.halving_report: ``railbench tune
halving-report``) from hand-made state files: ``tuning.md`` line by line (the decided, the
unfinished and the unstarted method; each trial's objective by rung; the parameters; the
core-hours from the runs' wall times), the one-line summaries, and what ``rungs.png``
draws (each panel's lines, labels and scales, read off the figure before it is saved)."""

from __future__ import annotations

import importlib.util
import json
import struct
from pathlib import Path
from typing import Any

import pytest

from benchmark.tune import halving, halving_report, halving_search

pytestmark = pytest.mark.skipif(importlib.util.find_spec("optuna") is None,
                                reason="needs the 'tune' extra (optuna)")

GRID = """schema_version = 1
name = "tiny"
tasks = ["Push"]
seeds = [0]
budget_env_steps = 400
demo_levels = ["expert", "poor"]
[evaluation]
every_env_steps = 100
episodes = 2
[methods.ddpg-her-bc]
[methods.gail]
budget_env_steps = 3000000
evaluation = {every_env_steps = 500000, episodes = 2}
[methods.bc]
budget_env_steps = 0
"""

PROTOCOL = """schema_version = 2
kind = "successive-halving"
task = "Push"
grid = "{grid}"
demo_levels = ["expert", "poor"]
demo_episodes = 2
objective = "auc"
[search]
sampled = 2
rungs = [0.25, 0.5, 1.0]
reduction_factor = 3
sampler = "random"
seed = 7
[selection]
seeds = [10000, 10001]
margin = 0.03
[methods.ddpg-her-bc]
[methods.gail]
[methods.bc]
"""


@pytest.fixture
def protocol(tmp_path: Path) -> halving.HalvingProtocol:
    """ddpg-her-bc (rungs at 100, 200, 400 env steps), gail (1M, 1.5M, 3M), bc (offline);
    2 sampled configurations each."""
    grid = tmp_path / "grid.toml"
    grid.write_text(GRID)
    path = tmp_path / "tuning.toml"
    path.write_text(PROTOCOL.format(grid=grid))
    return halving.load_halving_protocol(path)


def _score(value: float, diverged: tuple[str, ...] = ()) -> dict[str, Any]:
    return {"value": value, "by_run": {}, "diverged": list(diverged), "at": "-"}


TRIALS = [{"number": 0, "params": {}, "overrides": {"actor_lr": 0.001}},
          {"number": 1, "params": {}, "overrides": {
              "actor_lr": 0.000123456, "q_filter": True, "hidden_sizes": [64, 64],
              "discriminator": {"lr": 0.5, "gradient_penalty": "wgan-gp"}}},
          {"number": 2, "params": {}, "overrides": {}}]


def decided(protocol: halving.HalvingProtocol) -> dict[str, Any]:
    """ddpg-her-bc's search, decided: trial 1 diverged on one run at rung 1 and was
    pruned, trial 2 finished and was not adopted (0.520 v the reference's 0.500)."""
    return {
        "schema_version": 1, "method": "ddpg-her-bc", "task": "Push",
        "protocol": protocol.record(), "trials": TRIALS,
        "rungs": [{"env_steps": 100, "members": [0, 1, 2],
                   "scores": {"0": _score(0.1), "1": _score(0.05, ("poor-seed10000",)),
                              "2": _score(0.2)}, "promoted": [0, 2]},
                  {"env_steps": 200, "members": [0, 2],
                   "scores": {"0": _score(0.3), "2": _score(0.4)}, "promoted": [0, 2]},
                  {"env_steps": 400, "members": [0, 2],
                   "scores": {"0": _score(0.45), "2": _score(0.55)}, "promoted": None}],
        "selection": {"seed": 10001, "members": [0, 2],
                      "scores": {"0": {**_score(0.5), "fresh_value": 0.55},
                                 "2": {**_score(0.52), "fresh_value": 0.49}}},
        "decision": {"decision": "reference kept", "adopted_trial": 0, "reference_trial": 0,
                     "challenger_trial": 2, "reference_value": 0.5, "challenger_value": 0.52,
                     "difference": 0.02, "margin": 0.03, "fresh_seed_difference": -0.06},
    }


def unfinished(protocol: halving.HalvingProtocol) -> dict[str, Any]:
    """gail's search, killed at rung 1 with two of its three trials scored."""
    return {
        "schema_version": 1, "method": "gail", "task": "Push", "protocol": protocol.record(),
        "trials": TRIALS,
        "rungs": [{"env_steps": 1_000_000, "members": [0, 1, 2],
                   "scores": {"0": _score(0.25), "1": _score(0.125)}, "promoted": None},
                  {"env_steps": 1_500_000, "members": None, "scores": {}, "promoted": None},
                  {"env_steps": 3_000_000, "members": None, "scores": {}, "promoted": None}],
        "selection": {"seed": 10001, "members": None, "scores": {}}, "decision": None,
    }


DECIDED_LINE = ("reference kept: challenger (trial 2) 0.520 v reference 0.500 (difference "
                "+0.020, margin 0.03; on the fresh seed alone -0.060)")


def _runs(tmp_path: Path, protocol: halving.HalvingProtocol) -> Path:
    """The runs directory: both states, and run curves whose last evaluations say 1800 s
    and 3600 s (ddpg-her-bc, 1.5 core-hours) and 720 s (gail, 0.2)."""
    runs = tmp_path / "runs"
    for state in (decided(protocol), unfinished(protocol)):
        path = halving_search.state_path(runs, state["method"])
        path.parent.mkdir(parents=True)
        path.write_text(json.dumps(state))
    for run, walls in (("ddpg-her-bc/trial-0000/expert-seed10000", (5.0, 1800.0)),
                       ("ddpg-her-bc/trial-0002/poor-seed10001", (3600.0,)),
                       ("gail/trial-0001/expert-seed10000", (720.0,))):
        (runs / run).mkdir(parents=True)
        (runs / run / "curve.jsonl").write_text(
            "".join(json.dumps({"env_steps": 100 * i, "wall_s": wall}) + "\n"
                    for i, wall in enumerate(walls)))
    (runs / "ddpg-her-bc" / "trial-0001" / "expert-seed10000").mkdir(parents=True)
    return runs


def test_the_report_file_line_by_line(tmp_path: Path,
                                      protocol: halving.HalvingProtocol) -> None:
    """``tuning.md`` as a reader sees it: the protocol in words, one row per method
    (decided, unfinished, not started), the core-hours, then a section per started
    method with its trials' objectives rung by rung (a diverged run marked) and their
    parameters."""
    runs = _runs(tmp_path, protocol)
    paths = halving_report.report(protocol, runs_dir=runs, out_dir=tmp_path / "report")
    assert paths == [tmp_path / "report" / "tuning.md", tmp_path / "report" / "rungs.png"]
    text = (tmp_path / "report" / "tuning.md").read_text()
    path = protocol.path
    assert text == "\n".join([
        f"# Tuning on Push (`{path}`, sha256 {protocol.digest})",
        "",
        f"> Generated by `railbench tune halving-report --protocol {path} --runs {runs}`; do "
        "not edit, rerun it.",
        "",
        "Successive halving per method: the reference parameters (trial 0) and 2 random "
        "configurations, one run per level (expert, poor) on tuning seed 10000, scored at "
        f"rungs of 0.25, 0.5, 1 of the method's `{tmp_path / 'grid.toml'}` budget (`auc` over "
        "the rung's env steps, averaged over the levels); after each rung the top 1/3 of the "
        "sampled trials continue from their checkpoints, and the reference with them "
        "whatever its score. The reference and the best finisher then train a full-budget "
        "run per level on tuning seed 10001; the finisher is adopted only if its `auc` over "
        "the full budget, averaged over the levels and both seeds, beats the reference's by "
        "more than 0.03.",
        "",
        "| method | budget (env steps) | trials per rung | decision | reference | challenger "
        "(trial) | difference (margin) | core-hours |",
        "|---|---|---|---|---|---|---|---|",
        "| ddpg-her-bc | 400 | 3/2/2 | reference kept | 0.500 | 0.520 (2) | +0.020 (0.03) | "
        "1.50 |",
        "| gail | 3000000 | 3/?/? | unfinished: rung 1 of 3: 2 of 3 trials scored | – | – | "
        "– | 0.20 |",
        "| bc | offline | not started | – | – | – | – | 0.00 |",
        "",
        "Total: 1.70 core-hours. The objective by rung: [`rungs.png`](rungs.png).",
        "",
        "## ddpg-her-bc",
        "",
        f"**{DECIDED_LINE}**.",
        "",
        "Trials per rung: 3 → 2 → 2, then 2 in the selection; 1.50 core-hours so far.",
        "",
        "| trial | rung 1 (0.1k) | rung 2 (0.2k) | rung 3 (0.4k) | selection (2 seeds) | "
        "parameters |",
        "|---|---|---|---|---|---|",
        "| 0 (reference) | 0.100 | 0.300 | 0.450 | 0.500 | reference parameters |",
        "| 1 | 0.050 (diverged) | – | – | – | `actor_lr`=0.000123, `q_filter`=true, "
        "`hidden_sizes`=[64, 64], `discriminator.lr`=0.5, "
        "`discriminator.gradient_penalty`=wgan-gp |",
        "| 2 | 0.200 | 0.400 | 0.550 | 0.520 | – |",
        "",
        "## gail",
        "",
        "Unfinished (rung 1 of 3: 2 of 3 trials scored): no decision yet.",
        "",
        "Trials per rung: 3 → ? → ?, then 2 in the selection; 0.20 core-hours so far.",
        "",
        "| trial | rung 1 (1M) | rung 2 (1.5M) | rung 3 (3M) | selection (2 seeds) | "
        "parameters |",
        "|---|---|---|---|---|---|",
        "| 0 (reference) | 0.250 | – | – | – | reference parameters |",
        "| 1 | 0.125 | – | – | – | `actor_lr`=0.000123, `q_filter`=true, "
        "`hidden_sizes`=[64, 64], `discriminator.lr`=0.5, "
        "`discriminator.gradient_penalty`=wgan-gp |",
        "| 2 | – | – | – | – | – |",
        ""])


def test_where_a_search_stands_and_the_summaries(protocol: halving.HalvingProtocol) -> None:
    """The CLI's closing lines: a decided search's decision, else where it stands (a rung
    part scored, a rung not yet promoted into, the selection), else 'not started'."""
    states = {"ddpg-her-bc": decided(protocol), "gail": unfinished(protocol), "bc": None}
    assert halving_report.summary_lines(protocol, states) == [
        f"ddpg-her-bc: {DECIDED_LINE}", "gail: rung 1 of 3: 2 of 3 trials scored",
        "bc: not started"]
    state = unfinished(protocol)
    state["rungs"][0]["scores"]["2"] = _score(0.5)
    assert halving_report.progress_text(state) == "rung 2 of 3: 0 of 0 trials scored"
    state = decided(protocol)
    del state["selection"]["scores"]["2"]
    assert halving_report.progress_text(state) == "selection: 1 of 2 trials scored"
    del state["rungs"][2]["scores"]["2"]
    assert halving_report.progress_text(state) == "rung 3 of 3: 1 of 2 trials scored"


def test_the_core_hours_are_the_runs_last_wall_times(
        tmp_path: Path, protocol: halving.HalvingProtocol) -> None:
    """Per method, every trial's runs' last recorded wall time, in hours; a method with
    no runs has none."""
    runs = _runs(tmp_path, protocol)
    assert halving_report.search_core_hours(runs, "ddpg-her-bc") == pytest.approx(1.5)
    assert halving_report.search_core_hours(runs, "gail") == pytest.approx(0.2)
    assert halving_report.search_core_hours(runs, "bc") == 0.0


def test_a_report_of_nothing_started_says_so(tmp_path: Path,
                                             protocol: halving.HalvingProtocol) -> None:
    """With no state file, every method is 'not started' and the total is 0.00."""
    halving_report.report(protocol, runs_dir=tmp_path / "none", out_dir=tmp_path / "report")
    text = (tmp_path / "report" / "tuning.md").read_text()
    assert "| ddpg-her-bc | 400 | not started | – | – | – | – | 0.00 |\n" in text
    assert text.endswith("\n\nTotal: 0.00 core-hours. The objective by rung: "
                         "[`rungs.png`](rungs.png).\n")


# ----- the figure ----------------------------------------------------------------------------
def _png_size(data: bytes) -> tuple[int, int]:
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


@pytest.fixture
def figures(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    """Every matplotlib figure saved while the test runs, with its savefig arguments."""
    from matplotlib.figure import Figure

    saved: list[Any] = []
    original = Figure.savefig

    def savefig(self: Figure, *args: Any, **kwargs: Any) -> None:
        saved.append((self, kwargs))
        original(self, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", savefig)
    return saved


def test_the_figure_draws_each_trial_through_its_rungs(
        protocol: halving.HalvingProtocol, figures: list[Any]) -> None:
    """A panel per started method: one line per trial through the rungs it was scored at
    and the selection, the reference's thick and black and labelled, the others thin
    translucent blue; rungs labelled by their env steps; the objective from 0 to 1."""
    states = {"ddpg-her-bc": decided(protocol), "gail": unfinished(protocol), "bc": None}
    data = halving_report.rungs_png(protocol, states)
    assert _png_size(data) == (768, 384)  # 2 panels of 3.2 x 3.2 inches at 120 dpi
    assert b"Software" not in data  # no matplotlib version in the bytes
    (figure, kwargs), = figures
    assert kwargs == {"format": "png", "dpi": 120, "metadata": {"Software": None}}
    assert figure.get_layout_engine().__class__.__name__ == "ConstrainedLayoutEngine"
    assert figure.get_suptitle() == "Tuning on Push: the objective by rung (blue: sampled trials)"
    assert figure._suptitle.get_fontsize() == 10
    first, second = figure.axes
    for axes, name in ((first, "ddpg-her-bc"), (second, "gail")):
        assert (axes.get_title(), axes.title.get_fontsize()) == (name, 9)
        assert axes.get_ylim() == (0, 1) and axes.get_ylabel() == "auc at the rung"
        assert axes.get_xlim() == pytest.approx((-0.3, 3.3))
        assert list(axes.get_xticks()) == [0, 1, 2, 3]
        assert all(label.get_fontsize() == 7 for label in axes.get_xticklabels())
        legend = axes.get_legend()
        assert [t.get_text() for t in legend.get_texts()] == ["reference (trial 0)"]
        assert legend._loc == 2 and legend.get_texts()[0].get_fontsize() == 7  # upper left
    assert [t.get_text() for t in first.get_xticklabels()] == \
        ["rung 1\n0.1k", "rung 2\n0.2k", "rung 3\n0.4k", "selection\n2 seeds"]
    assert [t.get_text() for t in second.get_xticklabels()] == \
        ["rung 1\n1M", "rung 2\n1.5M", "rung 3\n3M", "selection\n2 seeds"]

    def drawn(axes: Any) -> list[tuple]:
        return [(list(line.get_xdata()), list(line.get_ydata()), line.get_color(),
                 line.get_linewidth(), line.get_marker(), line.get_alpha(), line.get_zorder(),
                 None if line.get_label().startswith("_") else line.get_label())
                for line in axes.get_lines()]

    assert drawn(first) == [
        ([0, 1, 2, 3], [0.1, 0.3, 0.45, 0.5], "black", 2.5, "o", None, 3,
         "reference (trial 0)"),
        ([0], [0.05], "tab:blue", 1, ".", 0.5, 2, None),
        ([0, 1, 2, 3], [0.2, 0.4, 0.55, 0.52], "tab:blue", 1, ".", 0.5, 2, None)]
    assert drawn(second) == [
        ([0], [0.25], "black", 2.5, "o", None, 3, "reference (trial 0)"),
        ([0], [0.125], "tab:blue", 1, ".", 0.5, 2, None)]


def test_a_figure_of_nothing_started_has_a_panel_per_method_saying_so(
        protocol: halving.HalvingProtocol, figures: list[Any]) -> None:
    """No search started: a panel per method of the protocol, each saying 'not started'
    in its middle, with no lines."""
    data = halving_report.rungs_png(protocol, {"ddpg-her-bc": None})
    assert _png_size(data) == (1152, 384)
    (figure, _), = figures
    assert [axes.get_title() for axes in figure.axes] == ["ddpg-her-bc", "gail", "bc"]
    for axes in figure.axes:
        (text,) = axes.texts
        assert (text.get_text(), text.get_position(), text.get_ha()) == \
            ("not started", (0.5, 0.5), "center")
        assert text.get_transform() == axes.transAxes
        assert axes.get_lines() == [] and axes.get_ylim() == (0, 1)
        assert axes.get_ylabel() == "auc at the rung"

"""Paper outputs (benchmark.report: cells, tables, claims, leaderboard, paper) on small
synthetic results tables whose every number and verdict is known by hand."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from benchmark.cli import main
from benchmark.report import cells as cells_module
from benchmark.report.claims import (
    CLAIM_METRICS,
    INCONCLUSIVE,
    NOT_SUPPORTED,
    SUPPORTED,
    evaluate_claims,
)
from benchmark.report.leaderboard import Protocol, leaderboard_entries, leaderboard_tables
from benchmark.report.paper import prepare, write_leaderboard, write_paper
from benchmark.report.tables import (
    final_success_tables,
    latex_escape,
    one_part_table,
    summaries,
    to_latex,
)

REPS = 400
DEMO_SUCCESS = {"expert": 1.0, "good": 0.75, "medium": 0.5, "poor": 0.25}


def run_rows(method: str, level: str | None, seed: int, curve: Sequence[float], *,
             task: str = "Push", state: str = "done", study: str = "synthetic",
             budget: int | None = None, every: int = 100,
             diagnostics: dict[str, Sequence[float]] | None = None) -> list[dict]:
    """The rows `railbench results build` would write for one run's curve."""
    budget = every * (len(curve) - 1) if budget is None else budget
    rows = []
    for index, success in enumerate(curve):
        row = {"study": study, "task": task, "method": method, "demo_level": level,
               "demo_success_rate": DEMO_SUCCESS.get(level) if level else None,
               "seed": seed, "budget_env_steps": budget,
               "run_id": f"{task}-{method}-{level}-{seed}", "run_state": state,
               "git_commit": "0123456789abcdef", "git_dirty": False,
               "env_steps": index * every, "success_rate": float(success)}
        for name, values in (diagnostics or {}).items():
            row[f"diag_{name}"] = values[index]
        rows.append(row)
    return rows


def final_runs(method: str, level: str | None, finals: Sequence[float], **kwargs) -> list[dict]:
    """One run per seed, each a flat curve at its final success (12 evaluations)."""
    rows = []
    for seed, final in enumerate(finals):
        rows += run_rows(method, level, seed, [0.05] + [final] * 11, **kwargs)
    return rows


def table(*runs: list[dict]) -> pd.DataFrame:
    frame = pd.DataFrame([row for rows in runs for row in rows])
    frame["demo_level"] = frame["demo_level"].astype("string")
    return frame


def inputs_of(frame: pd.DataFrame, planned=()):
    return prepare(frame, source="a synthetic table", planned=planned)


def claims_by_key(frame: pd.DataFrame) -> dict:
    inputs = inputs_of(frame)
    return {c.key: c for c in evaluate_claims(inputs.results, inputs.cells, seed=0, reps=REPS)
            if c.metric == "final_success"}


GOOD = [0.9, 0.95, 1.0]
BAD = [0.1, 0.2, 0.3]


# --- reading the results table ------------------------------------------------------------


def test_final_success_is_the_last_evaluation_or_the_runs_own_record():
    rows = run_rows("rail", "expert", 0, [0.1, 0.9, 0.4])
    shuffled = table(rows[::-1])
    finals = cells_module.final_success_table(shuffled)
    assert finals["final_success"].tolist() == [0.4]
    assert finals["env_steps"].tolist() == [200]
    with_record = shuffled.assign(final_success_rate=[0.7, np.nan, np.nan])  # last row first
    assert cells_module.final_success_table(with_record)["final_success"].tolist() == [0.7]


def test_only_finished_runs_count():
    frame = table(final_runs("rail", "expert", [0.5, 0.6]),
                  run_rows("rail", "expert", 2, [0.0, 1.0], state="running"),
                  run_rows("rail", "poor", 0, [0.0, 1.0], state="failed"))
    inputs = inputs_of(frame)
    assert inputs.cells[("Push", "rail", "expert")].seeds == (0, 1)
    assert ("Push", "rail", "poor") not in inputs.cells
    assert inputs.unfinished == {("Push", "rail", "expert"): {"running": 1},
                                 ("Push", "rail", "poor"): {"failed": 1}}


def test_missing_columns_are_named():
    frame = table(final_runs("rail", "expert", GOOD)).drop(columns=["run_state", "seed"])
    with pytest.raises(ValueError, match="missing column\\(s\\) seed, run_state"):
        inputs_of(frame)


def test_several_studies_must_be_chosen_between():
    frame = table(final_runs("rail", "expert", GOOD),
                  final_runs("rail", "expert", BAD, study="other"))
    with pytest.raises(ValueError, match="several studies \\(other, synthetic\\)"):
        inputs_of(frame)
    chosen = prepare(frame, source="x", study="other")
    assert chosen.cells[("Push", "rail", "expert")].finals.tolist() == BAD


def test_two_runs_of_one_seed_in_a_cell_are_refused():
    frame = table(run_rows("rail", "expert", 0, [0.1, 0.2]),
                  [dict(r, run_id="another") for r in run_rows("rail", "expert", 0, [0.3, 0.4])])
    with pytest.raises(ValueError, match="several finished runs of one seed"):
        inputs_of(frame)


# --- tables --------------------------------------------------------------------------------


def test_final_success_tables_by_hand_and_no_runs_cells():
    frame = table(final_runs("rail", "expert", [0.8, 0.9, 1.0]),
                  final_runs("ddpg-her", None, [0.05, 0.1, 0.15, 0.2, 0.9, 1.0]),
                  run_rows("gail", "poor", 0, [0.0, 0.5], state="failed"))
    inputs = inputs_of(frame, planned=[("Push", "rail", "poor")])
    summary = summaries(inputs.cells, seed=0, reps=REPS)
    # 3 seeds: nothing trimmed, IQM = mean = 0.9; 6 seeds: one cut at each end,
    # (0.1 + 0.15 + 0.2 + 0.9) / 4.
    assert summary[("Push", "rail", "expert")].iqm.point == pytest.approx(0.9)
    assert summary[("Push", "ddpg-her", "none")].iqm.point == pytest.approx(0.3375)
    matrix, long = final_success_tables("Push", inputs.grid, summary, inputs.unfinished,
                                        inputs.demo_success)
    rows = {row[0]: row for row in matrix.rows}
    assert matrix.header == ("method", "expert (1.00)", "poor (0.25)", "none")
    assert rows["rail"][1].startswith("0.90 [") and rows["rail"][1].endswith("(3)")
    assert rows["rail"][2] == "no runs"  # planned by the spec, never run
    assert rows["gail"][1:] == ("-", "no runs", "-")  # only a failed run
    assert rows["ddpg-her"][3].startswith("0.34 [")
    assert any("gail/poor: 1 failed" in note for note in matrix.notes)
    long_rows = {(row[0], row[1]): row for row in long.rows}
    assert long_rows[("rail", "expert (1.00)")][6] == "0.80, 0.90, 1.00"
    assert long_rows[("rail", "poor (0.25)")][4:6] == ("no runs", "no runs")


def test_single_seed_has_no_interval():
    inputs = inputs_of(table(final_runs("rail", "expert", [0.4])))
    summary = summaries(inputs.cells, seed=0, reps=REPS)
    matrix, _ = final_success_tables("Push", inputs.grid, summary, {})
    assert matrix.rows[0][1] == "0.40 (1 seed: no CI)"


def test_latex_is_escaped():
    assert latex_escape("a_b & 50% #1") == r"a\_b \& 50\% \#1"
    inputs = inputs_of(table(final_runs("rail", "expert", GOOD)))
    tex = to_latex(final_success_tables("Push", inputs.grid,
                                        summaries(inputs.cells, seed=0, reps=REPS), {})[0])
    assert r"\begin{tabular}{ll}" in tex and r"\toprule" in tex
    assert r"\caption{Push: final success, IQM [95\% CI] (seeds)" in tex


# --- claims --------------------------------------------------------------------------------


def test_one_part_table_by_hand():
    frame = table(final_runs("rail-fixed-w", "expert", [0.8, 0.8, 0.8]),
                  final_runs("rail-no-vr", "expert", [0.2, 0.2, 0.2]),
                  final_runs("rail-no-vr", "poor", [0.1, 0.1, 0.1]))
    inputs = inputs_of(frame)
    summary = summaries(inputs.cells, seed=0, reps=REPS)
    rows = {(r[0], r[1], r[2], r[4]): r[5:] for r in
            one_part_table("Push", inputs.cells, summary, seed=0, reps=REPS).rows
            if r[3] == "final_success"}
    # constant seeds: every resample gives the same difference, and fixed-w wins every pair
    assert rows[("task reward", "rail-fixed-w", "rail-no-vr", "expert")] == (
        "3 v 3", "0.80", "0.20", "+0.60 [+0.60, +0.60]", "1.00 [1.00, 1.00]")
    # rail-no-vr has poor runs, but the 'with' side does not: its levels lead
    assert ("task reward", "rail-fixed-w", "rail-no-vr", "poor") not in rows
    assert rows[("discriminator", "rail-fixed-w", "rail-no-disc", "expert")] == (
        "3 v 0", "0.80", "no runs", "-", "-")
    assert rows[("hindsight copy", "rail-no-vr", "rail-no-vr-no-hc", "all levels")] == (
        "-", "-", "no runs", "-", "-")
    assert rows[("hindsight copy", "rail", "rail-no-hc", "-")] == ("-", "no runs", "-", "-",
                                                                   "-")


def test_comparison_claims_each_verdict():
    frame = table(final_runs("rail", "expert", GOOD), final_runs("rail", "poor", GOOD),
                  final_runs("gail", "expert", BAD), final_runs("gail", "poor", BAD),  # beaten
                  final_runs("bc", "expert", [1.0] * 3), final_runs("bc", "poor", [1.0] * 3),
                  final_runs("rail-no-hc", "expert", GOOD),  # the same scores: CI holds 0
                  final_runs("rail-no-hc", "poor", GOOD),
                  final_runs("rail-no-vr", "expert", BAD[:1]),  # a single seed
                  final_runs("rail-no-vr", "poor", BAD[:1]))
    claims = claims_by_key(frame)
    assert claims["e"].verdict.verdict == SUPPORTED
    assert "IQM rail - gail = +0.75 [" in claims["e"].evidence
    assert "P(rail > gail) = 1.00 [1.00, 1.00]" in claims["e"].evidence
    assert claims["f"].verdict.verdict == INCONCLUSIVE  # rail <= bc, but the CI reaches 0
    assert claims["d"].verdict.verdict == INCONCLUSIVE
    assert "contains 0 and crosses +-0.05" in str(claims["d"].verdict)
    assert str(claims["c"].verdict) == (
        "inconclusive (fewer than 3 seeds per cell of rail v rail-no-vr; no runs of "
        "rail-fixed-w)")
    assert str(claims["c2"].verdict) == "inconclusive (no runs of rail-no-disc)"
    assert "supported if the 95% CI of IQM(rail) - IQM(gail)" in claims["e"].rule


def test_comparison_not_supported_and_several_controls():
    frame = table(final_runs("rail", "expert", BAD), final_runs("bc", "expert", GOOD),
                  final_runs("rail-no-vr", "expert", GOOD),
                  final_runs("rail-fixed-w", "expert", [0.0, 0.05, 0.1]))
    claims = claims_by_key(frame)
    assert claims["f"].verdict.verdict == NOT_SUPPORTED
    # Worse than one control of VR, better than the other: not supported.
    assert claims["c"].verdict.verdict == NOT_SUPPORTED
    both = table(final_runs("rail", "expert", GOOD), final_runs("rail-no-vr", "expert", BAD),
                 final_runs("rail-fixed-w", "expert", BAD))
    assert claims_by_key(both)["c"].verdict.verdict == SUPPORTED


def test_robustness_and_margin_claims():
    robust = table(final_runs("rail", "expert", GOOD), final_runs("rail", "poor", GOOD))
    claims = claims_by_key(robust)
    assert claims["a"].verdict.verdict == SUPPORTED
    assert claims["b"].verdict.verdict == SUPPORTED  # 0.95 vs 0.25: margin 0.70
    assert "margin +0.70 [" in claims["b"].evidence
    fragile = table(final_runs("rail", "expert", GOOD),
                    final_runs("rail", "poor", [0.3, 0.35, 0.4]))
    claims = claims_by_key(fragile)
    assert claims["a"].verdict.verdict == NOT_SUPPORTED  # 0.35 - 0.95 = -0.60
    assert claims["b"].verdict.verdict == NOT_SUPPORTED  # margin 0.10 [0.05, 0.15] < 0.20
    no_low_level = claims_by_key(table(final_runs("rail", "expert", GOOD)))
    assert no_low_level["a"].verdict.verdict == INCONCLUSIVE
    assert no_low_level["b"].verdict.verdict == INCONCLUSIVE
    few = claims_by_key(table(final_runs("rail", "expert", GOOD),
                              final_runs("rail", "poor", [0.3, 0.4])))
    assert str(few["a"].verdict) == "inconclusive (fewer than 3 seeds per cell)"


def _convergence(curves: list[list[float]], critic: list[float] | None = None) -> str:
    rows = []
    for seed, curve in enumerate(curves):
        diagnostics = {"critic_loss": critic or [math.nan] + [0.5] * (len(curve) - 1)}
        rows += run_rows("rail", "expert", seed, curve, diagnostics=diagnostics)
    return claims_by_key(table(rows))["g"].verdict.verdict


def test_convergence_claim():
    flat = [[0.0] * 5 + [0.9] * 15] * 3
    assert _convergence(flat) == SUPPORTED
    rising = [[0.0] * 15 + [0.9] * 5] * 3  # last 5 minus the 5 before = +0.9
    assert _convergence(rising) == NOT_SUPPORTED
    diverged = [math.nan] + [0.5] * 10 + [math.inf] + [0.5] * 8  # missing first, then inf
    assert _convergence(flat, critic=diverged) == NOT_SUPPORTED
    assert _convergence(flat[:2]) == INCONCLUSIVE  # two seeds


# --- leaderboard ---------------------------------------------------------------------------


def test_leaderboard_ranks_complete_entries_by_auc_and_lists_incomplete_ones():
    frame = table(final_runs("gail", "expert", [0.5, 0.6, 0.7]),  # lacks Push/poor
                  final_runs("rail", "expert", BAD), final_runs("rail", "poor", BAD),
                  final_runs("bc", "expert", GOOD), final_runs("bc", "poor", [0.8, 0.8, 0.8]),
                  final_runs("ddpg-her", None, [0.0, 0.0, 0.0]))
    inputs = inputs_of(frame, planned=[("Push", "rail-no-disc", "expert")])
    protocol = Protocol(tasks=("Push",))
    entries = leaderboard_entries(inputs.cells, inputs.grid, seed=0, reps=REPS,
                                  protocol=protocol)
    assert [e.method for e in entries] == ["bc", "rail", "ddpg-her", "rail-no-disc", "gail"]
    bc = entries[0]
    # a flat run at f after 0.05 at step 0: auc = (100 (0.05 + f) / 2 + 1000 f) / 1100;
    # 6 runs pooled, one cut at each end: f = mean of 0.8, 0.8, 0.9, 0.95 = 0.8625
    assert bc.scores["auc"].point == pytest.approx((2.5 + 1050 * 0.8625) / 1100)
    assert bc.scores["final_success"].point == pytest.approx(0.8625) and bc.runs == 6
    assert bc.cells == (("Push", "bc", "expert"), ("Push", "bc", "poor"))
    gail = entries[-1]
    assert not gail.complete and gail.missing == ("Push/poor (0 seeds)",)
    methods, ablations = leaderboard_tables(entries, protocol)
    assert [row[:2] for row in methods.rows] == [("1", "bc"), ("2", "rail"),
                                                 ("3", "ddpg-her"), ("-", "gail")]
    assert methods.rows[-1][-1] == "lacks Push/poor (0 seeds)"
    assert ablations.rows == (("-", "rail-no-disc", "no runs", "no runs", "no runs",
                               "no runs", "-", "0", "-",
                               "lacks Push/expert (0 seeds), Push/poor (0 seeds)"),)
    # a cell with fewer than the protocol's seeds counts as missing
    short = inputs_of(table(final_runs("rail", "expert", GOOD), final_runs("rail", "poor",
                                                                            GOOD[:2])))
    (rail,) = leaderboard_entries(short.cells, short.grid, seed=0, reps=REPS,
                                  protocol=protocol)
    assert rail.missing == ("Push/poor (2 seeds)",) and rail.runs == 3


# --- the whole paper -----------------------------------------------------------------------


def synthetic_study() -> pd.DataFrame:
    rng = np.random.default_rng(5)
    runs = []
    for method, base in (("rail", 0.9), ("rail-no-hc", 0.8), ("gail", 0.4)):
        for level in ("expert", "poor"):
            for seed in range(3):
                curve = np.clip(np.linspace(0.05, base, 12) + rng.normal(0, 0.05, 12), 0, 1)
                diagnostics = None
                if method.startswith("rail"):
                    diagnostics = {"d_expert": np.linspace(0.5, 0.7, 12),
                                   "d_agent": np.linspace(0.5, 0.3, 12),
                                   "imitation_weight": np.linspace(1, 0.3, 12),
                                   "critic_loss": rng.random(12),
                                   "discriminator_loss": rng.random(12),
                                   "q_mean": np.linspace(0, 10, 12)}
                runs.append(run_rows(method, level, seed, np.round(curve * 20) / 20,
                                     diagnostics=diagnostics))
    runs.append(final_runs("bc", "expert", [0.3, 0.2, 0.25], budget=0))
    runs.append(final_runs("ddpg-her", None, [0.1, 0.05, 0.1]))
    return table(*runs)


def test_same_results_give_byte_identical_outputs(tmp_path):
    frame = synthetic_study()
    written = {}
    for name in ("first", "second"):
        inputs = prepare(frame.sample(frac=1.0, random_state=1 if name == "first" else 2),
                         source="a synthetic table", planned=[("Push", "rail", "good")])
        paths = write_paper(inputs, tmp_path / name, reps=REPS, curve_reps=100)
        written[name] = {p.relative_to(tmp_path / name): p.read_bytes() for p in paths}
    assert written["first"] == written["second"]  # row order does not matter either
    names = {str(p) for p in written["first"]}
    assert {"tables/final_success_Push.md", "tables/final_success_Push.tex",
            "tables/claims.md", "tables/ablation_Push.md", "tables/leaderboard.md",
            "figures/curves_Push.png", "figures/curves_Push.pdf",
            "figures/robustness_Push.png", "figures/diagnostics_Push.pdf"} <= names
    claims = written["first"][Path("tables/claims.md")].decode()
    assert "| inconclusive (no runs of rail-no-vr; no runs of rail-fixed-w) |" in claims
    assert b"CreationDate" not in written["first"][Path("figures/curves_Push.pdf")]
    ablation = written["first"][Path("tables/ablation_Push.md")].decode()
    assert "| rail-no-disc | the discriminator" in ablation and "no runs" in ablation


def test_cli_paper_and_leaderboard(tmp_path, capsys):
    results = tmp_path / "results.parquet"
    synthetic_study().to_parquet(results, index=False)
    assert main(["paper", "--results", str(results), "--out", str(tmp_path / "paper"),
                 "--spec", "none", "--reps", "200"]) == 0
    printed = capsys.readouterr().out
    assert "tables/claims.md" in printed and "figures/curves_Push.png" in printed
    board = tmp_path / "leaderboard.md"
    assert main(["leaderboard", "--results", str(results), "--out", str(board),
                 "--reps", "200"]) == 0
    text = board.read_text()
    assert text.startswith("# Leaderboard\n") and "`railbench leaderboard`" in text
    assert f"`{results.as_posix()}` (sha256 " in text
    assert main(["paper", "--results", str(tmp_path / "missing.parquet")]) == 2
    assert "no results table" in capsys.readouterr().err


def test_a_spec_adds_its_planned_cells(tmp_path):
    results = tmp_path / "results.parquet"
    synthetic_study().to_parquet(results, index=False)
    from benchmark.report.paper import read_inputs

    inputs = read_inputs(results, spec="reduced")
    assert ("Push", "rail", "good") in inputs.grid  # reduced plans rail at every level
    assert ("Push", "rail-no-vr-no-hc", "expert") in inputs.grid
    assert ("Push", "ddpg-her", "none") in inputs.grid
    assert inputs.spec_label == "`ablations/reduced.toml`"
    path = write_leaderboard(inputs, tmp_path / "board.md", reps=200)
    assert "| - | rail-no-vr-no-hc | no runs |" in path.read_text()


def test_the_readme_blocks_are_filled_from_the_tables(tmp_path) -> None:
    from benchmark.report.paper import (
        README_BEGIN,
        README_END,
        README_FINALS_BEGIN,
        README_FINALS_END,
        splice_readme,
    )

    tables = tmp_path / "tables"
    tables.mkdir()
    (tables / "claims_summary.md").write_text(
        "# Claims\n\n> provenance\n\n### verdicts\n\n| claim | metric | Push |\n|---|---|---|\n"
        "| a | auc | ok |\n\nKey: words\n\nrules below\n")
    for task, cell in (("PickAndPlace", "0.50"), ("Push", "0.90")):
        (tables / f"final_success_{task}.md").write_text(
            f"# Final success on {task}\n\n> provenance\n\n### {task}: final success\n\n"
            f"| method | expert |\n|---|---|\n| rail | {cell} |\n\n`-`: not planned.\n\n"
            "### per seed\n\n| method | seeds |\n|---|---|\n| rail | 3 |\n")
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{README_BEGIN}\nold\n{README_END}\nmid\n"
                      f"{README_FINALS_BEGIN}\nstale\n{README_FINALS_END}\nrest\n")
    splice_readme(readme, tables)
    text = readme.read_text()
    assert text.startswith("intro\n") and text.endswith(f"{README_FINALS_END}\nrest\n")
    claims_block = text[text.index(README_BEGIN):text.index(README_END)]
    assert ("| claim | metric | Push |\n|---|---|---|\n| a | auc | ok |\n\nKey: words"
            in claims_block)
    assert "provenance" not in text and "rules below" not in text
    finals = text[text.index(README_FINALS_BEGIN):text.index(README_FINALS_END)]
    assert "old" not in text and "stale" not in text and "| seeds |" not in finals
    # Push before PickAndPlace (the tasks' order, not the files'), the legend once.
    assert finals.index("**Push: final success**") < finals.index("**PickAndPlace: final")
    assert "| rail | 0.90 |" in finals and "| rail | 0.50 |" in finals
    assert finals.count("`-`: not planned.") == 1
    splice_readme(readme, tables)
    assert readme.read_text() == text  # idempotent
    readme.write_text("no blocks\n")
    with pytest.raises(ValueError, match="no generated block"):
        splice_readme(readme, tables)
    readme.write_text(f"{README_BEGIN}\nonly the start\n")
    with pytest.raises(ValueError, match="no block"):
        splice_readme(readme, tables)
    (tables / "final_success_Push.md").write_text("# Final success on Push\n\nnothing\n")
    readme.write_text(text)
    with pytest.raises(ValueError, match=r"final_success_Push.md: no paragraph starting '### '"):
        splice_readme(readme, tables)
    assert readme.read_text() == text  # nothing written on bad input


def test_claims_are_judged_pooled_and_on_each_task() -> None:
    # rail beats gail on Push and loses to it on PickAndPlace: the pooled CI straddles 0,
    # and only the per-task rows show the failure.
    frame = table(final_runs("rail", "expert", GOOD), final_runs("gail", "expert", BAD),
                  final_runs("rail", "expert", BAD, task="PickAndPlace"),
                  final_runs("gail", "expert", GOOD, task="PickAndPlace"))
    inputs = inputs_of(frame)
    claims = evaluate_claims(inputs.results, inputs.cells, seed=0, reps=REPS)
    beats_gail = [c for c in claims if c.key == "e" and c.metric == "final_success"]
    assert [c.tasks for c in beats_gail] == ["Push + PickAndPlace", "Push", "PickAndPlace"]
    assert [c.verdict.verdict for c in beats_gail] == [INCONCLUSIVE, SUPPORTED, NOT_SUPPORTED]
    assert "IQM rail - gail = +0.75 [" in beats_gail[1].evidence
    assert "PickAndPlace" not in beats_gail[1].evidence
    rows_per_scope = sum(len(metrics) for metrics in CLAIM_METRICS.values())
    assert len(claims) == 3 * rows_per_scope
    single = evaluate_claims(*[getattr(inputs_of(table(final_runs("rail", "expert", GOOD))), n)
                               for n in ("results", "cells")], seed=0, reps=REPS)
    assert {c.tasks for c in single} == {"Push"} and len(single) == rows_per_scope


def claims_by_metric(frame: pd.DataFrame) -> dict:
    inputs = inputs_of(frame)
    return {(c.key, c.metric): c
            for c in evaluate_claims(inputs.results, inputs.cells, seed=0, reps=REPS)}


FAST = [0.0, 0.5] + [0.9] * 10  # reaches 0.8 at 20k
SLOW = [0.0] * 6 + [0.3, 0.6] + [0.9] * 4  # reaches 0.8 at 80k, the same final success
NEVER = [0.0] * 6 + [0.5] * 6  # never reaches 0.8: censored at its budget (110k)


def speed_runs(method: str, curve: Sequence[float], level: str = "poor") -> list[dict]:
    return [row for seed in range(3)
            for row in run_rows(method, level, seed, curve, every=10_000)]


def test_two_metrics_that_disagree_give_two_verdicts():
    # rail and rail-no-hc end at 0.9, but rail gets there 60k env steps sooner:
    # auc (0, 0.5, 0.9 x10 over 110k) = 90.5/110 = 0.823; (0 x6, 0.3, 0.6, 0.9 x4) = 40.5/110
    claims = claims_by_metric(table(speed_runs("rail", FAST), speed_runs("rail-no-hc", SLOW)))
    final, auc, steps = (claims[("d", m)] for m in ("final_success", "auc", "steps_to_0.8"))
    # Both end at 0.9 in every seed: the difference is [0, 0], within the +-0.05 margin.
    assert str(final.verdict) == "equivalent (within +-0.05)"
    assert auc.verdict.verdict == SUPPORTED
    assert "IQM rail - rail-no-hc = +0.45 [+0.45, +0.45]" in auc.evidence
    assert steps.verdict.verdict == SUPPORTED
    assert "IQM rail-no-hc - rail = +60k [+60k, +60k]" in steps.evidence
    assert "reached 0.8: rail 3/3, rail-no-hc 3/3" in steps.evidence
    assert "IQM(rail-no-hc) - IQM(rail) of steps_to_0.8" in steps.rule


def test_a_censored_control_counts_at_its_budget():
    claims = claims_by_metric(table(speed_runs("rail", FAST), speed_runs("rail-no-disc", NEVER)))
    steps = claims[("c2", "steps_to_0.8")]
    # min(T, budget): rail 20k, the control never reaches 0.8 and counts 110k
    assert "IQM rail-no-disc - rail = +90k [+90k, +90k]" in steps.evidence
    assert "rail-no-disc 0/3" in steps.evidence
    assert steps.verdict.verdict == SUPPORTED
    # the other way round: a censored rail is not supported against a fast control
    reverse = claims_by_metric(table(speed_runs("rail", NEVER),
                                     speed_runs("rail-no-disc", FAST)))
    assert reverse[("c2", "steps_to_0.8")].verdict.verdict == NOT_SUPPORTED


def test_beats_gail_at_equal_env_steps_reads_gails_curve_at_rails_budget():
    # gail trains 4x longer and ends higher, but at rail's budget (110k) it is at 0.2
    gail = [row for seed in range(3) for row in run_rows(
        "gail", "poor", seed, [0.0] + [0.2] * 11 + [1.0] * 33, every=10_000)]
    claims = claims_by_metric(table(speed_runs("rail", FAST), gail))
    assert claims[("e", "final_success")].verdict.verdict == NOT_SUPPORTED
    at_budget = claims[("e", "success at rail's budget")]
    assert at_budget.verdict.verdict == SUPPORTED
    assert "(X's success_at_110k) = +0.70" in at_budget.evidence


def test_a_study_summary_sits_beside_its_results_table(tmp_path):
    from benchmark.report.paper import write_study_summary

    results = tmp_path / "results.parquet"
    synthetic_study().to_parquet(results, index=False)
    path = write_study_summary(results, reps=200)
    assert path == tmp_path / "results.md"
    text = path.read_text()
    assert text.startswith("# Study results\n")
    assert f"`railbench paper --results {results.as_posix()}`" in text
    assert "### Push: final success, IQM [95% CI] (seeds)" in text
    assert "### Push: auc (higher is better), IQM [95% CI]" in text
    assert "### Claims: verdict per metric and task" in text and "learning-curve" not in text

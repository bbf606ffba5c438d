"""The reference v tuned tables (benchmark/report/tuned.py) on hand-made results tables whose
every number and verdict is known by hand."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pandas as pd
import pytest

from benchmark.report import tuned
from benchmark.report.cells import spec_cells
from benchmark.report.claims import evaluate_claims
from benchmark.report.paper import (
    block_markers,
    prepare,
    read_tuned,
    splice_readme,
    write_paper,
)
from benchmark.report.tables import to_latex, to_markdown

REPS = 500
SOLVED = [0.0, 1.0, 1.0]
"""At env steps 0, 5k, 10k (budget 10k): final 1, auc (2 * 1 + 1) / 4 = 0.75."""


def _runs(study: str, task: str, method: str, level: str, curves: list[list[float]], *,
          state: str = "done", first_seed: int = 0) -> list[dict]:
    """One run per curve. Off-policy methods: success at env steps 0, 5k, 10k (budget 10k;
    auc = (2 * a + b) / 4 for [0, a, b]); gail: at 0, 10k, 20k (budget 20k); bc: one
    evaluation at 0 (budget 0: auc = final)."""
    steps, budget = {"gail": ((0, 10_000, 20_000), 20_000),
                     "bc": ((0,), 0)}.get(method, ((0, 5_000, 10_000), 10_000))
    return [{"study": study, "task": task, "method": method, "demo_level": level,
             "seed": seed, "env_steps": step, "success_rate": value, "run_state": state,
             "budget_env_steps": budget, "git_commit": "0123456789", "git_dirty": False,
             "run_id": f"{task}-{method}-{level}-{seed}-{state}"}
            for seed, curve in enumerate(curves, start=first_seed)
            for step, value in zip(steps, curve, strict=True)]


def _frame(rows: list[dict]) -> pd.DataFrame:
    frame = pd.DataFrame(rows)
    frame["demo_level"] = frame["demo_level"].astype("string")
    return frame


def reference_table() -> pd.DataFrame:
    """Rail 1.00 / 0.80 (auc 0.75 / 0.50) on Push, gail 0.40 (0.20 at 10k, auc 0.20),
    ddpg-her-bc 0.60 (auc 0.35), bc 0.30; rail solves PickAndPlace."""
    rows = []
    for level, curve in (("expert", SOLVED), ("poor", [0.0, 0.6, 0.8])):
        rows += _runs("reduced", "Push", "rail", level, [curve] * 3)
        rows += _runs("reduced", "Push", "gail", level, [[0.0, 0.2, 0.4]] * 3)
        rows += _runs("reduced", "Push", "ddpg-her-bc", level, [[0.0, 0.4, 0.6]] * 3)
        rows += _runs("reduced", "PickAndPlace", "rail", level, [SOLVED] * 3)
        rows += _runs("reduced", "PickAndPlace", "ddpg-her-bc", level, [[0.0, 0.4, 0.6]] * 3)
    for level in ("expert", "good", "medium", "poor"):
        rows += _runs("reduced", "Push", "bc", level, [[0.3]] * 3)
    # rail at good is not a tuned cell: below bc there, it must not enter the tuned (f) rows
    rows += _runs("reduced", "Push", "rail", "good", [[0.0, 0.1, 0.1]] * 3)
    rows += _runs("reduced", "Push", "rail-no-vr", "poor", [SOLVED] * 3)
    return _frame(rows)


def tuned_table() -> pd.DataFrame:
    """Tuned: rail solves Push at both levels (poor: +0.20 final, +0.25 auc), gail 1.00
    (0.90 at 10k, auc 0.70), ddpg-her-bc solves Push, bc 0.50 (expert: 0.2, 0.5, 0.8); on
    PickAndPlace rail/expert has 2 seeds and ddpg-her-bc/poor no runs."""
    rows = []
    for level in ("expert", "poor"):
        rows += _runs("tuned", "Push", "rail", level, [SOLVED] * 3)
        rows += _runs("tuned", "Push", "gail", level, [[0.0, 0.9, 1.0]] * 3)
        rows += _runs("tuned", "Push", "ddpg-her-bc", level, [SOLVED] * 3)
    rows += _runs("tuned", "Push", "gail", "expert", [[0.0, 0.0, 0.0]], state="running",
                  first_seed=3)  # unfinished: not counted
    rows += _runs("tuned", "Push", "bc", "expert", [[0.2], [0.5], [0.8]])
    for level in ("good", "medium", "poor"):
        rows += _runs("tuned", "Push", "bc", level, [[0.5]] * 3)
    rows += _runs("tuned", "PickAndPlace", "rail", "expert", [SOLVED] * 2)
    rows += _runs("tuned", "PickAndPlace", "rail", "poor", [SOLVED] * 3)
    rows += _runs("tuned", "PickAndPlace", "ddpg-her-bc", "expert", [[0.0, 0.4, 0.6]] * 3)
    return _frame(rows)


def _tables(reference: pd.DataFrame | None = None, tuned_rows: pd.DataFrame | None = None,
            seed: int = 0):
    reference = reference_table() if reference is None else reference
    return tuned.tuned_tables(tuned.cells_of(reference), tuned.cells_of(tuned_rows),
                              seed=seed, reps=REPS)


def _rows_by_cell(table) -> dict[tuple[str, str, str], tuple[str, ...]]:
    return {(row[1], row[0], row[2]): row for row in table.rows}


def test_the_spec_plans_exactly_the_compared_cells() -> None:
    from benchmark.study.spec import load_study_spec

    spec = load_study_spec(Path("ablations/tuned.toml"))
    assert spec.name == tuned.STUDY
    # The tuned parameters change no cell; expand without them (they may not exist yet).
    untuned = dataclasses.replace(spec, methods={
        name: dataclasses.replace(entry, tuned=False) for name, entry in spec.methods.items()})
    assert all(entry.tuned for entry in spec.methods.values())
    assert sorted(spec_cells(untuned)) == sorted(tuned.CELLS)
    assert len(set(tuned.CELLS)) == len(tuned.CELLS) == 14


def test_each_cell_prints_both_studies_and_the_difference() -> None:
    cells_table, _ = _tables(tuned_rows=tuned_table())
    assert [r[:3] for r in cells_table.rows] == [(m, t, lv) for t, m, lv in tuned.CELLS]
    assert cells_table.header[3:] == (
        "final_success reference", "final_success tuned", "final_success tuned - reference",
        "auc reference", "auc tuned", "auc tuned - reference")
    rows = _rows_by_cell(cells_table)
    assert rows[("Push", "rail", "poor")][3:] == (
        "0.80 [0.80, 0.80] (3)", "1.00 [1.00, 1.00] (3)", "+0.20 [+0.20, +0.20]",
        "0.50 [0.50, 0.50] (3)", "0.75 [0.75, 0.75] (3)", "+0.25 [+0.25, +0.25]")
    assert rows[("Push", "rail", "expert")][5] == "+0.00 [+0.00, +0.00]"
    # gail: final 0.40 -> 1.00, auc (10k * 0.1 + 10k * 0.3) / 20k = 0.20 -> 0.70
    assert rows[("Push", "gail", "expert")][3:] == (
        "0.40 [0.40, 0.40] (3)", "1.00 [1.00, 1.00] (3)", "+0.60 [+0.60, +0.60]",
        "0.20 [0.20, 0.20] (3)", "0.70 [0.70, 0.70] (3)", "+0.50 [+0.50, +0.50]")
    # bc at good: 0.30 -> 0.50 on both metrics (an offline method's auc is its success)
    assert rows[("Push", "bc", "good")][3:] == (
        "0.30 [0.30, 0.30] (3)", "0.50 [0.50, 0.50] (3)", "+0.20 [+0.20, +0.20]",
        "0.30 [0.30, 0.30] (3)", "0.50 [0.50, 0.50] (3)", "+0.20 [+0.20, +0.20]")
    spread = rows[("Push", "bc", "expert")]  # 0.2, 0.5, 0.8: the IQM of 3 is the mean
    assert spread[4].startswith("0.50 [") and spread[4] != "0.50 [0.50, 0.50] (3)"
    assert spread[5].startswith("+0.20 [")
    assert rows[("PickAndPlace", "rail", "expert")][4] == "1.00 [1.00, 1.00] (2)"
    missing = rows[("PickAndPlace", "ddpg-her-bc", "poor")]
    assert missing[3] == "0.60 [0.60, 0.60] (3)" and missing[4:6] == ("no runs", "no runs")
    assert missing[7:9] == ("no runs", "no runs")


def test_without_a_tuned_record_every_tuned_cell_and_verdict_prints_no_runs() -> None:
    cells_table, claims_table = _tables(tuned_rows=None)
    for row in cells_table.rows:
        assert row[4] == row[5] == row[7] == row[8] == "no runs"
        assert row[3] != "no runs"  # the reference is still printed
    assert cells_table.notes[0] == (
        "Tuned v reference: the tuned study (ablations/tuned.toml) has no finished runs yet: "
        "all 14 tuned cells print no runs and none of the 9 claim verdicts is judged on it.")
    for row in claims_table.rows:
        assert row[5] == "no runs" and row[6] == "pending" and row[8] == "-"
        assert row[4] == "supported"


def test_the_claims_are_judged_on_both_studies_by_hand() -> None:
    _, claims_table = _tables(tuned_rows=tuned_table())
    got = [(row[0][:3], row[1], row[2], row[4], row[5], row[6]) for row in claims_table.rows]
    inconclusive = "inconclusive (the CI contains 0.00)"
    few = "inconclusive (fewer than 3 seeds per cell of rail v ddpg-her-bc)"
    assert got == [
        # rail 1.00 v gail 1.00 (tuned): was 1.00/0.80 v 0.40
        ("(e)", "Push", "final_success", "supported", inconclusive, "yes"),
        # rail's final 1.00 v gail's 0.90 at rail's 10k (was 0.20): still above 0
        ("(e)", "Push", "success at rail's budget", "supported", "supported", "no"),
        ("(f)", "Push", "final_success", "supported", "supported", "no"),
        # PickAndPlace rail/expert has 2 tuned seeds, ddpg-her-bc/poor none: pending
        ("(h)", "Push + PickAndPlace", "final_success", "supported", few, "pending"),
        ("(h)", "Push", "final_success", "supported", inconclusive, "yes"),
        ("(h)", "PickAndPlace", "final_success", "supported", few, "pending"),
        ("(h)", "Push + PickAndPlace", "auc", "supported", few, "pending"),
        ("(h)", "Push", "auc", "supported", inconclusive, "yes"),
        ("(h)", "PickAndPlace", "auc", "supported", few, "pending"),
    ]
    rows = {(row[0][:3], row[1], row[2]): row for row in claims_table.rows}
    at_budget = rows[("(e)", "Push", "success at rail's budget")]
    assert "IQM rail - gail (X's success_at_10k) = +0.10 [+0.10, +0.10]" in at_budget[8]
    assert "IQM rail - gail (X's success_at_10k) = +0.70 [+0.70, +0.70]" in at_budget[7]
    # (f) on the tuned study's cells only: rail's good-level runs stay out of it
    f_row = rows[("(f)", "Push", "final_success")]
    assert "Push/good" not in f_row[7] and "Push/expert" in f_row[7]
    assert "IQM rail - bc = +0.60 [+0.60, +0.60]" in f_row[7]


def test_the_reference_verdicts_are_the_claims_tables_on_the_same_cells() -> None:
    reference = reference_table()
    inputs = prepare(reference, source="ref")
    own = {(c.key, c.tasks, c.metric): c for c in
           evaluate_claims(inputs.results, inputs.cells, seed=0, reps=REPS)}
    pairs = tuned.verdict_pairs(inputs.cells, tuned.cells_of(tuned_table()), seed=0,
                                reps=REPS)
    for metric in ("final_success", "success at rail's budget"):
        pair = next(p for p in pairs if p.claim.key == "e" and p.metric == metric)
        assert pair.reference == own[("e", "Push", metric)]  # the same cells, rule, draws
    # claims.md judges (f) at every level both ran, good included; the tuned table does not
    f_pair = next(p for p in pairs if p.claim.key == "f")
    assert "Push/good" in own[("f", "Push", "final_success")].evidence
    assert f_pair.reference.evidence != own[("f", "Push", "final_success")].evidence


def test_the_summary_counts_the_changed_verdicts() -> None:
    cells_table, _ = _tables(tuned_rows=tuned_table())
    assert cells_table.notes[0] == (
        "Tuned v reference: 13 of the 14 compared cells have finished tuned runs; of the 9 "
        "claim verdicts judged on both studies, 3 changed, 2 did not, 4 wait for runs (a "
        "cell with fewer than 3 finished seeds); (e) Push final_success: supported -> "
        "inconclusive; (h) Push final_success: supported -> inconclusive; (h) Push auc: "
        "supported -> inconclusive.")
    notes = " ".join(cells_table.notes)
    assert "RAIL's ablations and controls stay at the reference parameters" in notes
    assert "PickAndPlace uses the parameters tuned on Push" in notes


def test_the_tables_are_reproducible_and_each_cell_its_own_draw() -> None:
    tuned_rows = tuned_table()
    tables = _tables(tuned_rows=tuned_rows, seed=3)
    assert _tables(tuned_rows=tuned_rows, seed=3) == tables
    assert _tables(tuned_rows=tuned_rows, seed=4)[0] != tables[0]
    # Without the other cells' runs, the spread bc/expert cell draws the same intervals.
    reference = reference_table()
    alone = _tables(reference[(reference["method"] == "bc")
                              & (reference["demo_level"] == "expert")],
                    tuned_rows[(tuned_rows["method"] == "bc")
                               & (tuned_rows["demo_level"] == "expert")], seed=3)
    key = ("Push", "bc", "expert")
    assert _rows_by_cell(alone[0])[key] == _rows_by_cell(tables[0])[key]
    assert "|" in to_markdown(tables[1]) and "\\toprule" in to_latex(tables[0])


def test_a_table_of_another_study_is_refused(tmp_path) -> None:
    path = tmp_path / "results.parquet"
    reference_table().to_parquet(path, index=False)
    with pytest.raises(ValueError, match=r"expected the runs of study 'tuned'.*'reduced'"):
        read_tuned(path)
    with pytest.raises(FileNotFoundError, match="no tuned results table"):
        read_tuned(tmp_path / "missing.parquet")
    tuned_table().to_parquet(path, index=False)
    table, source = read_tuned(path)
    assert table is not None and len(table) == len(tuned_table())
    assert source is not None and source.startswith(f"`{path.as_posix()}` (sha256 ")


def test_without_a_committed_record_there_is_no_tuned_table(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)  # no results/studies/tuned/results.parquet here
    assert read_tuned(None) == (None, None)
    committed = tmp_path / "results" / "studies" / "tuned"
    committed.mkdir(parents=True)
    tuned_table().to_parquet(committed / "results.parquet", index=False)
    table, source = read_tuned(None)
    assert table is not None and "results/studies/tuned/results.parquet" in str(source)


def test_paper_writes_the_tuned_tables_and_the_readme_sentence(tmp_path) -> None:
    reference = reference_table()
    inputs = prepare(reference, source="`ref`", study="reduced")
    write_paper(inputs, tmp_path / "none", reps=200, figures=False)
    text = (tmp_path / "none" / "tables" / "tuned.md").read_text()
    assert "> Reference side: `ref`, the study above" in text
    assert "> Tuned side: no tuned record yet (results/studies/tuned/results.parquet" in text
    assert "`railbench study run tuned --out results/studies/tuned`" in text
    assert "has no finished runs yet" in text
    assert (tmp_path / "none" / "tables" / "tuned.tex").read_text().startswith(
        "% Reference v tuned hyper-parameters\n")
    with_tuned = dataclasses.replace(inputs, tuned=tuned_table(), tuned_source="`tuned`")
    write_paper(with_tuned, tmp_path / "tuned", reps=REPS, figures=False)
    tables = tmp_path / "tuned" / "tables"
    text = (tables / "tuned.md").read_text()
    assert ("> Tuned side: `tuned`, study tuned: 38 finished runs of 39 in the table. Code "
            "of its counted runs: 1 commit(s) (0123456); 0 run(s) from a tree with "
            "uncommitted changes.") in text
    begin, end = block_markers("tuned")
    readme = tmp_path / "README.md"
    readme.write_text(f"top\n{begin}\nold\n{end}\ntail\n")
    splice_readme(readme, tables)
    block = readme.read_text().split(begin)[1].split(end)[0]
    sentence = _tables(reference, tuned_table())[0].notes[0]
    assert sentence in block and "3 changed" in block
    assert "tuned.md" in block and "old" not in block


def test_cli_paper_passes_the_tuned_table(tmp_path, monkeypatch) -> None:
    from benchmark.cli import main
    from benchmark.report import paper

    results, tuned_path = tmp_path / "reference.parquet", tmp_path / "tuned.parquet"
    reference_table().to_parquet(results, index=False)
    tuned_table().to_parquet(tuned_path, index=False)
    seen = {}
    monkeypatch.setattr(paper, "write_paper",
                        lambda inputs, out, **kwargs: seen.setdefault("inputs", inputs) and [])
    assert main(["paper", "--results", str(results), "--tuned", str(tuned_path), "--spec",
                 "none", "--out", str(tmp_path / "out")]) == 0
    assert seen["inputs"].tuned_source.startswith(f"`{tuned_path.as_posix()}`")
    assert len(seen["inputs"].tuned) == len(tuned_table())

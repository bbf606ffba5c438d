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
    # Tuned rail and its controls end equal in every seed there: [0, 0], within +-0.05.
    equivalent = "equivalent (within +-0.05)"
    few = "inconclusive (fewer than 3 seeds per cell of rail v ddpg-her-bc)"
    assert got == [
        # rail 1.00 v gail 1.00 (tuned): was 1.00/0.80 v 0.40
        ("(e)", "Push", "final_success", "supported", equivalent, "yes"),
        # rail's final 1.00 v gail's 0.90 at rail's 10k (was 0.20): still above 0
        ("(e)", "Push", "success at rail's budget", "supported", "supported", "no"),
        ("(f)", "Push", "final_success", "supported", "supported", "no"),
        # PickAndPlace rail/expert has 2 tuned seeds, ddpg-her-bc/poor none: pending
        ("(h)", "Push + PickAndPlace", "final_success", "supported", few, "pending"),
        ("(h)", "Push", "final_success", "supported", equivalent, "yes"),
        ("(h)", "PickAndPlace", "final_success", "supported", few, "pending"),
        ("(h)", "Push + PickAndPlace", "auc", "supported", few, "pending"),
        ("(h)", "Push", "auc", "supported", equivalent, "yes"),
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
        "equivalent; (h) Push final_success: supported -> equivalent; (h) Push auc: "
        "supported -> equivalent.")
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


def test_the_titles_headers_and_notes_say_what_is_compared() -> None:
    from benchmark.report.claims import comparison_rule

    cells_table, claims_table = _tables(tuned_rows=tuned_table())
    assert cells_table.title == "Reference v tuned hyper-parameters: the compared cells"
    assert cells_table.header[:3] == ("method", "task", "demos")
    assert cells_table.notes[1:] == (
        "IQM over seeds [95% stratified-bootstrap interval] (seeds); the difference tuned - "
        "reference resamples both sides' seeds independently, and a positive difference "
        "means the tuned parameters did better. Reference: the reference study (the "
        "provenance's first lines), every method at its reference hyper-parameters.",
        tuned.PARAMETERS_NOTE,
        f"Bootstrap: {REPS} resamples, root seed 0, a generator per cell, metric and side.")
    assert claims_table.title == "Claims against the baselines: reference v tuned"
    assert claims_table.header == (
        "claim", "tasks", "metric", "against", "reference verdict", "tuned verdict",
        "changed?", "reference evidence", "tuned evidence")
    # each rule once, in the order of the claims' metrics: final, at rail's budget, auc
    rules = " ".join(f"On {m}: {comparison_rule(m)}." for m in
                     ("final_success", "success at rail's budget", "auc"))
    assert claims_table.notes == (
        "Both verdicts by the rule of paper/tables/claims.md, one per metric, with X the "
        f"control. {rules} "
        "Each study is judged on its runs of the tuned study's cells (rail and the control "
        "at the levels both are planned at), so a changed verdict is the tuning's, not a "
        "change of cells ((f) at expert and poor, the levels rail is planned at here; "
        "claims.md judges it at every level both ran). (h) is ours: rail against DDPG + HER "
        "+ behaviour cloning with the Q-filter on the same demonstrations. `no runs`: the "
        "study has no finished run in the claim's cells.",
        "changed?: `yes` or `no` compares the verdict words; `pending`: a cell the claim "
        "compares has fewer than 3 finished seeds in one of the studies, so neither verdict "
        "is final.",
        tuned.PARAMETERS_NOTE)


def test_a_side_of_one_seed_prints_no_interval_and_no_seed_count() -> None:
    one = _frame(_runs("tuned", "PickAndPlace", "rail", "expert", [SOLVED]))
    cells_table, _ = _tables(tuned_rows=one)
    row = _rows_by_cell(cells_table)[("PickAndPlace", "rail", "expert")]
    assert row[3:5] == ("1.00 [1.00, 1.00] (3)", "1.00 (1 seed: no CI)")
    assert row[6:8] == ("0.75 [0.75, 0.75] (3)", "0.75 (1 seed: no CI)")
    # The difference would resample the reference's seeds only: no interval either.
    assert row[5] == row[8] == "+0.00 (1 seed on a side: no CI)"


def test_each_interval_draws_from_the_generator_of_its_cell_metric_and_side() -> None:
    # Five spread seeds a side and few resamples, so another generator's interval differs.
    from benchmark.report.metrics import get_metric, make_curve
    from benchmark.report.stats import difference_interval, interval_estimate, keyed_generator
    from benchmark.report.tables import cell_interval, with_interval

    finals = {"reference": [0.1, 0.3, 0.4, 0.7, 0.9], "tuned": [0.2, 0.25, 0.5, 0.6, 0.95]}
    reference = _frame(_runs("reduced", "Push", "rail", "poor",
                             [[0.0, f, f] for f in finals["reference"]]))
    tuned_rows = _frame(_runs("tuned", "Push", "rail", "poor",
                              [[0.0, f, f] for f in finals["tuned"]]))
    seed, reps = 7, 50
    row = tuned.cell_row(("Push", "rail", "poor"), tuned.cells_of(reference),
                         tuned.cells_of(tuned_rows), seed=seed, reps=reps)

    def auc(values: list[float]) -> list[float]:  # 0.75 a for [0, a, a] (budget 10k)
        return [get_metric("auc").function(make_curve([0, 5_000, 10_000], [0.0, f, f],
                                                      10_000)) for f in values]

    assert auc([0.4]) == pytest.approx([0.3])
    scores = {"final_success": finals, "auc": {side: auc(v) for side, v in finals.items()}}
    expected = []
    for metric in tuned.METRICS:
        key = ("tuned-v-reference", "Push", "rail", "poor", metric)
        for side in ("reference", "tuned"):
            interval = interval_estimate([scores[metric][side]], "iqm", reps=reps,
                                         rng=keyed_generator(seed, *key, side))
            expected.append(cell_interval(interval, 5) + " (5)")
        difference = difference_interval([scores[metric]["tuned"]],
                                         [scores[metric]["reference"]], "iqm", reps=reps,
                                         rng=keyed_generator(seed, *key, "difference"))
        expected.append(with_interval(difference, signed=True))
    assert row == ("rail", "Push", "poor", *expected)
    assert len({row[3], row[4]}) == 2  # the sides' draws differ


def test_check_study_names_what_the_table_holds() -> None:
    both = pd.concat([reference_table(), tuned_table()], ignore_index=True)
    with pytest.raises(ValueError, match=r"^where: expected the runs of study 'tuned' "
                                         r"\(ablations/tuned.toml\); the table holds "
                                         r"'reduced', 'tuned'$"):
        tuned.check_study(both, "where")
    with pytest.raises(ValueError, match=r"the table holds no study$"):
        tuned.check_study(tuned_table().iloc[0:0], "where")
    unlabelled = tuned_table()
    unlabelled.loc[unlabelled.index[:2], "study"] = None
    with pytest.raises(ValueError, match=r"^where: 2 row\(s\) have no 'study'"):
        tuned.check_study(unlabelled, "where")
    tuned.check_study(tuned_table(), "where")  # the tuned study's own table passes


def complete_tuned_table() -> pd.DataFrame:
    """tuned_table() completed: PickAndPlace rail/expert's third seed and ddpg-her-bc/poor's
    three (0.60 final, as in the reference)."""
    return pd.concat([tuned_table(), _frame(
        _runs("tuned", "PickAndPlace", "rail", "expert", [SOLVED], first_seed=2)
        + _runs("tuned", "PickAndPlace", "ddpg-her-bc", "poor", [[0.0, 0.4, 0.6]] * 3))],
        ignore_index=True)


def _without_seed(frame: pd.DataFrame, method: str, level: str, seed: int) -> pd.DataFrame:
    """``frame`` less one run of a Push cell."""
    drop = ((frame["task"] == "Push") & (frame["method"] == method)
            & (frame["demo_level"] == level) & (frame["seed"] == seed))
    assert drop.any()
    return frame[~drop].reset_index(drop=True)


def test_with_every_cell_complete_nothing_waits_for_runs() -> None:
    # PickAndPlace then reads as in the reference, and pooled, rail's 1.00 beats
    # ddpg-her-bc's IQM of six 1.00 and six 0.60 (0.80) on constant cells: supported,
    # unchanged. Only the three Push verdicts change.
    cells_table, claims_table = _tables(tuned_rows=complete_tuned_table())
    assert cells_table.notes[0] == (
        "Tuned v reference: 14 of the 14 compared cells have finished tuned runs; of the 9 "
        "claim verdicts judged on both studies, 3 changed, 6 did not; (e) Push "
        "final_success: supported -> equivalent; (h) Push final_success: supported -> "
        "equivalent; (h) Push auc: supported -> equivalent.")
    assert [row[6] for row in claims_table.rows] == [
        "yes", "no", "no", "no", "yes", "no", "no", "yes", "no"]


@pytest.mark.parametrize("side", ["tuned", "reference"])
def test_a_cell_with_two_seeds_on_either_side_leaves_its_claims_pending(side: str) -> None:
    # Every cell has runs; gail at Push/poor has 2 finished seeds on one side. Only (e),
    # the claim that compares that cell, waits: a 2-seed verdict is not final, whichever
    # study lacks the seed (judged anyway, it would read inconclusive and count as changed).
    reference, complete = reference_table(), complete_tuned_table()
    if side == "tuned":
        complete = _without_seed(complete, "gail", "poor", 2)
    else:
        reference = _without_seed(reference, "gail", "poor", 2)
    pairs = tuned.verdict_pairs(tuned.cells_of(reference), tuned.cells_of(complete), seed=0,
                                reps=REPS)
    waiting = [(p.claim.key, p.tasks) for p in pairs if p.changed == tuned.PENDING]
    assert waiting == [("e", "Push")] * 2
    assert all(p.reference is not None and p.tuned is not None for p in pairs)
    assert sum(p.changed == tuned.CHANGED for p in pairs) == 2  # the two (h) Push rows


def test_each_verdict_records_the_scope_it_was_judged_on() -> None:
    pairs = tuned.verdict_pairs(tuned.cells_of(reference_table()),
                                tuned.cells_of(tuned_table()), seed=0, reps=REPS)
    assert [p.tasks for p in pairs if p.claim.key == "h"] == [
        "Push + PickAndPlace", "Push", "PickAndPlace"] * 2
    for pair in pairs:
        assert pair.reference is not None and pair.reference.tasks == pair.tasks
        assert pair.tuned is not None and pair.tuned.tasks == pair.tasks


def test_the_claims_draw_from_the_root_seed_as_claims_md_does() -> None:
    # Spread seeds (gail's finals 0.3 to 0.9 against rail's 0.5 to 1.0) and few resamples,
    # so the evidence's interval depends on the draws: the tuned verdicts of (e) are
    # claims.py's rule on the same cells at the same root seed.
    from benchmark.report.claims import GAIL_CLAIM, comparison_claims

    rows = []
    for level in ("expert", "poor"):
        rows += _runs("tuned", "Push", "rail", level,
                      [[0.0, f, f] for f in (0.5, 0.6, 0.8, 0.9, 1.0)])
        rows += _runs("tuned", "Push", "gail", level,
                      [[0.0, f / 2, f] for f in (0.3, 0.4, 0.6, 0.8, 0.9)])
    cells = tuned.cells_of(_frame(rows))
    reference = tuned.cells_of(reference_table())
    claim = tuned.CLAIMS[0]
    assert claim.key == "e"

    def tuned_e(seed: int) -> list:
        return [p.tuned for p in tuned.verdict_pairs(reference, cells, seed=seed, reps=20)
                if p.claim.key == "e"]

    expected = [dataclasses.replace(result, tasks="Push") for result in comparison_claims(
        "e", GAIL_CLAIM, ("gail",), cells, seed=7, reps=20, metrics=claim.metrics)]
    assert tuned_e(7) == expected
    assert [r.evidence for r in tuned_e(8)] != [r.evidence for r in expected]
    # The claims table draws from the same root seed: its evidence is verdict_pairs' at 7.
    claims_table = tuned.tuned_tables(reference, cells, seed=7, reps=20)[1]
    at_seed = [(p.reference, p.tuned)
               for p in tuned.verdict_pairs(reference, cells, seed=7, reps=20)]
    assert [row[7:9] for row in claims_table.rows] == [
        (tuned._evidence(ref), tuned._evidence(new)) for ref, new in at_seed]


# --- the tuning objective on the evaluation seeds ---------------------------------------------


def _tuned_file(root: Path, method: str, *, window: int, reference: float, best: float,
                trial: int, extra: str = "") -> None:
    path = root / "Push" / f"{method}.toml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(
        f'schema_version = 1\n\n[params]\n\n[tuning]\nmethod = "{method}"\ntask = "Push"\n'
        f'demo_levels = ["expert", "poor"]\nbudget_env_steps = {window}\n'
        f"reference_value = {reference}\nreference_state = \"complete\"\n"
        f"best_value = {best}\nbest_trial = {trial}\n{extra}")


def test_the_objective_table_puts_the_tuning_seed_beside_the_evaluation_seeds(
        tmp_path) -> None:
    # rail's window 5k of the 10k budget: auc over [0, 5k] of [0, a] is a / 2. Reference:
    # expert 1.0 -> 0.5, poor 0.6 -> 0.3; the mean of the level means (0.5 + 0.3) / 2 =
    # 0.40. Tuned: 0.5 at both. gail's window 10k of 20k: reference 0.2 -> 0.10, tuned
    # 0.9 -> 0.45. bc has no tuned file.
    _tuned_file(tmp_path, "rail", window=5_000, reference=0.4, best=0.45, trial=3)
    _tuned_file(tmp_path, "gail", window=10_000, reference=0.2, best=0.1825, trial=7)
    objectives = tuned.tuning_objectives(tmp_path, ("rail", "gail", "bc"))
    assert objectives["bc"] is None
    assert objectives["rail"] == tuned.TuningObjective("rail", 5_000, ("expert", "poor"),
                                                       0.4, "complete", 0.45, 3)
    reference, tuned_rows = tuned.cells_of(reference_table()), tuned.cells_of(tuned_table())
    tables = tuned.tuned_tables(reference, tuned_rows, seed=0, reps=REPS,
                                objectives=objectives)
    assert len(tables) == 3 and len(_tables(tuned_rows=tuned_table())) == 2
    table = tables[2]
    assert table.header == (
        "method", "window (trial budget)", "tuning: reference", "tuning: best",
        "tuning: best - reference", "evaluation seeds: reference", "evaluation seeds: tuned",
        "evaluation seeds: tuned - reference")
    assert table.rows == (
        ("rail", "5k", "0.400", "0.450 (trial 3)", "+0.050", "0.40 [0.40, 0.40] (6)",
         "0.50 [0.50, 0.50] (6)", "+0.10 [+0.10, +0.10]"),
        ("gail", "10k", "0.200", "0.182 (trial 7)", "-0.018", "0.10 [0.10, 0.10] (6)",
         "0.45 [0.45, 0.45] (6)", "+0.35 [+0.35, +0.35]"),
        ("bc", "not tuned", "-", "-", "-", "no runs", "no runs", "no runs"))
    assert "gail's trials saw only the first quarter of the budget (bc's trial is its whole " \
        "training)" in table.notes[1]
    # the evaluation side averages runs as the tuning did: the mean, not the IQM. Reference
    # rail at expert 1.0, 1.0, 0.0 (auc_to_5k 0.5, 0.5, 0): the mean 1/3, the IQM 0.5
    mixed = tuned.cells_of(_frame(
        _runs("reduced", "Push", "rail", "expert", [SOLVED, SOLVED, [0.0, 0.0, 0.0]])
        + _runs("reduced", "Push", "rail", "poor", [SOLVED] * 3)))
    row = tuned.objective_row("rail", objectives["rail"], mixed, {}, seed=0, reps=REPS)
    assert row[5].startswith("0.42 [")  # (0.5 + 0.5 + 0 + 3 * 0.5) / 6 = 0.4167
    # a side without the tuning's levels prints no runs, the other side still prints
    alone = tuned.objective_row("rail", objectives["rail"], reference, {}, seed=0, reps=REPS)
    assert alone[5:] == ("0.40 [0.40, 0.40] (6)", "no runs", "no runs")
    # a level with one seed has no spread to resample: no interval, on the difference too
    one_each = tuned.cells_of(_frame(
        _runs("tuned", "Push", "rail", "expert", [SOLVED])
        + _runs("tuned", "Push", "rail", "poor", [SOLVED] * 3)))
    sparse = tuned.objective_row("rail", objectives["rail"], reference, one_each, seed=0,
                                 reps=REPS)
    assert sparse[6:] == ("0.50 (a level with 1 seed: no CI) (4)",
                          "+0.10 (1 seed on a side: no CI)")
    # each level weighs as one tuning run, whatever its seed count: expert 1 seed at 0.5,
    # poor 3 seeds at 0: the mean of the level means 0.25 (pooling the runs: 0.125), and
    # 0.25 - 0.40 = -0.15 against the reference
    uneven = tuned.cells_of(_frame(
        _runs("tuned", "Push", "rail", "expert", [SOLVED])
        + _runs("tuned", "Push", "rail", "poor", [[0.0, 0.0, 0.0]] * 3)))
    weighed = tuned.objective_row("rail", objectives["rail"], reference, uneven, seed=0,
                                  reps=REPS)
    assert weighed[6:] == ("0.25 (a level with 1 seed: no CI) (4)",
                           "-0.15 (1 seed on a side: no CI)")


def test_each_objective_interval_draws_from_the_generator_of_its_method_and_side(
        tmp_path) -> None:
    # The same five spread seeds per level on both sides: only the generators tell the
    # sides' intervals apart, so one generator for both would print the same interval twice.
    from benchmark.report.stats import difference_interval, interval_estimate, keyed_generator
    from benchmark.report.tables import cell_interval, difference_text

    _tuned_file(tmp_path, "rail", window=5_000, reference=0.4, best=0.45, trial=3)
    objective = tuned.tuning_objectives(tmp_path, ("rail",))["rail"]
    finals = {"expert": [0.1, 0.3, 0.4, 0.7, 0.9], "poor": [0.0, 0.2, 0.5, 0.6, 1.0]}
    sides = {study: tuned.cells_of(_frame(
        [row for level, values in finals.items()
         for row in _runs(study, "Push", "rail", level, [[0.0, f, f] for f in values])]))
        for study in ("reduced", "tuned")}
    seed, reps = 7, 50
    row = tuned.objective_row("rail", objective, sides["reduced"], sides["tuned"], seed=seed,
                              reps=reps)
    # auc over [0, 5k] of [0, a] is a / 2, per level, stratified by level
    values = [[f / 2 for f in finals[level]] for level in ("expert", "poor")]
    expected = [cell_interval(interval_estimate(values, "mean", reps=reps, rng=keyed_generator(
        seed, "tuning-objective", "rail", side)), 10) + " (10)" for side in ("reference", "tuned")]
    difference = difference_interval(values, values, "mean", reps=reps, rng=keyed_generator(
        seed, "tuning-objective", "rail", "difference"))
    assert row[5:] == (*expected, difference_text(difference, 5, 5))
    assert row[5] != row[6]  # the sides' draws differ


@pytest.mark.parametrize(("old", "new", "message"), [
    ("best_trial = 3", 'best_trial = "three"',
     r"field 'tuning\.best_trial': expected int; got 'three'"),
    ("best_value = 0.45\n", "",
     r"field 'tuning\.best_value': expected int or float; got None"),
    ('task = "Push"', 'task = "Reach"', r"field 'tuning\.task': the file is for 'Reach'"),
    ('task = "Push"', 'task = "Reach"\napplied_to_task = "Push"',
     r"field 'tuning\.task': the objective table compares tunings on 'Push'; got 'Reach'"),
    ("budget_env_steps = 5000", "budget_env_steps = 12500",
     r"field 'tuning\.budget_env_steps': expected a whole number of thousands >= 0; got "
     r"12500"),
    ('demo_levels = ["expert", "poor"]', "demo_levels = []",
     r"field 'tuning\.demo_levels': expected a non-empty list of level names; got \[\]"),
    ('reference_state = "complete"\n', "",
     r"field 'tuning\.reference_state': expected the reference trial's state beside its "
     r"reference_value; got None"),
])
def test_a_tuned_file_with_a_bad_record_is_refused_by_file_and_field(
        tmp_path, old, new, message) -> None:
    _tuned_file(tmp_path, "rail", window=5_000, reference=0.4, best=0.45, trial=3)
    path = tmp_path / "Push" / "rail.toml"
    assert old in path.read_text()
    path.write_text(path.read_text().replace(old, new))
    with pytest.raises(ValueError, match=r"rail\.toml: " + message):
        tuned.tuning_objectives(tmp_path, ("rail",))


def test_a_reference_that_did_not_complete_is_not_subtracted(tmp_path) -> None:
    _tuned_file(tmp_path, "rail", window=5_000, reference=0.1, best=0.45, trial=3)
    path = tmp_path / "Push" / "rail.toml"
    path.write_text(path.read_text().replace('"complete"', '"pruned"'))
    row = tuned.objective_row("rail", tuned.tuning_objectives(tmp_path, ("rail",))["rail"],
                              {}, {}, seed=0, reps=REPS)
    assert row[2:5] == ("0.100 (pruned: a partial curve)", "0.450 (trial 3)", "-")
    path.write_text(path.read_text().replace("reference_value = 0.1\n", "").replace(
        'reference_state = "pruned"\n', ""))
    row = tuned.objective_row("rail", tuned.tuning_objectives(tmp_path, ("rail",))["rail"],
                              {}, {}, seed=0, reps=REPS)
    assert row[2:5] == ("no reference trial", "0.450 (trial 3)", "-")


def test_the_committed_tuned_files_give_every_method_its_objective() -> None:
    from benchmark.tune.protocol import load_protocol

    protocol = load_protocol()
    objectives = tuned.tuning_objectives()
    assert tuple(objectives) == tuned.TUNED_METHODS == protocol.methods
    for method, objective in objectives.items():
        assert objective is not None, method
        assert objective.window_env_steps == protocol.budgets[method].budget_env_steps
        assert objective.levels == protocol.demo_levels


def test_the_committed_tuned_files_are_found_from_any_working_directory(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """`railbench paper` run outside the checkout's root must not report every method as not
    tuned: the default root is the project's ablations/tuned, not a path under the cwd."""
    from_root = tuned.tuning_objectives()
    monkeypatch.chdir(tmp_path)
    elsewhere = tuned.tuning_objectives()
    assert all(objective is not None for objective in elsewhere.values())
    assert elsewhere == from_root

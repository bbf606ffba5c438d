"""The cross-check table (benchmark/report/crosscheck.py) on hand-made results tables."""

from __future__ import annotations

import dataclasses

import pandas as pd
import pytest

from benchmark.report import crosscheck
from benchmark.report.stats import Interval
from benchmark.report.tables import to_markdown

REPS = 1000
BUDGET = 10


def _runs(study: str, task: str, method: str, level: str,
          curves: list[list[float]], state: str = "done") -> list[dict]:
    """Rows of one run per curve (success at env steps 0, 5, 10; budget 10), seeds 0..."""
    return [{"study": study, "task": task, "method": method, "demo_level": level,
             "seed": seed, "env_steps": step, "success_rate": value, "run_state": state,
             "budget_env_steps": BUDGET, "run_id": f"{task}-{method}-{level}-{seed}-{state}"}
            for seed, curve in enumerate(curves) for step, value in zip((0, 5, 10), curve,
                                                                        strict=True)]


def _tables() -> tuple[pd.DataFrame, pd.DataFrame]:
    solved = [[0.0, 1.0, 1.0]] * 3  # auc = (5 * 0.5 + 5 * 1) / 10 = 0.75, final 1
    ours = [
        *_runs("reduced", "Push", "rail", "expert", solved),
        *_runs("reduced", "Push", "rail", "poor", solved),
        # finals 0.2, 0.5, 0.8: the IQM of 3 is their mean, 0.5
        *_runs("reduced", "Push", "rail-no-disc", "poor",
               [[0.0, 0.2, 0.2], [0.0, 0.5, 0.5], [0.0, 0.8, 0.8]]),
        *_runs("reduced", "Push", "ddpg-her-bc", "expert", solved),
        # a Fetch-named cell in the reduced table is not ours: ignored
        *_runs("reduced", "FetchPush-v4", "rail", "expert", [[0.0, 0.0, 0.0]] * 3),
        *_runs("reduced", "PickAndPlace", "ddpg-her-bc", "expert", [[0.0, 1.0, 1.0]]),
    ]
    fetch = [
        *_runs("fetch-crosscheck", "FetchPush-v4", "rail", "expert", solved),
        # an unfinished run of the cell does not count
        *_runs("fetch-crosscheck", "FetchPush-v4", "rail", "expert", [[0.0, 0.0, 0.0]],
               state="running"),
        # finals 0.5, auc (0 + 5 * 0.25) / 10 = 0.125: both differences 0.5 and 0.625
        *_runs("fetch-crosscheck", "FetchPush-v4", "rail", "poor", [[0.0, 0.0, 0.5]] * 3),
        *_runs("fetch-crosscheck", "FetchPush-v4", "rail-no-disc", "poor",
               [[0.0, 0.4, 0.4], [0.0, 0.5, 0.5], [0.0, 0.6, 0.6]]),
        # no FetchPush ddpg-her-bc runs; FetchPickAndPlace rail poor only here
        *_runs("fetch-crosscheck", "FetchPickAndPlace-v4", "rail", "poor", solved),
        *_runs("fetch-crosscheck", "FetchPickAndPlace-v4", "ddpg-her-bc", "expert",
               [[0.0, 1.0, 1.0]]),
    ]
    return pd.DataFrame(ours), pd.DataFrame(fetch)


def test_the_verdict_rule_on_hand_made_intervals() -> None:
    within = Interval(0.0, -0.10, 0.10)
    assert crosscheck.verdict([within, Interval(0.0, -0.05, 0.02)]) == "transfers"
    assert crosscheck.verdict([within, Interval(0.1, 0.05, 0.11)]) == "inconclusive"
    assert crosscheck.verdict([within, Interval(0.2, 0.11, 0.30)]) == "differs"
    assert crosscheck.verdict([Interval(-0.2, -0.30, -0.11), within]) == "differs"
    # outside on one metric, straddling on the other: differs on either is enough
    assert crosscheck.verdict([Interval(0.0, -0.3, 0.3), Interval(0.2, 0.15, 0.25)]) == \
        "differs"
    assert crosscheck.verdict([Interval(0.0, -0.3, 0.3), within]) == "inconclusive"


def test_an_inconclusive_cell_names_the_interval_ends_past_the_margin() -> None:
    within = Interval(0.0, -0.05, 0.05)
    assert crosscheck.margin_crossings([within, within]) == []
    assert crosscheck.margin_crossings([Interval(-0.04, -0.11, 0.02), within]) == \
        ["final_success to -0.11"]
    assert crosscheck.margin_crossings([Interval(0.0, -0.3, 0.3), Interval(0.1, 0.1, 0.13)]) \
        == ["final_success to -0.30 and +0.30", "auc to +0.13"]  # 0.10 itself is within
    # an end just past the margin gets a third decimal rather than print as the margin;
    # others print as the table does
    assert crosscheck.margin_crossings([Interval(0.0, -0.1033, 0.1033), within]) == \
        ["final_success to -0.103 and +0.103"]
    assert crosscheck.margin_crossings([Interval(0.0, -0.1133, 0.0), within]) == \
        ["final_success to -0.11"]


def test_the_table_notes_what_keeps_each_inconclusive_cell_from_a_verdict() -> None:
    ours, fetch = _tables()
    table = crosscheck.crosscheck_table(ours, fetch, seed=0, reps=REPS)
    inconclusive = [row for row in table.rows if row[-1] == "inconclusive"]
    note = [n for n in table.notes if n.startswith("Inconclusive, the interval ends past")]
    assert len(note) == (1 if inconclusive else 0)
    for row in inconclusive:
        assert f"{row[0].split(' v ')[0]} {row[1]} {row[2]} (" in note[0]


def test_the_table_pairs_each_cell_with_ours_and_judges_it() -> None:
    ours, fetch = _tables()
    table = crosscheck.crosscheck_table(ours, fetch, seed=0, reps=REPS)
    assert len(table.header) == 10 and len(table.rows) == len(crosscheck.CELLS)
    rows = {(row[0], row[1], row[2]): row for row in table.rows}
    same = rows[("Push v FetchPush-v4", "rail", "expert")]
    assert same[3:] == ("1.00 [1.00, 1.00] (3)", "1.00 [1.00, 1.00] (3)",
                        "+0.00 [+0.00, +0.00]", "0.75 [0.75, 0.75] (3)",
                        "0.75 [0.75, 0.75] (3)", "+0.00 [+0.00, +0.00]", "transfers")
    poor = rows[("Push v FetchPush-v4", "rail", "poor")]
    assert poor[3:] == ("1.00 [1.00, 1.00] (3)", "0.50 [0.50, 0.50] (3)",
                        "+0.50 [+0.50, +0.50]", "0.75 [0.75, 0.75] (3)",
                        "0.12 [0.12, 0.12] (3)", "+0.62 [+0.62, +0.62]", "differs")
    spread = rows[("Push v FetchPush-v4", "rail-no-disc", "poor")]
    assert spread[3].startswith("0.50 [") and spread[4].startswith("0.50 [")
    assert spread[5].startswith("+0.00 [") and spread[-1] == "inconclusive"
    missing_fetch = rows[("Push v FetchPush-v4", "ddpg-her-bc", "expert")]
    assert missing_fetch[4] == missing_fetch[5] == "no runs" and missing_fetch[-1] == "no runs"
    assert missing_fetch[3] == "1.00 [1.00, 1.00] (3)"
    missing_ours = rows[("PickAndPlace v FetchPickAndPlace-v4", "rail", "poor")]
    assert missing_ours[3] == "no runs" and missing_ours[-1] == "no runs"
    one_seed = rows[("PickAndPlace v FetchPickAndPlace-v4", "ddpg-her-bc", "expert")]
    assert one_seed[3] == "1.00 (1 seed: no CI)" and one_seed[-1] == "too few seeds"
    text = to_markdown(table)
    assert "| Push v FetchPush-v4 | rail | poor |" in text and "+-0.10" in text


def test_the_table_is_reproducible_and_each_cell_its_own_draw() -> None:
    ours, fetch = _tables()
    table = crosscheck.crosscheck_table(ours, fetch, seed=3, reps=REPS)
    assert crosscheck.crosscheck_table(ours, fetch, seed=3, reps=REPS) == table
    # Without the other cells' runs, the rail-no-disc cell draws the same intervals.
    keep = ours["method"] == "rail-no-disc"
    alone = crosscheck.crosscheck_table(ours[keep], fetch[fetch["method"] == "rail-no-disc"],
                                        seed=3, reps=REPS)
    row = next(r for r in table.rows if r[1] == "rail-no-disc")
    assert next(r for r in alone.rows if r[1] == "rail-no-disc") == row
    assert crosscheck.crosscheck_table(ours, fetch, seed=4, reps=REPS) != table


def test_a_table_without_the_columns_is_refused() -> None:
    ours, fetch = _tables()
    with pytest.raises(ValueError, match="missing column"):
        crosscheck.crosscheck_table(ours.drop(columns=["run_state"]), fetch, seed=0, reps=10)


def test_the_summary_sentence_counts_each_verdict() -> None:
    sentence = crosscheck.summary_sentence(
        ["transfers", "differs", "differs", "inconclusive", "no runs", "too few seeds"])
    assert sentence.startswith(crosscheck.SUMMARY_START)
    assert "of the 6 cells" in sentence
    assert "1 transfer" in sentence and "2 differ," in sentence
    assert "1 inconclusive" in sentence and "2 not judged yet" in sentence
    assert "not judged" not in crosscheck.summary_sentence(["transfers", "differs"])


def test_the_table_opens_its_notes_with_the_summary() -> None:
    ours, fetch = _tables()
    table = crosscheck.crosscheck_table(ours, fetch, seed=0, reps=REPS)
    verdicts = [row[-1] for row in table.rows]
    assert table.notes[0] == crosscheck.summary_sentence(verdicts)


def test_paper_writes_the_crosscheck_table_and_the_readme_sentence(tmp_path) -> None:
    from benchmark.report.paper import block_markers, prepare, splice_readme, write_paper

    ours, fetch = _tables()
    ours["git_commit"], ours["git_dirty"] = "0123456", False
    inputs = prepare(ours, source="ours", study="reduced")
    # No Fetch record: every cell is printed and none is judged.
    write_paper(inputs, tmp_path / "none", reps=200, figures=False)
    text = (tmp_path / "none" / "tables" / "crosscheck.md").read_text()
    assert "no cross-check record yet" in text
    assert "0 transfer" in text and "6 not judged yet" in text
    with_fetch = dataclasses.replace(inputs, crosscheck=fetch, crosscheck_source="`fetch`")
    write_paper(with_fetch, tmp_path / "fetch", reps=REPS, figures=False)
    tables = tmp_path / "fetch" / "tables"
    text = (tables / "crosscheck.md").read_text()
    assert "Fetch side: `fetch`, 13 finished runs of 14 in the table." in text
    begin, end = block_markers("crosscheck")
    readme = tmp_path / "README.md"
    readme.write_text(f"top\n{begin}\nold\n{end}\n")
    splice_readme(readme, tables)
    block = readme.read_text().split(begin)[1].split(end)[0]
    table = crosscheck.crosscheck_table(ours, fetch, seed=0, reps=REPS)
    assert crosscheck.summary_sentence([row[-1] for row in table.rows]) in block
    assert "crosscheck.md" in block and "old" not in block


def test_an_interval_exactly_at_the_margin_gets_one_verdict_whatever_the_rounding() -> None:
    # Every pair's final-success difference is exactly 0.10 (or -0.10) at every resample, an
    # interval touching the band, so within it: "transfers", as verdict() rules for exact
    # ends. The auc differences are 0.10 / 2 * 0.75 = 0.075, well inside.
    verdicts = {}
    for ours_final, fetch_final in ((0.3, 0.2), (0.4, 0.3), (0.5, 0.4), (0.3, 0.4)):
        ours = pd.DataFrame(_runs("reduced", "Push", "rail", "expert",
                                  [[0.0, ours_final, ours_final]] * 3))
        fetch = pd.DataFrame(_runs("fetch-crosscheck", "FetchPush-v4", "rail", "expert",
                                   [[0.0, fetch_final, fetch_final]] * 3))
        row = crosscheck.crosscheck_table(ours, fetch, seed=0, reps=200).rows[0]
        assert row[5] in ("+0.10 [+0.10, +0.10]", "-0.10 [-0.10, -0.10]")
        verdicts[(ours_final, fetch_final)] = row[-1]
    assert set(verdicts.values()) == {"transfers"}, verdicts


def test_the_verdict_needs_one_interval_per_metric() -> None:
    inside = Interval(0.0, -0.05, 0.05)
    for differences in ([], [inside], [inside] * 3):
        with pytest.raises(ValueError, match="needs one interval per metric"):
            crosscheck.verdict(differences)
    assert crosscheck.verdict([inside, inside]) == "transfers"


def test_a_side_of_several_studies_is_refused() -> None:
    ours = pd.DataFrame(_runs("reduced", "Push", "rail", "expert", [[0.0, 0.5, 0.5]] * 3)
                        + _runs("paper", "Push", "rail", "expert", [[0.0, 0.5, 0.5]] * 3))
    with pytest.raises(ValueError, match=r"several studies \(paper, reduced\)"):
        crosscheck.crosscheck_table(ours, ours.iloc[0:0], seed=0, reps=10)


def test_the_header_title_and_notes_say_what_is_compared() -> None:
    ours, fetch = _tables()
    table = crosscheck.crosscheck_table(ours, fetch, seed=0, reps=REPS)
    assert table.title == "Cross-check: our tasks v Gymnasium-Robotics Fetch"
    assert table.header == (
        "cell (ours v Fetch)", "method", "demos",
        "final_success ours", "final_success Fetch", "final_success ours - Fetch",
        "auc ours", "auc Fetch", "auc ours - Fetch", "verdict")
    assert table.notes[1:4] == (
        "IQM over seeds [95% stratified-bootstrap interval] (seeds); the difference's "
        "interval resamples both sides' seeds independently. Ours: the reduced study; Fetch: "
        "the cross-check study, the same protocol, budgets, demonstrations' levels and method "
        "configs on Gymnasium-Robotics FetchPush-v4 / FetchPickAndPlace-v4.",
        crosscheck.RULE_NOTE,
        f"A verdict needs at least 3 finished seeds on each side; bootstrap: {REPS} "
        "resamples, root seed 0.")


def test_an_empty_side_prints_no_runs_and_names_no_study() -> None:
    ours, fetch = _tables()
    table = crosscheck.crosscheck_table(ours.iloc[0:0], fetch, seed=0, reps=10)
    assert all(row[3] == row[6] == "no runs" and row[-1] == "no runs" for row in table.rows)
    assert "Ours: the given results table; Fetch:" in table.notes[1]


def test_a_table_without_the_study_column_gets_the_missing_column_error() -> None:
    ours, fetch = _tables()
    with pytest.raises(ValueError, match=r"missing column\(s\) study"):
        crosscheck.crosscheck_table(ours.drop(columns=["study"]), fetch, seed=0, reps=10)


def test_the_several_studies_error_says_how_to_choose_one() -> None:
    ours = pd.DataFrame(_runs("a", "Push", "rail", "expert", [[0.0, 0.5, 0.5]])
                        + _runs("b", "Push", "rail", "expert", [[0.0, 0.5, 0.5]]))
    with pytest.raises(ValueError, match=r"\(a, b\); give one \(railbench paper --study "
                                         r"NAME\)$"):
        crosscheck.crosscheck_table(ours, ours.iloc[0:0], seed=0, reps=10)


def test_the_verdict_error_names_the_metrics() -> None:
    with pytest.raises(ValueError, match=r"one interval per metric \(final_success, auc\); "
                                         r"got 1$"):
        crosscheck.verdict([Interval(0.0, -0.05, 0.05)])


def test_a_cell_without_a_counterpart_task_is_refused(monkeypatch) -> None:
    ours, fetch = _tables()
    # Push is one of our tasks: its registration names no counterpart
    monkeypatch.setattr(crosscheck, "CELLS", (("Push", "rail", "expert"),))
    with pytest.raises(ValueError, match=r"^Push: its registration names no counterpart task$"):
        crosscheck.crosscheck_table(ours, fetch, seed=0, reps=10)


def test_a_side_of_two_seeds_prints_its_seed_count() -> None:
    ours = pd.DataFrame(_runs("reduced", "Push", "rail", "expert", [[0.0, 1.0, 1.0]] * 2))
    fetch = pd.DataFrame(_runs("fetch-crosscheck", "FetchPush-v4", "rail", "expert",
                               [[0.0, 1.0, 1.0]] * 2))
    row = crosscheck.crosscheck_table(ours, fetch, seed=0, reps=10).rows[0]
    assert row[3:5] == ("1.00 [1.00, 1.00] (2)", "1.00 [1.00, 1.00] (2)")
    assert row[-1] == "too few seeds"


def test_a_difference_with_one_seed_on_a_side_prints_no_interval() -> None:
    # Ours: finals 0.2, 0.5, 0.8 (IQM of three: their mean, 0.5); Fetch: one seed at 0.9.
    # The resamples would hold Fetch's seed fixed, so the interval would show ours' spread
    # alone: the point difference is printed, and no interval.
    ours = pd.DataFrame(_runs("reduced", "Push", "rail", "expert",
                              [[0.0, f, f] for f in (0.2, 0.5, 0.8)]))
    fetch = pd.DataFrame(_runs("fetch-crosscheck", "FetchPush-v4", "rail", "expert",
                               [[0.0, 0.9, 0.9]]))
    row = crosscheck.crosscheck_table(ours, fetch, seed=0, reps=10).rows[0]
    assert row[4] == "0.90 (1 seed: no CI)"
    assert row[5] == "-0.40 (1 seed on a side: no CI)"
    assert row[8].endswith(" (1 seed on a side: no CI)")
    assert row[-1] == "too few seeds"


def test_cell_scores_are_one_per_run_in_seed_order() -> None:
    # seeds recorded 2, 0, 1 with finals 0.8, 0.2, 0.5 (auc 0.75 of each): seed order is
    # 0.2, 0.5, 0.8
    rows = []
    for seed, final in ((2, 0.8), (0, 0.2), (1, 0.5)):
        rows += [{**row, "seed": seed, "run_id": f"run-{seed}"}
                 for row in _runs("x", "Push", "rail", "poor", [[0.0, final, final]])]
    scores = crosscheck.cell_scores(pd.DataFrame(rows), "Push", "rail", "poor")
    assert scores["final_success"].tolist() == pytest.approx([0.2, 0.5, 0.8])
    assert scores["auc"].tolist() == pytest.approx([0.15, 0.375, 0.6])
    # Two finished runs of one seed (a rerun kept beside the first) are two runs...
    twice = pd.DataFrame(_runs("x", "Push", "rail", "poor", [[0.0, 0.2, 0.2]])
                         + [{**row, "run_id": "rerun"}
                            for row in _runs("x", "Push", "rail", "poor", [[0.0, 0.6, 0.6]])])
    assert crosscheck.cell_scores(twice, "Push", "rail", "poor")["final_success"].tolist() \
        == pytest.approx([0.2, 0.6])
    # ...and a table without run ids is grouped by seed alone.
    by_seed = pd.DataFrame(rows).drop(columns=["run_id"])
    assert crosscheck.cell_scores(by_seed, "Push", "rail", "poor")["final_success"].tolist() \
        == pytest.approx([0.2, 0.5, 0.8])
    empty = crosscheck.cell_scores(by_seed, "Push", "rail", "expert")
    assert empty["final_success"].shape == (0,) and empty["auc"].dtype == float


def test_each_interval_draws_from_the_generator_of_its_cell_metric_and_side() -> None:
    # Five spread seeds a side and few resamples, so another generator's interval differs.
    from benchmark.report.metrics import get_metric, make_curve
    from benchmark.report.stats import difference_interval, interval_estimate, keyed_generator
    from benchmark.report.tables import cell_interval, with_interval

    ours_finals, fetch_finals = [0.1, 0.3, 0.4, 0.7, 0.9], [0.2, 0.25, 0.5, 0.6, 0.95]
    ours = pd.DataFrame(_runs("reduced", "Push", "rail", "poor",
                              [[0.0, f, f] for f in ours_finals]))
    fetch = pd.DataFrame(_runs("fetch-crosscheck", "FetchPush-v4", "rail", "poor",
                               [[0.0, f, f] for f in fetch_finals]))
    seed, reps = 7, 50
    row = next(r for r in crosscheck.crosscheck_table(ours, fetch, seed=seed, reps=reps).rows
               if r[1:3] == ("rail", "poor"))
    # auc of [0, a, a] at steps 0, 5, 10 (budget 10) is 0.75 a, as metrics.auc computes it
    def auc(finals: list[float]) -> list[float]:
        return [get_metric("auc").function(make_curve([0, 5, 10], [0.0, f, f], BUDGET))
                for f in finals]

    assert auc([0.4]) == pytest.approx([0.3])
    scores = {"final_success": {"ours": ours_finals, "Fetch": fetch_finals},
              "auc": {"ours": auc(ours_finals), "Fetch": auc(fetch_finals)}}
    expected = []
    for metric in crosscheck.METRICS:
        key = ("FetchPush-v4", "rail", "poor", metric)
        for side in ("ours", "Fetch"):
            interval = interval_estimate([scores[metric][side]], "iqm", reps=reps,
                                         rng=keyed_generator(seed, *key, side))
            expected.append(cell_interval(interval, 5) + " (5)")
        difference = difference_interval([scores[metric]["ours"]], [scores[metric]["Fetch"]],
                                         "iqm", reps=reps,
                                         rng=keyed_generator(seed, *key, "difference"))
        expected.append(with_interval(difference, signed=True))
    assert row[3:9] == tuple(expected)
    # the draws differ between the sides, the metrics and the root seeds
    assert len({row[3], row[4]}) == 2
    assert crosscheck.crosscheck_table(ours, fetch, seed=seed + 1, reps=reps).rows[1][3:9] \
        != row[3:9]


def test_the_summary_sentence_word_for_word() -> None:
    assert crosscheck.summary_sentence(["transfers", "differs"]) == (
        "Cross-check result: of the 2 cells run on Gymnasium-Robotics Fetch, 1 transfer "
        "(both metrics' differences within +-0.10), 1 differ, 0 inconclusive.")
    assert crosscheck.summary_sentence(["inconclusive", "no runs"]) == (
        "Cross-check result: of the 2 cells run on Gymnasium-Robotics Fetch, 0 transfer "
        "(both metrics' differences within +-0.10), 0 differ, 1 inconclusive; 1 not judged "
        "yet (fewer than 3 finished seeds on a side).")

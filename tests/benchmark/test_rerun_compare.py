"""`railbench compare`: a retrained study beside the record, per cell, with intervals; numbers
checked by hand on runs whose curves are written here."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from benchmark import cli
from benchmark.report import rerun


def _run(root: Path, seed: int, successes: list[float], *, method: str = "rail",
         level: str | None = "poor", cpu: str = "CPU A", copied: bool = False,
         origin: Path | None = None) -> None:
    """A finished run directory: evaluations every 100 env steps, budget at the last."""
    directory = root / "runs" / f"Push-{method}-{level}-s{seed}"
    directory.mkdir(parents=True)
    spec = {"method": method, "task": "Push", "seed": seed, "demo_level": level,
            "budget_env_steps": 100 * (len(successes) - 1), "eval_episodes": 20}
    provenance = {"git": {"commit": "0" * 40, "dirty": False}, "host": {"cpu": cpu}}
    record = {"spec": spec, "method_config": {}, "provenance": provenance,
              "schema_version": 3}
    if copied:
        record["copied_from"] = str(origin or "results/studies/x") + "/runs/" + directory.name
    (directory / "run.json").write_text(json.dumps(record))
    rows = [{"env_steps": 100 * i, "success_rate": s, "mean_return": -1.0,
             "mean_final_distance": 0.1, "wall_s": float(i), "episodes": 20}
            for i, s in enumerate(successes)]
    (directory / "curve.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (directory / "status.json").write_text(json.dumps({"state": "done"}))


def test_cells_side_by_side_with_intervals_and_seed_pairs(tmp_path: Path) -> None:
    record, mine = tmp_path / "record", tmp_path / "rerun"
    for seed, final in enumerate((0.1, 0.1, 0.1)):
        _run(record, seed, [0.0, 0.5, final])
        _run(mine, seed, [0.0, 0.5, 0.9], cpu="CPU B")  # every seed higher, by 0.8
    for seed in range(3):  # another cell: the same curves, so identical seed by seed
        _run(record, seed, [0.0, 0.2, 0.4], method="ddpg-her", level=None)
        _run(mine, seed, [0.0, 0.2, 0.4], method="ddpg-her", level=None, cpu="CPU B")
    _run(mine, 5, [0.0, 0.0, 1.0], method="bc", level="expert", copied=True)  # a copy: out
    path, comparisons = rerun.write_comparison(mine, record, tmp_path / "c.md", reps=2000)
    by_cell = {c.key: c for c in comparisons}
    assert sorted(by_cell) == [("Push", "ddpg-her", "none"), ("Push", "rail", "poor")]
    rail = by_cell[("Push", "rail", "poor")]
    final, auc = rail.metrics
    # Final success: 0.9 v 0.1 on every seed, so every resample: +0.80 exactly.
    assert (final.rerun.point, final.record.point) == (pytest.approx(0.9), pytest.approx(0.1))
    assert final.difference.low == pytest.approx(0.8) == final.difference.high
    assert final.verdict == "differs"
    # AUC by the trapezoid over [0, 200]: (0 + 0.5)/2/2 + (0.5 + f)/2/2 = 0.25 + f/4.
    assert auc.rerun.point == pytest.approx(0.25 + 0.9 / 4)
    assert auc.record.point == pytest.approx(0.25 + 0.1 / 4)
    assert auc.difference.point == pytest.approx(0.2) and auc.verdict == "differs"
    assert [(p.seed, p.identical) for p in rail.pairs] == [(0, False), (1, False), (2, False)]
    assert rail.cpus == ("CPU B", "CPU A")
    same = by_cell[("Push", "ddpg-her", "none")]
    assert all(m.verdict == "consistent" and m.difference.point == 0.0 for m in same.metrics)
    assert [p.identical for p in same.pairs] == [True, True, True]
    text = path.read_text()
    assert "1 runs copied from another study left out" in text
    assert "| Push | rail | poor | 0,1,2; 0,1,2 | 0.90 [0.90, 0.90] | 0.10 [0.10, 0.10] | " \
           "+0.80 [+0.80, +0.80] | differs |" in text


def test_a_spread_that_holds_zero_is_consistent_and_one_seed_gets_no_verdict(
        tmp_path: Path) -> None:
    record, mine = tmp_path / "record", tmp_path / "rerun"
    for seed in range(3):
        _run(record, seed, [0.0, 0.5, 0.5])
    for seed, final in enumerate((0.1, 0.5, 0.9)):  # symmetric about the record's 0.5
        _run(mine, seed, [0.0, 0.5, final])
    (cell,) = rerun.compare_studies(rerun.read_runs(mine), rerun.read_runs(record), reps=2000)
    final = cell.metrics[0]
    assert final.difference.point == pytest.approx(0.0)
    assert final.difference.low < 0.0 < final.difference.high
    assert final.verdict == "consistent"
    single = tmp_path / "single"
    _run(single, 0, [0.0, 0.5, 0.9])
    (one,) = rerun.compare_studies(rerun.read_runs(single), rerun.read_runs(record), reps=2000)
    assert one.metrics[0].verdict == "no verdict (< 2 seeds on a side)"
    # Its difference's resamples would hold the single seed fixed: no interval printed.
    path, _ = rerun.write_comparison(single, record, tmp_path / "one.md", reps=2000)
    assert ("| Push | rail | poor | 0; 0,1,2 | 0.90 (1 seed: no CI) | 0.50 [0.50, 0.50] | "
            "+0.40 (1 seed on a side: no CI) | no verdict (< 2 seeds on a side) |"
            in path.read_text())


def test_a_rerun_of_copies_only_is_refused_and_the_cli_names_the_record(
        tmp_path: Path, monkeypatch, capsys) -> None:
    copies = tmp_path / "copies"
    _run(copies, 0, [0.0, 0.5], copied=True)
    with pytest.raises(ValueError, match=r"1 finished runs are copies"):
        rerun.compare_studies(rerun.read_runs(copies, copies_of=[]), rerun.read_runs(copies))
    monkeypatch.chdir(tmp_path)
    record = tmp_path / "results" / "studies" / "fake"
    for seed in range(2):
        _run(record, seed, [0.0, 0.5, 0.5])
    mine = tmp_path / "runs" / "studies" / "fake-retrain"
    for seed in range(2):  # trained again (on another machine: not a copy)
        _run(mine, seed, [0.0, 0.5, 0.5], cpu="CPU B")
    (mine / "study.json").write_text(json.dumps({
        "schema_version": 1, "name": "fake",
        "runs": [{"directory": f"runs/Push-rail-poor-s{s}"} for s in range(2)]}))
    assert cli.main(["compare", "runs/studies/fake-retrain", "--reps", "500"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert out[0].startswith("Push/rail/poor (2 v 2 seeds): final_success 0.50 [0.50, 0.50] "
                             "v 0.50 [0.50, 0.50]: consistent")
    assert out[0].endswith("2/2 common seeds identical")
    assert out[-1] == ("wrote runs/compare/fake-retrain.md: 1 cells of "
                       "runs/studies/fake-retrain beside results/studies/fake; 0 differ "
                       "(an interval of the difference excludes 0)")
    assert (tmp_path / "runs" / "compare" / "fake-retrain.md").exists()


def _index(root: Path, name: str, seeds: range, method: str = "rail") -> None:
    (root / "study.json").write_text(json.dumps({
        "schema_version": 1, "name": name,
        "runs": [{"directory": f"runs/Push-{method}-poor-s{s}"} for s in seeds]}))


def test_another_study_compares_only_where_it_holds_the_records_runs(tmp_path: Path) -> None:
    record = tmp_path / "grid"
    for seed in range(3):
        _run(record, seed, [0.0, 0.5, 0.75])
    _index(record, "grid", range(3))
    # Seed 0 of the grid's cell trained again elsewhere, then adopted (marked as copied from
    # the folder it trained in); seed 1 reused: a byte copy of the record's run.
    showcase = tmp_path / "showcase"
    _run(showcase, 0, [0.0, 0.25, 0.5], cpu="CPU B", copied=True)
    _run(showcase, 1, [0.0, 0.5, 0.75], copied=True)
    _index(showcase, "showcase", range(2))
    assert rerun.read_runs(showcase, copies_of=[record]).copies == 1
    _, comparisons = rerun.write_comparison(showcase, record, tmp_path / "c.md", reps=200)
    (cell,) = comparisons
    assert (cell.key, len(cell.rerun_seeds), len(cell.record_seeds)) == \
        (("Push", "rail", "poor"), 1, 3)
    (pair,) = cell.pairs
    assert not pair.identical and cell.cpus == ("CPU B", "CPU A")

    # A run the record does not hold, trained here or adopted (marked as copied): refused.
    for copied in (False, True):
        other = tmp_path / f"other-{copied}"
        _run(other, 0, [0.0, 0.5], method="gail", copied=copied)
        _index(other, "other", range(1), method="gail")
        with pytest.raises(ValueError, match=r"holds study 'other' but .* holds 'grid', and 1 "
                                             r"of its runs are not the record's "
                                             r"\(Push-gail-poor-s0"):
            rerun.write_comparison(other, record, tmp_path / "d.md", reps=200)


def test_a_copy_of_the_records_run_stays_a_copy_after_the_record_changes(
        tmp_path: Path) -> None:
    record, mine = tmp_path / "record", tmp_path / "rerun"
    _run(record, 0, [0.0, 0.5, 0.75])
    _run(mine, 0, [0.0, 0.5, 0.5], copied=True, origin=record)  # reused, then record retrained
    assert rerun.copy_of(mine / "runs" / "Push-rail-poor-s0", [record])
    assert rerun.read_runs(mine, copies_of=[record]).copies == 1

"""The runs summary is rebuilt from run directories: numbers checked by hand."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from benchmark.report.curves import (
    aggregate_markdown,
    load_runs,
    summary_markdown,
    write_summary,
)


def _fake_run(directory: Path, method: str, level: str | None, successes: list[float],
              demonstrator: float | None, seed: int = 0, final_episodes: int = 20) -> None:
    directory.mkdir(parents=True)
    spec = {"method": method, "task": "Push", "seed": seed, "budget_env_steps": 1000 * (
        len(successes) - 1), "demo_level": level, "eval_episodes": 20}
    if final_episodes != 20:
        spec["eval_final_episodes"] = final_episodes
    demos = {} if demonstrator is None else {"success_rate": demonstrator}
    (directory / "run.json").write_text(json.dumps({"spec": spec, "demonstrations": demos,
                                                       "method_config": {}, "provenance": {}}))
    rows = [{"env_steps": 1000 * i, "success_rate": s, "mean_return": -50.0,
             "mean_final_distance": 0.1, "wall_s": 60.0 * i, "episodes": 20, "critic_loss": 0.1}
            for i, s in enumerate(successes)]
    (directory / "curve.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (directory / "status.json").write_text(json.dumps({"state": "done"}))


def test_summary_numbers_come_from_the_curves(tmp_path: Path) -> None:
    _fake_run(tmp_path / "a", "rail", "poor", [0.0, 0.2, 0.4, 0.6, 0.8, 1.0, 0.9], 0.24)
    _fake_run(tmp_path / "b", "ddpg-her", None, [0.1, 0.1], None)
    runs = load_runs(tmp_path)
    assert [r.spec["method"] for r in runs] == ["rail", "ddpg-her"]
    assert runs[0].final_success == pytest.approx(0.9)
    # mean of the last five: (0.4 + 0.6 + 0.8 + 1.0 + 0.9) / 5
    assert runs[0].last_mean_success == pytest.approx(0.74)
    table = summary_markdown(runs, tmp_path)
    assert "| Push | rail | poor (0.24) | 0 | done | 6000 / 6000 | 0.90 | 0.74 | 6.0 | `a` |" \
        in table
    assert "| Push | ddpg-her | none | 0 | done | 1000 / 1000 | 0.10 | 0.10 | 1.0 | `b` |" \
        in table
    summary, figure = write_summary(tmp_path)
    assert summary.read_text().count("| Push |") == 4  # a row per method, a row per run
    assert figure.stat().st_size > 0


def test_aggregate_rows_average_the_finished_seeds(tmp_path: Path) -> None:
    _fake_run(tmp_path / "s0", "rail", "poor", [0.0, 0.5, 1.0], 0.24, seed=0)
    _fake_run(tmp_path / "s1", "rail", "poor", [0.0, 0.2, 0.6], 0.24, seed=1)
    _fake_run(tmp_path / "s2", "rail", "poor", [0.0, 0.9, 0.9], 0.24, seed=2)
    (tmp_path / "s2" / "status.json").write_text(json.dumps({"state": "running"}))
    # Another protocol (100 episodes at the end) is a row of its own, never pooled.
    _fake_run(tmp_path / "t0", "rail", "poor", [0.0, 0.1, 0.3], 0.24, seed=0, final_episodes=100)
    table = aggregate_markdown(load_runs(tmp_path))
    # Seeds 0 and 1 only: finals (1.0 + 0.6) / 2; last-5 means 0.5 and 0.2667, mean 0.38;
    # wall 2 min.
    assert ("| Push | rail | poor (0.24) | 2000 | 20 | 2 | 0.80 (1.00, 0.60) | 0.38 (0.50, 0.27) "
            "| 2.0 |") in table
    assert "| Push | rail | poor (0.24) | 2000 | 100 | 1 | 0.30 (0.30) | 0.13 (0.13) | 2.0 |" \
        in table
    # the three finished runs' last wall (120 s each), the running one left out: 0.10 h
    assert table.endswith("\nMeasured cost: 0.10 core-hours, the wall time of the 3 finished "
                          "run(s), one core each.\n")


def test_no_runs_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no run directories"):
        write_summary(tmp_path)


def test_a_study_marks_the_runs_its_grid_holds(tmp_path: Path) -> None:
    _fake_run(tmp_path / "runs" / "new", "rail", "poor", [0.0, 0.5, 1.0], 0.24,
              final_episodes=100)
    _fake_run(tmp_path / "runs" / "old", "rail", "poor", [0.0, 0.2, 0.6], 0.24)
    (tmp_path / "study.json").write_text(json.dumps({"runs": [{"directory": "runs/new"}]}))
    runs = load_runs(tmp_path)
    assert [(r.directory.name, r.in_grid) for r in runs] == [("new", True), ("old", False)]
    assert "| 1.00 | 0.50 | 2.0 | `runs/new` | yes |" in summary_markdown(runs, tmp_path)
    assert "| 0.60 | 0.27 | 2.0 | `runs/old` | no |" in summary_markdown(runs, tmp_path)
    table = aggregate_markdown(runs)
    assert "| 2000 | 100 | 1 | 1.00 (1.00) | 0.50 (0.50) | 2.0 | yes |" in table
    assert "| 2000 | 20 | 1 | 0.60 (0.60) | 0.27 (0.27) | 2.0 | no |" in table
    assert "0.03 core-hours, the wall time of the 1 finished run(s) in the study's grid" \
        in table  # the run out of the grid does not count
    # Outside a study there is no such column.
    assert load_runs(tmp_path / "runs")[0].in_grid is None
    assert "grid" not in aggregate_markdown(load_runs(tmp_path / "runs"))

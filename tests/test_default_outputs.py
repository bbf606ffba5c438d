"""No command writes into the committed record unless its --out says so: defaults that would
land in results/ or paper/ go to the same path under runs/; one spelling, --out, for every
output option (old spellings still parse)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from benchmark import cli
from benchmark.cli.outputs import outside_record
from tests.test_cli_help import ALL_PARSERS


def test_a_default_in_the_record_moves_under_runs(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert outside_record("results/runs") == Path("runs/results/runs")
    assert outside_record("results/studies/reduced/results.parquet") == \
        Path("runs/results/studies/reduced/results.parquet")
    assert outside_record("paper") == Path("runs/paper")
    assert outside_record("runs/studies/x") == Path("runs/studies/x")
    assert outside_record("resultsX/y") == Path("resultsX/y")  # a prefix is not the record
    assert outside_record(tmp_path / "results" / "a") == Path("runs/results/a")


def _run(directory: Path) -> None:
    directory.mkdir(parents=True)
    spec = {"method": "rail", "task": "Push", "seed": 0, "budget_env_steps": 100,
            "demo_level": None, "eval_episodes": 20}
    (directory / "run.json").write_text(json.dumps({"spec": spec, "method_config": {},
                                                    "provenance": {}}))
    rows = [{"env_steps": s, "success_rate": 0.5, "mean_return": -1.0,
             "mean_final_distance": 0.1, "wall_s": 1.0, "episodes": 20} for s in (0, 100)]
    (directory / "curve.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (directory / "status.json").write_text(json.dumps({"state": "done"}))


def test_runs_summary_and_results_build_of_the_record_write_under_runs(
        tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    _run(tmp_path / "results" / "runs" / "a")
    before = sorted(p.name for p in (tmp_path / "results" / "runs").iterdir())
    assert cli.main(["runs", "summary", "results/runs"]) == 0
    assert cli.main(["results", "build", "results/runs"]) == 0
    assert sorted(p.name for p in (tmp_path / "results" / "runs").iterdir()) == before
    written = sorted(p.name for p in (tmp_path / "runs" / "results" / "runs").iterdir())
    assert written == ["curves.png", "results.parquet", "summary.md"]
    summary = (tmp_path / "runs" / "results" / "runs" / "summary.md").read_text()
    assert "`railbench runs summary results/runs --out runs/results/runs`" in summary
    assert cli.main(["runs", "summary", "results/runs", "--out", "results/runs"]) == 0
    assert (tmp_path / "results" / "runs" / "summary.md").exists()  # asked for: written
    printed = capsys.readouterr().out
    assert "wrote runs/results/runs/results.parquet: 2 rows from 1 runs" in printed


def test_demos_report_takes_out_and_its_old_spelling() -> None:
    parser = cli.build_parser()
    assert parser.parse_args(["demos", "report"]).out == Path("runs/demos")
    assert parser.parse_args(["demos", "report", "--out", "x"]).out == Path("x")
    assert parser.parse_args(["demos", "report", "--out-dir", "y"]).out == Path("y")
    report = dict(ALL_PARSERS)[("demos", "report")]
    assert "--out-dir" not in report.format_help() and "--out OUT" in report.format_help()


@pytest.mark.parametrize(("words", "parser"), ALL_PARSERS,
                         ids=[" ".join(w) or "railbench" for w, _ in ALL_PARSERS])
def test_every_output_option_is_spelled_out(words: tuple[str, ...],
                                            parser: argparse.ArgumentParser) -> None:
    visible = [option for action in parser._actions if action.help != argparse.SUPPRESS
               for option in action.option_strings]
    assert not [o for o in visible if o.startswith("--out") and o != "--out"], words
    defaults = {action.dest: action.default for action in parser._actions}
    for dest in ("out", "out_dir"):
        default = defaults.get(dest)
        if isinstance(default, Path):
            assert default.parts[0] == "runs", f"railbench {' '.join(words)}: {default}"

"""The tuning report's code line for trial runs made outside a git checkout (issue 45)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from benchmark.common import provenance
from benchmark.tune import report as tune_report
from benchmark.tune.protocol import load_protocol
from tests.benchmark.test_tune_workers import GRID
from tests.benchmark.test_tune_workers import PROTOCOL as WORKERS_PROTOCOL

# The workers' protocol at one trial of the whole budget, with the method's defaults.
PROTOCOL = WORKERS_PROTOCOL.replace("{seeds}", "[10000]").replace("{trials}", "1").replace(
    "{fraction}", "1.0").replace("base_overrides = {{hidden_sizes = [32, 32], "
                                 "updates_per_cycle = 5}}\n", "")


def _provenance_outside_a_checkout(monkeypatch: pytest.MonkeyPatch) -> dict:
    """What ``provenance.collect`` records where git cannot tell (no checkout, no git):
    ``git`` is ``{"commit": None, "dirty": None}``."""
    monkeypatch.setattr(provenance, "_git", lambda *args: None)
    facts = provenance.collect(["railbench", "train"])
    assert facts["git"] == {"commit": None, "dirty": None}
    return json.loads(json.dumps(facts))  # as run.json stores it


def _trial(tmp_path: Path, facts: dict) -> Path:
    trial = tmp_path / "trial-0"
    # a run with segments (its start and a resume) and an older record with none
    (trial / "run-a").mkdir(parents=True)
    (trial / "run-a" / "run.json").write_text(json.dumps(
        {"provenance": facts, "segments": [{"provenance": facts}, {"provenance": facts}]}))
    (trial / "run-b").mkdir()
    (trial / "run-b" / "run.json").write_text(json.dumps({"provenance": facts}))
    return trial


def test_runs_outside_a_checkout_have_unknown_code(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    trial = _trial(tmp_path, _provenance_outside_a_checkout(monkeypatch))
    assert tune_report.run_code(trial) == {"unknown"}


def test_the_table_says_unknown_for_code_outside_a_checkout(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    trial = _trial(tmp_path, _provenance_outside_a_checkout(monkeypatch))
    (tmp_path / "grid.toml").write_text(GRID)
    (tmp_path / "tuning.toml").write_text(PROTOCOL.format(grid=tmp_path / "grid.toml"))
    row = tune_report.MethodSummary(
        method="ddpg-her", complete=1, pruned=0, failed=0, running=0, core_hours=0.0,
        core_hours_lower_bound=False, reference_value=0.5, best_value=0.5, best_trial=0,
        best_params={}, history=[(0, 0.5)], code=sorted(tune_report.run_code(trial)))
    text = tune_report.table_markdown(load_protocol(tmp_path / "tuning.toml"), [row],
                                      str(tmp_path / "journal.log"))
    assert "Trial runs' code (commit of every run segment): `unknown`." in text.splitlines()


def test_a_checkouts_commit_is_shortened_and_marked_dirty(tmp_path: Path) -> None:
    commit = "0123456789abcdef0123456789abcdef01234567"
    facts = {"git": {"commit": commit, "dirty": True}}
    assert tune_report.run_code(_trial(tmp_path, facts)) == {"0123456789ab+dirty"}

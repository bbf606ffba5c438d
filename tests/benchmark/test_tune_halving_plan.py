"""The halving protocol's rules and price (benchmark.tune.halving.promote, best_finisher,
trials_per_rung, plan, price, plan_text) on hand-made scores and speeds: who continues,
what a search trains, its core-hours at measured speeds, and the lines
``railbench tune halving --dry-run`` prints (the protocol file's header quotes them)."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
from pathlib import Path

import pytest

from benchmark.study.pricing import MeasuredSpeeds
from benchmark.tune import halving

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
sampled = 5
rungs = [0.25, 0.5, 1.0]
reduction_factor = 3
sampler = "random"
seed = 7
[selection]
seeds = [10000, 10001]
margin = 0.03
[methods.ddpg-her-bc]
base_overrides = {{hidden_sizes = [32, 32], updates_per_cycle = 5}}
[methods.bc]
"""


@pytest.fixture
def protocol(tmp_path: Path) -> halving.HalvingProtocol:
    """ddpg-her-bc (400 env steps, rungs at 100, 200, 400) and bc (offline), two levels,
    5 sampled configurations, the top third continuing."""
    grid = tmp_path / "grid.toml"
    grid.write_text(GRID)
    path = tmp_path / "tuning.toml"
    path.write_text(PROTOCOL.format(grid=grid))
    return halving.load_halving_protocol(path)


# ----- the rules -----------------------------------------------------------------------------
def test_promotion_and_the_best_finisher_on_edge_cases() -> None:
    """The reference continues only where it was scored; a rung of the reference alone
    promotes it; the best finisher is the best score (not the lowest number), ties to the
    lower number, None when only the reference finished."""
    assert halving.promote({1: 0.5, 2: 0.3}, 3) == [1]
    assert halving.promote({0: 0.1}, 3) == [0]
    assert halving.promote({0: 0.0, 1: 0.1, 2: 0.4, 3: 0.3, 4: 0.2}, 3) == [0, 2, 3]
    assert halving.promote({0: 0.0, 3: 0.2, 1: 0.9}, 2, reference=3) == [1, 3]
    assert halving.best_finisher({0: 0.5}) is None
    assert halving.best_finisher({0: 0.9, 1: 0.2, 2: 0.8, 3: 0.8}) == 2
    assert halving.best_finisher({0: 0.9, 1: 0.2}, reference=1) == 0
    assert halving.trials_per_rung(1, 3, 3) == [2, 2, 2]
    assert halving.trials_per_rung(8, 1, 3) == [9]
    assert halving.trials_per_rung(8, 3, 2) == [9, 5, 3]


# ----- plan and price ------------------------------------------------------------------------
def _speeds() -> MeasuredSpeeds:
    """Measured on Push: ddpg-her-bc at 0.36 s per env step, bc at 90 s per run."""
    speeds = MeasuredSpeeds()
    speeds.add("Push", "ddpg-her-bc", 1000, 360.0)
    speeds.add("Push", "bc", 0, 90.0)
    return speeds


def test_the_plan_counts_each_rungs_new_env_steps_and_the_selection(
        protocol: halving.HalvingProtocol) -> None:
    """ddpg-her-bc: 6 trials x 2 levels x 100, then 3 x 2 x (200 - 100), then 2 x 2 x
    (400 - 200), then the selection's 2 x 2 x 400: 4200 env steps, 16 runs started
    (6 + 2 trials x 2 levels); at 0.36 s per env step 1512 s, 0.42 core-hours. bc: one
    rung, no env steps, 16 runs at 90 s each: 0.4 core-hours."""
    plan = halving.plan(protocol, "ddpg-her-bc", _speeds(), "measured")
    assert plan == halving.MethodPlan("ddpg-her-bc", [6, 3, 2, 2], (100, 200, 400), 2, 4200,
                                      16, pytest.approx(1512 / 3600, rel=1e-12), "measured")
    offline = halving.plan(protocol, "bc", _speeds(), "measured")
    assert offline == halving.MethodPlan("bc", [6, 2], (0,), 2, 0, 16,
                                         pytest.approx(1440 / 3600, rel=1e-12), "measured")
    unpriced = halving.plan(protocol, "ddpg-her-bc")
    assert (unpriced.env_steps, unpriced.runs, unpriced.core_hours, unpriced.priced_from) == \
        (4200, 16, None, None)
    assert halving.plan(protocol, "bc", MeasuredSpeeds()).core_hours is None


def test_a_method_measured_only_on_another_task_is_priced_by_analogy(
        protocol: halving.HalvingProtocol) -> None:
    """ddpg-her-bc measured on Reach only (0.1 s per env step), rail on both (Push twice
    as slow): 0.2 s per env step on Push, 840 s; bc's time per run on Reach (45 s) as it
    is, 720 s; each says where its speed came from."""
    speeds = MeasuredSpeeds()
    speeds.add("Reach", "ddpg-her-bc", 1000, 100.0)
    speeds.add("Reach", "rail", 1000, 200.0)
    speeds.add("Push", "rail", 1000, 400.0)
    speeds.add("Reach", "bc", 0, 45.0)
    plan = halving.plan(protocol, "ddpg-her-bc", speeds, "measured")
    assert plan.core_hours == pytest.approx(840 / 3600, rel=1e-12)
    assert plan.priced_from == "by analogy: ddpg-her-bc on Reach, scaled by Push/Reach of rail"
    offline = halving.plan(protocol, "bc", speeds, "measured")
    assert offline.core_hours == pytest.approx(720 / 3600, rel=1e-12)
    assert offline.priced_from == "by analogy: bc on Reach, per run"


def _finished_run(directory: Path, method: str, budget: int, wall_s: float) -> None:
    directory.mkdir(parents=True)
    (directory / "run.json").write_text(json.dumps({
        "spec": {"method": method, "task": "Push", "seed": 0, "budget_env_steps": budget},
        "method_config": {}, "provenance": {}}))
    (directory / "status.json").write_text(json.dumps({"state": "done", "wall_s": wall_s}))


def test_the_price_reads_the_finished_runs_under_every_root(
        tmp_path: Path, protocol: halving.HalvingProtocol) -> None:
    """``price`` measures the done runs under all the roots given (a missing root is
    none) and labels the speeds with the roots, in order."""
    _finished_run(tmp_path / "one" / "a", "ddpg-her-bc", 1000, 360.0)
    _finished_run(tmp_path / "two" / "b", "bc", 0, 90.0)
    roots = [tmp_path / "one", tmp_path / "two", tmp_path / "none"]
    plans = halving.price(protocol, roots)
    label = f"{tmp_path / 'one'}, {tmp_path / 'two'}, {tmp_path / 'none'}"
    assert [(p.method, p.priced_from) for p in plans] == [("ddpg-her-bc", label), ("bc", label)]
    assert [p.core_hours for p in plans] == [pytest.approx(0.42, rel=1e-12),
                                             pytest.approx(0.4, rel=1e-12)]
    assert [p.core_hours for p in halving.price(protocol, [tmp_path / "none"])] == [None, None]


def test_the_plan_text_is_the_lines_the_dry_run_prints(
        protocol: halving.HalvingProtocol) -> None:
    """Each method's trials per rung, selection, runs, env steps (in millions, 2
    decimals) and price (1 decimal from 0.1 core-hours, else 2), and the total of the
    priced ones (an unpriced method adds nothing)."""
    plans = [halving.plan(protocol, method, _speeds(), "measured")
             for method in protocol.methods]
    head = (f"{protocol.path} (sha256 {protocol.digest}): N = 5 sampled + the reference per "
            "method, rungs 0.25, 0.5, 1 of the budget, top 1/3 continue; selection on seeds "
            "10000 and 10001, margin 0.03")
    assert halving.plan_text(protocol, plans) == "\n".join([
        head,
        "  ddpg-her-bc: trials x env steps per rung 6 x 100, 3 x 200, 2 x 400; selection 2 x "
        "400; 2 run(s) per trial; 0.00M env steps, 16 runs: 0.4 core-hours (speed of "
        "measured)",
        "  bc: trials x env steps per rung 6 x 0; selection 2 x 0; 2 run(s) per trial; 0.00M "
        "env steps, 16 runs: 0.4 core-hours (speed of measured)",
        "  total: 0.8 core-hours"])
    # The edges of the formats: 0.1 core-hours is shown to 1 decimal, less to 2; 375000
    # env steps are 0.38M (0.375 rounded half to even); an unpriced method says so.
    edges = [dataclasses.replace(plans[0], env_steps=375_000, core_hours=0.1),
             dataclasses.replace(plans[0], env_steps=1_875_000, core_hours=0.05),
             dataclasses.replace(plans[1], core_hours=None, priced_from=None),
             dataclasses.replace(plans[1], core_hours=0.55)]
    lines = halving.plan_text(protocol, edges).split("\n")
    assert lines[1].endswith("0.38M env steps, 16 runs: 0.1 core-hours (speed of measured)")
    assert lines[2].endswith("1.88M env steps, 16 runs: 0.05 core-hours (speed of measured)")
    assert lines[3].endswith("0.00M env steps, 16 runs: unpriced (no finished run to measure)")
    assert lines[4].endswith(": 0.6 core-hours (speed of measured)")
    assert lines[5] == "  total: 0.7 core-hours"
    assert len(lines) == 6

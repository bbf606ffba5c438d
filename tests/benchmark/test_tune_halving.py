"""The multi-fidelity tuning protocol (benchmark.tune.halving, halving_search, halving_report):
the committed file, its rules on hand-made scores, a search run by a stand-in trainer, and a
real search on tiny Reach runs killed by SIGKILL and continued."""

from __future__ import annotations

import importlib.util
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from benchmark.report.tuned import objective_row, tuning_objectives
from benchmark.run.directory import read_curve
from benchmark.study.tuned_params import load_tuned_params, load_tuning_record
from benchmark.tune import halving, halving_report, halving_search
from benchmark.tune.protocol import ProtocolError

pytestmark = pytest.mark.skipif(importlib.util.find_spec("optuna") is None,
                                reason="needs the 'tune' extra (optuna)")

GRID = """schema_version = 1
name = "tiny"
tasks = ["{task}"]
seeds = [0]
budget_env_steps = 400
{grid_levels}
[evaluation]
every_env_steps = 100
episodes = 2
[methods.{method}]
"""

PROTOCOL = """schema_version = 2
kind = "successive-halving"
task = "{task}"
grid = "{grid}"
demo_levels = {levels}
demo_episodes = 2
objective = "auc"
[search]
sampled = {sampled}
rungs = [0.25, 0.5, 1.0]
reduction_factor = 3
sampler = "random"
seed = 7
[selection]
seeds = [10000, 10001]
margin = 0.03
[methods.{method}]
base_overrides = {{hidden_sizes = [32, 32], updates_per_cycle = 5}}
"""


def _protocol(tmp_path: Path, *, task: str = "Push", method: str = "ddpg-her-bc",
              levels: tuple[str, ...] = ("expert", "poor"), sampled: int = 5) -> Path:
    grid = tmp_path / "grid.toml"
    grid.write_text(GRID.format(task=task, method=method, grid_levels=f"demo_levels = "
                                f"{json.dumps(list(levels))}" if levels else ""))
    path = tmp_path / "tuning.toml"
    path.write_text(PROTOCOL.format(task=task, grid=grid, method=method, sampled=sampled,
                                    levels=json.dumps(list(levels))))
    return path


# ----- the committed protocol and the file's checks ------------------------------------------
def test_the_committed_protocol_halves_every_method_to_its_full_budget() -> None:
    protocol = halving.load_halving_protocol("ablations/tuning.toml")
    assert list(protocol.methods) == ["rail", "ddpg-her-bc", "gail", "bc"]
    steps = {m: r.rung_env_steps for m, r in protocol.methods.items()}
    assert steps == {"rail": (50_000, 100_000, 200_000), "ddpg-her-bc": (50_000, 100_000, 200_000),
                     "gail": (1_000_000, 2_000_000, 4_000_000), "bc": (0,)}
    assert (protocol.search_seed, protocol.selection_seed, protocol.margin) == \
        (10000, 10001, 0.03)
    assert protocol.demo_levels == ("expert", "poor") and protocol.reduction_factor == 3
    plans = {p.method: p for p in (halving.plan(protocol, m) for m in protocol.methods)}
    assert plans["rail"].trials == [9, 4, 2, 2] == plans["gail"].trials
    assert plans["bc"].trials == [9, 2]  # offline: every trial a full-budget trial
    text = Path("ablations/tuning.toml").read_text()
    assert "PRICE" in text and "total:" in text


@pytest.mark.parametrize(("old", "new", "field"), [
    ("rungs = [0.25, 0.5, 1.0]", "rungs = [0.25, 0.5]", "search.rungs"),
    ("rungs = [0.25, 0.5, 1.0]", "rungs = [0.5, 0.25, 1.0]", "search.rungs"),
    ("sampled = 5", "sampled = 0", "search.sampled"),
    ("sampled = 5", 'sampled = "five"', "search.sampled"),
    ("seeds = [10000, 10001]", "seeds = [3, 10001]", "selection.seeds"),
    ("seeds = [10000, 10001]", "seeds = [10000]", "selection.seeds"),
    ("margin = 0.03", "margin = -1", "selection.margin"),
    ('sampler = "random"', 'sampler = "tpe"', "search.sampler"),
    ("reduction_factor = 3", "", "search.reduction_factor"),
    ('kind = "successive-halving"', 'kind = "median"', "kind"),
    ('objective = "auc"', 'objective = "final"', "objective"),
])
def test_bad_protocol_fields_are_refused_naming_the_file_and_field(
        tmp_path: Path, old: str, new: str, field: str) -> None:
    path = _protocol(tmp_path)
    halving.load_halving_protocol(path)  # the good one loads
    assert old in path.read_text()
    path.write_text(path.read_text().replace(old, new))
    with pytest.raises(ProtocolError, match=re.escape(f"tuning.toml.{field}")):
        halving.load_halving_protocol(path)


def test_rungs_that_round_to_the_same_evaluation_are_refused(tmp_path: Path) -> None:
    path = _protocol(tmp_path)
    path.write_text(path.read_text().replace("[0.25, 0.5, 1.0]", "[0.2, 0.25, 1.0]"))
    with pytest.raises(ProtocolError, match=r"tuning\.toml\.search\.rungs: ddpg-her-bc"):
        halving.load_halving_protocol(path)


# ----- the rules on hand-made scores ---------------------------------------------------------
def test_promotion_keeps_the_top_third_with_ties_to_the_lower_trial_and_the_reference() -> None:
    scores = {0: 0.0, 1: 0.5, 2: 0.5, 3: 0.5, 4: 0.2, 5: 0.9, 6: 0.5, 7: 0.1, 8: 0.3}
    # 8 sampled: ceil(8/3) = 3 continue, 5 then the lowest-numbered of the tied 0.5s;
    # the reference, the worst, continues besides.
    assert halving.promote(scores, 3) == [0, 1, 2, 5]
    assert halving.promote(dict(reversed(scores.items())), 3) == [0, 1, 2, 5]  # order-free
    assert halving.promote({0: 0.9, 1: 0.1, 2: 0.2}, 3) == [0, 2]
    assert halving.best_finisher({0: 0.9, 3: 0.4, 1: 0.4}) == 1
    assert halving.trials_per_rung(8, 3, 3) == [9, 4, 2]
    assert halving.trials_per_rung(5, 3, 3) == [6, 3, 2]


def test_the_adoption_rule() -> None:
    assert halving.adopt(0.50, 0.54, 0.03)          # wins by more than the margin
    assert not halving.adopt(0.50, 0.52, 0.03)      # wins by less: the reference is kept
    assert not halving.adopt(0.25, 0.28125, 0.03125)  # by exactly the margin: kept
    assert not halving.adopt(0.50, 0.40, 0.03)      # loses


def test_two_methods_samplers_draw_different_configurations(tmp_path: Path) -> None:
    protocol = halving.load_halving_protocol("ablations/tuning.toml")
    rail, bc_loss = (halving.sample_trials(protocol, m) for m in ("rail", "ddpg-her-bc"))
    assert rail[0].reference and rail[0].params == halving.sample_trials(protocol,
                                                                        "rail")[0].params
    assert len(rail) == len(bc_loss) == protocol.sampled + 1
    shared = sorted(set(rail[1].params) & set(bc_loss[1].params))
    assert "actor_lr" in shared  # both search the DDPG core
    for a, b in zip(rail[1:], bc_loss[1:], strict=True):
        assert [a.params[k] for k in shared] != [b.params[k] for k in shared]
    # Keyed by the method's name, not by chance: the same file draws the same configurations.
    assert [t.params for t in halving.sample_trials(protocol, "rail")] == \
        [t.params for t in rail]
    assert halving.method_sampler_seed(7, "rail") != halving.method_sampler_seed(7, "gail")


def test_a_methods_sampler_seed_is_the_same_in_every_process() -> None:
    """The draws of a committed search must be redrawn alike on another machine, so the
    seed cannot come from ``hash()`` (salted per process): pinned values, and a process
    with another hash salt draws the same first configuration."""
    assert [halving.method_sampler_seed(42000, m) for m in ("rail", "ddpg-her-bc", "gail")] \
        == [3664468386, 3347141078, 1416541201]
    code = ("import json; from benchmark.tune import halving; p = halving."
            "load_halving_protocol('ablations/tuning.toml'); "
            "print(json.dumps(halving.sample_trials(p, 'rail')[1].params, sort_keys=True))")
    here = json.dumps(halving.sample_trials(halving.load_halving_protocol(
        "ablations/tuning.toml"), "rail")[1].params, sort_keys=True)
    for salt in ("1", "2"):
        other = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                               check=True, env={**os.environ, "PYTHONHASHSEED": salt})
        assert other.stdout.strip() == here


# ----- a search with hand-made curves --------------------------------------------------------
class HandMade:
    """A stand-in trainer: a constant success curve per (trial, level, seed), the reference
    the worst at the first rung; every call recorded."""

    def __init__(self, values: dict[int, float], reference_later: float,
                 fail_after: int | None = None,
                 fresh: dict[int, float] | None = None) -> None:
        self.values, self.reference_later = values, reference_later
        self.calls: list[tuple[int, str, int]] = []
        self.fail_after = fail_after
        self.fresh = fresh or {}
        """Values on the selection's seed (10001) where they differ from the search's."""

    def __call__(self, spec, directory: Path, env_steps: int) -> list[tuple[int, float]]:
        if self.fail_after is not None and len(self.calls) >= self.fail_after:
            raise KeyboardInterrupt("killed")
        trial = int(directory.parent.name.removeprefix("trial-"))
        self.calls.append((trial, directory.name, env_steps))
        value = self.values[trial]
        if spec.demo_level == "poor":
            value /= 2
        if trial == 0 and env_steps > 100:
            value = self.reference_later
        if directory.name.endswith("seed10001") and trial in self.fresh:
            value = self.fresh[trial]
        return [(step, value) for step in range(0, env_steps + 1, 100)]


def _trial_values(sampled: int) -> dict[int, float]:
    return {0: 0.0, **{k: 0.1 * k for k in range(1, sampled + 1)}}


def test_a_search_promotes_by_rung_keeps_the_reference_and_moves_levels_together(
        tmp_path: Path) -> None:
    protocol = halving.load_halving_protocol(_protocol(tmp_path))
    # Trial 5 (0.5 at expert, 0.25 at poor: 0.375) beats the reference (0.5 at both from
    # rung 2) by less than nothing: the reference is kept.
    trainer = HandMade(_trial_values(5), reference_later=0.5)
    lines: list[str] = []
    state = halving_search.run_search(protocol, "ddpg-her-bc", tmp_path / "out",
                                      tuned_root=tmp_path / "tuned", trainer=trainer,
                                      log=lines.append)
    rungs = state["rungs"]
    assert [r["env_steps"] for r in rungs] == [100, 200, 400]
    assert [r["members"] for r in rungs] == [[0, 1, 2, 3, 4, 5], [0, 4, 5], [0, 5]]
    assert rungs[0]["scores"]["0"]["value"] == 0.0  # the worst at rung 1, never pruned
    assert state["selection"]["members"] == [0, 5]
    # A trial's two runs are trained to the same rung, one after the other, and scored
    # together; the selection adds the second seed at the full budget.
    by_trial: dict[tuple[int, int], list[str]] = {}
    for trial, run, steps in trainer.calls:
        by_trial.setdefault((trial, steps), []).append(run)
    assert by_trial[(0, 100)] == ["expert-seed10000", "poor-seed10000"]
    assert by_trial[(5, 400)] == ["expert-seed10000", "poor-seed10000",
                                  "expert-seed10001", "poor-seed10001"]
    for runs in by_trial.values():  # in pairs: expert then poor, of one seed
        assert len(runs) % 2 == 0
        assert all(runs[i + 1] == runs[i].replace("expert", "poor") != runs[i]
                   for i in range(0, len(runs), 2))
    assert set(rungs[1]["scores"]["4"]["by_run"]) == {"expert-seed10000", "poor-seed10000"}
    decision = state["decision"]
    assert decision["decision"] == halving_search.REFERENCE_KEPT
    assert (decision["reference_value"], decision["challenger_value"]) == \
        pytest.approx((0.5, 0.375))
    # The tuned file keeps the reference's parameters, says so, and the tuned study reads it.
    params = load_tuned_params("Push", "ddpg-her-bc", "expert", tmp_path / "tuned")
    assert params == state["trials"][0]["overrides"]
    record = load_tuning_record("Push", "ddpg-her-bc", tmp_path / "tuned")
    assert record["decision"] == "reference kept" and record["best_trial"] == 5
    assert record["reference_value"] == pytest.approx(0.5)
    assert "reference kept: challenger (trial 5) 0.375 v reference 0.500" in \
        (tmp_path / "tuned" / "Push" / "ddpg-her-bc.toml").read_text()
    # The paper's tuning table says the best finisher was not adopted (it reads budgets in
    # whole thousands, as real ones are: this tiny one scaled up in a copy).
    real = tmp_path / "real" / "Push" / "ddpg-her-bc.toml"
    real.parent.mkdir(parents=True)
    real.write_text((tmp_path / "tuned" / "Push" / "ddpg-her-bc.toml").read_text()
                    .replace("budget_env_steps = 400\n", "budget_env_steps = 400000\n"))
    objective = tuning_objectives(tmp_path / "real", ["ddpg-her-bc"])["ddpg-her-bc"]
    assert objective.decision == "reference kept"
    row = objective_row("ddpg-her-bc", objective, {}, {}, seed=0, reps=10)
    assert row[2:5] == ("0.500", "0.375 (trial 5; reference kept)", "-0.125")
    assert any("rung 1/3 (100 env steps): trial 0 (1 of 6)" in line for line in lines)

    # Rerun: all done, nothing trained again.
    again = HandMade(_trial_values(5), reference_later=0.5)
    assert halving_search.run_search(protocol, "ddpg-her-bc", tmp_path / "out", tuned_root=None,
                                     trainer=again, log=lines.append) == state
    assert again.calls == []

    # The report: each rung's trials and objectives, the decision, the figure.
    paths = halving_report.report(protocol, runs_dir=tmp_path / "out",
                                  out_dir=tmp_path / "report")
    text = (tmp_path / "report" / "tuning.md").read_text()
    assert "| ddpg-her-bc | 400 | 6/3/2 | reference kept | 0.500 | 0.375 (5) | -0.125 (0.03)" \
        in text
    assert "| 0 (reference) | 0.000 | 0.500 | 0.500 | 0.500 | reference parameters |" in text
    assert "| 1 | 0.075 | – | – | – |" in text
    assert (tmp_path / "report" / "rungs.png").read_bytes()[:4] == b"\x89PNG"
    assert len(paths) == 2


def test_a_challenger_that_wins_by_more_than_the_margin_is_adopted(tmp_path: Path) -> None:
    protocol = halving.load_halving_protocol(_protocol(tmp_path, sampled=2))
    state = halving_search.run_search(protocol, "ddpg-her-bc", tmp_path / "out",
                                      tuned_root=tmp_path / "tuned",
                                      trainer=HandMade(_trial_values(2), 0.1), log=print)
    decision = state["decision"]
    assert decision["decision"] == halving_search.CHALLENGER_ADOPTED
    assert decision["adopted_trial"] == 2 and decision["difference"] > 0.03
    params = load_tuned_params("Push", "ddpg-her-bc", "poor", tmp_path / "tuned")
    assert params == state["trials"][2]["overrides"]


def test_a_win_the_fresh_seed_does_not_share_keeps_the_reference(tmp_path: Path) -> None:
    """Trial 2 scores 0.3 at expert and 0.15 at poor on the search's seed and 0.09 at both
    on seed 10001; the reference 0.1 everywhere past rung 1. Over both seeds the challenger
    is (0.3 + 0.15 + 0.09 + 0.09) / 4 = 0.1575, +0.0575 over 0.1 (beyond the 0.03 margin),
    but on the fresh seed alone 0.09 - 0.1 = -0.01: the reference is kept."""
    protocol = halving.load_halving_protocol(_protocol(tmp_path, sampled=2))
    trainer = HandMade({0: 0.0, 1: 0.1, 2: 0.3}, reference_later=0.1, fresh={2: 0.09})
    state = halving_search.run_search(protocol, "ddpg-her-bc", tmp_path / "out",
                                      tuned_root=tmp_path / "tuned", trainer=trainer,
                                      log=print)
    decision = state["decision"]
    assert decision["challenger_trial"] == 2
    assert decision["difference"] == pytest.approx(0.0575)  # past the margin over 2 seeds
    assert decision["fresh_seed_difference"] == pytest.approx(-0.01)
    assert decision["decision"] == halving_search.REFERENCE_KEPT
    assert "on the fresh seed alone -0.010" in halving_search.describe_decision(decision)
    record = load_tuning_record("Push", "ddpg-her-bc", tmp_path / "tuned")
    assert record["fresh_seed_difference"] == pytest.approx(-0.01)


def test_an_interrupted_search_goes_on_where_it_stopped(tmp_path: Path) -> None:
    protocol = halving.load_halving_protocol(_protocol(tmp_path))
    unbroken = HandMade(_trial_values(5), 0.5)
    whole = halving_search.run_search(protocol, "ddpg-her-bc", tmp_path / "a", tuned_root=None,
                                      trainer=unbroken, log=print)
    killed = HandMade(_trial_values(5), 0.5, fail_after=15)  # mid-rung 2, mid-trial
    with pytest.raises(KeyboardInterrupt):
        halving_search.run_search(protocol, "ddpg-her-bc", tmp_path / "b", tuned_root=None,
                                  trainer=killed, log=print)
    kept = halving_search.read_state(tmp_path / "b", "ddpg-her-bc")
    assert kept["decision"] is None and len(kept["rungs"][1]["scores"]) == 1
    rest = HandMade(_trial_values(5), 0.5)
    resumed = halving_search.run_search(protocol, "ddpg-her-bc", tmp_path / "b",
                                        tuned_root=None, trainer=rest, log=print)
    # Only the trial cut short is trained again (the real trainer then resumes its runs,
    # or skips those already at the rung), then the rest: not one scored trial again.
    assert killed.calls[-1] == (4, "expert-seed10000", 200)
    assert rest.calls[0] == killed.calls[-1]
    assert len(rest.calls) == len(unbroken.calls) - 14
    for state in (whole, resumed):
        for part in [*state["rungs"], state["selection"]]:
            for score in part["scores"].values():
                score.pop("at")
    assert resumed == whole
    # Another protocol is refused for this state.
    (tmp_path / "other").mkdir()
    changed = _protocol(tmp_path / "other", sampled=5)
    changed.write_text(changed.read_text().replace("margin = 0.03", "margin = 0.05"))
    with pytest.raises(halving_search.HalvingStateError, match="another --out"):
        halving_search.run_search(halving.load_halving_protocol(changed), "ddpg-her-bc",
                                  tmp_path / "b", tuned_root=None, trainer=rest, log=print)
    # ... and so is a report of it under that other protocol.
    with pytest.raises(halving_search.HalvingStateError, match="run under"):
        halving_report.report(halving.load_halving_protocol(changed), runs_dir=tmp_path / "b",
                              out_dir=tmp_path / "report")


def test_dry_run_prints_the_plan_and_price(tmp_path: Path, capsys) -> None:
    from benchmark.cli import main

    code = main(["tune", "halving", "--protocol", str(_protocol(tmp_path)), "--dry-run",
                 "--speeds", str(tmp_path / "none")])
    assert code == 0
    out = capsys.readouterr().out
    assert "ddpg-her-bc: trials x env steps per rung 6 x 100, 3 x 200, 2 x 400" in out
    assert "unpriced" in out
    bad = _protocol(tmp_path)
    bad.write_text(bad.read_text().replace("margin = 0.03", "margin = 3"))
    assert main(["tune", "halving", "--protocol", str(bad), "--dry-run"]) == 2
    assert "tuning.toml.selection.margin" in capsys.readouterr().err


# ----- a real search, killed ----------------------------------------------------------------
def _strip(records) -> list[tuple]:
    return [(r.env_steps, r.success_rate, sorted(r.diagnostics.items())) for r in records]


def test_a_search_killed_by_sigkill_continues_each_run_from_its_checkpoint(
        tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("MUJOCO_GL", "disable")
    monkeypatch.setenv("RAILBENCH_ALLOW_DIRTY", "1")
    path = _protocol(tmp_path, task="Reach", method="ddpg-her", levels=(), sampled=2)
    out = tmp_path / "out"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    log = (tmp_path / "search.log").open("w")
    search = subprocess.Popen(
        [sys.executable, "-m", "benchmark.cli", "tune", "halving", "--protocol", str(path),
         "--out", str(out), "--tuned-dir", str(tmp_path / "tuned")],
        stdout=log, stderr=subprocess.STDOUT, env=env)
    victim = out / "ddpg-her" / "trial-0001" / "seed10000"
    deadline = time.monotonic() + 120
    while not read_curve(victim):  # trial 1 has begun training: kill it mid-run
        assert search.poll() is None and time.monotonic() < deadline, \
            (tmp_path / "search.log").read_text()
        time.sleep(0.05)
    search.send_signal(signal.SIGKILL)
    search.wait()
    state = halving_search.read_state(out, "ddpg-her")  # written atomically: it reads
    assert state is not None and state["decision"] is None

    protocol = halving.load_halving_protocol(path)
    state = halving_search.run_search(protocol, "ddpg-her", out, tuned_root=tmp_path / "tuned",
                                      log=print)
    assert state["decision"] is not None
    assert [len(r["members"]) for r in state["rungs"]] == [3, 2, 2]
    # The reference reached the full budget through three rungs; each run's curve equals
    # the same run trained unbroken.
    for number, steps in ((0, 400), (1, max(r["env_steps"] for r in state["rungs"]
                                            if 1 in r["members"]))):
        run = out / "ddpg-her" / f"trial-{number:04d}" / "seed10000"
        trial = halving.Trial(**state["trials"][number])
        spec = halving.run_spec(protocol, "ddpg-her", trial.overrides, 10000, None)
        unbroken = tmp_path / f"unbroken-{number}"
        halving_search.train_to(spec, unbroken, steps)
        assert _strip(read_curve(run)) == _strip(read_curve(unbroken))
        assert [r.env_steps for r in read_curve(run)] == list(range(0, steps + 1, 100))
    assert load_tuned_params("Reach", "ddpg-her", None, tmp_path / "tuned") == \
        state["trials"][state["decision"]["adopted_trial"]]["overrides"]

"""The halving report (benchmark.tune.halving_report) for offline methods and the order
of its rows: an offline method's budget and rung read 'offline' (decided or not), a
method not started before the others leaves their rows and sections in place, nested
parameters before flat ones are all shown, a trial with no score yet leaves the next
trials' lines in the figure, and a report under another protocol names the state file."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from typing import Any

import pytest

from benchmark.tune import halving, halving_report, halving_search

pytestmark = pytest.mark.skipif(importlib.util.find_spec("optuna") is None,
                                reason="needs the 'tune' extra (optuna)")

GRID = """schema_version = 1
name = "tiny"
tasks = ["Push"]
seeds = [0]
budget_env_steps = 0
demo_levels = ["expert", "poor"]
[evaluation]
every_env_steps = 100
episodes = 2
[methods.gail]
budget_env_steps = 3000000
evaluation = {every_env_steps = 500000, episodes = 2}
[methods.ddpg-her-bc]
[methods.bc]
"""

PROTOCOL = """schema_version = 2
kind = "successive-halving"
task = "Push"
grid = "{grid}"
demo_levels = ["expert", "poor"]
demo_episodes = 2
objective = "auc"
[search]
sampled = 2
rungs = [0.25, 0.5, 1.0]
reduction_factor = 3
sampler = "random"
seed = 7
[selection]
seeds = [10000, 10001]
margin = 0.03
[methods.gail]
[methods.ddpg-her-bc]
[methods.bc]
"""

TRIALS = [{"number": 0, "params": {}, "overrides": {}},
          {"number": 1, "params": {}, "overrides": {"discriminator": {"lr": 0.5},
                                                    "actor_lr": 0.25}},
          {"number": 2, "params": {}, "overrides": {"actor_lr": 0.5}}]


@pytest.fixture
def protocol(tmp_path: Path) -> halving.HalvingProtocol:
    """gail (3M env steps), then ddpg-her-bc and bc, both offline (budget 0 here)."""
    grid = tmp_path / "grid.toml"
    grid.write_text(GRID)
    path = tmp_path / "tuning.toml"
    path.write_text(PROTOCOL.format(grid=grid))
    return halving.load_halving_protocol(path)


def _score(value: float) -> dict[str, Any]:
    return {"value": value, "by_run": {}, "diverged": [], "at": "-"}


def _states(protocol: halving.HalvingProtocol) -> dict[str, Any]:
    """gail not started; ddpg-her-bc decided on its one rung; bc with trial 1 alone
    scored."""
    decided = {
        "schema_version": 1, "method": "ddpg-her-bc", "task": "Push",
        "protocol": protocol.record(), "trials": TRIALS,
        "rungs": [{"env_steps": 0, "members": [0, 1, 2],
                   "scores": {"0": _score(0.4), "1": _score(0.1), "2": _score(0.6)},
                   "promoted": None}],
        "selection": {"seed": 10001, "members": [0, 2],
                      "scores": {"0": {**_score(0.5), "fresh_value": 0.55},
                                 "2": {**_score(0.52), "fresh_value": 0.49}}},
        "decision": {"decision": "reference kept", "adopted_trial": 0, "reference_trial": 0,
                     "challenger_trial": 2, "reference_value": 0.5, "challenger_value": 0.52,
                     "difference": 0.02, "margin": 0.03, "fresh_seed_difference": -0.06}}
    unfinished = {
        "schema_version": 1, "method": "bc", "task": "Push", "protocol": protocol.record(),
        "trials": TRIALS,
        "rungs": [{"env_steps": 0, "members": [0, 1, 2], "scores": {"1": _score(0.25)},
                   "promoted": None}],
        "selection": {"seed": 10001, "members": None, "scores": {}}, "decision": None}
    return {"gail": None, "ddpg-her-bc": decided, "bc": unfinished}


def _write(runs: Path, states: dict[str, Any]) -> None:
    for method, state in states.items():
        if state is not None:
            path = halving_search.state_path(runs, method)
            path.parent.mkdir(parents=True)
            path.write_text(json.dumps(state))


def test_offline_methods_and_a_method_not_started_first(
        tmp_path: Path, protocol: halving.HalvingProtocol) -> None:
    """The rows keep the protocol's order past the unstarted method, offline budgets
    and rungs read 'offline', and every parameter of a trial is shown."""
    _write(tmp_path / "runs", _states(protocol))
    halving_report.report(protocol, runs_dir=tmp_path / "runs", out_dir=tmp_path / "report")
    lines = (tmp_path / "report" / "tuning.md").read_text().split("\n")
    rows = [line for line in lines if line.startswith("| gail |")
            or line.startswith("| ddpg-her-bc |") or line.startswith("| bc |")]
    assert rows == [
        "| gail | 3000000 | not started | – | – | – | – | 0.00 |",
        "| ddpg-her-bc | offline | 3 | reference kept | 0.500 | 0.520 (2) | +0.020 (0.03) "
        "| 0.00 |",
        "| bc | offline | 3 | unfinished: rung 1 of 1: 1 of 3 trials scored | – | – | – | "
        "0.00 |"]
    assert [line for line in lines if line.startswith("## ")] == ["## ddpg-her-bc", "## bc"]
    assert lines.count("| trial | rung 1 (offline) | selection (2 seeds) | parameters |") == 2
    assert lines.count("| 1 | 0.100 | – | `discriminator.lr`=0.5, `actor_lr`=0.25 |") == 1
    assert "| 1 | 0.250 | – | `discriminator.lr`=0.5, `actor_lr`=0.25 |" in lines


def test_a_trial_without_a_score_leaves_the_next_trials_lines(
        protocol: halving.HalvingProtocol) -> None:
    """bc's reference has no score yet: its panel still draws trial 1's point."""
    from matplotlib.figure import Figure

    saved: list[Figure] = []
    original = Figure.savefig

    def savefig(self: Figure, *args: Any, **kwargs: Any) -> None:
        saved.append(self)
        original(self, *args, **kwargs)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(Figure, "savefig", savefig)
        halving_report.rungs_png(protocol, _states(protocol))
    (figure,) = saved
    assert [axes.get_title() for axes in figure.axes] == ["ddpg-her-bc", "bc"]
    (line,) = figure.axes[1].get_lines()
    assert (list(line.get_xdata()), list(line.get_ydata()), line.get_color()) == \
        ([0], [0.25], "tab:blue")


def test_a_report_under_another_protocol_names_the_state_file(
        tmp_path: Path, protocol: halving.HalvingProtocol) -> None:
    """A state written under another protocol file is refused, naming that state file
    and both files' digests."""
    states = _states(protocol)
    states["bc"]["protocol"] = {**protocol.record(), "file": "other.toml",
                                "sha256_12": "0123456789ab"}
    _write(tmp_path / "runs", states)
    with pytest.raises(halving_search.HalvingStateError) as info:
        halving_report.report(protocol, runs_dir=tmp_path / "runs",
                              out_dir=tmp_path / "report")
    assert str(info.value) == (
        f"{halving_search.state_path(tmp_path / 'runs', 'bc')}: this search was run under "
        f"other.toml (sha256 0123456789ab), not {protocol.path} (sha256 {protocol.digest}); "
        "use another --out")

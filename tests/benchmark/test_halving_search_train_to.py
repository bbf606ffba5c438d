"""``train_to`` (benchmark/tune/halving_search.py) reads and trains the run directory it is
given, and no other: its status, its curve before training (to skip a run already at the
rung) and after (the curve it returns). Another run's files would score the wrong run."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from benchmark.tune import halving_search


class _Record:
    def __init__(self, env_steps: int, success_rate: float) -> None:
        self.env_steps, self.success_rate = env_steps, success_rate


@pytest.mark.parametrize(("state", "reached", "trains"), [
    ("running", 100, True),  # short of the rung: trained, its curve read again
    ("running", 200, False),  # at the rung, short of the budget: read only
    ("done", 400, False),  # finished: read only
])
def test_train_to_reads_and_trains_only_its_own_directory(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, state: str, reached: int,
        trains: bool) -> None:
    import benchmark.run.directory
    import benchmark.run.train

    mine, other = tmp_path / "trial-0001" / "seed10000", tmp_path / "trial-0002" / "seed10000"
    curves = {mine: [_Record(s, 0.5) for s in range(0, reached + 1, 100)],
              other: [_Record(s, 1.0) for s in range(0, 401, 100)]}
    statuses = {mine: state, other: "done"}
    read: list[tuple[str, Any]] = []

    def read_curve(directory: Any) -> list[_Record]:
        read.append(("curve", directory))
        return list(curves[directory])

    def read_status(directory: Any) -> dict[str, str]:
        read.append(("status", directory))
        return {"state": statuses[directory]}

    def train_run(spec: Any, directory: Any, **kwargs: Any) -> None:
        read.append(("train", directory))
        curves[directory] = [_Record(s, 0.25) for s in range(0, 201, 100)]

    monkeypatch.setattr(benchmark.run.directory, "read_curve", read_curve)
    monkeypatch.setattr(benchmark.run.directory, "read_status", read_status)
    monkeypatch.setattr(benchmark.run.train, "train_run", train_run)

    class Spec:
        budget_env_steps = 400

    curve = halving_search.train_to(Spec(), mine, 200)
    assert {directory for _, directory in read} == {mine}
    if trains:
        assert [what for what, _ in read] == ["curve", "status", "train", "curve"]
        assert curve == [(0, 0.25), (100, 0.25), (200, 0.25)]
    else:
        assert [what for what, _ in read] == ["curve", "status"]
        assert curve == [(s, 0.5) for s in range(0, reached + 1, 100)]

"""The edges of benchmark/tune/protocol.py that the committed search spaces and the usual
fields do not reach: a wrong kind of seeds, objective or pruner kind and a missing sampler or
pruner table (each refusal naming the file and field), a deadline under a second away or
many hours away (the hours the worker prints), and the search-space table of a space with a
string choice, a whole-number float and an integer range (how each value is written)."""

from __future__ import annotations

import importlib.util
import time
from pathlib import Path
from typing import Any

import pytest

from benchmark.tune import protocol as tune_protocol
from benchmark.tune.protocol import ProtocolError
from tests.benchmark.test_tune_protocol_file import PROTOCOL, _file
from tests.benchmark.test_tune_protocol_workers import Study, _trial

pytestmark = pytest.mark.skipif(importlib.util.find_spec("optuna") is None,
                                reason="needs the 'tune' extra (optuna)")


@pytest.mark.parametrize(("old", "new", "message"), [
    ("seeds = [10000, 10001]", "seeds = 10000", ".seeds: expected list; got 10000"),
    ('objective = "auc"', "objective = 1", ".objective: expected str; got 1"),
    ("[sampler]", "[sampling]", ".sampler: missing (required)"),
    ("[pruner]", "[pruning]", ".pruner: missing (required)"),
    ('kind = "median"', "kind = 1", ".pruner.kind: expected str; got 1"),
])
def test_a_wrong_or_missing_field_is_refused_naming_the_file_and_field(
        tmp_path: Path, old: str, new: str, message: str) -> None:
    assert PROTOCOL.count(old) == 1
    path = _file(tmp_path, PROTOCOL.replace(old, new))
    with pytest.raises(ProtocolError) as error:
        tune_protocol.load_protocol(path)
    assert str(error.value) == f"{path}{message}"


@pytest.mark.parametrize(("price_s", "left_s", "out", "line"), [
    (None, 0.5, False, None),  # unpriced with half a second left: it may start
    (360_000.0, 180_000.0, True,
     "p: no trial started: priced 100.00 h, 50.00 h left (--max-hours)"),
])
def test_the_deadline_check_at_its_edges(monkeypatch: pytest.MonkeyPatch,
                                         price_s: float | None, left_s: float, out: bool,
                                         line: str | None) -> None:
    study = Study([] if price_s is None else [_trial(0, "COMPLETE", seconds=price_s)])
    monkeypatch.setattr(time, "time", lambda: 1_000_000.0)
    lines: list[str] = []
    assert tune_protocol._out_of_time(study, 3, 1_000_000.0 + left_s, lines.append, "p") is out
    assert lines == ([] if line is None else [line])


def _space(trial: Any) -> dict[str, Any]:
    return {"optimizer": trial.suggest_categorical("optimizer", ["Adam", "SGD"]),
            "clip": trial.suggest_float("clip", 1.0, 100.0, log=True),
            "layers": trial.suggest_int("layers", 1, 4),
            "tau": trial.suggest_float("tau", 0.5, 0.9)}


def test_the_table_writes_each_kind_of_value_as_it_is(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """A string choice keeps its case, a whole-number float reference is written as ``10``
    (``:g``), an integer range is linear; the references are those of this space."""
    import benchmark.tune.search

    def reference_params(method: str, space: Any = None) -> dict[str, Any]:
        assert (method, space) == ("ddpg-her-bc", _space)
        return {"optimizer": "Adam", "clip": 10.0, "layers": 2, "tau": 0.75}

    text = PROTOCOL.split("[methods.ddpg-her]")[0] + "[methods.ddpg-her-bc]\n"
    protocol = tune_protocol.load_protocol(_file(tmp_path, text))
    monkeypatch.setattr(tune_protocol, "search_space_for", lambda method: _space)
    monkeypatch.setattr(benchmark.tune.search, "reference_params", reference_params)
    rows = tune_protocol.search_space_table(protocol).splitlines()[7:]
    assert rows == ["| ddpg-her-bc | `optimizer` | {Adam, SGD} | choice | Adam |",
                    "| ddpg-her-bc | `clip` | [1, 100] | log | 10 |",
                    "| ddpg-her-bc | `layers` | [1, 4] | linear | 2 |",
                    "| ddpg-her-bc | `tau` | [0.5, 0.9] | linear | 0.75 |",
                    "| ddpg-her-bc | *4 parameters* | | | |"]

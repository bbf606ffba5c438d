"""The checkpoint file itself (benchmark/run/checkpoint.py), without a run: each refusal's
exact message (it names the file, what was found and what was expected), the plain data
:func:`to_plain` makes of a hand-made state, the time-based schedule on a fake clock, the
checkpointer of a run directory, and the configured time between checkpoints."""

from __future__ import annotations

import collections
import json
import os
import pickle
import zipfile
from collections.abc import Iterator
from datetime import date
from decimal import Decimal
from fractions import Fraction
from pathlib import Path, PurePosixPath
from typing import Any
from uuid import UUID

import numpy as np
import pytest
import torch
import torch.serialization
from torch.utils.serialization import config as torch_serialization_config

from benchmark.run.checkpoint import (
    CHECKPOINT_EVERY_ENV,
    CHECKPOINT_FORMAT,
    CHECKPOINT_SCHEMA_VERSION,
    CheckpointError,
    FileCheckpointer,
    from_plain,
    resolve_checkpoint_every_s,
    to_plain,
)
from benchmark.run.spec import config_digest, recorded_run_id
from tests.benchmark.test_checkpoints import RunsCode

ARRAY = "__numpy_array__"
SCALAR = "__numpy_scalar__"


class FakeClock:
    """Seconds that pass only when a test says so."""

    def __init__(self, now: float = 100.0) -> None:
        self.now = now

    def __call__(self) -> float:
        return self.now


def _hint(path: Path) -> str:
    return f"delete {path} and rerun the same command to restart this run from env step 0"


def _checkpointer(path: Path, **kwargs: Any) -> FileCheckpointer:
    return FileCheckpointer(path, run_id="run-a", config_digest="digest-a", **kwargs)


def _envelope(state: Any, **fields: Any) -> dict[str, Any]:
    return {"format": CHECKPOINT_FORMAT, "schema_version": CHECKPOINT_SCHEMA_VERSION,
            "run_id": "run-a", "config_digest": "digest-a", "state": state, **fields}


def _refusal(checkpointer: FileCheckpointer) -> str:
    with pytest.raises(CheckpointError) as refused:
        checkpointer.load()
    return str(refused.value)


# --- to_plain / from_plain -------------------------------------------------------------


def _assert_tensor(value: Any, dtype: torch.dtype, values: Any) -> None:
    assert type(value) is torch.Tensor
    assert value.dtype == dtype
    assert value.tolist() == values


def test_to_plain_makes_tagged_tensors_of_every_numpy_value_in_a_nested_state() -> None:
    weights = torch.tensor([1.5, -2.0])
    metadata = {"": {"version": 1}}
    module_state: collections.OrderedDict[str, Any] = collections.OrderedDict(
        [("w", weights), ("n", np.int64(3))])
    module_state._metadata = metadata  # type: ignore[attr-defined]
    legacy = np.random.RandomState(0).get_state(legacy=False)
    pcg = np.random.default_rng(7).bit_generator.state
    state = {
        "module": module_state,
        "array": np.array([[1, 2], [3, 4]], dtype=np.int16),
        "scalars": (np.float32(0.25), np.bool_(True), 3, 2.5, "name", None, False),
        "nested": [{"steps": np.int32(5)}, (np.float64(1.0),)],
        "legacy_rng": legacy,
        "pcg_rng": pcg,
    }

    plain = to_plain(state)

    assert type(plain) is dict
    assert list(plain) == ["module", "array", "scalars", "nested", "legacy_rng", "pcg_rng"]
    module = plain["module"]
    assert type(module) is collections.OrderedDict
    assert module._metadata is metadata
    assert list(module) == ["w", "n"]
    assert module["w"] is weights
    assert list(module["n"]) == [SCALAR]
    _assert_tensor(module["n"][SCALAR], torch.int64, 3)
    assert list(plain["array"]) == [ARRAY]
    _assert_tensor(plain["array"][ARRAY], torch.int16, [[1, 2], [3, 4]])
    scalars = plain["scalars"]
    assert type(scalars) is tuple and len(scalars) == 7
    _assert_tensor(scalars[0][SCALAR], torch.float32, 0.25)
    _assert_tensor(scalars[1][SCALAR], torch.bool, True)
    assert scalars[2:] == (3, 2.5, "name", None, False)
    assert [type(item) for item in scalars[2:]] == [int, float, str, type(None), bool]
    nested = plain["nested"]
    assert type(nested) is list and type(nested[1]) is tuple
    _assert_tensor(nested[0]["steps"][SCALAR], torch.int32, 5)
    _assert_tensor(nested[1][0][SCALAR], torch.float64, 1.0)
    assert list(plain["legacy_rng"]) == ["bit_generator", "state", "has_gauss", "gauss"]
    assert plain["legacy_rng"]["bit_generator"] == "MT19937"
    assert list(plain["legacy_rng"]["state"]) == ["key", "pos"]
    key = plain["legacy_rng"]["state"]["key"][ARRAY]
    assert key.dtype == torch.uint32 and key.shape == (624,)
    assert key.tolist() == legacy["state"]["key"].tolist()
    assert plain["legacy_rng"]["state"]["pos"] == 624
    assert plain["pcg_rng"] == pcg

    restored = from_plain(plain)
    assert type(restored["module"]) is collections.OrderedDict
    assert type(restored["module"]["n"]) is np.int64 and restored["module"]["n"] == 3
    assert restored["array"].dtype == np.int16
    assert restored["array"].tolist() == [[1, 2], [3, 4]]
    assert type(restored["scalars"][0]) is np.float32 and restored["scalars"][0] == 0.25
    assert type(restored["scalars"][1]) is np.bool_
    assert type(restored["nested"][1][0]) is np.float64
    rng = np.random.RandomState()
    rng.set_state(restored["legacy_rng"])
    assert rng.random() == np.random.RandomState(0).random()


def test_to_plain_shares_a_c_contiguous_writeable_array_and_copies_any_other() -> None:
    shared = np.arange(4.0)
    assert np.shares_memory(to_plain(shared)[ARRAY].numpy(), shared)

    strided = np.arange(8.0)[::2]
    tensor = to_plain(strided)[ARRAY]
    assert tensor.is_contiguous() and tensor.tolist() == [0.0, 2.0, 4.0, 6.0]
    assert not np.shares_memory(tensor.numpy(), strided)

    fortran = np.arange(6.0).reshape(2, 3).T  # F-contiguous, not C-contiguous
    tensor = to_plain(fortran)[ARRAY]
    assert tensor.is_contiguous() and tensor.stride() == (2, 1)
    assert tensor.tolist() == [[0.0, 3.0], [1.0, 4.0], [2.0, 5.0]]
    assert not np.shares_memory(tensor.numpy(), fortran)

    read_only = np.arange(3.0)
    read_only.flags.writeable = False
    tensor = to_plain(read_only)[ARRAY]
    assert tensor.tolist() == [0.0, 1.0, 2.0]
    assert not np.shares_memory(tensor.numpy(), read_only)


def test_to_plain_names_where_a_value_cannot_be_checkpointed() -> None:
    with pytest.raises(TypeError) as refused:
        to_plain({"a": [1, {2}]})
    assert str(refused.value) == (
        "state['a'][1]: a set cannot be checkpointed (data only: tensors, numpy arrays and "
        "scalars, dicts, lists, str, numbers, None)")

    with pytest.raises(TypeError) as refused:
        to_plain({"names": np.array(["x", "yz"])}, "run")
    assert str(refused.value) == (
        "run['names']: a numpy array of dtype <U2 cannot be checkpointed as a tensor")

    with pytest.raises(TypeError) as refused:  # a numpy scalar is named where it is too
        to_plain({"k": (np.str_("a"),)})
    assert str(refused.value) == (
        "state['k'][0]: a numpy array of dtype <U1 cannot be checkpointed as a tensor")


# --- the schedule and the checkpointer's parts ------------------------------------------


def test_due_counts_every_s_from_construction_save_and_load(tmp_path: Path) -> None:
    clock = FakeClock(100.0)
    saved: list[bool] = []
    checkpointer = _checkpointer(tmp_path / "checkpoint.pt", every_s=10.0, clock=clock,
                                 on_save=lambda: saved.append(checkpointer.path.exists()))
    assert checkpointer.on_save is not None

    def due_at(*times: float) -> list[bool]:
        """Whether a checkpoint is due at each of these clock readings."""
        due = []
        for now in times:
            clock.now = now
            due.append(checkpointer.due())
        return due

    assert due_at(100.0, 109.5, 110.0) == [False, False, True]  # 10 s from construction
    clock.now = 112.0
    checkpointer.save({"step": 1})
    assert saved == [True]  # called once, with the file in place
    assert due_at(112.0, 121.5, 122.0) == [False, False, True]  # 10 s from the save
    clock.now = 130.0
    assert checkpointer.load() == {"step": 1}
    assert due_at(130.0, 140.0) == [False, True]  # 10 s from the load
    assert saved == [True]

    never = _checkpointer(tmp_path / "other.pt", clock=clock)
    clock.now = 1e9
    assert not never.due()


def test_of_run_is_the_checkpoint_in_the_run_directory_with_its_recorded_identity(
        tmp_path: Path) -> None:
    record = {"spec": {"method": "ddpg-her", "task": "Reach", "seed": 3,
                       "budget_env_steps": 100},
              "method_config": {"batch_size": 8, "hidden_sizes": [8]},
              "provenance": {}}
    (tmp_path / "run.json").write_text(json.dumps(record))
    clock = FakeClock(5.0)

    checkpointer = FileCheckpointer.of_run(tmp_path, every_s=30.0, clock=clock)

    assert checkpointer.path == tmp_path / "checkpoint.pt"
    assert checkpointer.run_id == recorded_run_id(record)
    assert checkpointer.config_digest == config_digest(record["method_config"])
    assert checkpointer.every_s == 30.0
    assert checkpointer.clock is clock
    clock.now = 35.0
    assert checkpointer.due()

    default = FileCheckpointer.of_run(str(tmp_path))
    assert default.path == tmp_path / "checkpoint.pt"
    assert default.every_s is None and not default.due()


def test_the_time_between_checkpoints_defaults_and_refuses(monkeypatch) -> None:
    monkeypatch.delenv(CHECKPOINT_EVERY_ENV, raising=False)
    assert resolve_checkpoint_every_s() == 120.0
    assert resolve_checkpoint_every_s(0.5) == 0.5
    assert resolve_checkpoint_every_s(1) == 1.0
    assert type(resolve_checkpoint_every_s(1)) is float
    assert resolve_checkpoint_every_s(0) is None
    monkeypatch.setenv(CHECKPOINT_EVERY_ENV, " 0.25 ")
    assert resolve_checkpoint_every_s() == 0.25
    monkeypatch.setenv(CHECKPOINT_EVERY_ENV, "  ")
    assert resolve_checkpoint_every_s() == 120.0
    monkeypatch.setenv(CHECKPOINT_EVERY_ENV, "0")
    assert resolve_checkpoint_every_s() is None
    assert resolve_checkpoint_every_s(7.0) == 7.0

    monkeypatch.setenv(CHECKPOINT_EVERY_ENV, "often")
    with pytest.raises(ValueError) as refused:
        resolve_checkpoint_every_s()
    assert str(refused.value) == (
        "RAILBENCH_CHECKPOINT_EVERY_S='often': expected seconds (a number; 0 checkpoints at "
        "evaluations only)")
    for bad in (-1.0, float("inf"), float("nan")):
        with pytest.raises(ValueError) as refused:
            resolve_checkpoint_every_s(bad)
        assert str(refused.value) == f"checkpoint_every_s must be >= 0 seconds; got {bad}"


# --- reading: what is refused, and how -------------------------------------------------


def test_a_file_that_is_no_railbench_checkpoint_is_refused_naming_it(tmp_path: Path) -> None:
    path = tmp_path / "checkpoint.pt"
    checkpointer = _checkpointer(path)
    assert checkpointer.load() is None and not checkpointer.check()

    path.write_bytes(b"not a zip")
    assert _refusal(checkpointer) == (
        f"{path}: unreadable checkpoint (not a file torch.save wrote); {_hint(path)}")

    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("archive/other.txt", "hi")
    with pytest.raises(Exception) as torch_error:
        torch.load(path, weights_only=True, map_location="cpu")
    torch_line = str(torch_error.value).strip().splitlines()[0]
    assert torch_line and torch_line != "None"
    assert _refusal(checkpointer) == (
        f"{path}: unreadable checkpoint ({torch_line}); {_hint(path)}")

    not_ours = (f"{path}: unreadable checkpoint (not a railbench checkpoint file); "
                f"{_hint(path)}")
    for envelope in ([1, 2], _envelope({}, format="other"), {"state": {}}):
        torch.save(envelope, path)
        assert _refusal(checkpointer) == not_ours
        with pytest.raises(CheckpointError) as refused:
            checkpointer.check()
        assert str(refused.value) == not_ours


def test_another_schema_or_run_is_refused_naming_both(tmp_path: Path) -> None:
    path = tmp_path / "checkpoint.pt"
    checkpointer = _checkpointer(path)
    torch.save(_envelope({}, schema_version=1), path)
    assert _refusal(checkpointer) == (
        f"{path}: checkpoint schema_version 1; this railbench reads 2; {_hint(path)}")
    torch.save({"format": CHECKPOINT_FORMAT}, path)
    assert _refusal(checkpointer) == (
        f"{path}: checkpoint schema_version None; this railbench reads 2; {_hint(path)}")
    torch.save(_envelope({}, run_id="run-b", config_digest="digest-b"), path)
    assert _refusal(checkpointer) == (
        f"{path}: checkpoint of run run-b (config digest-b), not of this run run-a "
        f"(config digest-a); {_hint(path)}")


def test_a_checkpoint_holding_code_is_refused_even_where_torch_defaults_to_full_pickles(
        tmp_path: Path, monkeypatch) -> None:
    # torch.load unpickles in full where weights_only is not passed and this is set.
    monkeypatch.setenv("TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD", "1")
    marker = tmp_path / "code-ran"
    path = tmp_path / "checkpoint.pt"
    torch.save(_envelope({"policy": RunsCode(marker)}), path)
    expected = (f"{path}: refused unread, not a data-only railbench checkpoint (it names "
                f"builtins.exec; loading it could run code); {_hint(path)}")
    checkpointer = _checkpointer(path)
    assert _refusal(checkpointer) == expected
    with pytest.raises(CheckpointError) as refused:
        checkpointer.check()
    assert str(refused.value) == expected
    assert not marker.exists()


@pytest.mark.parametrize("objects, shown", [
    ([date(2020, 1, 1)], "datetime.date"),
    ([date(2020, 1, 1), Decimal("1"), Fraction(1, 2), UUID(int=1)],
     "datetime.date, decimal.Decimal, fractions.Fraction, uuid.UUID"),
    ([date(2020, 1, 1), Decimal("1"), Fraction(1, 2), UUID(int=1), PurePosixPath("a")],
     "datetime.date, decimal.Decimal, fractions.Fraction, pathlib.PurePosixPath ..."),
])
def test_a_refusal_names_the_first_four_globals_in_order(
        tmp_path: Path, objects: list[Any], shown: str) -> None:
    path = tmp_path / "checkpoint.pt"
    torch.save(_envelope({"items": objects}), path)
    assert _refusal(_checkpointer(path)) == (
        f"{path}: refused unread, not a data-only railbench checkpoint (it names {shown}; "
        f"loading it could run code); {_hint(path)}")


def test_a_refusal_without_the_globals_shows_the_readers_reason(
        tmp_path: Path, monkeypatch) -> None:
    path = tmp_path / "checkpoint.pt"
    torch.save(_envelope({"when": date(2020, 1, 1)}), path)

    def scan_fails(_path: Any) -> list[str]:
        raise RuntimeError("cannot scan")

    monkeypatch.setattr(torch.serialization, "get_unsafe_globals_in_checkpoint", scan_fails)
    message = _refusal(_checkpointer(path))
    assert message.startswith(
        f"{path}: refused unread, not a data-only railbench checkpoint (Unsupported global: "
        "GLOBAL datetime.date was not an allowed global by default. Please use ")
    assert message.endswith(f"if you trust this class/function.; loading it could run code); "
                            f"{_hint(path)}")
    assert "\n" not in message and "WeightsUnpickler" not in message


def test_the_readers_reason_is_its_first_weights_unpickler_line_else_its_first_line(
        tmp_path: Path) -> None:
    path = tmp_path / "checkpoint.pt"
    torch.save(_envelope({}), path)  # names no unsafe global
    checkpointer = _checkpointer(path)
    refusal = (f"{path}: refused unread, not a data-only railbench checkpoint "
               "({}; loading it could run code); " + _hint(path))

    error = pickle.UnpicklingError(
        "Weights only load failed.\n\tWeightsUnpickler error:  Unsupported operand 7 \n"
        "then: WeightsUnpickler error: second")
    assert str(checkpointer._refuse_unsafe(error)) == refusal.format("Unsupported operand 7 ")
    error = pickle.UnpicklingError("\n  the first line  \nthe second line")
    assert str(checkpointer._refuse_unsafe(error)) == refusal.format("the first line  ")
    assert str(checkpointer._refuse_unsafe(pickle.UnpicklingError())) == refusal.format(
        "UnpicklingError")
    missing = _checkpointer(tmp_path / "missing.pt")  # cannot be scanned
    assert str(missing._refuse_unsafe(pickle.UnpicklingError("bad"))) == (
        f"{missing.path}: refused unread, not a data-only railbench checkpoint (bad; loading "
        f"it could run code); {_hint(missing.path)}")


def test_a_weights_unpickler_refusal_reaches_the_message(tmp_path: Path, monkeypatch) -> None:
    path = tmp_path / "checkpoint.pt"
    torch.save(_envelope({}), path)

    def refuses(*args: Any, **kwargs: Any) -> Any:
        raise pickle.UnpicklingError("the reader's refusal\nsecond line")

    monkeypatch.setattr(torch, "load", refuses)
    assert _refusal(_checkpointer(path)) == (
        f"{path}: refused unread, not a data-only railbench checkpoint (the reader's "
        f"refusal; loading it could run code); {_hint(path)}")


# --- reading: where the tensors go ------------------------------------------------------


def _mapped(path: Path) -> bool:
    with open("/proc/self/maps") as maps:
        return str(path) in maps.read()


@pytest.fixture
def loads(monkeypatch) -> Iterator[list[Any]]:
    """What each torch.load returned, kept alive (so a mapped file stays mapped)."""
    if not os.path.exists("/proc/self/maps"):
        pytest.skip("needs /proc/self/maps")
    results: list[Any] = []
    load = torch.load

    def keeping(*args: Any, **kwargs: Any) -> Any:
        results.append(load(*args, **kwargs))
        return results[-1]

    monkeypatch.setattr(torch, "load", keeping)
    yield results


def test_check_maps_the_tensors_and_load_reads_them(tmp_path: Path, loads) -> None:
    path = (tmp_path / "checkpoint.pt").resolve()
    checkpointer = _checkpointer(path)
    checkpointer.save({"weights": torch.arange(1024.0), "array": np.arange(512)})
    assert not _mapped(path)

    # torch's own default for an unset mmap, off and on: only an explicit True maps, and
    # only an explicit False reads.
    with torch_serialization_config.patch({"load.mmap": False}):
        assert checkpointer.check()
    assert len(loads) == 1 and _mapped(path)
    loads.clear()
    assert not _mapped(path)

    with torch_serialization_config.patch({"load.mmap": True}):
        state = checkpointer.load()
    assert len(loads) == 1 and not _mapped(path)
    assert state["weights"].tolist() == list(range(1024))
    assert state["array"].tolist() == list(range(512))


def test_tensors_saved_on_another_device_load_onto_the_cpu(tmp_path: Path, monkeypatch) -> None:
    path = tmp_path / "checkpoint.pt"
    checkpointer = _checkpointer(path)
    with monkeypatch.context() as patch:  # a file a GPU run wrote
        patch.setattr(torch.serialization, "location_tag", lambda storage: "cuda:0")
        checkpointer.save({"weights": torch.tensor([1.0, 2.0])})
    assert checkpointer.check()
    weights = checkpointer.load()["weights"]
    assert weights.device == torch.device("cpu") and weights.tolist() == [1.0, 2.0]

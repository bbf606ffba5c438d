"""Optional extras: a command that needs a missing one exits 2 with one line naming it.

The extras are made absent by putting None in ``sys.modules`` for their module (an import
then fails as if it were not installed), whether or not they are installed here.
"""

from __future__ import annotations

import sys
import tomllib
from pathlib import Path

import pytest

from benchmark.cli import main
from benchmark.common import extras

REPO = Path(__file__).resolve().parent.parent.parent


def _absent(monkeypatch, *modules: str) -> None:
    for module in modules:
        monkeypatch.setitem(sys.modules, module, None)


def _one_line_error(capsys, extra: str) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert f"optional extra {extra!r}" in err
    assert f'pip install -c constraints.txt -e ".[{extra}]"' in err
    return err


def test_every_extra_of_the_project_is_known() -> None:
    declared = tomllib.loads((REPO / "pyproject.toml").read_text())["project"][
        "optional-dependencies"]
    known = {extra for extra, _ in extras.EXTRAS.values()}
    assert set(declared) - {"dev"} <= known, "add the new extra to benchmark/common/extras.py"


def test_require_extra_names_the_extra_and_its_install_command(monkeypatch) -> None:
    _absent(monkeypatch, "optuna")
    with pytest.raises(extras.MissingExtraError) as error:
        extras.require_extra("optuna")
    message = str(error.value)
    assert message == ("this needs the optional extra 'tune' (hyper-parameter tuning), which "
                       "is not installed (no module 'optuna'): "
                       'pip install -c constraints.txt -e ".[tune]"')
    assert error.value.extra == "tune" and error.value.name == "optuna"
    assert extras.require_extra("json", "dev").__name__ == "json"  # an installed module
    with pytest.raises(ValueError, match="no optional extra provides 'nothing_here'"):
        extras.require_extra("nothing_here")


def test_missing_extra_recognises_only_the_extras_modules() -> None:
    found = extras.missing_extra(ModuleNotFoundError("no", name="gymnasium_robotics.envs"))
    assert found is not None and found.extra == "fetch"
    assert extras.missing_extra(ModuleNotFoundError("no", name="numpyy")) is None
    assert extras.missing_extra(ValueError("x")) is None


def test_tune_without_optuna(monkeypatch, capsys, tmp_path: Path) -> None:
    _absent(monkeypatch, "optuna")
    code = main(["tune", "--method", "rail", "--task", "Push", "--demos", "expert",
                 "--out", str(tmp_path / "tuning"), "--quiet"])
    assert code == 2
    assert _one_line_error(capsys, "tune").startswith("railbench tune: error: ")


def test_parity_without_gymnasium_robotics(monkeypatch, capsys, tmp_path: Path) -> None:
    _absent(monkeypatch, "gymnasium_robotics")
    assert main(["report", "parity", "--quick", "--out", str(tmp_path)]) == 2
    assert _one_line_error(capsys, "fetch").startswith("railbench report parity: error: ")
    assert list(tmp_path.iterdir()) == []  # nothing measured, nothing written


def test_fetch_tasks_without_gymnasium_robotics(monkeypatch, capsys, tmp_path: Path) -> None:
    _absent(monkeypatch, "gymnasium_robotics")
    monkeypatch.setenv("RAILBENCH_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "run"
    assert main(["train", "--method", "ddpg-her", "--task", "FetchPush-v4", "--steps", "100",
                 "--out", str(out), "--quiet"]) == 2
    assert "the env of FetchPush-v4" in _one_line_error(capsys, "fetch")
    assert not out.exists()  # refused before a run directory was made
    assert main(["study", "run", str(REPO / "ablations" / "fetch-crosscheck.toml"), "--out",
                 str(tmp_path / "study"), "--quiet"]) == 2
    assert _one_line_error(capsys, "fetch").startswith("railbench study run: error: ")
    assert main(["demos", "generate", "--task", "FetchPickAndPlace-v4", "--level", "poor",
                 "--episodes", "2", "--out", str(tmp_path / "d.npz"), "--quiet"]) == 2
    assert _one_line_error(capsys, "fetch").startswith("railbench demos generate: error: ")


def test_the_ray_executor_without_ray(monkeypatch) -> None:
    from benchmark.study.executors import make_executor

    _absent(monkeypatch, "ray")
    with pytest.raises(extras.MissingExtraError, match=r"extra 'ray' .*\.\[ray\]"):
        make_executor("ray", workers=1)


def test_a_postgresql_storage_without_psycopg(monkeypatch, capsys, tmp_path: Path) -> None:
    pytest.importorskip("optuna", reason="needs the 'tune' extra (optuna)")
    from benchmark.tune.study import open_storage, rdb_url

    _absent(monkeypatch, "psycopg")
    with pytest.raises(extras.MissingExtraError, match=r"extra 'cluster' .*\.\[cluster\]"):
        open_storage("postgresql://railbench@127.0.0.1:9/tuning")
    assert rdb_url("sqlite:///x.db") == "sqlite:///x.db"  # other URLs need no psycopg
    out = tmp_path / "runs"
    code = main(["tune", "work", "--protocol", str(REPO / "ablations" / "tuning-equal-2026.toml"),
                 "--storage", "postgresql://railbench@127.0.0.1:9/tuning", "--out", str(out)])
    assert code == 2
    assert _one_line_error(capsys, "cluster").startswith("railbench tune: error: ")
    assert not out.exists()  # refused before anything was run

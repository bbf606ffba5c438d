"""What benchmark/run/train.py checks and says around a run, without training: a
non-finite loss fails the run naming every such diagnostic, code no commit holds is refused
(listing at most five files) unless allowed by argument or environment, the line a resumed
run prints (how old its checkpoint is, in seconds, minutes or hours), and the demonstrations
a run loads with their measured quality (the dataset cache stubbed)."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from benchmark.common import provenance
from benchmark.core.evaluation import EvaluationRecord
from benchmark.demos import datasets
from benchmark.run.spec import RunSpec
from benchmark.run.train import (
    ALLOW_DIRTY_ENV,
    NonFiniteLossError,
    UncommittedCodeError,
    check_code_committed,
    check_finite_losses,
    load_demos,
    resume_message,
)


def _record(**diagnostics: float) -> EvaluationRecord:
    return EvaluationRecord(env_steps=700, success_rate=0.5, mean_return=-1.0,
                            mean_final_distance=0.1, wall_s=1.0, episodes=2,
                            diagnostics=diagnostics)


# ----- non-finite losses ---------------------------------------------------------------------
def test_every_non_finite_loss_is_named_sorted_with_the_env_step() -> None:
    with pytest.raises(NonFiniteLossError) as error:
        check_finite_losses(_record(critic_loss=math.nan, q_mean=math.nan, loss=-math.inf,
                                    actor_loss=1.0, bc_loss=math.inf))
    assert str(error.value) == "non-finite bc_loss, critic_loss, loss at env step 700"
    assert isinstance(error.value, RuntimeError)


def test_finite_losses_and_non_finite_other_diagnostics_pass() -> None:
    check_finite_losses(_record(critic_loss=1e300, loss=-2.0, q_mean=math.nan,
                                grad_norm=math.inf))
    check_finite_losses(_record())


# ----- uncommitted code ----------------------------------------------------------------------
@pytest.fixture
def changed(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """The files git would list as differing from the commit (none until a test adds them),
    and no ALLOW_DIRTY_ENV."""
    files: list[str] = []
    monkeypatch.setattr(provenance, "uncommitted_code", lambda: files)
    monkeypatch.delenv(ALLOW_DIRTY_ENV, raising=False)
    return files


def _refusal(shown: str) -> str:
    return (f"the code that decides a run's numbers differs from the commit ({shown}); commit "
            "it first so the run can be reproduced, or pass --allow-dirty (or set "
            "RAILBENCH_ALLOW_DIRTY=1; the run then records the diff's hash and the tables "
            "mark it)")


@pytest.mark.parametrize("count, shown", [
    (1, "f0.py"),
    (5, "f0.py, f1.py, f2.py, f3.py, f4.py"),
    (6, "f0.py, f1.py, f2.py, f3.py, f4.py and 1 more"),
    (8, "f0.py, f1.py, f2.py, f3.py, f4.py and 3 more"),
])
def test_uncommitted_code_is_refused_naming_at_most_five_files(changed: list[str], count: int,
                                                               shown: str) -> None:
    changed += [f"f{i}.py" for i in range(count)]
    with pytest.raises(UncommittedCodeError) as error:
        check_code_committed()
    assert str(error.value) == _refusal(shown)
    with pytest.raises(UncommittedCodeError):
        check_code_committed(False)


@pytest.mark.parametrize("value, refused", [
    (None, True), ("", True), ("0", True), ("1", False), ("yes", False), ("00", False)])
def test_the_environment_allows_uncommitted_code_unless_empty_or_0(
        changed: list[str], monkeypatch: pytest.MonkeyPatch, value: str | None,
        refused: bool) -> None:
    changed.append("benchmark/core/ddpg.py")
    if value is not None:
        monkeypatch.setenv(ALLOW_DIRTY_ENV, value)
    if refused:
        with pytest.raises(UncommittedCodeError, match=r"\(benchmark/core/ddpg\.py\)"):
            check_code_committed()
    else:
        check_code_committed()
    check_code_committed(True)  # the argument decides over the environment
    monkeypatch.setenv(ALLOW_DIRTY_ENV, "1")
    with pytest.raises(UncommittedCodeError):
        check_code_committed(False)


def test_allowed_code_is_not_even_compared(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse() -> list[str]:
        raise AssertionError("git asked")

    monkeypatch.setattr(provenance, "uncommitted_code", refuse)
    monkeypatch.setenv(ALLOW_DIRTY_ENV, "1")
    check_code_committed()
    check_code_committed(True)


def test_a_clean_tree_or_no_git_is_not_refused(changed: list[str],
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    check_code_committed()
    monkeypatch.setattr(provenance, "uncommitted_code", lambda: None)
    check_code_committed()


# ----- the resume line -----------------------------------------------------------------------
@pytest.mark.parametrize("age_s, shown", [
    (0.0, "0 s"), (42.4, "42 s"), (89.4, "89 s"), (89.9, "90 s"), (90.0, "2 min"),
    (150.0, "2 min"), (600.0, "10 min"), (5399.0, "90 min"), (5400.0, "1.5 h"),
    (5580.5, "1.6 h"), (7200.0, "2.0 h"), (90_000.0, "25.0 h")])
def test_the_resume_line_says_how_old_the_checkpoint_is(age_s: float, shown: str) -> None:
    assert resume_message("seed3-500", 2, 400, age_s) == (
        f"resuming seed3-500: segment 2, from env step 400, checkpoint written {shown} ago")


def test_the_resume_line_without_an_age_says_none() -> None:
    assert resume_message("run", 5, 0, None) == "resuming run: segment 5, from env step 0"


# ----- demonstrations ------------------------------------------------------------------------
def test_a_run_without_demonstrations_loads_none(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(datasets, "get_or_generate", None)  # not called
    spec = RunSpec(method="ddpg-her", task="Reach", seed=0, budget_env_steps=100)
    assert load_demos(spec) == (None, {})
    assert load_demos(spec, progress=True) == (None, {})


@pytest.mark.parametrize("progress", [False, True])
def test_a_runs_demonstrations_come_with_their_quality_file_and_checksum(
        monkeypatch: pytest.MonkeyPatch, progress: bool) -> None:
    calls: list[tuple[Any, ...]] = []
    quality = {"success_rate": 0.25, "episodes": 7}
    dataset = SimpleNamespace(quality=quality, checksum="c" * 64)

    def get_or_generate(*args: Any, **kwargs: Any) -> Any:
        calls.append((args, kwargs))
        return SimpleNamespace(dataset=dataset, path=Path("/cache/demos.npz"))

    monkeypatch.setattr(datasets, "get_or_generate", get_or_generate)
    spec = RunSpec(method="rail", task="Push", seed=4, budget_env_steps=100,
                   demo_level="poor", demo_episodes=7, demo_seed=11)
    demos, measured = load_demos(spec, progress=progress)
    assert demos is dataset
    assert measured == {"success_rate": 0.25, "episodes": 7, "path": "/cache/demos.npz",
                        "checksum_sha256": "c" * 64}
    assert quality == {"success_rate": 0.25, "episodes": 7}  # the dataset's own untouched
    assert calls == [(("Push", "poor", 7, 11), {"progress": progress})]


def test_demonstrations_load_without_a_progress_bar_by_default(
        monkeypatch: pytest.MonkeyPatch) -> None:
    seen: list[bool] = []

    def get_or_generate(*args: Any, progress: bool) -> Any:
        seen.append(progress)
        return SimpleNamespace(dataset=SimpleNamespace(quality={}, checksum="0"), path="p")

    monkeypatch.setattr(datasets, "get_or_generate", get_or_generate)
    load_demos(RunSpec(method="rail", task="Push", seed=0, budget_env_steps=100,
                       demo_level="expert"))
    assert seen == [False]

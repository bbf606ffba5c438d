"""The mutation report cannot go stale (issue 45): each module's results record the hash of
the file that was mutation-tested; one whose file differs now (or moved, or whose run
recorded no hash) is marked stale, and the report gives its numbers only as of that run."""

from __future__ import annotations

import copy
import hashlib
import json
from pathlib import Path
from typing import Any

import pytest

from benchmark.measure import mutation_report as mr

REFRESH = "python -m benchmark.measure.mutation_report render --refresh-staleness"


def unmarked_changes(results: dict[str, Any], root: Path = mr.ROOT) -> list[str]:
    """Each entry whose file (under ``root``) is not the one its results are of (hash
    differs, none recorded, or no file) and that is not marked stale: what to run."""
    names = {target.key: target.name for target in mr.TARGETS}
    problems = []
    for path, entry in results["modules"].items():
        file = root / mr.file_of(path)  # a second target of a file: "path::part"
        now = hashlib.sha256(file.read_bytes()).hexdigest() if file.is_file() else None
        if (now is not None and entry.get("sha256") == now) or entry.get("stale"):
            continue
        why = ("is no file any more" if now is None else "has no recorded hash"
               if not entry.get("sha256") else "differs from the hash recorded by its run")
        name = entry.get("module") or names.get(path)
        rerun = f"`nox -s mutation -- --module {name}`" if name else "`nox -s mutation`"
        module = f"{name} ({path})" if name else path
        problems.append(f"{module} {why} and is not marked stale: rerun {rerun}, or mark it "
                        f"stale without mutmut: `{REFRESH}`")
    return problems


def test_every_module_of_the_committed_report_is_current_or_marked_stale() -> None:
    problems = unmarked_changes(mr.load_results())
    assert not problems, "\n".join(problems)


def test_the_committed_report_is_the_rendering_of_the_committed_results() -> None:
    rendered = mr.render(mr.load_results(), mr.load_equivalents())
    assert mr.REPORT.read_text(encoding="utf-8") == rendered, (
        f"results/audit/{mr.REPORT.name} is not rendered from the committed results: "
        f"`{REFRESH}`")


def _current_metrics_entry() -> dict[str, Any]:
    """report/metrics's committed entry alone, made current (its file's hash now)."""
    path = next(t.path for t in mr.TARGETS if t.name == "report/metrics")
    entry = copy.deepcopy(mr.load_results()["modules"][path])
    entry.pop("stale", None)
    entry["sha256"] = hashlib.sha256((mr.ROOT / path).read_bytes()).hexdigest()
    return {"modules": {path: entry}}


def test_the_check_fails_on_a_changed_hash_naming_module_and_command() -> None:
    results = _current_metrics_entry()
    assert not unmarked_changes(results)  # current: passes
    path = next(t.path for t in mr.TARGETS if t.name == "report/metrics")
    results["modules"][path]["sha256"] = "0" * 64  # planted: the file changed since
    (problem,) = unmarked_changes(results)
    assert problem.startswith("report/metrics (benchmark/report/metrics.py) differs")
    assert "`nox -s mutation -- --module report/metrics`" in problem


def test_the_check_fails_on_a_stale_entry_whose_marking_is_removed() -> None:
    committed = mr.load_results()["modules"]
    stale = [path for path, entry in committed.items() if entry.get("stale")]
    if stale:  # a committed stale entry, alone
        results = {"modules": {stale[0]: copy.deepcopy(committed[stale[0]])}}
    else:  # every module current: make one stale as a changed file would
        results = _current_metrics_entry()
        stale = ["benchmark/report/metrics.py"]
        results["modules"][stale[0]]["sha256"] = "0" * 64
        results["modules"][stale[0]]["stale"] = {"reason": mr.CHANGED, "last_commit": None}
    assert not unmarked_changes(results)
    del results["modules"][stale[0]]["stale"]  # planted: the marking removed
    (problem,) = unmarked_changes(results)
    assert f"({stale[0]})" in problem and "nox -s mutation" in problem


def test_a_moved_module_is_stale_and_needs_its_marking() -> None:
    results = {"modules": {"benchmark/runs.py": {"sha256": "0" * 64, "survivors": []}}}
    (problem,) = unmarked_changes(results)
    assert "is no file any more" in problem and "`nox -s mutation`" in problem
    mr.mark_staleness(results, commit_of=lambda path: None)
    assert results["modules"]["benchmark/runs.py"]["stale"] == {"reason": mr.MOVED,
                                                                 "last_commit": None}
    assert not unmarked_changes(results)


# --- marking -------------------------------------------------------------------------------


def _tree(tmp_path: Path) -> dict[str, Any]:
    """Four modules under tmp_path: one as tested, one changed since, one whose run recorded
    no hash, one moved away."""
    def entry(**fields: Any) -> dict[str, Any]:
        counts = {mr.KILLED: 9, mr.SURVIVED: 1, mr.UNTESTED: 0, mr.TIMEOUT: 0, mr.OTHER: 0}
        return {"scope": "the whole module", "tests": ["tests/t.py"], "counts": counts,
                "survivors": ["f: a -> b"], "seconds": 60.0, "run": "fresh",
                "date": "2026-01-01", **fields}

    (tmp_path / "pkg").mkdir()
    for name in ("same", "changed", "unverified"):
        (tmp_path / "pkg" / f"{name}.py").write_text(f"X = '{name}'\n")
    tested = mr.module_sha256("pkg/same.py", tmp_path)
    assert tested == hashlib.sha256(b"X = 'same'\n").hexdigest()
    return {"modules": {
        "pkg/same.py": entry(sha256=tested, stale={"reason": mr.CHANGED, "last_commit": "old"}),
        "pkg/changed.py": entry(sha256=hashlib.sha256(b"X = 'before'\n").hexdigest()),
        "pkg/unverified.py": entry(),
        "pkg/moved.py": entry(sha256=tested)}}


def test_marking_names_the_last_commit_or_says_the_code_changed_outside_git(
        tmp_path: Path) -> None:
    results = _tree(tmp_path)
    mr.mark_staleness(results, tmp_path, commit_of=lambda path: "abc1234")
    modules = results["modules"]
    assert "stale" not in modules["pkg/same.py"]  # current again: the old mark dropped
    assert modules["pkg/changed.py"]["stale"] == {"reason": mr.CHANGED, "last_commit": "abc1234"}
    assert modules["pkg/unverified.py"]["stale"]["reason"] == mr.UNVERIFIED
    assert modules["pkg/moved.py"]["stale"]["reason"] == mr.MOVED
    labels = {path: mr.stale_label(entry) for path, entry in modules.items()}
    assert labels == {
        "pkg/same.py": None, "pkg/changed.py": "stale since abc1234",
        "pkg/unverified.py": "stale: unverified (the run recorded no hash; the file was last "
                             "changed in abc1234)",
        "pkg/moved.py": "stale (file moved or removed since the run; abc1234)"}
    # outside a git checkout: git names no commit
    assert mr.last_commit("pkg/changed.py", tmp_path) is None
    mr.mark_staleness(results, tmp_path)
    assert mr.stale_label(modules["pkg/changed.py"]) == "stale (code changed since the run)"
    assert mr.stale_label(modules["pkg/moved.py"]) == \
        "stale (file moved or removed since the run)"
    assert mr.stale_label(modules["pkg/unverified.py"]) == \
        "stale: unverified (the run recorded no hash)"


def test_a_committed_module_names_the_commit_that_last_touched_it() -> None:
    if not (mr.ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    commit = mr.last_commit("benchmark/measure/mutation_report.py")
    assert commit is not None
    assert len(commit) >= 7 and all(c in "0123456789abcdef" for c in commit)


# --- the report ----------------------------------------------------------------------------


def test_a_stale_modules_numbers_are_only_given_as_of_its_last_run() -> None:
    target = next(t for t in mr.TARGETS if t.name == "report/metrics")
    counts = {mr.KILLED: 232, mr.SURVIVED: 2, mr.UNTESTED: 0, mr.TIMEOUT: 0, mr.OTHER: 0}
    entry = {"module": target.name, "scope": "the whole module", "tests": list(target.tests),
             "counts": counts, "survivors": ["auc: a -> b", "auc: c -> d"], "seconds": 120.0,
             "run": "incremental", "date": "2026-12-18", "sha256": "0" * 64,
             "stale": {"reason": mr.CHANGED, "last_commit": "e77d6cb"}}
    results = {"mutmut": "3.10.0", "modules": {target.path: entry}}
    text = mr.render(results, {target.path: {"auc: a -> b": "same area"}})
    row = next(line for line in text.splitlines() if line.startswith(f"| `{target.path}`"))
    assert "234" not in row and "232" not in row  # no number in the table of current ones
    assert "stale: see *Not current*" in row
    assert "Modules: 0 current, 1 stale," in text
    stale_section = text.split("## Not current: stale modules")[1].split("\n## ")[0]
    (stale_row,) = [line for line in stale_section.splitlines()
                    if line.startswith(f"| `{target.path}`")]
    assert ("| stale since e77d6cb | as of the last run (incremental 2026-12-18), before the "
            "module changed: 234 mutants, 232 killed, 2 survived (1 equivalent, 1 "
            "unexplained)") in stale_row
    assert "`nox -s mutation -- --module report/metrics`" in stale_row
    unexplained = text.split("## Unexplained survivors")[1].split("\n## ")[0]
    assert (f"- `{target.path}` (as of the last run, before the module changed): "
            "`auc: c -> d`") in unexplained
    assert "None." not in unexplained
    # the same entry, current: its numbers in the table and no stale section
    del entry["stale"]
    current = mr.render(results, {target.path: {"auc: a -> b": "same area"}})
    row = next(line for line in current.splitlines() if line.startswith(f"| `{target.path}`"))
    assert "| 234 | 232 | 2 | 1 | 1 |" in row and "## Not current" not in current


def test_a_moved_modules_entry_is_reported_stale_with_its_old_numbers() -> None:
    counts = {mr.KILLED: 5, mr.SURVIVED: 0, mr.UNTESTED: 0, mr.TIMEOUT: 0, mr.OTHER: 0}
    results = {"modules": {"benchmark/runs.py": {
        "scope": "the whole module", "tests": ["tests/benchmark/test_runs.py"],
        "counts": counts, "survivors": [], "seconds": 6.0, "run": "fresh",
        "date": "2026-12-01", "stale": {"reason": mr.MOVED, "last_commit": None}}}}
    text = mr.render(results, {})
    stale_section = text.split("## Not current: stale modules")[1]
    assert ("| `benchmark/runs.py` | stale (file moved or removed since the run) | as of the "
            "last run (fresh 2026-12-01), before the module changed: 5 mutants") in stale_section
    assert f"Modules: 0 current, 1 stale, {len(mr.TARGETS)} not run yet." in text
    unexplained = text.split("## Unexplained survivors")[1].split("\n## ")[0]
    assert "None (the stale modules' as of their last run, not as they are now)." in unexplained


# --- writing: a run records the hash; --refresh-staleness marks without mutmut ------------


@pytest.fixture
def scratch_files(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setattr(mr, "RESULTS", tmp_path / "mutation.json")
    monkeypatch.setattr(mr, "REPORT", tmp_path / "mutation.md")
    monkeypatch.setattr(mr, "WORK", tmp_path / "work")
    return tmp_path


def test_a_run_records_the_hash_of_the_tested_copy(scratch_files: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    target = next(t for t in mr.TARGETS if t.name == "core/normalizer")

    def prepare(target: mr.Target, scratch: Path, incremental: bool) -> None:
        (scratch / target.path).parent.mkdir(parents=True)
        (scratch / target.path).write_bytes((mr.ROOT / target.path).read_bytes())

    counts = {mr.KILLED: 3, mr.SURVIVED: 0, mr.UNTESTED: 0, mr.TIMEOUT: 0, mr.OTHER: 0}
    monkeypatch.setattr(mr, "prepare_scratch", prepare)
    monkeypatch.setattr(mr, "run_mutmut", lambda target, scratch: 6.0)
    monkeypatch.setattr(mr, "read_results", lambda target, scratch: (dict(counts), []))
    monkeypatch.setattr(mr, "_mutmut_version", lambda: "3.10.0")
    mr.run([target.name], incremental=False)
    entry = json.loads(mr.RESULTS.read_text(encoding="utf-8"))["modules"][target.path]
    assert entry["sha256"] == hashlib.sha256((mr.ROOT / target.path).read_bytes()).hexdigest()
    assert entry["module"] == target.name and "stale" not in entry
    row = next(line for line in mr.REPORT.read_text(encoding="utf-8").splitlines()
               if line.startswith(f"| `{target.path}`"))
    assert "| 3 | 3 | 0 |" in row


def test_refresh_staleness_marks_and_rewrites_without_mutmut(
        scratch_files: Path, monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    monkeypatch.setattr(mr, "run_mutmut", lambda *a: pytest.fail("mutmut must not run"))
    target = next(t for t in mr.TARGETS if t.name == "core/replay")
    counts = {mr.KILLED: 4, mr.SURVIVED: 0, mr.UNTESTED: 0, mr.TIMEOUT: 0, mr.OTHER: 0}
    old = {"scope": "s", "tests": list(target.tests), "counts": counts, "survivors": [],
           "seconds": 6.0, "run": "fresh", "date": "2026-12-18"}
    mr.RESULTS.write_text(json.dumps({"mutmut": "3.10.0", "modules": {
        target.path: old, "benchmark/runs.py": old}}), encoding="utf-8")
    mr.main(["run", "--refresh-staleness"])
    modules = json.loads(mr.RESULTS.read_text(encoding="utf-8"))["modules"]
    assert modules[target.path]["stale"]["reason"] == mr.UNVERIFIED
    assert modules["benchmark/runs.py"]["stale"]["reason"] == mr.MOVED
    assert "sha256" not in modules[target.path]  # no hash invented for a past run
    assert not unmarked_changes({"modules": modules})
    report = mr.REPORT.read_text(encoding="utf-8")
    assert "Modules: 0 current, 2 stale," in report
    out = capsys.readouterr().out
    assert "0 of 2 module(s) current" in out
    assert f"{target.path}: stale: unverified" in out
    assert "nox -s mutation -- --module core/replay" in out
    with pytest.raises(SystemExit):
        mr.main(["run", "--refresh-staleness", "--module", "core/replay"])

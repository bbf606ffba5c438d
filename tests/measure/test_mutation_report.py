"""The mutation report's pure pieces: mutant descriptions, scope, the equivalence list
and what the report marks (equivalent, unexplained, stale)."""

from __future__ import annotations

from pathlib import Path

import pytest

from benchmark.measure import mutation_report as mr
from benchmark.measure import mutation_targets as mt


def test_mutant_names_and_descriptions() -> None:
    assert mr.readable_function("x_sample_her_transitions") == "sample_her_transitions"
    assert mr.readable_function("xǁEpisodeReplayBufferǁstore") == "EpisodeReplayBuffer.store"
    original = ["def f(x):", "    y = x + 1", "", "    return y"]
    mutant = ["def f(x):", "    y = x - 1", "    return y"]
    assert mr.describe("x_f", original, mutant) == "f: y = x + 1 -> y = x - 1"
    assert mr.describe("x_f", ["a = 1", "b = 2"], ["b = 2"]) == "f: a = 1 -> (nothing)"
    assert mr._numbered(["f: a -> b", "f: a -> b", "g: c -> d"]) == [
        "f: a -> b", "f: a -> b #2", "g: c -> d"]


def test_a_target_selects_its_functions() -> None:
    target = mr.Target("methods/gail", "benchmark/methods/gail.py", ("t.py",),
                       functions=("x_standardize", "xǁGAILǁ*"))
    assert target.dotted == "benchmark.methods.gail" and target.slug == "methods-gail"
    assert target.selects("benchmark.methods.gail.x_standardize__mutmut_3")
    assert target.selects("benchmark.methods.gail.xǁGAILǁtrain__mutmut_12")
    assert not target.selects("benchmark.methods.gail.x_standardize_all__mutmut_1")
    assert mr.Target("a", "benchmark/a.py", ()).selects("benchmark.a.x_anything__mutmut_1")
    tuned = mr.Target("m", "benchmark/m.py", (), exclude=mt.SEARCH_SPACE)
    assert not tuned.selects("benchmark.m.x_search_space__mutmut_2")
    assert not tuned.selects("benchmark.m.xǁRAILǁsearch_space__mutmut_1")
    assert tuned.selects("benchmark.m.xǁRAILǁtrain__mutmut_1")


def test_equivalence_list_needs_module_mutant_and_reason(tmp_path: Path) -> None:
    path = tmp_path / "eq.toml"
    path.write_text('[[equivalent]]\nmodule = "benchmark/a.py"\nmutant = "f: a -> b"\n'
                    'reason = "dtype only"\n', encoding="utf-8")
    assert mr.load_equivalents(path) == {"benchmark/a.py": {"f: a -> b": "dtype only"}}
    path.write_text('[[equivalent]]\nmodule = "benchmark/a.py"\nmutant = "f: a -> b"\n',
                    encoding="utf-8")
    with pytest.raises(ValueError, match="entry 1 lacks reason"):
        mr.load_equivalents(path)
    assert mr.load_equivalents(tmp_path / "missing.toml") == {}


def test_report_marks_equivalent_unexplained_and_stale() -> None:
    target = mr.TARGETS[0]
    counts = {mr.KILLED: 7, mr.SURVIVED: 2, mr.UNTESTED: 1, mr.TIMEOUT: 0, mr.OTHER: 0}
    results = {"mutmut": "3.10.0", "modules": {target.path: {
        "scope": "all", "tests": list(target.tests), "counts": counts,
        "survivors": ["f: a -> b", "g: x | y -> z"], "seconds": 90.0, "run": "fresh",
        "date": "2026-01-01", "sha256": "0" * 64}}}  # a hash, no stale mark: current
    text = mr.render(results, {target.path: {"f: a -> b": "same value", "h: old -> new": "r"}})
    row = next(line for line in text.splitlines() if line.startswith(f"| `{target.path}`"))
    cells = [cell.strip() for cell in row.split(" | ")]
    # mutants, killed, survived, equivalent, unexplained, untested, timeout, other
    assert cells[3:11] == ["10", "7", "2", "1", "1", "1", "0", "0"]
    assert "`g: x \\| y -> z`" in text.split("## Unexplained survivors")[1].split("##")[0]
    assert "| `f: a -> b` | same value |" in text
    assert "`h: old -> new`" in text.split("## Stale")[1]
    assert f"| `{mr.TARGETS[1].path}` |" in text and "not run yet" in text


def test_a_targets_deselected_tests_reach_mutmut_as_deselect_options() -> None:
    target = mr.Target("m", "benchmark/m.py", ("tests/a.py", "tests/b.py"),
                       deselect=("tests/b.py::test_slow",))
    config = mr.mutmut_config(target)
    assert ('pytest_add_cli_args_test_selection = ["tests/a.py", "tests/b.py", "--deselect", '
            '"tests/b.py::test_slow"]') in config.splitlines()
    plain = mr.mutmut_config(mr.Target("m", "benchmark/m.py", ("tests/a.py",)))
    assert 'pytest_add_cli_args_test_selection = ["tests/a.py"]' in plain.splitlines()


def test_a_second_target_of_one_file_is_keyed_by_its_part_and_stale_with_the_file(
        tmp_path: Path) -> None:
    train = next(t for t in mr.TARGETS if t.name == "methods/rail.train")
    rest = next(t for t in mr.TARGETS if t.name == "methods/rail")
    assert train.key == "benchmark/methods/rail.py::RAIL.train" and rest.key == rest.path
    assert train.selects("benchmark.methods.rail.xǁRAILǁtrain__mutmut_4")
    assert not rest.selects("benchmark.methods.rail.xǁRAILǁtrain__mutmut_4")
    assert not train.selects("benchmark.methods.rail.xǁRAILLearnerǁcritic_step__mutmut_1")
    keys = [t.key for t in mr.TARGETS]
    assert len(keys) == len(set(keys)), "two targets share a results key"
    assert mr.module_name(train.key, {}) == "methods/rail.train"
    assert mr.refresh_command(train.key, {}) == "nox -s mutation -- --module methods/rail.train"
    # its staleness is its file's
    (tmp_path / "m.py").write_text("X = 1\n")
    entry = {"sha256": mr.module_sha256("m.py", tmp_path)}
    assert mr.staleness("m.py::f", entry, tmp_path, commit_of=lambda path: None) is None
    (tmp_path / "m.py").write_text("X = 2\n")
    assert mr.staleness("m.py::f", entry, tmp_path, commit_of=lambda path: path) == {
        "reason": mr.CHANGED, "last_commit": "m.py"}
    # not run yet: listed under its key with its scope
    text = mr.render({"modules": {}}, {})
    assert f"| `{train.key}` | {train.scope} |" in text


def test_a_targets_extra_folders_are_copied_into_its_scratch_copy(tmp_path: Path,
                                                                   monkeypatch) -> None:
    root = tmp_path / "root"
    for name in ("benchmark", "tests", "ablations", "results"):
        (root / name).mkdir(parents=True)
        (root / name / "f.txt").write_text(name)
    (root / "pyproject.toml").write_text("[project]\nname = 'x'\n")
    monkeypatch.setattr(mr, "ROOT", root)
    target = mr.Target("m", "benchmark/m.py", ("tests/a.py",), copies=("ablations",))
    mr.prepare_scratch(target, tmp_path / "scratch", incremental=False)
    copied = sorted(p.name for p in (tmp_path / "scratch").iterdir())
    assert copied == ["ablations", "benchmark", "pyproject.toml", "tests"]
    assert "[tool.mutmut]" in (tmp_path / "scratch" / "pyproject.toml").read_text()
    # mutmut runs the tests in its own copy: the folders must be copied there too.
    assert 'also_copy = ["ablations"]' in mr.mutmut_config(target).splitlines()
    assert "also_copy" not in mr.mutmut_config(mr.Target("m", "benchmark/m.py", ()))

"""Code identity and git state of a measurement's provenance."""

from __future__ import annotations

import subprocess
from pathlib import Path

from benchmark.common import provenance


def _tree(root: Path, source: str) -> Path:
    (root / "benchmark").mkdir(parents=True)
    (root / "benchmark" / "core.py").write_text(source)
    (root / "pyproject.toml").write_text("[project]\nname = 'x'\n")
    return root


def test_code_identity_follows_the_code_not_docs_or_results(tmp_path: Path) -> None:
    a = _tree(tmp_path / "a", "x = 1\n")
    b = _tree(tmp_path / "b", "x = 1\n")
    assert provenance.code_identity(a) == provenance.code_identity(b)
    (b / "README.md").write_text("new words")
    (b / "results").mkdir()
    (b / "results" / "run.json").write_text("{}")
    assert provenance.code_identity(a) == provenance.code_identity(b)
    (b / "benchmark" / "core.py").write_text("x = 2\n")
    assert provenance.code_identity(a) != provenance.code_identity(b)
    assert provenance.code_identity(tmp_path / "nothing") is None


def test_a_dirty_tree_records_the_hash_of_its_diff(tmp_path: Path, monkeypatch) -> None:
    def git(*args: str) -> None:
        subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True)

    git("init", "-q")
    (tmp_path / "f.py").write_text("a = 1\n")
    git("add", "f.py")
    git("-c", "user.email=t@t", "-c", "user.name=t", "commit", "-qm", "one")
    monkeypatch.setattr(provenance, "REPO_ROOT", tmp_path)
    clean = provenance.git_state()
    assert clean["dirty"] is False and "diff_sha256" not in clean
    (tmp_path / "f.py").write_text("a = 2\n")
    first = provenance.git_state()
    (tmp_path / "f.py").write_text("a = 3\n")
    second = provenance.git_state()
    assert first["dirty"] and second["dirty"]
    assert len(first["diff_sha256"]) == 64 and first["diff_sha256"] != second["diff_sha256"]


def test_sources_hash_follows_paths_and_contents(tmp_path: Path) -> None:
    root = _tree(tmp_path / "a", "x = 1\n")
    (root / "benchmark" / "other.py").write_text("y = 1\n")
    names = [Path("benchmark/core.py"), Path("benchmark/other.py")]
    first = provenance.sources_sha256(names, root)
    assert provenance.sources_sha256([root / name for name in names], root) == first
    assert provenance.sources_sha256(names[::-1], root) != first  # order is part of it
    (root / "benchmark" / "other.py").write_text("y = 2\n")
    assert provenance.sources_sha256(names, root) != first


def test_code_version_is_the_package_version_and_git_state() -> None:
    version = provenance.code_version()
    assert set(version) == {"railbench", "git_commit", "git_dirty"}
    assert version["railbench"] == provenance.railbench_version() != ""
    assert version["git_commit"] == provenance.git_state()["commit"]


def test_uncommitted_code_names_a_modified_file_whole(tmp_path, monkeypatch) -> None:
    """A file modified in the work tree (porcelain " M path") is named in full."""
    import subprocess

    from benchmark.common import provenance

    def git(*args: str) -> None:
        subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True)

    git("init", "-q")
    (tmp_path / "benchmark").mkdir()
    (tmp_path / "benchmark" / "core.py").write_text("x = 1\n")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "c")
    (tmp_path / "benchmark" / "core.py").write_text("x = 2\n")
    (tmp_path / "benchmark" / "new.py").write_text("y = 1\n")
    monkeypatch.setattr(provenance, "REPO_ROOT", tmp_path)
    assert provenance.uncommitted_code() == ["benchmark/core.py", "benchmark/new.py"]
    assert provenance.git_state()["dirty"] is True

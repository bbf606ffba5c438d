"""Code identity and git state of a measurement's provenance."""

from __future__ import annotations

import subprocess
from pathlib import Path

from tasks import provenance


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

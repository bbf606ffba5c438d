"""Atomic writes: the file appears whole or not at all, and nothing is left behind."""

from __future__ import annotations

from pathlib import Path

import pytest

from benchmark.common.fileio import atomic_output, atomic_write_text


def test_a_write_replaces_the_file_whole(tmp_path: Path) -> None:
    target = tmp_path / "sub" / "report.md"
    atomic_write_text(target, "one")
    atomic_write_text(target, "two")
    assert target.read_text() == "two"
    assert oct(target.stat().st_mode & 0o777) == "0o644"
    assert sorted(p.name for p in target.parent.iterdir()) == ["report.md"]


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temp(tmp_path: Path) -> None:
    target = tmp_path / "figure.png"
    atomic_write_text(target, "old")
    with pytest.raises(RuntimeError), atomic_output(target) as temp:
        assert temp.suffix == ".png" and temp.parent == tmp_path  # writers may infer formats
        temp.write_text("half")
        raise RuntimeError("the writer failed")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["figure.png"]

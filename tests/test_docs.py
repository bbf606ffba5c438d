"""Docs and specs point inside the repository."""

from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
SOURCES = ("tasks", "benchmark", "ablations", "docs", "paper", "tests")


def test_nothing_cites_a_design_file_outside_the_repo() -> None:
    outside = "DESIGN" + ".md"  # spelt in two parts so this file does not match itself
    paths = [REPO / "README.md"] + [p for folder in SOURCES for p in (REPO / folder).rglob("*")
                                    if p.suffix in (".py", ".toml", ".md") and p.is_file()]
    citing = [str(p.relative_to(REPO)) for p in paths if outside in p.read_text()]
    assert citing == []
    assert (REPO / "docs" / "design.md").is_file()

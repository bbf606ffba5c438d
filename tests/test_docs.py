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


def _layout(path: Path, heading: str) -> list[str]:
    """The ``tasks/`` and ``benchmark/`` lines of the first code block under ``heading``."""
    block = path.read_text().split(f"\n{heading}\n", 1)[1].split("```", 2)[1]
    return [line for line in block.splitlines() if line.startswith(("tasks/", "benchmark/"))]


def test_the_layout_is_the_pipeline_in_the_design_and_the_readme() -> None:
    """One line per package, in the order the data flows: the import-layering test's order."""
    from tests.test_imports import STAGES

    design = _layout(REPO / "docs" / "design.md", "### Layout")
    assert [line.split()[0] for line in design] == \
        ["tasks/", *(f"benchmark/{stage}/" for stage in STAGES)]
    assert _layout(REPO / "README.md", "## Layout") == design

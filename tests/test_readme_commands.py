"""The README's command lines, as a new user types them: each parses with today's command
tree (placeholders filled in), and the cheap ones run for real."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from benchmark import cli

README = Path(__file__).resolve().parents[1] / "README.md"


def readme_command_lines() -> list[str]:
    """``railbench ...`` lines of the README's bash blocks, without trailing comments."""
    lines, in_block = [], False
    for line in README.read_text().splitlines():
        if line.startswith("```"):
            in_block = line.strip() == "```bash"
            continue
        if in_block and line.startswith("railbench "):
            lines.append(re.sub(r"\s+#.*$", "", line).strip())
    return lines


def as_argv(line: str, tmp_path: Path) -> list[str]:
    """The line's arguments: optional parts ``[...]`` included, placeholders filled in."""
    fill = {"PATH": str(tmp_path / "demos.npz"), "DIR": str(tmp_path / "out"),
            "JSON": str(tmp_path / "bench.json"), "SPEC": "smoke", "HEAD:6379": "host:6379"}
    words = shlex.split(re.sub(r"[\[\]]", "", line))[1:]
    return [fill.get(word, word) for word in words]


def parse(argv: list[str]) -> None:
    for words in cli.DELEGATED:
        if tuple(argv[:len(words)]) == words:
            cli.delegated_parser(words).parse_args(argv[len(words):])
            return
    cli.build_parser().parse_args(argv)


LINES = readme_command_lines()


def test_the_readme_shows_commands() -> None:
    assert len(LINES) >= 15 and any(line.startswith("railbench study run") for line in LINES)


@pytest.mark.parametrize("line", LINES)
def test_each_readme_command_line_parses(line: str, tmp_path: Path) -> None:
    parse(as_argv(line, tmp_path))  # argparse exits (SystemExit) on an unknown word


def test_the_cheap_readme_commands_run(tmp_path: Path, capsys, monkeypatch) -> None:
    """The ones that take seconds run as written (episode counts cut to 2), from the
    checkout's root as the README's reader does."""
    monkeypatch.chdir(README.parent)
    cheap = [line for line in LINES if line.startswith(("railbench methods",
                                                        "railbench demos play",
                                                        "railbench demos generate",
                                                        "railbench demos info",
                                                        "railbench study status"))]
    assert len(cheap) == 5
    for line in cheap:  # in README order: generate comes before info
        argv = as_argv(line, tmp_path)
        if "--episodes" in argv:
            argv[argv.index("--episodes") + 1] = "2"
        assert cli.main(argv) == 0, line
    output = capsys.readouterr().out
    assert "rail-no-disc" in output and "runs:" in output

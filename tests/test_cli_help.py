"""The command tree's help: every option says what it does, in plain text."""

from __future__ import annotations

import argparse
import re

import pytest

from benchmark import cli


def _parsers(parser: argparse.ArgumentParser, words: tuple[str, ...] = ()):
    yield words, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                if (*words, name) in cli.DELEGATED:
                    yield (*words, name), cli.delegated_parser((*words, name))
                else:
                    yield from _parsers(sub, (*words, name))


ALL_PARSERS = list(_parsers(cli.build_parser()))


def test_the_tree_includes_the_delegated_commands() -> None:
    names = {" ".join(words) for words, _ in ALL_PARSERS}
    assert {"tune", "report parity", "report env-bench", "report training-bench",
            "demos play", "study status"} <= names


@pytest.mark.parametrize(("words", "parser"), ALL_PARSERS,
                         ids=[" ".join(w) or "railbench" for w, _ in ALL_PARSERS])
def test_every_option_has_help_in_plain_text(words: tuple[str, ...],
                                             parser: argparse.ArgumentParser) -> None:
    missing = [action.option_strings or action.dest for action in parser._actions
               if not isinstance(action, argparse._HelpAction | argparse._SubParsersAction)
               and not action.help]
    assert missing == [], f"railbench {' '.join(words)}: options without help: {missing}"
    text = parser.format_help()
    assert parser.prog == "railbench" + "".join(f" {w}" for w in words)
    assert "``" not in text and not re.search(r":(func|class|data|mod):", text), text


def test_the_tree_is_the_command_groups_in_order() -> None:
    """Each command group's module registers its commands in one place (``add_commands``);
    the tree is theirs, in :data:`benchmark.cli.GROUPS` order, and nothing else."""
    registered: list[str] = []
    for group in cli.GROUPS:
        commands = argparse.ArgumentParser().add_subparsers()
        group.add_commands(commands)
        registered += list(commands.choices)
    (tree,) = [action for action in cli.build_parser()._actions
               if isinstance(action, argparse._SubParsersAction)]
    assert registered == list(tree.choices) and len(set(registered)) == len(registered)
    delegated = {words[0] for words in cli.DELEGATED}
    assert delegated == {"tune", "verify", "report"} and delegated <= set(registered)

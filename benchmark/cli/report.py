"""The measurements' commands, each its module's own parser (dispatched by
:func:`benchmark.cli.main`, their imports being heavy): ``railbench verify`` (the
reproduction check, :mod:`benchmark.measure.reproduction`) and ``railbench report
parity|env-bench|training-bench`` (:mod:`benchmark.measure`)."""

from __future__ import annotations

import argparse

DELEGATED: dict[tuple[str, ...], tuple[str, str]] = {
    ("verify",): ("benchmark.measure.reproduction",
                  "replay committed runs' first env steps at their commit and compare exactly "
                  "(the quick reproduction check)"),
    ("report", "parity"): ("benchmark.measure.parity",
                           "compare the tasks with Gymnasium-Robotics Fetch (results/parity/)"),
    ("report", "env-bench"): ("benchmark.measure.env_bench_report",
                              "env throughput report from pytest-benchmark JSON"),
    ("report", "training-bench"): ("benchmark.measure.training_bench_report",
                                   "training throughput report from pytest-benchmark JSON"),
}
"""Command words -> (module with ``main(argv, prog)`` and ``build_parser(prog)``, help)."""


def add_commands(commands: argparse._SubParsersAction) -> None:
    """``verify`` and ``report parity|env-bench|training-bench``, listed for --help."""
    commands.add_parser("verify", help="the quick reproduction check: replay a few committed "
                                       "runs' first env steps at their commits "
                                       "(`railbench verify --help`)")
    report = commands.add_parser("report", help="measurement reports: parity with "
                                                "Gymnasium-Robotics Fetch, throughput benchmarks")
    report_actions = report.add_subparsers(dest="report_command", required=True)
    for words, (_, help_text) in DELEGATED.items():
        if words[0] == "report":
            report_actions.add_parser(words[1], help=f"{help_text} (`railbench report "
                                                     f"{words[1]} --help`)")

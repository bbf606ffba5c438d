"""The ``railbench`` command: thin argument parsing over library functions, one module per
command group, each registering its commands (``add_commands``) in the order ``railbench
--help`` lists them (:data:`GROUPS`):

- ``demos``: ``demos generate|info|report|export|play`` (and ``demo-play``, its old name);
- ``run``: ``methods``, ``train``, ``evaluate``, ``runs summary``;
- ``study``: ``study run|status|adopt``;
- ``tune``: ``tune``, the one-study tuner and the tuning protocol's commands;
- ``report``: ``verify`` and ``report parity|env-bench|training-bench``, the measurements;
- ``results``: ``compare``, ``results build``, ``paper``, ``leaderboard``.

``outputs`` says where the commands write by default. A command with its own module's
parser (:data:`DELEGATED`: ``tune``, ``verify``, ``report ...``) is listed in the tree for
--help and dispatched to that module by :func:`main`, so its heavy imports are not made for
every command. Every module imports what its commands run inside their handlers.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence

from benchmark.cli import demos, report, results, run, study, tune

Handler = Callable[[argparse.Namespace], int]

GROUPS = (demos, run, study, tune, report, results)
"""The command groups, in the order ``railbench --help`` lists their commands."""

DELEGATED: dict[tuple[str, ...], tuple[str, str]] = {**tune.DELEGATED, **report.DELEGATED}
"""Command words -> (module with ``main(argv, prog)`` and ``build_parser(prog)``, help)."""


def delegated_parser(words: tuple[str, ...]) -> argparse.ArgumentParser:
    """The parser of a delegated command, as ``railbench WORDS`` shows it."""
    import importlib

    module = importlib.import_module(DELEGATED[words][0])
    return module.build_parser("railbench " + " ".join(words))


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every sub-command."""
    parser = argparse.ArgumentParser(
        prog="railbench",
        description="The RAIL benchmark: tasks and their demonstrations, training runs, "
                    "studies (tasks x methods x demo levels x seeds), their results table, "
                    "the paper's tables and figures, and the leaderboard.")
    commands = parser.add_subparsers(dest="command", required=True)
    for group in GROUPS:
        group.add_commands(commands)
    return parser


def _missing_extra_exit(words: Sequence[str], error: BaseException) -> int:
    """Print the one-line error of a missing optional extra; re-raise anything else."""
    from benchmark.common.extras import missing_extra

    missing = missing_extra(error)
    if missing is None:
        raise error
    print(f"railbench {' '.join(words)}: error: {missing}", file=sys.stderr)
    return 2


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``railbench`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    for words, (module_name, _) in DELEGATED.items():
        if tuple(argv[:len(words)]) == words:  # its module's own parser, --help included
            import importlib

            module = importlib.import_module(module_name)
            try:
                return module.main(argv[len(words):], prog="railbench " + " ".join(words))
            except ModuleNotFoundError as error:  # an optional extra (tune: optuna, ...)
                return _missing_extra_exit(words, error)
    args = build_parser().parse_args(argv)
    args.argv = argv
    handler: Handler = args.handler
    try:
        code = handler(args)
        sys.stdout.flush()  # a reader that has gone shows here, not at interpreter exit
        return code
    except BrokenPipeError:
        # ``railbench ... | head``: the reader closed the pipe; stop quietly, as Unix tools do
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except KeyboardInterrupt:
        import shlex

        where = getattr(args, "resume_in", None)
        print(f"railbench {args.command}: interrupted; rerun the same command to continue "
              f"(`{shlex.join(['railbench', *argv])}`: runs resume from their last "
              f"checkpoint{f' in {where}' if where else ''})", file=sys.stderr)
        return 130
    except (ValueError, FileNotFoundError) as error:
        sub = (getattr(args, name, None) for name in ("demos_command", "study_command",
                                                       "results_command"))
        command = " ".join(filter(None, (args.command, *sub)))
        message = " ".join(str(error).split())  # one line, whatever the message holds
        print(f"railbench {command}: error: {message}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as error:  # an optional extra that is not installed
        sub = (getattr(args, name, None) for name in ("demos_command", "study_command",
                                                       "results_command"))
        return _missing_extra_exit([args.command, *filter(None, sub)], error)

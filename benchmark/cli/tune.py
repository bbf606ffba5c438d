"""``railbench tune``: one Optuna study (:mod:`benchmark.tune.study`), or the tuning
protocol's commands (:mod:`benchmark.tune.protocol`, :mod:`benchmark.tune.report`,
:mod:`benchmark.tune.state`): ``work`` (one worker), ``spaces`` (the search-space table),
``report`` (tuned files, table and figures from the storage), ``snapshot`` and ``restore``
(carry the storage and finished runs to another machine). ``python -m benchmark.tune`` is
the one study's command line (:func:`study_main`).

The command has its own parser (:func:`build_parser`), dispatched by
:func:`benchmark.cli.main`; the tuning modules are imported when it runs."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

DELEGATED: dict[tuple[str, ...], tuple[str, str]] = {
    ("tune",): ("benchmark.cli.tune", "Optuna tuning: one study, or the tuning protocol"),
}
"""Command words -> (module with ``main(argv, prog)`` and ``build_parser(prog)``, help)."""


def add_commands(commands: argparse._SubParsersAction) -> None:
    """``tune``, listed for --help (its parser is :func:`build_parser`)."""
    commands.add_parser("tune", help="Optuna tuning: one study, or the tuning protocol "
                                     "(`railbench tune --help`)")


# ----- one study (``python -m benchmark.tune``) ----------------------------------------------
# ----- command line --------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of a tuning study (``railbench tune``, ``python -m benchmark.tune``)."""
    from benchmark.common.seeding import TUNING_SEED_MIN
    from benchmark.core.evaluation import DEFAULT_EVAL_EVERY_ENV_STEPS
    from benchmark.tune.search import (
        DEFAULT_BUDGET_ENV_STEPS,
        DEFAULT_OUT_DIR,
        DEFAULT_SEEDS,
        DEFAULT_TRIALS,
        DEFAULT_TUNED_OUT,
        OBJECTIVES,
        TUNING_EVAL_EPISODES,
    )

    parser.add_argument("--method", required=True, metavar="M", help="registered method name")
    parser.add_argument("--task", required=True, metavar="T",
                        help="task name (Push, PickAndPlace, Reach)")
    parser.add_argument("--demos", dest="demo_levels", nargs="+", default=[], metavar="L",
                        help="demonstration quality level(s) of every trial (methods with "
                             "demonstrations; one run per level and seed)")
    parser.add_argument("--objective", choices=OBJECTIVES, default="last_evaluations",
                        help="trial objective (default last_evaluations: mean success of "
                             "the last 3 evaluations; auc: area under the success curve)")
    parser.add_argument("--trials", type=int, default=DEFAULT_TRIALS, metavar="N",
                        help=f"finished trials the study should hold (default {DEFAULT_TRIALS})")
    parser.add_argument("--steps", dest="budget_env_steps", type=int,
                        default=DEFAULT_BUDGET_ENV_STEPS, metavar="S",
                        help=f"env steps per run (default {DEFAULT_BUDGET_ENV_STEPS})")
    parser.add_argument("--eval-every", dest="eval_every_env_steps", type=int,
                        default=DEFAULT_EVAL_EVERY_ENV_STEPS, metavar="S",
                        help="env steps between evaluations "
                             f"(default {DEFAULT_EVAL_EVERY_ENV_STEPS})")
    parser.add_argument("--eval-episodes", type=int, default=TUNING_EVAL_EPISODES, metavar="N",
                        help=f"test episodes per evaluation (default {TUNING_EVAL_EPISODES})")
    parser.add_argument("--seeds", type=int, nargs="+", default=list(DEFAULT_SEEDS),
                        metavar="SEED",
                        help=f"tuning run seeds, each >= {TUNING_SEED_MIN} (default "
                             f"{' '.join(map(str, DEFAULT_SEEDS))})")
    parser.add_argument("--storage", default=None, metavar="URL",
                        help="RDB URL (sqlite:///x.db, postgresql://...) or journal file "
                             "(default <out>/<study>/journal.log)")
    parser.add_argument("--study-name", default=None, metavar="NAME",
                        help="study name (default <method>-<task>[-<demos>])")
    parser.add_argument("--out", dest="out_dir", type=Path, default=DEFAULT_OUT_DIR,
                        metavar="DIR",
                        help=f"journal and trial run directories (default {DEFAULT_OUT_DIR})")
    parser.add_argument("--tuned-dir", dest="tuned_root", type=Path,
                        default=DEFAULT_TUNED_OUT, metavar="DIR",
                        help=f"where the best parameters go (default {DEFAULT_TUNED_OUT}; "
                             "the committed ones the specs read: the project's ablations/tuned)")
    parser.add_argument("--sampler-seed", type=int, default=0, metavar="N",
                        help="TPE root seed (one per worker of a shared study; default 0)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Tune as ``args`` (:func:`add_arguments`) say; ``args.command_line`` is the command
    recorded in the study's provenance. Bad settings print an error and return 2."""
    from benchmark.tune.search import TuneConfig, search_space_for
    from benchmark.tune.study import StudyMismatchError, tune

    fields = {field.name for field in dataclasses.fields(TuneConfig)}
    try:
        config = TuneConfig(**{name: value for name, value in vars(args).items()
                               if name in fields})
        search_space_for(config.method)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:
        result = tune(config, progress=not args.quiet, command=args.command_line)
    except StudyMismatchError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(f"study {result.study_name} ({result.storage}): {result.trials_complete} complete, "
          f"{result.trials_pruned} pruned, {result.trials_diverged} diverged")
    if result.tuned_file is None:
        print("no trial completed: nothing written", file=sys.stderr)
        return 1
    print(f"best value {result.best_value:.3f} (trial {result.best_trial}): "
          f"{json.dumps(result.best_params, sort_keys=True)}")
    print(f"wrote {result.tuned_file} and {result.importance_plot}")
    return 0


PROG = "python -m benchmark.tune"
"""The module's own command line (``railbench tune`` is the same parser)."""


def build_study_parser(prog: str = PROG) -> argparse.ArgumentParser:
    """The tuning command's parser, under the name it is called by."""
    parser = argparse.ArgumentParser(prog=prog,
                                     description="Tune a method's hyper-parameters with Optuna.")
    add_arguments(parser)
    return parser


def study_main(argv: Sequence[str] | None = None, prog: str = PROG,
         parser: argparse.ArgumentParser | None = None) -> int:
    """``python -m benchmark.tune --method M --task T [--demos L] ...`` (or ``railbench
    tune ...``: ``prog``, recorded as the command with ``argv``; ``parser``: the caller's,
    built on :func:`build_study_parser`, for its help text)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = (parser or build_study_parser(prog)).parse_args(argv)
    args.command_line = [*prog.split(), *argv]
    return run(args)


# ----- the tuning protocol's commands -------------------------------------------------------
PROTOCOL_ACTIONS = ("halving", "halving-report", "halving-snapshot", "work", "spaces", "report",
                    "snapshot", "restore")
"""First words that run the tuning protocol's commands instead of one study: ``halving``,
``halving-report`` and ``halving-snapshot`` (the multi-fidelity protocol,
``ablations/tuning.toml``: :mod:`benchmark.tune.halving`), the others the superseded
single-fidelity one's
(``ablations/tuning-equal-2026.toml``: :mod:`benchmark.tune.protocol`)."""


def build_protocol_parser(prog: str = "railbench tune") -> argparse.ArgumentParser:
    """The parser of the protocol's commands (work, spaces, report, snapshot, restore)."""
    from benchmark.tune.halving import DEFAULT_HALVING_PROTOCOL, DEFAULT_SPEEDS_ROOT
    from benchmark.tune.halving_report import DEFAULT_REPORT_OUT
    from benchmark.tune.halving_search import DEFAULT_OUT as HALVING_OUT
    from benchmark.tune.protocol import DEFAULT_PROTOCOL
    from benchmark.tune.search import DEFAULT_TUNED_OUT

    parser = argparse.ArgumentParser(prog=prog, description="The tuning protocol's commands.")
    actions = parser.add_subparsers(dest="action", required=True)
    halving = actions.add_parser(
        "halving", help="the multi-fidelity protocol: successive halving to the full budget, "
                        "then the selection on two seeds (benchmark.tune.halving)")
    halving_report = actions.add_parser(
        "halving-report", help="tuning.md and rungs.png from the halving searches' state")
    halving_snapshot = actions.add_parser(
        "halving-snapshot", help="copy searches' state and run records, no checkpoints, to "
                                 "another --out: to commit, or onto a new machine "
                                 "(benchmark.tune.halving_carry)")
    for sub in (halving, halving_report, halving_snapshot):
        sub.add_argument("--protocol", type=Path, default=DEFAULT_HALVING_PROTOCOL,
                         help="the halving protocol file (default: %(default)s)")
    halving.add_argument("--method", dest="methods", nargs="+", default=None, metavar="M",
                         help="the methods to search, in this order (default: the file's)")
    halving.add_argument("--out", type=Path, default=HALVING_OUT,
                         help="runs and state, <out>/<method>/ (default %(default)s); "
                              "rerunning with the same --out continues")
    halving.add_argument("--tuned-dir", type=Path, default=DEFAULT_TUNED_OUT,
                         help="where the decided tuned files go (default %(default)s; the "
                              "committed ones the specs read: ablations/tuned)")
    halving.add_argument("--dry-run", action="store_true",
                         help="print the plan and its price at measured speeds; run nothing")
    halving.add_argument("--max-hours", type=float, default=None, metavar="H",
                         help="start a trial's runs at a rung only if their price (at the "
                              "--speeds) fits in what is left of H hours; the search then "
                              "stops on scored trials, ready to snapshot and continue")
    halving.add_argument("--speeds", type=Path, nargs="+", default=[DEFAULT_SPEEDS_ROOT],
                         help="run records whose wall times price the plan and --max-hours "
                              "(default %(default)s)")
    halving_snapshot.add_argument("--runs", type=Path, default=HALVING_OUT,
                                  help="the searches' --out (default %(default)s)")
    halving_snapshot.add_argument("--to", type=Path, required=True,
                                  help="the copy's folder, <to>/<method>/ (the committed one: "
                                       "results/tuning/halving-state; back onto a machine: "
                                       "its --out)")
    halving_snapshot.add_argument("--method", dest="methods", nargs="+", default=None,
                                  metavar="M", help="the searches to copy (default: every "
                                                    "one under --runs)")
    halving_report.add_argument("--runs", type=Path, default=HALVING_OUT,
                                help="the searches' --out (default %(default)s)")
    halving_report.add_argument("--out", type=Path, default=DEFAULT_REPORT_OUT,
                                help="tuning.md and rungs.png (default %(default)s; the "
                                     "committed record: results/tuning)")
    work_parser = actions.add_parser("work", help="one worker of the protocol's studies")
    spaces = actions.add_parser("spaces", help="write the search-space table")
    report = actions.add_parser("report", help="tuned files, table and figures from the "
                                               "studies' storage (benchmark.tune.report)")
    snap = actions.add_parser("snapshot", help="copy the storage and the finished runs' "
                                               "records into a folder to commit")
    back = actions.add_parser("restore", help="put a snapshot back under a new runs folder")
    for sub in (work_parser, spaces, report):
        sub.add_argument("--protocol", type=Path, default=DEFAULT_PROTOCOL,
                         help="the tuning protocol file (default: %(default)s)")
    snap.add_argument("--storage", required=True, help="the workers' SQLite storage URL")
    snap.add_argument("--runs", type=Path, required=True, help="the workers' --out")
    for sub in (snap, back):
        sub.add_argument("--state", type=Path, default=Path("runs/tuning/state"),
                         help="the snapshot folder (default runs/tuning/state; the committed "
                              "one: results/tuning/state)")
    back.add_argument("--runs", type=Path, required=True,
                      help="the new runs folder (the workers' --out; storage "
                           "sqlite:///RUNS/tuning.db)")
    report.add_argument("--storage", required=True, help="the workers' storage")
    report.add_argument("--runs", type=Path, required=True,
                        help="the workers' --out (trial run directories, for core-hours)")
    report.add_argument("--out", type=Path, default=Path("runs/tuning/report"),
                        help="tuning.md, history.png, search-spaces.md (default "
                             "runs/tuning/report; the committed record: results/tuning)")
    report.add_argument("--tuned-dir", type=Path, default=Path("runs/tuned"),
                        help="where the tuned files go (default runs/tuned; the committed "
                             "ones the specs read: ablations/tuned)")
    work_parser.add_argument("--storage", required=True,
                             help="RDB URL (sqlite:////abs/path.db on one machine; "
                                  "postgresql://USER@HOST/DB, the cluster extra, on several) "
                                  "or journal file shared by the workers")
    work_parser.add_argument("--out", type=Path, required=True,
                             help="trial run directories (<out>/<study>/trial-<k>/...)")
    work_parser.add_argument("--worker", type=int, default=0,
                             help="worker index (offsets the sampler seed)")
    work_parser.add_argument("--methods", nargs="+", default=None,
                             help="the order to work the methods in (default: the file's)")
    work_parser.add_argument("--max-hours", type=float, default=None,
                             help="start a trial only if its price (the mean wall time of "
                                  "the method's completed trials) fits in what is left of "
                                  "this many hours, else try the next method; a running "
                                  "trial runs to its end (a snapshot keeps finished runs "
                                  "only: a trial cut short trains its unfinished run again "
                                  "on the next machine)")
    work_parser.add_argument("--heartbeat-interval", type=int, default=60, metavar="S",
                             help="RDB storages: seconds between heartbeats (default 60)")
    work_parser.add_argument("--heartbeat-grace", type=int, default=300, metavar="S",
                             help="RDB storages: a running trial without a heartbeat for "
                                  "this long is a dead worker's, failed and retried (300)")
    spaces.add_argument("--out", type=Path, default=None, help="markdown file (default: print)")
    return parser


def build_parser(prog: str = "railbench tune") -> argparse.ArgumentParser:
    """``railbench tune --help``: one study's options (the protocol's commands are
    ``railbench tune work|spaces|report --help``)."""
    parser = build_study_parser(prog)
    parser.description = (f"Tune a method's hyper-parameters with Optuna. The tuning "
                          f"protocol's commands: `{prog} {{{','.join(PROTOCOL_ACTIONS)}}} "
                          "--help`.")
    return parser


def _log(text: str) -> None:
    import datetime

    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    print(f"{stamp} {text}", flush=True)


def halving_main(args: argparse.Namespace, command: Sequence[str]) -> int:
    """``railbench tune halving|halving-report`` (:mod:`benchmark.tune.halving_search`,
    :mod:`benchmark.tune.halving_report`). Bad protocol files print an error and return 2."""
    from benchmark.tune import halving, halving_report, halving_search
    from benchmark.tune.protocol import ProtocolError

    try:
        protocol = halving.load_halving_protocol(args.protocol)
    except ProtocolError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    if args.action == "halving-report":
        for path in halving_report.report(protocol, runs_dir=args.runs, out_dir=args.out):
            print(f"wrote {path}")
        states = {m: halving_search.read_state(args.runs, m) for m in protocol.methods}
        print("\n".join(halving_report.summary_lines(protocol, states)))
        return 0
    if args.action == "halving-snapshot":
        return _halving_snapshot(args, protocol)
    methods = list(args.methods or protocol.methods)
    unknown = [m for m in methods if m not in protocol.methods]
    if unknown:
        print(f"error: {args.protocol}: methods {unknown} are not in the protocol (it has "
              f"{list(protocol.methods)})", file=sys.stderr)
        return 2
    if args.dry_run:
        plans = [item for item in halving.price(protocol, args.speeds) if item.method in methods]
        print(halving.plan_text(protocol, plans))
        return 0
    import torch

    torch.set_num_threads(1)  # one core per search
    fits = None
    if args.max_hours is not None:  # one deadline for every method of this command
        from benchmark.study.pricing import finished_speeds
        from benchmark.tune.halving_carry import fits_until

        deadline = time.monotonic() + args.max_hours * 3600
        speeds = finished_speeds(args.speeds)
        label = ", ".join(map(str, args.speeds))
    for method in methods:
        if args.max_hours is not None:
            fits = fits_until(deadline, protocol.task, method, speeds, label)
        try:
            state = halving_search.run_search(protocol, method, args.out,
                                              tuned_root=args.tuned_dir, log=_log,
                                              command=command, fits=fits)
        except halving_search.HalvingStateError as error:
            print(f"error: {error}", file=sys.stderr)
            return 2
        if state["decision"] is None:  # stopped by --max-hours: no time for the rest
            break
    return 0


def _halving_snapshot(args: argparse.Namespace, protocol: Any) -> int:
    """``railbench tune halving-snapshot``: each search's copy, or why not."""
    from benchmark.tune import halving_carry, halving_search

    methods = list(args.methods or [m for m in protocol.methods
                                    if halving_search.state_path(args.runs, m).exists()])
    if not methods:
        print(f"error: {args.runs}: no search to copy (no <method>/"
              f"{halving_search.STATE_FILE})", file=sys.stderr)
        return 2
    for method in methods:
        try:
            copied = halving_carry.snapshot_search(args.runs, method, args.to)
        except halving_search.HalvingStateError as error:
            print(f"error: {error}", file=sys.stderr)
            return 2
        if copied is None:
            print(f"{method}: {halving_search.method_dir(args.to, method)} already holds this "
                  "state: left as it is")
            continue
        state = halving_search.read_state(args.to, method)
        files = sum(1 for path in copied.rglob("*") if path.is_file())
        print(f"{method}: copied to {copied} ({files} files, "
              f"{halving_carry.progress(state)} scores, "
              f"{'decided' if state['decision'] else 'undecided'})")
    return 0


def main(argv: Sequence[str] | None = None, prog: str = "railbench tune") -> int:
    """``railbench tune work|spaces|report ...`` (the protocol), else one study
    (:func:`study_main`)."""
    from benchmark.common.fileio import atomic_write_text
    from benchmark.tune import protocol as tune_protocol
    from benchmark.tune import report as tune_report
    from benchmark.tune import state as tune_state

    argv_list = list(sys.argv[1:] if argv is None else argv)
    if not argv_list or argv_list[0] not in PROTOCOL_ACTIONS:
        return study_main(argv_list, prog, build_parser(prog))
    args = build_protocol_parser(prog).parse_args(argv_list)
    if args.action in ("halving", "halving-report", "halving-snapshot"):
        return halving_main(args, [*prog.split(), *argv_list])
    if args.action in ("snapshot", "restore"):
        try:
            if args.action == "snapshot":
                path, runs = tune_state.snapshot(args.storage, args.runs, args.state)
            else:
                path, runs = tune_state.restore(args.state, args.runs)
        except tune_state.TuneStateError as error:
            print(f"error: {error}", file=sys.stderr)
            return 2
        print(f"{args.action}: {path} and {runs} finished runs' records")
        return 0
    try:
        protocol = tune_protocol.load_protocol(args.protocol)
    except tune_protocol.ProtocolError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    if args.action == "work":
        import torch

        torch.set_num_threads(1)  # one core per worker

        def log(text: str) -> None:
            import datetime

            stamp = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
            print(f"{stamp} {text}", flush=True)

        tune_protocol.work(protocol, storage=args.storage, out_dir=args.out, worker=args.worker,
             methods=args.methods, log=log, heartbeat_interval_s=args.heartbeat_interval,
             heartbeat_grace_s=args.heartbeat_grace,
             deadline=None if args.max_hours is None else time.time() + args.max_hours * 3600)
        return 0
    if args.action == "spaces":
        table = tune_protocol.search_space_table(protocol)
        if args.out is None:
            print(table, end="")
        else:
            atomic_write_text(args.out, table)
            print(f"wrote {args.out}")
        return 0
    if args.action == "report":
        for path in tune_report.report(protocol, storage=args.storage, runs_dir=args.runs,
                                 out_dir=args.out, tuned_root=args.tuned_dir,
                                 command=[*prog.split(), *argv_list]):
            print(f"wrote {path}")
        return 0
    raise AssertionError(args.action)

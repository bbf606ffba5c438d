"""``railbench tune``: one Optuna study (benchmark.tune), or the tuning protocol's commands
(benchmark.tune_protocol, benchmark.tune_report, benchmark.tune_state): ``work`` (one
worker), ``spaces`` (the search-space table), ``report`` (tuned files, table and figures from
the storage), ``snapshot`` and ``restore`` (carry the storage and finished runs to another
machine)."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from benchmark import tune, tune_protocol, tune_report, tune_state
from benchmark.common.fileio import atomic_write_text

PROTOCOL_ACTIONS = ("work", "spaces", "report", "snapshot", "restore")
"""First words that run the tuning protocol's commands instead of one study."""


def build_protocol_parser(prog: str = "railbench tune") -> argparse.ArgumentParser:
    """The parser of the protocol's commands (work, spaces, report, snapshot, restore)."""
    parser = argparse.ArgumentParser(prog=prog, description="The tuning protocol's commands.")
    actions = parser.add_subparsers(dest="action", required=True)
    work_parser = actions.add_parser("work", help="one worker of the protocol's studies")
    spaces = actions.add_parser("spaces", help="write the search-space table")
    report = actions.add_parser("report", help="tuned files, table and figures from the "
                                               "studies' storage (benchmark.tune_report)")
    snap = actions.add_parser("snapshot", help="copy the storage and the finished runs' "
                                               "records into a folder to commit")
    back = actions.add_parser("restore", help="put a snapshot back under a new runs folder")
    for sub in (work_parser, spaces, report):
        sub.add_argument("--protocol", type=Path, default=tune_protocol.DEFAULT_PROTOCOL,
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
                             help="RDB URL (sqlite:////abs/path.db, postgresql://...) or "
                                  "journal file shared by the workers")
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
    parser = tune.build_parser(prog)
    parser.description = (f"Tune a method's hyper-parameters with Optuna. The tuning "
                          f"protocol's commands: `{prog} {{{','.join(PROTOCOL_ACTIONS)}}} "
                          "--help`.")
    return parser


def main(argv: Sequence[str] | None = None, prog: str = "railbench tune") -> int:
    """``railbench tune work|spaces|report ...`` (the protocol), else one study
    (``benchmark.tune.main``)."""
    argv_list = list(sys.argv[1:] if argv is None else argv)
    if not argv_list or argv_list[0] not in PROTOCOL_ACTIONS:
        return tune.main(argv_list, prog, build_parser(prog))
    args = build_protocol_parser(prog).parse_args(argv_list)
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


if __name__ == "__main__":
    sys.exit(main())

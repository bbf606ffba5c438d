"""The results table and what is read off it: ``railbench results build`` (run directories
to ``results.parquet``), ``paper`` (the paper's tables and figures), ``leaderboard`` (the
ranking; with ``--method``, a new method's entry trained first) and ``compare`` (a retrained
study beside the committed record)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from benchmark.cli.outputs import COMMITTED_RECORD, SCRATCH, outside_record

DEFAULT_PAPER_OUT = SCRATCH / "paper"
"""``railbench paper``'s default output (``nox -s paper`` passes ``--out paper``)."""
DEFAULT_LEADERBOARD_OUT = SCRATCH / "leaderboard.md"
"""``railbench leaderboard``'s default output (``nox -s paper`` passes the committed one)."""


def _results_build(args: argparse.Namespace) -> int:
    from benchmark.report.results import build_results_table, read_results_table

    out = args.out or outside_record(Path(args.root) / "results.parquet")
    path = build_results_table(args.root, out, study=args.study)
    table = read_results_table(path)
    print(f"wrote {path}: {len(table)} rows from {table['run_id'].nunique()} runs")
    return 0


def _paper(args: argparse.Namespace) -> int:
    from benchmark.report.paper import read_inputs, with_companions, write_paper
    from benchmark.report.stats import DEFAULT_REPS

    inputs = with_companions(read_inputs(args.results, spec=args.spec, study=args.study),
                             crosscheck=args.crosscheck, tuned=args.tuned)
    out = args.out or DEFAULT_PAPER_OUT
    for path in write_paper(inputs, out, seed=args.seed, reps=args.reps or DEFAULT_REPS):
        print(path)
    from benchmark.report.paper import splice_readme

    for readme in args.readme or ():
        print(splice_readme(readme, Path(out) / "tables"))
    return 0


def _leaderboard(args: argparse.Namespace) -> int:
    from benchmark.report.paper import leaderboard_inputs, read_inputs, write_leaderboard
    from benchmark.report.stats import DEFAULT_REPS
    from benchmark.study import leaderboard_entry

    study = args.study
    if args.method is not None:
        plan = leaderboard_entry.plan_entry(args.method, args.plugin, profile=args.profile,
                                            root=args.entries)
        if study is not None and study != plan.profile:
            raise ValueError(f"--study {study}: the entry runs under the {plan.profile} "
                             f"protocol (--profile {args.profile}), so it is ranked in study "
                             f"{plan.profile!r}; another study would leave it out")
        study = plan.profile
        print("\n".join(plan.lines()), flush=True)
        if args.dry_run:
            print("dry run: nothing trained")
            return 0
        from benchmark.report.results import build_results_table

        reference = leaderboard_entry.train_reference(args.profile, workers=args.workers,
                                                      progress=not args.quiet)
        if reference is not None:
            build_results_table(reference)
        table = build_results_table(leaderboard_entry.run_entry(
            args.method, args.plugin, profile=args.profile, root=args.entries,
            workers=args.workers, progress=not args.quiet))
        print(f"{args.method}: {table}")
    elif args.dry_run:
        raise ValueError("--dry-run plans a leaderboard entry: give --method")
    if args.method is not None or args.results is None:
        from benchmark.report.paper import DEFAULT_RESULTS

        base = args.results or (leaderboard_entry.reference_table(args.profile)
                                if args.method is not None else DEFAULT_RESULTS)
        inputs = leaderboard_inputs(
            [base, *leaderboard_entry.entry_tables(args.entries)], study=study, spec=args.spec)
    else:
        inputs = read_inputs(args.results, spec=args.spec, study=args.study)
    print(write_leaderboard(inputs, args.out or DEFAULT_LEADERBOARD_OUT, seed=args.seed,
                            reps=args.reps or DEFAULT_REPS))
    return 0


def _add_paper(commands: argparse._SubParsersAction) -> None:
    # Defaults live in benchmark.report.paper (imported only when the command runs).
    paper = commands.add_parser("paper", help="the paper's tables (OUT/tables/*.md, .tex) and "
                                              "figures (OUT/figures/*.png, .pdf)")
    leaderboard = commands.add_parser("leaderboard", help="rank methods (default "
                                                          "runs/leaderboard.md)")
    for parser, out in ((paper, f"{DEFAULT_PAPER_OUT} (the committed outputs: --out paper)"),
                        (leaderboard, f"{DEFAULT_LEADERBOARD_OUT} (the committed one: --out "
                                      "results/leaderboard.md)")):
        parser.add_argument("--results", type=Path, default=None,
                            help="results table from `railbench results build` (default: "
                                 "results/studies/reduced/results.parquet)")
        parser.add_argument("--out", type=Path, default=None, help=f"default: {out}")
        parser.add_argument("--spec", default="auto",
                            help="study spec (file or profile) whose planned cells join the "
                                 "grid, printed as 'no runs' until they run; 'auto' (default): "
                                 "the profile named like the table's study; 'none'")
        parser.add_argument("--study", default=None,
                            help="the study to report, when the table holds several")
        parser.add_argument("--seed", type=int, default=0, help="root seed of the bootstrap")
        parser.add_argument("--reps", type=int, default=None,
                            help="bootstrap resamples per interval (default: 50000)")
    paper.add_argument("--readme", type=Path, action="append", default=None,
                       help="also fill this Markdown file's generated blocks (claims, "
                            "final success, ablation summary, leaderboard, crosscheck, tuned) from "
                            "the new tables; repeat for several files")
    paper.add_argument("--crosscheck", type=Path, default=None,
                       help="the Fetch cross-check's results table (default: "
                            "results/studies/fetch-crosscheck/results.parquet if committed; "
                            "else its table prints 'no runs')")
    paper.add_argument("--tuned", type=Path, default=None,
                       help="the tuned study's results table, printed beside the reference "
                            "(default: results/studies/tuned/results.parquet if committed; "
                            "else every tuned cell prints 'no runs')")
    leaderboard.add_argument("--method", default=None,
                             help="first run this registered method under the protocol "
                                  "(resumable) into ENTRIES/<method>/, then rank it")
    leaderboard.add_argument("--plugin", action="append", default=[],
                             help="a module to import that registers the method (repeatable; "
                                  "entry points of group railbench.methods need none)")
    leaderboard.add_argument("--profile", default="reduced",
                             help="the study profile whose protocol entries run under")
    leaderboard.add_argument("--entries", type=Path, default=SCRATCH / "leaderboard",
                             help="where entries' studies live (default: %(default)s; the "
                                  "committed ones: results/studies/leaderboard)")
    leaderboard.add_argument("--workers", type=int, default=None,
                             help="runs at once (default: the usable CPUs)")
    leaderboard.add_argument("--quiet", action="store_true", help="no progress bars")
    leaderboard.add_argument("--dry-run", action="store_true",
                             help="with --method: print the plan (cells, seeds, runs, price "
                                  "at measured speeds, where it writes) and train nothing")
    paper.set_defaults(handler=_paper)
    leaderboard.set_defaults(handler=_leaderboard)


def _compare(args: argparse.Namespace) -> int:
    from benchmark.report import rerun
    from benchmark.report.stats import DEFAULT_REPS

    record = args.record
    if record is None:
        import json

        index = Path(args.rerun) / "study.json"
        if not Path(args.rerun).is_dir():
            raise FileNotFoundError(f"{args.rerun}: no such directory (a study directory "
                                    "from `railbench study run`)")
        if not index.exists():
            raise FileNotFoundError(f"{index}: not a study directory; name the record to "
                                    "compare with (RECORD)")
        record = COMMITTED_RECORD / "studies" / str(json.loads(index.read_text())["name"])
    out = args.out or SCRATCH / "compare" / f"{Path(args.rerun).name}.md"
    path, comparisons = rerun.write_comparison(args.rerun, record, out, args.metrics,
                                               seed=args.seed, reps=args.reps or DEFAULT_REPS,
                                               command=sys.argv)
    for line in rerun.summary_lines(comparisons, args.metrics):
        print(line)
    differing = sum(any(m.verdict == "differs" for m in c.metrics) for c in comparisons)
    print(f"wrote {path}: {len(comparisons)} cells of {args.rerun} beside {record}; "
          f"{differing} differ (an interval of the difference excludes 0)")
    return 0


def _add_compare(commands: argparse._SubParsersAction) -> None:
    from benchmark.report.rerun import DEFAULT_METRICS

    compare = commands.add_parser(
        "compare", help="a retrained study beside the committed record: per cell, each "
                        "metric with its 95%% interval on both sides and of the difference")
    compare.add_argument("rerun", type=Path,
                         help="the study directory trained again (`railbench study run SPEC "
                              "--no-reuse`); runs it copied from another study are left out")
    compare.add_argument("record", type=Path, nargs="?", default=None,
                         help="the study directory to compare with (default: the committed "
                              "record of the same study, results/studies/<name>)")
    compare.add_argument("--out", type=Path, default=None,
                         help="Markdown written (default: runs/compare/<RERUN's name>.md)")
    compare.add_argument("--metrics", nargs="+", default=list(DEFAULT_METRICS),
                         metavar="METRIC", help="metrics compared (benchmark.report.metrics; "
                                                "default: %(default)s)")
    compare.add_argument("--seed", type=int, default=0, help="root seed of the bootstrap")
    compare.add_argument("--reps", type=int, default=None,
                         help="bootstrap resamples per interval (default: 50000)")
    compare.set_defaults(handler=_compare)


def add_commands(commands: argparse._SubParsersAction) -> None:
    """``compare``, ``results build``, ``paper`` and ``leaderboard``."""
    _add_compare(commands)
    results = commands.add_parser("results", help="the results table")
    results_actions = results.add_subparsers(dest="results_command", required=True)
    build = results_actions.add_parser(
        "build", help="ROOT/results.parquet: a row per evaluation of every run under ROOT")
    build.add_argument("root", type=Path, help="a study directory or any folder of runs")
    build.add_argument("--out", type=Path, default=None,
                       help="default: ROOT/results.parquet, or runs/ROOT/results.parquet for a "
                            "ROOT in the committed record (results/)")
    build.add_argument("--study", default=None,
                       help="study name of runs no study.json lists (default: ROOT's name)")
    build.set_defaults(handler=_results_build)
    _add_paper(commands)

"""``railbench study``: a study spec's grid run resumably (``run``), its status and price
(``status``), and finished runs copied in from elsewhere (``adopt``)."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from benchmark.cli.outputs import COMMITTED_RECORD, SCRATCH


def _study_run(args: argparse.Namespace) -> int:
    import signal

    from benchmark.study import run_study

    def stop(signum: int, frame: object) -> None:
        raise KeyboardInterrupt  # SIGTERM (schedulers, `kill`): stop as Ctrl-C does

    signal.signal(signal.SIGTERM, stop)
    if args.allow_dirty:  # the workers inherit it
        from benchmark.run.train import ALLOW_DIRTY_ENV

        os.environ[ALLOW_DIRTY_ENV] = "1"
    from benchmark.study.spec import load_study_spec, resolve_spec_path

    name = load_study_spec(resolve_spec_path(args.spec)).name
    record = COMMITTED_RECORD / "studies" / name
    if args.no_reuse and args.reuse is not None:
        raise ValueError("--no-reuse trains every run; it takes no --reuse")
    out = args.out or SCRATCH / "studies" / (f"{name}-retrain" if args.no_reuse else name)
    reuse = [] if args.no_reuse else (args.reuse if args.reuse is not None else [record])
    if args.no_reuse:
        from benchmark.study.runner import copied_runs

        copies = copied_runs(out, [record])
        if copies:
            raise ValueError(f"{out} holds {len(copies)} finished runs copied from another "
                             "study (e.g. the committed record), which --no-reuse would not "
                             f"train again; give another --out (default: "
                             f"{SCRATCH / 'studies' / (name + '-retrain')})")
    args.resume_in = out  # for the message if interrupted
    if args.fit and args.max_hours is None:
        raise ValueError("--fit needs --max-hours: the time left that a run's price must "
                         "fit in")
    existing = [str(source) for source in reuse if Path(source).exists()]
    print(f"study directory: {out}; " + (
        f"reusing the finished runs of {', '.join(existing)} (copied, not written)" if existing
        else "copying no finished runs in" + (" (--no-reuse)" if not reuse else
                                              f" (no record at {reuse[0]} to reuse)")
        + ": each run is trained here, or resumed from its checkpoint"),
          flush=True)
    report = run_study(args.spec, out, executor=args.executor, workers=args.workers,
                       address=args.address, shared_storage=args.shared_storage,
                       max_hours=args.max_hours,
                       retry_failed=args.retry_failed, progress=not args.quiet,
                       command=sys.argv, methods=args.methods,
                       demo_levels=args.demo_levels, tasks=args.tasks, seeds=args.seeds,
                       reuse=reuse, fit=args.fit,
                       speeds_from=args.speeds_from or [COMMITTED_RECORD])
    if args.build_results:
        from benchmark.report.paper import write_study_summary
        from benchmark.report.results import build_results_table

        table = report.out_dir / "results.parquet"
        try:
            print(f"wrote {build_results_table(report.out_dir, table)}")
        except ValueError:  # nothing evaluated yet (e.g. stopped before the first evaluation)
            print(f"no {table} yet: no run of the study has an evaluation")
        else:
            print(f"wrote {write_study_summary(table)} (per cell final success and auc with "
                  "95% CIs, and the claims' verdicts: read this first)")
    _print_status(report.out_dir, report.status)
    if report.stopped_by_time:
        print("stopped at the time budget (--max-hours); rerun the same command to continue")
    if report.not_fitting:
        print(f"not started: {len(report.not_fitting)} runs priced over the time left "
              f"(--fit): {', '.join(report.not_fitting)}")
    for line in reuse_lines(args.spec, name, report, reuse, record):
        print(line)
    return 1 if report.status.counts["failed"] else 0


def reuse_lines(spec: str, name: str, report, reuse: Sequence[Path],
                record: Path) -> list[str]:
    """The last lines of ``study run``: how many of the grid's finished runs are copies of
    the record and how many were trained (this time, and in all), and the way to train
    the copied ones instead, or, for a study with runs of its own, to compare them with
    the record."""
    sources = [source for source in reuse if Path(source).exists()]
    if sources or report.reused:
        reused = (f"reused {report.reused} finished runs copied from "
                  f"{', '.join(map(str, sources)) or 'other studies'} "
                  f"({report.reused_now} this time)")
    else:
        reused = ("reused no runs (" + ("--no-reuse" if not reuse else
                                         f"no record at {', '.join(map(str, reuse))}") + ")")
    lines = [f"{reused}; trained {report.trained} here ({report.trained_now} this time)"]
    if report.reused:
        lines.append(f"  the reused runs are the record's numbers, not trained on this "
                     f"machine; to train the grid (or a subset) yourself: railbench study run "
                     f"{spec} --no-reuse [--tasks T --methods M --demo-levels L --seeds S] "
                     f"(into {SCRATCH / 'studies' / (name + '-retrain')}; `nox -s ablation -- "
                     f"--no-reuse` with nox)")
    if report.trained and record.exists() and report.out_dir.resolve() != record.resolve():
        lines.append(f"  compare them with the record: railbench compare {report.out_dir} "
                     f"{record}")
    return lines


def _add_speeds_from(parser: argparse.ArgumentParser, purpose: str = "") -> None:
    """The ``--speeds-from`` option of the commands that price runs."""
    parser.add_argument("--speeds-from", type=Path, action="append", default=None,
                        metavar="DIR",
                        help=f"{purpose}price runs of a task and method this study has not "
                             "finished yet at the speed of finished runs under DIR (repeatable; "
                             f"default: {COMMITTED_RECORD}/, the committed record, where it "
                             "exists)")


def _print_status(out_dir: Path, status) -> None:
    counts = ", ".join(f"{count} {state}" for state, count in status.counts.items())
    print(f"{out_dir}: {status.total} runs: {counts}")
    for directory, reason in status.failed.items():
        print(f"  failed {directory}: {reason}")
    if status.uncommitted:
        print(f"  {len(status.uncommitted)} done run(s) trained from code no commit holds (not "
              "evidence: delete their directories and rerun them from a commit):")
        for directory in status.uncommitted:
            print(f"    {directory}")


def _study_status(args: argparse.Namespace) -> int:
    from benchmark.study import estimate_remaining, study_status
    from benchmark.study.executors import usable_cpus
    from benchmark.study.pricing import PRICED_BY_ANALOGY

    _print_status(args.out, study_status(args.out))
    references = [] if args.no_speeds_from else list(args.speeds_from or [COMMITTED_RECORD])
    estimate = estimate_remaining(args.out, references)
    workers = args.workers or usable_cpus()
    print(f"remaining: {estimate.core_hours:.1f} core-hours at measured speeds "
          f"(about {estimate.wall_hours(workers):.1f} h on {workers} workers, at best)")
    sources = sorted({source for source in estimate.priced_from.values()
                      if not source.startswith(PRICED_BY_ANALOGY)})
    if sources:
        print(f"  speeds measured by finished runs of the same task and method in: "
              f"{'; '.join(sources)}")
    for label, source in sorted(estimate.priced_from.items()):
        if source.startswith(PRICED_BY_ANALOGY):
            print(f"  {label} priced {source}")
    if estimate.unmeasured:
        runs = ", ".join(f"{method} ({count})" for method, count in estimate.unmeasured.items())
        print(f"  not priced (no finished run of that task and method to measure): {runs}")
    print(f"whole grid: {estimate.grid_core_hours:.1f} core-hours "
          f"({estimate.done_core_hours:.1f} done"
          + (", a lower bound: some runs not priced)" if estimate.unmeasured else ")"))
    if args.by_method:
        print(f"{'task/method':<28} {'runs':>5} {'done h':>7} {'left h':>7}  unpriced")
        for label, price in sorted(estimate.by_method.items()):
            print(f"{label:<28} {price.runs:>5} {price.done_core_hours:>7.1f} "
                  f"{price.remaining_core_hours:>7.1f}  {price.unpriced or ''}")
    return 0


def _study_adopt(args: argparse.Namespace) -> int:
    from benchmark.study.runner import adopt_from

    seeds = None if args.policy_seeds == ["all"] else {int(seed) for seed in args.policy_seeds}
    adoption = adopt_from(args.spec, args.out, args.source, policy_seeds=seeds,
                          with_policies=args.with_policies)
    for directory in adoption.adopted:
        print(f"adopted {directory}")
    skipped = adoption.explain()
    print(f"{len(adoption.adopted)} finished runs of {args.source} joined {args.out}"
          + (f"; left out: {skipped}" if skipped else ""))
    if not adoption.adopted and adoption.skipped["other"] and not adoption.skipped["present"]:
        print("  a run joins only if its spec, resolved config and evaluation protocol equal "
              "a grid run's: train it with the spec's settings (`railbench study run` does, "
              "or `railbench train` with the same --steps, --eval-every, --eval-episodes, "
              "--final-eval-episodes, --demo-episodes and --set overrides)")
    return 0


def add_commands(commands: argparse._SubParsersAction) -> None:
    """``study run|status|adopt``."""
    study = commands.add_parser("study", help="run a study spec (tasks x methods x levels x "
                                              "seeds) resumably; see ablations/")
    actions = study.add_subparsers(dest="study_command", required=True)
    run = actions.add_parser("run", help="run every run of SPEC not yet done into --out "
                                         "(rerun to resume)")
    run.add_argument("spec", help="a spec file, or a profile name: ablations/<name>.toml "
                                 "(smoke, reduced, paper, tuned, fetch-crosscheck, ...)")
    run.add_argument("--out", type=Path, default=None,
                     help="study directory (default: runs/studies/<study name>, outside the "
                          "committed record; give results/studies/<name> to add to it; only "
                          "this process writes it, Ray workers too unless --shared-storage)")
    run.add_argument("--reuse", type=Path, action="append", default=None,
                     help="a study directory whose finished runs of this grid are copied in "
                          "rather than trained again (repeatable; default: "
                          "results/studies/<study name>, the committed record)")
    run.add_argument("--no-reuse", action="store_true",
                     help="copy nothing: train every run (of the subset the filters select) "
                          "from scratch, into runs/studies/<study name>-retrain unless --out")
    run.add_argument("--executor", choices=("local", "ray"), default="local",
                     help="local: worker processes on this machine (default); ray: a Ray "
                          "cluster (--address)")
    run.add_argument("--address", default=None,
                     help="Ray cluster address (ray executor; default: start a local one)")
    run.add_argument("--shared-storage", action="store_true",
                     help="ray executor: the workers write --out themselves, which every node "
                          "must mount at the same path (NFS); default: each trains in a "
                          "scratch directory and ships its run here at every checkpoint")
    run.add_argument("--workers", type=int, default=None,
                     help="runs at once (default: the usable CPUs, or the Ray cluster's)")
    run.add_argument("--max-hours", type=float, default=None,
                     help="start nothing after this long; running runs stop at their next "
                          "evaluation, resumable")
    run.add_argument("--fit", action="store_true",
                     help="with --max-hours: start a run only if its price (as `railbench "
                          "study status` prices it) fits in the time left, taking the next "
                          "run in order that does; the others wait for a later invocation")
    _add_speeds_from(run, "--fit: ")
    run.add_argument("--retry-failed", action="store_true", help="run failed runs again")
    run.add_argument("--allow-dirty", action="store_true",
                     help="record runs even though the code differs from the commit (each "
                          "run records the diff's hash)")
    run.add_argument("--methods", nargs="+", default=None, metavar="METHOD",
                     help="run only these methods' runs this time, in this order")
    run.add_argument("--demo-levels", nargs="+", default=None, metavar="LEVEL",
                     help="run only the runs at these demonstration levels this time (and "
                          "those of methods without demonstrations)")
    run.add_argument("--tasks", nargs="+", default=None, metavar="TASK",
                     help="run only the runs on these tasks this time")
    run.add_argument("--seeds", nargs="+", type=int, default=None, metavar="SEED",
                     help="run only the runs of these seeds this time")
    run.add_argument("--build-results", action="store_true",
                     help="then write OUT/results.parquet (as `railbench results build OUT`)")
    run.add_argument("--quiet", action="store_true", help="no progress bars")
    run.set_defaults(handler=_study_run)
    status = actions.add_parser("status", help="runs done, running, interrupted, failed, "
                                               "pending")
    status.add_argument("out", type=Path, help="study directory")
    status.add_argument("--workers", type=int, default=None,
                        help="workers of the time estimate (default: the usable CPUs)")
    _add_speeds_from(status)
    status.add_argument("--no-speeds-from", action="store_true",
                        help="price only at the speed of this study's own finished runs")
    status.add_argument("--by-method", action="store_true",
                        help="also print the price of each task and method: runs, core-hours "
                             "done and remaining")
    status.set_defaults(handler=_study_status)
    adopt = actions.add_parser("adopt", help="copy finished runs of SPEC from another folder "
                                             "(e.g. `railbench train` output) into --out")
    adopt.add_argument("spec", help="a spec file or profile name")
    adopt.add_argument("--out", type=Path, required=True, help="study directory")
    adopt.add_argument("--from", dest="source", type=Path, required=True,
                       help="folder searched for run directories")
    adopt.add_argument("--policy-seeds", nargs="+", default=["0"], metavar="SEED",
                       help="copy the kept policy files of runs of these seeds (default: 0, "
                            "as the committed records keep them; `all` for every seed); "
                            "run.json lists every run's policies either way")
    adopt.add_argument("--with-policies", action="store_true",
                       help="adopt only runs whose kept policy files are there (e.g. the "
                            "showcase reusing the grid's runs that can be watched)")
    adopt.set_defaults(handler=_study_adopt)

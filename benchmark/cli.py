"""The ``railbench`` command: thin argument parsing over library functions."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

Handler = Callable[[argparse.Namespace], int]

DELEGATED: dict[tuple[str, ...], tuple[str, str]] = {
    ("tune",): ("benchmark.tune_cli", "Optuna tuning: one study, or the tuning protocol"),
    ("verify",): ("benchmark.verify", "replay committed runs' first env steps at their commit "
                                      "and compare exactly (the quick reproduction check)"),
    ("report", "parity"): ("benchmark.measure.parity",
                           "compare the tasks with Gymnasium-Robotics Fetch (results/parity/)"),
    ("report", "env-bench"): ("benchmark.measure.env_bench_report",
                              "env throughput report from pytest-benchmark JSON"),
    ("report", "training-bench"): ("benchmark.measure.training_bench_report",
                                   "training throughput report from pytest-benchmark JSON"),
}
"""Command words -> (module with ``main(argv, prog)`` and ``build_parser(prog)``, help)."""


def delegated_parser(words: tuple[str, ...]) -> argparse.ArgumentParser:
    """The parser of a delegated command, as ``railbench WORDS`` shows it."""
    import importlib

    module = importlib.import_module(DELEGATED[words][0])
    return module.build_parser("railbench " + " ".join(words))


COMMITTED_RECORD = Path("results")
"""The committed run records (relative to the working directory, the checkout's root)."""
RECORD_DIRS = (COMMITTED_RECORD, Path("paper"))
"""The tracked outputs: no command writes into them unless its ``--out`` says so."""
SCRATCH = Path("runs")
"""Where every command's default output goes (not tracked by git)."""


def outside_record(path: Path | str) -> Path:
    """``path``, or where a default output that would land in the committed record
    (:data:`RECORD_DIRS`, relative to the working directory) goes instead: the same path
    under ``runs/`` (``results/runs/summary.md`` -> ``runs/results/runs/summary.md``).
    Maintainers rewrite the record by passing ``--out`` explicitly."""
    path = Path(path)
    absolute = path.resolve()
    for record in RECORD_DIRS:
        root = record.resolve()
        if absolute == root or root in absolute.parents:
            return SCRATCH / absolute.relative_to(Path.cwd().resolve())
    return path


def _demo_play(args: argparse.Namespace) -> int:
    from benchmark.demos.playback import play_demonstrator

    summary = play_demonstrator(args.task, episodes=args.episodes, seed=args.seed,
                                progress=not args.quiet)
    print(f"{args.task}: scripted demonstrator success {summary.success_rate:.3f} "
          f"({summary.successes}/{summary.episodes} episodes, seeds {args.seed}..."
          f"{args.seed + args.episodes - 1}), mean return {summary.mean_return:.2f}")
    return 0


def _demos_generate(args: argparse.Namespace) -> int:
    from benchmark.demos import datasets

    path = args.out or datasets.default_path(args.task, args.level, args.episodes, args.seed)
    dataset = datasets.generate_dataset(args.task, args.level, args.episodes, args.seed,
                                        levels_path=args.levels, progress=not args.quiet)
    datasets.save_dataset(dataset, path)
    measured = dataset.quality
    low, high = measured["success_ci95"]
    print(f"wrote {path}")
    print(f"{args.task} {args.level}: success {measured['success_rate']:.3f} "
          f"(95% CI {low:.3f}-{high:.3f}, {measured['successes']}/{measured['episodes']}), "
          f"mean return {measured['mean_return']:.2f}, "
          f"mean final distance {measured['mean_final_distance_m']:.4f} m")
    return 0


def _demos_info(args: argparse.Namespace) -> int:
    from benchmark.demos import datasets

    print(datasets.describe(datasets.load_dataset(args.path, expected_task=args.task)))
    return 0


def _demos_report(args: argparse.Namespace) -> int:
    from benchmark.demos import report as demo_report

    command = "railbench " + " ".join(args.argv)
    files = demo_report.write_quality_report(args.tasks, episodes=args.episodes, seed=args.seed,
                                             out_dir=args.out, levels_path=args.levels,
                                             progress=not args.quiet, command=command)
    for row in files.rows:
        low, high = row.quality["success_ci95"]
        print(f"{row.task:>12} {row.level:<6}  success {row.quality['success_rate']:.3f} "
              f"({low:.3f}-{high:.3f})  {'reused' if row.reused else 'generated'} "
              f"{row.dataset_path}")
    print(f"wrote {files.markdown}, {files.figure}, {files.table}")
    return 0


def _add_demos(commands: argparse._SubParsersAction) -> argparse._SubParsersAction:
    from benchmark.demos import quality
    from benchmark.demos import report as demo_report

    demos = commands.add_parser("demos", help="demonstration datasets at controlled quality")
    actions = demos.add_subparsers(dest="demos_command", required=True)

    generate = actions.add_parser(
        "generate", help="generate a dataset of degraded scripted demonstrations")
    generate.add_argument("--task", required=True, choices=demo_report.demonstrated_tasks(),
                          help="the task demonstrated")
    generate.add_argument("--level", required=True, choices=quality.LEVELS,
                          help="the quality level (ablations/demo_levels.toml)")
    generate.add_argument("--episodes", type=int, default=100,
                          help="demonstration episodes (default: 100)")
    generate.add_argument("--seed", type=int, default=0, help="root seed of the dataset")
    generate.add_argument("--out", type=Path, default=None,
                          help="output file (default: the cache, $RAILBENCH_CACHE/demos/...)")
    generate.add_argument("--levels", type=Path, default=None,
                          help="levels file (default: ablations/demo_levels.toml)")
    generate.add_argument("--quiet", action="store_true", help="no progress bar")
    generate.set_defaults(handler=_demos_generate)

    info = actions.add_parser("info", help="validate a dataset file and print its metadata")
    info.add_argument("path", type=Path, help="a dataset file (.npz)")
    info.add_argument("--task", default=None, help="fail unless the dataset is for this task")
    info.set_defaults(handler=_demos_info)

    report = actions.add_parser(
        "report", help="write the quality report (quality.md, .png, .json) of the ladder")
    report.add_argument("--tasks", nargs="+", default=list(demo_report.report_tasks()),
                        choices=demo_report.demonstrated_tasks(),
                        help=f"tasks reported (default: {' '.join(demo_report.report_tasks())})")
    report.add_argument("--episodes", type=int, default=500, help="episodes per level")
    report.add_argument("--seed", type=int, default=0, help="root seed of every dataset")
    report.add_argument("--out", type=Path, default=SCRATCH / "demos",
                        help="where the report goes (default: runs/demos; the committed "
                             f"report is {demo_report.DEFAULT_OUT_DIR})")
    report.add_argument("--out-dir", dest="out", type=Path, help=argparse.SUPPRESS)  # old name
    report.add_argument("--levels", type=Path, default=None,
                        help="levels file (default: ablations/demo_levels.toml)")
    report.add_argument("--quiet", action="store_true", help="no progress bars")
    report.set_defaults(handler=_demos_report)

    export = actions.add_parser(
        "export", help="write the datasets in another format (minari: one Minari dataset per "
                       "task and level)")
    export.add_argument("--format", required=True, choices=("minari",),
                        help="the format written (minari: needs the minari extra)")
    export.add_argument("--tasks", nargs="+", default=list(demo_report.report_tasks()),
                        choices=demo_report.demonstrated_tasks(),
                        help=f"tasks exported (default: {' '.join(demo_report.report_tasks())})")
    export.add_argument("--demo-levels", nargs="+", default=list(quality.LEVELS),
                        choices=quality.LEVELS, metavar="LEVEL",
                        help="quality levels exported (default: all)")
    export.add_argument("--episodes", type=int, default=100,
                        help="episodes per dataset (default: 100, what the studies train on)")
    export.add_argument("--seed", type=int, default=0, help="root seed of every dataset")
    export.add_argument("--out", type=Path, default=SCRATCH / "minari",
                        help="the Minari datasets folder written (its MINARI_DATASETS_PATH; "
                             "default: %(default)s)")
    export.add_argument("--quiet", action="store_true", help="no progress bars")
    export.set_defaults(handler=_demos_export)
    return actions


def _demos_export(args: argparse.Namespace) -> int:
    from benchmark.demos import minari_export

    minari_export.require_minari()  # a missing extra: one line, exit 2 (main's handler)
    for exported in minari_export.export_datasets(args.tasks, args.demo_levels, args.out,
                                                  episodes=args.episodes, seed=args.seed,
                                                  progress=not args.quiet):
        print(f"{exported.dataset_id}: {exported.episodes} episodes, success "
              f"{exported.success_rate:.3f} -> {exported.path}")
    print(f"load with: MINARI_DATASETS_PATH={args.out} python -c \"import minari; "
          f"minari.load_dataset('{minari_export.NAMESPACE}/Push/poor-v0')\"")
    return 0


def _methods(args: argparse.Namespace) -> int:
    from benchmark.methods.registry import method_names

    print("\n".join(method_names()))
    return 0


def _parse_overrides(pairs: Sequence[str]) -> dict[str, object]:
    """``field=value`` pairs; values parsed as TOML scalars (``0.5``, ``true``, ``"x"``)."""
    import tomllib

    overrides: dict[str, object] = {}
    for pair in pairs:
        field, sep, value = pair.partition("=")
        if not sep or not field:
            raise ValueError(f"--set expects FIELD=VALUE; got {pair!r}")
        try:
            overrides[field] = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            overrides[field] = value
    return overrides


def _train(args: argparse.Namespace) -> int:
    from benchmark.common.extras import require_task_extra
    from benchmark.runs import RunSpec, default_run_directory, train_run

    require_task_extra(args.task)  # before a run directory is made
    spec = RunSpec(method=args.method, task=args.task, seed=args.seed,
                   budget_env_steps=args.steps, demo_level=args.demos,
                   demo_episodes=args.demo_episodes, demo_seed=args.demo_seed,
                   config_overrides=_parse_overrides(args.set),
                   eval_every_env_steps=args.eval_every, eval_episodes=args.eval_episodes,
                   eval_final_episodes=args.final_eval_episodes)
    directory = args.out or default_run_directory(spec)
    print(f"run {spec.run_id} -> {directory}")
    result = train_run(spec, directory, progress=not args.quiet, command=sys.argv,
                       allow_dirty=args.allow_dirty or None)
    if result.already_done:
        print(f"already done: {directory}")
    elif result.resumed_from_env_steps is not None:
        print(f"resumed after env step {result.resumed_from_env_steps}")
    last = result.records[-1]
    tail = result.records[-5:]
    mean_tail = sum(r.success_rate for r in tail) / len(tail)
    print(f"{spec.method} on {spec.task}: final success {last.success_rate:.2f} at "
          f"{last.env_steps} env steps (mean of last {len(tail)} evaluations {mean_tail:.2f}), "
          f"wall {last.wall_s:.0f} s")
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from benchmark.common.extras import require_task_extra
    from benchmark.run.replay import evaluate_run, parse_at

    if args.task is not None:
        require_task_extra(args.task)
    replay = evaluate_run(args.run_dir, parse_at(args.at), args.episodes, args.task,
                          args.video, args.video_episodes)
    print(replay.describe())
    if args.video is not None:
        print(f"video: {args.video}")
    return 0


def _runs_summary(args: argparse.Namespace) -> int:
    from benchmark.report.curves import write_summary

    out = args.out or outside_record(args.root)
    for path in write_summary(args.root, out):
        print(path)
    return 0


def _study_run(args: argparse.Namespace) -> int:
    import signal

    from benchmark.study import run_study

    def stop(signum: int, frame: object) -> None:
        raise KeyboardInterrupt  # SIGTERM (schedulers, `kill`): stop as Ctrl-C does

    signal.signal(signal.SIGTERM, stop)
    if args.allow_dirty:  # the workers inherit it
        from benchmark.runs import ALLOW_DIRTY_ENV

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
                       address=args.address, max_hours=args.max_hours,
                       retry_failed=args.retry_failed, progress=not args.quiet,
                       command=sys.argv, methods=args.methods,
                       demo_levels=args.demo_levels, tasks=args.tasks, seeds=args.seeds,
                       reuse=reuse, fit=args.fit,
                       speeds_from=args.speeds_from or [COMMITTED_RECORD])
    if args.build_results:
        from benchmark.report.paper import write_study_summary
        from benchmark.results import build_results_table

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
    from benchmark.study.runner import PRICED_BY_ANALOGY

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


def _results_build(args: argparse.Namespace) -> int:
    from benchmark.results import build_results_table, read_results_table

    out = args.out or outside_record(Path(args.root) / "results.parquet")
    path = build_results_table(args.root, out, study=args.study)
    table = read_results_table(path)
    print(f"wrote {path}: {len(table)} rows from {table['run_id'].nunique()} runs")
    return 0


DEFAULT_PAPER_OUT = SCRATCH / "paper"
"""``railbench paper``'s default output (``nox -s paper`` passes ``--out paper``)."""
DEFAULT_LEADERBOARD_OUT = SCRATCH / "leaderboard.md"
"""``railbench leaderboard``'s default output (``nox -s paper`` passes the committed one)."""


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
    from benchmark import leaderboard
    from benchmark.report.paper import read_inputs, write_leaderboard
    from benchmark.report.stats import DEFAULT_REPS

    study = args.study
    if args.method is not None:
        plan = leaderboard.plan_entry(args.method, args.plugin, profile=args.profile,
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
        table = leaderboard.run_entry(args.method, args.plugin, profile=args.profile,
                                      root=args.entries, workers=args.workers,
                                      progress=not args.quiet)
        print(f"{args.method}: {table}")
    elif args.dry_run:
        raise ValueError("--dry-run plans a leaderboard entry: give --method")
    if args.method is not None or args.results is None:
        from benchmark.report.paper import DEFAULT_RESULTS

        base = args.results or (leaderboard.reference_table(args.profile)
                                if args.method is not None else DEFAULT_RESULTS)
        inputs = leaderboard.leaderboard_inputs(
            [base, *leaderboard.entry_tables(args.entries)], study=study, spec=args.spec)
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


def _study_adopt(args: argparse.Namespace) -> int:
    from benchmark.study.runner import adopt_from

    seeds = None if args.policy_seeds == ["all"] else {int(seed) for seed in args.policy_seeds}
    adoption = adopt_from(args.spec, args.out, args.source, policy_seeds=seeds)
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


def _add_study(commands: argparse._SubParsersAction) -> None:
    study = commands.add_parser("study", help="run a study spec (tasks x methods x levels x "
                                              "seeds) resumably; see ablations/")
    actions = study.add_subparsers(dest="study_command", required=True)
    run = actions.add_parser("run", help="run every run of SPEC not yet done into --out "
                                         "(rerun to resume)")
    run.add_argument("spec", help="a spec file, or a profile name: ablations/<name>.toml "
                                 "(smoke, reduced, paper, tuned, fetch-crosscheck, ...)")
    run.add_argument("--out", type=Path, default=None,
                     help="study directory (default: runs/studies/<study name>, outside the "
                          "committed record; give results/studies/<name> to add to it; every "
                          "worker, on a cluster too, must see it: a shared file system)")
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
    adopt.set_defaults(handler=_study_adopt)

    # Commands with their own module's parser, dispatched by main() (their imports are
    # heavy, so they are not built for every command); listed here for --help.
    commands.add_parser("tune", help="Optuna tuning: one study, or the tuning protocol "
                                     "(`railbench tune --help`)")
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


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every sub-command."""
    import tasks
    from benchmark.evaluation import DEFAULT_EVAL_EPISODES, DEFAULT_EVAL_EVERY_ENV_STEPS

    parser = argparse.ArgumentParser(
        prog="railbench",
        description="The RAIL benchmark: tasks and their demonstrations, training runs, "
                    "studies (tasks x methods x demo levels x seeds), their results table, "
                    "the paper's tables and figures, and the leaderboard.")
    commands = parser.add_subparsers(dest="command", required=True)

    demo_actions = _add_demos(commands)
    # `demos play`; `demo-play` is its old name, kept so existing scripts still run.
    for play in (demo_actions.add_parser(
                     "play", help="run the scripted demonstrator and print its success rate"),
                 commands.add_parser("demo-play", help="the old name of `demos play`")):
        play.add_argument("--task", required=True, choices=tasks.task_names(),
                          help="the task to play")
        play.add_argument("--episodes", type=int, default=100, help="episodes to play")
        play.add_argument("--seed", type=int, default=0, help="seed of the first episode")
        play.add_argument("--quiet", action="store_true", help="no progress bar")
        play.set_defaults(handler=_demo_play)
    methods = commands.add_parser("methods", help="list the registered methods, one per line")
    methods.set_defaults(handler=_methods)

    train = commands.add_parser(
        "train", help="train one method into a run directory (rerun to resume)")
    train.add_argument("--method", required=True, help="a name from `railbench methods`")
    train.add_argument("--task", required=True, choices=tasks.task_names(),
                       help="the task (FetchPush-v4, FetchPickAndPlace-v4: the fetch extra)")
    train.add_argument("--demos", default=None, metavar="LEVEL",
                       help="demonstration quality level (expert, good, medium, poor)")
    train.add_argument("--demo-episodes", type=int, default=100,
                       help="demonstration episodes in the dataset (default: 100)")
    train.add_argument("--demo-seed", type=int, default=0,
                       help="root seed of the demonstration dataset (default: 0)")
    train.add_argument("--steps", type=int, default=200_000, help="env-step budget")
    train.add_argument("--seed", type=int, default=0,
                       help="root seed of the run (default: 0)")
    train.add_argument("--eval-every", type=int, default=DEFAULT_EVAL_EVERY_ENV_STEPS,
                       help=f"env steps between evals (default {DEFAULT_EVAL_EVERY_ENV_STEPS})")
    train.add_argument("--eval-episodes", type=int, default=DEFAULT_EVAL_EPISODES,
                       help=f"test episodes per evaluation (default {DEFAULT_EVAL_EPISODES})")
    train.add_argument("--final-eval-episodes", type=int, default=None,
                       help="test episodes of the evaluation at the end of the budget "
                            "(default: --eval-episodes)")
    train.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                       help="override a method config field (repeatable)")
    train.add_argument("--out", type=Path, default=None,
                       help="run directory (default: "
                            "runs/<task>/<method>[-<level>]/seed<k>-<steps>)")
    train.add_argument("--quiet", action="store_true", help="no progress bar")
    train.add_argument("--allow-dirty", action="store_true",
                       help="record the run even though the code differs from the commit")
    train.set_defaults(handler=_train)

    evaluate = commands.add_parser(
        "evaluate", help="re-evaluate a run's kept policy (its test episodes: the recorded "
                         "success), on its task or another of the same layout; --video "
                         "renders it")
    evaluate.add_argument("run_dir", type=Path, help="a run directory (with run.json)")
    evaluate.add_argument("--at", default="final",
                          help="which kept policy: final (default), 50k, or env steps")
    evaluate.add_argument("--episodes", type=int, default=None,
                          help="test episodes (default: as many as the run's evaluation at "
                               "that step played)")
    evaluate.add_argument("--task", default=None, choices=tasks.task_names(),
                          help="evaluate on this task (the same observation layout; default: "
                               "the run's), e.g. FetchPush-v4 for a Push policy")
    evaluate.add_argument("--video", type=Path, default=None, metavar="OUT",
                          help="also write a captioned video of its first test episodes "
                               "(.gif, or .mp4 with the video extra; rendering needs "
                               "MUJOCO_GL=egl)")
    evaluate.add_argument("--video-episodes", type=int, default=2,
                          help="episodes in the video (default: 2)")
    evaluate.set_defaults(handler=_evaluate)

    runs_parser = commands.add_parser("runs", help="reports rebuilt from run directories")
    runs_actions = runs_parser.add_subparsers(dest="runs_command", required=True)
    summary = runs_actions.add_parser(
        "summary", help="OUT/summary.md (a row per run) and OUT/curves.png")
    summary.add_argument("root", type=Path, help="folder holding run directories")
    summary.add_argument("--out", type=Path, default=None,
                         help="folder written (default: ROOT, or runs/ROOT for a ROOT in the "
                              "committed record, results/)")
    summary.set_defaults(handler=_runs_summary)
    _add_study(commands)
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


if __name__ == "__main__":
    raise SystemExit(main())

"""``railbench demos``: the demonstration datasets at controlled quality (generate, info,
report, export, play), and ``demo-play``, the old name of ``demos play``."""

from __future__ import annotations

import argparse
from pathlib import Path

from benchmark.cli.outputs import SCRATCH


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


def add_commands(commands: argparse._SubParsersAction) -> None:
    """``demos generate|info|report|export|play`` and ``demo-play``."""
    import tasks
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
    # `demos play`; `demo-play` is its old name, kept so existing scripts still run.
    for play in (actions.add_parser(
                     "play", help="run the scripted demonstrator and print its success rate"),
                 commands.add_parser("demo-play", help="the old name of `demos play`")):
        play.add_argument("--task", required=True, choices=tasks.task_names(),
                          help="the task to play")
        play.add_argument("--episodes", type=int, default=100, help="episodes to play")
        play.add_argument("--seed", type=int, default=0, help="seed of the first episode")
        play.add_argument("--quiet", action="store_true", help="no progress bar")
        play.set_defaults(handler=_demo_play)

"""One run: ``railbench methods`` (what ``train --method`` takes), ``train`` (a run
directory, resumable), ``evaluate`` (a kept policy replayed) and ``runs summary`` (reports
rebuilt from run directories)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from benchmark.cli.outputs import outside_record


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
    from benchmark.run.directory import default_run_directory
    from benchmark.run.spec import RunSpec
    from benchmark.run.train import train_run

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
    from benchmark.run.replay import evaluate_run, parse_at, write_replay

    if args.task is not None:
        require_task_extra(args.task)
    if args.out is not None and args.out.suffix.lower() != ".json":  # before the episodes
        raise ValueError(f"--out {args.out}: the result is written as JSON; name a .json "
                         "file")
    replay = evaluate_run(args.run_dir, parse_at(args.at), args.episodes, args.task,
                          args.video, args.video_episodes)
    print(replay.describe())
    if args.video is not None:
        print(f"video: {args.video}")
    if args.out is not None:
        print(f"wrote {write_replay(replay, args.out)}")
    return 0


def _runs_summary(args: argparse.Namespace) -> int:
    from benchmark.report.curves import write_summary

    out = args.out or outside_record(args.root)
    for path in write_summary(args.root, out):
        print(path)
    return 0


def add_commands(commands: argparse._SubParsersAction) -> None:
    """``methods``, ``train``, ``evaluate`` and ``runs summary``."""
    import tasks
    from benchmark.core.evaluation import DEFAULT_EVAL_EPISODES, DEFAULT_EVAL_EVERY_ENV_STEPS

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
    evaluate.add_argument("--out", type=Path, default=None, metavar="FILE.json",
                          help="also write the result with its provenance (command, commit, "
                               "versions, host) as JSON, e.g. to commit a transfer number")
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

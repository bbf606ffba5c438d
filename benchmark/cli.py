"""The ``railbench`` command: thin argument parsing over library functions."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

Handler = Callable[[argparse.Namespace], int]


def _demo_play(args: argparse.Namespace) -> int:
    from tasks.playback import play_demonstrator

    summary = play_demonstrator(args.task, episodes=args.episodes, seed=args.seed,
                                progress=not args.quiet)
    print(f"{args.task}: scripted demonstrator success {summary.success_rate:.3f} "
          f"({summary.successes}/{summary.episodes} episodes, seeds {args.seed}..."
          f"{args.seed + args.episodes - 1}), mean return {summary.mean_return:.2f}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every sub-command."""
    import tasks

    parser = argparse.ArgumentParser(prog="railbench", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)

    play = commands.add_parser("demo-play", help="run the scripted demonstrator and print its success rate")
    play.add_argument("--task", required=True, choices=tasks.TASK_NAMES)
    play.add_argument("--episodes", type=int, default=100)
    play.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    play.add_argument("--quiet", action="store_true", help="no progress bar")
    play.set_defaults(handler=_demo_play)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``railbench`` console script."""
    args = build_parser().parse_args(argv)
    handler: Handler = args.handler
    try:
        return handler(args)
    except (ValueError, FileNotFoundError) as error:
        print(f"railbench {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())

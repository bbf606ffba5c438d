"""Is a recorded run reproducible from its commit? Replay its first env steps there.

A run recorded from a dirty tree names a commit, but its code may have differed from it.
Runs are deterministic (same seed, same machine, same numbers), so training the run's
spec for its first ``steps`` env steps with the code of that commit, in a scratch git
worktree, must give the recorded curve's first records exactly (every field but wall
time: success, returns, distances and the diagnostics' means, all floats). Equal: the
commit holds the run's code (for the path the prefix exercises). Different: it does not,
and the run cannot stand behind a table.

``python -m benchmark.verify RUN_DIR... --steps 10000 --out results/audit/reproduction.md``
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

from benchmark.common import provenance
from benchmark.common.fileio import atomic_write_text
from benchmark.runs import read_curve, read_run_record
from benchmark.study.spec import toml_value


@dataclasses.dataclass(frozen=True)
class Verification:
    """The outcome for one run directory."""

    directory: Path
    commit: str | None
    dirty: bool | None
    compared: int
    """Records compared (those at or before the replayed steps)."""
    steps: int
    """Env steps replayed."""
    reproduced: bool
    detail: str


def train_command(spec: dict, steps: int, out: Path) -> list[str]:
    """``railbench train`` arguments for the first ``steps`` env steps of a recorded spec."""
    command = [sys.executable, "-m", "benchmark.cli", "train", "--method", spec["method"],
               "--task", spec["task"], "--seed", str(spec["seed"]), "--steps", str(steps),
               "--demo-episodes", str(spec.get("demo_episodes", 100)),
               "--demo-seed", str(spec.get("demo_seed", 0)),
               "--eval-every", str(spec["eval_every_env_steps"]),
               "--eval-episodes", str(spec["eval_episodes"]), "--out", str(out), "--quiet"]
    if spec.get("demo_level"):
        command += ["--demos", spec["demo_level"]]
    for field, value in spec.get("config_overrides", {}).items():
        command += ["--set", f"{field}={toml_value(value)}"]
    return command


def _comparable(record) -> dict:
    """A record's fields without wall times (``wall_s``, ``fit_wall_s``, ...): the only
    numbers a deterministic run does not repeat."""
    row = record.to_dict() if hasattr(record, "to_dict") else dict(record)
    return {name: value for name, value in row.items() if not name.endswith("wall_s")}


def verify_run(directory: Path | str, steps: int) -> Verification:
    """Replay the run's first ``steps`` env steps at its commit; compare exactly."""
    directory = Path(directory)
    run = read_run_record(directory)
    git = run["provenance"].get("git", {})
    commit, dirty = git.get("commit"), git.get("dirty")
    if not commit:
        return Verification(directory, None, dirty, 0, steps, False, "no commit recorded")
    recorded = [r for r in read_curve(directory) if r.env_steps <= steps]
    with tempfile.TemporaryDirectory(prefix="railbench-verify-") as scratch:
        source = Path(scratch) / "source"
        subprocess.run(["git", "worktree", "add", "--detach", "-q", str(source), commit],
                       cwd=provenance.REPO_ROOT, check=True, capture_output=True)
        try:
            out = Path(scratch) / "run"
            env = {**os.environ, "PYTHONPATH": str(source), "MUJOCO_GL": "disable",
                   "RAILBENCH_ALLOW_DIRTY": "1"}
            done = subprocess.run(train_command(run["spec"], steps, out), cwd=source, env=env,
                                  capture_output=True, text=True)
            if done.returncode != 0:
                tail = (done.stderr or done.stdout).strip().splitlines()[-1:] or ["?"]
                return Verification(directory, commit, dirty, 0, steps, False,
                                    f"the commit's code does not run the spec: {tail[0]}")
            replayed = [r for r in read_curve(out) if r.env_steps <= steps]
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(source)],
                           cwd=provenance.REPO_ROOT, capture_output=True)
    pairs = list(zip(recorded, replayed, strict=False))
    for ours, theirs in pairs:
        a, b = _comparable(ours), _comparable(theirs)
        if a != b:
            differing = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
            return Verification(directory, commit, dirty, len(pairs), steps, False,
                                f"differs at env step {ours.env_steps} in {differing[:4]}")
    if len(recorded) != len(replayed) or not pairs:
        return Verification(directory, commit, dirty, len(pairs), steps, False,
                            f"{len(recorded)} recorded vs {len(replayed)} replayed records")
    return Verification(directory, commit, dirty, len(pairs), steps, True,
                        f"identical through env step {pairs[-1][0].env_steps}")


def render(results: Sequence[Verification], steps: int,
           command: Sequence[str] | None = None) -> str:
    """The audit table (``steps``: the default replay length), with the audit's own
    provenance."""
    lines = ["# Reproduction audit", "",
             "> Generated by `python -m benchmark.verify`; do not edit, rerun it.", "",
             provenance.to_markdown(provenance.collect(command)), "",
             f"Each run's spec trained for its first {steps} env steps (unless its row says "
             "otherwise) with the code of the "
             "commit it records (a scratch git worktree), then every field of its first "
             "evaluation records but wall times compared exactly with the recorded curve.",
             "",
             "| run | commit | tree was dirty | env steps replayed | records compared | "
             "reproduced | detail |", "|---|---|---|---|---|---|---|"]
    for result in results:
        lines.append(f"| `{result.directory.as_posix()}` | `{(result.commit or '-')[:7]}` | "
                     f"{'yes' if result.dirty else 'no'} | {result.steps} | {result.compared} | "
                     f"{'yes' if result.reproduced else '**no**'} | {result.detail} |")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m benchmark.verify RUN_DIR... --steps N --out FILE``."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run directories")
    parser.add_argument("--steps", type=int, default=10_000, help="env steps to replay")
    parser.add_argument("--steps-for", action="append", default=[], metavar="METHOD=N",
                        help="another number of env steps for one method's runs (e.g. an "
                             "on-policy method that evaluates less often)")
    parser.add_argument("--out", type=Path, required=True, help="Markdown audit to write")
    args = parser.parse_args(argv)
    steps_for = {method: int(n) for method, n in (item.split("=", 1) for item in args.steps_for)}
    results = []
    for directory in args.runs:
        method = read_run_record(directory)["spec"]["method"]
        result = verify_run(directory, steps_for.get(method, args.steps))
        print(f"{directory}: {'reproduced' if result.reproduced else 'NOT reproduced'} "
              f"({result.detail})", flush=True)
        results.append(result)
    atomic_write_text(args.out, render(results, args.steps, sys.argv))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

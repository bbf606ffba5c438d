"""Is a recorded run reproducible from its commit? Replay its first env steps there.

A run recorded from a dirty tree names a commit, but its code may have differed from it.
Runs are deterministic (same seed, same machine, same numbers), so training the run's
spec for its first ``steps`` env steps with the code of that commit, in a scratch git
worktree, must give the recorded curve's first records exactly (every field but wall
time: success, returns, distances and the diagnostics' means, all floats). Equal: the
commit holds the run's code (for the path the prefix exercises). Different, on the CPU
model the run was recorded on: it does not, and the run cannot stand behind a table.
Different on another CPU model says nothing about the code (floating-point kernels differ
between models), and the row says so.

``python -m benchmark.verify RUN_DIR... --steps 10000 --out results/audit/reproduction.md``

The same exact comparison, with no training, answers a second question: when a cell's run
identity changed (a new config field, another final evaluation) and a study trained the
cell again, did the new run repeat the earlier one's training? ``--earlier-in STUDY_DIR``
pairs each run under the study that its index no longer lists with the listed run of the
same task, method, demo level and seed, and says how many leading records are identical,
beside the CPU each run was trained on: floating-point kernels differ between CPU models,
so two runs of one seed repeat each other only on the same model.

``python -m benchmark.verify --earlier-in results/studies/reduced --out results/audit/reruns.md``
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
from benchmark.results import test_episodes
from benchmark.runs import find_run_directories, read_curve, read_run_record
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
    cpus: tuple[str, str] = ("unknown", "unknown")
    """The CPU models the run's replayed steps were recorded on and replayed on."""


def segment_cpus(run: dict) -> list[str]:
    """The CPU model each segment of a run record was trained on, in order (``unknown``
    where its provenance has none; a run never resumed is one segment)."""
    segments = run.get("segments") or [run]
    return [s.get("provenance", {}).get("host", {}).get("cpu") or "unknown" for s in segments]


def run_cpus(run: dict) -> str:
    """A run's CPU models, in order, without repeats: ``A + B`` for a run resumed on B."""
    return " + ".join(dict.fromkeys(segment_cpus(run)))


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
    cpus = (segment_cpus(run)[0], provenance.cpu_model())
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
                                    f"the commit's code does not run the spec: {tail[0]}", cpus)
            replayed = [r for r in read_curve(out) if r.env_steps <= steps]
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(source)],
                           cwd=provenance.REPO_ROOT, capture_output=True)
    pairs = list(zip(recorded, replayed, strict=False))
    for ours, theirs in pairs:
        a, b = _comparable(ours), _comparable(theirs)
        if a != b:
            differing = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
            detail = f"differs at env step {ours.env_steps} in {differing[:4]}"
            if cpus[0] != cpus[1]:
                detail += (f"; recorded on {cpus[0]}, replayed on {cpus[1]}: another CPU "
                           "model's floating-point kernels differ, so this does not show "
                           "that the commit's code differs")
            return Verification(directory, commit, dirty, len(pairs), steps, False, detail, cpus)
    if len(recorded) != len(replayed) or not pairs:
        return Verification(directory, commit, dirty, len(pairs), steps, False,
                            f"{len(recorded)} recorded vs {len(replayed)} replayed records", cpus)
    return Verification(directory, commit, dirty, len(pairs), steps, True,
                        f"identical through env step {pairs[-1][0].env_steps}", cpus)


@dataclasses.dataclass(frozen=True)
class Agreement:
    """How far a run's records repeat those of an earlier run of its cell and seed: which
    fields differ, each from the env step it first differs at."""

    earlier: Path
    later: Path
    records: int
    """Records both runs have (compared in order)."""
    identical: int
    """Leading records equal in every field but wall times."""
    detail: str
    cpus: tuple[str, str] = ("unknown", "unknown")
    """The CPU models each run was trained on (earlier, later)."""


def _in_todays_schema(run: dict, record) -> dict:
    """A record's comparable fields as run.json schema 3 names them: before it, ``episodes``
    counted the training episodes so far (now ``collected_episodes``)."""
    row = _comparable(record)
    if run.get("schema_version", 1) < 3 and "episodes" in row:
        row["collected_episodes"] = row.pop("episodes")
        row["episodes"] = test_episodes(run, record)
    return row


def compare_runs(earlier: Path | str, later: Path | str) -> Agreement:
    """Compare two runs' evaluation records in order, exactly, on the fields both record
    (wall times aside; a later schema's extra diagnostics are named, not compared)."""
    earlier, later = Path(earlier), Path(later)
    runs = read_run_record(earlier), read_run_record(later)
    rows = [[_in_todays_schema(run, r) for r in read_curve(d)]
            for run, d in zip(runs, (earlier, later), strict=True)]
    pairs = list(zip(*rows, strict=False))
    cpus = (run_cpus(runs[0]), run_cpus(runs[1]))
    if not pairs:
        return Agreement(earlier, later, 0, 0, "no records to compare", cpus)
    first_difference: dict[str, int] = {}  # field -> the env step it first differs at
    identical = None
    for index, (a, b) in enumerate(pairs):
        differing = [k for k in set(a) & set(b) if a[k] != b[k]]
        for field in differing:
            first_difference.setdefault(field, a["env_steps"])
        if differing and identical is None:
            identical = index
    identical = len(pairs) if identical is None else identical
    if not first_difference:
        detail = f"identical through env step {pairs[-1][0]['env_steps']}"
    else:
        by_step: dict[int, list[str]] = {}
        for field, step in first_difference.items():
            by_step.setdefault(step, []).append(field)
        parts = []
        for step, fields in sorted(by_step.items()):
            a, b = next((a, b) for a, b in pairs if a["env_steps"] == step)
            episodes = (f" ({a['episodes']} v {b['episodes']} test episodes)"
                        if "episodes" in fields else "")
            parts.append(f"from env step {step}{episodes}: {', '.join(sorted(fields))}")
        detail = "differs " + "; ".join(parts) + " (every other field identical throughout)"
    extra = sorted(set().union(*(set(b) - set(a) for a, b in pairs)))
    if extra:
        detail += f"; not compared, recorded by the later run only: {', '.join(extra)}"
    return Agreement(earlier, later, len(pairs), identical, detail, cpus)


def _cell_and_seed(directory: Path) -> tuple:
    spec = read_run_record(directory)["spec"]
    return spec["task"], spec["method"], spec.get("demo_level"), spec["seed"]


def earlier_runs(study: Path | str) -> list[tuple[Path, Path]]:
    """(earlier run, the grid's run) pairs of a study directory: each run under it that
    ``study.json`` does not list, beside the listed run of the same cell and seed (runs
    whose cell has no listed run yet are left out)."""
    from benchmark.report.curves import indexed_directories

    study = Path(study)
    listed = indexed_directories(study)
    if listed is None:
        raise FileNotFoundError(f"{study / 'study.json'}: not a study directory (no study.json)")
    grid = {_cell_and_seed(d): d for d in find_run_directories(study) if d.resolve() in listed}
    return [(d, grid[_cell_and_seed(d)]) for d in find_run_directories(study)
            if d.resolve() not in listed and _cell_and_seed(d) in grid]


def render_agreements(agreements: Sequence[Agreement], study: Path,
                      command: Sequence[str] | None = None) -> str:
    """The reruns audit: each earlier run against the grid's run of its cell and seed."""
    lines = ["# Earlier runs against the grid's reruns", "",
             "> Generated by `python -m benchmark.verify --earlier-in`; do not edit, rerun it.",
             "", provenance.to_markdown(provenance.collect(command)), "",
             f"Each run under `{study.as_posix()}` that its `study.json` no longer lists (its "
             "run identity changed), beside the listed run of the same task, method, demo "
             "level and seed; their evaluation records compared in order, every field but "
             "wall times, exactly. Runs of one seed repeat each other on the same CPU model "
             "only (its floating-point kernels differ from another's), so each run's CPU "
             "stands beside it.", "",
             "| earlier run | grid's run | CPU (earlier; grid's) | records | "
             "identical leading records | detail |",
             "|---|---|---|---|---|---|"]
    for a in agreements:
        lines.append(f"| `{a.earlier.relative_to(study).as_posix()}` | "
                     f"`{a.later.relative_to(study).as_posix()}` | "
                     f"{a.cpus[0]}; {a.cpus[1]} | {a.records} | "
                     f"{a.identical} | {a.detail} |")
    return "\n".join(lines) + "\n"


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
             "| run | commit | tree was dirty | CPU (recorded; replay) | env steps replayed | "
             "records compared | reproduced | detail |", "|---|---|---|---|---|---|---|---|"]
    for result in results:
        lines.append(f"| `{result.directory.as_posix()}` | `{(result.commit or '-')[:7]}` | "
                     f"{'yes' if result.dirty else 'no'} | {result.cpus[0]}; {result.cpus[1]} | "
                     f"{result.steps} | {result.compared} | "
                     f"{'yes' if result.reproduced else '**no**'} | {result.detail} |")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m benchmark.verify RUN_DIR... --steps N --out FILE``."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", nargs="*", type=Path, help="run directories to replay")
    parser.add_argument("--earlier-in", type=Path, default=None, metavar="STUDY_DIR",
                        help="instead: compare a study's earlier runs with its grid's reruns "
                             "(no training)")
    parser.add_argument("--steps", type=int, default=10_000, help="env steps to replay")
    parser.add_argument("--steps-for", action="append", default=[], metavar="METHOD=N",
                        help="another number of env steps for one method's runs (e.g. an "
                             "on-policy method that evaluates less often)")
    parser.add_argument("--out", type=Path, required=True, help="Markdown audit to write")
    args = parser.parse_args(argv)
    if (args.earlier_in is None) == (not args.runs):
        parser.error("give run directories to replay, or --earlier-in STUDY_DIR")
    if args.earlier_in is not None:
        agreements = [compare_runs(a, b) for a, b in earlier_runs(args.earlier_in)]
        for a in agreements:
            print(f"{a.earlier.name} v {a.later.name}: {a.detail}")
        atomic_write_text(args.out, render_agreements(agreements, args.earlier_in, sys.argv))
        return 0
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

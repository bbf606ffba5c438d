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

With no run directories, ``railbench verify`` (``nox -s verify``) is the quick check a
newcomer runs in minutes: it replays the first :data:`QUICK_STEPS` env steps of one
committed ``rail`` run of the reduced study per CPU model its runs were recorded on
(:func:`quick_check_runs`), says which CPU model each needs for bit-identity and which this
machine has, and fails (exit 1) only where a run recorded on this machine's CPU model does
not reproduce.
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
from benchmark.report.results import test_episodes
from benchmark.run.directory import find_run_directories, read_curve, read_run_record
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


QUICK_STUDY = Path("results/studies/reduced")
"""The committed study the quick check replays runs of."""
QUICK_STEPS = 5_000
"""Env steps the quick check replays: up to the runs' first evaluation after the start
(about a minute or two of training per run on one core)."""
DEFAULT_STEPS = 10_000
DEFAULT_OUT = Path("runs/verify/reproduction.md")


def quick_check_runs(study: Path | str = QUICK_STUDY) -> list[Path]:
    """One finished ``rail`` run on Push of the study's grid per CPU model its runs were
    recorded on (the first by directory name; a run trained in one segment, from a clean
    commit), so that a machine of either model has a run it must repeat bit for bit."""
    from benchmark.report.curves import indexed_directories
    from benchmark.run.directory import read_status, uncommitted_segments

    study = Path(study)
    listed = indexed_directories(study)
    if listed is None:
        raise FileNotFoundError(f"{study / 'study.json'}: not a study directory (no study.json)")
    chosen: dict[str, Path] = {}
    for directory in find_run_directories(study):
        if directory.resolve() not in listed or read_status(directory)["state"] != "done":
            continue
        run = read_run_record(directory)
        cpus = segment_cpus(run)
        if (run["spec"]["method"], run["spec"]["task"]) != ("rail", "Push") or len(cpus) != 1 \
                or uncommitted_segments(run) or cpus[0] == "unknown":
            continue
        chosen.setdefault(cpus[0], directory)
    if not chosen:
        raise ValueError(f"{study}: no finished single-segment rail run on Push to replay")
    return [chosen[cpu] for cpu in sorted(chosen)]


def build_parser(prog: str | None = None) -> argparse.ArgumentParser:
    """The command's parser (``python -m benchmark.verify`` or ``railbench verify``)."""
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n")[0])
    parser.add_argument("runs", nargs="*", type=Path,
                        help="run directories to replay (default: the quick check, one "
                             f"committed rail run of {QUICK_STUDY} per CPU model, "
                             f"{QUICK_STEPS} env steps)")
    parser.add_argument("--earlier-in", type=Path, default=None, metavar="STUDY_DIR",
                        help="instead: compare a study's earlier runs with its grid's reruns "
                             "(no training)")
    parser.add_argument("--steps", type=int, default=None,
                        help=f"env steps to replay (default: {DEFAULT_STEPS}; the quick check "
                             f"{QUICK_STEPS})")
    parser.add_argument("--steps-for", action="append", default=[], metavar="METHOD=N",
                        help="another number of env steps for one method's runs (e.g. an "
                             "on-policy method that evaluates less often)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT,
                        help="Markdown audit to write (default: %(default)s; the committed "
                             "audits: results/audit/)")
    return parser


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    """``python -m benchmark.verify [RUN_DIR...] [--steps N] [--out FILE]``; exit 1 when a
    run recorded on this machine's CPU model does not reproduce."""
    parser = build_parser(prog)
    args = parser.parse_args(argv)
    if args.earlier_in is not None and args.runs:
        parser.error("give run directories to replay, or --earlier-in STUDY_DIR, not both")
    if args.earlier_in is not None:
        agreements = [compare_runs(a, b) for a, b in earlier_runs(args.earlier_in)]
        for a in agreements:
            print(f"{a.earlier.name} v {a.later.name}: {a.detail}")
        atomic_write_text(args.out, render_agreements(agreements, args.earlier_in, sys.argv))
        return 0
    steps_for = {method: int(n) for method, n in (item.split("=", 1) for item in args.steps_for)}
    quick = not args.runs
    runs = quick_check_runs() if quick else args.runs
    steps = args.steps or (QUICK_STEPS if quick else DEFAULT_STEPS)
    here = provenance.cpu_model()
    print(f"replaying the first {steps} env steps of {len(runs)} recorded run(s) with the code "
          "of the commit each records; bit-identity is expected on the CPU model a run was "
          f"recorded on only (this machine: {here}):", flush=True)
    for directory in runs:
        print(f"  {directory}: expects {segment_cpus(read_run_record(directory))[0]}",
              flush=True)
    results = []
    for directory in runs:
        method = read_run_record(directory)["spec"]["method"]
        result = verify_run(directory, steps_for.get(method, steps))
        print(f"{directory}: {'reproduced' if result.reproduced else 'NOT reproduced'} "
              f"({result.detail})", flush=True)
        results.append(result)
    atomic_write_text(args.out, render(results, steps, sys.argv))
    same_cpu = [r for r in results if r.cpus[0] == r.cpus[1]]
    failed = [r for r in same_cpu if not r.reproduced]
    print(f"wrote {args.out}")
    print(f"{sum(r.reproduced for r in results)} of {len(results)} reproduced exactly; "
          + (f"{len(same_cpu) - len(failed)} of the {len(same_cpu)} recorded on this CPU model "
             f"({here}) did" if same_cpu else
             f"none was recorded on this CPU model ({here}), so a difference says nothing "
             "about the code"))
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())

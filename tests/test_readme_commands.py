"""The README's command lines, as a new user types them: each parses with today's command
tree (placeholders filled in), and every one runs in a fresh clone of the repository (at a
tiny budget where it trains), after which ``git status`` shows nothing: no command writes
into tracked files unless its ``--out`` says so. The few that cannot run in seconds are
named, each with the reason and the test that covers it instead."""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from benchmark import cli

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"

SKIPPED = {
    "ray": "needs a Ray cluster (tests/study/test_executors.py runs the ray executor locally)",
    "maintainers": "a maintainers' command: its --out is the committed record on purpose",
    "tune": "Optuna trials train for minutes (tests/benchmark/test_tune.py runs one small)",
    "verify": "replays committed runs in subprocesses for minutes "
              "(tests/benchmark/test_verify.py, test_verify_cli.py)",
    "parity": "steps Gymnasium-Robotics envs for minutes (tests/measure/)",
    "entry": "trains a leaderboard entry's 12 runs (tests/benchmark/test_leaderboard_entry.py "
             "runs it at a tiny budget)",
    "install": "installs a package into the environment",
    "nox": "a nox session that writes nothing but its own environment (.nox/, ignored) or, "
           "for `nox -s paper`, the committed outputs on purpose",
}
"""Why a README command does not run here, by kind (see :func:`plan`)."""

CHEAPEST_RUN = ["--tasks", "Push", "--methods", "bc", "--demo-levels", "expert",
                "--seeds", "0"]
"""What a study command that would train is cut to: one offline ``bc`` run."""


def readme_command_lines() -> list[str]:
    """``railbench ...`` and ``nox -s ...`` commands of the README's bash blocks, without
    trailing comments (a line of several commands joined by ``&&`` gives each)."""
    lines, in_block = [], False
    for line in README.read_text().splitlines():
        if line.startswith("```"):
            in_block = line.strip() == "```bash"
            continue
        if not in_block:
            continue
        for part in re.sub(r"\s+#.*$", "", line).split("&&"):
            part = part.strip()
            if part.startswith(("railbench ", "nox -s ")):
                lines.append(part)
    return lines


def as_argv(line: str, tmp_path: Path) -> list[str]:
    """The line's arguments: optional parts ``[...]`` included, placeholders filled in (DIR
    with a folder of the line's own)."""
    fill = {"PATH": str(tmp_path / "demos.npz"),
            "DIR": str(tmp_path / f"out-{abs(hash(line)) % 10**8}"),
            "JSON": "results/bench/training_bench.json", "SPEC": "smoke",
            "HEAD:6379": "host:6379"}
    words = shlex.split(re.sub(r"[\[\]]", "", line))[1:]
    return [fill.get(word, word) for word in words]


def parse(argv: list[str]) -> None:
    for words in cli.DELEGATED:
        if tuple(argv[:len(words)]) == words:
            cli.delegated_parser(words).parse_args(argv[len(words):])
            return
    cli.build_parser().parse_args(argv)


def _value(argv: list[str], option: str) -> str | None:
    return argv[argv.index(option) + 1] if option in argv and argv.index(option) + 1 < len(
        argv) else None


def _set(argv: list[str], option: str, value: str) -> list[str]:
    """``argv`` with ``option`` set to ``value`` (replaced, or appended)."""
    if option in argv:
        at = argv.index(option)
        return [*argv[:at + 1], value, *argv[at + 2:]]
    return [*argv, option, value]


def _study_subset(argv: list[str]) -> list[str]:
    """A study command that trains, cut to the cheapest run of its grid."""
    kept, skip = [], 0
    for word in argv:  # drop the line's own filters: the cheapest run replaces them
        if skip and not word.startswith("--"):
            continue
        skip = word in ("--tasks", "--methods", "--demo-levels", "--seeds")
        if not skip:
            kept.append(word)
    return [*kept, *CHEAPEST_RUN]


def nox_as_railbench(argv: list[str]) -> list[str] | str:
    """What a README ``nox -s NAME -- ARGS`` line runs, as railbench arguments (noxfile.py),
    or the kind of reason it is skipped."""
    session = argv[argv.index("-s") + 1]
    rest = argv[argv.index("--") + 1:] if "--" in argv else []
    if session == "ablation":
        profile = _value(rest, "--profile") or "reduced"
        if "--profile" in rest:
            at = rest.index("--profile")
            rest = rest[:at] + rest[at + 2:]
        if "--out" not in rest:
            retrain = "--no-reuse" in rest
            rest = [*rest, "--out", f"runs/studies/{profile}{'-retrain' if retrain else ''}"]
        return ["study", "run", profile, "--build-results", *rest]
    if session == "leaderboard":
        return "install" if "--install" in rest else ["leaderboard", *rest]
    if session == "verify":
        return "verify"
    return "nox"


def plan(argv: list[str]) -> list[str] | str:
    """The arguments a README command runs with here (budgets cut), or the kind of reason
    (:data:`SKIPPED`) it does not run."""
    if argv[0] == "-s":
        argv = ["nox", *argv]
    if argv[0] == "nox":
        planned = nox_as_railbench(argv)
        if isinstance(planned, str):
            return planned
        argv = planned
    out = _value(argv, "--out") or ""
    if out == "paper" or out.startswith(("results/", "paper/")):
        return "maintainers"
    if "ray" in argv and "--executor" in argv:
        return "ray"
    head = argv[0]
    if head in ("tune", "verify"):
        return head
    if argv[:2] == ["report", "parity"]:
        return "parity"
    if head == "leaderboard":
        return "entry" if "--method" in argv else _set(argv, "--reps", "200")
    if head == "demos" and argv[1] in ("play", "generate", "report", "export"):
        return _set(argv, "--episodes", "2")
    if head == "train":
        for option, value in (("--steps", "100"), ("--eval-every", "100"),
                              ("--eval-episodes", "1"), ("--demo-episodes", "2")):
            argv = _set(argv, option, value)
        return argv
    if argv[:2] == ["study", "run"]:
        spec = argv[2]
        record = REPO / "results" / "studies" / spec
        if "--no-reuse" in argv or not record.exists():  # it would train: one run of it
            return _study_subset(argv)
        # It copies the committed record's runs (seconds) and trains the grid's runs the
        # record lacks (hours, if any): here it starts none of those.
        return _set(argv, "--max-hours", "0")
    if head in ("paper", "compare"):
        return _set(argv, "--reps", "200")
    return argv


LINES = readme_command_lines()


def test_the_readme_shows_commands() -> None:
    # the two front-door commands first, then the rerun, compare and verify paths
    assert LINES[:2] == ["nox -s ablation", "nox -s tests"]
    assert any("compare" in line for line in LINES) and "nox -s verify" in LINES


@pytest.mark.parametrize("line", [line for line in LINES if line.startswith("railbench ")])
def test_each_readme_command_line_parses(line: str, tmp_path: Path) -> None:
    parse(as_argv(line, tmp_path))  # argparse exits (SystemExit) on an unknown word


def test_the_plan_cuts_budgets_and_names_what_it_skips(tmp_path: Path) -> None:
    assert plan(["train", "--method", "rail", "--steps", "200000"]) == [
        "train", "--method", "rail", "--steps", "100", "--eval-every", "100",
        "--eval-episodes", "1", "--demo-episodes", "2"]
    assert plan(["study", "run", "reduced", "--no-reuse", "--methods", "rail", "gail"]) == [
        "study", "run", "reduced", "--no-reuse", *CHEAPEST_RUN]
    assert plan(["study", "run", "reduced"]) == ["study", "run", "reduced", "--max-hours", "0"]
    assert plan(["nox", "-s", "ablation"]) == ["study", "run", "reduced", "--build-results",
                                               "--out", "runs/studies/reduced", "--max-hours",
                                               "0"]
    assert plan(["nox", "-s", "ablation", "--", "--no-reuse", "--profile", "smoke"]) == [
        "study", "run", "smoke", "--build-results", "--no-reuse", "--out",
        "runs/studies/smoke-retrain", *CHEAPEST_RUN]
    assert plan(["study", "run", "reduced", "--out", "results/studies/reduced"]) == \
        "maintainers"
    assert plan(["nox", "-s", "paper"]) == "nox" and plan(["tune", "--method", "x"]) == "tune"


# The commands run in one interpreter in the clone, from its code (PYTHONPATH), as the
# README's reader runs them from the checkout's root; a command's exit status and its last
# lines are reported back.
DRIVER = textwrap.dedent("""\
    import contextlib, io, json, sys, time
    from benchmark import cli
    for argv in json.loads(sys.argv[1]):
        out, started = io.StringIO(), time.time()
        try:
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
                code = cli.main(argv)
        except SystemExit as stop:
            code = stop.code
        except Exception as error:
            code = f"{type(error).__name__}: {error}"
        print(json.dumps({"argv": argv, "code": code, "s": round(time.time() - started, 1),
                          "tail": out.getvalue().splitlines()[-5:]}), flush=True)
    """)


def _git(*args: str, cwd: Path) -> str:
    return subprocess.run(["git", *args], cwd=cwd, check=True, capture_output=True,
                          text=True).stdout


def fresh_clone(tmp_path: Path) -> Path:
    """A clone of this repository with the working tree's changes committed on top (so the
    test runs the code as it is, edits included), user settings of its own."""
    clone = tmp_path / "clone"
    _git("clone", "-q", str(REPO), str(clone), cwd=tmp_path)
    changed = _git("ls-files", "-m", "-o", "--exclude-standard", "-z", cwd=REPO).split("\0")
    for name in filter(None, changed):
        source = REPO / name
        if source.is_file():
            (clone / name).parent.mkdir(parents=True, exist_ok=True)
            (clone / name).write_bytes(source.read_bytes())
    for name in filter(None, _git("ls-files", "-d", "-z", cwd=REPO).split("\0")):
        (clone / name).unlink(missing_ok=True)
    _git("add", "-A", cwd=clone)
    identity = ["-c", "user.name=readme-test", "-c", "user.email=readme-test@example.invalid"]
    if _git("status", "--porcelain", cwd=clone):
        _git(*identity, "commit", "-q", "--no-verify", "-m", "the working tree", cwd=clone)
    return clone


def test_every_readme_command_runs_in_a_fresh_clone_and_leaves_git_status_clean(
        tmp_path: Path) -> None:
    clone = fresh_clone(tmp_path)
    planned = [(line, plan(as_argv(line, tmp_path))) for line in LINES]
    runnable = [argv for _, argv in planned if not isinstance(argv, str)]
    skipped = [(line, SKIPPED[kind]) for line, kind in planned if isinstance(kind, str)]
    assert runnable, "no README command to run"
    env = {**os.environ, "PYTHONPATH": str(clone), "MUJOCO_GL": "disable", "MPLBACKEND": "Agg"}
    env.pop("RAILBENCH_ALLOW_DIRTY", None)  # the clone's tree is committed, as a user's is
    done = subprocess.run([sys.executable, "-c", DRIVER, json.dumps(runnable)], cwd=clone,
                          env=env, capture_output=True, text=True, timeout=600)
    results = [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")]
    assert len(results) == len(runnable), done.stderr[-3000:]
    failed = [r for r in results if r["code"] != 0]
    assert not failed, "\n".join(f"{shlex.join(r['argv'])}: {r['code']}: {r['tail']}"
                                 for r in failed)
    status = _git("status", "--porcelain", "--untracked-files=all", cwd=clone)
    assert status == "", f"README commands left the checkout changed:\n{status}"
    timings = ", ".join(f"{r['argv'][0]} {r['argv'][1] if len(r['argv']) > 1 else ''}: "
                        f"{r['s']} s" for r in results)
    print(f"ran {len(results)} README commands ({timings}); skipped "
          + "; ".join(f"`{line}` ({reason})" for line, reason in skipped))

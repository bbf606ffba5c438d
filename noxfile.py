"""nox sessions: tests, lint, cluster (two Ray nodes), ablation (the study), verify, paper,
leaderboard, tune, parity, bench, mutation.

Every session installs the project with the exact pins of constraints.txt.
"""

from __future__ import annotations

import os
from pathlib import Path

import nox

nox.options.sessions = ["tests", "lint"]
nox.options.reuse_existing_virtualenvs = True

PYTHON = "3.11"
CONSTRAINTS = ("-c", "constraints.txt")


def install_project(session: nox.Session, *extras: str) -> None:
    """The project and its dependencies at the pinned versions."""
    spec = f".[{','.join(extras)}]" if extras else "."
    session.install(*CONSTRAINTS, "-e", spec)


@nox.session(python=PYTHON)
def tests(session: nox.Session) -> None:
    """The pytest suite (what CI runs); with Gymnasium-Robotics, so the tests that compare
    with FetchPush-v4 and train on it run too, Minari, so the export's round trip runs, the
    MP4 encoder, so a policy's video is written in both formats, and the cluster extra's
    PostgreSQL driver, so tuning workers share a study on a throwaway PostgreSQL server
    (where the machine has PostgreSQL's initdb; else that test is skipped, saying so)."""
    install_project(session, "dev", "fetch", "ray", "tune", "minari", "video", "cluster")
    # One pytest-xdist worker per CPU (the suite's heavy tests are single-threaded trainings
    # and subprocesses that wait); --dist loadgroup keeps an xdist_group on one worker (the
    # Ray tests share one Ray instance). `-- -n 0` runs it in this process.
    session.run("pytest", "-n", "auto", "--dist", "loadgroup", "--durations=15",
                *session.posargs, env={"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")})


@nox.session(python=PYTHON)
def cluster(session: nox.Session) -> None:
    """The two-node Ray test (tests/study/test_cluster.py; not in the default sessions nor
    CI: a few minutes on 2 cores): a head and a second node started on this machine with
    ``ray start``, small studies on them; every record lands in the driver's directory,
    which no worker opens, the results table equals the local executor's, and killing the
    second node mid-run has its run resumed from its last shipped checkpoint."""
    install_project(session, "dev", "ray")
    session.run("pytest", "tests/study/test_cluster.py", "--cluster", "-n", "0",
                "--durations=5", *session.posargs, env={"MUJOCO_GL": "disable"})


@nox.session(python=PYTHON)
def lint(session: nox.Session) -> None:
    """ruff over the whole tree."""
    session.install(*CONSTRAINTS, "ruff")
    session.run("ruff", "check", ".")


@nox.session(python=PYTHON)
def ablation(session: nox.Session) -> None:
    """The study: ``railbench study run <profile> --build-results`` of a profile of ablations/
    into runs/studies/<profile> (untracked; the committed runs of results/studies/<profile>
    are copied in, not trained again), then its results table (OUT/results.parquet); its
    last lines say how many runs were reused and how many trained. Default profile
    ``reduced`` (one 2-core machine, days of core time; rerun to resume); ``-- --profile
    smoke`` (minutes) or ``-- --profile paper`` (a cluster: add ``--executor ray --address
    ...``). ``-- --no-reuse`` trains every run (or the subset ``--tasks``, ``--methods``,
    ``--demo-levels``, ``--seeds`` select) from scratch into runs/studies/<profile>-retrain.
    Other arguments go to ``railbench study run`` (``--workers``, ``--max-hours``,
    ``--out``)."""
    args = list(session.posargs)
    profile = "reduced"
    if "--profile" in args:
        at = args.index("--profile")
        profile = args[at + 1]
        del args[at:at + 2]
    # Outside the committed record by default (runs/ is not tracked); the committed runs of
    # results/studies/<profile> are reused read-only. `-- --out results/studies/<profile>`
    # adds to the record itself (what the maintainers commit).
    if "--out" not in args:
        retrain = "--no-reuse" in args
        args += ["--out", f"runs/studies/{profile}{'-retrain' if retrain else ''}"]
    install_project(session, *(("ray",) if "ray" in args else ()))
    session.run("railbench", "study", "run", profile, "--build-results", *args,
                env={"MUJOCO_GL": "disable"})


@nox.session(python=PYTHON)
def verify(session: nox.Session) -> None:
    """The quick reproduction check (``railbench verify``, minutes on one core): replay the
    first 5000 env steps of one committed run of the reduced study per CPU model its runs
    were recorded on, with the code of the commit each records, and compare every record
    exactly; it names the CPU model each run needs for bit-identity and this machine's, and
    fails only where a run recorded on this machine's model differs. Writes
    runs/verify/reproduction.md; arguments after ``--`` go to ``railbench verify``."""
    install_project(session)
    session.run("railbench", "verify", *session.posargs, env={"MUJOCO_GL": "disable"})


@nox.session(python=PYTHON)
def leaderboard(session: nox.Session) -> None:
    """Rank a method on the leaderboard: ``nox -s leaderboard -- --method NAME [--plugin
    MODULE]`` trains it under the reduced profile's protocol (resumable, into
    runs/leaderboard/NAME/) and writes runs/leaderboard.md, ranking it with the reduced
    study's methods; with no ``--method`` it only rebuilds the table. Install a method from
    another package into this session with ``-- --install PATH``. Maintainers add an entry
    to the committed leaderboard with ``-- --entries results/studies/leaderboard --out
    results/leaderboard.md``."""
    args = list(session.posargs)
    install_project(session, "dev")
    if "--install" in args:
        at = args.index("--install")
        session.install(*CONSTRAINTS, args[at + 1])
        del args[at:at + 2]
    session.run("railbench", "leaderboard", *args,
                env={"MUJOCO_GL": "disable", "MPLBACKEND": "Agg"})


@nox.session(python=PYTHON)
def parity(session: nox.Session) -> None:
    """Compare our tasks with Gymnasium-Robotics FetchPush-v4/FetchPickAndPlace-v4 (a few
    minutes on one core); writes results/parity/report.md and parity.json. Extra
    arguments go to ``railbench report parity`` (e.g. ``-- --quick``)."""
    install_project(session, "fetch")
    session.run("railbench", "report", "parity", "--out", "results/parity",
                *session.posargs, env={"MUJOCO_GL": "disable"})


@nox.session(python=PYTHON)
def bench(session: nox.Session) -> None:
    """Env step/reset rates beside raw mj_step and FetchPush-v4 (tests/bench/test_env_steps.py),
    and training throughput beside Stable-Baselines3 DDPG+HER (test_training_bench.py), with
    pytest-benchmark; writes results/bench/{env,training}_bench.json and .md (~5 minutes on
    2 cores). Extra arguments go to both pytest runs."""
    install_project(session, "dev", "fetch", "sb3")
    env = {"MUJOCO_GL": "disable"}
    os.makedirs("results/bench", exist_ok=True)
    # pyproject's addopts skip benchmarks (--benchmark-skip); --benchmark-only overrides it.
    runs = (("env_bench", "tests/bench/test_env_steps.py", "env-bench"),
            ("training_bench", "tests/bench/test_training_bench.py", "training-bench"))
    for name, tests, report in runs:
        json_path = f"results/bench/{name}.json"
        session.run("pytest", tests, "--benchmark-only", f"--benchmark-json={json_path}",
                    *session.posargs, env=env)
        session.run("railbench", "report", report, json_path, "--out", f"results/bench/{name}.md")


@nox.session(python=PYTHON)
def tune(session: nox.Session) -> None:
    """Optuna tuning (``railbench tune``). The protocol of ablations/tuning.toml (every
    compared method on equal terms, successive halving to the full budget): ``nox -s tune --
    halving --method M --out DIR [--dry-run]`` runs (or continues) a method's search and
    ``-- halving-report --runs DIR --out results/tuning`` writes its record (docs/usage.md).
    The superseded protocol (ablations/tuning-equal-2026.toml): ``-- work --protocol
    ablations/tuning-equal-2026.toml --storage URL --out DIR --worker K`` is one worker
    (scripts/tune_workers.sh starts two, detached), ``-- report --storage URL --runs DIR``
    its tuned files and table, ``-- spaces`` the search-space table. One study of one
    method: ``nox -s tune -- --method rail --task Push --demos expert poor`` (``-- --help``
    lists the options: trials, env steps, seeds, objective, --storage for an RDB URL shared
    by workers); it
    writes runs/tuned/<task>/<method>[-<demos>].toml (``--tuned-dir ablations/tuned`` for
    the committed files), its journal and trial runs go to runs/tuning/, and rerunning
    continues the study."""
    install_project(session, "tune")
    session.run("railbench", "tune", *session.posargs, env={"MUJOCO_GL": "disable"})


@nox.session(python=PYTHON)
def paper(session: nox.Session) -> None:
    """The maintainers' regeneration of the committed outputs: the paper's tables and figures
    (``railbench paper --out paper``: paper/tables/*.md and .tex, paper/figures/*.png and
    .pdf, and the READMEs' generated blocks), the leaderboard (``railbench leaderboard
    --out results/leaderboard.md``, with the committed entries of
    results/studies/leaderboard) and the power plan's verdicts (``python -m
    benchmark.report.power_verdicts``, once a plan is committed), from the reduced study's
    results table (and the tuned study's, results/studies/tuned/results.parquet, for
    paper/tables/tuned.md; the power study's, results/studies/power, for the verdicts); a minute
    on one core. It writes tracked files on purpose; ``railbench paper`` alone writes runs/paper.
    Arguments after ``--`` go to both commands (``--results PATH``, ``--spec``, ``--study``,
    ``--seed``, ``--reps``)."""
    install_project(session, "dev")
    env = {"MUJOCO_GL": "disable", "MPLBACKEND": "Agg"}
    session.run("railbench", "paper", "--out", "paper", "--readme", "README.md",
                "--readme", "paper/README.md",
                *session.posargs, env=env)
    session.run("railbench", "leaderboard", "--out", "results/leaderboard.md",
                "--entries", "results/studies/leaderboard", *session.posargs, env=env)
    if Path("paper/tables/power_plan.json").exists():  # the committed plan, judged at its n
        session.run("python", "-m", "benchmark.report.power_verdicts", "--out", "paper/tables",
                    env=env)


@nox.session(python=PYTHON)
def mutation(session: nox.Session) -> None:
    """mutmut over the modules whose numbers the paper prints, each against its own tests,
    one module at a time with one worker (benchmark/measure/mutation_targets.py lists them);
    writes results/audit/mutation.json and mutation.md, survivors judged equivalent read
    from results/audit/mutation_equivalent.toml. Scratch copies go to build/mutation/.
    ``-- --module core/replay`` tests one module (repeatable; the others keep their stored
    results), ``-- --incremental`` reuses the scratch copies and mutmut's kept verdicts."""
    install_project(session, "dev", "mutation", "tune")  # the tune package's tests need optuna
    session.run("python", "-m", "benchmark.measure.mutation_report", "run", *session.posargs,
                env={"MUJOCO_GL": "disable"})

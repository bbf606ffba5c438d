"""nox sessions: tests, lint, parity, bench (more join as the study harness grows).

Every session installs the project with the exact pins of constraints.txt.
"""

from __future__ import annotations

import os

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
    """The pytest suite (what CI runs)."""
    install_project(session, "dev")
    session.run("pytest", *session.posargs, env={"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")})


@nox.session(python=PYTHON)
def lint(session: nox.Session) -> None:
    """ruff over the whole tree."""
    session.install(*CONSTRAINTS, "ruff")
    session.run("ruff", "check", ".")

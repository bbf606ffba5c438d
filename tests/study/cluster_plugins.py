"""A study plugin for the two-node test (tests/study/test_cluster.py): in a Ray worker of
that test's cluster it forbids the study directory.

Imported by every worker before it trains (the study's ``plugins``). Where
``RAILBENCH_TEST_FORBIDDEN_DIR`` is set (the environment of the test's ``ray start``
commands, so in their workers and not in the driver), an audit hook refuses, and logs
to ``RAILBENCH_TEST_ACCESS_LOG``, any open, listing or change of a path under it. The
worker also logs its node, pid and working directory once, so the test can tell that the
hook was armed on both nodes (the assertion is not vacuous).
"""

from __future__ import annotations

import os
import sys

FORBIDDEN_ENV = "RAILBENCH_TEST_FORBIDDEN_DIR"
LOG_ENV = "RAILBENCH_TEST_ACCESS_LOG"
NODE_ENV = "RAILBENCH_TEST_NODE"

WATCHED_EVENTS = {"open", "os.listdir", "os.scandir", "os.mkdir", "os.rename", "os.replace",
                  "os.remove", "os.rmdir", "os.link", "os.symlink", "os.chmod", "os.chown",
                  "os.truncate", "os.utime", "os.chdir", "shutil.rmtree", "shutil.copyfile",
                  "shutil.move"}


def _log(line: str) -> None:
    with open(os.environ[LOG_ENV], "a") as log:
        log.write(line + "\n")


def _arm(forbidden: str) -> None:
    root = os.path.realpath(forbidden)

    def under_root(value: object) -> bool:
        if isinstance(value, int) or not isinstance(value, str | bytes | os.PathLike):
            return False
        path = os.fsdecode(value)
        full = os.path.realpath(path if os.path.isabs(path) else os.path.join(os.getcwd(), path))
        return full == root or full.startswith(root + os.sep)

    def hook(event: str, args: tuple) -> None:
        if event in WATCHED_EVENTS and any(under_root(arg) for arg in args[:2]):
            _log(f"FORBIDDEN {event} {args[:2]!r} pid {os.getpid()}")
            raise PermissionError(f"this worker may not touch the study directory: {args[0]}")

    sys.addaudithook(hook)
    _log(f"armed node {os.environ.get(NODE_ENV)} pid {os.getpid()} cwd {os.getcwd()}")


if os.environ.get(FORBIDDEN_ENV) and os.environ.get(LOG_ENV):
    _arm(os.environ[FORBIDDEN_ENV])

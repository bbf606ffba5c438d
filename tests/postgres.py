"""A throwaway PostgreSQL server for tests: initialised in a temporary folder, listening on a
free local port (TCP on 127.0.0.1, its socket in that folder), trusting every local
connection, stopped (``pg_ctl stop -m immediate``) and deleted afterwards.

The server refuses to run as root: as root, its commands run as the ``postgres`` system user
(``runuser``, else ``su``), who owns the folder. Where PostgreSQL's ``initdb`` and ``pg_ctl``
are not installed (on the PATH or under ``/usr/lib/postgresql/*/bin``), or the psycopg driver
(the ``cluster`` extra) is not, the test that asks for a server is skipped, saying which.
"""

from __future__ import annotations

import contextlib
import glob
import os
import pwd
import shlex
import shutil
import socket
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

USER = "railbench"
"""The server's superuser (no password: the server trusts local connections)."""
SERVER_USER = "postgres"
"""The system user the server runs as when the tests run as root."""
SETTINGS = ("-c listen_addresses=127.0.0.1 -c fsync=off -c synchronous_commit=off "
            "-c full_page_writes=off")
"""A test server's: local TCP only, and nothing flushed to disk (it is thrown away)."""


def _binary(name: str) -> str | None:
    found = shutil.which(name)
    if found:
        return found
    candidates = sorted(glob.glob(f"/usr/lib/postgresql/*/bin/{name}"))
    return candidates[-1] if candidates else None


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


class Server:
    """A running server: :meth:`create_database` and :meth:`url`."""

    def __init__(self, port: int) -> None:
        self.port = port
        self._databases = 0

    def url(self, database: str) -> str:
        """The ``postgresql://`` URL of ``database`` (the form a tuning worker is given)."""
        return f"postgresql://{USER}@127.0.0.1:{self.port}/{database}"

    def create_database(self, prefix: str = "tuning") -> str:
        """A new empty database (named ``<prefix>_<k>``); its URL."""
        import psycopg

        self._databases += 1
        name = f"{prefix}_{self._databases}"
        with psycopg.connect(f"host=127.0.0.1 port={self.port} user={USER} dbname=postgres",
                             autocommit=True) as connection:
            connection.execute(f'CREATE DATABASE "{name}"')
        return self.url(name)


@contextlib.contextmanager
def throwaway_server() -> Iterator[Server]:
    """Start a server (skip the test if PostgreSQL or psycopg is missing), yield it, and stop
    and delete it however the block ends."""
    pytest.importorskip("psycopg", reason="needs the 'cluster' extra (psycopg)")
    initdb, pg_ctl = _binary("initdb"), _binary("pg_ctl")
    if initdb is None or pg_ctl is None:
        pytest.skip("PostgreSQL is not installed here (no initdb/pg_ctl on the PATH or under "
                    "/usr/lib/postgresql/*/bin)")
    as_root = os.geteuid() == 0
    if as_root:
        try:
            owner = pwd.getpwnam(SERVER_USER)
        except KeyError:
            pytest.skip(f"running as root, and no {SERVER_USER!r} user to run PostgreSQL as "
                        "(it refuses root)")
    # Short and in /tmp: the socket's path has a length limit, and the server's user must
    # reach the folder (pytest's tmp_path is private to the user running the tests).
    folder = Path(tempfile.mkdtemp(prefix="railbench-pg-", dir="/tmp"))
    if as_root:
        os.chown(folder, owner.pw_uid, owner.pw_gid)

    def run(*command: str) -> subprocess.CompletedProcess:
        if as_root:
            if shutil.which("runuser"):
                command = ("runuser", "-u", SERVER_USER, "--", *command)
            else:
                command = ("su", SERVER_USER, "-s", "/bin/sh", "-c", shlex.join(command))
        return subprocess.run(command, capture_output=True, text=True, timeout=120,
                              check=False)

    data, log = folder / "data", folder / "server.log"
    try:
        made = run(initdb, "-D", str(data), "-U", USER, "--auth=trust", "-E", "UTF8",
                   "--no-locale")
        assert made.returncode == 0, f"initdb failed:\n{made.stdout}\n{made.stderr}"
        for _ in range(3):  # another process may take the free port before the server does
            port = _free_port()
            start = run(pg_ctl, "-D", str(data), "-l", str(log), "-w", "-t", "60",
                        "-o", f"-p {port} -k {folder} {SETTINGS}", "start")
            if start.returncode == 0:
                break
        assert start.returncode == 0, (f"pg_ctl start failed:\n{start.stdout}\n{start.stderr}"
                                       f"\n{log.read_text() if log.exists() else ''}")
        yield Server(port)
    finally:
        if (data / "postmaster.pid").exists():  # a server is (or may be) running
            run(pg_ctl, "-D", str(data), "-m", "immediate", "-w", "stop")
        shutil.rmtree(folder, ignore_errors=True)

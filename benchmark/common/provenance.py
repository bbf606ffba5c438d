"""Provenance of a measurement: command, code version, package versions, host, date.

Every committed result file says where it came from; this module gathers
those facts once, as plain data, and renders them as Markdown.
"""

from __future__ import annotations

import datetime
import hashlib
import importlib.metadata
import os
import platform
import shlex
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

PACKAGES: tuple[str, ...] = (
    "railbench", "mujoco", "dm_control", "gymnasium", "gymnasium-robotics", "numpy",
    "torch", "pytest-benchmark",
)
"""Distributions whose versions decide the numbers of a measurement or a run."""

REPO_ROOT = Path(__file__).resolve().parents[2]
"""The checkout this module belongs to (where ``git`` is asked for the commit): the folder
holding ``tasks/`` and ``benchmark/`` (in a non-editable install, ``site-packages``)."""


def package_versions(names: Sequence[str] = PACKAGES) -> dict[str, str | None]:
    """Installed version of each distribution (None where it is not installed)."""
    versions: dict[str, str | None] = {}
    for name in names:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def _git(*args: str) -> str | None:
    try:
        # --no-optional-locks: never touch the index, so this is safe beside a
        # concurrent commit.
        result = subprocess.run(
            ["git", "--no-optional-locks", *args], cwd=REPO_ROOT, capture_output=True,
            text=True, timeout=10, check=True,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    # Trailing whitespace only: `git status --porcelain` lines start with a status
    # column that may be a space (" M path").
    return result.stdout.rstrip()


def railbench_version() -> str:
    """The installed version of railbench ("unknown" where it is not installed)."""
    return package_versions(("railbench",))["railbench"] or "unknown"


def git_state() -> dict[str, object]:
    """The commit of the checkout, whether tracked files differ from it, and if they do the
    hash of that difference (``git diff HEAD``), so two dirty runs can be told apart."""
    commit = _git("rev-parse", "HEAD")
    status = _git("status", "--porcelain", "--untracked-files=no")
    state: dict[str, object] = {"commit": commit,
                                "dirty": None if status is None else bool(status)}
    if status:
        diff = _git("diff", "HEAD", "--no-ext-diff", "--binary")
        state["diff_sha256"] = None if diff is None else \
            hashlib.sha256(diff.encode()).hexdigest()
    return state


CODE_PATTERNS: tuple[str, ...] = ("tasks/**/*.py", "benchmark/**/*.py", "ablations/**/*.toml",
                                  "pyproject.toml", "constraints.txt")
"""The files that decide a run's numbers: the package sources, the study specs, levels and
tuned parameters, and the dependency pins (not the README, tests or results)."""


CODE_PATHS: tuple[str, ...] = ("tasks", "benchmark", "ablations", "pyproject.toml",
                                "constraints.txt")
"""The paths of :data:`CODE_PATTERNS`, for asking git about them."""


def uncommitted_code() -> list[str] | None:
    """Code files (:data:`CODE_PATHS`) that differ from the checkout's commit, untracked
    ones included; None where git cannot tell (not a checkout, no git)."""
    status = _git("status", "--porcelain", "--untracked-files=all", "--", *CODE_PATHS)
    if status is None:
        return None
    return sorted(line[3:] for line in status.splitlines() if line.strip())


def sources_sha256(paths: Sequence[Path], root: Path = REPO_ROOT) -> str:
    """SHA-256 over the paths (relative to ``root``, in the order given) and contents of
    source files: equal for two trees whose files are equal."""
    digest = hashlib.sha256()
    for path in paths:
        path = root / path
        digest.update(path.relative_to(root).as_posix().encode() + b"\0")
        digest.update(hashlib.sha256(path.read_bytes()).digest())
    return digest.hexdigest()


def code_identity(root: Path = REPO_ROOT) -> str | None:
    """:func:`sources_sha256` of the :data:`CODE_PATTERNS` files as they are on disk: equal
    for two checkouts with the same code whatever their commits, docs or results (None
    outside a source checkout)."""
    if not (root / "pyproject.toml").is_file():
        return None
    paths = sorted({path for pattern in CODE_PATTERNS for path in root.glob(pattern)
                    if path.is_file() and "__pycache__" not in path.parts})
    return sources_sha256(paths, root)


def code_version() -> dict[str, object]:
    """What a generated file records of the code that made it, flat: the railbench version
    (``railbench``), the commit (``git_commit``) and whether tracked files differ from it
    (``git_dirty``; None where it is not a git checkout)."""
    state = git_state()
    return {"railbench": railbench_version(), "git_commit": state["commit"],
            "git_dirty": state["dirty"]}


def utc_now() -> str:
    """The date and time now, UTC, to the second (ISO 8601)."""
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def cpu_model() -> str:
    """The CPU's model name (from /proc/cpuinfo on Linux, else ``platform``)."""
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            for line in cpuinfo:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def host_info() -> dict[str, object]:
    """Host name, OS, Python, CPU model and the CPUs this process may use."""
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {
        "hostname": platform.node(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpu": cpu_model(),
        "logical_cpus": os.cpu_count(),
        "usable_cpus": usable,
    }


def collect(command: Sequence[str] | None = None) -> dict[str, object]:
    """All provenance facts; ``command`` defaults to this process's command line."""
    argv = list(sys.argv if command is None else command)
    return {
        "command": shlex.join(argv),
        "date_utc": utc_now(),
        "git": git_state(),
        "code_sha256": code_identity(),
        "packages": package_versions(),
        "host": host_info(),
        "env": {name: os.environ.get(name) for name in ("MUJOCO_GL", "OMP_NUM_THREADS")},
    }


def to_markdown(facts: dict[str, object]) -> str:
    """A Markdown bullet list of the provenance facts from ``collect``."""
    git = facts.get("git", {})
    host = facts.get("host", {})
    packages = facts.get("packages", {})
    commit = git.get("commit") or "unknown"
    dirty = " (with uncommitted changes)" if git.get("dirty") else ""
    versions = ", ".join(f"{name} {version}" for name, version in packages.items() if version)
    lines = [
        f"- command: `{facts.get('command')}`",
        f"- date (UTC): {facts.get('date_utc')}",
        f"- git commit: `{commit}`{dirty}",
        f"- packages: {versions}",
        f"- host: {host.get('hostname')}, {host.get('platform')}, Python {host.get('python')}",
        f"- CPU: {host.get('cpu')}; {host.get('logical_cpus')} logical CPUs, "
        f"{host.get('usable_cpus')} usable by this process",
    ]
    env = {key: value for key, value in facts.get("env", {}).items() if value is not None}
    if env:
        lines.append("- environment: " + ", ".join(f"{k}={v}" for k, v in env.items()))
    return "\n".join(lines)


def benchmark_json_lines(document: dict[str, Any], json_path: Path | str) -> list[str]:
    """Markdown bullet lines of a pytest-benchmark JSON's provenance: pytest-benchmark's own
    machine and commit facts plus what ``tests/bench/conftest.py`` adds under
    ``machine_info["railbench"]`` (the command, package versions, CPU, usable CPUs)."""
    machine = document.get("machine_info", {})
    ours = machine.get("railbench", {})
    commit = document.get("commit_info", {})
    packages = ours.get("packages", {})
    versions = ", ".join(f"{name} {version}" for name, version in packages.items() if version)
    host = ours.get("host", {})
    dirty = " (with uncommitted changes)" if commit.get("dirty") else ""
    return [
        f"- command: `{ours.get('command', 'unknown')}` (via `nox -s bench`), JSON: `{json_path}`",
        f"- date (UTC): {document.get('datetime')}",
        f"- git commit: `{commit.get('id')}`{dirty}",
        f"- packages: {versions}; pytest-benchmark JSON version {document.get('version')}",
        f"- host: {machine.get('node')}, {machine.get('system')} {machine.get('release')}, "
        f"Python {machine.get('python_version')}",
        f"- CPU: {ours.get('cpu', machine.get('processor'))}; {host.get('logical_cpus')} logical "
        f"CPUs, {host.get('usable_cpus')} usable; single-threaded benchmarks",
    ]

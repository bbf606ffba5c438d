"""A real two-node Ray cluster on this machine (``ray start --head`` and ``ray start
--address``, each node with its own temp and working directory and one CPU), and small
studies of a real method on it, through the Ray executor's default (nothing shared):

- every run's record lands in the driver's study directory, and no worker ever opens it
  (an audit hook in each worker refuses and logs any access: tests/study/cluster_plugins.py);
- the results table equals the local executor's for the same spec, byte for byte (as
  CSV, rows sorted) once the wall-clock columns are left out;
- killing the second node (SIGKILL to its every process) mid-run leaves its run resumed on
  the head from its last shipped checkpoint (a resume segment, not a restart), with the
  curve the uninterrupted run has.

Skipped unless ``--cluster`` (``nox -s cluster``): minutes, not CI's.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from benchmark.report.results import build_results_table, read_results_table
from benchmark.run.directory import read_run_record, read_status
from benchmark.study import read_index, run_study
from tests.study import cluster_plugins
from tests.study.test_study import curves

ray = pytest.importorskip("ray")

pytestmark = [pytest.mark.cluster, pytest.mark.xdist_group("ray-cluster")]

NODE_START_TIMEOUT_S = 180.0
FAST_NODE_DEATH = {"RAY_health_check_period_ms": "1000", "RAY_health_check_timeout_ms": "1000",
                   "RAY_health_check_failure_threshold": "3"}
"""The head's GCS declares a silent node dead in seconds, not Ray's default ~30 s."""


def spec_text(name: str, seeds: list[int], budget: int, updates: int) -> str:
    return textwrap.dedent(f"""\
        schema_version = 1
        name = "{name}"
        plugins = ["tests.study.cluster_plugins"]
        tasks = ["Reach"]
        seeds = {seeds}
        budget_env_steps = {budget}
        [evaluation]
        every_env_steps = 100
        episodes = 2
        [methods.ddpg-her]
        overrides = {{hidden_sizes = [16, 16], updates_per_cycle = {updates}}}
        """)


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


class Node:
    """One ``ray start --block`` (killing its process tree is losing the node)."""

    def __init__(self, base: Path, name: str, args: list[str], env: dict[str, str]) -> None:
        cwd = base / f"{name}-cwd"
        cwd.mkdir()
        self.log = base / f"{name}.log"
        ray_cli = Path(sys.executable).with_name("ray")
        with open(self.log, "w") as log:
            self.process = subprocess.Popen(
                [str(ray_cli), "start", *args, "--num-cpus=1", f"--temp-dir={base / name}",
                 "--object-store-memory=100000000", "--disable-usage-stats", "--block"],
                cwd=cwd, env={**os.environ, **env, cluster_plugins.NODE_ENV: name},
                stdout=log, stderr=subprocess.STDOUT, start_new_session=True)

    def processes(self) -> list[int]:
        """The node's processes: its session's (``ray start`` began one; Ray's processes
        stay in it), from /proc."""
        found = []
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                fields = stat.read_text().rsplit(")", 1)[1].split()
            except (OSError, IndexError):
                continue
            if int(fields[3]) == self.process.pid and fields[0] != "Z":  # state ppid pgrp sid
                found.append(int(stat.parent.name))
        return found

    def kill(self) -> None:
        """SIGKILL the node's every process at once: no goodbye to the cluster."""
        for pid in self.processes():
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        self.process.wait(timeout=30)
        deadline = time.monotonic() + 30
        while self.processes() and time.monotonic() < deadline:
            time.sleep(0.2)

    def stop(self) -> None:
        """Stop the node (its ``ray start --block`` shuts its processes down on SIGTERM)."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.process.wait(timeout=60)
        self.kill()


@pytest.fixture(scope="module")
def cluster() -> Iterator[dict]:
    """A head and a second node on this machine, and this process connected as driver."""
    base = Path(tempfile.mkdtemp(prefix="rbc-", dir="/tmp"))  # Ray's socket paths are short
    study_root = base / "driver"
    study_root.mkdir()
    access_log = base / "worker-access.log"
    worker_env = {cluster_plugins.FORBIDDEN_ENV: str(study_root),
                  cluster_plugins.LOG_ENV: str(access_log),
                  "MUJOCO_GL": "disable", "OMP_NUM_THREADS": "1"}
    address = f"127.0.0.1:{free_port()}"
    nodes = [Node(base, "head", ["--head", f"--port={address.split(':')[1]}",
                                 "--node-ip-address=127.0.0.1", "--include-dashboard=false"],
                  {**worker_env, **FAST_NODE_DEATH})]
    try:
        _wait_for_file(base / "head", "ray_current_cluster", nodes[0])
        nodes.append(Node(base, "second", [f"--address={address}",
                                           "--node-ip-address=127.0.0.1"], worker_env))
        paths = os.pathsep.join(p for p in sys.path if p and os.path.isdir(p))
        ray.init(address=address, log_to_driver=False,
                 runtime_env={"env_vars": {"PYTHONPATH": paths, "MUJOCO_GL": "disable",
                                           "OMP_NUM_THREADS": "1"}})
        deadline = time.monotonic() + NODE_START_TIMEOUT_S
        while len([n for n in ray.nodes() if n["Alive"]]) < 2:
            assert time.monotonic() < deadline, f"second node not up: {nodes[1].log.read_text()}"
            time.sleep(1.0)
        yield {"base": base, "study_root": study_root, "access_log": access_log,
               "second": nodes[1]}
    finally:
        if ray.is_initialized():
            ray.shutdown()
        for node in reversed(nodes):
            node.stop()
        shutil.rmtree(base, ignore_errors=True)


def _wait_for_file(folder: Path, name: str, node: Node) -> None:
    deadline = time.monotonic() + NODE_START_TIMEOUT_S
    while not (folder / name).exists():
        assert node.process.poll() is None, f"ray start failed: {node.log.read_text()}"
        assert time.monotonic() < deadline, f"head not up: {node.log.read_text()}"
        time.sleep(0.5)


def sorted_csv(results: Path) -> bytes:
    """The results table as CSV bytes, rows sorted, without the wall-clock columns (and,
    from a dirty tree only, the code's identity, which an edit or a commit between the two
    studies changes; from a clean checkout it is compared too)."""
    table = read_results_table(results)
    dirty = bool(table["git_dirty"].any())
    table = table.drop(columns=[c for c in table.columns if "wall" in c
                                or (dirty and c in ("code_sha256", "git_commit"))])
    return table.sort_values(["run_id", "env_steps"], ignore_index=True).to_csv(
        index=False).encode()


def differing_columns(first: Path, second: Path) -> dict[str, tuple]:
    """Columns whose values differ (the failure message), with the first differing pair."""
    a, b = (read_results_table(p).sort_values(["run_id", "env_steps"], ignore_index=True)
            for p in (first, second))
    return {c: (a[c][a[c].ne(b[c])].iloc[0], b[c][a[c].ne(b[c])].iloc[0])
            for c in a.columns if c in b.columns and not a[c].equals(b[c])}


def worker_log(access_log: Path) -> list[str]:
    return access_log.read_text().splitlines() if access_log.exists() else []


def test_records_land_with_the_driver_and_match_the_local_executor(cluster: dict,
                                                                   tmp_path: Path) -> None:
    spec = tmp_path / "two-nodes.toml"
    spec.write_text(spec_text("two-nodes", [0, 1, 2], budget=300, updates=2))
    out = cluster["study_root"] / "two-nodes"
    report = run_study(spec, out, executor="ray", workers=2, progress=False)
    assert report.status.counts["done"] == 3
    assert all(o.trained for o in report.outcomes)
    log = worker_log(cluster["access_log"])
    assert not [line for line in log if line.startswith("FORBIDDEN")], log
    armed = {line.split()[2] for line in log if line.startswith("armed")}
    assert armed == {"head", "second"}  # both nodes trained, watched
    assert not any(f"cwd {cluster['study_root']}" in line for line in log)
    for run in read_index(out)["runs"]:
        directory = out / run["directory"]
        assert read_status(directory)["state"] == "done"
        assert sorted(p.name for p in directory.iterdir()) == [
            "checkpoint.pt", "claim.lock", "curve.jsonl", "policies", "run.json",
            "status.json"]
    local = run_study(spec, tmp_path / "local", executor="local", workers=2, progress=False)
    assert local.status.counts["done"] == 3
    on_cluster = build_results_table(out)
    on_one_machine = build_results_table(tmp_path / "local")
    differing = differing_columns(on_cluster, on_one_machine)
    assert sorted_csv(on_cluster) == sorted_csv(on_one_machine), differing


def test_a_killed_node_has_its_run_resumed_from_the_last_shipped_checkpoint(
        cluster: dict, tmp_path: Path) -> None:
    import threading

    spec = tmp_path / "node-loss.toml"
    spec.write_text(spec_text("node-loss", [0, 1], budget=1500, updates=20))
    out = cluster["study_root"] / "node-loss"
    reports: list = []
    driver = threading.Thread(target=lambda: reports.append(
        run_study(spec, out, executor="ray", workers=2, progress=False)))
    driver.start()
    # Both runs out at once (one per node); lose the second node once both have shipped a
    # checkpoint past their first evaluations, and neither is done.
    deadline = time.monotonic() + 600
    while True:
        assert driver.is_alive() and time.monotonic() < deadline, "no run got far enough"
        states = [read_status(d) for d in sorted((out / "runs").glob("Reach-*"))
                  ] if (out / "runs").exists() else []
        if len(states) == 2 and all(s.get("env_steps", 0) >= 300 and s["state"] == "running"
                                    for s in states):
            break
        time.sleep(0.2)
    killed_at = {d.name: read_status(d)["env_steps"] for d in (out / "runs").glob("Reach-*")}
    cluster["second"].kill()
    assert not cluster["second"].processes()
    driver.join(timeout=900)
    assert not driver.is_alive()
    [report] = reports
    assert report.status.counts["done"] == 2
    assert len([n for n in ray.nodes() if n["Alive"]]) == 1  # the head finished both
    resumed = {}
    for run in read_index(out)["runs"]:
        segments = read_run_record(out / run["directory"])["segments"]
        if len(segments) > 1:
            resumed[Path(run["directory"]).name] = [s["resumed_from_env_steps"]
                                                    for s in segments]
    # Exactly the run on the lost node came back, resumed (not restarted) from a shipped
    # checkpoint no earlier than what the driver had written when the node died.
    assert len(resumed) == 1, resumed
    [(name, starts)] = resumed.items()
    assert starts[0] is None and len(starts) == 2 and starts[1] >= killed_at[name] > 0
    assert not [line for line in worker_log(cluster["access_log"])
                if line.startswith("FORBIDDEN")]
    local = run_study(spec, tmp_path / "local", executor="local", workers=2, progress=False)
    assert local.status.counts["done"] == 2
    assert curves(out) == curves(tmp_path / "local")
    assert json.loads((out / "study.json").read_text())["digest"] == json.loads(
        (tmp_path / "local" / "study.json").read_text())["digest"]

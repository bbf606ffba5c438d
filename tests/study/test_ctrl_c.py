"""Ctrl-C on a study, as a terminal delivers it (SIGINT to the whole foreground process group,
workers included): one line saying how to resume, nothing else on stderr, whether the
workers were still starting or already training."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from benchmark.run.directory import read_status
from tests.study.test_study import REPO, _env, _study_command, fake_spec


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="POSIX process groups")
@pytest.mark.parametrize("when", ["workers starting", "runs training"])
def test_ctrl_c_prints_one_line_saying_how_to_resume(tmp_path: Path, when: str) -> None:
    spec = fake_spec(tmp_path, seeds=(0, 1), budget=100_000, sleep_per_cycle_s=0.05)
    out = tmp_path / "study"
    command = _study_command(spec, out, "--workers", "2")
    runner = subprocess.Popen(
        command, cwd=REPO, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        text=True, start_new_session=True,  # its own group, as a terminal's foreground job
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 90
    while time.time() < deadline:
        if when == "workers starting" and (out / "study.json").exists():
            time.sleep(0.3)  # the pool is spawning: workers are importing
            break
        states = [read_status(d) for d in (out / "runs").glob("*")] if out.exists() else []
        if len(states) == 2 and all(s.get("env_steps", 0) >= 100 for s in states):
            break
        time.sleep(0.05)
    else:
        runner.kill()
        pytest.fail(f"the study did not reach '{when}' in 90 s")
    os.killpg(runner.pid, signal.SIGINT)  # what Ctrl-C does
    assert runner.wait(timeout=60) == 130
    stderr = runner.stderr.read()
    lines = stderr.splitlines()
    assert len(lines) == 1, stderr  # no traceback, no "leaked semaphore objects" warning
    assert lines[0].startswith("railbench study: interrupted; rerun the same command")
    assert f"checkpoint in {out}" in lines[0] and str(spec) in lines[0]
    if when == "runs training":
        assert [read_status(d)["state"] for d in (out / "runs").glob("*")] == \
            ["interrupted"] * 2

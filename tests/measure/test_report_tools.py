"""Fast checks of the parity and bench-report tools (no benchmarks run here)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from benchmark.common import provenance
from benchmark.measure import env_bench_report, parity


def test_ks_statistic_extremes() -> None:
    sample = np.linspace(0.0, 1.0, 101)
    assert parity.ks_statistic(sample, sample) == 0.0
    assert parity.ks_statistic(sample, sample + 2.0) == 1.0
    assert 0.0 < parity.ks_critical_value(1000, 1000) < 0.1


def test_dimension_agreement() -> None:
    ours = {"mean": [0.0, 0.0, 1.0], "std": [1.0, 0.0, 1.0]}
    fetch = {"mean": [0.1, 0.0, 0.0], "std": [1.1, 0.0, 0.2]}
    assert parity.dimension_agreement(ours, fetch, 0)[1] == "agrees"
    assert parity.dimension_agreement(ours, fetch, 1) == (0.0, "agrees")
    assert parity.dimension_agreement(ours, fetch, 2)[1] == "differs"


def test_cube_tilt_of_euler_angles() -> None:
    observations = np.zeros((3, 25))
    observations[1, 11] = 0.3  # tilt about x
    observations[2, 13] = 1.0  # yaw only: not a tilt
    np.testing.assert_allclose(parity.cube_tilt_rad(observations), [0.0, 0.3, 0.0], atol=1e-12)


def test_observation_names_cover_the_layout() -> None:
    assert len(parity.OBSERVATION_NAMES) == 25
    covered = [i for _, part, _ in parity.OBSERVATION_GROUPS for i in range(part.start, part.stop)]
    assert covered == list(range(25))


def _benchmark(env: str, mode: str, rep: int, seconds: list[float]) -> dict:
    return {"name": f"{env}-{mode}-{rep}", "extra_info": {
        "env": env, "mode": mode, "repetition": rep, "steps_per_round": 50},
        "stats": {"data": seconds}}


def test_bench_report_ratios_and_targets(tmp_path) -> None:
    # Raw 10 ms per episode, our env 10.5 ms (95%), Fetch 40 ms; one repetition slowed
    # by interference, which best-of-repetitions must see through.
    benchmarks = []
    for rep, slow in ((0, 1.0), (1, 3.0)):
        benchmarks += [
            _benchmark("Push", "raw", rep, [0.010 * slow] * 4),
            _benchmark("Push", "env", rep, [0.0105 * slow] * 4),
            _benchmark("FetchPush-v4", "env", rep, [0.040 * slow] * 4),
        ]
    benchmarks.append(_benchmark("Push", "reset", 0, [1e-4, 2e-4, 3e-4]))
    path = tmp_path / "bench.json"
    path.write_text(json.dumps({
        "benchmarks": benchmarks, "machine_info": {"railbench": {"command": "pytest x"}},
        "commit_info": {"id": "abc", "dirty": False}, "datetime": "now", "version": "5"}))
    summary = env_bench_report.summarise(path)
    assert summary["rates"][("Push", "env")]["best_steps_per_s"] == pytest.approx(50 / 0.0105)
    assert summary["ratios"]["Push env / raw"]["best"] == pytest.approx(0.010 / 0.0105)
    assert summary["ratios"]["Push env / FetchPush-v4 env"]["best"] == pytest.approx(40 / 10.5)
    assert all(target["met"] for target in summary["targets"])
    assert summary["resets"]["Push"]["median_us"] == pytest.approx(200.0)
    out = env_bench_report.write_report(path, tmp_path / "env_bench.md")
    text = out.read_text()
    assert "| Push: env step >= 90% of raw physics rate | 0.952" in text
    assert "`abc`" in text


def test_provenance_has_the_facts() -> None:
    facts = provenance.collect(["python", "-m", "x"])
    assert facts["command"] == "python -m x"
    assert facts["packages"]["mujoco"]
    assert "commit" in facts["git"]
    assert "command: `python -m x`" in provenance.to_markdown(facts)


def test_parity_quick_run_writes_a_report(tmp_path) -> None:
    pytest.importorskip("gymnasium_robotics")
    config = dataclasses.replace(parity.QUICK, demo_episodes=2, random_episodes=2,
                                 zero_episodes=1, resets=5, speed_repetitions=1,
                                 speed_episodes=1, pin_cpu=False)
    results = parity.run_parity(config, ["Push"], command=["test"], log=lambda _: None)
    report, raw = parity.write_report(results, tmp_path)
    text = report.read_text()
    assert "## Differences found" in text and "## Push vs FetchPush-v4" in text
    loaded = json.loads(raw.read_text())
    assert loaded["tasks"]["Push"]["resets"]["ours"]["resets"] == 5

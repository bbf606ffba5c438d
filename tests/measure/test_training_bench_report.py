"""The training-throughput report (benchmark.measure.training_bench_report) on a hand-made
pytest-benchmark JSON."""

from __future__ import annotations

import json

import pytest

from benchmark.measure import training_bench_report


def _update(case: str, precision: str, rep: int, seconds: list[float], per_round: int) -> dict:
    return {"name": f"{case}-{precision}-{rep}", "stats": {"data": seconds}, "extra_info": {
        "kind": "update", "case": case, "precision": precision, "repetition": rep,
        "updates_per_round": per_round, "updates_per_cycle": 40,
        "discriminator_updates_per_cycle": 10}}


def _training(case: str, precision: str, rep: int, wall_s: float, **facts) -> dict:
    return {"name": f"train-{case}-{precision}-{rep}", "stats": {"data": [wall_s]},
            "extra_info": {"kind": "training", "case": case, "precision": precision,
                           "repetition": rep, "env_steps": 1000, "updates": 400,
                           "cpu_s": wall_s * 0.9, **facts}}


@pytest.fixture
def report_json(tmp_path):
    # Per update: ddpg-her 10 ms, rail critic 16 ms, D 8 ms (iteration 16 + 8/4 = 18 ms),
    # SB3 20 ms; repetition 1 is slowed by interference (x2), which "best" must see through.
    benchmarks = []
    for rep, slow in ((0, 1.0), (1, 2.0)):
        benchmarks += [
            _update("ddpg-her", "ieee", rep, [0.40 * slow, 0.44 * slow], 40),
            _update("rail-critic", "ieee", rep, [0.64 * slow] * 2, 40),
            _update("rail-discriminator", "ieee", rep, [0.08 * slow] * 2, 10),
            _update("sb3", "ieee", rep, [0.80 * slow] * 2, 40),
            # Whole training: ddpg-her 4 s, rail 8 s, SB3 10 s per 1000 env steps.
            _training("ddpg-her", "ieee", rep, 4.0 * slow),
            _training("rail", "ieee", rep, 8.0 * slow),
            _training("sb3", "ieee", rep, 10.0 * slow, construction_s=4.0),
        ]
    path = tmp_path / "training_bench.json"
    path.write_text(json.dumps({
        # An env-step case in the same file is ignored.
        "benchmarks": [*benchmarks, {"name": "env", "stats": {"data": [1.0]},
                                     "extra_info": {"env": "Push", "mode": "env"}}],
        "machine_info": {"railbench": {"command": "pytest x", "packages": {"torch": "2.13"}}},
        "commit_info": {"id": "abc", "dirty": True}, "datetime": "now", "version": "5"}))
    return path


def test_update_rates_and_the_rail_iteration(report_json) -> None:
    summary = training_bench_report.summarise(report_json)
    rates = summary["update_rates"]
    assert rates[("ddpg-her", "ieee")][0] == pytest.approx(1 / 0.0105)  # median of 10, 11 ms
    assert rates[("rail-iteration", "ieee")][0] == pytest.approx(1 / 0.018)
    assert rates[("rail-iteration", "ieee")][1] == pytest.approx(1 / 0.036)
    assert summary["update_ratios"][("ddpg-her", "ieee")]["best"] == pytest.approx(20 / 10.5)
    assert summary["update_ratios"][("rail-iteration", "ieee")]["per_rep"] == \
        pytest.approx([20 / 18, 20 / 18])


def test_training_ratios_and_goal_verdicts(report_json) -> None:
    summary = training_bench_report.summarise(report_json)
    ddpg = summary["training_rates"][("ddpg-her", "ieee")]
    assert ddpg["env_steps_per_s"] == pytest.approx({0: 250.0, 1: 125.0})
    assert ddpg["updates_per_s"][0] == pytest.approx(100.0)
    ratio = summary["training_ratios"][("ddpg-her", "ieee", "ieee")]
    assert ratio["wall"]["best"] == pytest.approx(2.5)
    verdicts = {t["target"].split(":")[0]: t["met"] for t in summary["targets"]}
    assert verdicts == {"ddpg-her (ieee)": False, "rail (ieee)": False}


def test_report_renders_goal_tables_and_provenance(report_json, tmp_path) -> None:
    out = training_bench_report.write_report(report_json, tmp_path / "training_bench.md")
    text = out.read_text()
    assert "| ddpg-her (ieee): whole-training env steps/s >= 4x SB3 DDPG+HER (ieee) | 2.50x" \
        in text
    assert "| rail (ieee) / SB3 (ieee) | 1.25 |" in text
    assert "SB3 model construction (not timed): 4.0-4.0 s" in text
    assert "`abc` (with uncommitted changes)" in text and "torch 2.13" in text


def test_profile_and_lever_sections(tmp_path) -> None:
    profile = {"kind": "profile", "case": "rail", "precision": "ieee",
               "wall_ms_per_cycle": 400.0, "update_ms_per_cycle": 300.0,
               "phase_ms_per_cycle": {"rollout.env_step": 50.0, "ddpg.backward": 200.0,
                                      "ddpg.target": 100.0},
               "other_ms_per_cycle": 50.0, "gemm_peak_ms_per_cycle": 75.0,
               "gemm_gflop_per_cycle": 12.0, "update_gflop_s": 40.0,
               "gemm_peak_gflop_s": 160.0, "gemm_in_situ_share": 0.6}
    levers = [{"kind": "lever", "case": case, "precision": "ieee", "seeds": seeds,
               "compiled": False, "first_call_s": 0.0}
              for case, seeds in (("mlp-1", 1), ("mlp-stacked-3", 3))]
    path = tmp_path / "bench.json"
    path.write_text(json.dumps({
        "benchmarks": [{"name": "p", "stats": {"data": [1.0], "median": 1.0},
                        "extra_info": profile},
                       {"name": "l1", "stats": {"data": [0.002], "median": 0.002},
                        "extra_info": levers[0]},
                       {"name": "l3", "stats": {"data": [0.003], "median": 0.003},
                        "extra_info": levers[1]}],
        "machine_info": {}, "commit_info": {}, "datetime": "now", "version": "5"}))
    text = (training_bench_report.write_report(path, tmp_path / "out.md")).read_text()
    assert "| `ddpg.backward`: backward pass of critic and actor losses | 200.0 (50%) |" in text
    assert "| other: loop Python, bookkeeping, diagnostics | 50.0 (12%) |" in text
    # The updates' products alone take 75 of the updates' 300 ms: a quarter is arithmetic.
    assert "their products need 25% of that time, the other 75%" in text
    assert "| products in situ: share of operator time (profiled run) | 60% |" in text
    assert "the products take 60% of the operators' time" in text
    assert "| 3 stacked networks (K seeds) | ieee | 1.000 | 2.00x | 0.0 |" in text

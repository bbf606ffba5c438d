"""Replaying a recorded run's first steps at its commit (benchmark.measure.reproduction)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from benchmark.common import provenance
from benchmark.measure import reproduction as verify
from benchmark.run.spec import RunSpec
from benchmark.run.train import train_run


def test_the_train_command_carries_the_spec() -> None:
    spec = {"method": "rail", "task": "Push", "seed": 2, "demo_level": "poor",
            "demo_episodes": 100, "demo_seed": 0, "eval_every_env_steps": 5000,
            "eval_episodes": 20, "config_overrides": {"hidden_sizes": [64, 64],
                                                      "matmul_precision": "bf16"}}
    command = verify.train_command(spec, 10_000, Path("out"))
    joined = " ".join(command[1:])
    assert "train --method rail --task Push --seed 2 --steps 10000" in joined
    assert "--demos poor" in joined and "--eval-episodes 20" in joined
    assert '--set hidden_sizes=[64, 64]' in joined and '--set matmul_precision="bf16"' in joined


@pytest.mark.skipif(bool(provenance.uncommitted_code()),
                    reason="replays at HEAD, which differs from the working tree's code")
def test_a_run_of_the_commit_reproduces_and_a_tampered_one_does_not(tmp_path: Path) -> None:
    spec = RunSpec(method="ddpg-her", task="Reach", seed=0, budget_env_steps=200,
                        config_overrides={"hidden_sizes": [16, 16], "updates_per_cycle": 4},
                        eval_every_env_steps=100, eval_episodes=2)
    directory = tmp_path / "run"
    train_run(spec, directory, progress=False)
    result = verify.verify_run(directory, 200)
    assert result.reproduced and result.compared == 3, result.detail
    curve = directory / "curve.jsonl"
    rows = [json.loads(line) for line in curve.read_text().splitlines()]
    rows[1]["critic_loss"] += 1e-9
    curve.write_text("".join(json.dumps(row) + "\n" for row in rows))
    tampered = verify.verify_run(directory, 200)
    assert not tampered.reproduced and "critic_loss" in tampered.detail
    assert "replayed on" not in tampered.detail  # same machine: the code differs
    record = json.loads((directory / "run.json").read_text())
    record["segments"][0]["provenance"]["host"]["cpu"] = "Some Other CPU"
    (directory / "run.json").write_text(json.dumps(record))
    elsewhere = verify.verify_run(directory, 200)
    assert elsewhere.cpus == ("Some Other CPU", provenance.cpu_model())
    assert not elsewhere.reproduced
    assert "recorded on Some Other CPU, replayed on" in elsewhere.detail
    assert "does not show that the commit's code differs" in elsewhere.detail


def _recorded_run(directory: Path, seed: int, rows: list[dict], schema: int = 3,
                  cpus: tuple[str, ...] = ()) -> None:
    directory.mkdir(parents=True)
    spec = {"task": "Push", "method": "rail", "demo_level": "poor", "seed": seed,
            "budget_env_steps": 200, "eval_episodes": 20}
    segments = [{"provenance": {"host": {"cpu": cpu}}} for cpu in cpus]
    (directory / "run.json").write_text(json.dumps(
        {"spec": spec, "method_config": {}, "provenance": {}, "schema_version": schema,
         **({"segments": segments} if segments else {})}))
    (directory / "curve.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))


def test_earlier_runs_are_paired_with_the_grid_and_compared_exactly(tmp_path: Path) -> None:
    def record(steps: int, success: float, episodes: int = 20, wall: float = 1.0) -> dict:
        return {"env_steps": steps, "success_rate": success, "mean_return": -10.0,
                "mean_final_distance": 0.1, "wall_s": wall, "episodes": episodes,
                "collected_episodes": steps / 50, "q_upper_bound": 200.0}

    def schema_1(row: dict) -> dict:  # `episodes` counted training episodes; fewer fields
        return {**{k: v for k, v in row.items() if k not in ("collected_episodes",
                                                             "q_upper_bound")},
                "episodes": row["collected_episodes"]}

    study = tmp_path / "study"
    earlier = [schema_1(record(0, 0.0)), schema_1(record(100, 0.5)), schema_1(record(200, 0.9))]
    # The rerun: other wall times, the same training, 100 test episodes at the end.
    _recorded_run(study / "runs" / "new", 0,
                  [record(0, 0.0, wall=7.0), record(100, 0.5, wall=8.0), record(200, 0.88, 100)],
                  cpus=("Intel Xeon", "AMD EPYC", "AMD EPYC"))  # resumed on another machine
    _recorded_run(study / "runs" / "old", 0, earlier, schema=1)
    _recorded_run(study / "runs" / "orphan", 1, earlier, schema=1)  # no grid run of seed 1
    (study / "study.json").write_text(json.dumps({"runs": [{"directory": "runs/new"}]}))
    pairs = verify.earlier_runs(study)
    assert [(a.name, b.name) for a, b in pairs] == [("old", "new")]
    agreement = verify.compare_runs(*pairs[0])
    assert (agreement.records, agreement.identical) == (3, 2)
    assert agreement.cpus == ("unknown", "Intel Xeon + AMD EPYC")
    assert agreement.detail == ("differs from env step 200 (20 v 100 test episodes): "
                                "episodes, success_rate (every other field identical "
                                "throughout); not compared, recorded by the later run only: "
                                "q_upper_bound")
    tampered = [*earlier[:1], {**earlier[1], "episodes": 3.0}, earlier[2]]
    (study / "runs" / "old" / "curve.jsonl").write_text(
        "".join(json.dumps(r) + "\n" for r in tampered))
    tampered_agreement = verify.compare_runs(*pairs[0])
    assert tampered_agreement.identical == 1
    assert tampered_agreement.detail.startswith(
        "differs from env step 100: collected_episodes; from env step 200 (20 v 100 test "
        "episodes): episodes, success_rate (every other")
    (study / "runs" / "old" / "curve.jsonl").write_text(
        "".join(json.dumps(r) + "\n" for r in earlier))
    out = tmp_path / "reruns.md"
    assert verify.main(["--earlier-in", str(study), "--out", str(out)]) == 0
    assert ("| `runs/old` | `runs/new` | unknown; Intel Xeon + AMD EPYC | 3 | 2 | differs "
            "from env step 200 (20 v 100") in out.read_text()
    with pytest.raises(FileNotFoundError, match="not a study directory"):
        verify.earlier_runs(tmp_path)
    with pytest.raises(SystemExit):  # run directories and --earlier-in: one or the other
        verify.main([str(study / "runs" / "new"), "--earlier-in", str(study), "--out",
                     str(out)])

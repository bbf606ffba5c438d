"""Replaying a recorded run's first steps at its commit (benchmark.verify)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from benchmark import runs, verify
from benchmark.common import provenance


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
    spec = runs.RunSpec(method="ddpg-her", task="Reach", seed=0, budget_env_steps=200,
                        config_overrides={"hidden_sizes": [16, 16], "updates_per_cycle": 4},
                        eval_every_env_steps=100, eval_episodes=2)
    directory = tmp_path / "run"
    runs.train_run(spec, directory, progress=False)
    result = verify.verify_run(directory, 200)
    assert result.reproduced and result.compared == 3, result.detail
    curve = directory / "curve.jsonl"
    rows = [json.loads(line) for line in curve.read_text().splitlines()]
    rows[1]["critic_loss"] += 1e-9
    curve.write_text("".join(json.dumps(row) + "\n" for row in rows))
    tampered = verify.verify_run(directory, 200)
    assert not tampered.reproduced and "critic_loss" in tampered.detail

"""The diagnosis table of benchmark.report.diagnosis on a hand-made run directory."""

from __future__ import annotations

import json
from pathlib import Path

from benchmark.report.diagnosis import diagnosis_table


def test_rows_every_n_steps_and_missing_diagnostics_as_dashes(tmp_path: Path) -> None:
    run = tmp_path / "rail-no-vr-x"
    run.mkdir()
    base = {"mean_return": -40.0, "mean_final_distance": 0.1, "wall_s": 1.0, "episodes": 20}
    records = [{**base, "env_steps": 0, "success_rate": 0.0},
               {**base, "env_steps": 5000, "success_rate": 0.1, "d_agent": 0.3},
               {**base, "env_steps": 10000, "success_rate": 0.2, "d_agent": 0.25,
                "q_mean": 34.56},
               {**base, "env_steps": 15000, "success_rate": 0.3, "d_agent": 0.2}]
    (run / "curve.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    rows = diagnosis_table([run], every_env_steps=10_000).splitlines()[2:]
    assert [row.split(" | ")[1] for row in rows] == ["10000", "15000"]  # step 0 left out
    assert rows[0].startswith("| rail-no-vr-x | 10000 | 0.20 | - | - | - | 0.250 |")
    assert "| 34.6 |" in rows[0]

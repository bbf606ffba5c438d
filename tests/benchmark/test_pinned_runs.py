"""Short runs whose numbers are pinned: rail, rail-no-disc and ddpg-her-bc (with and without
its demonstration switches) trained 500 env steps on Reach must reproduce a committed
fingerprint (tests/data/pinned_runs.json).

The resume property (test_resume_every_method.py) compares a run with itself, so a change to
a training loop that alters the uninterrupted and the resumed run alike (one update fewer a
cycle, targets never moved, demonstrations stored as agent data) passes it. This test holds
the loops to fixed numbers instead: the curve (every field and diagnostic a record carries,
wall times aside) and, per tensor of the final state (weights, optimiser moments, replay,
normalisers), its shape, sum and sum of magnitudes.

The runs are those of the resume test (its shrunken configs, seed 9, the 0.15 m success
radius, uniformly random exploration), so the data they collect does not depend on the
networks, with two noisy demonstrations (:data:`DEMO_DEGRADATION`). Floats are compared to
a relative 1e-4 (absolute 1e-6; a tensor's sum to 1e-4 of its sum of magnitudes, since a
sum may cancel). On this project's AMD EPYC machine, PyTorch's and MKL's other CPU code
paths (``ATEN_CPU_CAPABILITY=default``, ``MKL_ENABLE_INSTRUCTIONS=SSE4_2``) moved the
numbers by at most a fifth of that; it has not been tried on an Intel CPU, whose kernels
part long runs from the AMD ones (docs/reproducibility.md). Integers, flags and names must
be equal. A change
whose effect stays under that tolerance passes: with expert demonstrations, which end on
their goal, turning off demonstration relabelling moved the numbers by about 1e-6, hence
the noisy ones.

After an intended change to what a pinned method trains, rewrite the file (and say why in
the commit):

    MUJOCO_GL=disable python -m tests.benchmark.test_pinned_runs --write
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from benchmark.common.fileio import atomic_write_text
from benchmark.common.provenance import cpu_model
from benchmark.methods.registry import get_method
from tests.benchmark.test_resume_every_method import (
    BUDGET_ENV_STEPS,
    EVALUATION,
    SEED,
    KillableCheckpointer,
    _config,
    _curve,
    _reach,
    _without_wall_time,
)
from tests.benchmark.test_runs import Recorder, StepClock

PINNED = Path(__file__).resolve().parents[1] / "data" / "pinned_runs.json"
RUNS: dict[str, tuple[str, dict[str, Any]]] = {
    "rail": ("rail", {}),
    "rail-no-disc": ("rail-no-disc", {}),
    "ddpg-her-bc": ("ddpg-her-bc", {}),
    "ddpg-her-bc-demos-as-given": ("ddpg-her-bc", {"relabel_demos": False,
                                                   "demos_feed_normalizers": False}),
}
"""The pinned runs: method and config overrides (beyond the resume test's shrunken config).
They hold RAIL.train with and without its discriminator and DDPGHERBC.train down both
branches of its demonstration switches."""
RTOL, ATOL = 1e-4, 1e-6


DEMO_DEGRADATION = {"action_noise_std": 0.5, "random_action_prob": 0.3}
"""Noisy demonstrations: their later achieved goals are away from the desired goal, so
relabelling a demonstration changes its goal (an expert on Reach sits on it)."""


def _demos() -> list[dict[str, np.ndarray]]:
    import tasks
    from benchmark.demos.quality import Degradation, degrade
    from tasks.demonstrator import expert_policy, run_episode

    env = tasks.make("Reach")
    rng = np.random.default_rng(2026)
    policy = degrade(expert_policy("Reach"), Degradation(**DEMO_DEGRADATION), rng)
    episodes = [run_episode(env, policy, seed=1000 + i) for i in range(2)]
    env.close()
    return episodes


def _summary(value: Any) -> Any:
    """A JSON-able digest of a state or record: tensors and arrays by shape, sum and sum of
    magnitudes; dicts and lists by their items; numbers, flags and names as they are."""
    if isinstance(value, torch.Tensor):
        value = value.detach().cpu().numpy()
    if isinstance(value, np.ndarray | np.generic):
        array = np.asarray(value)
        if array.dtype.kind in "iub":
            return {"shape": list(array.shape), "sum": int(array.astype(np.int64).sum())}
        if array.dtype.kind == "f":
            as_float = array.astype(np.float64)
            return {"shape": list(array.shape), "sum": float(as_float.sum()),
                    "abs_sum": float(np.abs(as_float).sum())}
        return {"shape": list(array.shape), "dtype": str(array.dtype)}
    if isinstance(value, dict):
        return {str(key): _summary(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_summary(item) for item in value]
    if value is None or isinstance(value, bool | int | float | str):
        return value
    return type(value).__name__


def fingerprint(name: str, demos: list[dict[str, np.ndarray]], scratch: Path) -> dict:
    """The curve and the final state of the pinned run ``name`` (:data:`RUNS`), digested."""
    method_name, overrides = RUNS[name]
    method = get_method(method_name)
    config = dataclasses.replace(_config(method), **overrides)
    clock = StepClock()
    recorder = Recorder(clock)
    checkpointer = KillableCheckpointer(scratch / f"{name}.pt", clock, recorder)
    curve = _curve(method.train(_reach, demos, BUDGET_ENV_STEPS, SEED, config,
                                evaluation=EVALUATION, recorder=recorder,
                                checkpointer=checkpointer))
    final_env_steps, _, state = checkpointer.saved[-1]
    return {"curve": curve, "final_env_steps": final_env_steps,
            "state": _summary(_without_wall_time(state))}


def differences(pinned: Any, got: Any, where: str = "") -> list[str]:
    """Where ``got`` departs from ``pinned``: floats beyond RTOL/ATOL, anything else unequal."""
    if isinstance(pinned, dict) and isinstance(got, dict):
        if sorted(pinned) != sorted(got):
            return [f"{where}: keys {sorted(pinned)} vs {sorted(got)}"]
        if "abs_sum" in pinned and isinstance(pinned.get("sum"), float):
            # A tensor's sum may cancel to near 0; its rounding error scales with the sum
            # of magnitudes, so that is what bounds the difference.
            bound = RTOL * abs(pinned["abs_sum"]) + ATOL
            if abs(pinned["sum"] - got["sum"]) > bound:
                return [f"{where}.sum: pinned {pinned['sum']!r}, got {got['sum']!r} (bound "
                        f"{bound:.3g} from its abs_sum)"]
            rest = {key: value for key, value in pinned.items() if key != "sum"}
            return differences(rest, {key: got[key] for key in rest}, where)
        return [d for key in pinned for d in differences(pinned[key], got[key],
                                                         f"{where}.{key}")]
    if isinstance(pinned, list) and isinstance(got, list):
        if len(pinned) != len(got):
            return [f"{where}: {len(pinned)} vs {len(got)} items"]
        return [d for i, (a, b) in enumerate(zip(pinned, got, strict=True))
                for d in differences(a, b, f"{where}[{i}]")]
    floats = (isinstance(pinned, float) or isinstance(got, float)) and \
        not isinstance(pinned, bool) and not isinstance(got, bool) and \
        isinstance(pinned, int | float) and isinstance(got, int | float)
    if floats:
        both_nan = math.isnan(pinned) and math.isnan(got)
        if both_nan or math.isclose(pinned, got, rel_tol=RTOL, abs_tol=ATOL):
            return []
        return [f"{where}: pinned {pinned!r}, got {got!r}"]
    return [] if pinned == got and type(pinned) is type(got) else \
        [f"{where}: pinned {pinned!r}, got {got!r}"]


@pytest.fixture(scope="module")
def demos() -> list[dict[str, np.ndarray]]:
    return _demos()


@pytest.fixture(scope="module")
def pinned() -> dict:
    if not PINNED.exists():
        pytest.fail(f"{PINNED} is missing; write it with "
                    "`python -m tests.benchmark.test_pinned_runs --write`")
    return json.loads(PINNED.read_text())


@pytest.mark.parametrize("name", RUNS)
def test_a_short_run_reproduces_its_pinned_numbers(name: str, demos: list, pinned: dict,
                                                   tmp_path: Path) -> None:
    got = fingerprint(name, demos, tmp_path)
    if name not in pinned["runs"]:
        pytest.fail(f"{PINNED} pins no run of {name}; rewrite it with "
                    "`python -m tests.benchmark.test_pinned_runs --write`")
    found = differences(pinned["runs"][name], got, name)
    assert found == [], (f"{len(found)} number(s) of {name}'s pinned run moved (pinned on "
                         f"{pinned['cpu']}, torch {pinned['torch']}); first: {found[:5]}")


def test_the_comparison_tells_a_moved_number_from_a_kernel_difference() -> None:
    # A last-bit difference passes, one part in a thousand does not; ints are exact.
    assert differences({"w": 1.0}, {"w": 1.0 + 1e-9}) == []
    assert differences({"w": 1.0}, {"w": 1.001}) == [".w: pinned 1.0, got 1.001"]
    assert differences({"n": 3}, {"n": 4}) == [".n: pinned 3, got 4"]
    assert differences([1, 2], [1]) == [": 2 vs 1 items"]
    assert differences({"a": 1}, {"b": 1}) == [": keys ['a'] vs ['b']"]
    assert differences({"flag": True}, {"flag": 1}) == [".flag: pinned True, got 1"]
    # A sum that cancels is held to its magnitudes: 1e-4 x 10 = 1e-3 (+ 1e-6) around -0.005.
    tensor = {"shape": [3], "sum": -0.005, "abs_sum": 10.0}
    assert differences(tensor, {**tensor, "sum": -0.0059}) == []
    assert differences(tensor, {**tensor, "sum": -0.0062}) == [
        ".sum: pinned -0.005, got -0.0062 (bound 0.001 from its abs_sum)"]
    assert differences(tensor, {**tensor, "abs_sum": 10.01}) == [
        ".abs_sum: pinned 10.0, got 10.01"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", action="store_true", help=f"rewrite {PINNED}")
    args = parser.parse_args()
    import tempfile

    demos = _demos()
    with tempfile.TemporaryDirectory() as scratch:
        runs = {name: fingerprint(name, demos, Path(scratch)) for name in RUNS}
    document = {"cpu": cpu_model(), "torch": torch.__version__,
                "numpy": np.__version__, "command": "python -m tests.benchmark.test_pinned_runs "
                "--write", "runs": runs}
    text = json.dumps(document, indent=1, sort_keys=True) + "\n"
    if args.write:
        atomic_write_text(PINNED, text)
        print(f"wrote {PINNED}")
    else:
        print(text)


if __name__ == "__main__":
    main()

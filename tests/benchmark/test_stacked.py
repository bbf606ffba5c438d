"""K seeds trained in one process with stacked updates equal K single-seed runs, bit for
bit (float32, one thread), whatever the method built on the off-policy core."""

from __future__ import annotations

import threading

import pytest
import torch

import tasks
from benchmark.core.networks import MLP
from benchmark.core.stacked import StackedUpdates, joined, stacked_mlp
from benchmark.evaluation import EvaluationConfig
from benchmark.methods.registry import get_method
from tasks.demonstrator import expert_policy, run_episode


def test_stacked_networks_compute_each_network_exactly() -> None:
    torch.set_num_threads(1)
    mlps = [MLP(28, (256, 256), 4, torch.Generator().manual_seed(k)) for k in range(3)]
    x = torch.randn(3, 64, 28, generator=torch.Generator().manual_seed(9))
    stacked = stacked_mlp(mlps, x)
    stacked.square().sum().backward()
    for k, mlp in enumerate(mlps):
        grads = [p.grad.clone() for p in mlp.parameters()]
        mlp.zero_grad()
        alone = mlp(x[k])
        alone.square().sum().backward()
        assert torch.equal(stacked[k], alone)
        assert all(torch.equal(g, p.grad) for g, p in zip(grads, mlp.parameters(), strict=True))


def _records(method: str, seed: int, budget: int, demos) -> list[dict]:
    records = get_method(method).train(
        lambda: tasks.make("Reach"), demos, budget, seed,
        evaluation=EvaluationConfig(every_env_steps=100, episodes=2))
    return [{k: v for k, v in r.to_dict().items() if k != "wall_s"} for r in records]


def _stacked_records(method: str, budgets: dict[int, int], demos) -> dict[int, list[dict]]:
    group = StackedUpdates()
    out: dict[int, list[dict]] = {}
    errors: list[BaseException] = []

    def train(seed: int) -> None:
        try:
            with joined(group):
                out[seed] = _records(method, seed, budgets[seed], demos)
        except BaseException as error:  # surfaced below
            errors.append(error)

    threads = [threading.Thread(target=train, args=(seed,)) for seed in budgets]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=600)
    assert not errors, errors
    assert group.rounds > 0
    return out


@pytest.fixture(scope="module")
def reach_demos():
    env = tasks.make("Reach")
    demos = [run_episode(env, expert_policy("Reach"), seed=1000 + i) for i in range(3)]
    env.close()
    return demos


@pytest.mark.parametrize("method", ["ddpg-her", "ddpg-her-bc", "rail", "rail-no-disc"])
def test_k_seeds_stacked_equal_k_single_seed_runs(method: str, reach_demos) -> None:
    torch.set_num_threads(1)
    demos = reach_demos if get_method(method).uses_demos else None
    budgets = {0: 300, 1: 300, 2: 300}
    stacked = _stacked_records(method, budgets, demos)
    for seed, budget in budgets.items():
        assert stacked[seed] == _records(method, seed, budget, demos), seed


def test_a_seed_that_finishes_first_leaves_the_others_to_go_on(reach_demos) -> None:
    torch.set_num_threads(1)
    budgets = {0: 100, 1: 300}
    stacked = _stacked_records("ddpg-her", budgets, None)
    assert [r["env_steps"] for r in stacked[1]] == [0, 100, 200, 300]
    for seed, budget in budgets.items():
        assert stacked[seed] == _records("ddpg-her", seed, budget, None), seed

"""GAIL's pieces: the Gaussian policy, rollouts with truncation bootstrapping, the reward
sign, the registered names, determinism, resuming from a checkpoint, and a learning check
on Reach."""

from __future__ import annotations

import dataclasses
import io
import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
import torch

import tasks
from benchmark.common.seeding import training_episode_seed
from benchmark.core.config import DiscriminatorConfig, config_from_mapping
from benchmark.core.ddpg import EnvDims
from benchmark.core.discriminator import DiscriminatorTrainer, imitation_reward_from_logits
from benchmark.core.evaluation import EvaluationConfig
from benchmark.core.normalizer import ObsGoalNormalizer
from benchmark.core.onpolicy import gae_advantages
from benchmark.methods import gail
from benchmark.methods.registry import get_method, method_names
from benchmark.run.checkpoint import FileCheckpointer, from_plain, to_plain
from benchmark.run.directory import read_status
from benchmark.run.spec import RunSpec
from benchmark.run.train import train_run
from tasks.demonstrator import expert_policy, run_episode


def _reach_demos(n: int) -> list[dict[str, np.ndarray]]:
    env = tasks.make("Reach")
    return [run_episode(env, expert_policy("Reach"), seed=1000 + i) for i in range(n)]


def test_gaussian_policy_log_prob_and_entropy_match_torch() -> None:
    policy = gail.GaussianPolicy(5, 3, (8,), initial_log_std=-0.7,
                                 generator=torch.Generator().manual_seed(0))
    inputs = torch.randn(4, 5, generator=torch.Generator().manual_seed(1))
    actions = torch.randn(4, 3, generator=torch.Generator().manual_seed(2))
    reference = torch.distributions.Normal(policy.mean(inputs), policy.log_std.exp())
    torch.testing.assert_close(policy.log_prob(inputs, actions),
                               reference.log_prob(actions).sum(-1))
    expected_entropy = float(reference.entropy()[0].sum().detach())
    assert float(policy.entropy().detach()) == pytest.approx(expected_entropy, rel=1e-6)
    # The log-std is state-independent and starts at the configured value.
    np.testing.assert_allclose(policy.log_std.detach().numpy(), [-0.7] * 3)


def test_log_std_floor_is_used_by_the_distribution_and_stops_its_gradient() -> None:
    policy = gail.GaussianPolicy(5, 2, (8,), initial_log_std=-0.5,
                                 generator=torch.Generator().manual_seed(0), min_log_std=-2.0)
    with torch.no_grad():
        policy.log_std.copy_(torch.tensor([-5.0, -1.0]))  # one component under the floor
    inputs = torch.randn(3, 5, generator=torch.Generator().manual_seed(1))
    actions = torch.randn(3, 2, generator=torch.Generator().manual_seed(2))
    reference = torch.distributions.Normal(policy.mean(inputs), torch.tensor([-2.0, -1.0]).exp())
    torch.testing.assert_close(policy.log_prob(inputs, actions),
                               reference.log_prob(actions).sum(-1))
    # Entropy of N(., e^-2) and N(., e^-1): sum of log_std + 0.5 log(2 pi e).
    assert float(policy.entropy().detach()) == pytest.approx(-3.0 + math.log(2 * math.pi * math.e))
    policy.log_prob(inputs, actions).sum().backward()
    grad = policy.log_std.grad
    assert grad is not None and float(grad[0]) == 0.0 and float(grad[1]) != 0.0
    with pytest.raises(ValueError, match="min_log_std"):
        gail.GAILConfig(initial_log_std=-1.0, min_log_std=-0.5)


def _ppo_setup(target_kl: float | None) -> tuple[list[dict[str, float]], gail.GAILConfig]:
    generator = torch.Generator().manual_seed(0)
    policy = gail.GaussianPolicy(4, 2, (8,), initial_log_std=-0.5, generator=generator)
    value_function = gail.ValueFunction(4, (8,), generator)
    optimizer = torch.optim.Adam([*policy.parameters(), *value_function.parameters()], lr=0.05)
    inputs = torch.randn(40, 4, generator=generator)
    samples = torch.randn(40, 2, generator=generator)
    advantages = torch.randn(40, generator=generator)
    config = gail.GAILConfig(update_epochs=3, minibatch_size=10, target_kl=target_kl)
    logs = gail.ppo_update(policy, value_function, optimizer, inputs, samples, advantages,
                           torch.zeros(40), config, np.random.default_rng(0))
    return logs, config


def test_ppo_update_stops_at_the_target_kl() -> None:
    # Without the guard: every epoch and minibatch, 3 x 40 / 10 steps.
    logs, _ = _ppo_setup(None)
    assert len(logs) == 12
    # The first minibatch sees the rollout's own policy (KL exactly 0) and steps; with a
    # target this small every later minibatch is already past it: one step in all.
    logs, _ = _ppo_setup(1e-12)
    assert len(logs) == 1 and logs[0]["approx_kl"] == 0.0
    # A guard that binds part-way: the steps taken are those before the first minibatch
    # whose KL exceeds the target, i.e. every logged KL is within it.
    unguarded, _ = _ppo_setup(None)
    target = 0.5 * max(log["approx_kl"] for log in unguarded)
    guarded, _ = _ppo_setup(target)
    assert 1 <= len(guarded) < 12
    assert all(log["approx_kl"] <= target for log in guarded)
    crossing = next(i for i, log in enumerate(unguarded) if log["approx_kl"] > target)
    assert len(guarded) == crossing
    assert [log["approx_kl"] for log in guarded] == [log["approx_kl"]
                                                     for log in unguarded[:crossing]]


def test_annealed_learning_rate() -> None:
    config = gail.GAILConfig(learning_rate=3e-4, anneal_lr=True)
    assert gail.annealed_learning_rate(config, 0, 1000) == pytest.approx(3e-4)
    assert gail.annealed_learning_rate(config, 250, 1000) == pytest.approx(2.25e-4)
    assert gail.annealed_learning_rate(config, 1000, 1000) == 0.0
    constant = gail.GAILConfig(learning_rate=3e-4)  # the default: no annealing
    assert gail.annealed_learning_rate(constant, 750, 1000) == pytest.approx(3e-4)


def test_rollout_advantages_bootstrap_the_time_limit() -> None:
    rewards = np.array([[1.0, 0.0, 2.0], [0.0, 1.0, 0.0]])
    values = np.array([[0.5, 0.2, 0.1, 3.0], [1.0, 1.0, 1.0, -2.0]])  # V(s_T) last
    advantages, returns = gail.rollout_advantages(rewards, values, gamma=0.9, lam=0.8)
    for e in range(2):
        ends = np.array([False, False, True])
        expected, expected_returns = gae_advantages(
            rewards[e], values[e, :-1], values[e, 1:], np.zeros(3, dtype=bool), ends, 0.9, 0.8)
        np.testing.assert_allclose(advantages[e], expected)
        np.testing.assert_allclose(returns[e], expected_returns)
    # The last step: r + gamma * V(s_T) - V(s_{T-1}), i.e. truncation, not termination.
    assert advantages[0, 2] == pytest.approx(2.0 + 0.9 * 3.0 - 0.1)


def test_collect_rollout_in_lock_step() -> None:
    envs = [tasks.make("Reach") for _ in range(2)]
    dims = EnvDims.from_env(envs[0])
    normalizer = ObsGoalNormalizer(dims.obs_size, dims.goal_size)
    policy = gail.GaussianPolicy(dims.obs_size + dims.goal_size, dims.action_size, (16,),
                                 initial_log_std=0.5, generator=torch.Generator().manual_seed(0))
    rollout = gail.collect_rollout(envs, policy, normalizer, episodes_per_env=2, horizon=50,
                                   dims=dims, run_seed=7, first_episode=4,
                                   generator=torch.Generator().manual_seed(0))
    episodes = rollout.episodes
    assert episodes.observations.shape == (4, 51, dims.obs_size)
    assert rollout.inputs.shape == (4, 51, dims.obs_size + dims.goal_size)
    # Executed actions are the clipped samples (std e^0.5 makes clipping frequent).
    np.testing.assert_array_equal(episodes.actions, np.clip(rollout.samples, -1.0, 1.0))
    assert np.abs(rollout.samples).max() > 1.0
    # Episode k is reset with the run's training seed first_episode + k.
    obs, _ = tasks.make("Reach").reset(seed=training_episode_seed(7, 4 + 3))
    np.testing.assert_allclose(episodes.observations[3, 0], obs["observation"], rtol=1e-6)
    np.testing.assert_allclose(episodes.desired_goals[3], np.repeat(obs["desired_goal"][None],
                                                                    50, 0), rtol=1e-6)
    np.testing.assert_allclose(rollout.inputs, normalizer(episodes.observations,
                                                          np.concatenate([
                                                              episodes.desired_goals,
                                                              episodes.desired_goals[:, -1:]],
                                                              axis=1)), rtol=1e-6)


def test_discriminator_reward_is_higher_for_expert_like_transitions() -> None:
    # -log(1 - D) = softplus(logit): rises with D, log 2 at D = 1/2, never negative.
    logits = torch.tensor([-3.0, 0.0, 3.0])
    rewards = imitation_reward_from_logits(logits)
    assert float(rewards[1]) == pytest.approx(math.log(2.0))
    assert float(rewards[2]) == pytest.approx(-math.log(1.0 - 1.0 / (1.0 + math.exp(-3.0))))
    assert torch.all(rewards[1:] > rewards[:-1]) and torch.all(rewards > 0)
    # A trained D gives expert-like rows more reward than agent-like rows.
    generator = torch.Generator().manual_seed(0)
    trainer = DiscriminatorTrainer(4, DiscriminatorConfig(hidden_sizes=(16,), batch_size=64),
                                   generator)
    expert = torch.randn(64, 4, generator=generator) * 0.3 + 1.0
    agent = torch.randn(64, 4, generator=generator) * 0.3 - 1.0
    for _ in range(300):
        diagnostics = trainer.train_step(expert, agent)
    assert diagnostics["d_expert"] > 0.5 > diagnostics["d_agent"]
    assert float(trainer.reward(expert).mean()) > float(trainer.reward(agent).mean()) + 1.0


def test_registered_names_and_configs() -> None:
    assert {"gail", "gail-her", "bc"} <= set(method_names())
    plain, her = get_method("gail"), get_method("gail-her")
    assert plain.config_type is gail.GAILConfig and her.config_type is gail.GAILHERConfig
    assert plain.uses_demos and her.uses_demos
    assert plain.name == "gail" and her.name == "gail-her"
    assert gail.GAILConfig().demo_relabel_probability == 0.0
    assert gail.GAILHERConfig().demo_relabel_probability == pytest.approx(0.8)
    config = config_from_mapping(gail.GAILConfig, {"num_envs": 3,
                                                   "discriminator": {"hidden_sizes": [64]}})
    assert config.num_envs == 3 and config.discriminator.hidden_sizes == (64,)
    with pytest.raises(ValueError, match="clip_coef"):
        gail.GAILConfig(clip_coef=0.0)
    with pytest.raises(ValueError, match="gae_lambda"):
        config_from_mapping(gail.GAILConfig, {"gae_lambda": 1.5})


TINY = gail.GAILConfig(hidden_sizes=(16,), num_envs=2, episodes_per_env=1, update_epochs=2,
                       minibatch_size=50, target_kl=None,
                       discriminator=DiscriminatorConfig(hidden_sizes=(16,), batch_size=32),
                       discriminator_updates_per_rollout=2)


@pytest.mark.parametrize("name", ["gail", "gail-her"])
def test_short_runs_are_deterministic_and_record_the_protocol(name: str) -> None:
    config = dataclasses.replace(TINY, demo_relabel_probability=0.8 if name == "gail-her"
                                 else 0.0)
    demos = _reach_demos(3)
    evaluation = EvaluationConfig(every_env_steps=100, episodes=2)

    def run() -> list:
        return get_method(name).train(lambda: tasks.make("Reach"), demos, 250, 5, config,
                                      evaluation=evaluation)

    records, again = run(), run()
    # 250 steps round up to 3 rollouts of 2 x 50 steps; evaluations at 0, 100, 200, 300.
    assert [r.env_steps for r in records] == [0, 100, 200, 300]
    for a, b in zip(records, again, strict=True):
        assert (a.success_rate, a.mean_final_distance) == (b.success_rate,
                                                           b.mean_final_distance)
        assert a.diagnostics == b.diagnostics
    diagnostics = records[-1].diagnostics
    for key in ("policy_loss", "value_loss", "approx_kl", "clip_fraction", "d_expert",
                "d_agent", "imitation_reward_mean", "train_success_rate"):
        assert key in diagnostics
    assert diagnostics["updates"] == 3 * 2 * 2  # rollouts x epochs x minibatches
    assert diagnostics["collected_episodes"] == 6


def test_recorder_can_stop_a_run() -> None:
    records = gail.GAIL().train(lambda: tasks.make("Reach"), _reach_demos(2), 10_000, 0, TINY,
                                evaluation=EvaluationConfig(every_env_steps=100, episodes=1),
                                recorder=lambda record: record.env_steps >= 100)
    assert [r.env_steps for r in records] == [0, 100]


class MemoryCheckpointer:
    """Keeps the state as ``torch.save`` bytes of the file format (data only, read back
    with ``weights_only=True``): a copy, not live tensors. ``clock``/``every_s`` make it
    ask for checkpoints by time, as ``FileCheckpointer``."""

    def __init__(self, clock=None, every_s: float | None = None) -> None:
        self.saved: bytes | None = None
        self.saves = 0
        self.saved_at: list[int] = []
        self.clock, self.every_s = clock, every_s
        self.last = clock() if clock is not None else 0.0

    def load(self) -> dict | None:
        if self.saved is None:
            return None
        return from_plain(torch.load(io.BytesIO(self.saved), weights_only=True))

    def save(self, state: dict) -> None:
        buffer = io.BytesIO()
        torch.save(to_plain(state), buffer)
        self.saved = buffer.getvalue()
        self.saves += 1
        self.saved_at.append(state["counters"]["env_steps"])
        self.last = self.clock() if self.clock is not None else 0.0

    def due(self) -> bool:
        return self.every_s is not None and self.clock() - self.last >= self.every_s


class Recorder:
    """Hears the records, where the run resumed, and its progress (10 ms of a fake clock per
    env step: checkpoints by time fall at env steps known in advance); stops at ``stop_at``."""

    def __init__(self, stop_at: int | None = None) -> None:
        self.stop_at = stop_at
        self.seen: list[int] = []
        self.resumed_at: list[int] = []
        self.now = 0.0

    def __call__(self, record) -> bool:
        self.seen.append(record.env_steps)
        return self.stop_at is not None and record.env_steps >= self.stop_at

    def progress(self, env_steps: int) -> None:
        self.now = env_steps * 0.01

    def resumed(self, env_steps: int, wall_s: float) -> None:
        self.resumed_at.append(env_steps)

    def clock(self) -> float:
        return self.now


def _curve(records) -> list[dict]:
    return [{k: v for k, v in r.to_dict().items() if k != "wall_s"} for r in records]


@pytest.mark.parametrize("name", ["gail", "gail-her"])
def test_resumed_run_equals_the_uninterrupted_run(name: str) -> None:
    config = dataclasses.replace(TINY, demo_relabel_probability=0.8 if name == "gail-her"
                                 else 0.0)
    demos = _reach_demos(3)
    evaluation = EvaluationConfig(every_env_steps=100, episodes=2)

    def train(checkpointer, recorder=None) -> list:
        return get_method(name).train(lambda: tasks.make("Reach"), demos, 300, 5, config,
                                      evaluation=evaluation, recorder=recorder,
                                      checkpointer=checkpointer)

    reference = train(None)
    checkpointer = MemoryCheckpointer()
    stopped = train(checkpointer, recorder=Recorder(stop_at=100))
    assert [r.env_steps for r in stopped] == [0, 100]
    assert checkpointer.saves == 2 and checkpointer.load()["counters"]["env_steps"] == 100
    # A fresh process would build fresh envs and objects; so does this second call.
    recorder = Recorder()
    resumed = train(checkpointer, recorder)
    assert recorder.resumed_at == [100]
    assert recorder.seen == [200, 300]  # only the records after the checkpoint
    assert [r.env_steps for r in resumed] == [0, 100, 200, 300]
    assert _curve(resumed) == _curve(reference)
    assert checkpointer.load()["counters"] == {"env_steps": 300, "episodes": 6, "updates": 12}


class SimulatedKillError(Exception):
    pass


def test_a_checkpoint_by_time_between_evaluations_resumes_bit_identically() -> None:
    """Rollouts of 100 env steps, evaluations every 300, a checkpoint by time every 100 env
    steps of the fake clock: killed just after the one at 200, the rerun resumes there and
    its curve (diagnostics averaged across the kill included) equals an unbroken run's."""
    demos = _reach_demos(3)
    evaluation = EvaluationConfig(every_env_steps=300, episodes=2)

    def train(checkpointer, recorder=None) -> list:
        return get_method("gail").train(lambda: tasks.make("Reach"), demos, 600, 5, TINY,
                                        evaluation=evaluation, recorder=recorder,
                                        checkpointer=checkpointer)

    reference = train(None)

    class KilledAfter200(MemoryCheckpointer):
        def save(self, state: dict) -> None:
            super().save(state)
            if state["counters"]["env_steps"] == 200:
                raise SimulatedKillError

    first = Recorder()
    killed = KilledAfter200(first.clock, every_s=1.0)
    with pytest.raises(SimulatedKillError):
        train(killed, first)
    assert killed.saved_at == [0, 100, 200] and first.seen == [0]
    again = Recorder()
    resumed_checkpointer = MemoryCheckpointer(again.clock, every_s=1.0)
    resumed_checkpointer.saved = killed.saved
    resumed = train(resumed_checkpointer, again)
    assert again.resumed_at == [200] and again.seen == [300, 600]
    assert resumed_checkpointer.saved_at == [300, 400, 500, 600]
    assert _curve(resumed) == _curve(reference)


def test_train_run_checkpoints_a_gail_run(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("RAILBENCH_CACHE", str(tmp_path / "cache"))
    spec = RunSpec(method="gail", task="Push", seed=0, budget_env_steps=100,
                        demo_level="expert", demo_episodes=2,
                        config_overrides={"hidden_sizes": (16,), "num_envs": 2,
                                          "episodes_per_env": 1, "update_epochs": 1,
                                          "minibatch_size": 100,
                                          "discriminator_updates_per_rollout": 1,
                                          "discriminator": {"hidden_sizes": (16,),
                                                            "batch_size": 16}},
                        eval_every_env_steps=100, eval_episodes=1)
    run_dir = tmp_path / "run"
    result = train_run(spec, run_dir, progress=False)
    assert [r.env_steps for r in result.records] == [0, 100]
    status = read_status(run_dir)
    assert status["state"] == "done" and status["resumable"] is True
    state = FileCheckpointer.of_run(run_dir).load()
    assert state["counters"]["env_steps"] == 100
    assert [r["env_steps"] for r in state["modules"]["evaluator"]["records"]] == [0, 100]
    assert json.loads((run_dir / "run.json").read_text())["spec"]["method"] == "gail"


def test_gail_needs_demos() -> None:
    with pytest.raises(ValueError, match="demonstrations"):
        gail.GAIL().train(lambda: tasks.make("Reach"), None, 100, 0)


@pytest.mark.slow
def test_gail_improves_over_its_initial_policy_on_reach() -> None:
    """Learning check. Measured on seed 0 (50 expert demos, 20 test episodes every 4000
    env steps): 0.0 at the start, 0.45 at 32k, 0.75 at 48k, 0.5 at 60k env steps, ~60 s on
    a loaded 2-core machine. Seeds 1-3 peak at 0.85, 0.65, 0.65 within 60k."""
    start = time.perf_counter()
    records = get_method("gail").train(
        lambda: tasks.make("Reach"), _reach_demos(50), budget_env_steps=60_000, seed=0,
        evaluation=EvaluationConfig(every_env_steps=4000, episodes=20),
        recorder=lambda record: record.success_rate >= 0.8,  # stop once clearly better
    )
    wall_s = time.perf_counter() - start
    curve = [(r.env_steps, r.success_rate) for r in records]
    print(f"\nReach gail seed 0: {curve}; {wall_s:.1f} s wall")
    initial = records[0].success_rate
    assert initial <= 0.1
    assert max(r.success_rate for r in records) >= initial + 0.5, curve
    assert np.mean([r.success_rate for r in records[-3:]]) >= initial + 0.3, curve
    assert records[-1].mean_final_distance < records[0].mean_final_distance
    diagnostics = records[-1].diagnostics
    assert diagnostics["d_expert"] > diagnostics["d_agent"]

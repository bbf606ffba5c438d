"""Training throughput on railbench Push, beside Stable-Baselines3 DDPG + HER.

Every case runs at both float32 matmul precisions of ``DDPGConfig.matmul_precision``
('ieee', the default, and 'bf16'); SB3 runs under the same process-wide torch setting
and one intra-op thread, as ours.

- **updates**: one round is one cycle's worth of gradient updates, batch sampling
  included, on replays filled with Push episodes (random-action episodes for the agent,
  scripted expert demos): ``ddpg-her`` 40 x (256 HER rows, critic + actor step);
  ``rail-critic`` 40 x (256 HER rows + 128 original demo rows, critic + actor step with
  the imitation-reward hook, ``RAILLearner.critic_step``); ``rail-discriminator`` 10 x
  ``RAILLearner.discriminator_step`` (256 demo hindsight copies vs 256 agent rows, WGAN-GP);
  ``sb3`` ``model.train(gradient_steps=40, batch_size=256)`` (HER sampling, critic, actor,
  polyak). The report costs one RAIL iteration as a critic update plus its share (10/40)
  of a discriminator update.
- **training**: whole short runs (``TRAINING_ENV_STEPS`` env steps, 40 updates per 100 env
  steps, no evaluation but the final one-episode one) of ``ddpg-her``, ``rail`` (10
  scripted expert demos) and SB3 ``DDPG`` + ``HerReplayBuffer`` with the same settings.
  Env construction is not timed, nor is SB3's model construction (its HerReplayBuffer
  spends ~4 s building per-transition Python lists for a 1e6 buffer: a fixed cost, recorded
  as ``construction_s``); ours builds its agent and replay (~0.1 s) inside the timed run.

Repetitions are interleaved (all cases of repetition 0, then of 1, ...) so that ratios
are taken between neighbours in time on a shared machine. ``nox -s bench`` runs this
file and ``benchmark.measure.training_bench_report`` writes ``results/bench/training_bench.md``.
"""

from __future__ import annotations

import dataclasses
import itertools
import os
import time
from collections.abc import Callable, Iterator
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

import tasks
from benchmark.common.seeding import numpy_generator, torch_generator
from benchmark.core.config import DDPGConfig
from benchmark.core.ddpg import DDPGAgent, EnvDims
from benchmark.core.discriminator import DiscriminatorTrainer
from benchmark.core.evaluation import EvaluationConfig
from benchmark.core.replay import EpisodeArrays, EpisodeReplayBuffer, env_reward_function
from benchmark.core.training import configure_torch
from benchmark.methods import get_method
from benchmark.methods.rail import RAILConfig, RAILLearner, VariableRewardSchedule
from tasks.demonstrator import expert_policy, run_episode

TASK = "Push"
PRECISIONS = ("ieee", "bf16")
SEED = 0
DEMO_EPISODES = 10
"""Scripted expert demos given to RAIL (and stored in the update cases' demo replay)."""
AGENT_EPISODES = 40
"""Random-action episodes in the update cases' agent replay."""
UPDATE_ROUNDS = 2
"""Rounds (cycles' worth of updates) per update case and repetition, after one warm-up."""
UPDATE_REPETITIONS = 3
TRAINING_ENV_STEPS = int(os.environ.get("RAILBENCH_BENCH_TRAINING_STEPS", "1000"))
"""Env steps of each whole-training case (default 10 cycles, 400 updates: 12 runs of it keep
``nox -s bench`` within minutes on a 2-core machine; set the variable for longer runs)."""
TRAINING_REPETITIONS = int(os.environ.get("RAILBENCH_BENCH_TRAINING_REPETITIONS", "2"))
NO_EVALUATION = EvaluationConfig(every_env_steps=10**9, episodes=1, at_start=False)
"""Only the final evaluation a run always makes (one test episode)."""

REFERENCE = DDPGConfig()
RAIL_REFERENCE = RAILConfig()
UPDATE_CASES: dict[str, int] = {
    "ddpg-her": REFERENCE.updates_per_cycle,
    "rail-critic": RAIL_REFERENCE.updates_per_cycle,
    "rail-discriminator": RAIL_REFERENCE.discriminator_updates_per_cycle,
    "sb3": REFERENCE.updates_per_cycle,
}
"""Update case -> updates per round (one cycle's worth)."""
TRAINING_CASES = ("ddpg-her", "rail", "sb3")


def _sb3():
    """stable_baselines3, or skip (not installed, or not importable with these versions)."""
    return pytest.importorskip("stable_baselines3", exc_type=ImportError)


def sb3_ddpg_her(env: gym.Env, learning_starts: int, seed: int = SEED):
    """SB3 DDPG + HerReplayBuffer with our reference settings (docs/design.md section 4): 3 x 256
    ReLU actor and critic, Adam 1e-3, batch 256, buffer 1e6, gamma 0.98, tau 0.05, Gaussian
    noise 0.2, 'future' goals with k = 4, 40 gradient steps after every 100 env steps (two
    50-step episodes). Differences that remain: SB3's networks also see the achieved goal
    (31 inputs instead of 28), it polyak-averages after every gradient step rather than
    once per cycle, and it takes no random exploratory actions."""
    sb3 = _sb3()
    from stable_baselines3.common.noise import NormalActionNoise

    n_actions = int(env.action_space.shape[0])
    steps_per_cycle = REFERENCE.episodes_per_cycle * int(env.spec.max_episode_steps)
    return sb3.DDPG(
        "MultiInputPolicy", env, learning_rate=REFERENCE.actor_lr,
        buffer_size=REFERENCE.buffer_transitions, learning_starts=learning_starts,
        batch_size=REFERENCE.batch_size, tau=1.0 - REFERENCE.polyak, gamma=REFERENCE.gamma,
        train_freq=(steps_per_cycle, "step"), gradient_steps=REFERENCE.updates_per_cycle,
        action_noise=NormalActionNoise(np.zeros(n_actions),
                                       REFERENCE.noise_std * np.ones(n_actions)),
        replay_buffer_class=sb3.HerReplayBuffer,
        replay_buffer_kwargs={"n_sampled_goal": REFERENCE.replay_k,
                              "goal_selection_strategy": "future"},
        policy_kwargs={"net_arch": list(REFERENCE.hidden_sizes)},
        seed=seed, device="cpu", verbose=0,
    )


def set_torch(precision: str) -> None:
    """What ``configure_torch`` does for our runs, for SB3 too: one thread, the precision."""
    configure_torch(dataclasses.replace(REFERENCE, matmul_precision=precision))


# ----- fixtures ------------------------------------------------------------------------------
@pytest.fixture(scope="session")
def torch_warm() -> None:
    """Pay torch's one-off lazy imports (the first optimiser imports torch._dynamo, ~2 s)
    before anything is timed."""
    torch.optim.Adam([torch.nn.Parameter(torch.zeros(1))], lr=1e-3)


@pytest.fixture(scope="session")
def push_episodes() -> dict[str, EpisodeArrays]:
    """Scripted expert demos and random-action episodes of Push (seeded)."""
    env = tasks.make(TASK)
    expert = expert_policy(TASK)
    demos = [run_episode(env, expert, seed=10_000 + i) for i in range(DEMO_EPISODES)]
    rng = np.random.default_rng(SEED)
    size = env.action_space.shape

    def random_policy(_obs):
        return rng.uniform(-1.0, 1.0, size).astype(np.float32)

    agent = [run_episode(env, random_policy, seed=20_000 + i) for i in range(AGENT_EPISODES)]
    env.close()
    return {"demos": EpisodeArrays.from_episodes(demos),
            "agent": EpisodeArrays.from_episodes(agent), "demo_dicts": demos}


@dataclasses.dataclass
class UpdateState:
    """What the update cases run on."""

    rounds: dict[str, Callable[[], None]]
    """Update case -> one round."""


@pytest.fixture(scope="session")
def update_state(torch_warm, push_episodes) -> UpdateState:
    """Our agents and RAIL learner on Push-shaped replays; SB3's model with a filled replay."""
    env = tasks.make(TASK)
    dims = EnvDims.from_env(env)
    reward_function = env_reward_function(env)
    horizon = int(env.spec.max_episode_steps)

    def buffer(episodes: EpisodeArrays, is_demo: bool) -> EpisodeReplayBuffer:
        replay = EpisodeReplayBuffer(REFERENCE.buffer_transitions // horizon, horizon,
                                     dims.obs_size, dims.goal_size, dims.action_size,
                                     reward_function, REFERENCE.relabel_probability)
        replay.store(episodes, is_demo=is_demo, permanent=is_demo)
        return replay

    rng = numpy_generator(SEED, "replay")
    agent_buffer = buffer(push_episodes["agent"], is_demo=False)
    demo_buffer = buffer(push_episodes["demos"], is_demo=True)

    ddpg = DDPGAgent(dims, REFERENCE, torch_generator(SEED, "network_init"))
    ddpg.update_normalizers(agent_buffer.sample(1000, rng))

    rail_agent = DDPGAgent(dims, RAIL_REFERENCE, torch_generator(SEED, "network_init"))
    rail_agent.update_normalizers(agent_buffer.sample(1000, rng))
    trainer = DiscriminatorTrainer(dims.obs_size + dims.goal_size + dims.action_size,
                                   RAIL_REFERENCE.discriminator,
                                   torch_generator(SEED, "method"))
    learner = RAILLearner(rail_agent, trainer, VariableRewardSchedule(RAIL_REFERENCE),
                          agent_buffer, demo_buffer, RAIL_REFERENCE, rng)

    def ddpg_round() -> None:
        for _ in range(REFERENCE.updates_per_cycle):
            ddpg.train_step(agent_buffer.sample(REFERENCE.batch_size, rng))
        ddpg.update_targets()

    def rail_critic_round() -> None:
        for _ in range(RAIL_REFERENCE.updates_per_cycle):
            learner.critic_step()
        rail_agent.update_targets()

    def rail_discriminator_round() -> None:
        for _ in range(RAIL_REFERENCE.discriminator_updates_per_cycle):
            learner.discriminator_step()

    rounds = {"ddpg-her": ddpg_round, "rail-critic": rail_critic_round,
              "rail-discriminator": rail_discriminator_round}
    try:
        _sb3()
    except pytest.skip.Exception:
        pass
    else:
        set_torch("ieee")
        sb3_env = gym.make(tasks.gym_id(TASK))
        model = sb3_ddpg_her(sb3_env, learning_starts=10**9)  # collect only
        model.learn(AGENT_EPISODES * horizon)

        def sb3_round() -> None:
            model.train(gradient_steps=REFERENCE.updates_per_cycle,
                        batch_size=REFERENCE.batch_size)

        rounds["sb3"] = sb3_round
    env.close()
    return UpdateState(rounds)


# ----- update cases --------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("repetition", "case", "precision"),
    [(rep, case, precision) for rep in range(UPDATE_REPETITIONS) for case in UPDATE_CASES
     for precision in PRECISIONS],
    ids=[f"{case}-{precision}-rep{rep}" for rep in range(UPDATE_REPETITIONS)
         for case in UPDATE_CASES for precision in PRECISIONS],
)
def test_update_rate(benchmark, update_state: UpdateState, repetition: int, case: str,
                     precision: str) -> None:
    """Seconds per cycle's worth of updates of one case at one precision."""
    if case == "sb3":
        _sb3()
    set_torch(precision)
    benchmark.group = f"update-{case}-{precision}"
    benchmark.extra_info.update({
        "kind": "update", "case": case, "precision": precision, "repetition": repetition,
        "updates_per_round": UPDATE_CASES[case], "task": TASK,
        "updates_per_cycle": RAIL_REFERENCE.updates_per_cycle,
        "discriminator_updates_per_cycle": RAIL_REFERENCE.discriminator_updates_per_cycle,
    })
    benchmark.pedantic(update_state.rounds[case], rounds=UPDATE_ROUNDS, iterations=1,
                       warmup_rounds=1)


# ----- whole-training cases ------------------------------------------------------------------
def _env_pool(count: int) -> Callable[[], gym.Env]:
    """An env factory handing out envs made now (so construction is not timed)."""
    pool: Iterator[gym.Env] = iter([tasks.make(TASK) for _ in range(count)])
    return lambda: next(pool)


def _training_round(case: str, precision: str, demos: list[dict[str, Any]],
                    facts: dict[str, float]) -> tuple[Callable[..., None], Callable[[], Any]]:
    """(target, setup) of one whole training run; the target fills ``facts``."""
    if case == "sb3":
        def setup():
            set_torch(precision)
            env = gym.make(tasks.gym_id(TASK))
            start = time.perf_counter()
            # learning_starts = one episode: it then trains after every 100 steps, as ours
            # (SB3 trains once num_timesteps > learning_starts at the end of a rollout).
            model = sb3_ddpg_her(env, learning_starts=int(env.spec.max_episode_steps))
            facts["construction_s"] = time.perf_counter() - start
            return (model,), {}

        def target(model) -> None:
            cpu = time.process_time()
            model.learn(TRAINING_ENV_STEPS)
            facts.update(cpu_s=time.process_time() - cpu, env_steps=model.num_timesteps,
                         updates=model._n_updates)
            model.get_env().close()

        return target, setup

    method = get_method(case)
    config = dataclasses.replace(method.config_type(), matmul_precision=precision)

    def setup():
        return (_env_pool(config.episodes_per_cycle + 1),), {}

    def target(env_factory: Callable[[], gym.Env]) -> None:
        cpu = time.process_time()
        records = method.train(env_factory, demos if method.uses_demos else None,
                               TRAINING_ENV_STEPS, SEED, config, evaluation=NO_EVALUATION)
        facts.update(cpu_s=time.process_time() - cpu, env_steps=records[-1].env_steps,
                     updates=records[-1].diagnostics["updates"])

    return target, setup


@pytest.mark.parametrize(
    ("repetition", "case", "precision"),
    [(rep, case, precision) for rep in range(TRAINING_REPETITIONS) for case in TRAINING_CASES
     for precision in PRECISIONS],
    ids=[f"train-{case}-{precision}-rep{rep}" for rep in range(TRAINING_REPETITIONS)
         for case in TRAINING_CASES for precision in PRECISIONS],
)
def test_training_rate(benchmark, torch_warm, push_episodes, repetition: int, case: str,
                       precision: str) -> None:
    """Wall time of one whole short training run on Push."""
    if case == "sb3":
        _sb3()
    facts: dict[str, float] = {}
    target, setup = _training_round(case, precision, push_episodes["demo_dicts"], facts)
    benchmark.group = f"training-{case}-{precision}"
    benchmark.pedantic(target, setup=setup, rounds=1, iterations=1, warmup_rounds=0)
    assert facts["env_steps"] == TRAINING_ENV_STEPS
    benchmark.extra_info.update({
        "kind": "training", "case": case, "precision": precision, "repetition": repetition,
        "task": TASK, "budget_env_steps": TRAINING_ENV_STEPS, **facts,
    })


# ----- profile: where a cycle's time goes, against the CPU's matmul limit --------------------
PROFILE_CASES = ("ddpg-her", "rail")
PROFILE_ENV_STEPS = int(os.environ.get("RAILBENCH_BENCH_PROFILE_STEPS", "1000"))


@pytest.mark.parametrize(("case", "precision"),
                         [(case, precision) for case in PROFILE_CASES for precision in PRECISIONS],
                         ids=[f"profile-{case}-{precision}" for case in PROFILE_CASES
                              for precision in PRECISIONS])
def test_training_profile(benchmark, torch_warm, push_episodes, case: str,
                          precision: str) -> None:
    """Phase times of a short whole training run (``benchmark.measure.profile``) and its matrix
    products timed alone at the same shapes and precision."""
    from benchmark.measure.profile import gemm_peak_seconds, profile_summary, profile_training

    method = get_method(case)
    config = dataclasses.replace(method.config_type(), matmul_precision=precision)
    cycles = PROFILE_ENV_STEPS // (config.episodes_per_cycle * 50)
    demos = push_episodes["demo_dicts"] if method.uses_demos else None
    result: dict[str, Any] = {}

    def target() -> None:
        def train() -> None:
            method.train(_env_pool(config.episodes_per_cycle + 1), demos, PROFILE_ENV_STEPS,
                         SEED, config, evaluation=NO_EVALUATION)

        profiled = profile_training(train, cycles)
        set_torch(precision)
        result.update(profile_summary(profiled, gemm_peak_seconds(profiled.gemm_counts)))

    benchmark.group = f"profile-{case}-{precision}"
    benchmark.pedantic(target, rounds=1, iterations=1, warmup_rounds=0)
    benchmark.extra_info.update({"kind": "profile", "case": case, "precision": precision,
                                 "task": TASK, "budget_env_steps": PROFILE_ENV_STEPS, **result})


# ----- levers measured on one MLP: K stacked seeds, torch.compile ----------------------------
LEVER_BATCH = 256
LEVER_SEEDS = 3


def _mlp_step(seeds: int, compiled: bool) -> Callable[[], None]:
    """Forward + backward of a 3 x 256 ReLU MLP on a 256-row batch (28 inputs, the actor's
    shape), for one network or ``seeds`` stacked ones (batched matmuls)."""
    generator = torch.Generator().manual_seed(SEED)
    sizes = [28, *REFERENCE.hidden_sizes, 4]
    stack = (seeds,) if seeds > 1 else ()
    weights = [torch.randn(*stack, a, b, generator=generator).mul_(a ** -0.5).requires_grad_()
               for a, b in itertools.pairwise(sizes)]
    x = torch.randn(*stack, LEVER_BATCH, sizes[0], generator=generator)

    def loss(x: torch.Tensor, weights: list[torch.Tensor]) -> torch.Tensor:
        for i, weight in enumerate(weights):
            x = x @ weight
            if i < len(weights) - 1:
                x = torch.relu(x)
        return x.square().mean()

    forward = torch.compile(loss) if compiled else loss

    def step() -> None:
        forward(x, weights).backward()

    return step


LEVER_CASES = {"mlp-1": (1, False), f"mlp-stacked-{LEVER_SEEDS}": (LEVER_SEEDS, False),
               "mlp-1-compiled": (1, True)}


@pytest.mark.parametrize(("lever", "precision"),
                         [(lever, precision) for lever in LEVER_CASES for precision in PRECISIONS],
                         ids=[f"lever-{lever}-{precision}" for lever in LEVER_CASES
                              for precision in PRECISIONS])
def test_lever(benchmark, torch_warm, lever: str, precision: str) -> None:
    """Seconds per forward + backward of one MLP (per seed for the stacked case)."""
    seeds, compiled = LEVER_CASES[lever]
    set_torch(precision)
    step = _mlp_step(seeds, compiled)
    start = time.perf_counter()
    step()  # compiles, where compiled
    first_s = time.perf_counter() - start
    benchmark.group = f"lever-{lever}-{precision}"
    benchmark.pedantic(step, rounds=30, iterations=5, warmup_rounds=3)
    benchmark.extra_info.update({"kind": "lever", "case": lever, "precision": precision,
                                 "seeds": seeds, "compiled": compiled, "first_call_s": first_s})

"""Degradations of the scripted demonstrator, the quality ladder file, and the statistics."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from benchmark.demos import quality
from benchmark.demos.quality import Degradation, degrade, episode_policy, wilson_interval
from tasks.demonstrator import (
    ScriptParams,
    expert_policy,
    pick_and_place_action,
    push_action,
    run_episode,
)

OBJECT_TASKS = ("Push", "PickAndPlace")


def _zeros(obs: dict) -> np.ndarray:
    return np.zeros(4, dtype=np.float32)


def _obs(grip: tuple[float, float, float], cube: tuple[float, float, float],
         goal: tuple[float, float, float], finger_opening: float = 0.1) -> dict[str, np.ndarray]:
    flat = np.zeros(25)
    flat[0:3], flat[3:6] = grip, cube
    flat[6:9] = np.subtract(cube, grip)
    flat[9] = flat[10] = finger_opening / 2
    return {"observation": flat, "achieved_goal": np.array(cube), "desired_goal": np.array(goal)}


# ---------------------------------------------------------------------------
# Each degradation changes what it should


@pytest.mark.parametrize("task", OBJECT_TASKS)
def test_zero_degradation_reproduces_the_expert_exactly(make_env, task: str) -> None:
    env = make_env(task)
    for seed in (0, 1):
        expert = run_episode(env, expert_policy(task), seed=seed)
        policy, flawed = episode_policy(task, Degradation(), np.random.default_rng(seed))
        degraded = run_episode(env, policy, seed=seed)
        assert not flawed
        for name, array in expert.items():
            np.testing.assert_array_equal(degraded[name], array, err_msg=name)


def test_zero_noise_and_random_prob_leave_actions_unchanged() -> None:
    rng = np.random.default_rng(0)
    inner = [np.array([0.3, -1.0, 0.999, -0.25], dtype=np.float32)]
    policy = degrade(lambda obs: inner[0], Degradation(flaw_prob=0.0), rng)
    for _ in range(20):
        action = policy({})
        assert action.dtype == np.float32
        np.testing.assert_array_equal(action, inner[0])


def test_gaussian_noise_has_the_documented_scale() -> None:
    policy = degrade(_zeros, Degradation(action_noise_std=0.1), np.random.default_rng(1))
    actions = np.stack([policy({}) for _ in range(4000)])
    assert abs(actions.mean()) < 0.005
    assert actions.std() == pytest.approx(0.1, rel=0.05)
    assert np.all(actions != 0)  # every step is perturbed, none replaced


def test_noise_is_clipped_to_the_action_box() -> None:
    constant = np.ones(4, dtype=np.float32)
    policy = degrade(lambda obs: constant, Degradation(action_noise_std=2.0),
                     np.random.default_rng(2))
    actions = np.stack([policy({}) for _ in range(500)])
    assert actions.min() >= -1 and actions.max() <= 1
    assert np.mean(actions == 1.0) > 0.4  # about half the noise pushes past the bound


def test_random_actions_replace_the_action_with_the_given_probability() -> None:
    policy = degrade(_zeros, Degradation(random_action_prob=0.3), np.random.default_rng(3))
    actions = np.stack([policy({}) for _ in range(4000)])
    replaced = np.any(actions != 0, axis=1)
    assert replaced.mean() == pytest.approx(0.3, abs=0.03)
    random_part = actions[replaced]
    assert random_part.min() >= -1 and random_part.max() <= 1
    assert random_part.mean() == pytest.approx(0.0, abs=0.05)
    assert random_part.std() == pytest.approx(1 / math.sqrt(3), rel=0.05)  # uniform on [-1, 1]


def test_random_draws_are_the_same_whatever_the_parameters() -> None:
    # The same per-step draws: with random_action_prob = 1 the action is the
    # uniform draw, whatever the noise (which is drawn but overridden).
    plain = degrade(_zeros, Degradation(random_action_prob=1.0), np.random.default_rng(4))
    noisy = degrade(_zeros, Degradation(random_action_prob=1.0, action_noise_std=0.5),
                    np.random.default_rng(4))
    for _ in range(50):
        np.testing.assert_array_equal(plain({}), noisy({}))


def test_the_flaw_is_drawn_once_per_episode_with_its_probability() -> None:
    degradation = Degradation(flaw_prob=0.4, grasp_height_m=0.04)
    flawed = [episode_policy("PickAndPlace", degradation, np.random.default_rng(seed))[1]
              for seed in range(1000)]
    assert np.mean(flawed) == pytest.approx(0.4, abs=0.05)
    never = Degradation(flaw_prob=0.0, grasp_height_m=0.04)
    always = Degradation(flaw_prob=1.0, grasp_height_m=0.04)
    rng = np.random.default_rng(5)
    assert not any(episode_policy("PickAndPlace", never, rng)[1] for _ in range(50))
    assert all(episode_policy("PickAndPlace", always, rng)[1] for _ in range(50))


def test_grasp_flaw_closes_the_fingers_above_the_cube() -> None:
    cube = (1.3, 0.75, 0.425)
    goal = (1.4, 0.8, 0.6)
    above = _obs((cube[0], cube[1], cube[2] + 0.04), cube, goal)
    expert = pick_and_place_action(above)
    flawed = pick_and_place_action(above, ScriptParams(grasp_height_m=0.04))
    assert expert[3] == 1.0 and expert[2] < 0  # still open, still descending
    assert flawed[3] == -1.0 and flawed[2] == pytest.approx(0.0)  # closes right there
    at_centre = _obs(cube, cube, goal)
    assert pick_and_place_action(at_centre)[3] == -1.0  # the expert closes at the centre


def test_push_flaw_moves_the_push_line_sideways() -> None:
    cube = (1.3, 0.75, 0.425)
    goal = (1.45, 0.75, 0.425)  # push along +x
    behind = _obs((cube[0] - 0.06, cube[1], cube[2] - 0.012), cube, goal)
    expert = push_action(behind)
    flawed = push_action(behind, ScriptParams(push_lateral_offset_m=0.04))
    assert expert[0] > 0 and expert[1] == pytest.approx(0.0)  # pushes straight on
    assert flawed[0] == 0 and flawed[2] > 0  # not on its line: rises clear of the cube
    high = _obs((cube[0] - 0.06, cube[1], cube[2] + 0.05), cube, goal)
    # then travels 4 cm to the side (+y is left of +x) to start its push there
    assert push_action(high, ScriptParams(push_lateral_offset_m=0.04))[1] == pytest.approx(0.4)
    assert push_action(high)[1] == pytest.approx(0.0)


@pytest.mark.parametrize(("task", "flaw"), [("PickAndPlace", {"grasp_height_m": 0.04}),
                                            ("Push", {"push_lateral_offset_m": 0.04})])
def test_flawed_episodes_mostly_fail(make_env, task: str, flaw: dict[str, float]) -> None:
    env = make_env(task)
    degradation = Degradation(flaw_prob=1.0, **flaw)
    expert_successes = flawed_successes = 0
    for seed in range(8):
        expert_successes += run_episode(env, expert_policy(task), seed=seed)["success"]
        policy, flawed = episode_policy(task, degradation, np.random.default_rng(seed))
        assert flawed
        flawed_successes += run_episode(env, policy, seed=seed)["success"]
    assert expert_successes == 8
    assert flawed_successes <= 3


def test_noise_lowers_success(make_env) -> None:
    env = make_env("PickAndPlace")
    noisy = Degradation(action_noise_std=0.5)
    successes = sum(run_episode(env, episode_policy("PickAndPlace", noisy,
                                                    np.random.default_rng(seed))[0],
                                seed=seed)["success"] for seed in range(8))
    assert successes <= 4


# ---------------------------------------------------------------------------
# Degradation validation


@pytest.mark.parametrize(("field", "value", "message"), [
    ("action_noise_std", -0.1, "action_noise_std must be finite and >= 0"),
    ("action_noise_std", math.nan, "action_noise_std must be finite"),
    ("random_action_prob", 1.5, "random_action_prob must be a probability"),
    ("flaw_prob", 2, "flaw_prob must be a probability"),
    ("grasp_height_m", "high", "grasp_height_m must be a number"),
    ("flaw_prob", True, "flaw_prob must be a number"),
])
def test_bad_degradation_values_name_the_field(field: str, value: object, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        Degradation(**{field: value})


def test_flaws_must_fit_the_task() -> None:
    with pytest.raises(ValueError, match="grasp_height_m is a flaw of PickAndPlace, not of Push"):
        Degradation(flaw_prob=0.5, grasp_height_m=0.04).check_task("Push")
    with pytest.raises(ValueError, match="the flaw is empty: needs push_lateral_offset_m > 0"):
        Degradation(flaw_prob=0.5).check_task("Push")
    with pytest.raises(ValueError, match="unknown task"):
        Degradation().check_task("Pusj")
    Degradation(action_noise_std=0.2).check_task("Reach")  # noise alone fits every task


def test_from_dict_rejects_unknown_fields() -> None:
    with pytest.raises(ValueError, match="unknown degradation field 'noise'"):
        Degradation.from_dict({"noise": 0.1})
    degradation = Degradation(action_noise_std=0.1, flaw_prob=0.2, push_lateral_offset_m=0.04)
    assert Degradation.from_dict(degradation.to_dict()) == degradation


# ---------------------------------------------------------------------------
# The ladder as data


def test_the_levels_file_defines_the_calibrated_ladder() -> None:
    levels = quality.load_levels()
    assert set(levels) == set(OBJECT_TASKS)
    for task, by_level in levels.items():
        assert tuple(by_level) == quality.LEVELS
        assert by_level["expert"].degradation.is_expert
        targets = [by_level[name].target_success_rate for name in quality.LEVELS]
        assert targets == [1.0, 0.75, 0.5, 0.25]
        for field in ("action_noise_std", "random_action_prob", "flaw_prob"):
            values = [getattr(by_level[name].degradation, field) for name in quality.LEVELS]
            assert values == sorted(values), (task, field)  # degradation grows down the ladder
        for name in quality.LEVELS[1:]:
            assert getattr(by_level[name].degradation, quality.flaw_field(task)) > 0


def _write_levels(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "levels.toml"
    path.write_text(text)
    return path


def _ladder(task: str = "Push", **poor: object) -> str:
    lines = ["schema_version = 1"]
    for name, target in zip(quality.LEVELS, (1.0, 0.75, 0.5, 0.25), strict=True):
        lines += [f"[{task}.{name}]", f"target_success_rate = {target}",
                  f'description = "{name}"']
        if name == "poor":
            lines += [f"{key} = {value!r}".replace("'", '"') for key, value in poor.items()]
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize(("text", "message"), [
    (_ladder(noise=0.1), r"\[Push.poor\] unknown degradation field 'noise'"),
    (_ladder(action_noise_std=-1.0), r"\[Push.poor\] action_noise_std must be finite and >= 0"),
    (_ladder(action_noise_std="big"), r"\[Push.poor\] action_noise_std must be a number"),
    (_ladder(flaw_prob=0.5, grasp_height_m=0.04), r"\[Push.poor\] grasp_height_m is a flaw of"),
    (_ladder().replace("target_success_rate = 0.25", "target_success_rate = 2.0"),
     r"\[Push.poor\] target_success_rate must be a number"),
    (_ladder().replace("[Push.poor]", "[Push.awful]"), r"unknown level \[Push.awful\]"),
    (_ladder().replace("[Push.medium]", "[Push.poor2]"), r"unknown level \[Push.poor2\]"),
    (_ladder(task="Pusj"), r"unknown task \[Pusj\]"),
    (_ladder().replace("schema_version = 1", "schema_version = 7"), "schema_version must be 1"),
    (_ladder().replace('description = "poor"', ""), r"\[Push.poor\] description must be"),
    (_ladder() + "[Push.expert.extra]\n", r"\[Push.expert\] unknown degradation field 'extra'"),
    ("schema_version = 1\n[Push\n", "not valid TOML"),
    ("schema_version = 1\n", "defines no task"),
])
def test_bad_levels_files_name_the_file_and_the_field(tmp_path: Path, text: str,
                                                      message: str) -> None:
    path = _write_levels(tmp_path, text)
    with pytest.raises(ValueError, match=message) as error:
        quality.load_levels(path)
    assert str(path) in str(error.value)


def test_a_level_left_out_is_an_error(tmp_path: Path) -> None:
    text = _ladder().split("[Push.poor]")[0]
    path = _write_levels(tmp_path, text)
    with pytest.raises(ValueError, match=r"\[Push\] is missing level 'poor'"):
        quality.load_levels(path)


def test_a_degraded_expert_is_an_error(tmp_path: Path) -> None:
    text = _ladder().replace('description = "expert"',
                             'description = "expert"\naction_noise_std = 0.1')
    with pytest.raises(ValueError, match="the expert level must not be degraded"):
        quality.load_levels(_write_levels(tmp_path, text))


def test_get_level_errors(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown level 'awful'; known levels: expert, good"):
        quality.get_level("Push", "awful")
    with pytest.raises(ValueError, match="no quality levels for task 'Reach'"):
        quality.get_level("Reach", "good")
    with pytest.raises(FileNotFoundError, match="levels file not found"):
        quality.get_level("Push", "good", tmp_path / "missing.toml")
    level = quality.get_level("Push", "poor", _write_levels(tmp_path, _ladder(
        action_noise_std=0.3)))
    assert dataclasses.asdict(level.degradation)["action_noise_std"] == 0.3


# ---------------------------------------------------------------------------
# Statistics


def test_wilson_interval_matches_a_hand_computed_case() -> None:
    # 8 of 10 at 95%: z = 1.959964, z^2 = 3.841459, p = 0.8;
    # centre = (p + z^2/20) / (1 + z^2/10) = 0.992073 / 1.384146 = 0.716740,
    # half = z sqrt(p(1-p)/10 + z^2/400) / (1 + z^2/10) = 1.959964 * 0.160011 / 1.384146
    #      = 0.226578; so (0.490162, 0.943318) (published: 0.4902, 0.9433).
    low, high = wilson_interval(8, 10)
    assert low == pytest.approx(0.490162, abs=2e-6)
    assert high == pytest.approx(0.943318, abs=2e-6)


def test_wilson_interval_edges() -> None:
    z2 = 1.959964 ** 2
    assert wilson_interval(0, 10) == pytest.approx((0.0, z2 / (10 + z2)), abs=1e-6)
    assert wilson_interval(10, 10) == pytest.approx((10 / (10 + z2), 1.0), abs=1e-6)
    narrow, wide = wilson_interval(50, 100, 0.5), wilson_interval(50, 100, 0.99)
    assert wide[0] < narrow[0] < 0.5 < narrow[1] < wide[1]
    for bad in ((1, 0), (-1, 10), (11, 10)):
        with pytest.raises(ValueError):
            wilson_interval(*bad)


def test_measure_quality_on_a_hand_made_case() -> None:
    step_success = np.array([[False, True, True], [False, False, False], [True, False, True]])
    rewards = np.where(step_success, 0.0, -1.0).astype(np.float32)
    summary = quality.measure_quality(step_success[:, -1], rewards, step_success,
                                      np.array([0.01, 0.2, 0.03]), np.array([False, True, False]))
    assert summary.episodes == 3 and summary.successes == 2
    assert summary.success_rate == pytest.approx(2 / 3)
    assert summary.success_ci95 == wilson_interval(2, 3)
    assert summary.mean_return == pytest.approx(-5 / 3)
    assert summary.mean_final_distance_m == pytest.approx(0.08)
    assert summary.episodes_ever_successful == 2
    assert summary.mean_steps_to_first_success == pytest.approx(1.5)  # steps 2 and 1
    assert summary.flawed_episodes == 1
    never = quality.measure_quality([False], rewards[1:2], step_success[1:2], np.array([0.2]))
    assert never.mean_steps_to_first_success is None

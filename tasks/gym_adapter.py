"""The Gymnasium goal-env adapter over a composer task.

It follows the goal-env convention that HER implementations expect
(Gymnasium-Robotics' ``GoalEnv``): a Dict observation {observation,
achieved_goal, desired_goal}, ``info["is_success"]`` and a vectorised
``compute_reward``. The composer task supplies the logic; this adapter steps
the physics itself with one ``mj_step(nstep=n_substeps)`` call, because
composer's per-substep Python loop costs more than the physics here.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np
from dm_control import composer

from tasks import registry as task_registry
from tasks.task import FetchLikeTask, sparse_reward, validate_action

RENDER_SIZE = (480, 480)
"""Height and width of rendered frames (pixels)."""


def _distance(achieved_goal: np.ndarray, desired_goal: np.ndarray) -> float:
    """Euclidean distance of two 3-vectors, on Python floats.

    Bit-identical to ``tasks.task.goal_distance`` (numpy's row-wise norm sums the
    three squares in this order), so a step's reward always agrees with
    ``compute_reward`` on the same goals, and several times cheaper for one pair.
    """
    ax, ay, az = achieved_goal.tolist()
    bx, by, bz = desired_goal.tolist()
    dx, dy, dz = ax - bx, ay - by, az - bz
    return math.sqrt(dx * dx + dy * dy + dz * dz)


class GoalEnv(gym.Env[dict[str, np.ndarray], np.ndarray]):
    """A Fetch-like multi-goal task as a Gymnasium environment (no time limit here:
    ``gymnasium.make`` adds the 50-step truncation)."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(self, task: str = "Push", render_mode: str | None = None,
                 camera: str = "overview") -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array'; got {render_mode!r}")
        self.spec_facts = task_registry.get_spec(task)
        self.task = FetchLikeTask(self.spec_facts)
        # Compile once; composer's Environment would also recompile on every
        # reset unless told not to.
        self.composer_env = composer.Environment(
            self.task, recompile_mjcf_every_episode=False, strip_singleton_obs_buffer_dim=True,
        )
        self.physics = self.composer_env.physics
        self.task.after_compile(self.physics, None)
        self._model = self.physics.model.ptr
        self._data = self.physics.data.ptr
        self._n_substeps = self.spec_facts.n_substeps
        self._threshold = self.spec_facts.distance_threshold_m
        self.render_mode = render_mode
        self._camera = camera
        self._renderer: mujoco.Renderer | None = None
        goal_space = gym.spaces.Box(-np.inf, np.inf, shape=(3,), dtype=np.float64)
        self.observation_space = gym.spaces.Dict({
            "observation": gym.spaces.Box(
                -np.inf, np.inf, shape=(self.spec_facts.observation_size,), dtype=np.float64
            ),
            "achieved_goal": goal_space,
            "desired_goal": goal_space,
        })
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray,
                       info: Any = None) -> np.ndarray:
        """Sparse reward, vectorised over leading batch dimensions."""
        return sparse_reward(achieved_goal, desired_goal, self._threshold)

    def _get_obs(self) -> dict[str, np.ndarray]:
        return {
            "observation": self.task.flat_observation(),
            "achieved_goal": self.task.achieved_goal(),
            "desired_goal": self.task.goal,
        }

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[dict[str, np.ndarray], dict]:
        super().reset(seed=seed)
        mujoco.mj_resetData(self._model, self._data)
        self.task.initialize_episode(self.physics, self.np_random)
        mujoco.mj_forward(self._model, self._data)
        obs = self._get_obs()
        success = _distance(obs["achieved_goal"], obs["desired_goal"]) < self._threshold
        return obs, {"is_success": success}

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict]:
        self.task.apply_action(validate_action(action))
        mujoco.mj_step(self._model, self._data, nstep=self._n_substeps)
        obs = self._get_obs()
        success = _distance(obs["achieved_goal"], obs["desired_goal"]) < self._threshold
        reward = 0.0 if success else -1.0
        return obs, reward, False, False, {"is_success": success}

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            return None
        if self._renderer is None:
            try:
                self._renderer = mujoco.Renderer(self._model, *RENDER_SIZE)
            except Exception as error:  # GL back-ends raise many types
                raise RuntimeError(
                    "rendering needs an OpenGL back-end: set MUJOCO_GL=egl (with Debian's "
                    f"libegl1 and libgl1 installed) or MUJOCO_GL=osmesa; got: {error}"
                ) from error
        self._renderer.update_scene(self._data, camera=self._camera)
        return self._renderer.render().copy()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

"""A run's deterministic test policy as a file, so a policy can be re-evaluated, watched or
tried on another task after its run has ended.

A policy file holds what the test policy acts with and nothing else: the network's weights
and the input statistics (the observation and goal normalisers), plus the observation
layout it was trained on. It is written by ``torch.save`` of plain tensors, numbers and
strings, so :func:`load_policy` reads it with ``torch.load(weights_only=True)`` (no code is
unpickled). Three kinds cover the registered methods, each acting with the very operations
its method's evaluation used, so a reloaded policy plays the recorded test episodes
action for action:

- ``tanh-actor/numpy``: the DDPG actor (rail, its ablations, ddpg-her, ddpg-her-bc), acting
  through :class:`~benchmark.core.networks.NumpyActor` as in training;
- ``tanh-actor/torch``: BC's actor, acting through the torch module;
- ``gaussian-mean/torch``: GAIL's Gaussian policy, acting with its mean, clipped to the
  action bound.

A method's test policy joins by being an :class:`ExportablePolicy` (a callable with an
``export()``); the run recorder saves it at the steps the study asks for.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch

from benchmark.common.fileio import atomic_write_bytes
from benchmark.core.networks import MLP, Actor
from benchmark.core.normalizer import ObsGoalNormalizer, RunningNormalizer

POLICY_FORMAT = "railbench-policy"
POLICY_VERSION = 1
TANH_NUMPY, TANH_TORCH, GAUSSIAN_MEAN = "tanh-actor/numpy", "tanh-actor/torch", \
    "gaussian-mean/torch"
KINDS = (TANH_NUMPY, TANH_TORCH, GAUSSIAN_MEAN)


class PolicyFileError(ValueError):
    """A policy file that is not one, or that cannot act where it is asked to."""


@dataclasses.dataclass(frozen=True)
class ObsLayout:
    """The sizes a policy reads and writes: a policy acts only where they are the same."""

    observation: int
    desired_goal: int
    action: int
    max_action: float

    @classmethod
    def from_env(cls, env: Any) -> ObsLayout:
        space = env.observation_space
        return cls(int(space["observation"].shape[0]), int(space["desired_goal"].shape[0]),
                   int(env.action_space.shape[0]), float(np.max(env.action_space.high)))

    def describe(self) -> str:
        return (f"observation {self.observation}, desired_goal {self.desired_goal}, "
                f"action {self.action} (bound {self.max_action:g})")


@runtime_checkable
class ExportablePolicy(Protocol):
    """A deterministic test policy that can write itself down (:func:`policy_payload`)."""

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray: ...

    def export(self) -> dict[str, Any]: ...


def _normalizer_state(obs: RunningNormalizer, goal: RunningNormalizer,
                      obs_clip: float) -> dict[str, Any]:
    def one(normalizer: RunningNormalizer) -> dict[str, Any]:
        return {"sum": torch.from_numpy(normalizer.sum.copy()),
                "sum_sq": torch.from_numpy(normalizer.sum_sq.copy()),
                "count": int(normalizer.count)}

    return {"obs": one(obs), "goal": one(goal), "eps": float(obs.eps), "clip": float(obs.clip),
            "obs_clip": float(obs_clip)}


def policy_payload(kind: str, network: torch.nn.Module, hidden_sizes: tuple[int, ...],
                   dims: Any, obs: RunningNormalizer, goal: RunningNormalizer,
                   obs_clip: float) -> dict[str, Any]:
    """What an :class:`ExportablePolicy` exports: the kind, the network's weights (copied),
    its hidden widths, the layout of ``dims`` (an :class:`~benchmark.core.ddpg.EnvDims`)
    and the normalisers' statistics."""
    layout = ObsLayout(dims.obs_size, dims.goal_size, dims.action_size, dims.max_action)
    if kind not in KINDS:
        raise ValueError(f"unknown policy kind {kind!r}; known: {list(KINDS)}")
    return {"kind": kind, "hidden_sizes": [int(w) for w in hidden_sizes],
            "layout": dataclasses.asdict(layout),
            "network": {k: v.detach().clone() for k, v in network.state_dict().items()},
            "normalizer": _normalizer_state(obs, goal, obs_clip)}


class LoadedPolicy:
    """A policy read from a file: acts as its method's test policy did (see module doc)."""

    def __init__(self, payload: Mapping[str, Any], source: str = "<policy>") -> None:
        self.payload = dict(payload)
        self.source = source
        self.kind: str = payload["kind"]
        self.layout = ObsLayout(**payload["layout"])
        self.task: str = payload.get("task", "")
        self.method: str = payload.get("method", "")
        self.env_steps: int = int(payload.get("env_steps", 0))
        stats = payload["normalizer"]
        self.normalizer = ObsGoalNormalizer(self.layout.observation, self.layout.desired_goal,
                                            stats["eps"], stats["clip"], stats["obs_clip"])
        self.normalizer.load_state_dict({
            part: {"sum": stats[part]["sum"].numpy(), "sum_sq": stats[part]["sum_sq"].numpy(),
                   "count": stats[part]["count"]} for part in ("obs", "goal")})
        inputs = self.layout.observation + self.layout.desired_goal
        hidden = tuple(payload["hidden_sizes"])
        try:
            if self.kind in (TANH_NUMPY, TANH_TORCH):
                self.network: torch.nn.Module = Actor(inputs, self.layout.action, hidden,
                                                      self.layout.max_action)
            elif self.kind == GAUSSIAN_MEAN:
                self.network = MLP(inputs, hidden, self.layout.action)
            else:
                raise PolicyFileError(f"{source}: unknown policy kind {self.kind!r}; "
                                      f"known: {list(KINDS)}")
            self.network.load_state_dict(payload["network"])
        except (RuntimeError, KeyError) as error:
            raise PolicyFileError(f"{source}: the weights do not fit a {self.kind} network "
                                  f"of {self.layout.describe()}, hidden {list(hidden)}: "
                                  f"{error}") from error
        self.network.eval()
        self._numpy = self.network.numpy_snapshot() if self.kind == TANH_NUMPY else None

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        x = self.normalizer(obs["observation"][None], obs["desired_goal"][None])
        if self._numpy is not None:
            return self._numpy(x)[0].astype(np.float32)
        with torch.no_grad():
            out = self.network(torch.from_numpy(x))[0].numpy()
        if self.kind == GAUSSIAN_MEAN:
            bound = self.layout.max_action
            out = np.clip(out, -bound, bound)
        return out.astype(np.float32)

    def check_env(self, env: Any, task: str) -> None:
        """Raise :class:`PolicyFileError` unless ``env`` (of ``task``) has this layout."""
        layout = ObsLayout.from_env(env)
        if layout != self.layout:
            raise PolicyFileError(
                f"{self.source}: a policy of {self.task or 'an unnamed task'} "
                f"({self.layout.describe()}) cannot act in {task} ({layout.describe()})")


def save_policy(path: Path | str, payload: Mapping[str, Any], **identity: Any) -> str:
    """Write ``payload`` (from ``export()``) and ``identity`` (task, method, run id, env
    steps...) to ``path`` atomically; returns the file's sha256."""
    import io

    buffer = io.BytesIO()
    torch.save({"format": POLICY_FORMAT, "version": POLICY_VERSION, **identity, **payload},
               buffer)
    data = buffer.getvalue()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, data)
    return hashlib.sha256(data).hexdigest()


def file_sha256(path: Path | str) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def load_policy(path: Path | str, *, task: str | None = None, sha256: str | None = None,
                env: Any = None, env_task: str | None = None) -> LoadedPolicy:
    """Read a policy file (``weights_only=True``). ``task``: refuse a policy of another
    task; ``sha256``: refuse a file whose checksum differs (the run record's);
    ``env`` (of ``env_task``): refuse a policy whose observation layout differs. Each
    refusal is a :class:`PolicyFileError` naming both sides."""
    path = Path(path)
    if not path.is_file():
        raise PolicyFileError(f"{path}: no such policy file")
    if sha256 is not None and file_sha256(path) != sha256:
        raise PolicyFileError(f"{path}: sha256 {file_sha256(path)} differs from the run "
                              f"record's {sha256}: the file was changed or truncated")
    try:
        payload = torch.load(path, weights_only=True, map_location="cpu")
    except Exception as error:
        raise PolicyFileError(f"{path}: not a policy file torch can read with "
                              f"weights_only=True ({type(error).__name__}: {error})") from error
    if not isinstance(payload, dict) or payload.get("format") != POLICY_FORMAT:
        raise PolicyFileError(f"{path}: not a {POLICY_FORMAT} file")
    if payload.get("version") != POLICY_VERSION:
        raise PolicyFileError(f"{path}: policy format version {payload.get('version')!r}; "
                              f"this code reads {POLICY_VERSION}")
    if task is not None and payload.get("task") != task:
        raise PolicyFileError(f"{path}: a policy of task {payload.get('task')!r}, not of "
                              f"{task!r}")
    policy = LoadedPolicy(payload, str(path))
    if env is not None:
        policy.check_env(env, env_task or "the given env")
    return policy


__all__ = ["ExportablePolicy", "LoadedPolicy", "ObsLayout", "PolicyFileError", "file_sha256",
           "load_policy", "policy_payload", "save_policy"]

"""Typed configuration of the shared off-policy core.

Every field carries its meaning and unit in its docstring. The defaults are the
reference defaults of docs/design.md section 4 (OpenAI baselines HER, one worker).
Methods extend :class:`DDPGConfig` with their own fields (a frozen dataclass
each), and :func:`config_from_mapping` builds any of them from a TOML table,
with an error naming the offending field.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Mapping
from typing import Any, Literal, TypeVar

ConfigT = TypeVar("ConfigT")


def require(condition: bool, field: str, message: str) -> None:
    """Raise ``ValueError("config field <field>: <message>")`` unless ``condition``."""
    if not condition:
        raise ValueError(f"config field {field!r}: {message}")


@dataclasses.dataclass(frozen=True)
class DDPGConfig:
    """DDPG + HER hyper-parameters (baselines HER defaults, one worker)."""

    hidden_sizes: tuple[int, ...] = (256, 256, 256)
    """Widths of the hidden ReLU layers of actor and critic (units)."""
    actor_lr: float = 1e-3
    """Adam learning rate of the actor (per update)."""
    critic_lr: float = 1e-3
    """Adam learning rate of the critic (per update)."""
    batch_size: int = 256
    """Transitions sampled from the agent's replay per update."""
    buffer_transitions: int = 1_000_000
    """Replay capacity (transitions; stored as whole episodes, oldest overwritten first)."""
    polyak: float = 0.95
    """Target-network averaging: target <- polyak * target + (1 - polyak) * main, once per cycle."""
    gamma: float = 0.98
    """Discount factor per env step."""
    clip_positive_returns: bool = True
    """Clip TD targets above at 0 (rewards are <= 0); below they are clipped at -1/(1-gamma)."""
    action_l2: float = 1.0
    """Weight of the penalty mean((pi/max_action)^2) in the actor loss."""
    noise_std: float = 0.2
    """Std of the Gaussian exploration noise, as a fraction of the largest action."""
    random_action_probability: float = 0.3
    """Probability of replacing the exploratory action with a uniformly random one (per step)."""
    replay_k: int = 4
    """HER ratio k: a sampled transition is relabelled with probability 1 - 1/(1+k)."""
    relabel_strategy: Literal["future", "none"] = "future"
    """Hindsight strategy: 'future' (goal achieved later in the episode) or 'none' (no HER)."""
    norm_clip: float = 5.0
    """Normalised inputs are clipped to [-norm_clip, norm_clip] (units of std)."""
    norm_eps: float = 1e-2
    """Floor of the normaliser's std (input units), as baselines' norm_eps."""
    obs_clip: float = 200.0
    """Raw observations and goals are clipped to [-obs_clip, obs_clip] before normalising."""
    episodes_per_cycle: int = 2
    """Episodes collected (in lock-step, one env each) before each cycle's updates."""
    updates_per_cycle: int = 40
    """Gradient updates per cycle (40 per 100 env steps with the defaults)."""
    cycles_per_epoch: int = 50
    """Cycles per epoch (an epoch is a reporting unit: 5000 env steps with the defaults)."""
    normalizer_transitions_per_cycle: int = 100
    """HER-relabelled transitions of the new episodes fed to the normalisers per cycle."""
    torch_threads: int = 1
    """Intra-op threads for torch in the training process (1: one core per run)."""
    matmul_precision: Literal["ieee", "bf16"] = "ieee"
    """float32 matrix products on CPU: 'ieee' (exact float32) or 'bf16' (oneDNN rounds the
    inputs to bfloat16 and accumulates in float32: ~1.6-1.8x faster updates on CPUs with
    AMX, ~0.25% relative error per product). Set process-wide at the start of a run."""

    def __post_init__(self) -> None:
        require(len(self.hidden_sizes) > 0 and all(w > 0 for w in self.hidden_sizes),
                 "hidden_sizes", f"need positive widths; got {self.hidden_sizes}")
        for name in ("actor_lr", "critic_lr", "norm_clip", "norm_eps", "obs_clip"):
            require(getattr(self, name) > 0, name, f"must be > 0; got {getattr(self, name)}")
        for name in ("batch_size", "buffer_transitions", "episodes_per_cycle",
                     "cycles_per_epoch", "torch_threads"):
            require(getattr(self, name) >= 1, name, f"must be >= 1; got {getattr(self, name)}")
        for name in ("updates_per_cycle", "normalizer_transitions_per_cycle", "replay_k"):
            require(getattr(self, name) >= 0, name, f"must be >= 0; got {getattr(self, name)}")
        require(0.0 <= self.polyak <= 1.0, "polyak", f"must be in [0, 1]; got {self.polyak}")
        require(0.0 <= self.gamma < 1.0, "gamma", f"must be in [0, 1); got {self.gamma}")
        require(self.action_l2 >= 0, "action_l2", f"must be >= 0; got {self.action_l2}")
        require(self.noise_std >= 0, "noise_std", f"must be >= 0; got {self.noise_std}")
        require(0.0 <= self.random_action_probability <= 1.0, "random_action_probability",
                 f"must be in [0, 1]; got {self.random_action_probability}")
        require(self.matmul_precision in ("ieee", "bf16"), "matmul_precision",
                 f"must be 'ieee' or 'bf16'; got {self.matmul_precision!r}")
        require(self.relabel_strategy in ("future", "none"), "relabel_strategy",
                 f"must be 'future' or 'none'; got {self.relabel_strategy!r}")

    @property
    def clip_return(self) -> float:
        """Lower clip of TD targets: -1/(1-gamma) bounds the return of rewards in [-1, 0]."""
        return 1.0 / (1.0 - self.gamma)

    @property
    def relabel_probability(self) -> float:
        """Fraction of sampled transitions given a hindsight goal (0.8 for k=4)."""
        return future_probability(self.replay_k) if self.relabel_strategy == "future" else 0.0


@dataclasses.dataclass(frozen=True)
class DiscriminatorConfig:
    """The adversarial discriminator D(s, a, g) (for RAIL and GAIL; reconstruction)."""

    hidden_sizes: tuple[int, ...] = (256, 256)
    """Widths of the hidden ReLU layers (units); () gives a linear discriminator."""
    lr: float = 1e-3
    """Adam learning rate (per discriminator update)."""
    batch_size: int = 256
    """Expert and agent transitions per discriminator update (each)."""
    gradient_penalty: Literal["wgan-gp", "r1", "none"] = "wgan-gp"
    """'wgan-gp': (|grad logit| - 1)^2 on expert/agent interpolates (Gulrajani et al. 2017,
    as DAC, Kostrikov et al. 2019); 'r1': |grad logit|^2 on expert inputs (Mescheder et al.
    2018; the usual gamma/2 is folded into the coefficient)."""
    gradient_penalty_coef: float = 10.0
    """Weight of the gradient penalty in the discriminator loss."""

    def __post_init__(self) -> None:
        require(all(w > 0 for w in self.hidden_sizes), "hidden_sizes",
                 f"need positive widths; got {self.hidden_sizes}")
        require(self.lr > 0, "lr", f"must be > 0; got {self.lr}")
        require(self.batch_size >= 1, "batch_size", f"must be >= 1; got {self.batch_size}")
        require(self.gradient_penalty in ("wgan-gp", "r1", "none"), "gradient_penalty",
                 f"must be 'wgan-gp', 'r1' or 'none'; got {self.gradient_penalty!r}")
        require(self.gradient_penalty_coef >= 0, "gradient_penalty_coef",
                 f"must be >= 0; got {self.gradient_penalty_coef}")


def future_probability(replay_k: int) -> float:
    """Relabelling probability of the 'future' strategy: 1 - 1/(1+k) (baselines HER)."""
    if replay_k < 0:
        raise ValueError(f"replay_k must be >= 0; got {replay_k}")
    return 1.0 - 1.0 / (1.0 + replay_k)


def _coerce(field: str, annotation: Any, value: Any) -> Any:
    origin = typing.get_origin(annotation)
    if isinstance(annotation, type) and dataclasses.is_dataclass(annotation):
        if isinstance(value, annotation):
            return value
        if not isinstance(value, Mapping):
            raise ValueError(f"config field {field!r}: expected a table; got {value!r}")
        try:
            return config_from_mapping(annotation, value)
        except ValueError as error:
            raise ValueError(f"config field {field!r}: {error}") from error
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"config field {field!r}: expected a number; got {value!r}")
        return float(value)
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"config field {field!r}: expected an integer; got {value!r}")
        return value
    if annotation is bool:
        if not isinstance(value, bool):
            raise ValueError(f"config field {field!r}: expected true/false; got {value!r}")
        return value
    if annotation is str:
        if not isinstance(value, str):
            raise ValueError(f"config field {field!r}: expected a string; got {value!r}")
        return value
    if origin is Literal:
        if value not in typing.get_args(annotation):
            raise ValueError(f"config field {field!r}: expected one of "
                             f"{typing.get_args(annotation)}; got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ValueError(f"config field {field!r}: expected a list; got {value!r}")
        item_type = typing.get_args(annotation)[0]
        return tuple(_coerce(field, item_type, item) for item in value)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(annotation)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(field, arg, value)
            except ValueError as error:
                errors.append(str(error))
        raise ValueError(errors[0] if errors else f"config field {field!r}: bad value {value!r}")
    return value


def config_from_mapping(config_type: type[ConfigT], data: Mapping[str, Any]) -> ConfigT:
    """A frozen config dataclass from a (TOML) mapping; unknown or ill-typed fields raise
    ``ValueError`` naming the field. Missing fields keep their defaults; a field whose type
    is itself a config dataclass (e.g. ``discriminator: DiscriminatorConfig``) takes a
    nested table."""
    if not dataclasses.is_dataclass(config_type):
        raise TypeError(f"{config_type!r} is not a dataclass")
    hints = typing.get_type_hints(config_type)
    fields = {f.name for f in dataclasses.fields(config_type) if f.init}
    unknown = sorted(set(data) - fields)
    if unknown:
        raise ValueError(f"unknown config field(s) {unknown} for {config_type.__name__}; "
                         f"known: {sorted(fields)}")
    kwargs = {name: _coerce(name, hints[name], value) for name, value in data.items()}
    return config_type(**kwargs)


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {name: _plain(item) for name, item in value.items()}
    if isinstance(value, tuple | list):
        return [_plain(item) for item in value]
    return value


def config_to_dict(config: Any) -> dict[str, Any]:
    """A config as a plain dict (nested configs as dicts, tuples as lists), for run
    records and TOML."""
    return _plain(dataclasses.asdict(config))

"""Typed configs: reference defaults, validation naming the field, TOML-style mappings."""

from __future__ import annotations

import dataclasses
import tomllib

import pytest

from benchmark.core.config import (
    DDPGConfig,
    DiscriminatorConfig,
    config_from_mapping,
    config_to_dict,
)
from benchmark.methods.ddpg_her_bc import DDPGHERBCConfig


def test_reference_defaults_of_the_design() -> None:
    c = DDPGConfig()
    assert c.hidden_sizes == (256, 256, 256)
    assert (c.actor_lr, c.critic_lr, c.batch_size) == (1e-3, 1e-3, 256)
    assert (c.buffer_transitions, c.polyak, c.gamma, c.action_l2) == (1_000_000, 0.95, 0.98, 1.0)
    assert (c.noise_std, c.random_action_probability, c.replay_k) == (0.2, 0.3, 4)
    assert (c.norm_clip, c.norm_eps) == (5.0, 1e-2)
    assert (c.cycles_per_epoch, c.episodes_per_cycle, c.updates_per_cycle) == (50, 2, 40)
    assert DDPGHERBCConfig().demo_batch_size == 128


def test_every_field_is_documented() -> None:
    import inspect

    for config_type in (DDPGConfig, DDPGHERBCConfig, DiscriminatorConfig):
        source = "".join(inspect.getsource(cls) for cls in config_type.__mro__
                         if dataclasses.is_dataclass(cls))
        for field in dataclasses.fields(config_type):
            line = next(line for line in source.splitlines()
                        if line.strip().startswith(f"{field.name}:"))
            following = source.splitlines()[source.splitlines().index(line) + 1].strip()
            assert following.startswith('"""'), f"{config_type.__name__}.{field.name}"


def test_from_toml_mapping_round_trip() -> None:
    data = tomllib.loads('hidden_sizes = [64, 64]\ngamma = 0.9\nbatch_size = 32\n'
                        'demo_batch_size = 16\nq_filter = false\n')
    config = config_from_mapping(DDPGHERBCConfig, data)
    assert config.hidden_sizes == (64, 64) and config.gamma == 0.9
    assert config.q_filter is False and config.demo_batch_size == 16
    assert config_from_mapping(DDPGHERBCConfig, config_to_dict(config)) == config


@pytest.mark.parametrize(("data", "field"), [
    ({"gama": 0.9}, "gama"),
    ({"gamma": "high"}, "gamma"),
    ({"batch_size": 2.5}, "batch_size"),
    ({"q_filter": 1}, "q_filter"),
    ({"relabel_strategy": "final"}, "relabel_strategy"),
    ({"gamma": 1.5}, "gamma"),
    ({"hidden_sizes": [64, 0]}, "hidden_sizes"),
])
def test_bad_fields_are_named(data: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        config_from_mapping(DDPGHERBCConfig, data)


def test_discriminator_config_validation() -> None:
    assert DiscriminatorConfig(hidden_sizes=()).hidden_sizes == ()
    with pytest.raises(ValueError, match="gradient_penalty"):
        DiscriminatorConfig(gradient_penalty="l2")  # type: ignore[arg-type]


@dataclasses.dataclass(frozen=True)
class _Nested(DDPGConfig):
    """A method config holding a discriminator config, as RAIL's may."""

    discriminator: DiscriminatorConfig = dataclasses.field(default_factory=DiscriminatorConfig)
    """The discriminator."""


def test_nested_config_tables() -> None:
    config = config_from_mapping(_Nested, {"gamma": 0.9, "discriminator": {
        "hidden_sizes": [8], "gradient_penalty": "r1"}})
    assert config.discriminator == DiscriminatorConfig(hidden_sizes=(8,), gradient_penalty="r1")
    assert config_to_dict(config)["discriminator"]["hidden_sizes"] == [8]
    assert config_from_mapping(_Nested, config_to_dict(config)) == config
    with pytest.raises(ValueError, match=r"discriminator.*lr"):
        config_from_mapping(_Nested, {"discriminator": {"lr": "fast"}})

"""The shared goal-conditioned off-policy core: replay with hindsight relabelling,
input normalisers, actor/critic networks, DDPG, the adversarial discriminator,
the run plumbing (:class:`~benchmark.core.training.OffPolicyRun`) and the evaluation protocol
every method follows (:mod:`benchmark.core.evaluation`)."""

from benchmark.core.config import (
    DDPGConfig,
    DiscriminatorConfig,
    config_from_mapping,
    config_to_dict,
    future_probability,
)
from benchmark.core.ddpg import ActorLossInputs, DDPGAgent, EnvDims, TorchBatch, td_target
from benchmark.core.discriminator import Discriminator, DiscriminatorTrainer
from benchmark.core.normalizer import RunningNormalizer
from benchmark.core.replay import EpisodeArrays, EpisodeReplayBuffer, TransitionBatch
from benchmark.core.training import OffPolicyRun

__all__ = [
    "ActorLossInputs",
    "DDPGAgent",
    "DDPGConfig",
    "Discriminator",
    "DiscriminatorConfig",
    "DiscriminatorTrainer",
    "EnvDims",
    "EpisodeArrays",
    "EpisodeReplayBuffer",
    "OffPolicyRun",
    "RunningNormalizer",
    "TorchBatch",
    "TransitionBatch",
    "config_from_mapping",
    "config_to_dict",
    "future_probability",
    "td_target",
]

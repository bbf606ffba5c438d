"""Where one training cycle's time goes, and how close its matrix products come to the CPU.

:func:`profile_training` runs a short training of a method with the core's phases timed
(``benchmark.core.phases``, :data:`PHASES`): the env and acting, replay sampling with
hindsight relabelling, the normaliser, the discriminator, the critic and actor steps, the
target update. What no phase covers is Python overhead of the loop and bookkeeping.

Beside the phases it counts every matrix product of the run by shape (a second short run
under ``torch.profiler``, whose per-operator cost would distort the phase times) and
times the same products alone, back to back on one thread (:func:`gemm_peak_seconds`):
that is this CPU's limit for the cycle's arithmetic. The update's FLOPs over its measured
time against that limit say how much of an update is arithmetic and how much is not.

The profiled run also gives the products' time *in situ*: their share of all operators'
self time there (:attr:`TrainingProfile.gemm_in_situ_share`). Alone, on contiguous operands
in a warm cache, the products run faster than in the training (transposed weights,
activations and gradients coming from memory); the in-situ share is the one that says what
batching products or cutting dispatch could still save. (The profiler's per-operator cost
falls mostly on the many small operators, so the share is, if anything, low.)
"""

from __future__ import annotations

import dataclasses
import statistics
import time
from collections.abc import Callable, Mapping
from typing import Any

import torch
from torch.profiler import ProfilerActivity, profile

from benchmark.core.phases import timing_phases

PHASES: dict[str, str] = {
    "rollout.env_step": "env: physics steps of the exploratory episodes",
    "rollout.act": "acting: the numpy policy and exploration noise",
    "normalizer.update": "normaliser: HER-relabelled statistics of new episodes",
    "replay.sample": "replay sampling and hindsight relabelling",
    "ddpg.inputs": "batch to torch, input normalisation",
    "ddpg.reward": "reward hook (RAIL: discriminator forward for r_D)",
    "ddpg.target": "target networks and TD target",
    "ddpg.critic_forward": "critic forward and loss",
    "ddpg.actor_forward": "actor forward through the frozen critic, actor loss",
    "ddpg.backward": "backward pass of critic and actor losses",
    "ddpg.optimizer": "Adam steps of critic and actor",
    "ddpg.target_update": "polyak update of the target networks",
    "discriminator.step": "discriminator update (BCE + gradient penalty, Adam)",
    "evaluation": "test episodes",
}
"""``record_function`` label -> what it covers (labels do not nest)."""

GEMM_OPS = ("aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm")


@dataclasses.dataclass(frozen=True)
class GemmShape:
    """One matrix product shape ``[batch x] m x k @ k x n``."""

    m: int
    k: int
    n: int
    batch: int = 1

    @property
    def flops(self) -> int:
        """Multiply-adds counted as two FLOPs."""
        return 2 * self.batch * self.m * self.k * self.n


UPDATE_PHASES = ("ddpg.inputs", "ddpg.reward", "ddpg.target", "ddpg.critic_forward",
                 "ddpg.actor_forward", "ddpg.backward", "ddpg.optimizer", "ddpg.target_update",
                 "discriminator.step")
"""The phases that hold the matrix products (the gradient updates and D's reward)."""


@dataclasses.dataclass(frozen=True)
class TrainingProfile:
    """The phases of a short training run and the matrix products of one like it."""

    cycles: int
    """Training cycles of the timed run."""
    wall_s: float
    """Wall time of the timed run."""
    phase_s: dict[str, float]
    """Phase -> seconds over the timed run."""
    gemm_counts: dict[GemmShape, int]
    """Shape -> number of products over a run of the same length (the profiled run)."""
    gemm_in_situ_share: float | None = None
    """Matrix products' share of the profiled run's operator self time (None: unmeasured)."""

    @property
    def other_s(self) -> float:
        """Run time no phase covers: the Python of the loops, bookkeeping, diagnostics."""
        return max(0.0, self.wall_s - sum(self.phase_s.values()))

    @property
    def update_s(self) -> float:
        """Seconds in the update phases."""
        return sum(self.phase_s.get(name, 0.0) for name in UPDATE_PHASES)

    @property
    def gemm_flops(self) -> int:
        """FLOPs of the run's matrix products."""
        return sum(shape.flops * count for shape, count in self.gemm_counts.items())


def _gemm_shape(name: str, shapes: list[list[int]]) -> GemmShape | None:
    """The product shape of a profiled operator from its recorded input shapes."""
    try:
        if name == "aten::mm":
            (m, k), (_, n) = shapes[0], shapes[1]
            return GemmShape(m, k, n)
        if name == "aten::addmm":
            (m, k), (_, n) = shapes[1], shapes[2]
            return GemmShape(m, k, n)
        if name == "aten::bmm":
            (b, m, k), (_, _, n) = shapes[0], shapes[1]
            return GemmShape(m, k, n, b)
        if name == "aten::baddbmm":
            (b, m, k), (_, _, n) = shapes[1], shapes[2]
            return GemmShape(m, k, n, b)
    except (ValueError, IndexError):
        return None
    return None


def count_gemms(train: Callable[[], Any]) -> tuple[dict[GemmShape, int], float | None]:
    """Matrix products of ``train()`` by shape (run under ``torch.profiler``), and their
    share of all operators' self CPU time in that run."""
    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        train()
    counts: dict[GemmShape, int] = {}
    for event in prof.events():
        if event.name in GEMM_OPS:
            shape = _gemm_shape(event.name, [list(s) for s in event.input_shapes])
            if shape is not None:
                counts[shape] = counts.get(shape, 0) + 1
    averages = [e for e in prof.key_averages() if e.key.startswith("aten::")]
    total_us = sum(e.self_cpu_time_total for e in averages)
    gemm_us = sum(e.self_cpu_time_total for e in averages if e.key in GEMM_OPS)
    return counts, (gemm_us / total_us if total_us else None)


def profile_training(train: Callable[[], Any], cycles: int) -> TrainingProfile:
    """Time the phases of ``train()`` (a short training of ``cycles`` cycles, e.g.
    ``lambda: method.train(...)``), then count the products of a second, profiled call."""
    with timing_phases() as phase_s:
        start = time.perf_counter()
        train()
        wall_s = time.perf_counter() - start
    counts, in_situ_share = count_gemms(train)
    return TrainingProfile(cycles, wall_s, dict(phase_s), counts, in_situ_share)


def gemm_peak_seconds(counts: Mapping[GemmShape, int], repeats: int = 50) -> float:
    """Seconds the products of ``counts`` take when run alone, each shape timed back to
    back on contiguous operands (median of ``repeats``, so a busy machine slows it as it
    slows the training it is compared with), at the current torch settings."""
    generator = torch.Generator().manual_seed(0)
    total = 0.0
    for shape, count in counts.items():
        size = (shape.batch,) if shape.batch > 1 else ()
        a = torch.randn(*size, shape.m, shape.k, generator=generator)
        b = torch.randn(*size, shape.k, shape.n, generator=generator)
        product = torch.bmm if shape.batch > 1 else torch.mm
        product(a, b)
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            product(a, b)
            times.append(time.perf_counter() - start)
        total += statistics.median(times) * count
    return total


def profile_summary(result: TrainingProfile, peak_s: float) -> dict[str, Any]:
    """Plain data for a report: ms per cycle by phase; the update's FLOPs, its effective
    rate and the rate of the same products alone (``peak_s``: :func:`gemm_peak_seconds`)."""
    per_cycle = 1e3 / result.cycles
    flops = result.gemm_flops
    return {
        "cycles": result.cycles,
        "wall_ms_per_cycle": result.wall_s * per_cycle,
        "phase_ms_per_cycle": {name: seconds * per_cycle
                               for name, seconds in sorted(result.phase_s.items())},
        "other_ms_per_cycle": result.other_s * per_cycle,
        "update_ms_per_cycle": result.update_s * per_cycle,
        "gemm_peak_ms_per_cycle": peak_s * per_cycle,
        "gemm_gflop_per_cycle": flops / result.cycles / 1e9,
        "update_gflop_s": flops / result.update_s / 1e9 if result.update_s else None,
        "gemm_peak_gflop_s": flops / peak_s / 1e9 if peak_s else None,
        "gemm_in_situ_share": result.gemm_in_situ_share,
        "gemm_shapes": {f"{s.batch}x{s.m}x{s.k}x{s.n}": count
                        for s, count in sorted(result.gemm_counts.items(),
                                               key=lambda item: -item[0].flops * item[1])},
    }

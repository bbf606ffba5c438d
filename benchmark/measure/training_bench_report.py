"""Turn the training benchmarks' pytest-benchmark JSON into ``results/bench/training_bench.md``.

The benchmarks (``tests/bench/test_training_bench.py``) time, on railbench Push and at both
float32 matmul precisions, (a) one cycle's worth of gradient updates per round of each
update case (ours and Stable-Baselines3's) and (b) whole short training runs, all in
interleaved repetitions. The machine is shared and interference only adds time, so the
headline of each case is its best repetition (per repetition: the median round); ratios
ours/SB3 are given from the best values and per repetition (neighbours in time).

Run ``python -m benchmark.measure.training_bench_report results/bench/training_bench.json --out
results/bench/training_bench.md`` (``nox -s bench`` does).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmark.common.fileio import atomic_write_text
from benchmark.measure.env_bench_report import ReportCommand, report_head

GOAL_RATIOS: dict[str, float] = {"ddpg-her": 4.0, "rail": 3.0}
"""Whole-training env steps/s of ours over SB3 DDPG + HER at the same settings, at least."""

OURS: tuple[str, ...] = ("ddpg-her", "rail")
"""Our whole-training cases, each compared with the SB3 case."""
PRECISIONS: tuple[str, ...] = ("ieee", "bf16")
"""Matmul precisions in the order they are reported (the default first)."""


def _order(key: tuple[str, ...]) -> tuple[Any, ...]:
    """Sort key of (case, precision[, precision]) tuples: cases by name, ieee before bf16."""
    return tuple(PRECISIONS.index(part) if part in PRECISIONS else part for part in key)


def load_cases(path: Path) -> tuple[dict[tuple[str, str], dict[int, float]],
                                    dict[tuple[str, str], dict[int, dict[str, Any]]],
                                    float, dict[str, Any]]:
    """Update cases ``{(case, precision): {repetition: seconds per update}}`` (median round),
    training cases ``{(case, precision): {repetition: facts}}``, RAIL's discriminator
    updates per critic update, and the whole document (for its provenance fields)."""
    document = json.loads(Path(path).read_text())
    updates: dict[tuple[str, str], dict[int, float]] = {}
    training: dict[tuple[str, str], dict[int, dict[str, Any]]] = {}
    discriminator_share = 10 / 40
    for bench in document["benchmarks"]:
        info = bench.get("extra_info", {})
        data = bench["stats"].get("data")
        if info.get("kind") not in ("update", "training"):
            continue
        if not data:
            raise ValueError(f"{path}: benchmark {bench['name']} has no per-round data")
        key, rep = (info["case"], info["precision"]), int(info["repetition"])
        if info["kind"] == "update":
            updates.setdefault(key, {})[rep] = float(np.median(data)) / info["updates_per_round"]
            if info["case"] == "rail-critic":
                discriminator_share = (info["discriminator_updates_per_cycle"]
                                       / info["updates_per_cycle"])
        else:
            wall_s = float(data[0])
            training.setdefault(key, {})[rep] = {
                "wall_s": wall_s, "env_steps": float(info["env_steps"]),
                "updates": float(info["updates"]), "cpu_s": float(info["cpu_s"]),
                "construction_s": info.get("construction_s"),
            }
    return updates, training, discriminator_share, document


def _ratio(ours: dict[int, float], theirs: dict[int, float]) -> dict[str, Any]:
    """ours/theirs of a higher-is-better rate: from the bests and per repetition."""
    per_rep = [ours[rep] / theirs[rep] for rep in sorted(ours) if rep in theirs]
    return {"best": max(ours.values()) / max(theirs.values()), "per_rep": per_rep}


def summarise(path: Path) -> dict[str, Any]:
    """Rates, ratios and goal verdicts from a pytest-benchmark JSON file."""
    updates, training, d_share, document = load_cases(path)
    # Updates per second of each case and repetition; a RAIL iteration is one critic update
    # plus its share (discriminator updates per cycle / critic updates per cycle) of a D update.
    update_rates: dict[tuple[str, str], dict[int, float]] = {
        key: {rep: 1.0 / seconds for rep, seconds in reps.items()}
        for key, reps in updates.items()
    }
    for precision in {p for _, p in updates}:
        critic = updates.get(("rail-critic", precision))
        disc = updates.get(("rail-discriminator", precision))
        if critic and disc:
            update_rates[("rail-iteration", precision)] = {
                rep: 1.0 / (critic[rep] + d_share * disc[rep]) for rep in critic if rep in disc}
    update_ratios = {}
    for (case, precision), rates in update_rates.items():
        sb3 = update_rates.get(("sb3", precision))
        if case in ("ddpg-her", "rail-iteration") and sb3:
            update_ratios[(case, precision)] = _ratio(rates, sb3)

    training_rates: dict[tuple[str, str], dict[str, Any]] = {}
    for key, reps in training.items():
        training_rates[key] = {
            "env_steps_per_s": {rep: f["env_steps"] / f["wall_s"] for rep, f in reps.items()},
            "updates_per_s": {rep: f["updates"] / f["wall_s"] for rep, f in reps.items()},
            "env_steps_per_cpu_s": {rep: f["env_steps"] / f["cpu_s"] for rep, f in reps.items()},
            "env_steps": max(f["env_steps"] for f in reps.values()),
            "updates": max(f["updates"] for f in reps.values()),
            "construction_s": [f["construction_s"] for f in reps.values()
                               if f["construction_s"] is not None],
        }
    training_ratios = {}
    for (case, precision), rates in training_rates.items():
        if case not in OURS:
            continue
        # The same precision on both sides; and ours at bf16 against SB3 as it comes (ieee).
        for sb3_precision in {precision, "ieee"}:
            sb3 = training_rates.get(("sb3", sb3_precision))
            if sb3 is None:
                continue
            training_ratios[(case, precision, sb3_precision)] = {
                "wall": _ratio(rates["env_steps_per_s"], sb3["env_steps_per_s"]),
                "cpu": _ratio(rates["env_steps_per_cpu_s"], sb3["env_steps_per_cpu_s"]),
            }
    targets = []
    for (case, precision, sb3_precision), ratio in sorted(training_ratios.items(),
                                                          key=lambda kv: _order(kv[0])):
        if precision != sb3_precision:
            continue
        best = ratio["wall"]["best"]
        goal = GOAL_RATIOS[case]
        targets.append({
            "target": f"{case} ({precision}): whole-training env steps/s >= {goal:g}x "
                      f"SB3 DDPG+HER ({precision})",
            "measured": f"{best:.2f}x (per repetition {_range(ratio['wall']['per_rep'])}; "
                        f"per CPU-second {ratio['cpu']['best']:.2f}x)",
            "met": best >= goal,
        })
    return {"update_rates": update_rates, "update_ratios": update_ratios,
            "training_rates": training_rates, "training_ratios": training_ratios,
            "targets": targets, "discriminator_share": d_share, "document": document,
            "profiles": load_kind(document, "profile"), "levers": load_kind(document, "lever")}


def load_kind(document: dict[str, Any], kind: str) -> dict[tuple[str, str], dict[str, Any]]:
    """``{(case, precision): extra_info (+ median seconds)}`` of the benchmarks of a kind."""
    found: dict[tuple[str, str], dict[str, Any]] = {}
    for bench in document["benchmarks"]:
        info = bench.get("extra_info", {})
        if info.get("kind") == kind:
            found[(info["case"], info["precision"])] = {**info,
                                                         "median_s": bench["stats"]["median"]}
    return found


def _range(values: Sequence[float]) -> str:
    if not values:
        return "-"
    return f"{min(values):.2f}-{max(values):.2f}"


def _per_rep(values: dict[int, float], fmt: str) -> str:
    return ", ".join(format(values[rep], fmt) for rep in sorted(values))


UPDATE_LABELS: dict[str, str] = {
    "ddpg-her": "ddpg-her: critic + actor step (256 HER rows)",
    "rail-critic": "rail: critic + actor step with the imitation reward (256 + 128 demo rows)",
    "rail-discriminator": "rail: discriminator step (256 + 256 rows, WGAN-GP)",
    "rail-iteration": "rail iteration: critic step + {share} discriminator step",
    "sb3": "SB3 DDPG+HER: gradient step (256 HER rows, critic, actor, polyak)",
}


def render(summary: dict[str, Any], json_path: Path) -> str:
    """The Markdown report."""
    share = summary["discriminator_share"]
    lines = [
        *report_head("Training throughput benchmarks",
                     "benchmark/measure/training_bench_report.py",
                     "tests/bench/test_training_bench.py", summary["document"], json_path),
        "",
        "## Method",
        "",
        "railbench Push, one torch intra-op thread, float32 matmuls either exact (`ieee`, "
        "the default of `DDPGConfig.matmul_precision`) or with bfloat16 inputs (`bf16`; SB3 "
        "runs under the same process-wide setting). Reference settings of docs/design.md "
        "section 4 for all: 3 x 256 ReLU actor and critic, Adam 1e-3, batch 256, buffer 1e6, "
        "gamma 0.98, HER 'future' k = 4, 40 updates per 100 env steps (two 50-step episodes). "
        "SB3 is `DDPG` + `HerReplayBuffer` with tau 0.05 (polyak after every gradient step, "
        "ours once per cycle with 0.95), Gaussian noise 0.2, `learning_starts` = one episode, "
        "`train_freq` = 100 steps, `gradient_steps` = 40; its networks also see the achieved "
        "goal (31 inputs, ours 28). RAIL trains on 10 scripted expert demos.",
        "",
        "*Updates*: a round is one cycle's worth of updates (40 critic/actor steps, or 10 "
        "discriminator steps), batch sampling included, on replays of Push episodes; per "
        "repetition the median round. *Whole training*: one short run per repetition "
        "(no evaluation but the final one-episode one; env and SB3 model construction not "
        "timed). Cases are interleaved across repetitions; `best` is the best repetition "
        "(interference on a shared machine only adds time). Env steps per CPU-second "
        "(process time) are less sensitive to other load than wall-clock rates.",
        "",
        "## Goal",
        "",
        "| target | measured | met |",
        "|---|---|---|",
    ]
    for target in summary["targets"]:
        lines.append(f"| {target['target']} | {target['measured']} | "
                     f"{'yes' if target['met'] else 'NO'} |")
    if not summary["targets"]:
        lines.append("| (no SB3 cases: stable-baselines3 not installed) | - | - |")

    lines += ["", "## Updates per second", "",
              "| case | precision | best (updates/s) | ms per update | per repetition |",
              "|---|---|---|---|---|"]
    order = list(UPDATE_LABELS)
    for (case, precision), rates in sorted(summary["update_rates"].items(),
                                           key=lambda kv: (order.index(kv[0][0]),
                                                           PRECISIONS.index(kv[0][1]))):
        label = UPDATE_LABELS[case].format(share=f"{share:g} x")
        best = max(rates.values())
        lines.append(f"| {label} | {precision} | {best:.1f} | {1e3 / best:.2f} | "
                     f"{_per_rep(rates, '.1f')} |")
    if summary["update_ratios"]:
        lines += ["", "| updates/s ratio | precision | best | per repetition |",
                  "|---|---|---|---|"]
        for (case, precision), ratio in sorted(summary["update_ratios"].items(),
                                               key=lambda kv: _order(kv[0])):
            lines.append(f"| {case} / SB3 | {precision} | {ratio['best']:.2f} | "
                         f"{', '.join(f'{v:.2f}' for v in ratio['per_rep'])} |")

    lines += ["", "## Whole training", "",
              "| method | precision | env steps | updates | best env steps/s | per repetition "
              "| best updates/s | env steps per CPU-s |", "|---|---|---|---|---|---|---|---|"]
    for (case, precision), rates in sorted(summary["training_rates"].items(),
                                           key=lambda kv: _order(kv[0])):
        name = "SB3 DDPG+HER" if case == "sb3" else case
        lines.append(
            f"| {name} | {precision} | {rates['env_steps']:.0f} | {rates['updates']:.0f} | "
            f"{max(rates['env_steps_per_s'].values()):.1f} | "
            f"{_per_rep(rates['env_steps_per_s'], '.1f')} | "
            f"{max(rates['updates_per_s'].values()):.1f} | "
            f"{max(rates['env_steps_per_cpu_s'].values()):.1f} |")
    construction = [s for (case, _), r in summary["training_rates"].items() if case == "sb3"
                    for s in r["construction_s"]]
    if construction:
        lines += ["", f"SB3 model construction (not timed): {min(construction):.1f}-"
                  f"{max(construction):.1f} s per run, most of it `HerReplayBuffer` "
                  "building per-transition lists for its 1e6 buffer."]
    if summary["training_ratios"]:
        lines += ["", "| env steps/s ratio | best | per repetition | per CPU-second (best) |",
                  "|---|---|---|---|"]
        for (case, precision, sb3_precision), ratio in sorted(
                summary["training_ratios"].items(), key=lambda kv: _order(kv[0])):
            lines.append(f"| {case} ({precision}) / SB3 ({sb3_precision}) | "
                         f"{ratio['wall']['best']:.2f} | "
                         f"{', '.join(f'{v:.2f}' for v in ratio['wall']['per_rep'])} | "
                         f"{ratio['cpu']['best']:.2f} |")
    lines += render_profiles(summary["profiles"])
    lines += render_levers(summary["levers"])
    return "\n".join(lines) + "\n"


def render_profiles(profiles: dict[tuple[str, str], dict[str, Any]]) -> list[str]:
    """The profile section: ms per cycle by phase per case, and the products' limit."""
    if not profiles:
        return []
    from benchmark.measure.profile import PHASES

    keys = sorted(profiles, key=_order)
    header = " | ".join(f"{case} ({precision})" for case, precision in keys)
    lines = ["", "## Where a cycle's time goes", "",
             "One whole short training run per case (`benchmark.measure.profile`: the core's "
             "phases timed, no per-operator profiler in the timed run), ms per cycle (100 env "
             "steps, 40 critic/actor updates, RAIL's 10 discriminator updates); share of the cycle "
             "in brackets. *Matrix products alone*: the same products (shapes counted in a "
             "second, profiled run) timed back to back on one thread at the same precision, "
             "the arithmetic limit of this CPU for the cycle. *In situ*: the products' share "
             "of all operators' self time in the profiled run, where they run slower than "
             "alone (transposed weights, operands from memory).", "",
             f"| phase | {header} |", "|---|" + "---|" * len(keys)]

    def cell(info: dict[str, Any], ms: float) -> str:
        return f"{ms:.1f} ({100 * ms / info['wall_ms_per_cycle']:.0f}%)"

    for name, description in PHASES.items():
        if not any(name in profiles[k]["phase_ms_per_cycle"] for k in keys):
            continue
        row = [cell(profiles[k], profiles[k]["phase_ms_per_cycle"].get(name, 0.0)) for k in keys]
        lines.append(f"| `{name}`: {description} | " + " | ".join(row) + " |")
    lines.append("| other: loop Python, bookkeeping, diagnostics | "
                 + " | ".join(cell(profiles[k], profiles[k]["other_ms_per_cycle"]) for k in keys)
                 + " |")
    lines.append("| **whole cycle** | " + " | ".join(
        f"**{profiles[k]['wall_ms_per_cycle']:.1f}**" for k in keys) + " |")
    lines.append("| update phases (critic, actor, targets, D) | " + " | ".join(
        cell(profiles[k], profiles[k]["update_ms_per_cycle"]) for k in keys) + " |")
    lines.append("| their matrix products alone (the limit) | " + " | ".join(
        cell(profiles[k], profiles[k]["gemm_peak_ms_per_cycle"]) for k in keys) + " |")
    lines.append("| GFLOP per cycle | " + " | ".join(
        f"{profiles[k]['gemm_gflop_per_cycle']:.1f}" for k in keys) + " |")
    lines.append("| update phases: effective GFLOP/s | " + " | ".join(
        f"{profiles[k]['update_gflop_s']:.0f}" for k in keys) + " |")
    lines.append("| products alone: GFLOP/s (single-thread limit) | " + " | ".join(
        f"{profiles[k]['gemm_peak_gflop_s']:.0f}" for k in keys) + " |")
    if all(profiles[k].get("gemm_in_situ_share") is not None for k in keys):
        lines.append("| products in situ: share of operator time (profiled run) | " + " | ".join(
            f"{100 * profiles[k]['gemm_in_situ_share']:.0f}%" for k in keys) + " |")
    lines.append("")
    for key in keys:
        info = profiles[key]
        arithmetic = info["gemm_peak_ms_per_cycle"] / info["update_ms_per_cycle"]
        in_situ = info.get("gemm_in_situ_share")
        lines.append(f"- {key[0]} ({key[1]}): the updates take "
                     f"{100 * info['update_ms_per_cycle'] / info['wall_ms_per_cycle']:.0f}% of "
                     f"the cycle; at this CPU's single-thread matmul rate their products "
                     f"need {100 * arithmetic:.0f}% of that time, the other "
                     f"{100 * (1 - arithmetic):.0f}% is element-wise work, memory traffic and "
                     "operator dispatch" + (
                         "." if in_situ is None else
                         f"; in the training itself the products take {100 * in_situ:.0f}% of "
                         "the operators' time, so what batching or fusing the rest could save "
                         f"is at most the other {100 * (1 - in_situ):.0f}%."))
    return lines


LEVER_LABELS = {
    "mlp-1": "one network (the plain path)",
    "mlp-1-compiled": "one network, `torch.compile` (inductor)",
}


def render_levers(levers: dict[tuple[str, str], dict[str, Any]]) -> list[str]:
    """The levers section: one MLP's forward + backward per seed, against the plain path."""
    if not levers:
        return []
    lines = ["", "## Levers measured on one network", "",
             "Forward + backward of a 3 x 256 ReLU MLP on 256 rows (the actor's shape), "
             "median of 30 rounds x 5; per seed for stacked networks (K seeds' weights in one "
             "batched matmul).", "",
             "| lever | precision | ms per network | vs plain ieee | first call (s) |",
             "|---|---|---|---|---|"]
    plain = levers.get(("mlp-1", "ieee"))
    for key in sorted(levers, key=lambda k: (k[0] == "mlp-1-compiled", k[0] != "mlp-1",
                                             _order(k[1:]))):
        info = levers[key]
        per_network = info["median_s"] / max(1, int(info.get("seeds", 1)))
        label = LEVER_LABELS.get(key[0], f"{info.get('seeds')} stacked networks (K seeds)")
        speedup = plain["median_s"] / per_network if plain else float("nan")
        lines.append(f"| {label} | {key[1]} | {1e3 * per_network:.3f} | {speedup:.2f}x | "
                     f"{info['first_call_s']:.1f} |")
    return lines


DEFAULT_OUT = Path("runs/bench/training_bench.md")
"""Where the training throughput report goes."""


def write_report(json_path: Path, out: Path) -> Path:
    """Read the JSON, write the Markdown report atomically; the report's path."""
    return atomic_write_text(out, render(summarise(json_path), json_path))


COMMAND = ReportCommand("benchmark.measure.training_bench_report", __doc__.split("\n")[0],
                        DEFAULT_OUT, write_report)
build_parser = COMMAND.build_parser
main = COMMAND.main


if __name__ == "__main__":
    raise SystemExit(main())

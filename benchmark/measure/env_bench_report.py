"""Turn the step-rate benchmarks' pytest-benchmark JSON into ``results/bench/env_bench.md``.

The benchmarks (``tests/bench/test_env_steps.py``) time the same random-action
episodes, one per round and in the same order, for every case (our env through
``gymnasium.make``, our unwrapped env, the raw ``mj_step`` replay of our
controls, and Gymnasium-Robotics Fetch), in interleaved repetitions. The
machine is shared, so interference only ever adds time: the headline
estimate takes, per episode, the fastest of the repetitions ("best of
repetitions") and sums over episodes; the per-repetition medians are shown
beside it to make the spread visible.

Run ``python -m benchmark.measure.env_bench_report results/bench/env_bench.json --out
results/bench/env_bench.md`` (``nox -s bench`` does).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmark.common import provenance
from benchmark.common.fileio import atomic_write_text

ENV_OVER_RAW_TARGET = 0.90
"""Our env's step rate must be at least this fraction of its own raw physics rate."""

OUR_TASKS: dict[str, str] = {"Push": "FetchPush-v4", "PickAndPlace": "FetchPickAndPlace-v4"}
"""Our tasks and the Fetch env each is compared with."""


def load_cases(path: Path) -> tuple[dict[tuple[str, str], dict[str, Any]], dict[str, Any]]:
    """Per (env, mode): steps per round and, per repetition, the per-round seconds;
    and the whole JSON document (for its provenance fields)."""
    document = json.loads(Path(path).read_text())
    cases: dict[tuple[str, str], dict[str, Any]] = {}
    for bench in document["benchmarks"]:
        info = bench.get("extra_info", {})
        if "env" not in info or "mode" not in info:
            continue
        data = bench["stats"].get("data")
        if data is None:
            raise ValueError(f"{path}: benchmark {bench['name']} has no per-round data")
        case = cases.setdefault((info["env"], info["mode"]),
                                {"steps_per_round": int(info["steps_per_round"]), "reps": {}})
        case["reps"][int(info["repetition"])] = np.asarray(data, dtype=np.float64)
    return cases, document


def case_rates(case: dict[str, Any]) -> dict[str, Any]:
    """Steps/s of one case: best of repetitions per episode, and each repetition's median."""
    steps = float(case["steps_per_round"])
    reps = dict(sorted(case["reps"].items()))
    length = min(len(data) for data in reps.values())
    stacked = np.stack([data[:length] for data in reps.values()])
    best = stacked.min(axis=0)
    return {
        "steps_per_round": steps,
        "rounds": length,
        "repetitions": len(reps),
        "best_steps_per_s": steps * length / float(best.sum()),
        "per_rep_median_steps_per_s": {rep: steps / float(np.median(data))
                                       for rep, data in reps.items()},
    }


def ratio(rates: dict[tuple[str, str], dict[str, Any]], num: tuple[str, str],
          den: tuple[str, str]) -> dict[str, Any] | None:
    """num/den of steps/s: from the best-of-repetitions rates, and per repetition."""
    if num not in rates or den not in rates:
        return None
    a, b = rates[num], rates[den]
    per_rep = [a["per_rep_median_steps_per_s"][rep] / b["per_rep_median_steps_per_s"][rep]
               for rep in a["per_rep_median_steps_per_s"] if rep in b["per_rep_median_steps_per_s"]]
    return {
        "best": a["best_steps_per_s"] / b["best_steps_per_s"],
        "per_rep": per_rep,
        "per_rep_median": float(np.median(per_rep)) if per_rep else None,
    }


def summarise(path: Path) -> dict[str, Any]:
    """Rates, ratios and target verdicts from a pytest-benchmark JSON file."""
    cases, document = load_cases(path)
    steps = {key: value for key, value in cases.items() if key[1] != "reset"}
    rates = {key: case_rates(value) for key, value in steps.items()}
    resets = {}
    for (env, mode), case in cases.items():
        if mode == "reset":
            seconds = np.concatenate(list(case["reps"].values()))
            resets[env] = {"median_us": 1e6 * float(np.median(seconds)),
                           "mean_us": 1e6 * float(np.mean(seconds))}
    ratios: dict[str, Any] = {}
    for task, fetch in OUR_TASKS.items():
        ratios[f"{task} env / raw"] = ratio(rates, (task, "env"), (task, "raw"))
        ratios[f"{task} unwrapped / raw"] = ratio(rates, (task, "unwrapped"), (task, "raw"))
        ratios[f"{task} env / {fetch} env"] = ratio(rates, (task, "env"), (fetch, "env"))
        ratios[f"{task} env / FetchPush-v4 env"] = ratio(rates, (task, "env"),
                                                         ("FetchPush-v4", "env"))
        ratios[f"{task} raw / {fetch} raw"] = ratio(rates, (task, "raw"), (fetch, "raw"))
        ratios[f"{fetch} env / raw"] = ratio(rates, (fetch, "env"), (fetch, "raw"))
    ratios = {key: value for key, value in ratios.items() if value is not None}
    targets = []
    for task in OUR_TASKS:
        r = ratios.get(f"{task} env / raw")
        if r is not None:
            targets.append({
                "target": f"{task}: env step >= {ENV_OVER_RAW_TARGET:.0%} of raw physics rate",
                "measured": f"{r['best']:.3f} (per repetition {_range(r['per_rep'])})",
                "met": r["best"] >= ENV_OVER_RAW_TARGET,
            })
        f = ratios.get(f"{task} env / FetchPush-v4 env")
        if f is not None:
            targets.append({
                "target": f"{task}: env step faster than FetchPush-v4 in the same run",
                "measured": f"{f['best']:.2f}x (per repetition {_range(f['per_rep'])})",
                "met": f["best"] > 1.0,
            })
    return {"rates": rates, "resets": resets, "ratios": ratios, "targets": targets,
            "document": document}


def _range(values: Sequence[float]) -> str:
    if not values:
        return "-"
    return f"{min(values):.3f}-{max(values):.3f}"


def render(summary: dict[str, Any], json_path: Path) -> str:
    """The Markdown report."""
    rates, ratios = summary["rates"], summary["ratios"]
    any_rate = next(iter(rates.values()))
    lines = [
        *report_head("Env step benchmarks", "benchmark/measure/env_bench_report.py",
                     "tests/bench/test_env_steps.py", summary["document"], json_path),
        "",
        "## Method",
        "",
        f"Each case times the same {any_rate['rounds']} random-action episodes "
        f"({int(any_rate['steps_per_round'])} steps each, seeded resets not timed), in "
        f"{any_rate['repetitions']} interleaved repetitions. `env`: `env.step` through "
        "`gymnasium.make`'s wrappers (`tasks.make` for ours); `unwrapped`: the bare env's "
        "`step`; `raw`: bare `mj_step(model, data, nstep=20)` replaying the controls the env "
        "wrote in that episode (same states; ~1 us of array writes per step). "
        "`best`: per episode the fastest repetition, summed (interference on a shared "
        "machine only adds time); `per repetition`: steps/s from each repetition's median "
        "episode.",
        "",
        "## Targets",
        "",
        "| target | measured | met |",
        "|---|---|---|",
    ]
    for target in summary["targets"]:
        lines.append(f"| {target['target']} | {target['measured']} | "
                     f"{'yes' if target['met'] else 'NO'} |")
    lines += ["", "## Steps per second", "",
              "| env | mode | best | per repetition (median episode) |", "|---|---|---|---|"]
    for (env, mode), rate in sorted(rates.items()):
        per_rep = ", ".join(f"{v:.0f}" for v in rate["per_rep_median_steps_per_s"].values())
        lines.append(f"| {env} | {mode} | {rate['best_steps_per_s']:.0f} | {per_rep} |")
    lines += ["", "## Ratios", "", "| ratio | best | per repetition |", "|---|---|---|"]
    for name, r in ratios.items():
        per_rep = ", ".join(f"{v:.3f}" for v in r["per_rep"])
        lines.append(f"| {name} | {r['best']:.3f} | {per_rep} |")
    if summary["resets"]:
        lines += ["", "## Reset (each after a 50-step episode, through gymnasium.make)", "",
                  "| env | median (us) | mean (us) |", "|---|---|---|"]
        for env, reset in summary["resets"].items():
            lines.append(f"| {env} | {reset['median_us']:.1f} | {reset['mean_us']:.1f} |")
    if not any(env.startswith("Fetch") for env, _ in rates):
        lines += ["", "Fetch cases were skipped (gymnasium-robotics not installed)."]
    return "\n".join(lines) + "\n"


def write_report(json_path: Path, out: Path) -> Path:
    """Read the JSON, write the Markdown report atomically; the report's path."""
    return atomic_write_text(out, render(summarise(json_path), json_path))


def report_head(title: str, generator: str, benchmarks: str, document: dict[str, Any],
                json_path: Path) -> list[str]:
    """The first lines of a bench report: its title, what generated it from which benchmarks'
    JSON, and that JSON's provenance."""
    return [f"# {title}", "",
            f"Generated by `{generator}` from the pytest-benchmark JSON of `{benchmarks}` "
            "(`nox -s bench`).", "",
            "## Provenance", "",
            *provenance.benchmark_json_lines(document, json_path)]


def add_report_arguments(parser: argparse.ArgumentParser, default_out: Path) -> None:
    """The options of a bench report command: the JSON read and the Markdown written."""
    parser.add_argument("json", type=Path, help="pytest-benchmark --benchmark-json output")
    parser.add_argument("--out", type=Path, default=default_out,
                        help=f"Markdown report to write (default: {default_out})")


@dataclasses.dataclass(frozen=True)
class ReportCommand:
    """The command line of a bench report module: ``python -m MODULE JSON --out MD``, or
    ``railbench report NAME ...`` (the same parser under another ``prog``)."""

    module: str
    """The module's dotted name (its ``python -m`` name)."""
    description: str
    """The help's description (plain text)."""
    default_out: Path
    """Where the report goes without ``--out``."""
    write: Callable[[Path, Path], Path]
    """``(json_path, out) -> out``: reads the JSON, writes the report."""

    def build_parser(self, prog: str | None = None) -> argparse.ArgumentParser:
        """The parser, under the name it is called by (default ``python -m MODULE``)."""
        parser = argparse.ArgumentParser(prog=prog or f"python -m {self.module}",
                                         description=self.description.replace("``", ""))
        add_report_arguments(parser, self.default_out)
        return parser

    def main(self, argv: Sequence[str] | None = None, prog: str | None = None) -> int:
        """Parse ``argv``, write the report, print where it went."""
        args = self.build_parser(prog).parse_args(argv)
        print(f"wrote {self.write(args.json, args.out)}")
        return 0


DEFAULT_OUT = Path("runs/bench/env_bench.md")
"""Where the env throughput report goes."""

COMMAND = ReportCommand("benchmark.measure.env_bench_report", __doc__.split("\n")[0],
                        DEFAULT_OUT, write_report)
build_parser = COMMAND.build_parser
main = COMMAND.main


if __name__ == "__main__":
    raise SystemExit(main())

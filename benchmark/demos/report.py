"""The quality report of the demonstration ladder: ``results/demos/quality.md``,
a figure and a JSON table, from datasets that it generates (or reuses from the
cache when they match)."""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import shlex
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import tasks
from benchmark.common import provenance
from benchmark.common.fileio import atomic_output, atomic_write_text
from benchmark.common.seeding import DEMO_SEEDING
from benchmark.demos import datasets, quality

DEFAULT_OUT_DIR = Path("results") / "demos"
"""Where ``write_quality_report`` writes by default (relative to the working directory)."""


def report_tasks() -> tuple[str, ...]:
    """The tasks reported by default: those registered with ``report=True`` (``tasks.registry``;
    Push and PickAndPlace)."""
    return tuple(name for name in tasks.task_names() if tasks.get_registration(name).report)


def demonstrated_tasks() -> tuple[str, ...]:
    """Every registered task with a scripted demonstrator (what ``demos generate`` and
    ``demos report --tasks`` accept)."""
    return tuple(name for name in tasks.task_names()
                 if tasks.get_registration(name).script is not None)


@dataclasses.dataclass(frozen=True)
class LevelRow:
    """One line of the report: a dataset's level and its measured quality."""

    task: str
    level: str
    target_success_rate: float
    degradation: dict[str, float]
    quality: dict[str, Any]
    dataset_path: str
    checksum: str
    reused: bool


@dataclasses.dataclass(frozen=True)
class ReportFiles:
    """What ``write_quality_report`` wrote."""

    markdown: Path
    figure: Path
    table: Path
    rows: tuple[LevelRow, ...]


def collect_rows(task_names: Sequence[str], episodes: int, seed: int,
                 levels_path: str | Path | None = None,
                 progress: bool = False) -> list[LevelRow]:
    """Get (generate or reuse) the dataset of every task and level and read its quality."""
    rows = []
    for task in task_names:
        for level in quality.LEVELS:
            result = datasets.get_or_generate(task, level, episodes, seed, levels_path,
                                              progress=progress)
            meta = result.dataset.metadata
            rows.append(LevelRow(task, level, meta["target_success_rate"], meta["degradation"],
                                 meta["quality"], str(result.path), result.dataset.checksum,
                                 result.reused))
    return rows


def monotonic_tasks(rows: Sequence[LevelRow]) -> dict[str, bool]:
    """Per task: whether success strictly decreases down the ladder."""
    verdict = {}
    for task in dict.fromkeys(row.task for row in rows):
        rates = [row.quality["success_rate"] for row in rows if row.task == task]
        verdict[task] = all(a > b for a, b in itertools.pairwise(rates))
    return verdict


def _degradation_text(row: LevelRow) -> str:
    values = row.degradation
    if not any(values.values()):
        return "none"
    flaw_field = quality.flaw_field(row.task)
    return (f"noise {values['action_noise_std']:g}, random {values['random_action_prob']:g}, "
            f"flaw {values['flaw_prob']:g} ({flaw_field} {values[flaw_field]:g})")


def render_markdown(rows: Sequence[LevelRow], facts: dict[str, Any], figure_name: str) -> str:
    """The report text."""
    lines = [
        "# Demonstration quality ladder",
        "",
        "Measured quality of the degraded scripted demonstrator per task and level "
        "(docs/design.md section 3). Every episode is kept, failed ones included. Success = "
        "success at the last of the 50 steps; the interval is the Wilson 95% score interval; "
        "return is the undiscounted sum of the sparse rewards (-1 per step away from the goal, "
        "so -50 is the worst); distance is the cube-to-goal distance after the last step; steps "
        "to first success are averaged over the episodes successful at some step (n ever). "
        "Levels and their degradations: `ablations/demo_levels.toml` (which also says how "
        "they were calibrated, on root seeds other than this report's), documented in "
        "`benchmark/demos/quality.py`; regenerate with the command under Provenance.",
        "",
    ]
    for task in dict.fromkeys(row.task for row in rows):
        lines += [f"## {task}", ""]
        registration = tasks.get_registration(task)
        if registration.ladder_name != task:
            lines += [f"{registration.description or task}: the levels of "
                      f"{registration.ladder_name} (`[{registration.ladder_name}.<level>]` "
                      "in the levels file), the same degradations of the same scripted "
                      "demonstrator; the success they give here is measured here.", ""]
        lines += ["| level | target | success (95% CI) | successes | mean return | "
                  "mean final distance (m) | steps to first success (n ever) | flawed | "
                  "degradation |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for row in (row for row in rows if row.task == task):
            measured = row.quality
            low, high = measured["success_ci95"]
            steps = measured["mean_steps_to_first_success"]
            steps_text = "-" if steps is None else f"{steps:.1f}"
            lines.append(
                f"| {row.level} | {row.target_success_rate:.2f} | "
                f"{measured['success_rate']:.3f} ({low:.3f}-{high:.3f}) | "
                f"{measured['successes']}/{measured['episodes']} | {measured['mean_return']:.2f} | "
                f"{measured['mean_final_distance_m']:.4f} | "
                f"{steps_text} ({measured['episodes_ever_successful']}) | "
                f"{measured['flawed_episodes']} | {_degradation_text(row)} |")
        lines.append("")
    verdict = monotonic_tasks(rows)
    lines += [
        "Success decreases strictly down the ladder: "
        + ", ".join(f"{task} {'yes' if ok else 'NO'}" for task, ok in verdict.items()) + ".",
        "",
        f"![Success rate and final distance per level]({figure_name})",
        "",
        "## Datasets",
        "",
        "| task | level | file | sha256 |",
        "|---|---|---|---|",
    ]
    lines += [f"| {row.task} | {row.level} | `{Path(row.dataset_path).name}` | "
              f"`{row.checksum}` |" for row in rows]
    lines += ["", "## Provenance", ""]
    for key, value in facts.items():
        text = json.dumps(value, sort_keys=True) if isinstance(value, dict | list) else value
        lines.append(f"- {key}: `{text}`")
    lines.append("")
    return "\n".join(lines)


def plot_quality(rows: Sequence[LevelRow], path: Path) -> Path:
    """Per task: success rate with its 95% interval and the target, and the mean
    final distance, per level (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    task_names = list(dict.fromkeys(row.task for row in rows))
    figure, axes = plt.subplots(2, len(task_names), figsize=(4.5 * len(task_names), 6.5),
                                squeeze=False, constrained_layout=True)
    for column, task in enumerate(task_names):
        task_rows = [row for row in rows if row.task == task]
        positions = range(len(task_rows))
        names = [row.level for row in task_rows]
        rates = [row.quality["success_rate"] for row in task_rows]
        errors = [[rate - row.quality["success_ci95"][0] for rate, row in zip(rates, task_rows,
                                                                               strict=True)],
                  [row.quality["success_ci95"][1] - rate for rate, row in zip(rates, task_rows,
                                                                               strict=True)]]
        top = axes[0][column]
        top.bar(positions, rates, yerr=errors, capsize=4, color="tab:blue", alpha=0.8,
                label="measured (95% CI)")
        top.scatter(positions, [row.target_success_rate for row in task_rows], marker="D",
                    s=30, color="tab:red", zorder=3, label="target")
        top.set_ylim(0, 1.05)
        top.set_xticks(list(positions), names)
        top.set_ylabel("success rate")
        top.set_title(f"{task} (n = {task_rows[0].quality['episodes']} per level)")
        top.legend(loc="upper right", fontsize=8)
        bottom = axes[1][column]
        bottom.bar(positions, [row.quality["mean_final_distance_m"] for row in task_rows],
                   color="tab:orange", alpha=0.8)
        bottom.axhline(0.05, color="black", linestyle="--", linewidth=1,
                       label="success radius 0.05 m")
        bottom.set_xticks(list(positions), names)
        bottom.set_ylabel("mean final distance (m)")
        bottom.legend(loc="upper left", fontsize=8)
    figure.savefig(path, dpi=110, format="png")
    plt.close(figure)
    return path


def report_provenance(command: str, episodes: int, seed: int, levels_path: Path,
                      wall_s: float, reused: int = 0,
                      task_names: Sequence[str] = ()) -> dict[str, Any]:
    """Where and how the report was made: the report's own facts beside the code version,
    package versions (with the packages the ``task_names``' envs come from, e.g.
    gymnasium_robotics) and host of ``benchmark.common.provenance``."""
    code = datasets.code_version()
    versions = datasets.package_versions()
    for task in task_names:
        versions.update(datasets.package_versions(task))
    return {
        "command": command,
        "generated_utc": provenance.utc_now(),
        "episodes_per_level": episodes,
        "root_seed": seed,
        "seeding": DEMO_SEEDING,
        "levels_file": _relative_to_repo(levels_path),
        "levels_file_sha256": hashlib.sha256(levels_path.read_bytes()).hexdigest(),
        "git_commit": code["git_commit"],
        "git_dirty": code["git_dirty"],
        "generator_sha256": code["generator_sha256"],
        "railbench": code["railbench"],
        "package_versions": dict(sorted(versions.items())),
        "host": provenance.host_info(),
        "wall_s": round(wall_s, 1),
        "datasets_reused_from_cache": reused,
    }


def write_quality_report(task_names: Sequence[str] | None = None, episodes: int = 200,
                         seed: int = 0, out_dir: str | Path = DEFAULT_OUT_DIR,
                         levels_path: str | Path | None = None, progress: bool = False,
                         command: str | None = None) -> ReportFiles:
    """Generate (or reuse) every dataset of the ladder and write ``quality.md``,
    ``quality.png`` and ``quality.json`` into ``out_dir`` (each atomically). ``task_names``
    None: :func:`report_tasks`."""
    task_names = report_tasks() if task_names is None else tuple(task_names)
    levels_file = Path(levels_path) if levels_path is not None else quality.DEFAULT_LEVELS_PATH
    quality.load_levels(levels_file)  # fail early, before any generation
    start = time.perf_counter()
    rows = collect_rows(task_names, episodes, seed, levels_file, progress)
    wall_s = time.perf_counter() - start
    command = command or shlex.join(sys.argv)
    facts = report_provenance(command, episodes, seed, levels_file, wall_s,
                              reused=sum(row.reused for row in rows), task_names=task_names)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figure = out / "quality.png"
    with atomic_output(figure) as temp_figure:
        plot_quality(rows, temp_figure)
    markdown = atomic_write_text(out / "quality.md", render_markdown(rows, facts, figure.name))
    table = atomic_write_text(out / "quality.json", json.dumps(
        {"provenance": facts,
         "rows": [dataclasses.asdict(row) | {"dataset_path": Path(row.dataset_path).name}
                  for row in rows]},
        indent=1, sort_keys=True) + "\n")
    return ReportFiles(markdown, figure, table, tuple(rows))


def _relative_to_repo(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(provenance.REPO_ROOT))
    except ValueError:
        return str(path)

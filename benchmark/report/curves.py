"""Learning curves and a per-run table, rebuilt from run directories (never typed in)."""

from __future__ import annotations

import dataclasses
import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from benchmark.common.fileio import atomic_output, atomic_write_bytes
from benchmark.core.evaluation import EvaluationRecord
from benchmark.run.directory import find_run_directories, read_curve, read_run_record, read_status

LAST_EVALUATIONS = 5
"""Evaluations averaged for the 'last-k mean' (single evaluations are noisy)."""


@dataclasses.dataclass(frozen=True)
class RunRecord:
    """One run directory, read back."""

    directory: Path
    spec: dict[str, Any]
    state: str
    records: list[EvaluationRecord]
    demonstrator_success: float | None
    in_grid: bool | None = None
    """Whether the study's index (``study.json`` at the root) lists this run: runs of an
    earlier identity of a cell stay on disk but out of the grid. None outside a study."""

    @property
    def label(self) -> str:
        level = self.spec.get("demo_level")
        return self.spec["method"] + (f" ({level} demos)" if level else "")

    @property
    def final_success(self) -> float:
        return self.records[-1].success_rate

    @property
    def final_episodes(self) -> int:
        """Test episodes of the final evaluation (some protocols play more at the end), from
        the spec (early records counted training episodes in their ``episodes`` field)."""
        return int(self.spec.get("eval_final_episodes") or self.spec.get("eval_episodes")
                   or self.records[-1].episodes)

    @property
    def last_mean_success(self) -> float:
        return float(np.mean([r.success_rate for r in self.records[-LAST_EVALUATIONS:]]))


def indexed_directories(root: Path) -> set[Path] | None:
    """The run directories ``root/study.json`` lists, or None if ``root`` is no study."""
    index = root / "study.json"
    if not index.exists():
        return None
    return {(root / run["directory"]).resolve()
            for run in json.loads(index.read_text()).get("runs", [])}


def load_runs(root: Path | str) -> list[RunRecord]:
    """Every run directory (a folder with run.json) under ``root``, sorted by path."""
    root = Path(root)
    indexed = indexed_directories(root)
    runs = []
    for directory in find_run_directories(root):
        data = read_run_record(directory)
        records = read_curve(directory)
        if not records:
            continue
        demos = data.get("demonstrations") or {}
        runs.append(RunRecord(directory, data["spec"], read_status(directory)["state"], records,
                              demos.get("success_rate"),
                              None if indexed is None else directory.resolve() in indexed))
    return runs


def _grid_cell(run: RunRecord) -> str:
    """The ``grid`` column: whether the study's grid holds the run (empty outside one)."""
    return "" if run.in_grid is None else ("yes" if run.in_grid else "no")


def _in_study(runs: list[RunRecord]) -> bool:
    """Whether the tables get a ``grid`` column (the runs are a study's)."""
    return any(run.in_grid is not None for run in runs)


def summary_markdown(runs: list[RunRecord], root: Path) -> str:
    """A table of every run: state, budget reached, final and last-k success, wall time."""
    grid = _in_study(runs)
    lines = [
        "| task | method | demos (demonstrator success) | seed | state | env steps "
        f"| final success | mean of last {LAST_EVALUATIONS} | wall (min) | directory |"
        + (" grid |" if grid else ""),
        "|---|---|---|---|---|---|---|---|---|---|" + ("---|" if grid else ""),
    ]
    for run in runs:
        level = run.spec.get("demo_level")
        demos = "none" if level is None else (
            f"{level} ({run.demonstrator_success:.2f})" if run.demonstrator_success is not None
            else level)
        last = run.records[-1]
        lines.append(
            f"| {run.spec['task']} | {run.spec['method']} | {demos} | {run.spec['seed']} "
            f"| {run.state} | {last.env_steps} / {run.spec['budget_env_steps']} "
            f"| {run.final_success:.2f} | {run.last_mean_success:.2f} | {last.wall_s / 60:.1f} "
            f"| `{run.directory.relative_to(root)}` |" + (f" {_grid_cell(run)} |" if grid else ""))
    return "\n".join(lines) + "\n"


def aggregate_markdown(runs: list[RunRecord]) -> str:
    """One row per (task, method, demos, budget, final evaluation's episodes) over its
    finished seeds: mean final and last-k success with their per-seed values, mean wall
    time. Runs of different protocols are never pooled."""
    groups: dict[tuple, list[RunRecord]] = defaultdict(list)
    for run in runs:
        if run.state == "done":
            key = (run.spec["task"], run.spec["method"], run.spec.get("demo_level") or "",
                   run.spec["budget_env_steps"], run.final_episodes, _grid_cell(run))
            groups[key].append(run)
    grid = _in_study(runs)
    lines = [
        "| task | method | demos (demonstrator success) | env steps | final episodes | seeds "
        f"| final success, mean (per seed) | mean of last {LAST_EVALUATIONS}, mean (per seed) "
        "| wall (min), mean |" + (" grid |" if grid else ""),
        "|---|---|---|---|---|---|---|---|---|" + ("---|" if grid else ""),
    ]
    for (task, method, level, budget, episodes, in_grid), group in sorted(groups.items()):
        demo = group[0].demonstrator_success
        demos = "none" if not level else (f"{level} ({demo:.2f})" if demo is not None else level)
        seeds = sorted(group, key=lambda r: r.spec["seed"])
        finals = ", ".join(f"{r.final_success:.2f}" for r in seeds)
        lasts = ", ".join(f"{r.last_mean_success:.2f}" for r in seeds)
        lines.append(
            f"| {task} | {method} | {demos} | {budget} | {episodes} | {len(group)} "
            f"| {np.mean([r.final_success for r in group]):.2f} ({finals}) "
            f"| {np.mean([r.last_mean_success for r in group]):.2f} ({lasts}) "
            f"| {np.mean([r.records[-1].wall_s for r in group]) / 60:.1f} |"
            + (f" {in_grid} |" if grid else ""))
    return "\n".join(lines) + "\n\n" + core_hours_sentence(runs) + "\n"


def core_hours_sentence(runs: list[RunRecord]) -> str:
    """What the finished runs cost: their wall time summed, each run on one core (a resumed
    run's wall counts every segment; the study's grid alone where there is one)."""
    done = [run for run in runs if run.state == "done" and run.in_grid is not False]
    hours = sum(run.records[-1].wall_s for run in done) / 3600
    where = " in the study's grid" if _in_study(runs) else ""
    return (f"Measured cost: {hours:.2f} core-hours, the wall time of the {len(done)} "
            f"finished run(s){where}, one core each.")


def plot_curves(runs: list[RunRecord], path: Path) -> Path:
    """Success vs env steps of the finished runs, one panel per task and budget: mean over
    seeds with the min-max band; dashed lines mark the demonstrators' own success; methods
    without env steps (bc) are dotted horizontal lines in every panel of their task."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [run for run in runs if run.state == "done"]  # unfinished ones would cut the mean
    panels: dict[tuple[str, int], dict[str, list[RunRecord]]] = defaultdict(
        lambda: defaultdict(list))
    budgets = {(r.spec["task"], r.spec["budget_env_steps"]) for r in runs
               if r.spec["budget_env_steps"] > 0}
    for run in runs:
        task, budget = run.spec["task"], run.spec["budget_env_steps"]
        for key in ([(task, budget)] if budget > 0 else
                    [k for k in budgets if k[0] == task] or [(task, 0)]):
            panels[key][run.label].append(run)
    fig, axes = plt.subplots(1, max(1, len(panels)), figsize=(7 * max(1, len(panels)), 4.5),
                             squeeze=False)
    for axis, ((task, budget), groups) in zip(axes[0], sorted(panels.items()), strict=False):
        for index, (label, group) in enumerate(sorted(groups.items())):
            color = f"C{index}"
            if all(rec.env_steps == 0 for r in group for rec in r.records):
                # No env interaction (bc): its success is a horizontal line.
                mean = float(np.mean([r.final_success for r in group]))
                axis.axhline(mean, color=color, linestyle=":", linewidth=2,
                             label=f"{label}, {len(group)} seed(s), no env steps")
                continue
            steps = min(len(r.records) for r in group)
            x = np.array([r.env_steps for r in group[0].records[:steps]])
            y = np.array([[rec.success_rate for rec in r.records[:steps]] for r in group])
            axis.plot(x, y.mean(axis=0), color=color, label=f"{label}, {len(group)} seed(s)")
            if len(group) > 1:
                axis.fill_between(x, y.min(axis=0), y.max(axis=0), color=color, alpha=0.2)
            demo = group[0].demonstrator_success
            if demo is not None:
                axis.axhline(demo, color=color, linestyle="--", linewidth=1)
        axis.set(title=f"{task}, {budget} env steps (dashed: demonstrator's success)",
                 xlabel="env steps",
                 ylabel="success rate", ylim=(-0.02, 1.02))
        axis.legend(fontsize=8)
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return path


def write_summary(root: Path | str, out: Path | str | None = None) -> tuple[Path, Path]:
    """``OUT/summary.md`` and ``OUT/curves.png`` (``out`` defaults to ``root``) from the run
    directories under ``root``."""
    root = Path(root)
    out = root if out is None else Path(out)
    runs = load_runs(root)
    if not runs:
        raise ValueError(f"{root}: no run directories with evaluation records")
    command = f"railbench runs summary {root.as_posix()} --out {out.as_posix()}"
    text = ("# Training runs\n\nRebuilt from the run directories below by "
            f"`{command}`"
            + (f" (directories relative to `{root.as_posix()}`)" if out != root else "")
            + "; each directory's run.json holds the spec, "
            "the method config, the demonstrations' measured quality and the provenance "
            "(command, commit, versions, host)."
            + (" `grid`: whether the study's grid (`study.json`) holds the run; a run marked "
               "`no` was recorded under an earlier identity of its cell (another config or "
               "protocol), is kept because it was cited, and is not counted by `railbench "
               "results build` or the paper's tables."
               if _in_study(runs) else "")
            + "\n\n## By method (finished runs)\n\n"
            + aggregate_markdown(runs) + "\n## Every run\n\n" + summary_markdown(runs, root)
            + "\n![curves](curves.png)\n")
    summary = out / "summary.md"
    atomic_write_bytes(summary, text.encode())
    return summary, plot_curves(runs, out / "curves.png")

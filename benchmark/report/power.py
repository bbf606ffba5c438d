"""The power plan: how many seeds per side each undecided comparison needs, fixed before
those seeds run.

For every comparison that the 3-seed grid leaves ``inconclusive`` (its 95% interval
straddles 0, or the robustness margin, and an equivalence margin), the plan estimates the
seeds per side at which the interval would be expected to decide: clear its threshold, or
fit inside +-m (the equivalence margin of :mod:`benchmark.report.claims`), whichever comes
first. The rule (:data:`PLAN_RULE`, printed with the plan):

- The difference is the observed IQM difference d (in rail's favour), taken as it is: the
  plan asks how wide the interval will be, not whether d will move.
- The expected half-width at n seeds per side is ``1.96 sqrt(sum_i (s_x,i^2 + s_y,i^2) / n)
  / k`` over the comparison's k cells (strata), with s the seed-to-seed standard deviation
  of each side in each cell (ddof 1). Three seeds say little about a spread, so each s is
  floored at the pooled standard deviation of its method family (rail and its ablations;
  each baseline alone) over that family's cells on the same task and metric.
- n runs from 4 to :data:`MAX_SEEDS`; the first n whose half-width h satisfies
  ``|d - threshold| > h`` (it clears the threshold) or ``|d| + h <= m`` (equivalent) is the
  plan. None does: "undecidable within 10 seeds", and the comparison gets no seeds.
- A cell's planned seeds are the most any comparison it is in needs; the price is the
  new runs' count times the mean wall time of the cell's finished runs (one core each).
- Over :data:`BUDGET_CORE_HOURS`, comparisons join in :data:`PRIORITY` order while the
  price stays within it; the others are deferred, said so.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd

from benchmark.report.cells import Cell, CellKey, task_sort_key
from benchmark.report.claims import (
    AT_RAILS_BUDGET,
    BC_CLAIM,
    CLAIM_METRICS,
    EXPERT,
    GAIL_CLAIM,
    INCONCLUSIVE,
    METHOD,
    MIN_SEEDS,
    ROBUSTNESS_MARGIN,
    at_rails_budget,
    comparison_verdict,
    equivalence_margin,
)
from benchmark.report.stats import Interval, difference_interval, keyed_generator, settled
from benchmark.report.tables import (
    RAIL_FAMILY_PREFIX,
    Table,
    compare,
    metric_interval,
    metric_number,
)

Z = 1.96
MAX_SEEDS = 10
BUDGET_CORE_HOURS = 15.0
COMPARISONS: tuple[tuple[str, str, str], ...] = (
    ("c", "the variable reward (VR) helps", "rail-fixed-w"),
    ("a", "robust to the quality of the demonstrations", "rail, expert"),
    ("h", "beats ddpg-her-bc", "ddpg-her-bc"),
    ("e", GAIL_CLAIM, "gail"),
    ("c", "the variable reward (VR) helps", "rail-no-vr"),
    ("c2", "the discriminator's imitation reward helps", "rail-no-disc"),
    ("d", "the hindsight copy (HC) helps", "rail-no-hc"),
    ("f", BC_CLAIM, "bc"),
)
"""The comparisons a plan considers, (claim key, claim, control)."""
H_METRICS = ("final_success", "auc")
"""(h), ours, is judged on final success and auc (as in the tuned study's table)."""
PLAN_RULE = (
    f"Planned n: the first n of 4..{MAX_SEEDS} seeds per side at which the expected 95% "
    f"half-width h = {Z} sqrt(sum over the k cells of (s_rail^2 + s_control^2) / n) / k lets "
    "the observed difference d decide: |d - threshold| > h (it clears 0, or -0.10 for (a)) "
    "or |d| + h <= m (equivalent, m of the equivalence rule); s: each side's seed-to-seed SD "
    "in the cell, floored at its method family's pooled SD on that task and metric (rail and "
    "its ablations are one family, each baseline its own); none: undecidable within "
    f"{MAX_SEEDS} seeds, and no seeds are planned. A cell runs the most seeds any of its "
    "comparisons plans; price: its new runs times the mean wall time of its finished runs. "
    f"Over {BUDGET_CORE_HOURS:g} core-hours, comparisons join in the order (c) v rail-fixed-w, "
    "(a), (h) on PickAndPlace, (e) on PickAndPlace, the rest, while the price fits.")


@dataclasses.dataclass(frozen=True)
class Planned:
    """One undecided comparison and its plan."""

    key: str
    claim: str
    control: str
    metric: str
    scope: str
    """The tasks judged (``Push + PickAndPlace`` pooled, or one task; (a): task/level)."""
    pairs: tuple[tuple[CellKey, CellKey], ...]
    """(rail's cell, the control's cell) per stratum."""
    interval: Interval
    """The 3-seed difference in rail's favour (point: d)."""
    spread: float
    """The root mean square of the floored SDs used (one number to print)."""
    threshold: float
    margin: float | None
    n: int | None
    """Planned seeds per side (None: undecidable within :data:`MAX_SEEDS`)."""
    half_width: float
    """Expected half-width at ``n`` (at :data:`MAX_SEEDS` when undecidable)."""
    decides_by: str

    @property
    def label(self) -> str:
        return f"({self.key}) rail v {self.control}"


def expected_half_width(sds_x: Sequence[float], sds_y: Sequence[float], n: int) -> float:
    """The normal-theory 95% half-width of the difference of two pooled means over
    ``len(sds_x)`` strata with ``n`` values per side in each (see module doc)."""
    k = len(sds_x)
    return Z * math.sqrt(sum(a * a + b * b for a, b in zip(sds_x, sds_y, strict=True)) / n) / k


def plan_seeds(difference: float, sds_x: Sequence[float], sds_y: Sequence[float], *,
               threshold: float = 0.0, margin: float | None = None,
               max_seeds: int = MAX_SEEDS) -> tuple[int | None, float, str]:
    """(n, expected half-width, how it decides) by :data:`PLAN_RULE`."""
    for n in range(MIN_SEEDS + 1, max_seeds + 1):
        h = expected_half_width(sds_x, sds_y, n)
        if abs(difference - threshold) > h:
            return n, h, f"clears {threshold:+.2f}" if threshold else "clears 0"
        if margin is not None and abs(difference) + h <= margin:
            return n, h, "equivalent"
    return None, expected_half_width(sds_x, sds_y, max_seeds), \
        f"undecidable within {max_seeds} seeds"


def _family(method: str) -> str:
    return RAIL_FAMILY_PREFIX if method.startswith(RAIL_FAMILY_PREFIX) else method


def family_sds(cells: Mapping[CellKey, Cell], metric: str) -> dict[tuple[str, str], float]:
    """(task, family) -> the pooled seed-to-seed SD (root mean variance, ddof 1) of the
    family's cells of 2 or more seeds on ``metric``."""
    variances: dict[tuple[str, str], list[float]] = {}
    for (task, method, _), cell in cells.items():
        if cell.runs >= 2:
            values = cell.values(metric)
            variances.setdefault((task, _family(method)), []).append(float(np.var(values, ddof=1)))
    return {key: math.sqrt(sum(v) / len(v)) for key, v in variances.items()}


def floored_sd(cell: Cell, metric: str, pooled: Mapping[tuple[str, str], float]) -> float:
    own = float(np.std(cell.values(metric), ddof=1)) if cell.runs >= 2 else 0.0
    return max(own, pooled.get((cell.task, _family(cell.method)), 0.0))


def _scopes(cells: Mapping[CellKey, Cell]) -> list[tuple[str, dict[CellKey, Cell]]]:
    tasks = sorted({t for t, _, _ in cells}, key=task_sort_key)
    scopes = [(" + ".join(tasks), dict(cells))]
    if len(tasks) > 1:
        scopes += [(task, {k: c for k, c in cells.items() if k[0] == task}) for task in tasks]
    return scopes


def _metrics(key: str) -> tuple[str, ...]:
    return H_METRICS if key == "h" else CLAIM_METRICS[key]


def undecided(cells: Mapping[CellKey, Cell], *, seed: int, reps: int) -> list[Planned]:
    """Every comparison of :data:`COMPARISONS` the cells leave inconclusive on its
    interval (not for want of seeds or runs), planned by :data:`PLAN_RULE`."""
    plans: list[Planned] = []
    for key, claim, control in COMPARISONS:
        for metric in _metrics(key):
            if key == "a":
                plans += _undecided_robustness(cells, metric, claim, seed=seed, reps=reps)
                continue
            for scope, scoped in _scopes(cells):
                plans += _undecided_comparison(scoped, scope, key, claim, control, metric,
                                               seed=seed, reps=reps)
    return plans


def _undecided_comparison(cells: Mapping[CellKey, Cell], scope: str, key: str, claim: str,
                          control: str, metric: str, *, seed: int, reps: int) -> list[Planned]:
    own, control_metric = metric, None
    if metric == AT_RAILS_BUDGET:
        own, control_metric = "final_success", at_rails_budget(cells, control)
        if control_metric is None:
            return []
    comparison = compare(cells, METHOD, control, seed=seed, reps=reps, metric=own,
                         control_metric=control_metric)
    if comparison.iqm_difference is None or comparison.min_seeds < MIN_SEEDS:
        return []
    if comparison_verdict(comparison, True).verdict != INCONCLUSIVE:
        return []
    pooled_x, pooled_y = family_sds(cells, own), family_sds(cells, control_metric or own)
    sds_x = [floored_sd(a, own, pooled_x) for a, _ in comparison.cells]
    sds_y = [floored_sd(b, control_metric or own, pooled_y) for _, b in comparison.cells]
    margin = equivalence_margin(metric)
    interval = comparison.iqm_difference
    n, h, how = plan_seeds(interval.point, sds_x, sds_y, margin=margin)
    return [Planned(key, claim, control, metric, scope,
                    tuple((a.key, b.key) for a, b in comparison.cells), interval,
                    _rms([*sds_x, *sds_y]), 0.0, margin, n, h, how)]


def _undecided_robustness(cells: Mapping[CellKey, Cell], metric: str, claim: str, *,
                          seed: int, reps: int) -> list[Planned]:
    plans = []
    key = "robust" if metric == "final_success" else f"robust-{metric}"
    for (task, method, level), cell in cells.items():
        expert = cells.get((task, METHOD, EXPERT))
        if method != METHOD or level == EXPERT or expert is None:
            continue
        if min(cell.runs, expert.runs) < MIN_SEEDS:
            continue
        interval = difference_interval([cell.values(metric)], [expert.values(metric)], "iqm",
                                       reps=reps, rng=keyed_generator(seed, key, task, level))
        ends = settled(interval)
        if not ends.low <= -ROBUSTNESS_MARGIN <= ends.high:
            continue
        pooled = family_sds(cells, metric)
        sds_x, sds_y = [floored_sd(cell, metric, pooled)], [floored_sd(expert, metric, pooled)]
        n, h, how = plan_seeds(interval.point, sds_x, sds_y, threshold=-ROBUSTNESS_MARGIN)
        plans.append(Planned("a", claim, "rail, expert", metric, f"{task}/{level}",
                             ((cell.key, expert.key),), interval, _rms([*sds_x, *sds_y]),
                             -ROBUSTNESS_MARGIN, None, n, h, how))
    return plans


def _rms(values: Sequence[float]) -> float:
    return math.sqrt(sum(v * v for v in values) / len(values))


def priority(plan: Planned) -> int:
    """The issue's order: (c) v rail-fixed-w, (a), (h) on PickAndPlace, (e) on
    PickAndPlace, then the rest."""
    if plan.key == "c" and plan.control == "rail-fixed-w":
        return 0
    if plan.key == "a":
        return 1
    if plan.key == "h" and plan.scope == "PickAndPlace":
        return 2
    if plan.key == "e" and plan.scope == "PickAndPlace":
        return 3
    return 4


PRIORITY = "(c) v rail-fixed-w, (a), (h) on PickAndPlace, (e) on PickAndPlace, the rest"


def cell_hours(results: pd.DataFrame) -> dict[CellKey, float]:
    """Mean wall hours of each cell's finished runs (their last record's wall time)."""
    done = results[results["run_state"] == "done"]
    last = done.sort_values("env_steps").groupby(
        ["task", "method", "demo_level", "seed"], dropna=False)["wall_s"].last().reset_index()
    last["demo_level"] = last["demo_level"].fillna("none")
    means = last.groupby(["task", "method", "demo_level"])["wall_s"].mean() / 3600
    return {key: float(value) for key, value in means.items()}


@dataclasses.dataclass(frozen=True)
class Plan:
    """The whole plan: each comparison's n, the seeds per cell, the price."""

    comparisons: tuple[Planned, ...]
    seeds: dict[CellKey, int]
    """Seeds per side each planned cell runs in all (3 already run)."""
    core_hours: float
    deferred: tuple[Planned, ...]
    """Decidable comparisons left out by the budget."""
    marginal_hours: dict[int, float]
    """Index in ``comparisons`` -> the core-hours it added when it joined."""


def make_plan(plans: Sequence[Planned], hours: Mapping[CellKey, float],
              budget: float = BUDGET_CORE_HOURS) -> Plan:
    """Seeds per cell and the price; over ``budget``, comparisons join by :func:`priority`
    while the price fits (see module doc)."""
    ordered = sorted(plans, key=priority)
    seeds: dict[CellKey, int] = {}
    joined, deferred, marginal = [], [], {}

    def price(of: Mapping[CellKey, int]) -> float:
        return sum((n - MIN_SEEDS) * hours.get(cell, 0.0) for cell, n in of.items())

    total_if_all = price(_cell_seeds([p for p in ordered if p.n is not None]))
    for plan in ordered:
        if plan.n is None:
            joined.append(plan)
            continue
        trial = dict(seeds)
        for pair in plan.pairs:
            for cell in pair:
                trial[cell] = max(trial.get(cell, MIN_SEEDS), plan.n)
        added = price(trial) - price(seeds)
        if total_if_all > budget and price(trial) > budget:
            deferred.append(plan)
            continue
        marginal[len(joined)] = added
        seeds = trial
        joined.append(plan)
    return Plan(tuple(joined), seeds, price(seeds), tuple(deferred), marginal)


def _cell_seeds(plans: Sequence[Planned]) -> dict[CellKey, int]:
    seeds: dict[CellKey, int] = {}
    for plan in plans:
        for pair in plan.pairs:
            for cell in pair:
                seeds[cell] = max(seeds.get(cell, MIN_SEEDS), plan.n or MIN_SEEDS)
    return seeds


def plan_table(plan: Plan) -> Table:
    rows = []
    for index, item in enumerate(plan.comparisons):
        rows.append((item.label, item.scope, item.metric, _interval_text(item),
                     metric_number(_metric(item), item.spread),
                     str(item.n) if item.n is not None else "-",
                     metric_number(_metric(item), item.half_width),
                     item.decides_by,
                     f"{plan.marginal_hours[index]:.2f}" if index in plan.marginal_hours
                     else "-"))
    for item in plan.deferred:
        rows.append((item.label, item.scope, item.metric, _interval_text(item),
                     metric_number(_metric(item), item.spread), str(item.n),
                     metric_number(_metric(item), item.half_width),
                     f"deferred: over the {BUDGET_CORE_HOURS:g} core-hour budget", "-"))
    notes = (PLAN_RULE, f"In all: {sum(n - MIN_SEEDS for n in plan.seeds.values())} new runs "
             f"over {len(plan.seeds)} cells, about {plan.core_hours:.1f} core-hours at the "
             "record's speeds.")
    return Table("Power plan: the undecided comparisons of the 3-seed grid",
                 ("comparison", "tasks", "metric", "difference at 3 seeds [95% CI]",
                  "seed SD (floored, RMS)", "planned n per side", "expected half-width at n",
                  "decides by", "core-hours added"), tuple(rows), notes)


def _interval_text(item: Planned) -> str:
    return metric_interval(_metric(item), item.interval, signed=True)


def _metric(item: Planned) -> str:
    return "final_success" if item.metric == AT_RAILS_BUDGET else item.metric


PLAN_SCHEMA_VERSION = 1


def _planned_record(item: Planned) -> dict[str, object]:
    return {"label": item.label, "key": item.key, "claim": item.claim,
            "control": item.control, "metric": item.metric, "scope": item.scope,
            "pairs": [[list(a), list(b)] for a, b in item.pairs],
            "interval_at_3_seeds": dataclasses.asdict(item.interval), "spread": item.spread,
            "threshold": item.threshold, "margin": item.margin, "n": item.n,
            "expected_half_width": item.half_width, "decides_by": item.decides_by}


def plan_json(plan: Plan) -> str:
    """``power_plan.json``: the plan as data, for the judgement at each planned n (which
    comparisons, their cells and n; the seeds per cell; the price). The table says the
    same for readers."""
    import json

    record = {
        "schema_version": PLAN_SCHEMA_VERSION, "rule": PLAN_RULE,
        "comparisons": [_planned_record(item) for item in plan.comparisons],
        "deferred": [_planned_record(item) for item in plan.deferred],
        "seeds_per_cell": {"/".join(cell): n for cell, n in sorted(plan.seeds.items())},
        "core_hours": plan.core_hours,
    }
    return json.dumps(record, indent=1, sort_keys=True) + "\n"


def plan_spec_toml(plan: Plan, base: str = "reduced") -> str:
    """``ablations/power.toml``: the base profile's protocol, each planned cell at seeds
    3..n-1 (``seeds_per_cell``), so its runs have the ids the base grid would give them."""
    from benchmark.study.spec import load_study_spec, resolve_spec_path, study_spec_toml

    spec = load_study_spec(resolve_spec_path(base))
    cells: dict[str, dict[str, tuple[int, ...]]] = {}
    for (task, method, level), n in sorted(plan.seeds.items()):
        if n > MIN_SEEDS:
            name = f"{task}/{level}" if level != "none" else task
            cells.setdefault(method, {})[name] = tuple(range(MIN_SEEDS, n))
    methods = {method: dataclasses.replace(spec.methods[method], seeds_per_cell=seeds,
                                           demo_levels=None, demo_levels_per_task={},
                                           tasks=None)
               for method, seeds in cells.items()}
    power = dataclasses.replace(spec, name="power", methods=methods,
                       description=f"The power plan's extra seeds (3..n-1) of the {spec.name} "
                                   "grid's undecided comparisons (paper/tables/power_plan.md).")
    header = (f"The power plan (issue 41): the extra seeds of the cells whose comparisons the\n"
              f"3-seed {spec.name} grid leaves undecided, written by `python -m\n"
              f"benchmark.report.power` before any of them runs, at the {spec.name} protocol\n"
              f"(the same run ids as the {spec.name} grid's would be). The rule and each\n"
              f"comparison's n: paper/tables/power_plan.md. {len(plan.seeds)} cells, about\n"
              f"{plan.core_hours:.1f} core-hours at the record's speeds.")
    return study_spec_toml(power, header)


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    """Write the plan's table and spec from a complete 3-seed grid (refused otherwise:
    a plan on part of the grid would be made again when the rest lands)."""
    import argparse
    from pathlib import Path

    from benchmark.common.fileio import atomic_write_text
    from benchmark.report.paper import provenance, read_inputs, write_tables
    from benchmark.report.stats import DEFAULT_REPS

    parser = argparse.ArgumentParser(prog=prog, description=main.__doc__)
    parser.add_argument("--results", type=Path,
                        default=Path("results/studies/reduced/results.parquet"))
    parser.add_argument("--profile", default="reduced", help="the grid's spec (its protocol)")
    parser.add_argument("--out", type=Path, default=Path("runs/power"),
                        help="folder of power_plan.md/.tex/.json and power.toml (default: "
                             "runs/power;"
                             " the committed plan: paper/tables and ablations)")
    parser.add_argument("--spec-out", type=Path, default=None,
                        help="the spec's path (default: OUT/power.toml)")
    parser.add_argument("--allow-incomplete", action="store_true",
                        help="plan on a grid that lacks cells or seeds (a preview, not a plan)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--reps", type=int, default=DEFAULT_REPS)
    args = parser.parse_args(argv)
    inputs = read_inputs(args.results, spec=args.profile)
    def seeds(key: CellKey) -> int:
        return inputs.cells[key].runs if key in inputs.cells else 0

    short = [f"{'/'.join(map(str, key))} ({seeds(key)})" for key in inputs.grid
             if key not in inputs.cells or inputs.cells[key].runs < MIN_SEEDS]
    if short and not args.allow_incomplete:
        raise SystemExit(f"{args.results}: the grid is not complete: {len(short)} cells have "
                         f"fewer than {MIN_SEEDS} finished seeds ({', '.join(short[:6])}"
                         f"{', ...' if len(short) > 6 else ''}); plan when it is")
    plan = make_plan(undecided(inputs.cells, seed=args.seed, reps=args.reps),
                     cell_hours(inputs.results))
    lines = provenance(inputs, seed=args.seed, reps=args.reps,
                       command="python -m benchmark.report.power", bands=False)
    for path in write_tables(args.out / "power_plan", "Power plan", lines, [plan_table(plan)]):
        print(path)
    print(atomic_write_text(args.out / "power_plan.json", plan_json(plan)))
    print(atomic_write_text(args.spec_out or args.out / "power.toml",
                            plan_spec_toml(plan, args.profile)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

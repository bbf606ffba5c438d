"""The paper's claims, each judged on our runs by a rule stated beside its verdict.

The claims are read from the paper's abstract and highlights (its full text is not
available): RAIL (a) is robust to the quality of the demonstrations, (b) outperforms a
sub-optimal demonstrator by a large margin, (c) gains from its variable reward (VR) and (d)
from its hindsight copy (HC), (e) beats GAIL and (f) BC, (g) converges. Claim (c2), the
discriminator's part, is ours: it makes the "adversarial" in RAIL a claim that can fail.

Each claim is judged on the quantity the paper names (:data:`CLAIM_METRICS`): the hindsight
copy is "designed to speed up the learning" and the discriminator is ours, so (c2) and (d)
are judged on learning speed (``auc``, ``steps_to_0.8``) as well as final success; (c), VR
letting the agent outperform the demonstrator, on final success and ``auc``; (e) "sample-
efficiently" at equal env steps (GAIL's success at rail's budget) beside final v final.
Every metric comes from :mod:`benchmark.report.metrics` and every statistic from
:mod:`benchmark.report.stats`; a claim judged on two metrics has a row and a verdict per
metric, never one merged word. A verdict is ``supported``, ``not supported``,
``equivalent`` (a comparison whose interval holds 0 within a fixed margin,
:func:`equivalence_rule`) or ``inconclusive`` (with the reason), and the rule that gave
it (worded once, by :func:`comparison_rule`, :func:`robustness_rule`, :func:`margin_rule` and
:data:`CONVERGENCE_RULE`) is printed beside it. A claim whose control has no runs is
``inconclusive (no runs of X)``, never silently dropped. Each claim is judged on the cells
of all tasks pooled (strata are task x demo level) and, when there are several tasks, on
each task alone: a pooled verdict could hide a task where the claim fails.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd

from benchmark.report.cells import (
    DONE,
    Cell,
    CellKey,
    cell_curves,
    check_columns,
    level_label,
    task_sort_key,
)
from benchmark.report.metrics import get_metric
from benchmark.report.stats import (
    Interval,
    difference_interval,
    interval_estimate,
    keyed_generator,
    settled,
)
from benchmark.report.tables import (
    METRIC_NOTE,
    Comparison,
    Table,
    compare,
    metric_interval,
    metric_number,
    number,
    with_interval,
)

SUPPORTED = "supported"
NOT_SUPPORTED = "not supported"
EQUIVALENT = "equivalent"
INCONCLUSIVE = "inconclusive"
METHOD = "rail"
EXPERT = "expert"
MIN_SEEDS = 3
"""Below this many seeds in a cell, a verdict is inconclusive whatever the interval says:
a bootstrap over two seeds knows nothing of the spread."""
ROBUSTNESS_MARGIN = 0.10
"""Claim (a): the largest drop in success from expert demos that still counts as robust."""
LARGE_MARGIN = 0.20
"""Claim (b): a 'large margin' over the demonstrator's own success."""
PLATEAU_MARGIN = 0.10
"""Claim (g): the largest change of success between the last two windows of evaluations
that still counts as converged."""
PLATEAU_WINDOW = 5
"""Claim (g): evaluations per window."""
CONVERGENCE_COLUMNS = ("diag_d_expert", "diag_d_agent", "diag_imitation_weight",
                       "diag_critic_loss", "diag_discriminator_loss", "diag_q_mean")

SUCCESS_EQUIVALENCE_MARGIN = 0.05
"""A comparison on a success-valued metric (``final_success``, ``auc``, ``success_at_*``)
whose interval lies within +-this is *equivalent*: the two differ by no more than it.
Fixed (issue 41) before any run it judges."""
STEPS_EQUIVALENCE_MARGIN = 10_000
"""The equivalence margin of a ``steps_to_*`` comparison, in env steps."""

FINAL = "final_success"
AUC = "auc"
STEPS = "steps_to_0.8"
CLAIM_METRICS: dict[str, tuple[str, ...]] = {
    "a": (FINAL, AUC), "b": (FINAL, AUC), "c": (FINAL, AUC), "c2": (AUC, STEPS, FINAL),
    "d": (AUC, STEPS, FINAL), "e": (FINAL, "success at rail's budget"), "f": (FINAL,),
    "g": (FINAL,),
}
"""The metrics each claim is judged on, in the order its rows are printed (fixed before
the tables were rebuilt on them)."""
AT_RAILS_BUDGET = "success at rail's budget"
"""(e) at equal env steps: rail's final success against X's success at rail's budget."""
GAIL_CLAIM = "beats GAIL (the paper: sample-efficiently)"
BC_CLAIM = "beats BC"
"""The wording of claims (e) and (f), shared with the tuned study's table
(:mod:`benchmark.report.tuned`), which judges them again."""


def equivalence_margin(metric: str = FINAL) -> float:
    """The margin m of the equivalence verdict on ``metric``: env steps for a
    ``steps_to_*`` metric, a success fraction for every other (all success-valued)."""
    return STEPS_EQUIVALENCE_MARGIN if _counts_steps(metric) else SUCCESS_EQUIVALENCE_MARGIN


def _counts_steps(metric: str) -> bool:
    return metric != AT_RAILS_BUDGET and get_metric(metric).censored


def _margin_text(metric: str) -> str:
    margin = equivalence_margin(metric)
    return (f"+-{margin // 1000:.0f}k env steps" if _counts_steps(metric)
            else f"+-{margin:.2f}")


def equivalence_rule(metric: str = FINAL) -> str:
    """The equivalence rule's words on ``metric`` (the one place they are written)."""
    return (f"equivalent if it contains 0 and lies within {_margin_text(metric)} (ends "
            f"included): the two differ by no more than that")


def comparison_rule(metric: str = FINAL) -> str:
    """The comparison rule on ``metric``, with X for the control."""
    if metric == AT_RAILS_BUDGET:
        difference = "IQM(rail's final success) - IQM(X's success at rail's budget)"
    elif get_metric(metric).higher_is_better:
        difference = f"IQM(rail) - IQM(X) of {metric}"
    else:
        difference = f"IQM(X) - IQM(rail) of {metric} (env steps rail saves)"
    return (f"supported if the 95% CI of {difference} over the cells both ran lies above 0; "
            f"not supported if it lies below 0; {equivalence_rule(metric)}; inconclusive "
            f"otherwise (the CI straddles 0 and a margin), or when a cell has fewer than "
            f"{MIN_SEEDS} seeds of either")


COMPARISON_RULE = comparison_rule(FINAL)
SEVERAL_CONTROLS_RULE = ("judged against each control by the comparison rule; supported if "
                         "supported against every control; equivalent if equivalent to "
                         "every control; not supported if not supported against any; "
                         "inconclusive otherwise (a control without runs leaves it "
                         "inconclusive), naming each control's verdict")


def robustness_rule(metric: str = FINAL) -> str:
    return (f"for each level below expert, the 95% CI of IQM(rail at that level) - "
            f"IQM(rail, expert) of {metric} on the same task: supported if every CI lies "
            f"above -{ROBUSTNESS_MARGIN:.2f}; not supported if any lies below "
            f"-{ROBUSTNESS_MARGIN:.2f}; inconclusive otherwise, without expert and "
            f"lower-level cells, or with fewer than {MIN_SEEDS} seeds in one")


def margin_rule(metric: str = FINAL) -> str:
    return (f"for each level below expert, the 95% CI of IQM(rail's {metric}) minus the "
            f"demonstrations' measured success: supported if every CI lies above "
            f"{LARGE_MARGIN:.2f}; not supported if any lies below {LARGE_MARGIN:.2f}; "
            f"inconclusive otherwise or with fewer than {MIN_SEEDS} seeds in a cell; the "
            f"verdict at each level is printed in the evidence")


ROBUSTNESS_RULE = robustness_rule(FINAL)
MARGIN_RULE = margin_rule(FINAL)
CONVERGENCE_RULE = (f"over rail's finished runs: not supported if a diagnostic turns "
                    f"non-finite after its first record, or mean Q exceeds "
                    f"diag_q_upper_bound where recorded; else, with d = mean success of "
                    f"the last {PLATEAU_WINDOW} "
                    f"evaluations - mean of the {PLATEAU_WINDOW} before per run, and the "
                    f"95% CI of the mean d over cells: supported if it lies within "
                    f"+-{PLATEAU_MARGIN:.2f}; not supported if it lies outside it; "
                    f"inconclusive otherwise, with failed rail runs, or with fewer than "
                    f"{MIN_SEEDS} seeds in a cell")


@dataclasses.dataclass(frozen=True)
class Verdict:
    verdict: str
    """``supported``, ``not supported`` or ``inconclusive``."""
    reason: str = ""

    def __str__(self) -> str:
        return f"{self.verdict} ({self.reason})" if self.reason else self.verdict


@dataclasses.dataclass(frozen=True)
class ClaimResult:
    key: str
    claim: str
    control: str
    """What the claim is measured against."""
    evidence: str
    """Which cells, which statistic, its value and interval."""
    rule: str
    verdict: Verdict
    tasks: str = ""
    """The tasks whose cells were judged (``Push + PickAndPlace`` when pooled)."""
    metric: str = FINAL
    """The metric the verdict is computed on."""
    judged_tasks: tuple[str, ...] = ()
    """The tasks of the cells the verdict rests on (empty: all of ``tasks``); a pooled
    verdict resting on fewer tasks says so in the verdict matrix."""
    note: str = ""
    """A few words the verdict matrix prints beside the verdict (what a reader of the bare
    word would miss: a control with no runs, a level where the claim fails)."""


# --- verdict rules ------------------------------------------------------------------------


def interval_verdict(interval: Interval, threshold: float = 0.0) -> Verdict:
    """Supported if the interval lies above ``threshold``, not supported if below it (ends
    :func:`~benchmark.report.stats.settled`)."""
    interval = settled(interval)
    if interval.low > threshold:
        return Verdict(SUPPORTED)
    if interval.high < threshold:
        return Verdict(NOT_SUPPORTED)
    return Verdict(INCONCLUSIVE, f"the CI contains {number(threshold)}")


def comparison_verdict(comparison: Comparison, has_runs: bool) -> Verdict:
    """:data:`COMPARISON_RULE`: an interval that clears 0 decides the direction; one that
    holds 0 but lies within the equivalence margin (:func:`equivalence_margin`) is
    ``equivalent``; only an interval that straddles a margin stays ``inconclusive``."""
    if not has_runs:
        return Verdict(INCONCLUSIVE, f"no runs of {comparison.control}")
    if comparison.iqm_difference is None:
        return Verdict(INCONCLUSIVE, f"no cell where both {comparison.method} and "
                                     f"{comparison.control} ran")
    if comparison.min_seeds < MIN_SEEDS:
        return Verdict(INCONCLUSIVE, f"fewer than {MIN_SEEDS} seeds per cell of "
                                     f"{comparison.method} v {comparison.control}")
    verdict = interval_verdict(comparison.iqm_difference)
    if verdict.verdict != INCONCLUSIVE:
        return verdict
    interval, margin = settled(comparison.iqm_difference), equivalence_margin(comparison.metric)
    if -margin <= interval.low and interval.high <= margin:
        return Verdict(EQUIVALENT, f"within {_margin_text(comparison.metric)}")
    return Verdict(INCONCLUSIVE, f"the CI contains 0 and crosses "
                                 f"{_margin_text(comparison.metric)}")


def combine(verdicts: Sequence[Verdict]) -> Verdict:
    """:data:`SEVERAL_CONTROLS_RULE`: all supported -> supported; all equivalent ->
    equivalent; any not supported -> not supported; otherwise inconclusive, with the
    reasons (an equivalence to one control among others is one of them)."""
    if any(v.verdict == NOT_SUPPORTED for v in verdicts):
        return Verdict(NOT_SUPPORTED)
    for word in (SUPPORTED, EQUIVALENT):
        if verdicts and all(v.verdict == word for v in verdicts):
            reasons = "; ".join(dict.fromkeys(v.reason for v in verdicts if v.reason))
            return Verdict(word, reasons)
    reasons = "; ".join(v.reason for v in verdicts
                        if v.verdict in (INCONCLUSIVE, EQUIVALENT) and v.reason)
    return Verdict(INCONCLUSIVE, reasons)


def _worst(verdicts: Sequence[Verdict], missing: str) -> Verdict:
    """For per-cell rules: any not supported -> not supported; all supported -> supported."""
    if not verdicts:
        return Verdict(INCONCLUSIVE, missing)
    return combine(verdicts)


# --- the claims ----------------------------------------------------------------------------


def at_rails_budget(cells: Mapping[CellKey, Cell], control: str) -> str | None:
    """The metric reading ``control``'s curve at rail's budget on the cells both ran (None
    when rail's budgets differ between those cells, or without common cells)."""
    budgets = {cell.budget_env_steps for (t, m, lv), cell in cells.items()
               if m == METHOD and (t, control, lv) in cells}
    if len(budgets) != 1 or None in budgets:
        return None
    (budget,) = budgets
    return f"success_at_{budget // 1000}k" if budget % 1000 == 0 else None


def _comparison_claim(key: str, claim: str, controls: Sequence[str],
                      cells: Mapping[CellKey, Cell], *, seed: int, reps: int,
                      metric: str = FINAL) -> ClaimResult:
    methods_with_runs = {m for _, m, _ in cells}
    parts, verdicts, judged = [], [], []
    for control in controls:
        own_metric, control_metric = metric, None
        if metric == AT_RAILS_BUDGET:
            own_metric, control_metric = FINAL, at_rails_budget(cells, control)
            if control_metric is None and control in methods_with_runs:
                verdicts.append(Verdict(INCONCLUSIVE, f"no single rail budget on the cells "
                                                      f"of rail and {control}"))
                parts.append(f"{control}: no single rail budget")
                continue
        comparison = compare(cells, METHOD, control, seed=seed, reps=reps, metric=own_metric,
                             control_metric=control_metric)
        verdict = comparison_verdict(comparison, control in methods_with_runs)
        if len(controls) > 1 and verdict.reason and control not in verdict.reason:
            verdict = Verdict(verdict.verdict, f"{control}: {verdict.reason}")
        verdicts.append(verdict)
        judged = list(dict.fromkeys([*judged, *(x.task for x, _ in comparison.cells)]))
        if comparison.iqm_difference is None or comparison.improvement is None:
            parts.append(f"{control}: no common cells" if control in methods_with_runs
                         else f"{control}: no runs")
            continue
        budgets = _budgets(comparison)
        better = ">" if get_metric(own_metric).higher_is_better else "faster than"
        read = f" (X's {control_metric})" if control_metric else ""
        parts.append(f"{control}, cells {comparison.cells_text()}: "
                     f"{comparison.difference_text()}{read} = "
                     f"{metric_interval(own_metric, comparison.iqm_difference, signed=True)}"
                     f"; P({METHOD} {better} {control}) = "
                     f"{with_interval(comparison.improvement)}"
                     + _reached_text(comparison) + (f"; {budgets}" if budgets else ""))
    verdict = verdicts[0] if len(verdicts) == 1 else combine(verdicts)
    missing = [control for control in controls if control not in methods_with_runs]
    few = [control for control, v in zip(controls, verdicts, strict=True)
           if v.verdict == INCONCLUSIVE and v.reason.startswith(f"fewer than {MIN_SEEDS}")]
    notes = ([f"no runs of {', '.join(missing)}"] if missing else []) + (
        [f"fewer than {MIN_SEEDS} seeds of {', '.join(few)} in a cell"] if few else [])
    note = "; ".join(notes) if verdict.verdict == INCONCLUSIVE else ""
    rule = comparison_rule(metric)
    rule = rule.replace("X", controls[0]) if len(controls) == 1 else (
        f"X in {', '.join(controls)}: " + SEVERAL_CONTROLS_RULE + "; comparison rule: " + rule)
    return ClaimResult(key, claim, ", ".join(controls), "; ".join(parts), rule, verdict,
                       metric=metric, judged_tasks=tuple(judged), note=note)


def comparison_claims(key: str, claim: str, controls: Sequence[str],
                      cells: Mapping[CellKey, Cell], *, seed: int, reps: int,
                      metrics: Sequence[str] | None = None) -> list[ClaimResult]:
    """A comparison claim (rail against ``controls``) judged on each of ``metrics``
    (default :data:`CLAIM_METRICS` of ``key``), a result per metric; public so that another
    set of cells (the tuned study's) is judged by the same rule."""
    return [_comparison_claim(key, claim, controls, cells, seed=seed, reps=reps, metric=metric)
            for metric in (CLAIM_METRICS[key] if metrics is None else metrics)]


def _reached_text(comparison: Comparison) -> str:
    """For a censored metric, how many seeds of each side reached the threshold."""
    metric = get_metric(comparison.metric)
    if not metric.censored:
        return ""
    own = sum(a.reached(metric) for a, _ in comparison.cells)
    other = sum(b.reached(metric) for _, b in comparison.cells)
    runs = (sum(a.runs for a, _ in comparison.cells), sum(b.runs for _, b in comparison.cells))
    return (f"; reached {metric.threshold:g}: {comparison.method} {own}/{runs[0]}, "
            f"{comparison.control} {other}/{runs[1]} seeds (the others counted at their "
            "budget)")


def _budgets(comparison: Comparison) -> str:
    """A note when X and Y ran for different env-step budgets (e.g. on-policy GAIL)."""
    own = {a.budget_env_steps for a, _ in comparison.cells}
    other = {b.budget_env_steps for _, b in comparison.cells}
    if own == other:
        return ""
    def text(values: set[int | None]) -> str:
        return "/".join(str(v) for v in sorted(v for v in values if v is not None)) or "?"
    return (f"budgets: {comparison.method} {text(own)}, {comparison.control} {text(other)} "
            "env steps")


def robustness_claim(cells: Mapping[CellKey, Cell], *, seed: int, reps: int,
                     metric: str = FINAL) -> ClaimResult:
    """(a): :func:`robustness_rule`."""
    parts, verdicts, few = [], [], False
    key = "robust" if metric == FINAL else f"robust-{metric}"
    for (task, method, level), cell in cells.items():
        expert = cells.get((task, METHOD, EXPERT))
        if method != METHOD or level == EXPERT or expert is None:
            continue
        difference = difference_interval([cell.values(metric)], [expert.values(metric)],
                                         "iqm", reps=reps,
                                         rng=keyed_generator(seed, key, task, level))
        few |= min(cell.runs, expert.runs) < MIN_SEEDS
        verdicts.append(_margin_verdict(difference, -ROBUSTNESS_MARGIN))
        parts.append(f"{task}/{level} - {task}/expert ({cell.runs} v {expert.runs} seeds): "
                     f"IQM difference {with_interval(difference, signed=True)}")
    verdict = _worst(verdicts, "no rail runs at expert and a lower level of one task")
    if few and verdict.verdict != INCONCLUSIVE:
        verdict = Verdict(INCONCLUSIVE, f"fewer than {MIN_SEEDS} seeds per cell")
    return ClaimResult("a", "robust to the quality of the demonstrations",
                       "rail with expert demonstrations", "; ".join(parts) or "none",
                       robustness_rule(metric), verdict, metric=metric)


def _margin_verdict(interval: Interval, margin: float) -> Verdict:
    interval = settled(interval)
    if interval.low > margin:
        return Verdict(SUPPORTED)
    if interval.high < margin:
        return Verdict(NOT_SUPPORTED)
    return Verdict(INCONCLUSIVE, f"a CI contains {number(margin, signed=margin < 0)}")


def margin_claim(cells: Mapping[CellKey, Cell], *, seed: int, reps: int,
                 metric: str = FINAL) -> ClaimResult:
    """(b): :func:`margin_rule`, with the verdict at each level in the evidence, so that a
    level whose demonstrator leaves no room cannot hide the others."""
    parts, verdicts, few, judged = [], [], False, []
    key = "final" if metric == FINAL else metric
    for (task, method, level), cell in cells.items():
        if method != METHOD or level in (EXPERT, level_label(None)):
            continue
        judged.append(f"{task}/{level}")
        if cell.demo_success is None:
            parts.append(f"{task}/{level}: demonstrations' success not recorded")
            verdicts.append(Verdict(INCONCLUSIVE, "a demonstrator's success is unrecorded"))
            continue
        own = interval_estimate([cell.values(metric)], "iqm", reps=reps,
                                rng=keyed_generator(seed, key, *cell.key, "iqm"))
        margin = Interval(own.point - cell.demo_success, own.low - cell.demo_success,
                          own.high - cell.demo_success)
        few |= cell.runs < MIN_SEEDS
        level_verdict = _margin_verdict(margin, LARGE_MARGIN)
        verdicts.append(level_verdict)
        parts.append(f"{task}/{level} ({cell.runs} seeds): IQM {number(own.point)} vs the "
                     f"demonstrations' {number(cell.demo_success)}, margin "
                     f"{with_interval(margin, signed=True)}: {level_verdict.verdict}")
    verdict = _worst(verdicts, "no rail runs with sub-optimal demonstrations")
    if few and verdict.verdict != INCONCLUSIVE:
        verdict = Verdict(INCONCLUSIVE, f"fewer than {MIN_SEEDS} seeds per cell")
    failing = [name for name, v in zip(judged, verdicts, strict=True)
               if v.verdict == NOT_SUPPORTED]
    note = ""
    if verdict.verdict == NOT_SUPPORTED and len(failing) < len(judged):
        note = (f"fails at {', '.join(failing)}; supported at "
                f"{sum(v.verdict == SUPPORTED for v in verdicts)} of {len(judged)} levels")
    return ClaimResult("b", "outperforms a sub-optimal demonstrator by a large margin",
                       "the demonstrations' measured success", "; ".join(parts) or "none",
                       margin_rule(metric), verdict, metric=metric, note=note)


def _diverged(values: np.ndarray) -> bool:
    """Non-finite after the first finite record (missing before it: no update yet)."""
    finite = np.isfinite(values)
    if not finite.any():
        return False
    return not finite[int(np.argmax(finite)):].all()


def convergence_claim(results: pd.DataFrame, cells: Mapping[CellKey, Cell], *, seed: int,
                      reps: int) -> ClaimResult:
    """(g): :data:`CONVERGENCE_RULE`. Our runs can only show that training settles; the
    paper's convergence analysis is theoretical."""
    check_columns(results)
    rail_rows = results[results["method"] == METHOD]
    failed = rail_rows[rail_rows["run_state"] == "failed"]
    failed_runs = failed.drop_duplicates(["task", "demo_level", "seed"]).shape[0]
    done = rail_rows[rail_rows["run_state"] == DONE].sort_values("env_steps", kind="stable")
    diverged = []
    group_keys = [c for c in ("task", "demo_level", "seed", "run_id") if c in done.columns]
    for key, run in done.groupby(group_keys, dropna=False, sort=True):
        for column in CONVERGENCE_COLUMNS:
            if column in run.columns and _diverged(run[column].to_numpy(dtype=float)):
                diverged.append(f"{column} of {key[0]}/{level_label(key[1])} seed {key[2]}")
        if "diag_q_upper_bound" in run.columns and "diag_q_mean" in run.columns:
            q = run["diag_q_mean"].to_numpy(float)
            bound = run["diag_q_upper_bound"].to_numpy(float)
            known = np.isfinite(q) & np.isfinite(bound)
            if np.any(q[known] > bound[known]):
                diverged.append(f"Q beyond its bound in {key[0]}/{level_label(key[1])} "
                                f"seed {key[2]}")
    strata, labels, few = [], [], False
    for key, cell in cells.items():
        if key[1] != METHOD:
            continue
        curves = cell_curves(results, key)
        if curves is None or curves.values.shape[1] < 2 * PLATEAU_WINDOW:
            continue
        last = curves.values[:, -PLATEAU_WINDOW:].mean(axis=1)
        before = curves.values[:, -2 * PLATEAU_WINDOW:-PLATEAU_WINDOW].mean(axis=1)
        strata.append(last - before)
        labels.append(f"{key[0]}/{key[2]} ({cell.runs} seeds)")
        few |= cell.runs < MIN_SEEDS
    parts = []
    if strata:
        change = settled(interval_estimate(strata, "mean", reps=reps,
                                           rng=keyed_generator(seed, "plateau", *labels)))
        parts.append(f"cells {', '.join(labels)}: change of success over the last "
                     f"{PLATEAU_WINDOW} evaluations {with_interval(change, signed=True)}")
    steps = [f"{key[0]}/{key[2]} {metric_number(STEPS, float(np.mean(cell.values(STEPS))))} "
             f"({cell.reached(STEPS)}/{cell.runs} reached)"
             for key, cell in cells.items() if key[1] == METHOD and cell.curves]
    if steps:
        parts.append(f"{STEPS} (mean of min(T, budget)): " + ", ".join(steps))
    parts.append("diagnostics finite throughout" if not diverged else
                 "non-finite: " + ", ".join(diverged))
    if failed_runs:
        parts.append(f"{failed_runs} failed rail run(s)")
    if diverged:  # a non-finite loss is divergence however few the seeds
        verdict = Verdict(NOT_SUPPORTED)
    elif not strata:
        verdict = Verdict(INCONCLUSIVE, f"no rail runs with {2 * PLATEAU_WINDOW} evaluations")
    elif few:
        verdict = Verdict(INCONCLUSIVE, f"fewer than {MIN_SEEDS} seeds per cell")
    elif failed_runs:
        verdict = Verdict(INCONCLUSIVE, "failed rail runs")
    elif change.low > PLATEAU_MARGIN or change.high < -PLATEAU_MARGIN:
        verdict = Verdict(NOT_SUPPORTED)
    elif change.low >= -PLATEAU_MARGIN and change.high <= PLATEAU_MARGIN:
        verdict = Verdict(SUPPORTED)
    else:
        verdict = Verdict(INCONCLUSIVE, f"the CI crosses +-{number(PLATEAU_MARGIN)}")
    return ClaimResult("g", "converges (training settles; the paper's analysis is "
                       "theoretical)", "rail's own curves and diagnostics",
                       "; ".join(parts), CONVERGENCE_RULE, verdict)


def evaluate_claims(results: pd.DataFrame, cells: Mapping[CellKey, Cell], *, seed: int,
                    reps: int) -> list[ClaimResult]:
    """Every claim, in order, judged on the finished runs of ``cells``: on all tasks
    pooled and, when there are several, right after it on each task alone."""
    tasks = sorted({task for task, _, _ in cells}, key=task_sort_key)
    scopes = [(" + ".join(tasks), cells, results)]
    if len(tasks) > 1:
        scopes += [(task, {key: cell for key, cell in cells.items() if key[0] == task},
                    results[results["task"] == task]) for task in tasks]
    judged = [[_scoped(claim, name, name.count(" + ") + 1)
               for claim in _claims_on(scope_results, scope_cells, seed=seed, reps=reps)]
              for name, scope_cells, scope_results in scopes]
    return [claim for same_claim in zip(*judged, strict=True) for claim in same_claim]


def _scoped(claim: ClaimResult, scope: str, scope_tasks: int) -> ClaimResult:
    """``claim`` labelled with its scope; a pooled verdict resting on the cells of fewer
    tasks than the scope's notes which ones (e.g. a control run on one task only)."""
    note = claim.note
    if 0 < len(claim.judged_tasks) < scope_tasks and claim.verdict.verdict != INCONCLUSIVE:
        only = f"{' + '.join(claim.judged_tasks)} only"
        note = f"{only}; {note}" if note else only
    return dataclasses.replace(claim, tasks=scope, note=note)


def _claims_on(results: pd.DataFrame, cells: Mapping[CellKey, Cell], *, seed: int,
               reps: int) -> list[ClaimResult]:
    def comparison(key: str, claim: str, *controls: str) -> list[ClaimResult]:
        return comparison_claims(key, claim, controls, cells, seed=seed, reps=reps)

    return [
        *(robustness_claim(cells, seed=seed, reps=reps, metric=m) for m in CLAIM_METRICS["a"]),
        *(margin_claim(cells, seed=seed, reps=reps, metric=m) for m in CLAIM_METRICS["b"]),
        *comparison("c", "the variable reward (VR) helps", "rail-no-vr", "rail-fixed-w"),
        *comparison("c2", "the discriminator's imitation reward helps (ours: the "
                    "'adversarial' part)", "rail-no-disc"),
        *comparison("d", "the hindsight copy (HC) helps (speeds up learning)", "rail-no-hc"),
        *comparison("e", GAIL_CLAIM, "gail"),
        *comparison("f", BC_CLAIM, "bc"),
        convergence_claim(results, cells, seed=seed, reps=reps),
    ]


def claims_table(claims: Sequence[ClaimResult]) -> Table:
    rows = tuple((f"({c.key}) {c.claim}", c.tasks, c.metric, c.control, c.evidence, c.rule,
                  str(c.verdict)) for c in claims)
    notes = ("Only finished runs count. Each row is one claim on one metric: a claim judged "
             "on several metrics has a row and a verdict per metric. IQM: 25% trimmed mean "
             "over seeds (and cells); with 3 values nothing is trimmed and it is the mean. "
             "Intervals: 95% percentile intervals of a stratified bootstrap over seeds "
             "(strata = task x demo level; the two methods' runs resampled independently). "
             "P(rail > X): the probability that a rail run beats an X run in the same cell, "
             "ties counting one half, averaged over cells; for `steps_to_0.8` (lower is "
             "better) the difference is X - rail, the env steps rail saves, and P counts the "
             "faster run as the better. `success at rail's budget`: rail's final success "
             "against X's success at the last evaluation at or before rail's budget (equal "
             "env steps). Tasks: the cells judged (a row per task follows the pooled one "
             "when there are several).", METRIC_NOTE)
    return Table("Claims of the paper, judged on our runs",
                 ("claim", "tasks", "metric", "against", "evidence", "rule", "verdict"), rows,
                 notes)


def verdict_matrix(claims: Sequence[ClaimResult]) -> Table:
    """Claim x metric (rows) by tasks judged (columns): the verdict word only, for the
    README; the evidence and the reasons are in :func:`claims_table`."""
    scopes = list(dict.fromkeys(c.tasks for c in claims))
    rows: dict[tuple[str, str], dict[str, str]] = {}
    for c in claims:
        word = f"{c.verdict.verdict} ({c.note})" if c.note else c.verdict.verdict
        rows.setdefault((f"({c.key}) {c.claim}", _metric_label(c)), {})[c.tasks] = word
    return Table("Claims: verdict per metric and task",
                 ("claim", "metric", *scopes),
                 tuple((claim, metric, *(verdicts.get(s, "-") for s in scopes))
                       for (claim, metric), verdicts in rows.items()),
                 (VERDICT_KEY, "The rules, the evidence and the reason for each inconclusive "
                  "verdict: `paper/tables/claims.md`."))


def _metric_label(claim: ClaimResult) -> str:
    """What a verdict of the matrix was computed on: the metric, the equal-budget reading
    named as such, (g)'s plateau of the success curve."""
    if claim.key == "g":
        return "plateau of success"
    if claim.metric == AT_RAILS_BUDGET:
        return f"{claim.metric} (equal env steps)"
    return claim.metric


VERDICT_KEY = (
    f"Key: a verdict needs {MIN_SEEDS} or more seeds of each method per cell (task x "
    "demonstration level) and reads the 95% interval (stratified bootstrap over seeds) "
    "of the claim's effect against its margin: a difference between rail and the "
    "control against 0 for (c)-(f), the drop from expert demonstrations against "
    f"-{ROBUSTNESS_MARGIN:.2f} for (a), rail's success minus its demonstrator's against "
    f"+{LARGE_MARGIN:.2f} for (b), the change over the last evaluations within "
    f"+-{PLATEAU_MARGIN:.2f} for (g). supported: the interval clears the margin; not "
    "supported: it lies wholly on the other side; equivalent (comparisons (c)-(f) and "
    "rail v ddpg-her-bc): the interval holds 0 but lies within +-m, m = "
    f"{SUCCESS_EQUIVALENCE_MARGIN:.2f} for a success-valued metric and "
    f"{STEPS_EQUIVALENCE_MARGIN // 1000}k env steps for steps_to_*, so the two differ by "
    "no more than m; inconclusive: the interval straddles a margin, "
    "a cell has too few seeds, or a control has no runs (said in brackets). "
    "final_success: each method at the end of its own budget (gail's is larger than "
    "rail's; the equal-env-steps row reads gail at rail's); auc and steps_to_0.8: "
    "learning speed.")
"""The verdict matrix's legend (the README prints it under the matrix)."""

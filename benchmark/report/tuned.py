"""The reference study beside the tuned one (``ablations/tuned.toml``, issue 27): did tuning
every compared method on equal terms change the numbers, or the verdicts of the claims that
compare RAIL with the baselines?

Two tables. Per compared cell of the tuned study (:data:`CELLS`): ``final_success`` and
``auc`` (:mod:`benchmark.report.metrics`) of the reference study (each method at its
reference hyper-parameters) and of the tuned study, as the IQM over seeds with its 95%
stratified-bootstrap interval, and the difference tuned - reference with its own interval
(:func:`benchmark.report.stats.difference_interval`). Every interval draws from its own
generator, keyed by the cell, the metric and the side, so the table is the same whichever
other cells it holds. Then the claims that compare methods (:data:`CLAIMS`: (e) beats GAIL,
(f) beats BC, and ours, rail against ddpg-her-bc), judged on each study's runs of the
tuned study's cells by the rule of :mod:`benchmark.report.claims`
(:func:`benchmark.report.claims.comparison_claims`), verdict beside verdict. A claim whose
cells lack 3 finished seeds in either study is ``pending``: it is printed, never compared.

With the tuning's records (:func:`tuning_objectives`, read from the tuned files), a third
table puts each method's tuning objective (``auc`` over its trial budget, on the tuning
seed) beside the same quantity on the evaluation seeds of both studies
(``auc_to_<n>k`` of :mod:`benchmark.report.metrics`, read off the full-budget runs): whether
what the tuning gained on its own seed holds on seeds it never saw, apart from whether it
holds over the whole budget.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path

import pandas as pd

from benchmark.report import cells as cells_module
from benchmark.report.cells import Cell, CellKey, task_sort_key
from benchmark.report.claims import (
    AUC,
    BC_CLAIM,
    CLAIM_METRICS,
    FINAL,
    GAIL_CLAIM,
    METHOD,
    MIN_SEEDS,
    ClaimResult,
    comparison_claims,
    comparison_rule,
)
from benchmark.report.metrics import auc_to_metric
from benchmark.report.stats import (
    Interval,
    difference_interval,
    interval_estimate,
    keyed_generator,
)
from benchmark.report.tables import NO_RUNS, Table, cell_interval, difference_text, number

STUDY = "tuned"
"""The tuned study's name (``ablations/tuned.toml``); a tuned table of another study is
refused."""
CELLS: tuple[CellKey, ...] = (
    ("Push", "rail", "expert"), ("Push", "rail", "poor"),
    ("Push", "ddpg-her-bc", "expert"), ("Push", "ddpg-her-bc", "poor"),
    ("Push", "gail", "expert"), ("Push", "gail", "poor"),
    ("Push", "bc", "expert"), ("Push", "bc", "good"), ("Push", "bc", "medium"),
    ("Push", "bc", "poor"),
    ("PickAndPlace", "rail", "expert"), ("PickAndPlace", "rail", "poor"),
    ("PickAndPlace", "ddpg-her-bc", "expert"), ("PickAndPlace", "ddpg-her-bc", "poor"),
)
"""The cells ``ablations/tuned.toml`` plans (a test checks that it plans exactly these), in
the table's order."""
METRICS: tuple[str, ...] = (FINAL, AUC)
DDPG_CLAIM = ("beats ddpg-her-bc (ours: the same demonstrations, cloned behind a Q-filter "
              "instead of imitated through a discriminator)")


@dataclasses.dataclass(frozen=True)
class ComparedClaim:
    """A claim judged on both studies: rail against ``control`` on ``metrics``."""

    key: str
    claim: str
    control: str
    metrics: tuple[str, ...]


CLAIMS: tuple[ComparedClaim, ...] = (
    ComparedClaim("e", GAIL_CLAIM, "gail", CLAIM_METRICS["e"]),
    ComparedClaim("f", BC_CLAIM, "bc", CLAIM_METRICS["f"]),
    ComparedClaim("h", DDPG_CLAIM, "ddpg-her-bc", METRICS),
)
"""(e) and (f) on the metrics claims.py judges them on; (h), ours, on final success and
``auc`` (the quantity the tuning optimised)."""
REFERENCE, TUNED_SIDE = "reference", "tuned"
CHANGED, UNCHANGED, PENDING = "yes", "no", "pending"
SUMMARY_START = "Tuned v reference:"
"""How the table's one-sentence summary begins (the README's generated block quotes it)."""
PARAMETERS_NOTE = (
    "The tuned study (ablations/tuned.toml) reruns these cells of the reference study with "
    "the same budgets, evaluation protocol, demonstrations and evaluation seeds (0, 1, 2), "
    "each method at its tuned hyper-parameters (ablations/tuned/<task>/<method>.toml, "
    "tuned on Push by ablations/tuning.toml on tuning seeds apart from these). PickAndPlace "
    "uses the parameters tuned on Push: nothing was tuned on PickAndPlace. RAIL's ablations "
    "and controls stay at the reference parameters, so each is one switch from the "
    "reference `rail` it is compared with in the ablation tables, not from the tuned one.")


def cells_of(results: pd.DataFrame | None) -> dict[CellKey, Cell]:
    """The finished runs of a results table grouped into cells; none without a table."""
    if results is None:
        return {}
    return cells_module.cells(cells_module.final_success_table(results))


def check_study(results: pd.DataFrame, where: str) -> None:
    """Raise ``ValueError`` unless every row of ``results`` belongs to :data:`STUDY` (so the
    reference table, or another study's, is never read as the tuned one)."""
    cells_module.check_columns(results)
    unlabelled = int(results["study"].isna().sum())
    if unlabelled:
        raise ValueError(f"{where}: {unlabelled} row(s) have no 'study'; expected every row "
                         f"to be a run of study {STUDY!r} (ablations/tuned.toml)")
    studies = sorted(results["study"].astype(str).unique())
    if studies != [STUDY]:
        raise ValueError(f"{where}: expected the runs of study {STUDY!r} "
                         f"(ablations/tuned.toml); the table holds "
                         f"{', '.join(map(repr, studies)) or 'no study'}")


# --- per cell ------------------------------------------------------------------------------


def _side_text(cell: Cell | None, interval: Interval | None) -> str:
    if cell is None or interval is None:
        return NO_RUNS
    return cell_interval(interval, cell.runs) + (f" ({cell.runs})" if cell.runs > 1 else "")


def cell_row(key: CellKey, reference: Mapping[CellKey, Cell], tuned: Mapping[CellKey, Cell],
             *, seed: int, reps: int) -> tuple[str, ...]:
    """method, task, demos, then per metric: reference, tuned, tuned - reference."""
    task, method, level = key
    sides = {REFERENCE: reference.get(key), TUNED_SIDE: tuned.get(key)}
    texts: list[str] = []
    for metric in METRICS:
        values = {side: cell.values(metric) for side, cell in sides.items()
                  if cell is not None}
        for side, cell in sides.items():
            interval = (interval_estimate([values[side]], "iqm", reps=reps,
                                          rng=keyed_generator(seed, "tuned-v-reference", *key,
                                                              metric, side))
                        if side in values else None)
            texts.append(_side_text(cell, interval))
        if len(values) < len(sides):
            texts.append(NO_RUNS)
            continue
        difference = difference_interval(
            [values[TUNED_SIDE]], [values[REFERENCE]], "iqm", reps=reps,
            rng=keyed_generator(seed, "tuned-v-reference", *key, metric, "difference"))
        texts.append(difference_text(difference, values[TUNED_SIDE].size,
                                     values[REFERENCE].size))
    return (method, task, level, *texts)


# --- the tuning objective on the evaluation seeds -------------------------------------------

TUNING_TASK = "Push"
"""Where every method was tuned (ablations/tuning.toml)."""
TUNED_METHODS: tuple[str, ...] = ("rail", "ddpg-her-bc", "bc", "gail")
"""The methods ablations/tuning.toml tunes, in its order (a test checks it)."""
NOT_TUNED = "not tuned"


@dataclasses.dataclass(frozen=True)
class TuningObjective:
    """What a method's tuning scored, as its tuned file's ``[tuning]`` records it."""

    method: str
    window_env_steps: int
    """The trial budget: the objective is ``auc`` over a run's first this many env steps
    (0: an offline method's one evaluation)."""
    levels: tuple[str, ...]
    """The demonstration levels a trial's runs were at (the objective averages them)."""
    reference_value: float | None
    """The reference parameters' objective (the study's first trial); None without one."""
    reference_state: str | None
    """Its trial's state: a value of a trial that is not ``complete`` (a pruned one) is the
    area of a partial curve, not comparable with the best."""
    best_value: float
    best_trial: int
    decision: str | None = None
    """A multi-fidelity search's decision ("reference kept" or "challenger adopted"); None
    for a single-fidelity one, whose best trial was always taken."""


def tuning_objectives(root: Path | str | None = None,
                      methods: Sequence[str] = TUNED_METHODS
                      ) -> dict[str, TuningObjective | None]:
    """Each method's :class:`TuningObjective` from ``<root>/Push/<method>.toml`` (default:
    the tuner's ``ablations/tuned``); ``None`` for a method without a tuned file. Errors name
    the file and the field."""
    from benchmark.study.tuned_params import (
        DEFAULT_TUNED_ROOT,
        load_tuning_record,
        tuned_params_path,
    )

    root = DEFAULT_TUNED_ROOT if root is None else root
    objectives: dict[str, TuningObjective | None] = {}
    for method in methods:
        try:
            record = load_tuning_record(TUNING_TASK, method, root)
        except FileNotFoundError:
            objectives[method] = None
            continue
        objectives[method] = objective_of(method, record,
                                          tuned_params_path(TUNING_TASK, method, None, root))
    return objectives


def objective_of(method: str, record: Mapping, where: Path) -> TuningObjective:
    """A :class:`TuningObjective` from a tuned file's ``[tuning]`` table (``where``: the
    file, for errors). Refuses a record tuned on another task than :data:`TUNING_TASK`."""

    def field(name: str, *kinds: type, optional: bool = False):
        value = record.get(name)
        if value is None and optional:
            return None
        if isinstance(value, bool) or not isinstance(value, kinds):
            raise ValueError(f"{where}: field 'tuning.{name}': expected "
                             f"{' or '.join(kind.__name__ for kind in kinds)}; got {value!r}")
        return value

    if record.get("task") != TUNING_TASK:
        raise ValueError(f"{where}: field 'tuning.task': the objective table compares "
                         f"tunings on {TUNING_TASK!r}; got {record.get('task')!r}")
    levels = field("demo_levels", list)
    if not levels or not all(isinstance(level, str) for level in levels):
        raise ValueError(f"{where}: field 'tuning.demo_levels': expected a non-empty list of "
                         f"level names; got {levels!r}")
    window = field("budget_env_steps", int)
    if window < 0 or window % 1000:
        raise ValueError(f"{where}: field 'tuning.budget_env_steps': expected a whole number "
                         f"of thousands >= 0; got {window}")
    reference = field("reference_value", int, float, optional=True)
    state = field("reference_state", str, optional=True)
    if reference is not None and state is None:
        raise ValueError(f"{where}: field 'tuning.reference_state': expected the reference "
                         "trial's state beside its reference_value; got None")
    return TuningObjective(method, window, tuple(levels),
                           None if reference is None else float(reference), state,
                           float(field("best_value", int, float)), field("best_trial", int),
                           field("decision", str, optional=True))


def window_text(env_steps: int) -> str:
    """A trial budget as the table prints it: 50k, 1M, or offline."""
    if env_steps == 0:
        return "offline (its one evaluation)"
    return f"{env_steps / 1e6:g}M" if env_steps >= 1_000_000 else f"{env_steps // 1000}k"


def objective_row(method: str, objective: TuningObjective | None,
                  reference: Mapping[CellKey, Cell], tuned: Mapping[CellKey, Cell], *,
                  seed: int, reps: int) -> tuple[str, ...]:
    """method, window, the tuning's reference and best objective and their difference, then
    the same quantity on each study's evaluation seeds (Push, the tuning's levels: the mean
    over their runs, as the tuning averaged, stratified by level) and tuned - reference."""
    if objective is None:
        return (method, NOT_TUNED, *["-"] * 3, *[NO_RUNS] * 3)
    kept = "; reference kept" if objective.decision == "reference kept" else ""
    best = f"{objective.best_value:.3f} (trial {objective.best_trial}{kept})"
    if objective.reference_value is None:
        tuning = ("no reference trial", best, "-")
    elif objective.reference_state != "complete":
        tuning = (f"{objective.reference_value:.3f} ({objective.reference_state}: a partial "
                  "curve)", best, "-")
    else:
        tuning = (f"{objective.reference_value:.3f}", best,
                  f"{objective.best_value - objective.reference_value:+.3f}")
    metric = auc_to_metric(objective.window_env_steps // 1000)
    keys = [(TUNING_TASK, method, level) for level in objective.levels]
    values: dict[str, list] = {}
    texts: list[str] = []
    for side, cells in ((REFERENCE, reference), (TUNED_SIDE, tuned)):
        if not all(key in cells for key in keys):
            texts.append(NO_RUNS)
            continue
        values[side] = [cells[key].values(metric) for key in keys]
        runs = sum(v.size for v in values[side])
        interval = interval_estimate(values[side], "mean", reps=reps, rng=keyed_generator(
            seed, "tuning-objective", method, side))
        # one run in a level: its resamples hold it fixed, so the interval would understate
        fewest = min(v.size for v in values[side])
        texts.append((cell_interval(interval, runs) if fewest > 1 else
                      f"{number(interval.point)} (a level with 1 seed: no CI)") + f" ({runs})")
    if len(values) < 2:
        texts.append(NO_RUNS)
    else:
        difference = difference_interval(
            values[TUNED_SIDE], values[REFERENCE], "mean", reps=reps,
            rng=keyed_generator(seed, "tuning-objective", method, "difference"))
        texts.append(difference_text(difference, min(v.size for v in values[TUNED_SIDE]),
                                     min(v.size for v in values[REFERENCE])))
    return (method, window_text(objective.window_env_steps), *tuning, *texts)


def objective_table(objectives: Mapping[str, TuningObjective | None],
                    reference: Mapping[CellKey, Cell], tuned: Mapping[CellKey, Cell], *,
                    seed: int, reps: int) -> Table:
    """The tuning objective on the tuning seed beside it on both studies' evaluation seeds,
    a row per method of ``objectives``."""
    rows = tuple(objective_row(method, objective, reference, tuned, seed=seed, reps=reps)
                 for method, objective in objectives.items())
    return Table(
        "The tuning objective: on the tuning seed, and on the evaluation seeds",
        ("method", "window (trial budget)", "tuning: reference", "tuning: best",
         "tuning: best - reference", "evaluation seeds: reference", "evaluation seeds: tuned",
         "evaluation seeds: tuned - reference"), rows,
        ("The objective is `auc` over the window: the area under the success curve over a "
         "run's first window env steps / the window, each method's trial budget "
         "(ablations/tuning.toml; bc, which trains offline, is scored on its one evaluation). "
         "Tuning side: the tuned file's record (ablations/tuned/Push/<method>.toml) of the "
         "study's reference trial (the reference parameters, enqueued first) and its best "
         "trial, each the mean over one run per level on a tuning seed (>= 10000), 10 test "
         "episodes per evaluation (bc: 100 at its one evaluation). Evaluation side: the same "
         "quantity at the same levels on Push, read off the first window env steps of each "
         "full-budget run of the reference and the tuned study (evaluation seeds 0, 1, 2; 20 "
         "test episodes per evaluation, bc 100), the mean over those runs, as the tuning "
         "averaged, [95% interval of a bootstrap stratified by level] (runs).",
         "A gain on the tuning seed that is gone on the evaluation seeds was that seed's "
         "luck; one that holds here but not over the whole budget (the first table) is the "
         "window's: the off-policy methods' and gail's trials saw only the first quarter of "
         "the budget (bc's trial is its whole training).",
         f"Bootstrap: {reps} resamples, root seed {seed}, a generator per method and side."))


# --- the claims ----------------------------------------------------------------------------


def claim_cells(claim: ComparedClaim, tasks: Sequence[str]) -> list[CellKey]:
    """The cells of :data:`CELLS` the claim compares on ``tasks``: rail's and the control's
    at each level both are planned at."""
    both = [(t, lv) for t, m, lv in CELLS
            if m == METHOD and t in tasks and (t, claim.control, lv) in CELLS]
    return [(t, m, lv) for t, lv in both for m in (METHOD, claim.control)]


def scopes(claim: ComparedClaim) -> list[tuple[str, tuple[str, ...]]]:
    """(label, tasks) of each scope the claim is judged on: the planned tasks pooled and,
    with several, each alone (as :func:`benchmark.report.claims.evaluate_claims`)."""
    tasks = tuple(sorted({t for t, _, _ in claim_cells(claim, [t for t, _, _ in CELLS])},
                         key=task_sort_key))
    return [(" + ".join(tasks), tasks), *(((t, (t,)) for t in tasks) if len(tasks) > 1
                                          else ())]


def judge(claim: ComparedClaim, cells: Mapping[CellKey, Cell], tasks: Sequence[str], *,
          seed: int, reps: int) -> list[ClaimResult]:
    """The claim on each of its metrics, on the side's runs of :func:`claim_cells` only."""
    keep = set(claim_cells(claim, tasks))
    scoped = {key: cell for key, cell in cells.items() if key in keep}
    return [dataclasses.replace(result, tasks=" + ".join(tasks))
            for result in comparison_claims(claim.key, claim.claim, (claim.control,), scoped,
                                            seed=seed, reps=reps, metrics=claim.metrics)]


def has_runs(claim: ComparedClaim, cells: Mapping[CellKey, Cell],
             tasks: Sequence[str]) -> bool:
    """Whether the side has any finished run in the cells the claim compares on ``tasks``."""
    return any(key in cells for key in claim_cells(claim, tasks))


def complete(claim: ComparedClaim, cells: Mapping[CellKey, Cell],
             tasks: Sequence[str]) -> bool:
    """Whether every cell the claim compares on ``tasks`` has :data:`MIN_SEEDS` finished
    seeds (else its verdict is not final and is not compared)."""
    return all(key in cells and cells[key].runs >= MIN_SEEDS
               for key in claim_cells(claim, tasks))


@dataclasses.dataclass(frozen=True)
class VerdictPair:
    """One claim on one metric and scope, judged on each study."""

    claim: ComparedClaim
    tasks: str
    metric: str
    reference: ClaimResult | None
    tuned: ClaimResult | None
    """None where the study has no finished run in the claim's cells."""
    changed: str
    """:data:`CHANGED`, :data:`UNCHANGED`, or :data:`PENDING` (a side's cells incomplete)."""


def verdict_pairs(reference: Mapping[CellKey, Cell], tuned: Mapping[CellKey, Cell], *,
                  seed: int, reps: int) -> list[VerdictPair]:
    """Every claim of :data:`CLAIMS` on each metric and scope, judged on both studies."""
    pairs = []
    for claim in CLAIMS:
        judged = []
        for label, tasks in scopes(claim):
            sides = [judge(claim, side, tasks, seed=seed, reps=reps)
                     if has_runs(claim, side, tasks) else [None] * len(claim.metrics)
                     for side in (reference, tuned)]
            ready = complete(claim, reference, tasks) and complete(claim, tuned, tasks)
            for metric, ref, new in zip(claim.metrics, *sides, strict=True):
                changed = (PENDING if not ready or ref is None or new is None else
                           CHANGED if ref.verdict.verdict != new.verdict.verdict else UNCHANGED)
                judged.append(VerdictPair(claim, label, metric, ref, new, changed))
        order = {metric: i for i, metric in enumerate(claim.metrics)}
        pairs += sorted(judged, key=lambda p: order[p.metric])  # stable: scopes in order
    return pairs


# --- the tables ----------------------------------------------------------------------------


def summary_sentence(cell_rows: Sequence[tuple[str, ...]], pairs: Sequence[VerdictPair],
                     tuned: Mapping[CellKey, Cell]) -> str:
    """The tables in one sentence: how many cells have tuned runs, and how many claim
    verdicts changed, stayed, or wait for runs."""
    with_runs = sum(key in tuned for key in CELLS)
    if not with_runs:
        return (f"{SUMMARY_START} the tuned study (ablations/tuned.toml) has no finished runs "
                f"yet: all {len(cell_rows)} tuned cells print no runs and none of the "
                f"{len(pairs)} claim verdicts is judged on it.")
    changed = [p for p in pairs if p.changed == CHANGED]
    same = sum(p.changed == UNCHANGED for p in pairs)
    pending = sum(p.changed == PENDING for p in pairs)
    listed = "".join(f"; ({p.claim.key}) {p.tasks} {p.metric}: {_word(p.reference)} -> "
                     f"{_word(p.tuned)}" for p in changed)
    tail = (f", {pending} wait for runs (a cell with fewer than {MIN_SEEDS} finished seeds)"
            if pending else "")
    return (f"{SUMMARY_START} {with_runs} of the {len(CELLS)} compared cells have finished "
            f"tuned runs; of the {len(pairs)} claim verdicts judged on both studies, "
            f"{len(changed)} changed, {same} did not{tail}{listed}.")


def _word(result: ClaimResult | None) -> str:
    return NO_RUNS if result is None else result.verdict.verdict


def _verdict_text(result: ClaimResult | None) -> str:
    return NO_RUNS if result is None else str(result.verdict)


def _evidence(result: ClaimResult | None) -> str:
    return "-" if result is None else result.evidence


def tuned_tables(reference: Mapping[CellKey, Cell], tuned: Mapping[CellKey, Cell], *,
                 seed: int, reps: int,
                 objectives: Mapping[str, TuningObjective | None] | None = None
                 ) -> list[Table]:
    """The per-cell table and the claims' table, then with ``objectives``
    (:func:`tuning_objectives`) the objective table; ``reference`` and ``tuned``: each
    study's finished cells (:func:`cells_of`; empty without a tuned record). A cell missing
    on a side prints "no runs"."""
    rows = tuple(cell_row(key, reference, tuned, seed=seed, reps=reps) for key in CELLS)
    pairs = verdict_pairs(reference, tuned, seed=seed, reps=reps)
    header = ("method", "task", "demos",
              *(f"{metric} {side}" for metric in METRICS
                for side in (REFERENCE, TUNED_SIDE, "tuned - reference")))
    cells_table = Table(
        "Reference v tuned hyper-parameters: the compared cells", header, rows,
        (summary_sentence(rows, pairs, tuned),
         "IQM over seeds [95% stratified-bootstrap interval] (seeds); the difference "
         "tuned - reference resamples both sides' seeds independently, and a positive "
         "difference means the tuned parameters did better. Reference: the reference study "
         "(the provenance's first lines), every method at its reference hyper-parameters.",
         PARAMETERS_NOTE,
         f"Bootstrap: {reps} resamples, root seed {seed}, a generator per cell, metric and "
         "side."))
    claim_rows = tuple(
        (f"({p.claim.key}) {p.claim.claim}", p.tasks, p.metric, p.claim.control,
         _verdict_text(p.reference), _verdict_text(p.tuned), p.changed,
         _evidence(p.reference), _evidence(p.tuned)) for p in pairs)
    rules = {m: comparison_rule(m) for c in CLAIMS for m in c.metrics}
    claims_table = Table(
        "Claims against the baselines: reference v tuned",
        ("claim", "tasks", "metric", "against", "reference verdict", "tuned verdict",
         "changed?", "reference evidence", "tuned evidence"), claim_rows,
        ("Both verdicts by the rule of paper/tables/claims.md, one per metric, with X the "
         "control. " + " ".join(f"On {metric}: {rule}." for metric, rule in rules.items())
         + " Each study is judged on its runs of the tuned study's cells "
         "(rail and the control at the levels both are planned at), so a changed verdict "
         "is the tuning's, not a change of cells ((f) at expert and poor, the levels rail is "
         "planned at here; claims.md judges it at every level both ran). (h) is ours: rail "
         "against DDPG + HER + behaviour cloning with the Q-filter on the same "
         f"demonstrations. `{NO_RUNS}`: the study has no finished run in the claim's cells.",
         f"changed?: `{CHANGED}` or `{UNCHANGED}` compares the verdict words; `{PENDING}`: "
         f"a cell the claim compares has fewer than {MIN_SEEDS} finished seeds in one of "
         "the studies, so neither verdict is final.",
         PARAMETERS_NOTE))
    if objectives is None:
        return [cells_table, claims_table]
    return [cells_table, claims_table,
            objective_table(objectives, reference, tuned, seed=seed, reps=reps)]

"""Every paper output from one results table: ``paper/tables/*.md|.tex`` and
``paper/figures/*.png|.pdf`` (``railbench paper``), and ``results/leaderboard.md``
(``railbench leaderboard``).

The results table (``railbench results build DIR`` -> ``DIR/results.parquet``) is the only
input; the grid of cells is the table's plus, optionally, the cells a study spec plans,
so planned cells without finished runs are printed as ``no runs``. Each file starts with
its provenance (input file and checksum, runs counted, commits of the runs' code, the
bootstrap's resamples and seed) and holds no date, so the same input gives the same
tables byte for byte.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Mapping, Sequence
from pathlib import Path

import pandas as pd

from benchmark.common.fileio import atomic_write_text
from benchmark.report import cells as cells_module
from benchmark.report.cells import Cell, CellKey, CellSummary, task_sort_key
from benchmark.report.claims import claims_table, evaluate_claims, verdict_matrix
from benchmark.report.crosscheck import SUMMARY_START, crosscheck_table
from benchmark.report.leaderboard import leaderboard_entries, leaderboard_tables, protocol_of
from benchmark.report.stats import DEFAULT_PROFILE_REPS, DEFAULT_REPS
from benchmark.report.tables import (
    SPEED_METRICS,
    Table,
    ablation_summary_table,
    ablation_table,
    diagnostics_table,
    final_success_tables,
    one_part_table,
    summaries,
    to_latex,
    to_markdown,
)
from benchmark.report.tuned import SUMMARY_START as TUNED_SUMMARY_START
from benchmark.report.tuned import (
    TuningObjective,
    check_study,
    tuned_tables,
    tuning_objectives,
)
from benchmark.report.tuned import cells_of as tuned_cells_of

DEFAULT_RESULTS = Path("results/studies/reduced/results.parquet")
DEFAULT_CROSSCHECK = Path("results/studies/fetch-crosscheck/results.parquet")
"""The Fetch side of the cross-check (``ablations/fetch-crosscheck.toml``), when committed."""
DEFAULT_TUNED = Path("results/studies/tuned/results.parquet")
"""The tuned study (``ablations/tuned.toml``), when committed."""
DEFAULT_OUT = Path("paper")
DEFAULT_LEADERBOARD = Path("results/leaderboard.md")
AUTO_SPEC = "auto"
"""Use the spec of the profile the table's study is named after, if there is one."""
NO_SPEC = "none"


@dataclasses.dataclass(frozen=True)
class PaperInputs:
    """The results table read once for every output."""

    results: pd.DataFrame
    """Rows of the selected study (every run state: unfinished runs are reported)."""
    source: str
    """Where the table came from, as printed in each file's provenance."""
    grid: tuple[CellKey, ...]
    cells: dict[CellKey, Cell]
    """Finished runs only."""
    unfinished: dict[CellKey, dict[str, int]]
    demo_success: dict[tuple[str, str], float]
    """(task, level) -> the demonstrations' measured success."""
    spec_label: str | None
    """The spec whose planned cells joined the grid, if any."""
    crosscheck: pd.DataFrame | None = None
    """The cross-check study's results table (Fetch envs), if there is one."""
    crosscheck_source: str | None = None
    tuned: pd.DataFrame | None = None
    """The tuned study's results table (``ablations/tuned.toml``), if there is one."""
    tuned_source: str | None = None
    objectives: Mapping[str, TuningObjective | None] | None = None
    """Each tuned method's tuning objective (:func:`benchmark.report.tuned.tuning_objectives`),
    printed beside the same quantity on the evaluation seeds; None: no such table."""


def prepare(results: pd.DataFrame, *, source: str, study: str | None = None,
            planned: Sequence[CellKey] = (), spec_label: str | None = None) -> PaperInputs:
    """Validate the table (missing columns named), select the study, and group its
    finished runs into cells."""
    selected = cells_module.select_study(results, study)
    finals = cells_module.final_success_table(selected)
    return PaperInputs(selected, source, tuple(cells_module.grid(selected, planned)),
                       cells_module.cells(finals), cells_module.unfinished_runs(selected),
                       cells_module.demo_success_by_level(selected), spec_label)


def _runs_of(results: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """A table's runs (one row each) and the finished ones among them."""
    runs = results.drop_duplicates([c for c in ("task", "method", "demo_level", "seed",
                                                "run_id") if c in results.columns])
    return runs, runs[runs["run_state"] == cells_module.DONE]


def _code_text(done: pd.DataFrame, whose: str) -> str:
    """The commits of the finished runs' code and how many came from a dirty tree ("" when
    the table records no commits)."""
    if "git_commit" not in done.columns:
        return ""
    commits = sorted({str(c)[:7] for c in done["git_commit"].dropna()})
    dirty = int(done["git_dirty"].fillna(False).astype(bool).sum()) if (
        "git_dirty" in done.columns) else 0
    return (f"Code of {whose} counted runs: {len(commits)} commit(s) ({', '.join(commits)}); "
            f"{dirty} run(s) from a tree with uncommitted changes.")


def provenance(inputs: PaperInputs, *, seed: int, reps: int, command: str = "railbench paper",
               bands: bool = True) -> list[str]:
    """What every output file says about where its numbers come from (no dates): made by
    ``command``; ``bands``: the file has learning-curve bands (their resamples named)."""
    results = inputs.results
    runs, done = _runs_of(results)
    studies = ", ".join(sorted(results["study"].dropna().astype(str).unique()))
    lines = [
        f"Generated by `{command}` from {inputs.source}; do not edit, rerun it.",
        f"Study {studies}: {len(done)} finished runs counted of {len(runs)} in the table. "
        "Grid: the table's cells" + (f" and those {inputs.spec_label} plans."
                                     if inputs.spec_label else "."),
    ]
    if code := _code_text(done, "the"):
        lines.append(code)
    bands_text = f" (learning-curve bands {DEFAULT_PROFILE_REPS})" if bands else ""
    lines.append(f"Intervals: 95% percentile intervals of a stratified bootstrap over seeds, "
                 f"{reps} resamples{bands_text}, root seed "
                 f"{seed}, a generator per cell keyed by its name.")
    return lines


def _markdown_file(title: str, lines: Sequence[str], tables: Sequence[Table]) -> str:
    head = f"# {title}\n\n" + "\n".join(f"> {line}" for line in lines) + "\n"
    return head + "".join("\n" + to_markdown(table) for table in tables)


def _latex_file(title: str, lines: Sequence[str], tables: Sequence[Table]) -> str:
    head = f"% {title}\n" + "".join(f"% {line}\n" for line in lines)
    return head + "".join("\n" + to_latex(table) for table in tables)


def write_tables(stem: Path, title: str, lines: Sequence[str],
                 tables: Sequence[Table]) -> list[Path]:
    """``stem.md`` and ``stem.tex``, atomically."""
    return [atomic_write_text(stem.with_suffix(".md"), _markdown_file(title, lines, tables)),
            atomic_write_text(stem.with_suffix(".tex"), _latex_file(title, lines, tables))]


def write_paper(inputs: PaperInputs, out: Path | str, *, seed: int = 0,
                reps: int = DEFAULT_REPS, curve_reps: int = DEFAULT_PROFILE_REPS,
                figures: bool = True) -> list[Path]:
    """Every table under ``out/tables`` and, with ``figures``, every figure under
    ``out/figures``; returns the files written."""
    out = Path(out)
    lines = provenance(inputs, seed=seed, reps=reps)
    summary: dict[CellKey, CellSummary] = summaries(inputs.cells, seed=seed, reps=reps)
    speed = {metric: summaries(inputs.cells, seed=seed, reps=reps, metric=metric)
             for metric in SPEED_METRICS}
    task_names = sorted({t for t, _, _ in inputs.grid}, key=task_sort_key)
    written: list[Path] = []
    tables_dir, figures_dir = out / "tables", out / "figures"
    for task in task_names:
        written += write_tables(
            tables_dir / f"final_success_{task}",
            f"Final success and learning speed on {task}", lines,
            final_success_tables(task, inputs.grid, summary, inputs.unfinished,
                                 inputs.demo_success, speed))
        written += write_tables(
            tables_dir / f"ablation_{task}", f"Ablation of RAIL on {task}", lines,
            [ablation_table(task, inputs.cells, summary, seed=seed, reps=reps),
             one_part_table(task, inputs.cells, summary, seed=seed, reps=reps)])
        written += write_tables(
            tables_dir / f"diagnostics_{task}", f"Convergence diagnostics on {task}", lines,
            [diagnostics_table(task, inputs.results, inputs.grid)])
    written += write_tables(
        tables_dir / "ablation_summary", "What each part of RAIL does", lines,
        [ablation_summary_table(inputs.cells, task_names, seed=seed, reps=reps)])
    claims = evaluate_claims(inputs.results, inputs.cells, seed=seed, reps=reps)
    written += write_tables(tables_dir / "claims", "The paper's claims on our runs", lines,
                            [claims_table(claims)])
    written += write_tables(tables_dir / "claims_summary", "The paper's claims: verdicts",
                            lines, [verdict_matrix(claims)])
    protocol = protocol_of(inputs.cells, inputs.grid)
    entries = leaderboard_entries(inputs.cells, inputs.grid, seed=seed, reps=reps,
                                  protocol=protocol)
    written += write_tables(tables_dir / "leaderboard", "Leaderboard", lines,
                            leaderboard_tables(entries, protocol))
    written += write_tables(tables_dir / "crosscheck", "Our tasks v Gymnasium-Robotics Fetch",
                            [*lines, _crosscheck_line(inputs)],
                            [_crosscheck(inputs, seed=seed, reps=reps)])
    written += write_tables(tables_dir / "tuned", "Reference v tuned hyper-parameters",
                            [*lines, *_tuned_lines(inputs)],
                            tuned_tables(inputs.cells, tuned_cells_of(inputs.tuned),
                                         seed=seed, reps=reps, objectives=inputs.objectives))
    if figures:
        from benchmark.report import figures as plots

        for task in task_names:
            written += plots.learning_curves_figure(task, inputs.results, inputs.cells,
                                                    figures_dir / f"curves_{task}",
                                                    seed=seed, reps=curve_reps)
            written += plots.robustness_figure(task, summary,
                                               figures_dir / f"robustness_{task}")
            written += plots.sample_efficiency_figure(task, inputs.results, inputs.cells,
                                                      figures_dir / f"efficiency_{task}",
                                                      seed=seed, reps=curve_reps)
            written += plots.metric_intervals_figure(task, inputs.cells,
                                                     {"final_success": summary, **speed},
                                                     figures_dir / f"intervals_{task}")
            written += plots.diagnostics_figure(task, inputs.results, inputs.cells,
                                                figures_dir / f"diagnostics_{task}") or []
    return written


STUDY_SUMMARY_REPS = 2000
"""Bootstrap resamples of a study's readable summary (the paper's tables use more)."""


def write_study_summary(results_path: Path | str, out: Path | str | None = None, *,
                        seed: int = 0, reps: int = STUDY_SUMMARY_REPS) -> Path:
    """A readable page beside a study's results table (``results.md`` by default): per task,
    each cell's final success and learning speed with 95% intervals, then the claims'
    verdict matrix; the paper (``railbench paper``) has the rest."""
    results_path = Path(results_path)
    inputs = read_inputs(results_path, spec=None)
    lines = provenance(inputs, seed=seed, reps=reps,
                       command="railbench study run --build-results", bands=False)
    lines.append("The whole paper from this table: `railbench paper --results "
                 f"{results_path.as_posix()}` (tables, figures, evidence for each verdict).")
    summary = summaries(inputs.cells, seed=seed, reps=reps)
    speed = {metric: summaries(inputs.cells, seed=seed, reps=reps, metric=metric)
             for metric in SPEED_METRICS}
    tables: list[Table] = []
    for task in sorted({t for t, _, _ in inputs.grid}, key=task_sort_key):
        tables += final_success_tables(task, inputs.grid, summary, inputs.unfinished,
                                       inputs.demo_success, speed)
    tables.append(verdict_matrix(evaluate_claims(inputs.results, inputs.cells, seed=seed,
                                                 reps=reps)))
    out = Path(out) if out is not None else results_path.with_suffix(".md")
    return atomic_write_text(out, _markdown_file("Study results", lines, tables))


def block_markers(name: str) -> tuple[str, str]:
    """The begin and end markers of a generated block named ``name`` in a Markdown file."""
    return (f"<!-- railbench paper: {name} (generated; do not edit) -->",
            f"<!-- railbench paper: end of {name} -->")


README_BEGIN, README_END = block_markers("claims")
README_FINALS_BEGIN, README_FINALS_END = block_markers("final success")


def _splice_block(text: str, where: Path, begin: str, end: str, body: str) -> str:
    """``text`` with what stands between the markers ``begin`` and ``end`` replaced."""
    if begin not in text or end not in text:
        raise ValueError(f"{where}: no block {begin!r} ... {end!r} to fill")
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    return f"{head}{begin}\n{body}\n{end}{tail}"


def _paragraph(path: Path, starting: str) -> str:
    """The paragraph of the Markdown file ``path`` that begins with ``starting``."""
    markdown = path.read_text()
    if starting not in markdown:
        raise ValueError(f"{path}: no paragraph starting {starting!r}; is it a file "
                         "`railbench paper` wrote?")
    return markdown[markdown.index(starting):].split("\n\n")[0]


def _table_block(path: Path, starting: str) -> str:
    return f"_From [`{path.as_posix()}`]({path.as_posix()})._\n\n{_paragraph(path, starting)}"


def _finals_block(tables_dir: Path) -> str:
    finals, legend = [], ""
    for path in sorted(tables_dir.glob("final_success_*.md"),
                       key=lambda p: task_sort_key(p.stem.removeprefix("final_success_"))):
        heading = _paragraph(path, "### ").removeprefix("### ")
        table = _paragraph(path, "| method |")
        finals.append(f"**{heading}** (`{path.as_posix()}`)\n\n{table}")
        legend = legend or _paragraph(path, "`-`:")
    if not finals:
        raise FileNotFoundError(f"{tables_dir}: no final_success_<task>.md; run "
                                "`railbench paper` first")
    return f"_From `{tables_dir.as_posix()}/`._\n\n" + "\n\n".join([*finals, legend])


BLOCKS = {
    "claims": lambda d: (f"{_table_block(d / 'claims_summary.md', '| claim |')}\n\n"
                         f"{_paragraph(d / 'claims_summary.md', 'Key:')}"),
    "final success": _finals_block,
    "ablation summary": lambda d: _table_block(d / "ablation_summary.md", "| control |"),
    "leaderboard": lambda d: _table_block(d / "leaderboard.md", "| rank |"),
    "crosscheck": lambda d: (f"{_paragraph(d / 'crosscheck.md', SUMMARY_START)} "
                             f"Per cell: [`{(d / 'crosscheck.md').as_posix()}`]"
                             f"({(d / 'crosscheck.md').as_posix()})."),
    "tuned": lambda d: (f"{_paragraph(d / 'tuned.md', TUNED_SUMMARY_START)} Per cell and "
                        f"claim: [`{(d / 'tuned.md').as_posix()}`]"
                        f"({(d / 'tuned.md').as_posix()})."),
}
"""The generated blocks a Markdown file may hold, each built from the tables directory:
the claims' verdict matrix, the final-success matrices, the ablation summary, the
leaderboard of methods, the cross-check's and the tuned study's one-sentence results."""


def splice_readme(readme: Path | str, tables_dir: Path | str) -> Path:
    """Fill every generated block (:data:`BLOCKS`) that ``readme`` holds from the tables
    ``write_paper`` wrote into ``tables_dir``, so the file shows the generated tables, not
    copies typed in. Raises ``ValueError`` when it holds none, or a begin marker without
    its end; nothing is written on error."""
    readme, tables_dir = Path(readme), Path(tables_dir)
    text = readme.read_text()
    found = 0
    for name, build in BLOCKS.items():
        begin, end = block_markers(name)
        if begin not in text and end not in text:
            continue
        text = _splice_block(text, readme, begin, end, build(tables_dir))
        found += 1
    if not found:
        raise ValueError(f"{readme}: no generated block to fill (markers like "
                         f"{block_markers('claims')[0]!r}; blocks: {', '.join(BLOCKS)})")
    return atomic_write_text(readme, text)


def write_leaderboard(inputs: PaperInputs, out: Path | str = DEFAULT_LEADERBOARD, *,
                      seed: int = 0, reps: int = DEFAULT_REPS) -> Path:
    """The leaderboard alone, as Markdown (``results/leaderboard.md``)."""
    lines = provenance(inputs, seed=seed, reps=reps)
    protocol = protocol_of(inputs.cells, inputs.grid)
    entries = leaderboard_entries(inputs.cells, inputs.grid, seed=seed, reps=reps,
                                  protocol=protocol)
    text = _markdown_file("Leaderboard", lines, leaderboard_tables(entries, protocol))
    return atomic_write_text(Path(out), text.replace(
        "Generated by `railbench paper`", "Generated by `railbench leaderboard`", 1))


def _crosscheck(inputs: PaperInputs, *, seed: int, reps: int) -> Table:
    fetch = inputs.crosscheck if inputs.crosscheck is not None else inputs.results.iloc[0:0]
    return crosscheck_table(inputs.results, fetch, seed=seed, reps=reps)


def counted_runs(results: pd.DataFrame) -> str:
    """How many of a companion table's runs are finished, and the commits of their code."""
    runs, done = _runs_of(results)
    code = _code_text(done, "its")
    return f"{len(done)} finished runs of {len(runs)} in the table." + (f" {code}" if code
                                                                         else "")


def _crosscheck_line(inputs: PaperInputs) -> str:
    if inputs.crosscheck is None:
        return (f"Fetch side: no cross-check record yet ({DEFAULT_CROSSCHECK.parent.as_posix()}"
                "; `railbench study run ablations/fetch-crosscheck.toml`): every cell prints "
                "no runs.")
    return f"Fetch side: {inputs.crosscheck_source}, {counted_runs(inputs.crosscheck)}"


def _tuned_lines(inputs: PaperInputs) -> list[str]:
    """Where each side of the tuned table comes from."""
    reference = (f"Reference side: {inputs.source}, the study above, every method at its "
                 "reference hyper-parameters.")
    if inputs.tuned is None:
        return [reference, f"Tuned side: no tuned record yet ({DEFAULT_TUNED.as_posix()}; "
                "make it with `railbench study run tuned --out results/studies/tuned` once "
                "ablations/tuned/ holds every method's tuned parameters, then `railbench "
                "results build results/studies/tuned --out "
                f"{DEFAULT_TUNED.as_posix()}`): every tuned cell prints no runs."]
    return [reference, f"Tuned side: {inputs.tuned_source}, study "
                       f"{inputs.tuned['study'].iloc[0]}: {counted_runs(inputs.tuned)}"]


def _companion_table(path: Path | str | None, default: Path,
                     what: str) -> tuple[pd.DataFrame | None, str | None]:
    """A second results table beside the reference one, and its provenance text; ``None``
    for ``path``: ``default`` if it exists, else no table."""
    from benchmark.report.results import read_results_table

    if path is None:
        if not default.exists():
            return None, None
        path = default
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no {what} results table; build one with "
                                "`railbench results build DIR`")
    table = read_results_table(path)
    cells_module.check_columns(table)
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    return table, f"`{path.as_posix()}` (sha256 {digest[:16]})"


def read_crosscheck(path: Path | str | None) -> tuple[pd.DataFrame | None, str | None]:
    """The cross-check's results table and its provenance text; ``None`` for ``path``: the
    committed one (:data:`DEFAULT_CROSSCHECK`) if it exists, else no table."""
    return _companion_table(path, DEFAULT_CROSSCHECK, "cross-check")


def read_tuned(path: Path | str | None) -> tuple[pd.DataFrame | None, str | None]:
    """The tuned study's results table and its provenance text; ``None`` for ``path``: the
    committed one (:data:`DEFAULT_TUNED`) if it exists, else no table (the paper then says
    there is no tuned record). A table of another study is refused."""
    table, source = _companion_table(path, DEFAULT_TUNED, "tuned")
    if table is not None:
        check_study(table, str(path if path is not None else DEFAULT_TUNED))
    return table, source


# --- from files (what the CLI calls) ------------------------------------------------------


def read_inputs(results_path: Path | str | None = None, *, spec: str | None = AUTO_SPEC,
                study: str | None = None) -> PaperInputs:
    """:func:`prepare` of a Parquet results table (default :data:`DEFAULT_RESULTS`).
    ``spec``: a spec file or profile name
    whose planned cells join the grid; ``auto`` (default): the profile named like the
    table's study, when ``ablations/`` has one; ``none`` or None: the table's cells only."""
    from benchmark.report.results import read_results_table

    path = Path(results_path if results_path is not None else DEFAULT_RESULTS)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no results table; build one with "
                                "`railbench results build DIR`")
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    results = read_results_table(path)
    cells_module.check_columns(results)
    selected = cells_module.select_study(results, study)
    planned, label = planned_cells(spec, selected)
    return prepare(selected, source=f"`{path.as_posix()}` (sha256 {digest[:16]})",
                   planned=planned, spec_label=label)


def with_companions(inputs: PaperInputs, *, crosscheck: Path | str | None = None,
                    tuned: Path | str | None = None,
                    tuned_root: Path | str | None = None) -> PaperInputs:
    """``inputs`` with the cross-check's and the tuned study's tables, which only the paper
    prints (default: the committed ones, if any; :func:`read_crosscheck`,
    :func:`read_tuned`), and the tuning objectives of the tuned files under ``tuned_root``
    (default: ``ablations/tuned``; :func:`benchmark.report.tuned.tuning_objectives`)."""
    fetch, fetch_source = read_crosscheck(crosscheck)
    tuned_table, tuned_source = read_tuned(tuned)
    return dataclasses.replace(inputs, crosscheck=fetch, crosscheck_source=fetch_source,
                               tuned=tuned_table, tuned_source=tuned_source,
                               objectives=tuning_objectives(tuned_root))


def planned_cells(spec: str | None, results: pd.DataFrame) -> tuple[list[CellKey], str | None]:
    """The cells a spec plans (for ``no runs`` rows) and the spec's label; ``auto``: the
    profile named like the table's study, if ``ablations/`` has one."""
    from benchmark.study.spec import ABLATIONS_DIR, load_study_spec, resolve_spec_path

    if spec is None or spec == NO_SPEC:
        return [], None
    if spec == AUTO_SPEC:
        studies = sorted(results["study"].dropna().astype(str).unique())
        path = ABLATIONS_DIR / f"{studies[0]}.toml" if len(studies) == 1 else None
        if path is None or not path.exists():
            return [], None
        label = f"`ablations/{path.name}`"
    else:
        path = resolve_spec_path(spec)
        label = f"`{path.as_posix()}`" if not path.is_relative_to(ABLATIONS_DIR) else (
            f"`ablations/{path.relative_to(ABLATIONS_DIR).as_posix()}`")
    return cells_module.spec_cells(load_study_spec(path)), label


def combined_results(paths: Sequence[Path | str]) -> pd.DataFrame:
    """The rows of several results tables of one protocol, as one table."""
    from benchmark.report.results import read_results_table

    tables = [read_results_table(path) for path in paths if Path(path).exists()]
    if not tables:
        raise FileNotFoundError(f"no results table among {', '.join(map(str, paths))}")
    return pd.concat(tables, ignore_index=True)


def leaderboard_inputs(paths: Sequence[Path | str], study: str | None = None,
                       spec: str | None = AUTO_SPEC) -> PaperInputs:
    """The inputs of the leaderboard from several tables of one protocol (the profile's
    study and the entries' of ``railbench leaderboard --method``), their files and checksums
    named in the provenance; ``spec``'s planned cells join the grid as ``no runs`` (see
    :func:`planned_cells`)."""
    present = [Path(path) for path in paths if Path(path).exists()]
    results = combined_results(present)
    cells_module.check_columns(results)
    selected = cells_module.select_study(results, study)
    source = ", ".join(f"`{path.as_posix()}` (sha256 "
                       f"{hashlib.sha256(path.read_bytes()).hexdigest()[:16]})"
                       for path in present)
    planned, label = planned_cells(spec, selected)
    return prepare(selected, source=source, planned=planned, spec_label=label)

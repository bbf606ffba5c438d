"""Mutation testing of the modules whose numbers the paper prints (``nox -s mutation``).

Each module of :data:`benchmark.measure.mutation_targets.TARGETS` is mutated by mutmut
(pinned in constraints.txt) against its own fast tests only, one module at a time and with
one worker (the machine is shared with training runs), in a scratch copy of the tree under
``build/mutation/<module>/``, so the working tree is never touched. Per module the counts
(mutants, killed, survived, untested, timeout) and each survivor's description go to
``results/audit/mutation.json``; the Markdown report ``results/audit/mutation.md`` is
rendered from it and from ``results/audit/mutation_equivalent.toml``, the survivors judged
equivalent (no test can tell them from the original), each with its one-line reason. A
survivor not listed there is shown as unexplained; a listed mutant that no longer survives
is shown as stale.

A file may have a second target (its ``part``, e.g. ``RAIL.train`` against a short
deterministic run, apart from the rest of ``rail.py`` against its unit tests; their
functions disjoint): its results and equivalences are keyed ``path::part``, and it goes
stale with the file.

A survivor is described by its function and the source lines the mutation changes
(``Class.method: old -> new``), not by mutmut's mutant number, which shifts when the code
or mutmut's operators change.

Each module's entry records the SHA-256 of the module file's bytes as mutation-tested
(``sha256``). Whenever the results are written, each entry is checked against the file as
it is now: one whose file changed since (or moved, or whose run recorded no hash:
*unverified*) is marked ``stale`` (why, and the last commit that touched the file), and the
report gives its numbers only as of the last run, before the module changed, with the
command that refreshes it. tests/measure/test_mutation_staleness.py fails on a module whose
file differs from its recorded hash and is not marked.

``python -m benchmark.measure.mutation_report run [--module NAME ...] [--incremental]``
tests the named modules (default: all) and re-renders the report with the others' stored
results; ``run --refresh-staleness`` (``nox -s mutation -- --refresh-staleness``, or
``render --refresh-staleness``) mutates nothing: it re-checks every module's hash and
rewrites the results and the report; ``collect`` re-reads stored modules from their scratch
copies; ``render`` only re-renders the report; ``list`` prints the modules.
"""

from __future__ import annotations

import argparse
import difflib
import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
import tomllib
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from benchmark.common.fileio import atomic_write_text
from benchmark.measure.mutation_targets import TARGETS, Target

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "results" / "audit" / "mutation.json"
REPORT = ROOT / "results" / "audit" / "mutation.md"
EQUIVALENT = ROOT / "results" / "audit" / "mutation_equivalent.toml"
WORK = ROOT / "build" / "mutation"
PYTEST_ARGS = ("-m", "not slow", "-p", "no:cacheprovider")
"""Every mutant's pytest run: the learning checks (``slow``) are left out."""

KILLED, SURVIVED, UNTESTED, TIMEOUT, OTHER = "killed", "survived", "untested", "timeout", "other"
COUNTS = (KILLED, SURVIVED, UNTESTED, TIMEOUT, OTHER)
_STATUS = {"killed": KILLED, "caught by type check": KILLED, "survived": SURVIVED,
           "no tests": UNTESTED, "timeout": TIMEOUT}
"""mutmut's statuses, folded into the report's columns (the rest: segfault, suspicious,
skipped, interrupted, not checked are ``other``)."""


# --- running mutmut --------------------------------------------------------------------


def mutmut_config(target: Target) -> str:
    """The ``[tool.mutmut]`` table of a target's scratch copy."""
    def array(values: Iterable[str]) -> str:
        return "[" + ", ".join(json.dumps(v) for v in values) + "]"

    return "\n".join([
        "[tool.mutmut]",
        'source_paths = ["benchmark"]',
        f"only_mutate = {array([target.path])}",
        "pytest_add_cli_args_test_selection = "
        + array([*target.tests, *(arg for test in target.deselect
                                  for arg in ("--deselect", test))]),
        f"pytest_add_cli_args = {array(PYTEST_ARGS)}",
        # mutmut runs the tests in its mutants/ copy, which holds only the sources and tests
        # unless told: the target's other folders must reach it too.
        *([f"also_copy = {array(target.copies)}"] if target.copies else []),
        "",
    ])


def prepare_scratch(target: Target, scratch: Path, incremental: bool) -> None:
    """A copy of the package, the tests and pyproject.toml (with the target's mutmut table)
    in ``scratch``; from scratch unless ``incremental`` (then mutmut reuses the verdicts
    its change detection keeps)."""
    if scratch.exists() and not incremental:
        shutil.rmtree(scratch)
    scratch.mkdir(parents=True, exist_ok=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for name in ("benchmark", "tests", *target.copies):
        shutil.copytree(ROOT / name, scratch / name, dirs_exist_ok=True, ignore=ignore)
    pyproject = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    if "[tool.mutmut]" in pyproject:
        raise ValueError("pyproject.toml: [tool.mutmut] is written per module by "
                         "benchmark.measure.mutation_report; remove it from pyproject.toml")
    (scratch / "pyproject.toml").write_text(pyproject.rstrip() + "\n\n" + mutmut_config(target),
                                            encoding="utf-8")


def run_mutmut(target: Target, scratch: Path) -> float:
    """``mutmut run`` with one worker in ``scratch``; its output goes to ``mutmut.log``
    there. Returns the wall time in seconds."""
    globs = [f"{target.dotted}.{glob}__mutmut_*" for glob in target.functions]
    # One thread: torch's OpenMP pool, started in mutmut's parent by the stats run, hangs
    # the forked mutant processes otherwise (a deadlock read as a timeout).
    env = {**os.environ, "MUJOCO_GL": "disable", "PYTHONDONTWRITEBYTECODE": "1",
           "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    start = time.perf_counter()
    with open(scratch / "mutmut.log", "w", encoding="utf-8") as log:
        completed = subprocess.run([sys.executable, "-m", "mutmut", "run", "--max-children",
                                    "1", *globs], cwd=scratch, env=env, stdout=log,
                                   stderr=subprocess.STDOUT, check=False)
    seconds = time.perf_counter() - start
    if completed.returncode != 0:
        raise RuntimeError(f"mutmut run of {target.path} exited {completed.returncode}; see "
                           f"{scratch / 'mutmut.log'}")
    return seconds


# --- reading its results -----------------------------------------------------------------


def readable_function(mangled: str) -> str:
    """mutmut's ``x_f`` / ``xǁClassǁmethod`` as ``f`` / ``Class.method``."""
    if mangled.startswith("xǁ"):
        return ".".join(part for part in mangled[2:].split("ǁ") if part)
    return mangled.removeprefix("x_")


def _changed_lines(original: Sequence[str], mutant: Sequence[str]) -> tuple[str, str]:
    def significant(lines: Sequence[str]) -> list[str]:
        return [line.strip() for line in lines if line.strip()]

    old, new = [], []
    for line in difflib.unified_diff(significant(original), significant(mutant), n=0,
                                     lineterm=""):
        if line.startswith(("---", "+++", "@@")):
            continue
        (old if line.startswith("-") else new).append(line[1:])
    return " / ".join(old), " / ".join(new)


def describe(function: str, original: Sequence[str], mutant: Sequence[str]) -> str:
    """``Function: old -> new``: the stable description of a mutant."""
    old, new = _changed_lines(original, mutant)
    return f"{readable_function(function)}: {old or '(nothing)'} -> {new or '(nothing)'}"


def read_results(target: Target, scratch: Path) -> tuple[dict[str, int], list[str]]:
    """The target's counts per report column and its survivors' descriptions (sorted),
    from mutmut's ``.meta`` (verdicts) and ``.spans`` (where each mutant's code is) files
    of the mutated module."""
    from mutmut.stats import status_by_exit_code

    mutated = scratch / "mutants" / target.path
    meta = json.loads(Path(f"{mutated}.meta").read_text(encoding="utf-8"))
    spans = json.loads(Path(f"{mutated}.spans").read_text(encoding="utf-8"))["spans"]
    lines = mutated.read_text(encoding="utf-8").splitlines()
    counts = dict.fromkeys(COUNTS, 0)
    survivors: list[str] = []
    for mutant, exit_code in sorted(meta["exit_code_by_key"].items()):
        if not target.selects(mutant):
            continue
        status = _STATUS.get(status_by_exit_code[exit_code], OTHER)
        counts[status] += 1
        if status != SURVIVED:
            continue
        local = mutant.removeprefix(target.dotted + ".")
        function = local.rpartition("__mutmut_")[0]
        (a, b), (c, d) = spans[f"{function}__mutmut_orig"], spans[local]
        survivors.append(describe(function, _code(lines[a:b], f"{function}__mutmut_orig"),
                                  _code(lines[c:d], local)))
    return counts, _numbered(sorted(survivors))


def _code(lines: Sequence[str], name: str) -> list[str]:
    """A mutant's (or the original's) lines with its mangled name removed from the def."""
    return [line.replace(name, "") for line in lines]


def _numbered(descriptions: Sequence[str]) -> list[str]:
    """Equal descriptions (one line mutated the same way twice) made distinct: `` #2``..."""
    seen: dict[str, int] = {}
    out = []
    for text in descriptions:
        seen[text] = seen.get(text, 0) + 1
        out.append(text if seen[text] == 1 else f"{text} #{seen[text]}")
    return out


# --- staleness: is a module's file still the one that was tested? ------------------------

CHANGED, UNVERIFIED, MOVED = "changed", "unverified", "moved"
"""Why an entry is stale: its file's hash differs from the recorded one; the run recorded no
hash (results older than the field); the recorded path is no file any more."""


def file_of(key: str) -> str:
    """The module file of a results key (``path`` or ``path::part``)."""
    return key.partition("::")[0]


def module_sha256(path: str | Path, root: Path = ROOT) -> str | None:
    """SHA-256 of a module file's bytes (``path`` relative to ``root``); None where it is
    no file."""
    file = root / path
    return hashlib.sha256(file.read_bytes()).hexdigest() if file.is_file() else None


def last_commit(path: str, root: Path = ROOT) -> str | None:
    """The last commit that touched ``path`` (``git log -1 --format=%h -- PATH``); None
    outside a git checkout, without git, or where git knows no commit of it."""
    try:
        completed = subprocess.run(["git", "--no-optional-locks", "log", "-1", "--format=%h",
                                    "--", path], cwd=root, capture_output=True, text=True,
                                   timeout=10, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    return completed.stdout.strip() or None


def staleness(path: str, entry: Mapping[str, Any], root: Path = ROOT,
              commit_of: Callable[[str], str | None] | None = None) -> dict[str, Any] | None:
    """None where ``entry`` (the results of ``path``, or of a part of it: ``path::part``) is
    current: its recorded hash is the file's now. Otherwise ``{"reason": CHANGED |
    UNVERIFIED | MOVED, "last_commit": commit}``, the commit being the last that touched the
    file (None outside git); ``commit_of`` (default :func:`last_commit` in ``root``) finds
    it."""
    path = file_of(path)
    now = module_sha256(path, root)
    recorded = entry.get("sha256")
    if now is not None and recorded == now:
        return None
    reason = MOVED if now is None else CHANGED if recorded else UNVERIFIED
    commit = (commit_of or (lambda p: last_commit(p, root)))(path)
    return {"reason": reason, "last_commit": commit}


def mark_staleness(results: dict[str, Any], root: Path = ROOT,
                   commit_of: Callable[[str], str | None] | None = None) -> dict[str, Any]:
    """Every entry of ``results`` checked against its file now (in place, returned): a stale
    one gets its ``stale`` mark (:func:`staleness`), a current one loses it."""
    for path, entry in results.get("modules", {}).items():
        mark = staleness(path, entry, root, commit_of)
        if mark is None:
            entry.pop("stale", None)
        else:
            entry["stale"] = mark
    return results


def stale_label(entry: Mapping[str, Any]) -> str | None:
    """How the report names an entry's state: None where it is current (a recorded hash, no
    stale mark); an entry without a hash that was never checked is unverified."""
    mark = entry.get("stale")
    if mark is None:
        return None if entry.get("sha256") else "stale: unverified (the run recorded no hash)"
    since = mark.get("last_commit")
    if mark["reason"] == CHANGED:
        return f"stale since {since}" if since else "stale (code changed since the run)"
    if mark["reason"] == MOVED:
        return "stale (file moved or removed since the run" + (f"; {since})" if since else ")")
    return ("stale: unverified (the run recorded no hash"
            + (f"; the file was last changed in {since})" if since else ")"))


def module_name(path: str, entry: Mapping[str, Any]) -> str | None:
    """The target name of an entry (``report/metrics``): recorded with it, else the target
    of that path; None for a path no target lists any more."""
    by_key = {t.key: t.name for t in TARGETS}
    return entry.get("module") or by_key.get(path)


def refresh_command(path: str, entry: Mapping[str, Any]) -> str:
    """The command that tests the entry's module again."""
    name = module_name(path, entry)
    return f"nox -s mutation -- --module {name}" if name else "nox -s mutation"


# --- the equivalence list and the report ----------------------------------------------------


def load_equivalents(path: Path = EQUIVALENT) -> dict[str, dict[str, str]]:
    """``{module path: {mutant description: reason}}`` from the TOML list
    (``[[equivalent]]`` tables with ``module``, ``mutant`` and ``reason``)."""
    if not path.exists():
        return {}
    data = tomllib.loads(path.read_text(encoding="utf-8"))
    equivalents: dict[str, dict[str, str]] = {}
    for i, entry in enumerate(data.get("equivalent", [])):
        missing = [k for k in ("module", "mutant", "reason") if not str(entry.get(k, "")).strip()]
        if missing:
            raise ValueError(f"{path}: equivalent entry {i + 1} lacks {', '.join(missing)} "
                             "(each needs module, mutant and a one-line reason)")
        module = equivalents.setdefault(entry["module"], {})
        if entry["mutant"] in module:
            raise ValueError(f"{path}: equivalent entry {i + 1} repeats {entry['mutant']!r}")
        module[entry["mutant"]] = entry["reason"]
    return equivalents


def load_results(path: Path | None = None) -> dict[str, Any]:
    """The stored results (default: :data:`RESULTS`, read when called)."""
    path = RESULTS if path is None else path
    return json.loads(path.read_text(encoding="utf-8")) if path.exists() else {"modules": {}}


def _escape(text: str) -> str:
    return text.replace("|", "\\|").replace("`", "'")


def _as_of(entry: Mapping[str, Any], when: str = "") -> str:
    """How a stale entry's numbers are qualified (``when``: the run, in parentheses)."""
    run = f"as of the last run{f' ({when})' if when else ''}"
    if (entry.get("stale") or {}).get("reason", UNVERIFIED) == UNVERIFIED:
        return f"{run}, which recorded no hash"
    return f"{run}, before the module changed"


def render(results: Mapping[str, Any], equivalents: Mapping[str, Mapping[str, str]]) -> str:
    """The Markdown report. A stale entry (:func:`stale_label`) gets no numbers in the main
    table: they are given apart, as of its last run, with the command that refreshes it."""
    modules = results.get("modules", {})
    listed_paths = [t.key for t in TARGETS]
    others = sorted(path for path in modules if path not in listed_paths)
    labels = {path: stale_label(entry) for path, entry in modules.items()}
    stale_paths = [p for p in [*listed_paths, *others] if labels.get(p)]
    current = [p for p in listed_paths if p in modules and not labels[p]]
    out = ["# Mutation testing", "",
           "Generated by `nox -s mutation` (`python -m benchmark.measure.mutation_report "
           "run`) from `results/audit/mutation.json` and the equivalence list "
           "`results/audit/mutation_equivalent.toml`; do not edit by hand.", "",
           f"mutmut {results.get('mutmut', '?')}, one worker, each module against its own "
           f"tests (pytest {' '.join(PYTEST_ARGS)}). Killed: a test failed (or timed out "
           "past mutmut's limit: *timeout*). Survived: every test passed; a survivor is "
           "either *equivalent* (listed with its reason: no test can tell it from the "
           "original) or *unexplained*. Untested: no selected test runs the function.", "",
           "Each run records the SHA-256 of the module's file. A module whose file differs "
           "from it now, has moved, or whose run recorded none (*unverified*: it may have "
           "changed since, nothing tells) is *stale*: its numbers are not the module's as "
           "it is now and are given only as of its last run, under *Not current*, with the "
           "command that tests it again (`python -m benchmark.measure.mutation_report "
           "render --refresh-staleness` re-checks the hashes without mutmut).", "",
           f"Modules: {len(current)} current, {len(stale_paths)} stale, "
           f"{sum(p not in modules for p in listed_paths)} not run yet.", "",
           "| module | scope | tests | mutants | killed | survived | equivalent | "
           "unexplained | untested | timeout | other | run | minutes |",
           "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- "
           "| ---: |"]
    unexplained: list[tuple[str, str]] = []
    listed: list[tuple[str, str, str]] = []
    stale: list[tuple[str, str]] = []
    stale_rows: list[str] = []
    for path in [*listed_paths, *others]:
        entry = modules.get(path)
        if entry is None:
            target = next(t for t in TARGETS if t.key == path)
            out.append(f"| `{path}` | {target.scope} | "
                       f"{', '.join(Path(t).name for t in target.tests)} | not run yet |"
                       + " |" * 9)
            continue
        known = equivalents.get(path, {})
        survivors = entry["survivors"]
        equivalent = [s for s in survivors if s in known]
        qualifier = f" ({_as_of(entry)})" if labels[path] else ""
        shown = f"`{path}`{qualifier}"
        unexplained += [(shown, s) for s in survivors if s not in known]
        listed += [(shown, s, known[s]) for s in equivalent]
        stale += [(shown, s) for s in known if s not in survivors]
        c = entry["counts"]
        total = sum(c.values())
        tests = ", ".join(Path(t).name for t in entry["tests"])
        if labels[path]:
            if path in listed_paths:
                out.append(f"| `{path}` | {entry['scope']} | {tests} | stale: see *Not "
                           "current* |" + " |" * 9)
            when = f"{entry['run']} {entry['date']}"
            stale_rows.append(
                f"| `{path}` | {labels[path]} | {_as_of(entry, when)}: {total} mutants, "
                f"{c[KILLED]} killed, {c[SURVIVED]} "
                f"survived ({len(equivalent)} equivalent, {c[SURVIVED] - len(equivalent)} "
                f"unexplained), {c[UNTESTED]} untested, {c[TIMEOUT]} timeout, {c[OTHER]} "
                f"other | `{refresh_command(path, entry)}` |")
            continue
        out.append(f"| `{path}` | {entry['scope']} | {tests} | {total} | "
                   f"{c[KILLED]} | {c[SURVIVED]} | {len(equivalent)} | "
                   f"{c[SURVIVED] - len(equivalent)} | {c[UNTESTED]} | {c[TIMEOUT]} | "
                   f"{c[OTHER]} | {entry['run']} {entry['date']} | "
                   f"{entry['seconds'] / 60:.1f} |")
    if stale_rows:
        out += ["", "## Not current: stale modules", "",
                "| module | state | numbers, as of the last run | refresh with |",
                "| --- | --- | --- | --- |", *stale_rows]
    out += ["", "## Unexplained survivors", ""]
    out += [f"- {shown}: `{_escape(s)}`" for shown, s in unexplained] or [
        "None." if not stale_rows else
        "None (the stale modules' as of their last run, not as they are now)."]
    out += ["", "## Equivalent survivors", "",
            "| module | mutant | why no test can kill it |", "| --- | --- | --- |"]
    out += [f"| {shown} | `{_escape(s)}` | {_escape(reason)} |" for shown, s, reason in listed]
    if stale:
        out += ["", "## Stale equivalence entries (no longer survivors)", ""]
        out += [f"- {shown}: `{_escape(s)}`" for shown, s in stale]
    return "\n".join(out) + "\n"


def write_report(results: Mapping[str, Any]) -> None:
    atomic_write_text(REPORT, render(results, load_equivalents()))


def save(results: dict[str, Any]) -> None:
    """Every entry's staleness checked against the tree (:func:`mark_staleness`), then the
    results and the report written."""
    mark_staleness(results)
    atomic_write_text(RESULTS, json.dumps(results, indent=1, ensure_ascii=False) + "\n")
    write_report(results)


def refresh_staleness() -> None:
    """The stored results re-checked against the modules' files now and rewritten, with the
    report: no mutmut run. Prints each stale module and what refreshes it."""
    results = load_results()
    save(results)
    modules = results["modules"]
    stale = [(path, stale_label(entry)) for path, entry in modules.items()
             if stale_label(entry)]
    print(f"{len(modules) - len(stale)} of {len(modules)} module(s) current", flush=True)
    for path, label in stale:
        print(f"    {path}: {label}; {refresh_command(path, modules[path])}", flush=True)


# --- command line -------------------------------------------------------------------------


def _mutmut_version() -> str:
    from importlib.metadata import version

    return version("mutmut")


def run(names: Sequence[str], incremental: bool) -> None:
    """Test the named targets (all if none), storing each one's results as it finishes."""
    by_name = {t.name: t for t in TARGETS}
    unknown = [n for n in names if n not in by_name]
    if unknown:
        raise SystemExit(f"unknown module(s) {', '.join(unknown)}; known: "
                         f"{', '.join(by_name)}")
    results = load_results()
    results["mutmut"] = _mutmut_version()
    failed: list[str] = []
    for target in [by_name[n] for n in names] or list(TARGETS):
        scratch = WORK / target.slug
        print(f"mutmut: {target.key} against {', '.join(target.tests)}", flush=True)
        reused = incremental and (scratch / "mutants").is_dir()
        prepare_scratch(target, scratch, incremental)
        try:
            seconds = run_mutmut(target, scratch)
        except RuntimeError as error:  # the others can still be tested
            print(f"    {error}", flush=True)
            failed.append(target.key)
            continue
        counts, survivors = read_results(target, scratch)
        results["modules"][target.key] = {
            "module": target.name, "scope": target.scope, "tests": list(target.tests),
            "counts": counts, "survivors": survivors,
            # the bytes mutmut mutated: the scratch copy's, taken before the run
            "sha256": module_sha256(target.path, scratch), "seconds": round(seconds, 1),
            "run": "incremental" if reused else "fresh",
            "date": time.strftime("%Y-%m-%d", time.gmtime())}
        save(results)
        print(f"    {counts} in {seconds / 60:.1f} min", flush=True)
    if failed:
        raise SystemExit(f"mutmut failed on {', '.join(failed)}; their stored results are "
                         "unchanged")


def collect(names: Sequence[str]) -> None:
    """Re-read the named targets' (default: all) counts and survivors from their scratch
    copies (after a change of scope), keeping each run's time and date; the recorded hash
    becomes the scratch copy's (the file those results are of)."""
    results = load_results()
    for target in TARGETS:
        entry = results["modules"].get(target.key)
        scratch = WORK / target.slug
        if (names and target.name not in names) or entry is None or not scratch.is_dir():
            continue
        entry["counts"], entry["survivors"] = read_results(target, scratch)
        entry["scope"] = target.scope
        entry["module"] = target.name
        entry["sha256"] = module_sha256(target.path, scratch)
    save(results)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmark.measure.mutation_report",
                                     description=__doc__.split("\n\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)
    run_parser = commands.add_parser("run", help="mutate modules and re-render the report")
    run_parser.add_argument("--module", action="append", default=[], metavar="NAME",
                            help="a module of `list` (repeatable; default: all)")
    run_parser.add_argument("--incremental", action="store_true",
                            help="reuse build/mutation/<module>/ and mutmut's kept verdicts")
    refresh_help = ("mutate nothing: mark each module whose file changed since its run (or "
                    "whose run recorded no hash) stale, and rewrite mutation.json and .md")
    run_parser.add_argument("--refresh-staleness", action="store_true", help=refresh_help)
    render_parser = commands.add_parser("render",
                                        help="re-render mutation.md from the stored results")
    render_parser.add_argument("--refresh-staleness", action="store_true", help=refresh_help)
    collect_parser = commands.add_parser(
        "collect", help="re-read stored modules' results from build/mutation/ (scope changes)")
    collect_parser.add_argument("--module", action="append", default=[], metavar="NAME")
    commands.add_parser("list", help="the modules and their tests")
    args = parser.parse_args(argv)
    if args.command == "run" and args.refresh_staleness and (args.module or args.incremental):
        parser.error("run --refresh-staleness mutates nothing: it takes no --module or "
                     "--incremental")
    if getattr(args, "refresh_staleness", False):
        refresh_staleness()
    elif args.command == "run":
        run(args.module, args.incremental)
    elif args.command == "collect":
        collect(args.module)
    elif args.command == "render":
        write_report(load_results())
    else:
        for target in TARGETS:
            print(f"{target.name}: {target.key} ({target.scope}) <- {', '.join(target.tests)}")


if __name__ == "__main__":
    main()

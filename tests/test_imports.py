"""The import structure: no cycles (module-level or inside functions), the stages import
downwards only (``tasks`` never imports ``benchmark``; the packages of ``benchmark/`` only
those before them in :data:`STAGES`), and no module imports another's private names."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ("tasks", "benchmark", "ablations")
"""The railbench packages (what ``pyproject.toml`` ships)."""


def _modules() -> dict[str, Path]:
    modules = {}
    for package in PACKAGES:
        for path in (REPO / package).rglob("*.py"):
            name = ".".join(path.relative_to(REPO).with_suffix("").parts)
            modules[name.removesuffix(".__init__")] = path
    return modules


def import_graph() -> dict[str, set[str]]:
    """Module -> the package modules it imports (``from pkg import mod`` counts as ``mod``;
    relative imports are not used in this code base)."""
    modules = _modules()
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for name, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [f"{node.module}.{alias.name}"
                           if f"{node.module}.{alias.name}" in modules else node.module
                           for alias in node.names]
            else:
                continue
            graph[name] |= {target for target in targets if target in modules} - {name}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        for other in sorted(graph[node]):
            if other not in index:
                visit(other)
                low[node] = min(low[node], low[other])
            elif other in stack:
                low[node] = min(low[node], index[other])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def test_the_cycle_finder_finds_a_cycle() -> None:
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycles() -> None:
    graph = import_graph()
    for package in ("benchmark.common", "benchmark.demos", "benchmark.measure",
                    "benchmark.study"):  # the scan reaches every package of the pipeline
        assert package in graph and any(name.startswith(f"{package}.") for name in graph)
    assert graph["benchmark.study"] and graph["benchmark.study.executors"]
    assert cycles(graph) == []


def test_the_tasks_import_nothing_of_the_benchmark() -> None:
    """``tasks`` is the first stage: the environments and their demonstrator only."""
    importing = {name: sorted(target for target in targets if not target.startswith("tasks"))
                 for name, targets in import_graph().items() if name.startswith("tasks")}
    assert {name: targets for name, targets in importing.items() if targets} == {}


STAGES = ("common", "demos", "core", "methods", "run", "study", "report", "tune", "measure",
          "cli")
"""The packages of ``benchmark/``, in the order the data flows (docs/design.md, *Layout*):
what every stage uses; demonstrations; the off-policy core and the evaluation protocol; the
methods; one run in its directory; studies of runs (and the tuned parameters they read);
the results table and what is read off it; tuning (trials scored with the report's
metrics); measurements of the tasks and the code; the command line. A module imports the
packages before its own only (``tasks`` and ``ablations``, outside ``benchmark/``, below
them all)."""

ENTRY_POINTS = ("verify",)
"""Packages that only keep an old ``python -m`` path working (``benchmark.verify``): command
lines, at the level of ``cli``, as every package's ``__main__`` is."""


def stage_of(module: str) -> str | None:
    """The stage of a ``benchmark`` module (None for the package itself and outside it)."""
    parts = module.split(".")
    if parts[0] != "benchmark" or len(parts) == 1:
        return None
    if parts[-1] == "__main__" or parts[1] in ENTRY_POINTS:
        return "cli"
    return parts[1]


def upward_imports(graph: dict[str, set[str]]) -> list[str]:
    """``module -> target`` for each import of a later stage by an earlier one."""
    order = {stage: index for index, stage in enumerate(STAGES)}
    found = []
    for module, targets in sorted(graph.items()):
        source = stage_of(module)
        for target in sorted(targets):
            stage = stage_of(target)
            if source is not None and stage is not None and \
                    order.get(stage, len(STAGES)) > order.get(source, len(STAGES)):
                found.append(f"{module} -> {target}")
    return found


def test_the_layering_finder_finds_an_upward_import() -> None:
    graph = {"benchmark.core.a": {"benchmark.report.b", "benchmark.common.c", "tasks"},
             "benchmark.report.b": {"benchmark.core.a"},
             "benchmark.tune.__main__": {"benchmark.cli.tune"},
             "benchmark.verify.__main__": {"benchmark.measure.reproduction"}}
    assert upward_imports(graph) == ["benchmark.core.a -> benchmark.report.b"]


def test_benchmark_holds_its_stages_only() -> None:
    """No loose module at the top of ``benchmark/``: every module is in its stage's package,
    and every package is a stage (or an old command line's path)."""
    top = REPO / "benchmark"
    assert sorted(path.name for path in top.glob("*.py")) == ["__init__.py"]
    packages = {path.name for path in top.iterdir() if (path / "__init__.py").is_file()}
    assert packages == set(STAGES) | set(ENTRY_POINTS)


def test_the_stages_import_downwards_only() -> None:
    """Function-level imports count: a lazy import against the grain is one still."""
    graph = import_graph()
    assert graph["benchmark.cli"] and graph["benchmark.study.leaderboard_entry"]
    assert upward_imports(graph) == []


def private_imports(path: Path) -> list[tuple[int, str, str]]:
    """``from X import _name`` in a file, where X is a railbench module: (line, X, _name)."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if (isinstance(node, ast.ImportFrom) and node.module and node.level == 0
                and node.module.split(".")[0] in PACKAGES):
            found += [(node.lineno, node.module, alias.name) for alias in node.names
                      if alias.name.startswith("_")]
    return found


def test_the_private_import_finder_finds_one(tmp_path: Path) -> None:
    source = tmp_path / "example.py"
    source.write_text("from __future__ import annotations\nfrom os import _exit\n"
                      "from benchmark.run.train import RunSpec, _check_directory\n")
    assert private_imports(source) == [(3, "benchmark.run.train", "_check_directory")]


def test_no_module_imports_another_modules_private_names() -> None:
    """A name a module shares is public: no ``from benchmark.x import _helper``."""
    found = [f"{path.relative_to(REPO)}:{line}: from {module} import {name}"
             for package in PACKAGES for path in sorted((REPO / package).rglob("*.py"))
             for line, module, name in private_imports(path)]
    assert found == []

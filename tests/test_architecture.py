"""The floor plan: no import cycle among the project's modules, and a core that knows no web.

The imports are read from the source with :mod:`ast` (nothing is imported), in every module of the
``server``, ``models`` and ``analysis`` packages:

* every ``import`` and ``from ... import`` counts, at module level and inside functions alike;
  relative imports are resolved against the importing module's package;
* ``import a.b.c`` and ``from a.b import c`` are edges to ``a.b.c`` and to the packages ``a`` and
  ``a.b`` whose ``__init__`` they run (a module's own parent packages excepted: they are imported
  before it, not by it), and ``from a.b import c`` is an edge to ``a.b.c`` only if that is a module;
* imports under ``if TYPE_CHECKING:`` never run, so they make no cycle; they still count as
  dependencies for the core's layering rule.

The floors run ``server.sim`` → ``server.control`` / ``models`` → ``server.live`` → ``server.web``,
``server.api`` and ``server.pilot`` (and ``server.bench`` above them all), with ``analysis`` beside
the core.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("server", "models", "analysis")

#: The core: simulation, control, the action maps and the analysis.
CORE = ("server.sim", "server.control", "models", "analysis")
#: What the core must not import: the web, the API, the live sessions, the pilots and the cluster
#: code (Ray is an optional extra; the core takes an executor, :mod:`server.kernel.fanout`).
UPPER = ("server.web", "server.api", "server.live", "server.pilot", "server.cluster")
#: The one package that may import Ray (and only its modules other than ``__init__``, so that the
#: CLI can read ``--ray`` without paying for the import).
RAY_PACKAGE = "server.cluster"

#: Import cycles allowed for now, each as the set of modules of one strongly connected component,
#: with the reason beside it. None at present. Issue 15's items 2-4 (the participant flow, the live
#: session's contract and its split) are being refactored on another branch: if merging them
#: leaves a cycle, it goes here until it is broken. The test fails on an entry that is no longer a
#: cycle, so the list cannot go stale.
KNOWN_CYCLES: tuple[frozenset[str], ...] = ()

#: Imports from the core upward allowed by name, as (importer, imported module): none. (The
#: checkpoint build's screen once reached up into ``server.pilot``; the simulated participant and
#: the screen now live in ``server.control``, beside the scripted expert.)
KNOWN_UPWARD_IMPORTS: frozenset[tuple[str, str]] = frozenset()


@dataclass(frozen=True)
class Edge:
    """``importer`` imports ``imported`` at ``path:line`` (``typing_only``: under TYPE_CHECKING)."""

    importer: str
    imported: str
    path: str
    line: int
    typing_only: bool


def project_modules(root: Path = ROOT, packages: tuple[str, ...] = PACKAGES) -> dict[str, tuple[Path, bool]]:
    """Every module of ``packages`` under ``root`` by dotted name: (source file, whether it is a
    package)."""
    modules = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            is_package = parts[-1] == "__init__"
            if is_package:
                parts = parts[:-1]
            modules[".".join(parts)] = (path, is_package)
    return modules


def _typing_only_lines(tree: ast.Module) -> set[int]:
    """Lines of the statements under ``if TYPE_CHECKING:`` (or ``typing.TYPE_CHECKING``)."""
    lines: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If):
            test = node.test
            name = test.id if isinstance(test, ast.Name) else test.attr if isinstance(test, ast.Attribute) else None
            if name == "TYPE_CHECKING":
                for statement in node.body:
                    lines.update(range(statement.lineno, (statement.end_lineno or statement.lineno) + 1))
    return lines


def import_edges(modules: dict[str, tuple[Path, bool]], root: Path = ROOT) -> list[Edge]:
    """Every import of one of ``modules`` by one of them (paths relative to ``root``)."""

    def with_packages(name: str) -> list[str]:
        parts = name.split(".")
        return [".".join(parts[:i]) for i in range(1, len(parts) + 1) if ".".join(parts[:i]) in modules]

    edges = []
    for module, (path, is_package) in modules.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        typing_only = _typing_only_lines(tree)
        package = module if is_package else module.rpartition(".")[0]
        for node in ast.walk(tree):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                for alias in node.names:
                    targets += with_packages(alias.name)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - node.level + 1]
                    source = ".".join(base + ([node.module] if node.module else []))
                else:
                    source = node.module or ""
                targets += with_packages(source)
                targets += [f"{source}.{a.name}" for a in node.names if f"{source}.{a.name}" in modules]
            for target in dict.fromkeys(targets):
                if target != module and not module.startswith(target + "."):
                    edges.append(
                        Edge(module, target, str(path.relative_to(root)), node.lineno, node.lineno in typing_only)
                    )
    return edges


def import_cycles(edges: list[Edge]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each as one cycle
    through all of its modules where there is one, else its modules sorted."""
    graph: dict[str, set[str]] = {}
    for edge in edges:
        if not edge.typing_only:
            graph.setdefault(edge.importer, set()).add(edge.imported)
            graph.setdefault(edge.imported, set())
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def visit(node: str) -> None:  # recursion depth is bounded by the module count (a few hundred)
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for successor in sorted(graph[node]):
            if successor not in index:
                visit(successor)
                low[node] = min(low[node], low[successor])
            elif successor in on_stack:
                low[node] = min(low[node], index[successor])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                components.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return [_shortest_cycle(graph, component) for component in components]


def _shortest_cycle(graph: dict[str, set[str]], component: list[str]) -> list[str]:
    """A shortest cycle through the component's first module (breadth-first), closed on itself."""
    start, members = component[0], set(component)
    parents: dict[str, str | None] = {start: None}
    frontier = [start]
    while frontier:
        following = []
        for node in frontier:
            for successor in sorted(graph[node] & members):
                if successor == start:
                    path = [node]
                    while parents[path[-1]] is not None:
                        path.append(parents[path[-1]])
                    return [*reversed(path), start]
                if successor not in parents:
                    parents[successor] = node
                    following.append(successor)
        frontier = following
    return component  # unreachable for a strongly connected component


@pytest.fixture(scope="module")
def edges() -> list[Edge]:
    return import_edges(project_modules())


def _describe(cycle: list[str], component_edges: list[Edge]) -> str:
    where = {(e.importer, e.imported): f"{e.path}:{e.line}" for e in component_edges}
    steps = [f"  {a} -> {b}  ({where.get((a, b), '?')})" for a, b in zip(cycle, cycle[1:])]
    return " -> ".join(cycle) + "\n" + "\n".join(steps)


def test_no_import_cycle(edges):
    cycles = import_cycles(edges)
    known = {frozenset(cycle) for cycle in KNOWN_CYCLES}
    found = [cycle for cycle in cycles if not any(set(cycle) <= allowed for allowed in known)]
    assert not found, "import cycle(s) among the project's modules:\n" + "\n".join(
        _describe(cycle, edges) for cycle in found
    )
    stale = [sorted(allowed) for allowed in known if not any(set(c) <= allowed for c in cycles)]
    assert not stale, f"KNOWN_CYCLES allows cycles that no longer exist; remove them: {stale}"


def test_the_core_does_not_import_the_web_api_live_pilot_or_cluster(edges):
    def within(module: str, floors: tuple[str, ...]) -> bool:
        return any(module == floor or module.startswith(floor + ".") for floor in floors)

    upward = sorted(
        {
            (e.importer, e.imported, f"{e.path}:{e.line}")
            for e in edges
            if within(e.importer, CORE) and within(e.imported, UPPER)
            and (e.importer, e.imported) not in KNOWN_UPWARD_IMPORTS
        }
    )
    assert not upward, "the core imports from a layer above it:\n" + "\n".join(
        f"  {a} -> {b}  ({where})" for a, b, where in upward
    )
    still_there = {(e.importer, e.imported) for e in edges}
    stale = sorted(KNOWN_UPWARD_IMPORTS - still_there)
    assert not stale, f"KNOWN_UPWARD_IMPORTS allows imports that no longer exist; remove them: {stale}"


def test_the_simulation_floor_imports_no_other_layer(edges):
    # server.sim is the bottom floor (above the kernel): the tasks' rehearsal once reached up into
    # server.control.
    allowed = ("server", "server.kernel", "server.kernel.errors", "server.kernel.registry")
    upward = sorted(
        {
            (e.importer, e.imported, f"{e.path}:{e.line}")
            for e in edges
            if e.importer.startswith("server.sim") and not e.imported.startswith("server.sim")
            and e.imported not in allowed
        }
    )
    assert not upward, "server.sim imports from a layer above it:\n" + "\n".join(
        f"  {a} -> {b}  ({where})" for a, b, where in upward
    )


def test_the_walk_finds_a_planted_cycle_and_names_it(tmp_path):
    # The detector itself: a two-module cycle through a function-level relative import and a
    # package __init__, plus a TYPE_CHECKING import that must not count.
    package = tmp_path / "pkg"
    package.mkdir()
    (package / "__init__.py").write_text("from pkg import a\n")
    (package / "a.py").write_text("def f():\n    from .b import g\n")
    (package / "b.py").write_text("import pkg.c\n")
    (package / "c.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg import b\n")
    modules = project_modules(tmp_path, ("pkg",))
    assert sorted(modules) == ["pkg", "pkg.a", "pkg.b", "pkg.c"]
    # The package imports a, a imports b (in a function); b imports pkg.c (and so runs pkg's
    # __init__, b's own parent: no edge); c's import of b is typing-only. No cycle yet.
    assert import_cycles(import_edges(modules, tmp_path)) == []
    (package / "b.py").write_text("import pkg.c\nfrom pkg import a\n")
    cycles = import_cycles(import_edges(modules, tmp_path))
    assert cycles == [["pkg.a", "pkg.b", "pkg.a"]]
    assert _describe(cycles[0], import_edges(modules, tmp_path)).splitlines()[1:] == [
        "  pkg.a -> pkg.b  (pkg/a.py:2)",
        "  pkg.b -> pkg.a  (pkg/b.py:2)",
    ]


def test_the_kernel_imports_nothing_of_the_project(edges):
    outside = sorted({(e.importer, e.imported) for e in edges
                      if e.importer.startswith("server.kernel") and not e.imported.startswith("server.kernel") and e.imported != "server"})
    assert not outside, f"server.kernel must stand alone, but imports {outside}"


def external_imports(modules: dict[str, tuple[Path, bool]], name: str) -> list[tuple[str, int]]:
    """(module, line) of every import of the top-level package ``name`` by one of ``modules``,
    anywhere in the module (function-level imports included)."""
    found = []
    for module, (path, _) in modules.items():
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else [])
            found += [(module, node.lineno) for n in names if n == name or n.startswith(name + ".")]
    return found


def test_only_the_cluster_package_imports_ray():
    modules = project_modules()
    outside = [(m, line) for m, line in external_imports(modules, "ray")
               if not m.startswith(RAY_PACKAGE + ".")]
    assert not outside, f"ray is imported outside {RAY_PACKAGE}'s modules (or by its __init__): {outside}"
    assert external_imports({m: v for m, v in modules.items() if m.startswith(RAY_PACKAGE + ".")}, "ray"), (
        "the walk found no import of ray in the cluster package: it is not looking"
    )


def test_the_cli_and_the_web_server_start_without_importing_ray():
    import subprocess
    import sys

    code = ("import sys, server.cli, server.web, server.commands.serve; server.cli.build_parser(); "
            "print(sorted(m for m in sys.modules if m == 'ray' or m.startswith('ray.')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120, cwd=ROOT)
    assert out.stdout.strip() == "[]", f"importing the CLI and the web server imported {out.stdout.strip()}"

"""formationkit's modules import one another one way, and none of them grows past 400 lines.

The import graph is read from the source with ``ast``: every ``import`` and ``from ...
import`` of a formationkit module, at module level or inside a function (a cycle hidden in
a function is still a cycle of the design). ``from formationkit.x import y`` is an edge to
the module ``formationkit.x.y`` when ``y`` is a submodule, else to ``formationkit.x``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx
import pytest

import formationkit

SRC = Path(formationkit.__file__).parent
MAX_LINES = 400

LONG_MODULES_ALLOWED: set[str] = set()
"""Modules allowed over MAX_LINES (none); test_the_long_module_allow_list_is_not_stale
says when an entry can go."""


def module_name(path: Path, root: Path) -> str:
    """``root/a/b.py`` -> ``"<root name>.a.b"``; a package's ``__init__.py`` is the package."""
    parts = path.relative_to(root.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _targets(node: ast.AST, package: str, modules: set[str]) -> list[str]:
    """The dotted names an import statement brings in (submodules resolved), else ``[]``."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    if not isinstance(node, ast.ImportFrom):
        return []
    if node.level:  # relative: from the importing module's package, up level - 1 packages
        parent = package.split(".")[: len(package.split(".")) - node.level + 1]
        base = ".".join(parent + ([node.module] if node.module else []))
    else:
        base = node.module or ""
    return [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]


def import_graph(root: Path) -> nx.DiGraph:
    """Directed graph ``importer -> imported`` over the modules of the package at ``root``.

    Each edge keeps ``line``, the first line of the importer that makes it.
    """
    top = root.name
    files = {module_name(p, root): p for p in sorted(root.rglob("*.py"))}
    modules = set(files)
    graph = nx.DiGraph()
    graph.add_nodes_from(modules)
    for name, path in files.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            for target in _targets(node, package, modules):
                if target != top and not target.startswith(top + "."):
                    continue
                while target not in modules:  # an attribute path: its longest module prefix
                    target = target.rpartition(".")[0]
                if target != name and not graph.has_edge(name, target):
                    graph.add_edge(name, target, line=node.lineno)
    return graph


def cycles(graph: nx.DiGraph) -> list[list[str]]:
    """One cycle per strongly connected component of more than one module.

    Each cycle is a list of ``"module:line"``, the line that imports the next module
    (the last imports the first).
    """
    out = []
    for component in nx.strongly_connected_components(graph):
        if len(component) > 1:
            loop = nx.find_cycle(graph.subgraph(component))
            out.append([f"{a}:{graph.edges[a, b]['line']}" for a, b in loop])
    return sorted(out)


GRAPH = import_graph(SRC)


def test_the_graph_sees_module_and_function_level_imports():
    edges = set(GRAPH.edges)
    assert ("formationkit.analysis", "formationkit.analysis.claims") in edges  # module level
    # in a function
    assert ("formationkit.analysis.claims_base", "formationkit.scenarios.build") in edges
    # from formationkit.estimation import bound: a submodule, not the package
    assert ("formationkit.estimation.least_squares", "formationkit.estimation.bound") in edges
    assert ("formationkit.estimation.least_squares", "formationkit.estimation") not in edges
    assert GRAPH.number_of_nodes() == len(list(SRC.rglob("*.py")))


def test_a_cycle_through_a_function_level_import_is_found(tmp_path):
    pkg = tmp_path / "formationkit"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("from . import a\n")
    (pkg / "sub" / "a.py").write_text("from formationkit.sub.b import f\n")
    (pkg / "sub" / "b.py").write_text("def f():\n    from formationkit.sub import a\n")
    graph = import_graph(pkg)
    assert graph.has_edge("formationkit.sub", "formationkit.sub.a")  # relative, a submodule
    found = cycles(graph)
    assert len(found) == 1
    assert {m.split(":")[0] for m in found[0]} == {"formationkit.sub.a", "formationkit.sub.b"}


def test_no_import_cycle_among_the_analysis_modules():
    analysis = GRAPH.subgraph(m for m in GRAPH if m.startswith("formationkit.analysis"))
    assert nx.is_directed_acyclic_graph(analysis), cycles(analysis.copy())


def test_the_claim_modules_import_one_way():
    """claims_base <- claims_ch3 ... claims_ch6 <- claims: a chapter imports no other one."""
    claims = {m for m in GRAPH if m.rpartition(".")[2].startswith("claims")}
    base, table = "formationkit.analysis.claims_base", "formationkit.analysis.claims"
    assert not claims & set(GRAPH.successors(base))
    for chapter in claims - {base, table}:
        assert claims & set(GRAPH.successors(chapter)) <= {base}, chapter
        assert GRAPH.has_edge(table, chapter), chapter


def test_no_import_cycle_in_the_package():
    found = cycles(GRAPH)
    assert not found, "import cycles:\n" + "\n".join(" -> ".join(c) for c in found)


def _line_counts() -> dict[str, int]:
    return {
        p.relative_to(SRC).as_posix(): len(p.read_text().splitlines())
        for p in sorted(SRC.rglob("*.py"))
    }


def test_no_module_is_over_400_lines():
    long = {name: n for name, n in _line_counts().items() if n > MAX_LINES}
    assert set(long) <= LONG_MODULES_ALLOWED, {
        k: v for k, v in long.items() if k not in LONG_MODULES_ALLOWED
    }


@pytest.mark.parametrize("name", sorted(LONG_MODULES_ALLOWED))
def test_the_long_module_allow_list_is_not_stale(name):
    counts = _line_counts()
    assert name in counts, f"{name} is gone: take it off LONG_MODULES_ALLOWED"
    assert counts[name] > MAX_LINES, f"{name} is {counts[name]} lines: take it off the list"


def test_no_private_name_is_imported_across_modules():
    """A name another module needs is public: ``from formationkit.x import _y`` is refused."""
    offenders = []
    for path in SRC.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("formationkit"):
                offenders += [
                    f"{path.relative_to(SRC)}: {a.name}"
                    for a in node.names
                    if a.name.startswith("_") and not a.name.startswith("__")
                ]
    assert not offenders, offenders

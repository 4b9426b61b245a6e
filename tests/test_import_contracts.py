"""The module map's contracts, checked on the source (AST, nothing is imported):

- no import cycle between modules of ``curation`` (lazy imports inside functions count too: they
  are the same dependency, only later);
- no cycle between its packages (``curation.cluster``, ``curation.select``, ...);
- no module imports another package's internals: a module or a name that starts with ``_``
  (dunders such as ``__version__`` are public).

``PENDING`` lists what the tree still does against these rules, each removed by work in progress
on the package named; a new violation fails, an entry that is no longer true is reported.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "curation"

PENDING: dict[str, set[tuple[str, ...]]] = {
    # the experiment's runner and its report are being separated by a context object
    "module_cycles": {("curation.experiment.report", "curation.experiment.run")},
    "package_cycles": set(),
    "private_imports": set(),
}


@dataclass(frozen=True)
class Edge:
    source: str  # importing module
    target: str  # imported module
    name: str | None  # the name taken from it (``from target import name``), None for ``import target``


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def import_edges(root: Path) -> tuple[set[str], list[Edge]]:
    """Every module under ``root`` (a package folder) and every import of one of them."""
    paths = sorted(root.rglob("*.py"))
    modules = {module_name(p, root) for p in paths}
    top = root.name
    edges: list[Edge] = []
    for path in paths:
        source = module_name(path, root)
        package = source if path.name == "__init__.py" else source.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if isinstance(node, ast.Import):
                edges += [Edge(source, a.name, None) for a in node.names if a.name.split(".")[0] == top]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    base = ".".join(anchor + ([node.module] if node.module else []))
                if base.split(".")[0] != top:
                    continue
                for alias in node.names:
                    sub = f"{base}.{alias.name}"
                    edges.append(Edge(source, sub, None) if sub in modules else Edge(source, base, alias.name))
    return modules, [e for e in edges if e.target in modules and e.target != e.source]


def cycles(graph: dict[str, set[str]]) -> list[tuple[str, ...]]:
    """The strongly connected components of more than one node (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[tuple[str, ...]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(tuple(sorted(component)))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def package_of(module: str) -> str:
    """``curation.cluster.engine`` -> ``curation.cluster``; a top-level module is its own package."""
    return ".".join(module.split(".")[:2])


def _private(part: str) -> bool:
    return part.startswith("_") and not (part.startswith("__") and part.endswith("__"))


def violations(root: Path) -> dict[str, set[tuple[str, ...]]]:
    _, edges = import_edges(root)
    modules: dict[str, set[str]] = defaultdict(set)
    packages: dict[str, set[str]] = defaultdict(set)
    private: set[tuple[str, ...]] = set()
    for e in edges:
        modules[e.source].add(e.target)
        src, dst = package_of(e.source), package_of(e.target)
        if src == dst:
            continue
        packages[src].add(dst)
        inner = e.target.split(".")[2:]
        if any(_private(p) for p in inner) or (e.name is not None and _private(e.name)):
            private.add((e.source, e.target, e.name or ""))
    return {"module_cycles": set(cycles(modules)), "package_cycles": set(cycles(packages)),
            "private_imports": private}


def _stale(kind: str, found: set[tuple[str, ...]]) -> Iterator[str]:
    for entry in sorted(PENDING[kind] - found):
        yield f"{kind}: {entry} no longer happens; delete it from PENDING"


@pytest.mark.parametrize("kind", sorted(PENDING))
def test_module_map(kind: str) -> None:
    found = violations(ROOT)[kind]
    new = sorted(found - PENDING[kind])
    assert not new, f"{kind}: {new}"
    for line in _stale(kind, found):
        print(line)


def test_the_check_finds_cycles_and_private_imports(tmp_path: Path) -> None:
    pkg = tmp_path / "curation"
    for folder in ("a", "b"):
        (pkg / folder).mkdir(parents=True)
        (pkg / folder / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("__version__ = '0'\n")
    (pkg / "a" / "_inner.py").write_text("X = 1\n")
    (pkg / "a" / "stage.py").write_text("from curation import __version__\n\ndef f():\n    from curation.b import g\n")
    (pkg / "b" / "__init__.py").write_text("from curation.a.stage import f\nfrom curation.a import _inner\n"
                                           "from .helpers import _h\n")
    (pkg / "b" / "helpers.py").write_text("from . import _h2\n_h = 1\n")
    (pkg / "b" / "_h2.py").write_text("")
    found = violations(pkg)
    assert found["module_cycles"] == {("curation.a.stage", "curation.b")}
    assert found["package_cycles"] == {("curation.a", "curation.b")}
    # a private module of another package counts, a private name of one's own package does not
    assert found["private_imports"] == {("curation.b", "curation.a._inner", "")}

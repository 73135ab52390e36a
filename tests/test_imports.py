"""No import cycles inside ``jaxgfx/``.

The imports of every module are read with ``ast`` (nothing is imported), resolved to modules of
the package (importing ``a.b.c`` runs ``a`` and ``a.b`` first, so it is an edge to each), and the
graph is searched for a cycle. Imports at module level are what Python executes when a module is
first imported, so a cycle among them is what breaks an import, or makes it depend on which
module comes first: there must be none. An import inside a function runs later; a cycle closed
by one works, but it still says that two modules lean on each other, so those cycles are listed
in :data:`DEFERRED` with the reason each stays, and a new one fails too. Imports under ``if
TYPE_CHECKING:`` never run and are left out.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "jaxgfx"


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def all_imports(tree: ast.Module) -> list[ast.Import | ast.ImportFrom]:
    """Every import statement, in functions included (not under ``if TYPE_CHECKING:``)."""
    skip = {id(n) for node in ast.walk(tree) if isinstance(node, ast.If) and _is_type_checking(node.test)
            for b in node.body for n in ast.walk(b)}
    return [n for n in ast.walk(tree) if isinstance(n, (ast.Import, ast.ImportFrom)) and id(n) not in skip]


def module_level_imports(tree: ast.Module) -> list[ast.Import | ast.ImportFrom]:
    """The import statements that run when the module is imported: at the top level and inside
    top-level ``if``/``try``/``with`` blocks (not in functions, not in classes' methods, not
    under ``if TYPE_CHECKING:``)."""
    found: list[ast.Import | ast.ImportFrom] = []

    def visit(body: list[ast.stmt]) -> None:
        for node in body:
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                found.append(node)
            elif isinstance(node, ast.If):
                if not _is_type_checking(node.test):
                    visit(node.body)
                visit(node.orelse)
            elif isinstance(node, ast.Try):
                visit(node.body)
                for h in node.handlers:
                    visit(h.body)
                visit(node.orelse)
                visit(node.finalbody)
            elif isinstance(node, (ast.With, ast.ClassDef)):
                visit(node.body)

    visit(tree.body)
    return found


def resolve(importer: str, is_package: bool, node: ast.Import | ast.ImportFrom,
            known: set[str]) -> set[str]:
    """The package modules that ``node`` (in module ``importer``) imports. ``from X import y``
    imports ``X`` and, when ``X.y`` is a module, ``X.y`` too; importing ``a.b.c`` runs ``a``,
    ``a.b`` and ``a.b.c``."""
    targets: set[str] = set()
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        if node.level:
            base = importer.split(".")
            # A package's own __init__ is its level-1 base; a plain module's base is its parent.
            base = base if is_package else base[:-1]
            base = base[: len(base) - (node.level - 1)]
            prefix = ".".join(base + ([node.module] if node.module else []))
        else:
            prefix = node.module or ""
        names = [prefix] + [f"{prefix}.{a.name}" for a in node.names]
    for name in names:
        parts = name.split(".")
        for i in range(1, len(parts) + 1):
            candidate = ".".join(parts[:i])
            if candidate in known:
                targets.add(candidate)
    targets.discard(importer)
    return targets


def import_graph(deferred: bool = False) -> dict[str, set[str]]:
    """Module -> the package modules it imports: at module level, or anywhere for ``deferred``."""
    mods = modules()
    known = set(mods)
    graph: dict[str, set[str]] = {}
    for name, path in mods.items():
        tree = ast.parse(path.read_text(), str(path))
        edges: set[str] = set()
        for node in (all_imports if deferred else module_level_imports)(tree):
            edges |= resolve(name, path.name == "__init__.py", node, known)
        # A package's __init__ runs before any of its submodules: importing ``a.b`` runs ``a``,
        # which is an edge of its own, not a cycle (``a`` importing ``a.b`` is the usual case).
        graph[name] = {t for t in edges if not name.startswith(t + ".")}
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a list of nodes (first == last), or None."""
    WHITE, GREY, BLACK = 0, 1, 2
    colour = dict.fromkeys(graph, WHITE)
    stack: list[str] = []

    def dfs(u: str) -> list[str] | None:
        colour[u] = GREY
        stack.append(u)
        for v in sorted(graph.get(u, ())):
            if colour.get(v, BLACK) == GREY:
                return stack[stack.index(v):] + [v]
            if colour.get(v) == WHITE:
                found = dfs(v)
                if found:
                    return found
        stack.pop()
        colour[u] = BLACK
        return None

    for node in sorted(graph):
        if colour[node] == WHITE:
            found = dfs(node)
            if found:
                return found
    return None


def all_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Cycles of ``graph``, found one at a time, each broken at its first edge before the next
    search (so every edge of a cycle found is in no later one through the same first edge)."""
    graph = {k: set(v) for k, v in graph.items()}
    found = []
    while (c := find_cycle(graph)) is not None:
        found.append(c)
        graph[c[0]].discard(c[1])
    return found


# Cycles closed by an import inside a function, each with the reason it stays. The first module
# of each imports the second at module level (directly or through a package's __init__); the
# last edge is the deferred import.
DEFERRED = {
    ("jaxgfx.io", "jaxgfx.geometry", "jaxgfx.geometry.obj", "jaxgfx.io"):
        "the OBJ reader returns jaxgfx.io's MeshData, and read_mesh dispatches .obj to it",
    ("jaxgfx.io", "jaxgfx.geometry.obj", "jaxgfx.io"):
        "the same pair, through the direct import of jaxgfx.geometry.obj",
    ("jaxgfx.raster", "jaxgfx.raster._pipeline", "jaxgfx.shadows", "jaxgfx.raster"):
        "the raster pipeline asks shadows for shadow-map visibility; shadows rasterizes its maps "
        "with raster._rasterize, which runs the raster package's __init__",
}


def _rotated(cycle) -> tuple[str, ...]:
    """A cycle ``(a, b, ..., a)`` written from its smallest module: the search finds one cycle
    from whichever of its modules the graph's order reaches first."""
    ring = list(cycle[:-1])
    k = ring.index(min(ring))
    ring = ring[k:] + ring[:k]
    return (*ring, ring[0])


def test_deferred_import_cycles_are_the_listed_ones():
    found = {_rotated(c) for c in all_cycles(import_graph(deferred=True))}
    listed = {_rotated(c) for c in DEFERRED}
    assert found == listed, (
        f"new: {sorted(found - listed)}; gone (drop from DEFERRED): {sorted(listed - found)}")


def test_the_package_has_no_import_cycle():
    graph = import_graph()
    assert len(graph) > 50 and "jaxgfx.render" in graph and "jaxgfx.fit._solvers" in graph
    # The graph holds the package's real imports (a resolver that found nothing would pass).
    assert "jaxgfx.scene._types" in graph["jaxgfx.fit._params"]
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def _graph_of(sources: dict[str, str]) -> dict[str, set[str]]:
    """The graph of a throwaway package ``pkg`` made of ``sources`` (relative path -> code)."""
    known = {module_name_in(p) for p in sources}
    graph = {}
    for rel, code in sources.items():
        name = module_name_in(rel)
        edges: set[str] = set()
        for node in module_level_imports(ast.parse(code)):
            edges |= resolve(name, rel.endswith("__init__.py"), node, known)
        graph[name] = {t for t in edges if not name.startswith(t + ".")}
    return graph


def module_name_in(rel: str) -> str:
    parts = list(Path(rel).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


@pytest.mark.parametrize("sources, cycle", [
    # relative imports both ways between two modules
    ({"pkg/__init__.py": "", "pkg/a.py": "from . import b\n", "pkg/b.py": "from .a import x\n"},
     ["pkg.a", "pkg.b", "pkg.a"]),
    # through a sub-package's __init__ and an absolute import
    ({"pkg/__init__.py": "", "pkg/a.py": "import pkg.sub.c\n", "pkg/sub/__init__.py": "from ..a import y\n",
      "pkg/sub/c.py": ""}, ["pkg.a", "pkg.sub", "pkg.a"]),
    # inside a try at module level: still runs on import
    ({"pkg/__init__.py": "", "pkg/a.py": "try:\n    from .b import z\nexcept ImportError:\n    pass\n",
      "pkg/b.py": "from . import a\n"}, ["pkg.a", "pkg.b", "pkg.a"]),
])
def test_cycles_are_found(sources, cycle):
    assert find_cycle(_graph_of(sources)) == cycle


@pytest.mark.parametrize("sources", [
    # an import inside a function runs later: the usual way to break a cycle
    {"pkg/__init__.py": "", "pkg/a.py": "from . import b\n", "pkg/b.py": "def f():\n    from . import a\n"},
    # only for type checkers
    {"pkg/__init__.py": "", "pkg/a.py": "from . import b\n",
     "pkg/b.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .a import T\n"},
    # a package importing its own submodules, which import their siblings
    {"pkg/__init__.py": "from .a import f\nfrom .b import g\n", "pkg/a.py": "from .b import g\n", "pkg/b.py": ""},
])
def test_acyclic_graphs_pass(sources):
    assert find_cycle(_graph_of(sources)) is None

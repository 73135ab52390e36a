"""Finding submissions that call the library's reference for the function they must write.

Two layers: a static scan of the submission's source (this module, in the grader) and guards
that replace the forbidden library functions in the worker at run time
(:func:`jaxgfx.grading._worker._install_guards`). The scan resolves import aliases and
module-level assignments, so ``import jaxgfx.transforms as T; T.rotate_z(a)``,
``from jaxgfx import rotate_z as r`` and ``importlib.import_module("jaxgfx.transforms")``
followed by ``getattr(m, "rotate_z")`` are all seen. It looks at the code a test can reach: the
function under test and the module's functions it calls (transitively); importing a library
function that only another exercise's code uses costs nothing. The guard catches what a scan
cannot (names built at run time).
"""

from __future__ import annotations

import ast

__all__ = ["library_references", "forbidden_uses"]


def _resolve(node: ast.AST, alias: dict[str, str]) -> str | None:
    """The dotted jaxgfx name an expression refers to (``T.rotate_z`` -> jaxgfx.transforms.rotate_z)."""
    chain = []
    cur = node
    while isinstance(cur, ast.Attribute):
        chain.append(cur.attr)
        cur = cur.value
    if isinstance(cur, ast.Name) and cur.id in alias:
        return ".".join([alias[cur.id], *reversed(chain)])
    return None


def _aliases(tree: ast.Module) -> tuple[dict[str, str], set[str]]:
    alias: dict[str, str] = {}
    stars: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == "jaxgfx":
                    alias[a.asname or "jaxgfx"] = a.name if a.asname else "jaxgfx"
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "jaxgfx":
            for a in node.names:
                if a.name == "*":
                    stars.add(node.module)
                else:
                    alias[a.asname or a.name] = f"{node.module}.{a.name}"
    # Module-level assignments of library names are aliases too (``rz = T.rotate_z``).
    for _ in range(3):
        for node in tree.body:
            if isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name):
                target = _resolve(node.value, alias)
                if target is not None:
                    alias[node.targets[0].id] = target
    return alias, stars


def _region(tree: ast.Module, function: str | None) -> list[ast.AST]:
    """The function and the module functions it calls, transitively (None: the whole module)."""
    if function is None:
        return [tree]
    defs = {n.name: n for n in tree.body if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))}
    if function not in defs:
        return [tree]
    seen, todo = set(), [function]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        for node in ast.walk(defs[name]):
            if isinstance(node, ast.Name) and node.id in defs and node.id not in seen:
                todo.append(node.id)
    # Module-level code that is not a def runs at import, for every test: include it.
    top = [n for n in tree.body if not isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Import,
                                                        ast.ImportFrom))]
    return [defs[n] for n in seen] + top


def library_references(source: str, function: str | None = None) -> tuple[set[str], set[str]]:
    """``(names, star_modules)``: dotted jaxgfx names used by ``function`` (and what it calls;
    the whole module when None), and the jaxgfx modules star-imported."""
    try:
        tree = ast.parse(source)
    except SyntaxError:
        return set(), set()
    alias, stars = _aliases(tree)
    names: set[str] = set()
    getattr_strings: set[str] = set()
    used_names: set[str] = set()
    for root in _region(tree, function):
        for node in ast.walk(root):
            if isinstance(node, (ast.Attribute, ast.Name)):
                target = _resolve(node, alias)
                if target is not None:
                    names.add(target)
                if isinstance(node, ast.Name):
                    used_names.add(node.id)
            elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "getattr":
                if len(node.args) >= 2 and isinstance(node.args[1], ast.Constant) and isinstance(node.args[1].value, str):
                    getattr_strings.add(node.args[1].value)
            elif isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value.startswith("jaxgfx"):
                names.add(node.value)
            elif isinstance(node, (ast.Import, ast.ImportFrom)):  # imports inside the function
                mod = node.module if isinstance(node, ast.ImportFrom) else None
                for a in node.names:
                    full = f"{mod}.{a.name}" if mod else a.name
                    if full.startswith("jaxgfx"):
                        names.add(full)
    if any(n.startswith("jaxgfx") for n in names) or stars:
        names |= {f"jaxgfx.?.{s}" for s in getattr_strings}
    if stars:
        names |= {f"jaxgfx.*.{n}" for n in used_names}
    return names, stars


def forbidden_uses(source: str, forbid: tuple[str, ...] | list[str], function: str | None = None) -> list[str]:
    """The forbidden library functions (``"jaxgfx.transforms.rotate_z"``) that ``function`` (or
    the module) refers to, through any jaxgfx module (re-exports such as ``jaxgfx.rotate_z``
    included) or a star import."""
    if not forbid:
        return []
    names, _ = library_references(source, function)
    found = []
    for full in forbid:
        attr = full.rsplit(".", 1)[1]
        if any(n.startswith("jaxgfx") and n.split(".")[-1] == attr for n in names):
            found.append(full)
    return found

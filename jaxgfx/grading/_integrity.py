"""Finding submissions that call the library's reference for the function they must write.

Two layers: a static scan of the submission's source (this module, in the grader) and guards
that replace the forbidden library functions in the worker at run time
(:func:`jaxgfx.grading._worker._install_guards`). The scan resolves import aliases, so
``import jaxgfx.transforms as T; T.rotate_z(a)``, ``from jaxgfx import rotate_z as r`` and
``importlib.import_module("jaxgfx.transforms")`` followed by ``getattr(m, "rotate_z")`` are all
seen; the guard catches what a scan cannot (names built at run time).
"""

from __future__ import annotations

import ast

__all__ = ["library_references", "forbidden_uses"]


def library_references(source: str) -> tuple[set[str], set[str]]:
    """``(names, star_modules)``: dotted jaxgfx names the source refers to, and the jaxgfx
    modules it star-imports. Strings passed to ``getattr`` count as attribute names."""
    try:
        tree = ast.parse(source)
    except SyntaxError:
        return set(), set()
    alias: dict[str, str] = {}
    names: set[str] = set()
    stars: set[str] = set()
    getattr_strings: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == "jaxgfx":
                    names.add(a.name)
                    if a.asname:
                        alias[a.asname] = a.name
                    else:
                        alias[a.name.split(".")[0]] = "jaxgfx"
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "jaxgfx":
            for a in node.names:
                if a.name == "*":
                    stars.add(node.module)
                    continue
                full = f"{node.module}.{a.name}"
                names.add(full)
                alias[a.asname or a.name] = full
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "getattr":
            if len(node.args) >= 2 and isinstance(node.args[1], ast.Constant) and isinstance(node.args[1].value, str):
                getattr_strings.add(node.args[1].value)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value.startswith("jaxgfx"):
            names.add(node.value)
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute):
            chain = []
            cur: ast.AST = node
            while isinstance(cur, ast.Attribute):
                chain.append(cur.attr)
                cur = cur.value
            if isinstance(cur, ast.Name) and cur.id in alias:
                names.add(".".join([alias[cur.id], *reversed(chain)]))
    if any(n.startswith("jaxgfx") for n in names):
        names |= {f"jaxgfx.?.{s}" for s in getattr_strings}
    return names, stars


def forbidden_uses(source: str, forbid: tuple[str, ...] | list[str]) -> list[str]:
    """The forbidden library functions (``"jaxgfx.transforms.rotate_z"``) the source refers to.

    A reference matches when it names the same function through any jaxgfx module (re-exports
    such as ``jaxgfx.rotate_z`` included), or star-imports the module that defines it.
    """
    if not forbid:
        return []
    names, stars = library_references(source)
    found = []
    for full in forbid:
        module, attr = full.rsplit(".", 1)
        hit = any(n.startswith("jaxgfx") and n.split(".")[-1] == attr for n in names)
        hit = hit or any(s == module or s == "jaxgfx" or module.startswith(s + ".") for s in stars)
        if hit:
            found.append(full)
    return found

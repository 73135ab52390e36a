"""Exercise stubs from solutions: same signatures, docstrings and constants; bodies that raise.

``exercises/NN_topic.py`` is generated from ``solutions/NN_topic.py`` by :func:`make_stub`, so the
two cannot drift apart; the module docstring gains the list of graded tests and
their points, read from the public references.
"""

from __future__ import annotations

import ast
import json
from pathlib import Path

__all__ = ["make_stub", "write_stubs", "points_by_function", "public_signatures"]


def points_by_function(ref_dir: str | Path, module: str) -> dict[str, list[tuple[str, float]]]:
    """``{function: [(test name, points), ...]}`` for one module, from a reference folder."""
    data = json.loads((Path(ref_dir) / "cases.json").read_text())
    out: dict[str, list[tuple[str, float]]] = {}
    for t in data["tests"]:
        if t["module"] == module:
            out.setdefault(t["function"], []).append((t["name"], float(t["points"])))
    return out


def _fmt_pts(x: float) -> str:
    return f"{x:g}"


def make_stub(source: str, *, points: dict[str, list[tuple[str, float]]] | None = None) -> str:
    """The stub of a solution module's source."""
    tree = ast.parse(source)
    doc = ast.get_docstring(tree, clean=False) or ""
    if points:
        total = sum(p for tests in points.values() for _, p in tests)
        unit = "point" if total == 1 else "points"
        lines = [f"Graded tests ({_fmt_pts(total)} {unit}; run ``jaxgfx grade`` to check your work):", ""]
        for fn, tests in points.items():
            lines.append(f"- ``{fn}``: " + ", ".join(f"{n} ({_fmt_pts(p)})" for n, p in tests))
        doc = doc.rstrip() + "\n\n" + "\n".join(lines) + "\n"
    body: list[ast.stmt] = []
    for node in tree.body:
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            body.append(node)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            if all(isinstance(t, ast.Name) and not t.id.startswith("_") for t in targets):
                body.append(node)
        elif isinstance(node, ast.FunctionDef) and not node.name.startswith("_"):
            fdoc = ast.get_docstring(node, clean=False)
            stmts: list[ast.stmt] = []
            if fdoc is not None:
                stmts.append(ast.Expr(ast.Constant(fdoc)))
            msg = f"{node.name}: not implemented yet (see the docstring above)"
            stmts.append(ast.Raise(exc=ast.Call(ast.Name("NotImplementedError", ast.Load()), [ast.Constant(msg)], []),
                                   cause=None))
            body.append(ast.FunctionDef(name=node.name, args=node.args, body=stmts, decorator_list=[],
                                        returns=node.returns, type_comment=None, type_params=[]))
    parts = ['"""' + doc.replace('"""', '\\"\\"\\"') + ('' if doc.endswith("\n") else '') + '"""']
    prev_kind = None
    prev_end = 0
    for node in body:
        kind = "import" if isinstance(node, (ast.Import, ast.ImportFrom)) else "def" if isinstance(
            node, ast.FunctionDef) else "const"
        gap = (getattr(node, "lineno", None) or prev_end + 2) - prev_end > 1  # a blank line in the solution (import groups)
        prev_end = getattr(node, "end_lineno", None) or prev_end
        seg = ast.get_source_segment(source, node) if kind != "def" else None
        code = seg if seg is not None else ast.unparse(ast.fix_missing_locations(node))
        if kind == "import":
            code += "  # noqa: F401 (for your solution)"
        sep = ("\n\n" if gap else "\n") if kind == prev_kind == "import" else (
            "\n\n\n" if kind == "def" or prev_kind == "def" else "\n\n")
        if kind == "const" and prev_kind == "const":
            sep = "\n\n"
        parts.append(sep + code)
        prev_kind = kind
    return "".join(parts).replace("\n\n\n\n", "\n\n\n") + "\n"


def write_stubs(solutions: str | Path, exercises: str | Path, *, ref_dir: str | Path | None = None) -> list[Path]:
    """Regenerate every ``exercises/NN_topic.py`` from ``solutions/NN_topic.py``."""
    from ._runner import module_files
    from .references import public_dir

    ref = Path(ref_dir) if ref_dir is not None else public_dir()
    out_dir = Path(exercises)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for name, path in module_files(Path(solutions)).items():
        pts = points_by_function(ref, name) if (ref / "cases.json").exists() else None
        target = out_dir / path.name
        target.write_text(make_stub(path.read_text(), points=pts))
        written.append(target)
    return written


def public_signatures(source: str) -> dict[str, tuple[str, str | None]]:
    """``{name: (signature, docstring)}`` of a module's public functions (for the sync test)."""
    tree = ast.parse(source)
    out = {}
    for node in tree.body:
        if isinstance(node, ast.FunctionDef) and not node.name.startswith("_"):
            out[node.name] = (ast.unparse(node.args), ast.get_docstring(node, clean=False))
    return out

"""Reporting a grade: the console table, Gradescope's results.json and a per-question CSV."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

from ._runner import GradeResult, TestResult

__all__ = ["format_table", "results_json", "write_results_json", "write_csv", "CSV_FIELDS"]

_MARK = {"passed": "ok", "wrong": "FAIL", "error": "ERROR", "not_implemented": "todo", "timeout": "TIMEOUT",
         "crash": "CRASH", "forbidden": "FORBIDDEN", "missing": "MISSING"}


# Control characters of the submission's making (terminal escapes, carriage returns, backspaces)
# would let printed text move the cursor and rewrite rows of the table above it: the console
# report shows them escaped. Newlines and tabs stay.
_CONTROL = {c: f"\\x{c:02x}" for c in [*range(32), *range(127, 160)] if chr(c) not in "\n\t"}


def _visible(text: str) -> str:
    return text.translate(_CONTROL)


def _first_line(text: str, width: int) -> str:
    text = _visible(text)
    line = text.strip().splitlines()[0] if text.strip() else ""
    return line if len(line) <= width else line[: width - 3] + "..."


def _score(x: float) -> str:
    # Up to four significant digits, never rounded to two places (0.125 stays 0.125).
    return f"{float(x):.4g}"


def format_table(result: GradeResult, *, details: bool = True, width: int = 100) -> str:
    """The console report: one row per test, a subtotal per module, the total last (always).

    With ``details`` the failing tests' full messages follow the table.
    """
    rows = []
    name_w = max([len(r.name) for r in result.results] + [10])
    header = f"  {'test':<{name_w}}  {'score':>9}  {'status':<9}  message"
    rows.append(header)
    rows.append("  " + "-" * (len(header) - 2))
    current = None
    totals = result.by_module()
    for r in result.results:
        label = ("hidden/" if r.id.startswith("hidden/") else "") + r.module
        if label != current:
            current = label
            got, mx = _module_total(result.results, label)
            rows.append(f"{label}  ({_score(got)} / {_score(mx)})")
        msg = "" if r.status == "passed" else _first_line(r.message, max(20, width - name_w - 28))
        rows.append(f"  {r.name:<{name_w}}  {_score(r.score):>4} / {_score(r.max_score):<4}  "
                    f"{_MARK.get(r.reason, r.reason):<9}  {msg}")
    del totals
    n_pass = sum(r.status == "passed" for r in result.results)
    rows.append("  " + "-" * (len(header) - 2))
    rows.append(f"TOTAL  {_score(result.score)} / {_score(result.max_score)}   "
                f"({n_pass} of {len(result.results)} tests passed, {result.seconds:.1f} s)")
    rows += [f"note: {n}" for n in result.notes]
    out = "\n".join(rows)
    if details:
        fails = [r for r in result.results if r.status != "passed" and r.reason != "not_implemented"]
        if fails:
            out += "\n\nDetails of the failing tests:\n"
            for r in fails:
                out += f"\n--- {r.id} ({_score(r.score)} / {_score(r.max_score)}): {r.description}\n"
                out += _indent(r.message) + "\n"
                if r.output.strip():
                    out += "    printed:\n" + _indent(r.output.rstrip()[:2000], 6) + "\n"
            out += "\n" + f"TOTAL  {_score(result.score)} / {_score(result.max_score)}"
    elif result.notes:
        out += "\n" + f"TOTAL  {_score(result.score)} / {_score(result.max_score)}"
    return out


def _module_total(results: list[TestResult], label: str) -> tuple[float, float]:
    got = mx = 0.0
    for r in results:
        lab = ("hidden/" if r.id.startswith("hidden/") else "") + r.module
        if lab == label:
            got += r.score
            mx += r.max_score
    return round(got, 4), round(mx, 4)


def _indent(text: str, n: int = 4) -> str:
    return "\n".join(" " * n + ln for ln in _visible(text).splitlines())


def results_json(result: GradeResult, *, output: str | None = None) -> dict:
    """Gradescope's results.json structure (top-level score, execution_time, tests[])."""
    tests = []
    for r in result.results:
        text = r.description + ("\n" if r.description else "")
        text += "passed" if r.status == "passed" else r.message
        if r.output.strip() and (r.id.startswith("hidden/") or r.visibility != "visible"):
            # A hidden test's code has seen the hidden inputs: what it printed or raised would
            # show them to the student once the results are published.
            text += "\n\n(what this hidden test printed or raised is not shown)"
        elif r.output.strip():
            text += "\n\nprinted:\n" + r.output[:4000]
        tests.append({"name": r.id, "score": r.score, "max_score": r.max_score, "status": r.status,
                      "output": text, "visibility": r.visibility, "tags": list(r.tags) + [r.module]})
    return {
        "score": result.score,
        "execution_time": round(result.seconds, 3),
        "output": output if output is not None else f"{result.score:g} / {result.max_score:g} points"
        + "".join(f"\nnote: {n}" for n in result.notes),
        "visibility": "visible",
        "stdout_visibility": "hidden",
        "tests": tests,
    }


def write_results_json(result: GradeResult, path: str | Path, **kw) -> Path:
    """Write results.json atomically (a crash mid-write never leaves half a file). The temporary
    file is created fresh (``O_EXCL``), so a link planted at a predictable name is never written
    through, and the rename replaces whatever sits at ``path``, a link included."""
    import tempfile

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".results-", suffix=".tmp", dir=p.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(json.dumps(results_json(result, **kw), indent=1) + "\n")
        os.chmod(tmp, 0o644)
        os.replace(tmp, p)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return p


CSV_FIELDS = ["student", "test", "module", "score", "max_score", "status", "reason", "seconds"]


def write_csv(rows: list[tuple[str, GradeResult]], path: str | Path, *, append: bool = False) -> Path:
    """One row per (submission, test). ``append`` adds to an existing file (batch mode)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    new = not (append and p.exists() and p.stat().st_size > 0)
    with open(p, "a" if append else "w", newline="") as fh:
        w = csv.writer(fh)
        if new:
            w.writerow(CSV_FIELDS)
        for student, res in rows:
            for r in res.results:
                w.writerow([student, r.id, r.module, r.score, r.max_score, r.status, r.reason, r.seconds])
        fh.flush()
        os.fsync(fh.fileno())
    return p

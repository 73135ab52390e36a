"""The machinery of the stability suite: a registry of cases, the checks they record, a ``-k``
selection with pytest's syntax, and a runner that never stops at the first failure.

A case is a plain function (with its parameter sets) registered by :func:`case`. It calls
:func:`check` for every measured error against its derived tolerance and :func:`require` for
conditions without a number (finite gradients); either raises :class:`StabilityFailure` at the
first miss. pytest runs each case as one test (``tests/test_stability.py``); ``jaxgfx report``
runs them through :func:`run` in a subprocess (``python -m jaxgfx.stability``) and tabulates
every check, passed or not, so the suite needs nothing outside the installed package.
"""

from __future__ import annotations

import dataclasses
import math
import re
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from typing import Any

__all__ = ["Case", "Check", "Outcome", "StabilityFailure", "case", "check", "require", "registered",
           "select", "run"]


class StabilityFailure(AssertionError):
    """A check out of its tolerance, or a required condition that does not hold.

    A subclass of ``AssertionError`` so that pytest reports it as a failed test, not an error."""


@dataclasses.dataclass(frozen=True)
class Check:
    """One measured error of a case against its tolerance."""

    case: str  # the case's name, e.g. ``shininess_extremes[0]``
    what: str  # what was compared with what, e.g. ``shading: shininess 0, value vs float64 numpy``
    error: float
    tol: float
    note: str = ""

    @property
    def passed(self) -> bool:
        return math.isfinite(self.error) and self.error <= self.tol


@dataclasses.dataclass(frozen=True)
class Outcome:
    """How one case ended: ``status`` is ``"passed"``, ``"failed"`` (a check or requirement
    missed), ``"error"`` (an exception of another kind), ``"xfail"`` (a known defect failed as
    expected) or ``"xpass"`` (a case marked as a known defect passed: the mark is out of date)."""

    case: str
    status: str
    reason: str
    checks: tuple[Check, ...]
    seconds: float


_ACTIVE: list[list[Check]] = []  # the check lists of the cases running now (innermost last)


def check(what: str, error: float, tol: float, *, note: str = "") -> None:
    """Record ``error`` against ``tol`` for the running case; raise :class:`StabilityFailure`
    unless the error is finite and at most ``tol``."""
    error, tol = float(error), float(tol)
    record = Check("", what, error, tol, note)  # the case fills in its name
    if _ACTIVE:
        _ACTIVE[-1].append(record)
    if not math.isfinite(error):
        raise StabilityFailure(f"{what}: error is not finite ({error})")
    if error > tol:
        raise StabilityFailure(f"{what}: error {error:.3g} > tolerance {tol:.3g} {note}".rstrip())


def require(condition: Any, what: str) -> None:
    """Raise :class:`StabilityFailure` naming ``what`` unless ``condition`` holds (a real check
    in the installed package, unlike ``assert``, which ``python -O`` removes)."""
    if not bool(condition):
        raise StabilityFailure(f"required: {what}")


@dataclasses.dataclass(frozen=True)
class Case:
    """One registered case with one parameter set: ``case()`` runs it (raising on a miss),
    ``case.outcome()`` runs it and reports how it ended."""

    name: str
    fn: Callable[..., None]
    args: tuple = ()
    known_defect: str | None = None  # why the case is expected to fail, while it does

    def __call__(self) -> tuple[Check, ...]:
        checks: list[Check] = []
        _ACTIVE.append(checks)
        try:
            self.fn(*self.args)
        finally:
            _ACTIVE.pop()
        return tuple(dataclasses.replace(c, case=self.name) for c in checks)

    def outcome(self) -> Outcome:
        checks: list[Check] = []
        _ACTIVE.append(checks)
        t0 = time.perf_counter()
        try:
            self.fn(*self.args)
            status, reason = ("xpass", self.known_defect) if self.known_defect else ("passed", "")
        except StabilityFailure as e:
            status, reason = ("xfail", self.known_defect) if self.known_defect else ("failed", str(e))
        except Exception as e:  # noqa: BLE001 - one broken case must not hide the others
            status = "xfail" if self.known_defect else "error"
            reason = self.known_defect or f"{type(e).__name__}: {e}\n{traceback.format_exc(limit=3)}"
        finally:
            _ACTIVE.pop()
        seconds = time.perf_counter() - t0
        return Outcome(self.name, status, reason,
                       tuple(dataclasses.replace(c, case=self.name) for c in checks), seconds)


_CASES: list[Case] = []


def _param_id(args: tuple) -> str:
    return "-".join(f"{a:g}" if isinstance(a, float) else str(a) for a in args)


def case(fn: Callable | None = None, *, params: Sequence[tuple] | None = None,
         known_defect: str | None = None):
    """Register ``fn`` as a case, once per parameter tuple in ``params`` (named
    ``fn[param-param]``, as pytest names parametrized tests). ``known_defect`` marks it as
    expected to fail, with the reason (pytest: ``xfail(strict=True)``)."""
    def register(f):
        for args in params or [()]:
            args = tuple(args)
            name = f.__name__ + (f"[{_param_id(args)}]" if args else "")
            _CASES.append(Case(name, f, args, known_defect))
        return f

    return register(fn) if fn is not None else register


def registered() -> list[Case]:
    """Every case registered so far, in the order of registration."""
    return list(_CASES)


# ----------------------------------------------------------------------------------------------
# -k expressions: pytest's grammar (``and``, ``or``, ``not``, parentheses; every other word
# matches a case whose name contains it, ignoring case)

_TOKENS = re.compile(r"\s*(\(|\)|[^\s()]+)")


def _parse(expr: str) -> Callable[[str], bool]:
    tokens = [m.group(1) for m in _TOKENS.finditer(expr)]
    pos = 0

    def bad(why: str):
        return ValueError(f"k: cannot parse {expr!r} ({why}); write words joined by and, or, not "
                          "and parentheses, e.g. \"shininess or tangent_plane\"")

    def peek():
        return tokens[pos] if pos < len(tokens) else None

    def take():
        nonlocal pos
        pos += 1
        return tokens[pos - 1]

    def disjunction():
        left = conjunction()
        while peek() == "or":
            take()
            right, prev = conjunction(), left
            left = lambda n, a=prev, b=right: a(n) or b(n)  # noqa: E731
        return left

    def conjunction():
        left = negation()
        while peek() == "and":
            take()
            right, prev = negation(), left
            left = lambda n, a=prev, b=right: a(n) and b(n)  # noqa: E731
        return left

    def negation():
        if peek() == "not":
            take()
            inner = negation()
            return lambda n: not inner(n)
        return atom()

    def atom():
        tok = peek()
        if tok is None:
            raise bad("it ends where a word was expected")
        take()
        if tok == "(":
            inner = disjunction()
            if peek() != ")":
                raise bad("a parenthesis is not closed")
            take()
            return inner
        if tok in (")", "and", "or"):
            raise bad(f"{tok!r} where a word was expected")
        word = tok.lower()
        return lambda n: word in n.lower()

    match = disjunction()
    if pos != len(tokens):
        raise bad(f"unexpected {tokens[pos]!r}")
    return match


def select(among: Iterable[Case], k: str | None = None) -> list[Case]:
    """The cases of ``among`` whose names match the ``-k`` expression ``k`` (all of them for
    ``None`` or "")."""
    pool = list(among)
    if not k:
        return pool
    if not isinstance(k, str):
        raise ValueError(f"k: expected a string such as \"shininess or tangent_plane\", got {k!r}")
    match = _parse(k)
    return [c for c in pool if match(c.name)]


def run(among: Iterable[Case], k: str | None = None, *,
        on_case: Callable[[Outcome], None] | None = None) -> list[Outcome]:
    """Run the cases of ``among`` that ``k`` selects, one after another, and return every
    outcome (``on_case`` is called after each, e.g. to print progress)."""
    out = []
    for c in select(among, k):
        o = c.outcome()
        out.append(o)
        if on_case is not None:
            on_case(o)
    return out

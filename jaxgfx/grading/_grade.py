"""The grading entry point: load the test sets, pick the tests, run them."""

from __future__ import annotations

import fnmatch
import os
from collections.abc import Callable
from pathlib import Path

from ._runner import GradeResult, TestResult, run_submission
from .references import PUBLIC_DIGEST, ReferenceError, TestSpec, load_tests, public_dir

__all__ = ["grade", "select_tests"]


def _not_dumpable() -> None:
    """Linux: forbid other processes of the same user to ptrace this one or read its memory
    (/proc/PID/mem), where the hidden references are once loaded. Workers and supervisors are
    fresh interpreters (started with exec), which this does not reach."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(4, 0, 0, 0, 0)  # PR_SET_DUMPABLE = 4
    except (OSError, AttributeError):
        pass


def select_tests(
    tests: list[TestSpec], *, only: list[str] | None = None, modules: list[str] | None = None,
) -> list[TestSpec]:
    """Tests whose id matches one of the ``only`` patterns (fnmatch, e.g. ``"*rotate_z*"``) and
    whose module is in ``modules`` (either filter may be None)."""
    out = tests
    if modules:
        out = [t for t in out if t.module in modules]
    if only:
        out = [t for t in out if any(fnmatch.fnmatchcase(t.id, p) or fnmatch.fnmatchcase(t.name, p)
                                     for p in only)]
    return out


def grade(
    submission: str | Path,
    *,
    hidden: str | Path | None = None,
    public: bool = True,
    only: list[str] | None = None,
    modules: list[str] | None = None,
    timeout: float = 20.0,
    memory_mb: int | None = 4096,
    jobs: int | None = None,
    feedback_dir: str | Path | None = None,
    drop_user: str | None = None,
    on_result: Callable[[TestResult], None] | None = None,
    hide: list[str | Path] = (),
    digests: dict[str, str] | None = None,
) -> GradeResult:
    """Grade the exercise modules in ``submission`` (a folder like ``exercises/``).

    Args:
      hidden: a hidden reference folder (built with ``jaxgfx grade --build-references --hidden DIR``)
        whose tests run after the public ones.
      public: include the public tests shipped with the package.
      only, modules: run a subset (see :func:`select_tests`).
      timeout: seconds per test (including JAX compilation).
      memory_mb: address-space allowance per worker above the JAX runtime's own (None: no limit).
      jobs: workers at a time (default: the number of CPUs).
      feedback_dir: where image-diff PNGs of failing image tests go (None: not written).
      drop_user: run workers as this user when the grader runs as root (default ``nobody``: a
        worker that keeps root could undo its sandbox; pass ``"root"`` to keep it, never for
        submissions you do not trust).
      hide: more folders the workers must not see (where results go, other submissions).
      digests: ``{folder: manifest digest}`` kept outside the reference folders: a folder whose
        manifest does not hash to its digest is refused (an edited array plus an edited manifest).
    """
    if timeout <= 0:
        raise ValueError(f"timeout must be > 0 seconds, got {timeout}")
    if memory_mb is not None and memory_mb < 64:
        raise ValueError(f"memory_mb must be at least 64 (or None for no limit), got {memory_mb}")
    if drop_user is None and os.geteuid() == 0:
        drop_user = "nobody"
    if hidden is not None:
        _not_dumpable()
    digests = dict(digests or {})
    tests: list[TestSpec] = []
    if public:
        tests += load_tests(public_dir(), digest=digests.get(str(public_dir()), PUBLIC_DIGEST))
    if hidden is not None:
        hdir = Path(hidden)
        if not hdir.is_dir():
            raise ReferenceError(f"--hidden {hidden}: no such folder; build one with "
                                 "jaxgfx grade --build-references --hidden DIR --seed S")
        tests += load_tests(hdir, digest=digests.get(str(hdir)))
    tests = select_tests(tests, only=only, modules=modules)
    if not tests:
        raise ValueError("no tests selected: check --only / --modules")
    hide = [*hide, *([hidden] if hidden is not None else [])]
    return run_submission(submission, tests, timeout=timeout, memory_mb=memory_mb, jobs=jobs,
                          feedback_dir=feedback_dir, drop_user=drop_user, on_result=on_result, hide=hide)

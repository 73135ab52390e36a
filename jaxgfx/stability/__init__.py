"""The stability suite: stiff and extreme inputs, values and gradients finite and accurate.

Every case compares with an independent reference (float64 numpy, an analytic answer, another
method or the unscaled scene, float64 finite differences or one-sided differences) under a
tolerance derived in a comment beside it; ``docs/stability.md`` explains each case. Images are
16x16 (8x8 for the path tracer) and scenes share their static structure where they can, so
that one compiled program serves several cases.

The suite is part of the package so that it runs wherever jaxgfx is installed:

- ``python -m pytest tests/test_stability.py`` runs every case as a test;
- ``jaxgfx report --only stability`` tabulates every check's measured error;
- ``python -m jaxgfx.stability [-k EXPR] [--json FILE]`` runs them and prints one line per case.

The cases, by what they stress: shading (``_shading``), the scene at every scale (``_scale``),
G-buffer geometry (``_gbuffer``), depth (``_depth``), long paths (``_pathtrace``).
"""

from collections.abc import Callable

from . import _depth, _gbuffer, _pathtrace, _scale, _shading
from ._suite import Case as Case
from ._suite import Check as Check
from ._suite import Outcome as Outcome
from ._suite import StabilityFailure as StabilityFailure
from ._suite import case as case
from ._suite import check as check
from ._suite import registered as _registered
from ._suite import require as require
from ._suite import run as _run
from ._suite import select as _select

# The order of the suite: cheap shading cases first, then the scenes, the G-buffer, depth, paths.
_MODULES = tuple(m.__name__ for m in (_shading, _scale, _gbuffer, _depth, _pathtrace))


def cases() -> list[Case]:
    """Every case of the suite, grouped by module in :data:`_MODULES` order."""
    return sorted(_registered(), key=lambda c: _MODULES.index(c.fn.__module__))


def select(k: str | None = None) -> list[Case]:
    """The cases whose names match the ``-k`` expression ``k`` (pytest's syntax: words joined by
    ``and``, ``or``, ``not`` and parentheses, a word matching names that contain it, ignoring
    case); all of them for ``None`` or ``""``."""
    return _select(cases(), k)


def run(k: str | None = None, *, on_case: Callable[[Outcome], None] | None = None) -> list[Outcome]:
    """Run the cases ``k`` selects one after another and return every outcome, failures
    included (``on_case`` is called after each)."""
    return _run(cases(), k, on_case=on_case)

"""The stability suite (``jaxgfx.stability``), one test per case.

The cases live in the package so that ``jaxgfx report`` runs the same suite from an installed
wheel; each is a function that checks its measured errors against tolerances derived beside
them and raises ``StabilityFailure`` (an ``AssertionError``) at the first miss. A case marked
as a known defect is a strict expected failure here.
"""

from __future__ import annotations

import pytest

from jaxgfx import stability

# Compiling is most of this module's time: its programs are compiled unoptimised
# (tests/conftest.py, unoptimised_programs). That also keeps XLA's algebraic simplifier from
# removing an inf * 0 that a NaN guard missed, so the guards themselves are what is tested
# (the wheel test runs the same cases optimised).
pytestmark = pytest.mark.usefixtures("unoptimised_programs")


# Cases whose time is running their program, not compiling it: about a thousand bounces per
# path at albedo 0.999 take 15 s unoptimised and 7 s optimised on the 2-core test machine.
RUN_OPTIMISED = {"albedo_0999_unbounded_depth_statistical"}


def _param(case: stability.Case):
    marks = [pytest.mark.xfail(strict=True, raises=AssertionError, reason=case.known_defect)] if case.known_defect else []
    return pytest.param(case, id=case.name, marks=marks)


@pytest.mark.parametrize("case", [_param(c) for c in stability.cases()])
def test_case(case, request):
    if case.name in RUN_OPTIMISED:
        request.getfixturevalue("optimised_programs")
    checks = case()
    # A case that records nothing would pass without measuring anything.
    assert checks, f"{case.name} recorded no check"


def test_selection_uses_pytest_k_syntax():
    names = [c.name for c in stability.cases()]
    assert len(names) == len(set(names))
    assert RUN_OPTIMISED <= set(names)
    picked = [c.name for c in stability.select("shininess or tangent_plane_shading")]
    assert picked == [n for n in names if "shininess" in n or "tangent_plane_shading" in n] and len(picked) == 3
    assert {c.name for c in stability.select("near_far and not (raster or soft)")} == {
        "near_far_ratio_1e10_nearer_surface_wins[raytrace]", "near_far_ratio_1e10_gradient[raytrace]"}
    assert stability.select("") == stability.cases()
    for bad in ("shininess or", "(shininess", "and soft", 3):
        with pytest.raises(ValueError, match="^k: "):
            stability.select(bad)


def test_outcome_reports_a_miss_without_raising():
    @stability.case
    def _misses():
        stability.check("one within", 0.5, 1.0)
        stability.check("one beyond", 2.0, 1.0, note="(by design)")

    @stability.case(known_defect="known to miss")
    def _known():
        stability.require(False, "never holds")

    try:
        miss, known = (c for c in stability._registered() if c.name in ("_misses", "_known"))
        o = miss.outcome()
        assert o.status == "failed" and "one beyond: error 2 > tolerance 1 (by design)" in o.reason
        assert [(c.what, c.passed) for c in o.checks] == [("one within", True), ("one beyond", False)]
        assert all(c.case == "_misses" for c in o.checks)
        with pytest.raises(stability.StabilityFailure):
            miss()
        assert known.outcome().status == "xfail" and known.outcome().reason == "known to miss"
    finally:  # keep the registry to the suite's own cases
        from jaxgfx.stability import _suite

        _suite._CASES[:] = [c for c in _suite._CASES if c.name not in ("_misses", "_known")]

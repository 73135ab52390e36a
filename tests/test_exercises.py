"""The exercise kit itself: stubs mirror solutions, and the solutions' worked numbers are right.

These run in-process (no grader): signatures and docstrings of ``exercises/`` and ``solutions/``
agree (one source for both), the stubs are exactly what the generator makes from the solutions, every
stub raises NotImplementedError, and the course's worked numbers (seed sphere, exam 3) are
checked against analytic values, including the course's two known typos.
"""

from __future__ import annotations

import ast
import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from jaxgfx.grading import public_dir
from jaxgfx.grading.stubs import make_stub, points_by_function, public_signatures

ROOT = Path(__file__).resolve().parent.parent
SOLUTIONS = sorted((ROOT / "solutions").glob("[0-9][0-9]_*.py"))
EXERCISES = ROOT / "exercises"


def _load(path: Path):
    spec = importlib.util.spec_from_file_location(f"t_{path.parent.name}_{path.stem}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_at_least_twelve_modules():
    assert len(SOLUTIONS) >= 12
    assert sorted(p.name for p in EXERCISES.glob("[0-9][0-9]_*.py")) == [p.name for p in SOLUTIONS]


@pytest.mark.parametrize("sol", SOLUTIONS, ids=lambda p: p.stem)
def test_stub_matches_solution(sol: Path):
    stub = EXERCISES / sol.name
    # Same public functions, signatures and docstrings (stubs are generated from the solutions).
    assert public_signatures(stub.read_text()) == public_signatures(sol.read_text())
    # And the stub is exactly the generator's output (so `jaxgfx grade --make-stubs` is up to date).
    assert stub.read_text() == make_stub(sol.read_text(), points=points_by_function(public_dir(), sol.stem))
    # Every public function's body ends by raising NotImplementedError, and nothing else runs.
    for node in ast.parse(stub.read_text()).body:
        if isinstance(node, ast.FunctionDef) and not node.name.startswith("_"):
            raise_stmt = node.body[-1]
            assert isinstance(raise_stmt, ast.Raise)
            assert raise_stmt.exc.func.id == "NotImplementedError"
            assert len(node.body) <= 2  # docstring + raise


def test_every_graded_function_has_a_docstring_and_points():
    for sol in SOLUTIONS:
        pts = points_by_function(public_dir(), sol.stem)
        sigs = public_signatures(sol.read_text())
        assert pts, f"{sol.stem} has no tests"
        for fn in pts:
            assert fn in sigs, f"{sol.stem}: tests call {fn}, which the solution lacks"
            assert sigs[fn][1], f"{sol.stem}.{fn} has no docstring"
        assert all(p > 0 for tests in pts.values() for _, p in tests)


def test_seed_sphere_is_one_over_root_two():
    # Exam answers 1: hit (1,0,0), n = (1,0,0), wi = (1,0,1)/sqrt2, v = (1,0,0), wr = (1,0,-1)/sqrt2:
    # k = 0.5 (1/sqrt2) + 0.5 (1/sqrt2)^f with f = 1, i.e. 1/sqrt2.
    phong = _load(ROOT / "solutions" / "06_phong.py")
    k = float(phong.seed_sphere_k())
    assert abs(k - 1 / math.sqrt(2)) < 4e-7  # float32: a few roundings of values <= 1
    # The exam prints the exponent 1/2 in one line (a typo: f = 1); it would give a different k.
    k_typo = 0.5 / math.sqrt(2) + 0.5 * (1 / math.sqrt(2)) ** 0.5
    assert abs(k_typo - 1 / math.sqrt(2)) > 0.06


def test_exam3_answers_agree_with_describe_matrix():
    from jaxgfx.grading.suite import s01_transforms as s01

    tr = _load(ROOT / "solutions" / "01_transforms.py")
    key = {name: s01._letter(m) for name, m in s01.EXAM_MATRICES.items()}
    assert key == tr.describe_exam_matrices() == {"T1": "A", "T2": "B", "T3": "D", "T4": "F"}
    # T3 sends x to -y: clockwise seen from +z, i.e. -90 degrees (exam: "rotates -90 degrees").
    assert np.allclose(s01.EXAM_MATRICES["T3"] @ [1, 0, 0, 1], [0, -1, 0, 1])


def test_scale_is_not_the_notes_typo():
    tr = _load(ROOT / "solutions" / "01_transforms.py")
    m = np.asarray(tr.scale(np.array([2.0, 3.0, 5.0], np.float32)))
    assert np.allclose(np.diag(m), [2, 3, 5, 1])  # the notes print diag(s1, s1, s3)


def test_furnace_and_sky_references_are_the_integrals():
    from jaxgfx.grading import _refs

    # Le (1 - rho^D) / (1 - rho) and its D = 1 case.
    assert _refs.furnace_radiance(0.5, 2.0, 4) == pytest.approx(2.0 * (1 - 0.5**4) / 0.5, rel=1e-15)
    assert _refs.furnace_radiance(0.9, 1.5, 1) == 1.5
    # Midpoint-rule check of the hemisphere integral of (b + g . w) cos over theta, phi (float64).
    n = np.array([0.0, 0.0, 1.0])
    g = np.array([0.3, -0.2, 0.4])
    th = (np.arange(400) + 0.5) / 400 * (np.pi / 2)
    ph = (np.arange(800) + 0.5) / 800 * (2 * np.pi)
    T, P = np.meshgrid(th, ph, indexing="ij")
    w = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1)
    integrand = (1.2 + w @ g) * np.cos(T) * np.sin(T)
    e = integrand.sum() * (np.pi / 2 / 400) * (2 * np.pi / 800)
    # Midpoint error O(h^2) with h = 0.004: ~1e-5 relative.
    assert e == pytest.approx(_refs.linear_sky_irradiance(n, 1.2, g), rel=1e-4)

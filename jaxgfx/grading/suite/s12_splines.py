"""Tests of exercise 12 (cardinal splines); references from :mod:`jaxgfx.geometry`
(``cardinal_basis_matrix``, ``cardinal_spline``, ``cardinal_spline_derivative``)."""

from __future__ import annotations

import numpy as np

from ...geometry import cardinal_basis_matrix, cardinal_spline, cardinal_spline_derivative
from ._case import Case, arr, call, f32, f64

MODULE = "12_splines"
REFERENCE = "jaxgfx.geometry (cardinal_basis_matrix, cardinal_spline, cardinal_spline_derivative)"

FORBID = ("jaxgfx.geometry.spline.cardinal_spline", "jaxgfx.geometry.spline.cardinal_basis_matrix",
          "jaxgfx.geometry.spline.cardinal_spline_derivative")


def _hermite_from_library(t: float) -> np.ndarray:
    """(h00, h10, h01, h11) read off the library's basis matrix: f(t) = [1 t t^2 t^3] M(s) P.

    Substituting the tangents into the Hermite form gives the weights of p0..p3 as
    (-s h10, h00 - s h11, h01 + s h10, s h11); so s = 0 gives h00 and h01, s = 1 gives h10 and h11.
    """
    powers = np.array([1.0, t, t * t, t * t * t])
    w0 = powers @ np.asarray(cardinal_basis_matrix(0.0))
    w1 = powers @ np.asarray(cardinal_basis_matrix(1.0))
    return np.array([w0[1], -w1[0], w0[2], w1[3]])


def build(rng: np.random.Generator, *, hidden: bool, seed: int) -> list[Case]:
    cases = []
    ts = f32(np.concatenate([[0.0, 1.0, 0.5] if not hidden else [], rng.uniform(0, 1, 4)]))
    cases.append(Case(
        "hermite_basis.values", "hermite_basis", 1.5, [call(t) for t in ts],
        [_hermite_from_library(float(t)) for t in ts], {"kind": "allclose", "atol": 1e-6, "partial": True},
        forbid=FORBID, description="h00, h10, h01, h11",
    ))
    calls, exp = [], []
    for n, dim in ((6, 2), (7, 3)):
        pts = f32(rng.uniform(-2, 2, (n, dim)))
        s = float(rng.uniform(0.2, 1.0))
        # f'(0) of segment k is the tangent at p[k+1]; f'(1) of the last one the tangent at p[N-2].
        u = np.arange(n - 2, dtype=np.float64)
        calls.append(call(pts, s=s))
        exp.append(arr(cardinal_spline_derivative(f64(pts), u, s=s)))
    # s (p[i+1] - p[i-1]) with |p| <= 2: two roundings of values <= 4.
    cases.append(Case(
        "cardinal_tangents.values", "cardinal_tangents", 1.5, calls, exp,
        {"kind": "allclose", "atol": 2e-6, "partial": True}, forbid=FORBID,
        description="m_i = s (p[i+1] - p[i-1]) at the interior points",
    ))
    calls, exp = [], []
    for _ in range(5):
        p = f32(rng.uniform(-2, 2, (4, 3)))
        t = f32(rng.uniform(0, 1))
        s = float(rng.uniform(0, 1))
        calls.append(call(*p, t, s=s))
        exp.append(arr(cardinal_spline(f64(p), f64(t), s=s)))
    # Cubic in t with coefficients <= ~3 s |p|: ~10 roundings of values <= 8.
    cases.append(Case(
        "cardinal_segment.values", "cardinal_segment", 2.0, calls, exp,
        {"kind": "allclose", "atol": 1e-5, "partial": True}, forbid=FORBID,
        description="one segment from p1 to p2",
    ))
    pts = f32(rng.uniform(-2, 2, (7, 3)))
    s = float(rng.uniform(0.2, 0.8))
    u = f32(np.concatenate([rng.uniform(-0.5, 4.5, 14), [0.0, 1.0, 2.0, 3.0, 4.0]]))
    cases.append(Case(
        "cardinal_spline.values", "cardinal_spline", 2.0, [call(pts, u, s=s)],
        [arr(cardinal_spline(f64(pts), f64(u), s=s))], {"kind": "allclose", "atol": 1e-5},
        forbid=FORBID, description="the whole curve, u clamped to [0, N - 3]",
    ))
    ui = f32(np.resize(np.arange(5.0), len(u)))  # same length as u: the same compiled shapes
    cases.append(Case(
        "cardinal_spline.interpolates", "cardinal_spline", 1.0, [call(pts, ui, s=s)],
        [arr(cardinal_spline(f64(pts), f64(ui), s=s))], {"kind": "allclose", "atol": 1e-5},
        forbid=FORBID, description="u = k gives the control point p[k + 1]",
    ))
    cases.append(Case(
        "cardinal_spline.jit", "cardinal_spline", 0.5, [call(pts, u, s=s)], None,
        {"kind": "consistent", "atol": 1e-5}, mode="jit", forbid=FORBID, tags=("contract",),
        description="traceable under jax.jit",
    ))
    return cases

"""Cardinal splines against an independent cubic Hermite reference (float64 numpy)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgfx.geometry.spline import (
    arc_length_parameters,
    arc_length_samples,
    cardinal_basis_matrix,
    cardinal_spline,
    cardinal_spline_derivative,
    pad_ends,
    wrap_closed,
)

TENSIONS = [0.0, 0.25, 0.5, 1.0]

# A fixed, non-degenerate 3D control polygon (7 points, 4 segments); shapes are reused across
# tests so JAX compiles each function once per dtype.
POINTS = np.array(
    [[0.0, 0.0, 0.0], [1.0, 0.2, 0.0], [1.5, 1.0, 0.3], [0.8, 1.8, 0.1],
     [0.0, 2.0, -0.4], [-0.6, 1.2, 0.0], [-0.2, 0.4, 0.5]]
)  # fmt: skip


def hermite_reference(points: np.ndarray, u: np.ndarray, s: float, derivative: bool = False):
    """f(u) from the Hermite definition: f(0)=p_i, f(1)=p_{i+1}, f'(0)=s(p_{i+1}-p_{i-1}),
    f'(1)=s(p_{i+2}-p_i), with i = k + 1, k = floor(u), written with the Hermite basis."""
    out = []
    for uu in np.atleast_1d(u):
        k = min(int(np.floor(uu)), len(points) - 4)
        t = uu - k
        p0, p1, p2, p3 = points[k], points[k + 1], points[k + 2], points[k + 3]
        m1, m2 = s * (p2 - p0), s * (p3 - p1)
        if derivative:
            h = [6 * t**2 - 6 * t, 3 * t**2 - 4 * t + 1, -6 * t**2 + 6 * t, 3 * t**2 - 2 * t]
        else:
            h = [2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t, -2 * t**3 + 3 * t**2, t**3 - t**2]
        out.append(h[0] * p1 + h[1] * m1 + h[2] * p2 + h[3] * m2)
    return np.array(out)


def test_basis_matrix_is_catmull_rom_at_one_half():
    catmull_rom = 0.5 * np.array([[0, 2, 0, 0], [-1, 0, 1, 0], [2, -5, 4, -1], [-1, 3, -3, 1]])
    np.testing.assert_array_equal(np.asarray(cardinal_basis_matrix(0.5)), catmull_rom)


def test_matches_hermite_reference_and_interpolates():
    rng = np.random.default_rng(0)
    u = np.concatenate([rng.uniform(0, 4, 29), [4.0]])  # includes the very end, u = N - 3
    with jax.enable_x64(True):
        for s in TENSIONS:
            got = np.asarray(cardinal_spline(POINTS, u, s=s))
            # Cubic in t of O(1) data: float64 rounding ~1e-15; 1e-12 is generous.
            np.testing.assert_allclose(got, hermite_reference(POINTS, u, s), rtol=0, atol=1e-12)
            knots = np.asarray(cardinal_spline(POINTS, np.arange(5.0), s=s))
            np.testing.assert_allclose(knots, POINTS[1:6], rtol=0, atol=1e-14)
    # float32 path: same answer to float32 precision (values O(1), ~10 terms: 1e-5).
    got32 = np.asarray(cardinal_spline(POINTS.astype(np.float32), u.astype(np.float32)))
    np.testing.assert_allclose(got32, hermite_reference(POINTS, u, 0.5), rtol=0, atol=1e-5)


def test_c1_at_joints_with_cardinal_tangents():
    with jax.enable_x64(True):
        for s in TENSIONS:
            joints = np.arange(1.0, 4.0)  # interior joints between segments
            tangent = np.asarray(cardinal_spline_derivative(POINTS, joints, s=s))
            expected = s * (POINTS[3:6] - POINTS[1:4])  # f'(u = j) = s (p[j+2] - p[j])
            np.testing.assert_allclose(tangent, expected, rtol=0, atol=1e-13)
            # Left limit: the end of segment j - 1 from the reference, t = 1 exactly.
            left = np.array(
                [hermite_reference(POINTS[j - 1 : j + 3], np.array([1.0]), s, True)[0]
                 for j in joints.astype(int)]
            )  # fmt: skip
            np.testing.assert_allclose(left, expected, rtol=0, atol=1e-13)
            # And from just below the joint with the library: |f''| <= ~20 here, so a step of 1e-9
            # changes f' by ~2e-8.
            below = np.asarray(cardinal_spline_derivative(POINTS, joints - 1e-9, s=s))
            np.testing.assert_allclose(below, expected, rtol=0, atol=1e-7)


def test_derivative_matches_finite_differences_and_autodiff():
    rng = np.random.default_rng(1)
    # Stay away from joints (f'' jumps there) so that central differences see one cubic.
    u = np.floor(rng.uniform(0, 4, 12)) + rng.uniform(0.05, 0.95, 12)
    h = 1e-5
    with jax.enable_x64(True):
        d = np.asarray(cardinal_spline_derivative(POINTS, u, s=0.5))
        fd = (
            np.asarray(cardinal_spline(POINTS, u + h, s=0.5))
            - np.asarray(cardinal_spline(POINTS, u - h, s=0.5))
        ) / (2 * h)
        # Central difference of a cubic: error exactly h^2 f'''/6, |f'''| <= 6 * 12 * max|p| ~ 150,
        # so ~2.5e-9; rounding eps/h ~ 2e-11. 1e-8 bounds both.
        np.testing.assert_allclose(d, fd, rtol=0, atol=1e-8)
        jac = jax.vmap(jax.jacfwd(lambda uu: cardinal_spline(POINTS, uu, s=0.5)))(jnp.asarray(u))
        np.testing.assert_allclose(np.asarray(jac), d, rtol=0, atol=1e-12)
        np.testing.assert_allclose(d, hermite_reference(POINTS, u, 0.5, True), rtol=0, atol=1e-12)


def test_end_handling():
    with jax.enable_x64(True):
        # Clamped outside [0, N-3].
        ends = np.asarray(cardinal_spline(POINTS, np.array([-1.0, 0.0, 4.0, 9.0])))
        np.testing.assert_array_equal(ends, POINTS[[1, 1, 5, 5]])
        # Padding by reflection makes the curve pass through every point.
        padded = pad_ends(POINTS)
        np.testing.assert_allclose(padded[0], 2 * POINTS[0] - POINTS[1], atol=1e-15)
        through = np.asarray(cardinal_spline(padded, np.arange(7.0)))
        np.testing.assert_allclose(through, POINTS, rtol=0, atol=1e-14)
        # A closed loop returns to its start with the same tangent.
        loop = wrap_closed(POINTS)
        a = np.asarray(cardinal_spline(loop, np.array([0.0, 7.0])))
        da = np.asarray(cardinal_spline_derivative(loop, np.array([0.0, 7.0])))
        np.testing.assert_allclose(a[0], a[1], atol=1e-14)
        np.testing.assert_allclose(da[0], da[1], atol=1e-14)
        np.testing.assert_allclose(da[0], 0.5 * (POINTS[1] - POINTS[-1]), atol=1e-14)
    with pytest.raises(ValueError, match="at least 4"):
        cardinal_spline(POINTS[:3], 0.5)
    with pytest.raises(ValueError, match=r"shape \(N, D\)"):
        cardinal_spline(POINTS[0], 0.5)


def test_arc_length_samples_equally_spaced():
    n, table_size = 17, 256
    with jax.enable_x64(True):
        u = np.asarray(arc_length_parameters(POINTS, n, s=0.5, table_size=table_size))
        samples = np.asarray(arc_length_samples(POINTS, n, s=0.5, table_size=table_size))
    np.testing.assert_allclose(samples, hermite_reference(POINTS, u, 0.5), atol=1e-12)
    assert u[0] == 0.0 and u[-1] == pytest.approx(4.0, abs=1e-12)

    # Independent arc length: 8-point Gauss-Legendre on each piece between breakpoints (the
    # speed |f'| is smooth inside a segment), refined to 64 pieces per segment.
    nodes, w = np.polynomial.legendre.leggauss(8)

    def arc(a: float, b: float) -> float:
        breaks = np.unique(np.concatenate([[a, b], np.arange(np.ceil(a), b)]))
        total = 0.0
        for lo, hi in zip(breaks[:-1], breaks[1:], strict=True):
            edges = np.linspace(lo, hi, 65)
            for x0, x1 in zip(edges[:-1], edges[1:], strict=True):
                uu = 0.5 * (x1 - x0) * nodes + 0.5 * (x0 + x1)
                speed = np.linalg.norm(hermite_reference(POINTS, uu, 0.5, True), axis=1)
                total += 0.5 * (x1 - x0) * float(np.sum(w * speed))
        return total

    spacing = np.array([arc(a, b) for a, b in zip(u[:-1], u[1:], strict=True)])
    total = spacing.sum()

    # Derived tolerance (h = 1/table_size): a chord over a parameter step h is shorter than the
    # arc by <= h^3 max|f''|^2 / (24 min|f'|), summed over 4/h steps; inverting the piecewise-
    # linear table misplaces a sample by <= h^2 max|d|f'|/du| / 8 <= h^2 max|f''| / 8 in length.
    # Each spacing differs from total/(n-1) by at most twice the per-sample error.
    dense = np.linspace(0, 4, 4001)
    speed = np.linalg.norm(hermite_reference(POINTS, dense, 0.5, True), axis=1)
    f2 = np.linalg.norm(
        np.gradient(hermite_reference(POINTS, dense, 0.5, True), dense, axis=0), axis=1
    )
    h = 1.0 / table_size
    per_sample = 4 * h**2 * f2.max() ** 2 / (24 * speed.min()) + h**2 * f2.max() / 8
    tol = 2 * per_sample
    assert np.max(np.abs(spacing - total / (n - 1))) <= tol, (spacing, tol)
    # The test can fail: uniform steps in u are far from equal in length on this curve.
    uniform = np.array([arc(a, a + 4 / (n - 1)) for a in np.linspace(0, 4, n)[:-1]])
    assert np.max(np.abs(uniform - total / (n - 1))) > 100 * tol

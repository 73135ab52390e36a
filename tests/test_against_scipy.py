"""jaxgfx's numerical building blocks held against SciPy on random inputs.

* Rotations, composition, normal transforms and ``look_at`` against
  ``scipy.spatial.transform.Rotation`` and ``scipy.linalg``, in float64.
* Cardinal splines against ``scipy.interpolate.CubicHermiteSpline`` built from the cardinal
  tangents, in float64.
* The hemisphere, cosine, Phong-lobe, cone and sphere warps and the hash sampler against their
  stated distributions with ``scipy.stats`` (Kolmogorov-Smirnov and chi-square tests), the pdf
  functions against ``scipy.integrate`` quadrature, and the warps' polynomial cosine and sine
  against ``scipy.special``.
* The BSDF (normalised Phong and Lambert lobes, its sampling weights) and the irradiance
  estimator against ``scipy.integrate.dblquad``; exact Fresnel against the Fresnel equations
  in angle form; ``reflect`` and ``refract`` against rotations built with SciPy.

Deterministic float64 comparisons use tolerances a few orders of magnitude above the round-off
the arithmetic can produce (stated at each check). Statistical checks use fixed seeds, so they
either always pass or always fail; they reject at significance ``ALPHA`` and use enough samples
that a wrong density (checked explicitly for some) is rejected by a wide margin.

Each check evaluates many random inputs in one vectorised call of a jitted function, on one or
a few shapes, since compiling dominates the time of this module.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from scipy import integrate, linalg, special, stats
from scipy.interpolate import CubicHermiteSpline
from scipy.spatial.transform import Rotation

import jaxgfx as g
from jaxgfx import sampling as S
from jaxgfx._core import bsdf as B
from jaxgfx._core.vec import V3
from jaxgfx.geometry.spline import (
    cardinal_spline,
    cardinal_spline_derivative,
    pad_ends,
    wrap_closed,
)
from jaxgfx.montecarlo import estimate_irradiance

EPS = np.finfo(np.float64).eps  # 2.2e-16
ALPHA = 1e-3  # significance level of every statistical test
N_SAMPLES = 20_000


# ----------------------------------------------------------------------------------------------
# Rotations and transforms (float64)


@jax.jit
def _rotation_batch(angles, axes, theta, shifts, points):
    def one(a, k, th, t):
        rx, ry, rz = g.rotate_x(a[0]), g.rotate_y(a[1]), g.rotate_z(a[2])
        rk = g.rotate_axis(k, th)
        moved = g.transform_points(g.compose(g.translate(t), rk), points)
        return rx, ry, rz, g.compose(rz, ry, rx), g.compose(rx, ry, rz), rk, moved

    return jax.vmap(one)(angles, axes, theta, shifts)


def test_rotations_match_scipy():
    """``rotate_x/y/z`` are SciPy's active single-axis rotations; ``compose(rz, ry, rx)`` is the
    extrinsic x-then-y-then-z rotation ``from_euler("xyz")`` and ``compose(rx, ry, rz)`` the
    intrinsic ``from_euler("XYZ")``; ``rotate_axis(k, theta)`` is ``from_rotvec(theta k/|k|)``
    for axes of any length; and ``compose(translate(t), R)`` rotates points first, then shifts.

    Both sides build each matrix entry (at most 1 in size) from a few float64 operations on
    correctly rounded sines and cosines, SciPy through a quaternion: round-off of a few times
    2.2e-16 per entry, and of a few times that times |p| for moved points. 1e-13 is several
    hundred such units.
    """
    rng = np.random.default_rng(1)
    n = 64
    angles = rng.uniform(-2 * np.pi, 2 * np.pi, (n, 3))
    axes = rng.normal(size=(n, 3)) * rng.uniform(0.1, 10.0, (n, 1))
    theta = rng.uniform(-2 * np.pi, 2 * np.pi, n)
    shifts = rng.normal(size=(n, 3))
    points = rng.normal(size=(16, 3))
    with jax.enable_x64(True):
        rx, ry, rz, ext, intr, rk, moved = (np.asarray(a) for a in _rotation_batch(angles, axes, theta, shifts, points))
    rotvec = theta[:, None] * axes / np.linalg.norm(axes, axis=1, keepdims=True)
    references = {
        "rotate_x": (rx, Rotation.from_euler("x", angles[:, 0:1])),
        "rotate_y": (ry, Rotation.from_euler("y", angles[:, 1:2])),
        "rotate_z": (rz, Rotation.from_euler("z", angles[:, 2:3])),
        "compose(rz, ry, rx)": (ext, Rotation.from_euler("xyz", angles)),
        "compose(rx, ry, rz)": (intr, Rotation.from_euler("XYZ", angles)),
        "rotate_axis": (rk, Rotation.from_rotvec(rotvec)),
    }
    for name, (got, ref) in references.items():
        assert got.shape == (n, 4, 4) and got.dtype == np.float64, name
        err = np.abs(got[:, :3, :3] - ref.as_matrix()).max()
        assert err < 1e-13, (name, err)
        # The homogeneous row and column are exactly those of a linear map.
        np.testing.assert_array_equal(got[:, 3], np.broadcast_to([0, 0, 0, 1.0], (n, 4)))
        np.testing.assert_array_equal(got[:, :3, 3], 0)
    expected = np.stack([Rotation.from_rotvec(r).apply(points) + t for r, t in zip(rotvec, shifts, strict=True)])
    scale = 1 + np.abs(points).max() + np.abs(shifts).max()
    assert np.abs(moved - expected).max() < 1e-13 * scale


@jax.jit
def _normals_batch(m, n):
    return jax.vmap(g.transform_normals)(m, n)


def test_transform_normals_is_the_normalised_inverse_transpose():
    """Normals through random affine maps ``Q1 diag(s) Q2`` (random rotations, scales from 1/7
    to 7, a translation) against ``normalise(inv(A).T n)`` computed with ``scipy.linalg.inv``,
    and the property that motivates it: a transformed normal stays perpendicular to every
    transformed tangent.

    Inverting ``A`` costs a relative error of order cond(A) * 2.2e-16 on either side, and
    normalising adds a few units; the bound is 100 cond(A) * 2.2e-16 (cond(A) is at most 55).
    """
    rng = np.random.default_rng(2)
    b, k = 16, 32
    q1 = Rotation.random(b, random_state=rng).as_matrix()
    q2 = Rotation.random(b, random_state=rng).as_matrix()
    lin = q1 * np.exp(rng.uniform(-2, 2, (b, 1, 3))) @ q2
    m = np.zeros((b, 4, 4))
    m[:, :3, :3], m[:, :3, 3], m[:, 3, 3] = lin, rng.normal(size=(b, 3)) * 5, 1.0
    normals = rng.normal(size=(b, k, 3))
    with jax.enable_x64(True):
        got = np.asarray(_normals_batch(m, normals))
    for i in range(b):
        cond = np.linalg.cond(lin[i])
        ref = normals[i] @ linalg.inv(lin[i])  # rows: (inv(A).T n).T = n.T inv(A)
        ref /= np.linalg.norm(ref, axis=1, keepdims=True)
        assert np.abs(got[i] - ref).max() < 100 * cond * EPS, i
        # Tangents of each normal: the two-dimensional null space of n.T.
        for j in range(4):
            tangents = linalg.null_space(normals[i, j][None])  # (3, 2)
            moved = lin[i] @ tangents
            cosines = got[i, j] @ moved / np.linalg.norm(moved, axis=0)
            assert np.abs(cosines).max() < 100 * cond * EPS, (i, j)


@jax.jit
def _look_at_batch(eye, target, up):
    return jax.vmap(g.look_at)(eye, target, up)


def test_look_at_against_scipy_alignment():
    """``look_at(eye, target, up)`` for random poses: its rotation part is orthonormal with
    determinant +1 (``scipy.linalg.det``), it is the rotation ``Rotation.align_vectors`` finds
    when asked to send the view direction exactly onto -z (infinite weight) and ``up`` as near
    +y as possible, the matrix sends ``eye`` to the origin and ``target`` to ``(0, 0, -d)``, and
    its inverse (``scipy.linalg.inv``) sends ``(0, 0, -d)`` back to ``target``.

    Poses have coordinates of size up to about 15 and ``up`` at least 10 degrees from the view
    direction, so cross products and normalisations lose at most a factor of about 6 (1/sin 10
    degrees) to round-off: entries of the rotation agree to 1e-13 and positions, which carry the
    coordinates' size, to 1e-13 times that size.
    """
    rng = np.random.default_rng(3)
    b = 48
    eye, target, up = rng.normal(size=(3, b, 3)) * np.array([5.0, 5.0, 1.0])[:, None, None]
    forward = (target - eye) / np.linalg.norm(target - eye, axis=1, keepdims=True)
    unit_up = up / np.linalg.norm(up, axis=1, keepdims=True)
    keep = np.abs(np.sum(forward * unit_up, axis=1)) < np.cos(np.radians(10))
    eye, target, up, forward, unit_up = eye[keep], target[keep], up[keep], forward[keep], unit_up[keep]
    assert len(eye) >= 40
    # Pad back to the compiled shape with the first pose (so the shape does not depend on keep).
    pad = b - len(eye)
    eye, target, up, forward, unit_up = (np.concatenate([a, np.repeat(a[:1], pad, 0)])
                                         for a in (eye, target, up, forward, unit_up))
    with jax.enable_x64(True):
        m = np.asarray(_look_at_batch(eye, target, up))
    size = 1 + np.abs(np.stack([eye, target])).max()
    for i in range(b):
        r = m[i, :3, :3]
        np.testing.assert_array_equal(m[i, 3], [0, 0, 0, 1.0])
        assert np.abs(r @ r.T - np.eye(3)).max() < 1e-13
        assert abs(linalg.det(r) - 1) < 1e-13
        ref, _ = Rotation.align_vectors([[0, 0, -1.0], [0, 1.0, 0]], [forward[i], unit_up[i]],
                                        weights=[np.inf, 1.0])
        assert np.abs(r - ref.as_matrix()).max() < 1e-13, i
        d = np.linalg.norm(target[i] - eye[i])
        assert np.abs(m[i] @ np.append(eye[i], 1.0) - [0, 0, 0, 1.0]).max() < 1e-13 * size
        assert np.abs(m[i] @ np.append(target[i], 1.0) - [0, 0, -d, 1.0]).max() < 1e-13 * size
        back = linalg.inv(m[i]) @ np.array([0, 0, -d, 1.0])
        assert np.abs(back - np.append(target[i], 1.0)).max() < 1e-13 * size


# ----------------------------------------------------------------------------------------------
# Cardinal splines (float64)


def test_cardinal_spline_is_scipy_hermite_spline():
    """``cardinal_spline`` with ``u = k + t`` over the whole curve is the C1 piecewise cubic
    Hermite interpolant through ``p[1] .. p[N-2]`` at knots ``u = 0 .. N-3`` with tangents
    ``m_i = s (p[i+2] - p[i])``: SciPy's ``CubicHermiteSpline`` on those knots (unit knot
    spacing, so ``df/du = df/dt``). Outside ``[0, N-3]`` both the point and the derivative are
    those at the clamped parameter (the library's documented clamping). Also the two end
    treatments: ``pad_ends`` gives the Hermite spline through every point with end tangents
    ``2 s (p[1] - p[0])`` and ``2 s (p[N-1] - p[N-2])``, ``wrap_closed`` the periodic one.

    Random control points of size ~3 in 2D and 3D and tensions from 0 to 1.7; each value is a
    cubic with coefficients of the size of the points, evaluated in a few float64 operations
    on each side: round-off of a few times 2.2e-16 times the points' size (times 3 for the
    derivative). The bound is 1e-13 times the points' size.
    """
    rng = np.random.default_rng(4)
    with jax.enable_x64(True):
        for dim, n_points in ((2, 10), (3, 12)):
            p = rng.normal(size=(n_points, dim)) * 3
            n_seg = n_points - 3
            u = np.concatenate([rng.uniform(-0.5, n_seg + 0.5, 397), [0.0, 1.0, float(n_seg)]])
            closed = rng.normal(size=(n_points - 3, dim)) * 3  # wrap_closed adds 3 points
            open_ = rng.normal(size=(n_points - 2, dim)) * 3  # pad_ends adds 2 points
            size = np.abs(np.concatenate([p, closed, open_])).max()
            # All three control polygons have n_points points, so u runs over [0, n_seg] in each.
            c = np.concatenate([closed[-1:], closed, closed[:1]])  # cyclic neighbours
            e = np.concatenate([2 * open_[:1] - open_[1:2], open_, 2 * open_[-1:] - open_[-2:-1]])
            for s in (0.0, 0.5, 1.0, 1.7):
                m_closed = s * (c[2:] - c[:-2])
                cases = [
                    ("open", p, CubicHermiteSpline(np.arange(n_seg + 1.0), p[1:-1], s * (p[2:] - p[:-2]))),
                    ("wrap_closed", np.asarray(wrap_closed(closed)),
                     CubicHermiteSpline(np.arange(n_seg + 1.0), np.concatenate([closed, closed[:1]]),
                                        np.concatenate([m_closed, m_closed[:1]]))),
                    ("pad_ends", np.asarray(pad_ends(open_)),
                     CubicHermiteSpline(np.arange(n_seg + 1.0), open_, s * (e[2:] - e[:-2]))),
                ]
                clamped = np.clip(u, 0, n_seg)
                for name, ctrl, ref in cases:
                    assert ctrl.shape == p.shape
                    got = np.asarray(cardinal_spline(ctrl, u, s=s))
                    dgot = np.asarray(cardinal_spline_derivative(ctrl, u, s=s))
                    err = np.abs(got - ref(clamped)).max()
                    derr = np.abs(dgot - ref(clamped, 1)).max()
                    assert err < 1e-13 * size, (name, dim, s, err)
                    assert derr < 1e-13 * size, (name, dim, s, derr)


# ----------------------------------------------------------------------------------------------
# Warps and their densities

PHONG_EXPONENTS = (1.0, 10.0, 100.0)
ONE_MINUS_COS_MAX = 0.3  # the cone's half-angle is acos(0.7), about 46 degrees


@jax.jit
def _warps(u):
    exps = jnp.asarray(PHONG_EXPONENTS, u.dtype)[:, None]
    return {
        "uniform": S.square_to_uniform_hemisphere(u),
        "cosine": S.square_to_cosine_hemisphere(u),
        "phong": S.square_to_phong_lobe(u, exps),  # (3, N, 3): one lobe per exponent
        "cone": S.square_to_cone(u, jnp.asarray(ONE_MINUS_COS_MAX, u.dtype)),
        "sphere": S.square_to_uniform_sphere(u),
    }


def _warp_samples():
    """Every warp on the same 20000 float32 points of the unit square, as float64 arrays."""
    u = np.random.default_rng(5).random((N_SAMPLES, 2), dtype=np.float32)
    w = {k: np.asarray(v, np.float64) for k, v in _warps(u).items()}
    out = {k: w[k] for k in ("uniform", "cosine", "cone", "sphere")}
    for e, lobe in zip(PHONG_EXPONENTS, w["phong"], strict=True):
        out[f"phong{e:g}"] = lobe
    return out


def _stated_cdf(name, z):
    """The distribution function of z = cos(theta) under the density each warp states:
    uniform hemisphere 1/(2 pi) gives z ~ U(0, 1); cosine cos/pi gives density 2z in z, so
    z^2 ~ U(0, 1); the Phong lobe (n+1)/(2 pi) cos^n gives z^(n+1) ~ U(0, 1); the cone gives z
    uniform on [cos_max, 1]; the sphere z uniform on [-1, 1]."""
    if name == "uniform":
        return z
    if name == "cosine":
        return z * z
    if name.startswith("phong"):
        return np.maximum(z, 0.0) ** (float(name[5:]) + 1)
    if name == "cone":
        return (1 - z) / ONE_MINUS_COS_MAX
    if name == "sphere":
        return (1 - z) / 2
    raise KeyError(name)


def _azimuth01(w):
    return np.mod(np.arctan2(w[:, 1], w[:, 0]), 2 * np.pi) / (2 * np.pi)


def test_warps_have_their_stated_marginals():
    """Each warp's directions are unit vectors whose polar coordinate, mapped through the
    stated distribution function (see ``_stated_cdf``), and whose azimuth / (2 pi) pass a
    Kolmogorov-Smirnov test for U(0, 1) at level ALPHA on 20000 samples. At that size the test
    detects a shift of the distribution function of about 0.014 (the 1e-3 critical value
    1.95 / sqrt(20000)); the float32 directions are accurate to about 1e-6 (6e-6 relative for
    z^101).

    A sampler of the wrong density fails: the cosine warp's z is rejected as a uniform
    hemisphere's, and a Phong lobe of exponent 10 as one of exponent 11.
    """
    samples = _warp_samples()
    for name, w in samples.items():
        assert np.abs(np.linalg.norm(w, axis=1) - 1).max() < 1e-6, name
        v = _stated_cdf(name, w[:, 2])
        assert stats.kstest(v, "uniform").pvalue > ALPHA, name
        assert stats.kstest(_azimuth01(w), "uniform").pvalue > ALPHA, name
    assert stats.kstest(_stated_cdf("uniform", samples["cosine"][:, 2]), "uniform").pvalue < 1e-12
    assert stats.kstest(_stated_cdf("phong11", samples["phong10"][:, 2]), "uniform").pvalue < 1e-6


_cos_sin_2pi = jax.jit(S.cos_sin_2pi)


def test_cos_sin_2pi_against_scipy_special():
    """The polynomial ``cos_sin_2pi(u)`` that every warp uses for its azimuth against
    ``scipy.special.cosdg/sindg(360 u)`` on a fine grid of [0, 1). Its docstring bounds the
    two Taylor polynomials at 6e-8; the double-angle step ``c^2 - s^2``, ``-2 s c`` can at most
    multiply that by 2 (|s| + |c|) <= 2.83, so 1.7e-7 in float64. In float32 the rounding of
    the argument ``pi (u - 1/2)`` (up to 1.2e-7, doubled by the double angle) and of the final
    products and difference (6e-8 each) come on top, the Horner steps on the small higher
    terms adding less: about 6e-7 in all; the bound is 1e-6."""
    u = np.arange(100_000) / 100_000
    with jax.enable_x64(True):
        c, s = (np.asarray(a) for a in _cos_sin_2pi(u))
    assert np.abs(c - special.cosdg(360 * u)).max() < 1.7e-7
    assert np.abs(s - special.sindg(360 * u)).max() < 1.7e-7
    u32 = u.astype(np.float32)
    c, s = (np.asarray(a, np.float64) for a in _cos_sin_2pi(u32))
    u64 = u32.astype(np.float64)
    assert np.abs(c - special.cosdg(360 * u64)).max() < 1e-6
    assert np.abs(s - special.sindg(360 * u64)).max() < 1e-6


_cone = jax.jit(S.square_to_cone)


def test_tiny_cone_keeps_float32_precision():
    """A float32 cone of ``1 - cos_max = 1e-6`` (half-angle 0.08 degrees), as for a small, far
    light: z itself cannot resolve such a cone in float32 (its spacing near 1 is 6e-8), but the
    warp's tangential components carry it. ``1 - cos(theta)``, computed in float64 from them
    as ``sin^2 / (1 + cos)``, divided by ``1 - cos_max`` passes a Kolmogorov-Smirnov test for
    U(0, 1) at level ALPHA, and matches the input ``u0`` that should produce it to 2e-6 (a
    few float32 roundings of 6e-8 in sin(theta), doubled by the square)."""
    one_minus_cos_max = 1e-6
    u = np.random.default_rng(9).random((N_SAMPLES, 2), dtype=np.float32)
    w = np.asarray(_cone(u, np.float32(one_minus_cos_max)), np.float64)
    sin2 = w[:, 0] ** 2 + w[:, 1] ** 2
    v = sin2 / (1 + np.sqrt(1 - sin2)) / one_minus_cos_max
    assert np.abs(v - u[:, 0]).max() < 2e-6
    assert stats.kstest(v, "uniform").pvalue > ALPHA
    assert stats.kstest(_azimuth01(w), "uniform").pvalue > ALPHA

@jax.jit
def _pdfs(z, exponent, one_minus_cos_max):
    """All pdf functions at one direction of polar cosine z (float64 under x64)."""
    return jnp.stack([
        S.uniform_hemisphere_pdf(z),
        S.cosine_hemisphere_pdf(z),
        S.phong_lobe_pdf(z, exponent),
        jnp.where(z >= 1 - one_minus_cos_max, S.cone_pdf(one_minus_cos_max), 0.0),
        jnp.broadcast_to(S.uniform_sphere_pdf(z.dtype), z.shape),
    ])


_PDF_INDEX = {"uniform": 0, "cosine": 1, "phong": 2, "cone": 3, "sphere": 4}


def _pdf_fn(name):
    """The library's pdf of warp ``name`` as a Python function of z (float64)."""
    key = "phong" if name.startswith("phong") else name
    exponent = float(name[5:]) if key == "phong" else 0.0
    i = _PDF_INDEX[key]
    return lambda z: float(_pdfs(jnp.float64(z), exponent, ONE_MINUS_COS_MAX)[i])


def _sphere_integral(name):
    """dblquad of a pdf function over the whole sphere of directions, in (azimuth, polar angle)
    with the solid-angle weight sin(theta) (the cone over its cone: ``cone_pdf`` is the
    constant inside it)."""
    pdf = _pdf_fn(name)
    theta_max = np.arccos(1 - ONE_MINUS_COS_MAX) if name == "cone" else np.pi
    total, _ = integrate.dblquad(lambda th, ph: pdf(np.cos(th)) * np.sin(th), 0, 2 * np.pi,
                                 0, theta_max, epsabs=1e-11, epsrel=1e-11)
    return total


def test_pdf_functions_integrate_to_one():
    """Each pdf function integrates to 1 over the sphere of directions (``_sphere_integral``),
    which also checks that the hemisphere and lobe densities vanish below their hemisphere.
    The float64 pdfs are exact to a few units of 2.2e-16 and the quadrature is asked for 1e-11;
    the bound is 1e-9."""
    with jax.enable_x64(True):
        for name in ("uniform", "cosine", "phong1", "phong10", "phong100", "cone", "sphere"):
            total = _sphere_integral(name)
            assert abs(total - 1) < 1e-9, (name, total)


def test_phong_lobe_pdf_of_exponent_zero_integrates_to_one():
    """Exponent 0 (a shininess the scene format accepts) is the uniform hemisphere around the
    lobe axis: ``square_to_phong_lobe`` gives ``cos alpha = 1 - u0`` in (0, 1], so its density
    integrates to 1 over the sphere, like the pdf of every positive exponent. Same bound as
    above."""
    with jax.enable_x64(True):
        total = _sphere_integral("phong0")
    assert abs(total - 1) < 1e-9, total


def test_warp_histograms_match_pdf_functions():
    """The joint distribution of each warp against its pdf function: 8 x 8 cells in (z, azimuth),
    the z-edges at equal steps of the stated distribution function, so that each cell has mass
    1/64 under the stated density. Integrating the library's pdf function over each cell
    (``scipy.integrate.quad`` in z times the azimuth width: every pdf here depends on z only)
    gives 1/64 to quadrature accuracy (1e-10), and the counts of 20000 samples pass a
    chi-square test against those masses at level ALPHA (63 degrees of freedom, about 312
    samples a cell). Unlike the marginal tests this also sees dependence between z and azimuth.

    The test has power: the Phong lobe of exponent 10 is rejected against the cell masses of
    exponent 11's pdf, and the cosine warp against the uniform hemisphere's pdf."""
    samples = _warp_samples()
    k = 8
    levels = np.arange(k + 1) / k
    inverse = {  # z at the stated distribution function's levels
        "uniform": lambda v: v, "cosine": np.sqrt,
        "cone": lambda v: 1 - ONE_MINUS_COS_MAX * v, "sphere": lambda v: 1 - 2 * v,
    }

    def edges(name):
        if name.startswith("phong"):
            return levels ** (1 / (float(name[5:]) + 1))
        return np.sort(inverse[name](levels))

    def cell_masses(pdf, z_edges):
        masses = []
        for a, b in zip(z_edges[:-1], z_edges[1:], strict=True):
            value, _ = integrate.quad(pdf, a, b, epsabs=1e-13, epsrel=1e-12)
            masses.append(value * 2 * np.pi / k)  # solid angle dz dphi; a cell is 2 pi / k wide
        return np.repeat(np.asarray(masses)[:, None], k, axis=1)

    def counts(w, z_edges):
        # The float32 cone can round a direction on its rim to just outside the float64 edge.
        z = np.clip(w[:, 2], z_edges[0], z_edges[-1])
        h, _, _ = np.histogram2d(z, _azimuth01(w), bins=[z_edges, levels])
        return h

    with jax.enable_x64(True):
        for name, w in samples.items():
            z_edges = edges(name)
            masses = cell_masses(_pdf_fn(name), z_edges)
            assert np.abs(masses - 1 / k**2).max() < 1e-10, (name, masses)
            h = counts(w, z_edges)
            assert h.sum() == N_SAMPLES, name
            assert stats.chisquare(h.ravel(), N_SAMPLES * masses.ravel()).pvalue > ALPHA, name
        wrong = cell_masses(_pdf_fn("phong11"), edges("phong10"))
        h = counts(samples["phong10"], edges("phong10"))
        assert stats.chisquare(h.ravel(), N_SAMPLES * wrong.ravel() / wrong.sum()).pvalue < 1e-6
        wrong = cell_masses(_pdf_fn("uniform"), edges("cosine"))
        h = counts(samples["cosine"], edges("cosine"))
        assert stats.chisquare(h.ravel(), N_SAMPLES * wrong.ravel() / wrong.sum()).pvalue < 1e-12


@jax.jit
def _independent_pads(sample, pixel):
    seeds = S.sample_seeds(jax.random.key(11), sample)
    stream = S.path_stream(seeds, pixel)
    pseed = S.pixel_seed(jnp.uint32(5), pixel)
    return jnp.stack([jnp.stack(S.sample_pad("independent", stream=stream, pixel_seed=pseed,
                                             sample_index=sample, spp=100, pad=pad))
                      for pad in (0, 1)])


def test_independent_sampler_is_uniform_and_independent():
    """The ``"independent"`` sample generator over 200 pixels x 100 samples, two pads of four
    dimensions: every dimension passes a Kolmogorov-Smirnov test for U(0, 1), and pairs of
    dimensions (within a pad, across pads, and the same dimension of neighbouring pixels) pass
    a chi-square test of uniformity on a 16 x 16 grid (255 degrees of freedom, about 78
    samples a cell), at level ALPHA."""
    sample, pixel = np.meshgrid(np.arange(100, dtype=np.uint32), np.arange(200, dtype=np.uint32))
    u = np.asarray(_independent_pads(sample.ravel(), pixel.ravel()), np.float64).reshape(8, 200, 100)
    assert u.min() >= 0 and u.max() < 1
    flat = u.reshape(8, -1)
    for d in range(8):
        assert stats.kstest(flat[d], "uniform").pvalue > ALPHA, d

    def grid_p(a, b):
        h, _, _ = np.histogram2d(a.ravel(), b.ravel(), bins=16, range=[[0, 1], [0, 1]])
        return stats.chisquare(h.ravel()).pvalue

    for d0, d1 in ((0, 1), (2, 3), (1, 2), (0, 4), (3, 7)):
        assert grid_p(flat[d0], flat[d1]) > ALPHA, (d0, d1)
    assert grid_p(u[0, :-1], u[0, 1:]) > ALPHA  # pixel p against pixel p + 1, same sample


# ----------------------------------------------------------------------------------------------
# BSDF, Fresnel and the irradiance estimator


def _material(kd, ks, shininess, dtype):
    """A grey diffuse + Phong material that the path tracer would build (only smooth lobes)."""
    zero = jnp.zeros((), dtype)
    grey = lambda c: V3(*(jnp.asarray(c, dtype),) * 3)  # noqa: E731
    total = kd + ks
    return B.Mat(emission=grey(0.0), diffuse=grey(kd), specular=grey(ks), shininess=jnp.asarray(shininess, dtype),
                 mirror=grey(0.0), transmission=grey(0.0), ior=jnp.asarray(1.5, dtype),
                 p_smooth=jnp.ones((), dtype), p_mirror=zero, p_trans=zero,
                 q_diffuse=jnp.asarray(kd / total, dtype))


_TERMS = frozenset({"diffuse", "specular"})


@jax.jit
def _brdf_cos(theta, phi, theta_o, kd, ks, shininess):
    """f_s(wi, wo) cos(theta_i) sin(theta_i) and the sampling pdf (times sin) for wi at
    (theta, phi) and wo at polar angle theta_o in the xz-plane, normal +z."""
    dtype = theta.dtype
    mat = _material(kd, ks, shininess, dtype)
    n = V3(jnp.zeros((), dtype), jnp.zeros((), dtype), jnp.ones((), dtype))
    wo = V3(jnp.sin(theta_o), jnp.zeros((), dtype), jnp.cos(theta_o))
    wi = V3(jnp.sin(theta) * jnp.cos(phi), jnp.sin(theta) * jnp.sin(phi), jnp.cos(theta))
    f = B.eval_smooth(_TERMS, mat, n, wo, wi).x
    pdf = B.pdf_smooth("mis", _TERMS, mat, n, wo, wi)
    return jnp.stack([f * jnp.cos(theta) * jnp.sin(theta), pdf * jnp.sin(theta)])


def _hemisphere_integral(theta_o, kd, ks, shininess, which):
    theta_o, kd, ks, shininess = (jnp.float64(x) for x in (theta_o, kd, ks, shininess))  # one compile
    fn = lambda th, ph: float(_brdf_cos(jnp.float64(th), jnp.float64(ph), theta_o, kd, ks, shininess)[which])  # noqa: E731
    value, _ = integrate.dblquad(fn, 0, 2 * np.pi, 0, np.pi / 2, epsabs=1e-10, epsrel=1e-10)
    return value


def _documented_albedo(theta_o, kd, ks, shininess, epsabs=1e-10):
    """The same albedo from the BSDF as the module documents it, written here in numpy:
    ``f_s = Cd / pi + Cs (f+2)/(2 pi) max(0, wr.wi)^f`` above the surface, ``wr`` the mirror
    direction of ``wo``."""
    wr = np.array([-np.sin(theta_o), 0.0, np.cos(theta_o)])

    def fn(th, ph):
        wi = np.array([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
        c = wr @ wi  # the lobe is 0 where c <= 0 at every exponent (0 included)
        lobe = (shininess + 2) / (2 * np.pi) * (c ** shininess if c > 0 else 0.0)
        return (kd / np.pi + ks * lobe) * np.cos(th) * np.sin(th)

    return integrate.dblquad(fn, 0, 2 * np.pi, 0, np.pi / 2, epsabs=epsabs, epsrel=epsabs)[0]


def test_bsdf_lobes_are_normalised():
    """``scipy.integrate.dblquad`` of ``f_s cos`` over the hemisphere (the directional albedo):
    the Lambert lobe ``1/pi`` gives exactly 1 at any incidence, the normalised Phong lobe
    ``(f+2)/(2 pi) cos^f`` gives exactly 1 at normal incidence (where the lobe lies wholly above
    the surface), and at oblique incidence lies between cos(theta_o) (the unclipped lobe's
    albedo) and 1 (energy conservation) and equals the albedo of the documented formula. The
    mixed sampling density of the Phong + diffuse strategy integrates to 1 at normal incidence.
    Quadrature asked for 1e-10 on float64 integrands; the bound is 1e-8."""
    with jax.enable_x64(True):
        assert abs(_hemisphere_integral(0.9, 1.0, 0.0, 1.0, 0) - 1) < 1e-8
        for f in (1.0, 20.0):
            assert abs(_hemisphere_integral(0.0, 0.0, 1.0, f, 0) - 1) < 1e-8, f
        theta_o = np.radians(60)
        albedo = _hemisphere_integral(theta_o, 0.0, 1.0, 4.0, 0)
        assert np.cos(theta_o) < albedo < 1, albedo
        assert abs(albedo - _documented_albedo(theta_o, 0.0, 1.0, 4.0)) < 1e-8
        mixed = _hemisphere_integral(np.radians(50), 0.3, 0.6, 20.0, 0)
        assert abs(mixed - _documented_albedo(np.radians(50), 0.3, 0.6, 20.0)) < 1e-8
        assert abs(_hemisphere_integral(0.0, 0.3, 0.6, 20.0, 1) - 1) < 1e-8


@jax.jit
def _scatter_weights(u, theta_o, shininess):
    dtype = u.dtype
    mat = _material(0.3, 0.6, shininess, dtype)
    z = jnp.zeros((), dtype)
    n = V3(z, z, jnp.ones((), dtype))
    d = V3(-jnp.sin(theta_o), z, -jnp.cos(theta_o))
    parts = tuple(u[:, i] for i in range(4))
    return jnp.stack([B.scatter(est, _TERMS, mat, parts, V3(z, z, z), n, n, d).weight.x
                      for est in ("mis", "uniform", "cosine")])


def _scatter_bias(shininess):
    """``(mean weight - albedo, standard error)`` of 20000 float32 ``scatter`` weights, per
    strategy, for the diffuse (0.3) + Phong (0.6) material at 50 degrees incidence; the albedo
    from ``dblquad`` of the documented formula in float64 (to 1e-8: the lobe's edge at
    ``wr.wi = 0`` is a jump at shininess 0, which quadrature refines slowly)."""
    theta_o = np.radians(50)
    albedo = _documented_albedo(theta_o, 0.3, 0.6, shininess, epsabs=1e-8)
    u = np.random.default_rng(6).random((N_SAMPLES, 4), dtype=np.float32)
    weights = np.asarray(_scatter_weights(u, np.float32(theta_o), np.float32(shininess)), np.float64)
    return {est: (w.mean() - albedo, w.std(ddof=1) / np.sqrt(len(w)))
            for est, w in zip(("mis", "uniform", "cosine"), weights, strict=True)}


def test_bsdf_sampling_weights_are_unbiased():
    """The weights ``f cos / pdf`` that ``scatter`` returns for the diffuse (0.3) + Phong (0.6,
    f = 20) material at 50 degrees incidence average, over 20000 float32 samples, to the
    directional albedo from ``dblquad`` (float64), for each of the three sampling strategies
    (the diffuse + Phong mixture, uniform and cosine hemispheres). The bound is 4 standard
    errors of the mean (a correct sampler fails it with probability 6e-5; the seed is fixed),
    plus 1e-6 for the float32 rounding of weights of size ~1 (which alone remains where the
    weights are nearly constant)."""
    for est, (bias, se) in _scatter_bias(20.0).items():
        assert abs(bias) < 4 * se + 1e-6, (est, bias, se)


def test_bsdf_sampling_weights_are_unbiased_at_shininess_zero():
    """As above with shininess 0, a value the scene format accepts: the mixture strategy's
    weights must still average to the albedo (uniform and cosine sampling do)."""
    for est, (bias, se) in _scatter_bias(0.0).items():
        assert abs(bias) < 4 * se + 1e-6, (est, bias, se)


@jax.jit
def _fresnel(cos_i, eta):
    return B.fresnel_dielectric(cos_i, eta)


def test_fresnel_against_the_fresnel_equations():
    """``fresnel_dielectric`` against the Fresnel equations in angle form (Hecht):
    ``R_s = sin^2(ti - tt) / sin^2(ti + tt)``, ``R_p = tan^2(ti - tt) / tan^2(ti + tt)``,
    ``F = (R_s + R_p) / 2`` with ``tt`` from Snell's law ``sin tt = eta sin ti``, written
    independently of the library's cosine form; 1 beyond the critical angle; ``cos_t`` the
    cosine of the refraction angle. Also energy: ``1 - F`` equals the transmittance from the
    transmission amplitudes ``t_s = 2 eta ci / (eta ci + ct)``, ``t_p = 2 eta ci / (ci + eta ct)``
    times ``ct / (eta ci)``. Plus the normal-incidence value ``((1 - eta)/(1 + eta))^2`` and
    ``R_p = 0`` at Brewster's angle.

    Random incidence from 2 to 89 degrees, leaving out a 0.5 degree band at the critical angle
    (where tt is an ill-conditioned arcsin): every quantity is a few float64 operations on
    O(1) numbers whose condition is at most about 1/cos(tt) ~ 10: round-off below 1e-14; the
    bound is 1e-12.
    """
    rng = np.random.default_rng(7)
    etas = np.array([1 / 1.5, 1.5, 1 / 2.4, 1.33])[:, None]
    ti = np.radians(rng.uniform(2, 89, (4, 200)))
    sin_t = etas * np.sin(ti)
    critical = np.where(etas > 1, np.arcsin(np.minimum(1, 1 / etas)), np.inf)
    ti = np.where(np.abs(ti - critical) < np.radians(0.5), ti - np.radians(1.0), ti)
    sin_t = etas * np.sin(ti)
    tir = sin_t >= 1
    tt = np.arcsin(np.where(tir, 0.5, sin_t))
    rs = np.sin(ti - tt) ** 2 / np.sin(ti + tt) ** 2
    rp = np.tan(ti - tt) ** 2 / np.tan(ti + tt) ** 2
    ref = np.where(tir, 1.0, (rs + rp) / 2)
    ci, ct = np.cos(ti), np.cos(tt)
    ts, tp = 2 * etas * ci / (etas * ci + ct), 2 * etas * ci / (ci + etas * ct)
    transmittance = ct / (etas * ci) * (ts**2 + tp**2) / 2
    brewster = np.arctan(1 / etas[:, 0])
    with jax.enable_x64(True):
        f, cos_t = (np.asarray(a) for a in _fresnel(np.cos(ti), etas))
        f0, _ = (np.asarray(a) for a in _fresnel(np.ones(4), etas[:, 0]))
        fb, _ = (np.asarray(a) for a in _fresnel(np.cos(brewster), etas[:, 0]))
    assert tir.any() and (~tir).sum() > 500
    assert np.abs(f - ref).max() < 1e-12
    assert np.abs(cos_t[~tir] - ct[~tir]).max() < 1e-12
    assert np.abs((1 - f - transmittance)[~tir]).max() < 1e-12
    np.testing.assert_allclose(f0, ((1 - etas[:, 0]) / (1 + etas[:, 0])) ** 2, rtol=1e-12)
    tb = np.arcsin(etas[:, 0] * np.sin(brewster))
    np.testing.assert_allclose(fb, np.sin(brewster - tb) ** 2 / np.sin(brewster + tb) ** 2 / 2, rtol=1e-12)



@jax.jit
def _reflect_refract(w, n, d, n_facing, eta):
    return g.reflect(w, n), g.shading.refract(d, n_facing, eta)


def test_reflect_and_refract_against_scipy_rotations():
    """``reflect(w, n)`` is the half-turn about ``n`` (``Rotation.from_rotvec(pi n)``), and
    ``refract(d, n, eta)`` is ``-n`` turned towards the tangential part of ``d`` by the angle
    ``tt = arcsin(eta sin ti)`` of Snell's law (``from_rotvec`` about ``-n x d``); on total
    internal reflection (``eta sin ti > 1``, and only there) the mask is 0 and the direction is
    the mirror one. Its cosine ``-t.n`` is the ``cos_t`` of ``fresnel_dielectric``.

    Random unit directions in float64, leaving out a 0.5 degree band at the critical angle
    where arcsin is ill-conditioned (there both sides lose accuracy as 1/cos(tt)): round-off
    of a few units of 2.2e-16 times at most about 10; the bound is 1e-12.
    """
    rng = np.random.default_rng(8)
    k = 400
    unit = lambda a: a / np.linalg.norm(a, axis=-1, keepdims=True)  # noqa: E731
    w, n, d = (unit(rng.normal(size=(k, 3))) for _ in range(3))
    n_facing = np.where(np.sum(n * d, axis=1, keepdims=True) > 0, -n, n)
    eta = rng.choice([1 / 1.5, 1.5, 1.33, 1 / 2.4], k)
    with jax.enable_x64(True):
        r, (t, ok) = _reflect_refract(w, n, d, n_facing, eta)
        r, t, ok = np.asarray(r), np.asarray(t), np.asarray(ok)
        cos_i = -np.sum(n_facing * d, axis=1)
        _, cos_t = (np.asarray(a) for a in _fresnel(cos_i, eta))
    assert np.abs(r - Rotation.from_rotvec(np.pi * n).apply(w)).max() < 1e-12
    ti = np.arccos(cos_i)
    sin_t = eta * np.sin(ti)
    tir = sin_t > 1
    assert tir.any() and (~tir).sum() > 200
    np.testing.assert_array_equal(ok, np.where(tir, 0.0, 1.0))
    mirror = Rotation.from_rotvec(np.pi * n_facing).apply(-d)
    assert np.abs(t[tir] - mirror[tir]).max() < 1e-12
    axis = unit(np.cross(-n_facing, d))
    tt = np.arcsin(np.minimum(sin_t, 1.0))
    expected = Rotation.from_rotvec(tt[:, None] * axis).apply(-n_facing)
    critical = np.arcsin(np.minimum(1.0, 1 / eta))
    good = ~tir & (np.abs(ti - critical) > np.radians(0.5))
    assert np.abs(t[good] - expected[good]).max() < 1e-12
    assert np.abs(-np.sum(t * n_facing, axis=1)[good] - cos_t[good]).max() < 1e-12

def _sky(w):
    """A smooth, positive, lopsided sky radiance (at least 0.5 everywhere)."""
    return 2 + w[..., 0] + w[..., 1] * w[..., 2] + w[..., 2] ** 2


def test_irradiance_estimator_against_dblquad():
    """``estimate_irradiance`` for a tilted normal and a lopsided sky against ``dblquad`` of
    ``L(w) cos(theta)`` over the hemisphere (in a tangent frame from ``scipy.linalg.null_space``),
    for both estimators, 20000 samples each: the estimate is within 4 true standard errors of
    the integral (the true error from the quadrature of the estimator's second moment), and
    its reported standard error is within 5% of the true one (the sample standard deviation of
    20000 bounded values is off by well under 1%)."""
    normal = np.array([0.3, -0.5, 0.8])
    normal /= np.linalg.norm(normal)
    t, b = linalg.null_space(normal[None]).T

    def direction(th, ph):
        return np.sin(th) * np.cos(ph) * t + np.sin(th) * np.sin(ph) * b + np.cos(th) * normal

    def moment(power, pdf):
        def fn(th, ph):
            value = _sky(direction(th, ph)) * np.cos(th)
            return value**power / pdf(th) ** (power - 1) * np.sin(th)
        return integrate.dblquad(fn, 0, 2 * np.pi, 0, np.pi / 2, epsabs=1e-10, epsrel=1e-10)[0]

    pdfs = {"uniform": lambda th: 1 / (2 * np.pi), "cosine": lambda th: np.cos(th) / np.pi}
    exact = moment(1, pdfs["uniform"])
    for i, (est, pdf) in enumerate(pdfs.items()):
        mean, se = estimate_irradiance(jax.random.key(20 + i), N_SAMPLES, jnp.asarray(normal, jnp.float32),
                                       _sky, estimator=est)
        true_se = np.sqrt((moment(2, pdf) - exact**2) / N_SAMPLES)
        assert abs(float(mean) - exact) < 4 * true_se, (est, float(mean), exact, true_se)
        assert abs(float(se) / true_se - 1) < 0.05, (est, float(se), true_se)

"""Shading at its extremes: shininess 0 and 10^4, a light exactly in the tangent plane.

The reference is an independent float64 numpy version of the course Phong model (exam answers 1)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..scene._types import Material, PointLight
from ..shading import phong
from ._common import EPS32
from ._suite import case, check, require


def _np_phong(p, n, v, light, cd, cs, f):
    """``Cd max(0, n.wi) + Cs max(0, v.wr)^f [n.wi > 0]`` for one white point light, float64."""
    p, n, v, light = (np.asarray(x, np.float64) for x in (p, n, v, light))
    wi = (light - p) / np.linalg.norm(light - p)
    ndl = n @ wi
    wr = 2 * ndl * n - wi
    spec = max(0.0, v @ wr) ** f if ndl > 0 else 0.0
    return cd * max(0.0, ndl) + cs * spec


def _jax_phong(light, shininess, *, p, n, v, cd=0.5, cs=0.5):
    dt = light.dtype
    z = jnp.zeros(3, dt)
    mat = Material(emission=z, ambient=z, diffuse=jnp.full(3, cd, dt), specular=jnp.full(3, cs, dt),
                   shininess=shininess, mirror=z, transmission=z, ior=jnp.asarray(1.5, dt),
                   terms=frozenset({"diffuse", "specular"}))
    lt = PointLight(position=light, color=jnp.ones(3, dt))
    return phong(mat, jnp.asarray(p, dt), jnp.asarray(n, dt), jnp.asarray(v, dt), [lt])[0]


def _fd(fun, x, h):
    """Central differences of a float64 numpy function at ``x`` (vector), step ``h``."""
    x = np.asarray(x, np.float64)
    g = np.zeros_like(x)
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = h
        g[i] = (fun(x + e) - fun(x - e)) / (2 * h)
    return g


@case(params=[(0.0,), (1e4,)])
def shininess_extremes(f):
    # A point on the unit sphere seen from the seed camera, the light placed so that v.wr is
    # just below 1: cos(alpha) = 1 - 5e-5, where 1e4 gives (1 - 5e-5)^1e4 = e^-0.5 = 0.61, a
    # highlight neither 0 nor 1, so the value and its gradient are both informative.
    p, n, v = np.array([1.0, 0, 0]), np.array([1.0, 0, 0]), np.array([1.0, 0, 0])
    alpha = np.arccos(1 - 5e-5)
    light = p + 2.0 * np.array([np.cos(alpha), 0, np.sin(alpha)])  # wi, hence wr, at alpha from n = v
    ref = _np_phong(p, n, v, light, 0.5, 0.5, f)
    fun = jax.jit(jax.value_and_grad(lambda x, s: _jax_phong(x, s, p=p, n=n, v=v), argnums=(0, 1)))
    val, (g_light, g_f) = fun(jnp.asarray(light, jnp.float32), jnp.float32(f))
    # Value: (v.wr)^f has condition number f |ln(v.wr)|... more simply, d ln(x^f) = f dx/x, and
    # v.wr carries about 4 float32 roundings (normalise, dot, reflect, dot): |dx| <= 4 eps.
    # So |err| <= Cs x^f f 4 eps + 4 eps (diffuse part); f = 0: 8 eps.
    tol = 0.5 * np.exp(-0.5 if f else 0.0) * max(f, 1.0) * 4 * EPS32 + 8 * EPS32
    check(f"shading: shininess {f:g}, value vs float64 numpy", abs(float(val) - ref), tol)
    # Gradient in the light position against float64 central differences. The spec term's
    # gradient is f x^(f-1) dx/dlight; float32 evaluates it with relative error ~ f * (4 eps)
    # (the same conditioning as the value). Both terms' gradients are also projections
    # (I - wi wi^T) c / |l| of O(1) vectors c nearly parallel to wi (alpha = 0.01 rad): a
    # difference of terms of size P = (Cd + Cs f x^(f-1)) / |l| that cancel to ~ P sin(alpha),
    # so its float32 rounding (~10 eps) is relative to P, not to the (100x smaller) result.
    fd = _fd(lambda x: _np_phong(p, n, v, x, 0.5, 0.5, f), light, 1e-6)
    scale = np.max(np.abs(fd)) + 1e-3
    err = np.max(np.abs(np.asarray(g_light, np.float64) - fd)) / scale
    x_dot = np.cos(alpha)
    big = (0.5 + (0.5 * f * x_dot ** (f - 1) if f else 0.0)) / np.linalg.norm(light - p)
    tol_g = (max(f, 1.0) * 4 * EPS32 * np.max(np.abs(fd)) + 10 * EPS32 * big) / scale
    check(f"shading: shininess {f:g}, d/d light vs float64 central differences", err,
          tol_g + 1e-6)  # + FD truncation/rounding (h^2, 1e-16/h)
    # d/df = Cs x^f ln x (0 where the term is off); for f = 0: Cs ln x.
    x = np.cos(alpha)
    dref = 0.5 * x**f * np.log(x)
    # ln x for x = 1 - 5e-5 carries a relative error of eps / 5e-5 in float32 (x itself is
    # only known to eps); so |err| <= |dref| * 4 eps / 5e-5 (times f for the x^f factor).
    tol_f = abs(dref) * (4 * EPS32 / 5e-5) * max(1.0, f * 5e-5) + 1e-9
    check(f"shading: shininess {f:g}, d/df vs analytic Cs x^f ln x", abs(float(g_f) - dref), tol_f)


@case
def light_in_tangent_plane_shading():
    # n = +z, light exactly in the plane z = 0 (n.wi = 0): diffuse and specular are 0. The
    # viewer is on the far side (v.wi > 0), so v.wr = -v.wi < 0 and the specular term stays off
    # on both sides of the plane: the colour is max(0, Cd n.wi), a kink, not a jump. Its
    # gradient must be finite and a subgradient: between the one-sided derivatives.
    p, n = np.zeros(3), np.array([0.0, 0, 1])
    v = np.array([1.0, 0, 1]) / np.sqrt(2)
    light = np.array([2.0, 0, 0])
    fun = jax.jit(jax.value_and_grad(lambda x: _jax_phong(x, jnp.float32(20.0), p=p, n=n, v=v)))
    val, g = fun(jnp.asarray(light, jnp.float32))
    check("shading: light in the tangent plane, value (exactly 0)", abs(float(val)), 0.0)
    f64 = lambda x: _np_phong(p, n, v, x, 0.5, 0.5, 20.0)  # noqa: E731
    h = 1e-6
    up = (f64(light + [0, 0, h]) - f64(light)) / h  # one-sided derivatives along z
    down = (f64(light) - f64(light - [0, 0, h])) / h
    gz = float(g[2])
    lo, hi = min(up, down), max(up, down)
    # Outside [lo, hi] by more than float32 rounding of Cd / |l - p| (a few eps) fails.
    err = max(0.0, lo - gz, gz - hi)
    check("shading: light in the tangent plane, d/dz is a subgradient", err, 8 * EPS32)
    require(np.all(np.isfinite(np.asarray(g))), "the gradient is finite")

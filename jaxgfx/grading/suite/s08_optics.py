"""Tests of exercise 08 (optics); references from :func:`jaxgfx.shading.light_direction` with an
inverse-square point light (E = I atten max(0, n . wi)) and float64 formulas."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from ... import shading as S
from ...scene._types import PointLight
from ._case import Case, arr, call, f32, f64, unit

MODULE = "08_optics"
REFERENCE = "jaxgfx.shading.light_direction (inverse-square point light), jax.grad of it in float64"


def _lib_irradiance(intensity, light_pos, p, n):
    """E from the library: light_direction gives (wi, d, 1/d^2) for an inverse-square light."""
    light = PointLight(position=jnp.asarray(light_pos), color=jnp.asarray(intensity), falloff="inverse_square")
    wi, _, atten = S.light_direction(light, jnp.asarray(p))
    nn = jnp.asarray(n) / jnp.linalg.norm(jnp.asarray(n))
    return jnp.asarray(intensity) * atten * jnp.maximum(jnp.dot(nn, wi), 0.0)


def _config(rng, *, cos_range=(0.1, 1.0)):
    n = unit(rng)
    p = rng.uniform(-1, 1, 3)
    while True:
        w = unit(rng)
        if cos_range[0] <= w @ n <= cos_range[1]:
            break
    light = p + w * rng.uniform(0.5, 4)
    intensity = rng.uniform(0.5, 20, 3)
    return [f32(intensity), f32(light), f32(p), f32(n * rng.uniform(0.5, 2))]


def build(rng: np.random.Generator, *, hidden: bool, seed: int) -> list[Case]:
    cases = []
    powers = f32(rng.uniform(1, 1000, 5))
    cases.append(Case(
        "radiant_intensity.values", "radiant_intensity", 1.0, [call(p) for p in powers],
        [np.float64(f64(p) / (4 * math.pi)) for p in powers],  # the sphere is 4 pi steradians
        {"kind": "allclose", "rtol": 1e-6, "atol": 0.0, "partial": True},
        description="isotropic point light: I = Phi / (4 pi)",
    ))
    configs = [_config(rng) for _ in range(6)]
    # E = I cos / d^2 with I <= 20, d >= 0.5: E <= 80; ~6 roundings relative: 1e-6 relative.
    cases.append(Case(
        "irradiance.values", "irradiance", 2.5, [call(*c) for c in configs],
        [arr(_lib_irradiance(*(f64(x) for x in c))) for c in configs],
        {"kind": "allclose", "rtol": 2e-6, "atol": 1e-6, "partial": True},
        description="E = I cos(theta) / d^2",
    ))
    base = _config(rng)
    n = f64(base[3]) / np.linalg.norm(f64(base[3]))
    axis = unit(rng)
    axis -= (axis @ n) * n
    axis /= np.linalg.norm(axis)
    to_light = f64(base[1]) - f64(base[2])
    calls, exp = [], []
    for deg in (0.0, 30.0, 60.0, 80.0):
        # Tilt the normal away from the light direction by deg (Rodrigues about a perpendicular axis).
        w = to_light / np.linalg.norm(to_light)
        ax = np.cross(w, axis)
        ax /= np.linalg.norm(ax)
        th = math.radians(deg)
        tilted = w * math.cos(th) + np.cross(ax, w) * math.sin(th) + ax * (ax @ w) * (1 - math.cos(th))
        c = [base[0], base[1], base[2], f32(tilted)]
        calls.append(call(*c))
        exp.append(arr(_lib_irradiance(*(f64(x) for x in c))))
    cases.append(Case(
        "irradiance.tilt", "irradiance", 1.0, calls, exp, {"kind": "allclose", "rtol": 2e-6, "atol": 1e-6},
        description="same light and point, normal tilted 0, 30, 60, 80 degrees: E falls as cos",
    ))
    calls, exp = [], []
    for _ in range(2):
        c = _config(rng)
        nn = f64(c[3])
        t = unit(rng)
        t -= (t @ nn) * nn / (nn @ nn)
        c_tan = [c[0], f32(f64(c[2]) + 2 * t), c[2], c[3]]  # light in the tangent plane
        c_back = [c[0], f32(f64(c[2]) - nn), c[2], c[3]]  # light behind the surface
        for cc in (c_tan, c_back):
            calls.append(call(*cc))
            exp.append(np.zeros(3))
    # In the tangent plane cos = 0 up to float32 rounding (~1e-7 * I / d^2 <= 1e-5).
    cases.append(Case(
        "irradiance.grazing", "irradiance", 1.0, calls, exp, {"kind": "allclose", "atol": 2e-5},
        tags=("stability",), description="light in the tangent plane or behind: E = 0, no NaN",
    ))
    albedos = f32(rng.uniform(0, 1, (4, 3)))
    cases.append(Case(
        "lambertian_brdf.values", "lambertian_brdf", 1.0, [call(a) for a in albedos],
        [f64(a) / math.pi for a in albedos], {"kind": "allclose", "rtol": 1e-6, "atol": 1e-8},
        description="f = rho / pi",
    ))
    configs = [_config(rng) for _ in range(4)]
    albedos = f32(rng.uniform(0, 1, (4, 3)))
    cases.append(Case(
        "reflected_radiance.values", "reflected_radiance", 1.5,
        [call(a, *c) for a, c in zip(albedos, configs, strict=True)],
        [f64(a) / math.pi * arr(_lib_irradiance(*(f64(x) for x in c))) for a, c in zip(albedos, configs, strict=True)],
        {"kind": "allclose", "rtol": 3e-6, "atol": 1e-6, "partial": True}, description="L = (rho / pi) E",
    ))
    # Gradient of sum(E * w) with respect to the light position: E is smooth where cos > 0.
    calls, exp = [], []
    for _ in range(3):
        c = _config(rng, cos_range=(0.3, 1.0))
        cot = rng.uniform(-1, 1, 3)
        calls.append(dict(call(*c), cotangent=f32(cot)))
        g = jax.grad(lambda lp, c=c, cot=cot: jnp.sum(_lib_irradiance(f64(c[0]), lp, f64(c[2]), f64(c[3])) * cot))
        exp.append((arr(g(jnp.asarray(f64(c[1])))),))
    # Gradient entries ~ I / d^3 <= 160; float32 reverse mode ~10 roundings: 2e-5 relative, and
    # an absolute floor for entries that cancel.
    cases.append(Case(
        "irradiance.grad", "irradiance", 1.0, calls, exp, {"kind": "allclose", "rtol": 3e-5, "atol": 3e-5},
        mode="grad", grad={"argnums": [1]}, tags=("gradient",),
        description="jax.grad through the irradiance with respect to the light position",
    ))
    return cases

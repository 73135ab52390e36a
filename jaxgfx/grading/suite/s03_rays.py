"""Tests of exercise 03 (rays); references from :mod:`jaxgfx.camera` and float64 ray-sphere."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ... import camera as C
from ...scene._types import Camera
from .. import _refs
from ._case import Case, arr, call, f32, f64, unit

MODULE = "03_rays"
REFERENCE = "jaxgfx.camera (pixel_centers_ndc, ray_at, camera_rays); ray_sphere: jaxgfx.grading._refs (float64, stable quadratic)"


def build(rng: np.random.Generator, *, hidden: bool, seed: int) -> list[Case]:
    cases = []
    sizes = [(4, 6), (5, 3), (16, 16)] if not hidden else [tuple(int(x) for x in rng.integers(2, 20, 2))
                                                            for _ in range(3)]
    # (2 j + 1) / W - 1: one division and two roundings, values in [-1, 1].
    cases.append(Case(
        "pixel_centers.values", "pixel_centers", 2.0, [call(h, w) for h, w in sizes],
        [arr(C.pixel_centers_ndc(h, w, jnp.float64)) for h, w in sizes],
        {"kind": "allclose", "atol": 1e-6, "partial": True}, forbid=("jaxgfx.camera.pixel_centers_ndc",),
        description="NDC centres of every pixel, row 0 at the top",
    ))
    cases.append(Case(
        "pixel_centers.jit", "pixel_centers", 0.5, [call(*sizes[0])], None,
        {"kind": "consistent", "atol": 1e-6}, mode="jit", tags=("contract",),
        forbid=("jaxgfx.camera.pixel_centers_ndc",), description="traceable with static sizes",
    ))
    a = f32(rng.uniform(-3, 3, (6, 3)))
    p = f32(rng.uniform(-3, 3, (6, 3)))
    t = f32(np.concatenate([[0.0, 1.0], rng.uniform(0, 5, 4)]))
    # A + (P - A) t with |P - A| <= 10.4, t <= 5: ~3 roundings of values up to 55.
    cases.append(Case(
        "ray_point.values", "ray_point", 1.0, [call(*x) for x in zip(a, p, t, strict=True)],
        [arr(C.ray_at(f64(ai), f64(pi) - f64(ai), f64(ti))) for ai, pi, ti in zip(a, p, t, strict=True)],
        {"kind": "allclose", "atol": 2e-5, "rtol": 1e-6, "partial": True},
        description="R(t) = A + (P - A) t (t = 0 is the aperture, t = 1 the film point)",
    ))
    cases.append(Case(
        "ray_point.vmap", "ray_point", 0.5, [call(a, p, t)], None, {"kind": "consistent", "atol": 1e-6},
        mode="vmap", in_axes=[0, 0, 0], tags=("contract",), description="vmap over a batch of rays",
    ))
    calls, exp = [], []
    for h, w in [(6, 8), (5, 5)]:
        eye = rng.uniform(-5, 5, 3)
        target = eye + unit(rng) * 3
        up = unit(rng)
        while abs(up @ (eye - target)) / 3 > 0.8:
            up = unit(rng)
        fov = float(rng.uniform(30, 90))
        c = [f32(eye), f32(target), f32(up), fov, h, w]
        calls.append(call(*c))
        cam = Camera(position=jnp.asarray(f64(c[0])), target=jnp.asarray(f64(c[1])), up=jnp.asarray(f64(c[2])),
                     fov_y=jnp.asarray(fov, jnp.float64), near=jnp.asarray(0.1, jnp.float64),
                     far=jnp.asarray(100.0, jnp.float64))
        o, d = C.camera_rays(cam, h, w)
        exp.append((arr(o), arr(d)))
    # Unit directions from a few crosses and normalisations: a few ulp of 1; origins are copies.
    cases.append(Case(
        "primary_rays.values", "primary_rays", 2.0, calls, exp,
        {"kind": "allclose", "atol": 1e-5, "outputs": ["origins", "directions"], "partial": True},
        forbid=("jaxgfx.camera.camera_rays", "jaxgfx.camera.film_points"),
        description="rays through every pixel centre",
    ))
    calls, exp = [], []
    for _ in range(8):
        center = rng.uniform(-1, 1, 3)
        radius = float(rng.uniform(0.5, 1.5))
        o = center + unit(rng) * radius * rng.uniform(2.5, 5)
        # Aim at a point near the sphere: hits and misses, kept away from grazing so that the
        # float32 discriminant is well conditioned (|disc| >= 0.1 r^2).
        while True:
            aim = center + unit(rng) * radius * rng.uniform(0, 1.6)
            d = (aim - o) / np.linalg.norm(aim - o)
            oc = o - center
            disc = (d @ oc) ** 2 - (oc @ oc - radius**2)
            if abs(disc) >= 0.1 * radius**2:
                break
        args = [f32(o), f32(d), f32(center), float(radius)]
        calls.append(call(*args))
        exp.append(np.float64(_refs.ray_sphere(*(f64(x) for x in args[:3]), radius)))
    # t <= ~9: roots from b^2 - c' with b^2 up to ~60 (about 2e-5 absolute), sqrt of disc >= 0.1 r^2
    # halves the relative error; 2e-4 absolute on t is a 5000th of the sphere's size.
    cases.append(Case(
        "ray_sphere.values", "ray_sphere", 2.0, calls, exp, {"kind": "allclose", "atol": 2e-4, "partial": True},
        description="first hit distance, inf on a miss",
    ))
    calls, exp = [], []
    for _ in range(3):
        center = f32(rng.uniform(-1, 1, 3))
        radius = float(rng.uniform(0.5, 1.5))
        o = f32(f64(center) + unit(rng) * radius * 0.5)
        d = f32(unit(rng))
        calls.append(call(o, d, center, radius))
        exp.append(np.float64(_refs.ray_sphere(f64(o), f64(d), f64(center), radius)))
    cases.append(Case(
        "ray_sphere.inside", "ray_sphere", 1.0, calls, exp, {"kind": "allclose", "atol": 2e-4},
        description="a ray starting inside the sphere hits the far side (the larger root)",
    ))
    # Grazing rays: tangent to the sphere (discriminant 0 up to rounding) from outside. Hit or miss
    # may go either way in float32; what must not happen is a NaN.
    calls, exp = [], []
    for k in range(4):
        n = unit(rng)
        tangent = unit(rng)
        tangent = tangent - (tangent @ n) * n
        tangent /= np.linalg.norm(tangent)
        radius = 1.0
        o = n * radius - tangent * 4.0 + (k - 1.5) * 1e-7 * n
        calls.append(call(f32(o), f32(tangent), f32(np.zeros(3)), radius))
        exp.append(np.float64(4.0))
    cases.append(Case(
        "ray_sphere.grazing", "ray_sphere", 1.0, calls, exp, {"kind": "finite", "allow_inf": True},
        tags=("stability",), description="tangent rays give a hit distance or inf, never NaN",
    ))
    return cases

"""Tests of exercise 13 (a differentiable renderer); references from :mod:`jaxgfx.camera`
(rays), :func:`jaxgfx.shading.phong` (diffuse-only material, directional light) and ``jax.grad``
of that library image in float64."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ... import camera as Cam
from ... import shading as S
from ...scene._types import Camera, DirectionalLight, Material
from .. import _refs
from ._case import Case, arr, call, f32, f64, unit

MODULE = "13_differentiable"
REFERENCE = "jaxgfx.camera.camera_rays, jaxgfx.shading.phong, jax.grad in float64"


def _sphere_normals(h: int, w: int) -> np.ndarray:
    """Unit normals of a unit sphere seen from (0, 0, 3) (zeros on background pixels)."""
    cam = Camera(position=jnp.array([0.0, 0.0, 3.0]), target=jnp.zeros(3), up=jnp.array([0.0, 1.0, 0.0]),
                 fov_y=jnp.asarray(45.0), near=jnp.asarray(0.1), far=jnp.asarray(10.0))
    o, d = (np.asarray(x, np.float64) for x in Cam.camera_rays(cam, h, w))
    n = np.zeros((h, w, 3))
    for i in range(h):
        for j in range(w):
            t = _refs.ray_sphere(o[i, j], d[i, j], np.zeros(3), 1.0)
            if np.isfinite(t):
                p = o[i, j] + t * d[i, j]
                n[i, j] = p / np.linalg.norm(p)
    return n


def _lib_image(albedo, normals, light_dir):
    z = jnp.zeros(3)
    mat = Material(emission=z, ambient=z, diffuse=jnp.asarray(albedo), specular=z, shininess=jnp.asarray(1.0),
                   mirror=z, transmission=z, ior=jnp.asarray(1.5), terms=frozenset({"diffuse"}))
    light = DirectionalLight(direction=-jnp.asarray(light_dir), color=jnp.ones(3))
    n = jnp.asarray(normals)
    # v = n keeps the library's two-sided flip from touching the normal.
    return S.phong(mat, jnp.zeros_like(n), n, n, (light,))


def _lib_loss(albedo, target, normals, light_dir):
    diff = _lib_image(albedo, normals, light_dir) - jnp.asarray(target)
    return jnp.mean(diff * diff)


def build(rng: np.random.Generator, *, hidden: bool, seed: int) -> list[Case]:
    cases = []
    h = w = 16 if not hidden else int(rng.integers(12, 20))
    normals = f32(_sphere_normals(h, w))
    light = unit(rng)
    light[2] = abs(light[2]) + 0.3  # from the camera's side, so most of the sphere is lit
    light = f32(light / np.linalg.norm(light))
    albedo = f32(rng.uniform(0.1, 0.9, 3))
    image = arr(_lib_image(f64(albedo), f64(normals), f64(light)))
    forbid = ("jaxgfx.shading.phong", "jaxgfx.shading.phong_terms", "jaxgfx.render")
    # albedo * max(0, n . l): 4 roundings of values <= 1.
    cases.append(Case(
        "shade.image", "shade", 2.0, [call(albedo, normals, light)], [image],
        {"kind": "allclose", "atol": 1e-6, "image": True}, forbid=forbid,
        description="the Lambertian image of a sphere",
    ))
    cases.append(Case(
        "shade.jit", "shade", 0.5, [call(albedo, normals, light)], None, {"kind": "consistent", "atol": 1e-6},
        mode="jit", forbid=forbid, tags=("contract",), description="traceable under jax.jit",
    ))
    noise = rng.normal(0, 0.05, image.shape)
    target = f32(image * f32(rng.uniform(0.7, 1.3, 3)) + noise)
    start = f32(rng.uniform(0.1, 0.9, 3))
    loss = np.float64(_lib_loss(f64(start), f64(target), f64(normals), f64(light)))
    # A mean of h w 3 squares of values <= 1: float32 sum error ~log2(768) ulp relative.
    cases.append(Case(
        "image_loss.values", "image_loss", 1.0, [call(start, target, normals, light)], [loss],
        {"kind": "allclose", "rtol": 1e-5, "atol": 1e-7}, forbid=forbid, description="mean squared error",
    ))
    g = arr(jax.grad(_lib_loss)(jnp.asarray(f64(start)), f64(target), f64(normals), f64(light)))
    # Gradient entries ~2 mean((img - t) c) ~ 1e-2: float32 reduction over 256 pixels.
    cases.append(Case(
        "image_loss.grad", "image_loss", 2.0, [dict(call(start, target, normals, light), cotangent=f32(1.0))],
        [(g,)], {"kind": "allclose", "rtol": 1e-4, "atol": 1e-6}, mode="grad", grad={"argnums": [0]},
        forbid=forbid, tags=("gradient",), description="jax.grad of the loss with respect to the albedo",
    ))
    cases.append(Case(
        "image_loss.check_grads", "image_loss", 1.0, [call(start, target, normals, light)], None,
        {"kind": "check_grads"}, mode="check_grads", grad={"argnums": [0]}, forbid=forbid,
        tags=("gradient",), description="jax.test_util.check_grads: reverse mode agrees with finite differences",
    ))
    clean = f32(image)
    # The loss is quadratic per channel with curvature c = 2 sum(cos^2) / (3 h w); a learning rate
    # of 0.5 / c halves the error every step, so after 40 steps the error is 2^-40 of the start
    # (< 1e-12): what is left is float32 rounding, ~1e-6. 1e-4 is generous and far below the
    # 0.1-0.4 a wrong gradient or a wrong loss would leave.
    cos2 = float(np.sum(np.maximum(f64(normals) @ f64(light), 0.0) ** 2))
    curvature = 2 * cos2 / (3 * h * w)
    lr = float(0.5 / curvature)
    cases.append(Case(
        "fit_albedo.recovers", "fit_albedo", 2.5, [call(clean, normals, light, steps=40, learning_rate=lr)],
        [f64(albedo)], {"kind": "allclose", "atol": 1e-4}, forbid=forbid + ("jaxgfx.fit",),
        description="gradient descent recovers the albedo that rendered the target",
    ))
    return cases

"""The sphere-on-floor scene at every scale: scaled by 10^4 and 10^-4, a light inside the sphere,
a sphere of radius 0, and reverse mode inside one jit."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..render import render, render_fn
from ..scene import load_scene
from ._common import EPS32, N, finite_tree, light_grad, scene_grad
from ._suite import case, check, require


def _floor_scene(s=1.0, *, method="raytrace", dtype=jnp.float32, light=(2.5, 4.0, 3.0), radius=1.0,
                 shadows=True):
    """default.toml's sphere on a floor with every length multiplied by ``s`` (falloff "none",
    so the course Phong image is scale-invariant). Same static structure for every ``s``."""
    d = {
        "render": {"method": method, "width": N, "height": N, "background": [0.05, 0.06, 0.08],
                   "shadow_bias": 0.005 * s, "shadow_map_size": 64, "pcf": 1},
        "camera": {"position": [0, 1.2 * s, 4.5 * s], "target": [0, 0.1 * s, 0], "up": [0, 1, 0],
                   "fov_y": 40.0, "near": 0.1 * s, "far": 100.0 * s},
        "lights": [{"type": "point", "position": [c * s for c in light], "color": [0.9, 0.9, 0.85],
                    "cast_shadows": shadows},
                   {"type": "ambient", "color": [0.15, 0.15, 0.18]}],
        "materials": {"plastic": {"ambient": [0.8, 0.2, 0.15], "diffuse": [0.8, 0.2, 0.15],
                                  "specular": [0.6, 0.6, 0.6], "shininess": 40.0},
                      "floor": {"ambient": [0.6, 0.6, 0.6], "diffuse": [0.6, 0.6, 0.6]}},
        "objects": [{"type": "sphere", "center": [0, 0, 0], "radius": radius * s, "material": "plastic",
                     "tessellation": 2},
                    {"type": "plane", "point": [0, -1 * s, 0], "normal": [0, 1, 0], "size": 6.0 * s,
                     "material": "floor"}],
    }
    return load_scene(d, dtype=dtype)


# Ray tracer at 1e4 and 1e-4: camera ray directions are built in camera space and rotated (never
# (position + offset) - position, which at 1e4 loses the offset's low bits: ulp(4.5e4) = 4e-3),
# and secondary-ray offsets and shadow-ray t_min are relative to the coordinates' magnitude with
# no absolute floor (an absolute 1e-4 is the size of the whole scene scaled by 1e-4). At 1e8 the
# shadow map's directions are kept as directions (``look_along``, a cube face located from its
# tap's direction, never ``light + direction``, which at 1e8 rounds a unit vector away); at
# 1e-10 nothing in the scene file's checks is absolute. In float32 the rasterizer's homogeneous
# determinants (products of three clip coordinates) overflow from scales of about 1e12
# (docs/stability.md).


# Float32 error budget of one pixel of this scene, derived: the colour is Ca Ia + I (Cd n.wi +
# Cs (v.wr)^f); n, wi, v and wr each carry about 16 float32 roundings (hit point, normalisations,
# reflection), and (v.wr)^f multiplies a relative error by f = 40: |dC| <= Cs f 16 eps + 16 eps,
# 0.6 * 40 * 16 + 16 = 400 eps (5e-5), for the images of the scene at any scale alike.
_PIXEL_BUDGET = 400 * EPS32


@case(params=[
    ("raytrace", 1e4), ("raytrace", 1e-4), ("raytrace", 1e8), ("raytrace", 1e-10),
    ("raster", 1e4), ("raster", 1e-4), ("raster", 1e8), ("raster", 1e-10),
])
def scaled_scene_matches_unscaled(method, s):
    img1 = np.asarray(render(_floor_scene(1.0, method=method)), np.float64)
    img = np.asarray(render(_floor_scene(s, method=method)), np.float64)
    require(np.all(np.isfinite(img)), "the image is finite")
    # Scaling every length by s leaves every direction, hence the image, unchanged (falloff
    # "none", shadow bias scaled with the scene). Floating point keeps relative precision at any
    # scale, so both images are within the pixel budget of the exact one: 2 budgets apart.
    check(f"{method}: scene scaled by {s:g} vs unscaled (max pixel difference)",
          np.max(np.abs(img - img1)), 2 * _PIXEL_BUDGET)
    # Gradient: d image / d light scales as 1/s, so s * grad(s) = grad(1). Each pixel's gradient
    # carries the same relative budget; the N^2 pixel errors of the summed gradient add like a
    # random walk, sqrt(N^2) = N of them: 2 budgets x N x max|grad(1)|.
    g1 = light_grad(_floor_scene(1.0, method=method))
    gs = light_grad(_floor_scene(s, method=method)) * s
    check(f"{method}: scene scaled by {s:g}, s * d/d light vs unscaled",
          np.max(np.abs(gs - g1)), 2 * _PIXEL_BUDGET * N * np.max(np.abs(g1)))


# ----------------------------------------------------------------------------------------------
# A light inside an object (shares the floor scene's compiled program)


@case(params=[("raytrace",), ("raster",)])
def light_inside_sphere(method):
    # The light at the sphere's centre: every surface point outside sees it through the sphere,
    # so with shadows the whole image is the ambient term Ca * Ia (or the background) -- the
    # sphere's outside faces away from the light too (n.wi < 0 for the outward, viewer-facing
    # normal). Reference: the same scene with the point light's colour set to 0 (analytic:
    # Phong with I = 0 is exactly the ambient term).
    scene = _floor_scene(1.0, method=method, light=(0.0, 0.0, 0.0))
    img = np.asarray(render(scene), np.float64)
    ref = np.asarray(render(scene.with_value("lights[0].color", jnp.zeros(3))), np.float64)
    # Exact in exact arithmetic (the light's whole term is multiplied by a visibility of 0 or a
    # clamped n.wi of 0); float32 rounding of Ca * Ia: a few eps.
    check(f"{method}: point light inside a sphere (all ambient)", np.max(np.abs(img - ref)), 8 * EPS32)
    g = light_grad(scene)
    require(np.all(np.isfinite(g)), "the gradient is finite")


# ----------------------------------------------------------------------------------------------
# A zero-length normal (degenerate triangles' normals are covered by the G-buffer cases)


@case
def sphere_normal_at_its_centre():
    # A sphere of radius 0 at the origin, seen by the seed camera (odd size: the centre pixel's
    # ray passes exactly through the origin): that ray "hits" at p = centre, where the normal
    # (p - c) / |p - c| is 0 / 0. safe_normalize gives n = 0, so the Phong sum is Ce + Ca Ia = 0.
    scene = load_scene("seed-sphere", overrides={"render": {"width": 9, "height": 9}})
    scene = scene.with_value("objects[0].radius", jnp.float32(0.0))
    img = np.asarray(render(scene))
    check("raytrace: sphere normal at the centre (radius 0), |value|", np.max(np.abs(img)), 0.0)
    require(finite_tree(scene_grad(scene)), "every gradient leaf is finite")


# Reverse mode *inside* one jit (jax.jit(jax.grad(...)), what an optimiser loop compiles). It gave
# NaN in the camera and sphere leaves of this scene while the eager evaluation of the same jaxpr
# was finite (XLA's algebraic simplifier, on the backward of safe_normalize's max-abs rescaling;
# finite with --xla_disable_hlo_passes=algsimp). safe_normalize now stops the gradient of its
# scale (x / |x| does not depend on it, so this is exact).
def gradient_inside_jit_is_finite_raytrace():
    scene = _floor_scene(1.0, method="raytrace", shadows=False)
    key = jax.random.key(0)
    g = eqx.filter_jit(eqx.filter_grad(lambda sc: render_fn("raytrace")(sc, key).sum()))(scene)
    bad = [jax.tree_util.keystr(p) for p, x in
           jax.tree_util.tree_flatten_with_path(eqx.filter(g, eqx.is_inexact_array))[0]
           if not np.all(np.isfinite(np.asarray(x)))]
    check("raytrace: jit(grad(render)) leaves with non-finite gradients", len(bad), 0, note=", ".join(bad))

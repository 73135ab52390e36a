"""Albedo 0.999 with a bounded and an unbounded path length: L = Le / (1 - rho) (path tracer)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..render import render
from ..scene import load_scene
from ._common import EPS32, scene_grad
from ._suite import case, check, require


def _furnace_room(max_depth, spp, *, rho=0.999, n=8):
    """The camera inside a closed sphere of albedo rho emitting Le = 1 - rho, black outside.
    With cosine sampling every path vertex adds Le and carries rho on (f cos / pdf = rho
    exactly), so a path of k vertices is worth Le (1 - rho^k) / (1 - rho); with no limit L = 1."""
    return load_scene({
        "render": {"method": "pathtrace", "width": n, "height": n, "spp": spp, "max_depth": max_depth,
                   "estimator": "cosine"},
        "camera": {"position": [0, 0, 0], "target": [0, 0, -1], "up": [0, 1, 0], "fov_y": 60.0},
        "materials": {"wall": {"diffuse": [rho] * 3, "emission": [1 - rho] * 3}},
        "objects": [{"type": "sphere", "center": [0, 0, 0], "radius": 1.0, "material": "wall"}],
    })


# The closed sphere used to leak paths: the normal (p - c) / r had length |p - c| / r, not 1, and
# the next direction inherited it; the unit-direction intersection then drifted off the sphere
# over hundreds of bounces (192 of 4096 paths lost at depth 400). It is now (p - c) / |p - c|.


@case
def albedo_0999_bounded_depth_exact_value_and_gradient():
    # Every path of max_depth = K segments is worth exactly Le (1 - rho^K) / (1 - rho) whatever
    # its directions: no noise at all. K = 400.
    k, rho = 400, 0.999
    scene = _furnace_room(k, 4, n=4)
    img = np.asarray(render(scene), np.float64)
    want = 1 - rho**k  # Le = 1 - rho
    # A sum of K float32 terms of relative rounding eps each, and the product rho^K: 2 K eps.
    check("pathtrace: albedo 0.999, max_depth 400, value vs analytic", np.max(np.abs(img - want)),
          2 * k * EPS32 * want)
    # d/d rho of Le sum_{j<K} rho^j, Le fixed: Le (1 - K rho^(K-1) + (K-1) rho^K) / (1 - rho)^2,
    # for the sum over all pixels and channels of the image: times 4 x 4 pixels, per channel.
    g = np.asarray(scene_grad(scene).materials["wall"].diffuse, np.float64)
    dwant = 16 * (1 - rho) * (1 - k * rho ** (k - 1) + (k - 1) * rho**k) / (1 - rho) ** 2
    check("pathtrace: albedo 0.999, max_depth 400, d/d albedo vs analytic (relative)",
          float(np.max(np.abs(g - dwant)) / dwant), 4 * k * EPS32)


@case
def albedo_0999_unbounded_depth_statistical():
    # Russian roulette keeps the estimator unbiased; the mean over pixels and samples must be
    # within 4 standard errors (estimated from the pixels' spread) of L = 1.
    scene = _furnace_room(-1, 16)
    img = np.asarray(render(scene), np.float64)[..., 0]
    require(np.all(np.isfinite(img)), "the image is finite")
    se = img.std(ddof=1) / np.sqrt(img.size)
    check("pathtrace: albedo 0.999, unbounded depth, |mean - 1| in standard errors",
          abs(img.mean() - 1.0) / se, 4.0, note=f"(mean {img.mean():.4f}, se {se:.3g})")
    # Emission enters linearly: dL/dLe = L / Le for the same random numbers (forward mode: the
    # while loop is not reverse-differentiable). Float32 sums of ~1000 terms: 1e3 eps relative.
    le = scene.get("materials.wall.emission")
    _, tangent = jax.jvp(lambda e: render(scene.with_value("materials.wall.emission", e)),
                         (le,), (jnp.ones(3, le.dtype),))
    t = np.asarray(tangent, np.float64)[..., 0]
    check("pathtrace: albedo 0.999, unbounded depth, dL/dLe vs L/Le (relative)",
          np.max(np.abs(t - img / 0.001)) / np.max(img / 0.001), 1e3 * EPS32)

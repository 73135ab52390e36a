"""Exercise 09: shadow maps (exam answers 4).

1. Render the scene from the light and keep its depth buffer: the shadow map.
2. Render from the camera; for each visible point, find its position in the light's view:
   texture coordinates (u, v) in [0, 1)^2 and its depth from the light.
3. The point is in shadow when its depth is greater than the depth stored in the map (something
   nearer to the light is in the way).

The map is an S x S array; (u, v) falls in texel row floor(v S), column floor(u S) (v = 0 is row
0). Comparing a surface with its own stored depth suffers from "shadow acne" (z-fighting): with a
depth bias b the point counts as lit when depth <= stored + b. Percentage-closer filtering (PCF)
averages the 0/1 test results over the k x k texels around the point's texel (clamped at the
map's border), which softens the blocky edges that come from the map's resolution (aliasing).
"""

import functools

import jax
import jax.numpy as jnp

STEP_CHOICES = {
    "A": "render the scene from the camera",
    "B": "for each pixel, compare its light-space depth with the stored depth: greater means shadow",
    "C": "render the scene from the light source's position",
    "D": "transform each visible pixel's position into the light's coordinates",
    "E": "save the depth buffer of that render (the shadow map)",
}

ADVANTAGE_STATEMENTS = {
    "A": "works for any geometry that can be rasterized",
    "B": "needs no silhouette edges",
    "C": "generates no additional geometry",
    "D": "needs no special case when the camera itself is inside a shadow",
    "E": "has no depth-bias problems (no acne)",
    "F": "has no aliasing: shadow edges are exact at every pixel",
    "G": "handles omnidirectional point lights easily",
    "H": "costs one extra render per light and does not add fill-rate cost",
}

FIX_CHOICES = {
    "A": "add a depth bias to the comparison",
    "B": "percentage-closer filtering (average the test over neighbouring texels)",
    "C": "lower the shadow map's resolution",
    "D": "move the light closer to the scene",
}


def _texel(size, uv):
    col = jnp.floor(uv[..., 0] * size).astype(jnp.int32)
    row = jnp.floor(uv[..., 1] * size).astype(jnp.int32)
    return row, col


def depth_map(uv, depth, *, size):
    """Build a (size, size) shadow map from points seen by the light.

    Args:
      uv: (N, 2) texture coordinates; points outside [0, 1)^2 are ignored.
      depth: (N,) depth of each point from the light.
    Returns:
      (size, size) array: the smallest depth landing in each texel, +inf for empty texels.
    """
    uv, depth = jnp.asarray(uv), jnp.asarray(depth)
    row, col = _texel(size, uv)
    ok = (row >= 0) & (row < size) & (col >= 0) & (col < size)
    row = jnp.where(ok, row, size)  # out of range: dropped by the scatter below
    col = jnp.where(ok, col, size)
    m = jnp.full((size, size), jnp.inf, depth.dtype)
    return m.at[row, col].min(depth, mode="drop")


def shadow_test(shadow_map, uv, depth, *, bias):
    """1.0 if the point with texture coordinates ``uv`` (2,) and light depth ``depth`` is lit,
    0.0 if it is in shadow: lit when depth <= stored + bias. Points outside the map are lit."""
    m = jnp.asarray(shadow_map)
    size = m.shape[0]
    row, col = _texel(size, jnp.asarray(uv))
    inside = (row >= 0) & (row < size) & (col >= 0) & (col < size)
    stored = m[jnp.clip(row, 0, size - 1), jnp.clip(col, 0, size - 1)]
    lit = depth <= stored + bias
    return jnp.where(inside & ~lit, 0.0, 1.0)


@functools.partial(jax.jit, static_argnames=("kernel",))
def pcf(shadow_map, uv, depth, *, bias, kernel):
    """Percentage-closer filtering: the mean of the biased depth test over the ``kernel`` x
    ``kernel`` texels centred on the point's texel (``kernel`` odd; neighbours outside the map
    are clamped to its edge). Returns the lit fraction in [0, 1]. Points outside the map are lit."""
    m = jnp.asarray(shadow_map)
    size = m.shape[0]
    row, col = _texel(size, jnp.asarray(uv))
    inside = (row >= 0) & (row < size) & (col >= 0) & (col < size)
    r = kernel // 2
    offs = jnp.arange(-r, r + 1)
    rows = jnp.clip(row + offs, 0, size - 1)
    cols = jnp.clip(col + offs, 0, size - 1)
    stored = m[rows[:, None], cols[None, :]]
    lit = jnp.mean((depth <= stored + bias).astype(m.dtype))
    return jnp.where(inside, lit, 1.0)


def shadow_mapping_steps(steps=None):
    """The steps among ``steps`` (dict {letter: step}; default ``STEP_CHOICES``, the course's
    question) in the order the basic algorithm runs them, as a string of letters (e.g. "ABCDE")."""
    steps = STEP_CHOICES if steps is None else steps
    order = ("render the scene from the light", "save the depth buffer", "render the scene from the camera",
             "transform each visible pixel", "for each pixel, compare")
    return "".join(next(k for k, text in steps.items() if text.startswith(o)) for o in order)


def shadow_advantages(statements=None):
    """For each statement among ``statements`` (dict {letter: statement}; default
    ``ADVANTAGE_STATEMENTS``, the course's question): "map" if it is an advantage of shadow maps
    over shadow volumes, "volume" if of shadow volumes over maps. Returns a dict."""
    statements = ADVANTAGE_STATEMENTS if statements is None else statements
    volume = ("has no depth-bias problems", "has no aliasing", "handles omnidirectional point lights")
    return {k: "volume" if text.startswith(volume) else "map" for k, text in statements.items()}


def shadow_fixes(choices=None):
    """Which fix among ``choices`` (dict {letter: fix}; default ``FIX_CHOICES``, the course's
    question) addresses each problem: dict {"acne": letter, "aliasing": letter} (acne =
    z-fighting of a surface with its own stored depth)."""
    choices = FIX_CHOICES if choices is None else choices
    return {"acne": next(k for k, text in choices.items() if "depth bias" in text),
            "aliasing": next(k for k, text in choices.items() if "percentage-closer" in text)}

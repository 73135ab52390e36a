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

Graded tests (10.5 points; run ``jaxgfx grade`` to check your work):

- ``depth_map``: depth_map.values (2), depth_map.jit (0.5)
- ``shadow_test``: shadow_test.values (1.5), shadow_test.self_shadow (1.5)
- ``pcf``: pcf.values (1.5), pcf.edges (0.5)
- ``shadow_mapping_steps``: shadow_mapping_steps.quiz (1)
- ``shadow_advantages``: shadow_advantages.quiz (1.5)
- ``shadow_fixes``: shadow_fixes.quiz (0.5)
"""

import functools  # noqa: F401 (for your solution)

import jax  # noqa: F401 (for your solution)
import jax.numpy as jnp  # noqa: F401 (for your solution)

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


def depth_map(uv, depth, *, size):
    """Build a (size, size) shadow map from points seen by the light.

    Args:
      uv: (N, 2) texture coordinates; points outside [0, 1)^2 are ignored.
      depth: (N,) depth of each point from the light.
    Returns:
      (size, size) array: the smallest depth landing in each texel, +inf for empty texels.
    """
    raise NotImplementedError('depth_map: not implemented yet (see the docstring above)')


def shadow_test(shadow_map, uv, depth, *, bias):
    """1.0 if the point with texture coordinates ``uv`` (2,) and light depth ``depth`` is lit,
    0.0 if it is in shadow: lit when depth <= stored + bias. Points outside the map are lit."""
    raise NotImplementedError('shadow_test: not implemented yet (see the docstring above)')


def pcf(shadow_map, uv, depth, *, bias, kernel):
    """Percentage-closer filtering: the mean of the biased depth test over the ``kernel`` x
    ``kernel`` texels centred on the point's texel (``kernel`` odd; neighbours outside the map
    are clamped to its edge). Returns the lit fraction in [0, 1]. Points outside the map are lit."""
    raise NotImplementedError('pcf: not implemented yet (see the docstring above)')


def shadow_mapping_steps(steps=None):
    """The steps among ``steps`` (dict {letter: step}; default ``STEP_CHOICES``, the course's
    question) in the order the basic algorithm runs them, as a string of letters (e.g. "ABCDE")."""
    raise NotImplementedError('shadow_mapping_steps: not implemented yet (see the docstring above)')


def shadow_advantages(statements=None):
    """For each statement among ``statements`` (dict {letter: statement}; default
    ``ADVANTAGE_STATEMENTS``, the course's question): "map" if it is an advantage of shadow maps
    over shadow volumes, "volume" if of shadow volumes over maps. Returns a dict."""
    raise NotImplementedError('shadow_advantages: not implemented yet (see the docstring above)')


def shadow_fixes(choices=None):
    """Which fix among ``choices`` (dict {letter: fix}; default ``FIX_CHOICES``, the course's
    question) addresses each problem: dict {"acne": letter, "aliasing": letter} (acne =
    z-fighting of a surface with its own stored depth)."""
    raise NotImplementedError('shadow_fixes: not implemented yet (see the docstring above)')

"""Exercise 04: rasterizing triangles (lecture notes 2.1 and Algorithm 1, the z-buffer).

Everything here is in NDC: x to the right, y UP, both in [-1, 1]. The edge function of the
directed edge a -> b at point p is the 2D cross product

    E(a, b, p) = (b_x - a_x) (p_y - a_y) - (b_y - a_y) (p_x - a_x),

positive when p lies to the left of a -> b. For a counter-clockwise triangle (v0, v1, v2) the
interior is where all three E(v0, v1, p), E(v1, v2, p), E(v2, v0, p) are positive, and
E(v0, v1, v2) is twice its signed area. Barycentric coordinates are ratios of these areas:
l0 = E(v1, v2, p) / E(v0, v1, v2), l1 = E(v2, v0, p) / E(v0, v1, v2), l2 = E(v0, v1, p) / E(v0, v1, v2).

A pixel is covered when its centre is inside (lecture notes 2.1). A centre exactly on an edge
(E = 0) belongs to the triangle only if that edge is a TOP edge (horizontal, y_a = y_b, with the
interior below: b_x < a_x for a counter-clockwise triangle) or a LEFT edge (going down:
b_y < a_y for a counter-clockwise triangle). Two triangles that share an edge walk it in opposite
directions, so exactly one of them owns the centres on it: no gaps, no double coverage. Triangles
given clockwise are treated as their counter-clockwise reorder; zero-area triangles cover nothing.

Pixel (i, j) of an H x W image has its centre at x = 2 (j + 0.5) / W - 1, y = 1 - 2 (i + 0.5) / H.

Graded tests (10 points; run ``jaxgfx grade`` to check your work):

- ``edge_function``: edge_function.values (1)
- ``barycentric``: barycentric.values (1.5), barycentric.degenerate (1)
- ``covers``: covers.values (1), covers.top_left (1.5)
- ``rasterize``: rasterize.image (2), rasterize.depth (1), rasterize.ties (0.5), rasterize.jit (0.5)
"""

import jax  # noqa: F401 (for your solution)
import jax.numpy as jnp  # noqa: F401 (for your solution)


def edge_function(a, b, p):
    """E(a, b, p) for 2D points (each shape (2,)); a scalar."""
    raise NotImplementedError('edge_function: not implemented yet (see the docstring above)')


def barycentric(tri, p):
    """Barycentric coordinates (l0, l1, l2) of the 2D point ``p`` in triangle ``tri`` (3, 2).

    They sum to 1 and reproduce p = l0 v0 + l1 v1 + l2 v2 (also outside the triangle, where
    some are negative). A degenerate (zero-area) triangle returns (0, 0, 0), never NaN.
    """
    raise NotImplementedError('barycentric: not implemented yet (see the docstring above)')


def covers(tri, p):
    """Whether triangle ``tri`` (3, 2) covers the point ``p`` (2,), with the top-left rule."""
    raise NotImplementedError('covers: not implemented yet (see the docstring above)')


def rasterize(tris, colors, *, height, width):
    """Z-buffer rasterization of flat-coloured triangles (no clipping, no shading).

    Args:
      tris: (T, 3, 3) vertex positions in NDC (x, y, z); smaller z is nearer (near plane -1).
      colors: (T, 3) one colour per triangle.
      height, width: image size (Python ints).

    Returns:
      (image, depth): image (H, W, 3) with 0 where nothing is drawn; depth (H, W) with the
      NDC z of the nearest fragment, +inf where nothing is drawn. NDC z is affine in screen
      space, so it is interpolated with the screen-space barycentrics, written as
      z = z0 + l1 (z1 - z0) + l2 (z2 - z0) (exact for a flat triangle, so that two triangles at
      the same depth really tie). The z-buffer starts at +inf and a fragment replaces the stored
      one only if it is strictly nearer, so on ties the triangle with the lower index stays.
    """
    raise NotImplementedError('rasterize: not implemented yet (see the docstring above)')

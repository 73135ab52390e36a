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
"""

import jax
import jax.numpy as jnp


def edge_function(a, b, p):
    """E(a, b, p) for 2D points (each shape (2,)); a scalar."""
    a, b, p = (jnp.asarray(v) for v in (a, b, p))
    return (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])


def barycentric(tri, p):
    """Barycentric coordinates (l0, l1, l2) of the 2D point ``p`` in triangle ``tri`` (3, 2).

    They sum to 1 and reproduce p = l0 v0 + l1 v1 + l2 v2 (also outside the triangle, where
    some are negative). A degenerate (zero-area) triangle returns (0, 0, 0), never NaN.
    """
    tri = jnp.asarray(tri)
    v0, v1, v2 = tri[0], tri[1], tri[2]
    area = edge_function(v0, v1, v2)
    ok = area != 0
    safe = jnp.where(ok, area, 1.0)  # double where: no 0/0 even in the untaken branch
    lam = jnp.stack([edge_function(v1, v2, p), edge_function(v2, v0, p), edge_function(v0, v1, p)]) / safe
    return jnp.where(ok, lam, 0.0)


def _top_left(a, b):
    return ((a[1] == b[1]) & (b[0] < a[0])) | (b[1] < a[1])


def covers(tri, p):
    """Whether triangle ``tri`` (3, 2) covers the point ``p`` (2,), with the top-left rule."""
    tri = jnp.asarray(tri)
    area = edge_function(tri[0], tri[1], tri[2])
    ccw = jnp.where(area < 0, tri[jnp.array([0, 2, 1])], tri)
    inside = area != 0
    for k in range(3):
        a, b = ccw[k], ccw[(k + 1) % 3]
        e = edge_function(a, b, p)
        inside = inside & ((e > 0) | ((e == 0) & _top_left(a, b)))
    return inside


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
    tris = jnp.asarray(tris)
    colors = jnp.asarray(colors)
    x = 2 * (jnp.arange(width) + 0.5) / width - 1
    y = 1 - 2 * (jnp.arange(height) + 0.5) / height
    px = jnp.broadcast_to(x[None, :], (height, width)).astype(tris.dtype)
    py = jnp.broadcast_to(y[:, None], (height, width)).astype(tris.dtype)
    pts = jnp.stack([px, py], axis=-1).reshape(-1, 2)
    depth = jnp.full((height * width,), jnp.inf, tris.dtype)
    image = jnp.zeros((height * width, 3), colors.dtype)
    for t in range(tris.shape[0]):
        tri2 = tris[t, :, :2]
        inside = _covers_many(tri2, pts)
        lam = _bary_many(tri2, pts)
        zs = tris[t, :, 2]
        z = zs[0] + lam[:, 1] * (zs[1] - zs[0]) + lam[:, 2] * (zs[2] - zs[0])
        win = inside & (z < depth)
        depth = jnp.where(win, z, depth)
        image = jnp.where(win[:, None], colors[t], image)
    return image.reshape(height, width, 3), depth.reshape(height, width)


@jax.jit
def _covers_many(tri, pts):
    # One compiled kernel for all pixels of one triangle (vmap over the pixel centres).
    return jax.vmap(covers, in_axes=(None, 0))(tri, pts)


@jax.jit
def _bary_many(tri, pts):
    return jax.vmap(barycentric, in_axes=(None, 0))(tri, pts)

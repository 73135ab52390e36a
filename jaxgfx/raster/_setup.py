"""Triangle setup and the coverage test: edge functions, the top-left rule, the depth plane.

Screen ("pixel") coordinates put pixel ``(i, j)``'s centre at ``(X, Y) = (j + 0.5, i + 0.5)``:
``X = (x/w + 1) W / 2`` and ``Y = (1 - y/w) H / 2``, so Y grows downwards with the row index and
the NDC convention of SCENES.md holds. A sample ``p`` is inside a triangle when it is on the inner
side of its three edges (edge functions, Pineda 1988; lecture notes 2.1 tests the pixel centre).

**Top-left rule** (Direct3D 10 and OpenGL rasterization rules): a sample exactly on an edge
belongs to the triangle only if the edge is a *left* edge (the interior is to its right, +X) or a
*top* edge (horizontal with the interior below it, +Y). That is the same as testing the point
``p + (e, e^2)`` for an infinitesimal ``e``, so every sample of a mesh without overlaps lies in
exactly one triangle, vertices included. Two details make it hold in floating point too:

- the edge function of an edge is computed from its endpoints in a canonical (lexicographic)
  order and then negated as needed, so the two triangles sharing an edge get exactly opposite
  values, never values that differ by rounding;
- the depth ``z/w`` is affine in screen space; it is evaluated as
  ``Z0 + dZ/dX (X - X0) + dZ/dY (Y - Y0)``, so triangles of constant depth give exactly that depth
  and exact ties can be broken by index.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

__all__ = ["screen_coordinates", "triangle_setup", "covers", "bounding_boxes", "SETUP_SIZE"]

# Layout of one triangle's setup row (float): 3 edges x (uX, uY, dX, dY, sign, top_left),
# then the depth plane (X0, Y0, Z0, dZ/dX, dZ/dY).
_EDGE = 6
SETUP_SIZE = 3 * _EDGE + 5


def screen_coordinates(
    clip: Float[Array, "... 4"], *, height: int, width: int
) -> Float[Array, "... 3"]:
    """``(X, Y, Z)``: pixel coordinates (pixel centres at half-integers) and NDC depth z/w."""
    w = clip[..., 3]
    x = clip[..., 0] / w
    y = clip[..., 1] / w
    return jnp.stack([(x + 1) * (width / 2), (1 - y) * (height / 2), clip[..., 2] / w], axis=-1)


def _cross(dx, dy, qx, qy):
    return dx * qy - dy * qx


def triangle_setup(
    scr: Float[Array, "N 3 3"], valid: Bool[Array, " N"], *, cull_backfaces: bool = False
) -> tuple[Float[Array, "N SETUP"], Bool[Array, " N"]]:
    """Setup rows of triangles from their screen coordinates, and whether each is drawn.

    Not drawn: invalid slots, zero area, and with ``cull_backfaces`` triangles that are not
    counter-clockwise in NDC (y up), OpenGL's default front face.
    """
    X, Y, Z = scr[..., 0], scr[..., 1], scr[..., 2]  # (N, 3) each
    # Edge e runs from corner e to corner e + 1; all three edges at once along the last axis.
    ax, ay = X, Y
    bx, by = jnp.roll(X, -1, axis=-1), jnp.roll(Y, -1, axis=-1)
    a_first = (ax < bx) | ((ax == bx) & (ay < by))
    ux, uy = jnp.where(a_first, ax, bx), jnp.where(a_first, ay, by)
    dx, dy = jnp.where(a_first, bx - ax, ax - bx), jnp.where(a_first, by - ay, ay - by)
    s = jnp.where(a_first, 1.0, -1.0).astype(scr.dtype)
    # Twice the signed area in pixel space (Y down), from edge 0's canonical function at corner 2.
    area2 = s[..., 0] * _cross(dx[..., 0], dy[..., 0], X[..., 2] - ux[..., 0], Y[..., 2] - uy[..., 0])
    orient = jnp.where(area2 > 0, 1.0, -1.0).astype(scr.dtype)
    sign = s * orient[..., None]  # now sign * cross(d, p - u) > 0 strictly inside
    # Inward normal sign * (-dy, dx); top-left <=> it points to +X, or to +Y on a horizontal edge.
    top_left = ((sign * -dy > 0) | ((dy == 0) & (sign * dx > 0))).astype(scr.dtype)
    edges = jnp.stack([ux, uy, dx, dy, sign, top_left], axis=-1)  # (N, 3, 6)
    # Depth plane Z(p) = Z0 + gX (X - X0) + gY (Y - Y0) through the three corners (Cramer's rule).
    ex1, ey1, ez1 = X[..., 1] - X[..., 0], Y[..., 1] - Y[..., 0], Z[..., 1] - Z[..., 0]
    ex2, ey2, ez2 = X[..., 2] - X[..., 0], Y[..., 2] - Y[..., 0], Z[..., 2] - Z[..., 0]
    det = ex1 * ey2 - ex2 * ey1
    safe = jnp.where(det == 0, 1.0, det)
    gx = (ez1 * ey2 - ez2 * ey1) / safe
    gy = (ez2 * ex1 - ez1 * ex2) / safe
    plane = jnp.stack([X[..., 0], Y[..., 0], Z[..., 0], gx, gy], axis=-1)
    setup = jnp.concatenate([edges.reshape(edges.shape[:-2] + (3 * _EDGE,)), plane], axis=-1)
    drawn = valid & (area2 != 0) & (det != 0) & jnp.all(jnp.isfinite(scr), axis=(-2, -1))
    if cull_backfaces:
        drawn = drawn & (area2 < 0)  # CCW with y up is clockwise with Y down
    return setup, drawn


def covers(
    setup: Float[Array, "*B SETUP"], px: Float[Array, "*B"], py: Float[Array, "*B"]
) -> tuple[Bool[Array, "*B"], Float[Array, "*B"]]:
    """``(inside, depth)`` of samples ``(px, py)`` (pixel coordinates) for setup rows (broadcast)."""
    inside = None
    for e in range(3):
        ux, uy, dx, dy, sign, tl = (setup[..., _EDGE * e + k] for k in range(_EDGE))
        ef = sign * _cross(dx, dy, px - ux, py - uy)
        ok = (ef > 0) | ((ef == 0) & (tl > 0))
        inside = ok if inside is None else inside & ok
    x0, y0, z0, gx, gy = (setup[..., 3 * _EDGE + k] for k in range(5))
    depth = z0 + gx * (px - x0) + gy * (py - y0)
    return inside, depth


def bounding_boxes(
    scr: Float[Array, "N 3 3"], drawn: Bool[Array, " N"], *, height: int, width: int,
    margin_x: float | Array = 0.0, margin_y: float | Array = 0.0, jitter: bool = False,
) -> Int[Array, "N 4"]:
    """``(i0, j0, rows, cols)`` of the pixels whose sample can fall in each triangle's box.

    The box is grown by ``margin_x, margin_y`` pixels (the soft rasterizer's cut-off distance).
    Samples sit at pixel centres, or anywhere in the pixel's square with ``jitter``. Rows or
    cols are 0 for triangles that are not drawn or touch no sample.
    """
    lo_off, hi_off = (-0.5, 0.5) if jitter else (0.0, 0.0)
    # Clamp before converting to int: clipped triangles can reach far outside the screen.
    def span(lo, hi, n, m):
        lo = jnp.clip(lo - m - 0.5 - hi_off, -1.0, n + 1.0)
        hi = jnp.clip(hi + m - 0.5 - lo_off, -1.0, n + 1.0)
        first = jnp.maximum(jnp.ceil(lo).astype(jnp.int32), 0)
        last = jnp.minimum(jnp.floor(hi).astype(jnp.int32), n - 1)
        return first, jnp.maximum(last - first + 1, 0)

    j0, cols = span(scr[:, :, 0].min(1), scr[:, :, 0].max(1), width, margin_x)
    i0, rows = span(scr[:, :, 1].min(1), scr[:, :, 1].max(1), height, margin_y)
    rows = jnp.where(drawn, rows, 0)
    cols = jnp.where(drawn, cols, 0)
    return jnp.stack([i0, j0, rows, cols], axis=-1)

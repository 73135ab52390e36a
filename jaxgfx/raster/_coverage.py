"""The coverage test: edge functions with the top-left rule, and the depth plane.

Screen ("pixel") coordinates put pixel ``(i, j)``'s centre at ``(X, Y) = (j + 0.5, i + 0.5)``:
``X = (x/w + 1) W / 2`` and ``Y = (1 - y/w) H / 2``, so Y grows downwards with the row index and
the NDC convention of SCENES.md holds. A sample ``p`` is covered when it is on the inner side of
every edge of the near-clipped polygon (edge functions, Pineda 1988; lecture notes 2.1 tests the
pixel centre).

**Top-left rule** (Direct3D 10 / OpenGL rasterization rules): a sample exactly on an edge belongs
to the triangle only if the edge is a *left* edge (the interior lies to its right, +X) or a
*top* edge (horizontal, interior below it, +Y). That is the same as testing ``p + (e, e^2)`` for
an infinitesimal ``e``, so every sample of a mesh without overlaps lies in exactly one triangle,
shared vertices included. Two details make it hold in floating point:

- an edge function is computed from the edge's endpoints in a canonical (lexicographic) order
  and then negated as needed, so two triangles sharing an edge get exactly opposite values;
- the z-buffer compares clip-space ``z`` at the sample (:func:`depth_key`), the perspective-
  correct interpolation of the corners' ``z_c``, written relative to corner 0 so that a triangle
  of constant depth gives exactly that depth and exact ties can go to the lower index. (NDC
  ``z/w`` orders fragments the same way but has no float32 precision left far from the near
  plane; :func:`coverage_depth` still gives it, from the depth plane ``Z0 + dZ/dX (X - X0) +
  dZ/dY (Y - Y0)``, affine in screen space.)

Everything is recomputed per (triangle, pixel) pair from the triangle's clip coordinates: on a
CPU that is cheaper than materialising a setup table per triangle, and it keeps the whole test
in one fused loop.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from ._clip import NearPolygon, near_polygon

__all__ = ["coverage_depth", "coverage_key", "depth_key", "bounding_boxes", "edge_setup", "polygon_drawn"]


def _cross(dx, dy, qx, qy):
    return dx * qy - dy * qx


def edge_setup(poly: NearPolygon):
    """Canonical edges ``(ux, uy, dx, dy, sign, top_left, valid)`` and twice the signed area.

    ``sign * cross((dx, dy), p - (ux, uy)) > 0`` strictly inside the edge.
    """
    x0, y0 = poly.plane[0][0], poly.plane[0][1]
    raw, area2 = [], 0.0
    for ax, ay, bx, by, valid in poly.edges:
        a_first = (ax < bx) | ((ax == bx) & (ay < by))
        ux, uy = jnp.where(a_first, ax, bx), jnp.where(a_first, ay, by)
        dx, dy = jnp.where(a_first, bx - ax, ax - bx), jnp.where(a_first, by - ay, ay - by)
        s = jnp.where(a_first, 1.0, -1.0)
        raw.append((ux, uy, dx, dy, s, valid))
        # Shoelace relative to a polygon vertex (keeps precision for small, distant triangles).
        area2 = area2 + jnp.where(valid, _cross(ax - x0, ay - y0, bx - x0, by - y0), 0.0)
    orient = jnp.where(area2 > 0, 1.0, -1.0)
    edges = []
    for ux, uy, dx, dy, s, valid in raw:
        sign = s * orient
        # Inward normal sign * (-dy, dx); top-left <=> it points to +X, or to +Y when horizontal.
        top_left = (sign * -dy > 0) | ((dy == 0) & (sign * dx > 0))
        edges.append((ux, uy, dx, dy, sign, top_left, valid))
    return edges, area2


def _depth_plane(poly: NearPolygon):
    (x0, y0, z0), (x1, y1, z1), (x2, y2, z2) = poly.plane
    ex1, ey1, ez1 = x1 - x0, y1 - y0, z1 - z0
    ex2, ey2, ez2 = x2 - x0, y2 - y0, z2 - z0
    det = ex1 * ey2 - ex2 * ey1
    safe = jnp.where(det == 0, 1.0, det)
    return x0, y0, z0, (ez1 * ey2 - ez2 * ey1) / safe, (ez2 * ex1 - ez1 * ex2) / safe, det


def polygon_drawn(poly: NearPolygon, area2: Array, det: Array, *, cull_backfaces: bool) -> Array:
    """Whether a clipped triangle is drawn: something in front, non-zero area, facing rules."""
    drawn = (poly.count > 0) & (area2 != 0) & (det != 0)
    if cull_backfaces:
        drawn = drawn & (area2 < 0)  # CCW in NDC (y up) is clockwise in pixel space (Y down)
    return drawn


def coverage_depth(
    tri: Float[Array, "*B 3 4"], px: Float[Array, "*B"], py: Float[Array, "*B"], *,
    height: int, width: int, cull_backfaces: bool = False,
) -> Float[Array, "*B"]:
    """NDC depth of the sample ``(px, py)`` on the clipped triangle, ``+inf`` if not covered.

    A covered sample is inside by the top-left rule and not beyond the far plane (z/w <= 1).
    Elementwise over leading dimensions (one call per block of (triangle, pixel) pairs).
    """
    poly = near_polygon(tri, height=height, width=width)
    edges, area2 = edge_setup(poly)
    x0, y0, z0, gx, gy, det = _depth_plane(poly)
    inside = polygon_drawn(poly, area2, det, cull_backfaces=cull_backfaces)
    for ux, uy, dx, dy, sign, top_left, valid in edges:
        ef = sign * _cross(dx, dy, px - ux, py - uy)
        inside = inside & ((ef > 0) | ((ef == 0) & top_left) | ~valid)
    depth = z0 + gx * (px - x0) + gy * (py - y0)
    # Far plane: GPUs clip z/w > 1 away; the near plane was clipped geometrically.
    return jnp.where(inside & (depth <= 1), depth, jnp.inf)


def depth_key(
    tri: Float[Array, "*B 3 4"], px: Float[Array, "*B"], py: Float[Array, "*B"], *,
    height: int, width: int,
) -> tuple[Float[Array, "*B"], Float[Array, "*B"]]:
    """``(z_c, w_c)``: clip-space ``z`` and ``w`` of the triangle's point seen at pixel ``(px, py)``.

    The z-buffer compares ``z_c`` instead of NDC ``z_c / w_c``. For the kit's projections both
    grow with the distance along a pixel's ray (perspective: ``z_c = a w - b`` with ``a, b > 0``
    and NDC ``a - b / w``; orthographic: ``w = 1``), so the nearest fragment is the same, but
    ``z_c`` is affine in view depth and keeps float32's relative precision at every distance,
    whereas NDC z crowds every depth beyond a few ``near`` against 1: at near/far = 1e-4/1e6,
    depths 100 and 100.5 have NDC z ``1 - 2e-6`` and ``1 - 1.99e-6``, 1e-8 apart, under half an
    ulp of 1 (6e-8), while their ``z_c`` differ by 0.5.

    The point's clip coordinates are the perspective-correct interpolation of the corners',
    with Olano and Greer's (1997) homogeneous barycentrics (as :func:`perspective_barycentrics`,
    no divide by w, valid for triangles cut by the near plane). It is written as
    ``z_0 + sum_k b_k (z_k - z_0)`` so that a triangle of constant ``z_c`` gives exactly that
    value: coplanar overlaps at one depth tie exactly and go to the lower index.
    """
    x = px * (2.0 / width) - 1.0
    y = 1.0 - py * (2.0 / height)
    a = [tri[..., k, 0] - x * tri[..., k, 3] for k in range(3)]
    b = [tri[..., k, 1] - y * tri[..., k, 3] for k in range(3)]
    lam = [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    s = lam[0] + lam[1] + lam[2]
    inv = 1.0 / jnp.where(s == 0, 1.0, s)  # degenerate: not drawn (polygon_drawn); finite

    def at(c):
        v0 = tri[..., 0, c]
        return v0 + (lam[1] * (tri[..., 1, c] - v0) + lam[2] * (tri[..., 2, c] - v0)) * inv

    return at(2), at(3)


def coverage_key(
    tri: Float[Array, "*B 3 4"], px: Float[Array, "*B"], py: Float[Array, "*B"], *,
    height: int, width: int, cull_backfaces: bool = False,
) -> Float[Array, "*B"]:
    """The z-buffer key :func:`depth_key` ``z_c`` of a covered sample, ``+inf`` if not covered.

    Covered: as :func:`coverage_depth` (inside by the top-left rule, NDC z <= 1), so the set of
    covered samples is the same whichever depth is compared. Elementwise over leading dims.
    (Written on top of :func:`coverage_depth`, whose NDC value is then only the far-plane test:
    XLA fuses that form into a faster per-pair loop than the coverage test alone.)
    """
    ndc = coverage_depth(tri, px, py, height=height, width=width, cull_backfaces=cull_backfaces)
    zc, _ = depth_key(tri, px, py, height=height, width=width)
    return jnp.where(ndc < jnp.inf, zc, jnp.inf)


def bounding_boxes(
    tri: Float[Array, "N 3 4"], *, height: int, width: int, cull_backfaces: bool = False,
    margin_x: float | Array = 0.0, margin_y: float | Array = 0.0, jitter: bool = False,
) -> Int[Array, "N 4"]:
    """``(i0, j0, rows, cols)`` of the pixels whose sample can fall in each clipped triangle.

    The box is grown by ``margin_x, margin_y`` pixels (the soft rasterizer's cut-off distance).
    Samples sit at pixel centres, or anywhere in the pixel's square with ``jitter``. Rows and
    cols are 0 for triangles that are culled, not drawn, or touch no sample.
    """
    poly = near_polygon(tri, height=height, width=width)
    _, area2 = edge_setup(poly)
    det = _depth_plane(poly)[-1]
    drawn = polygon_drawn(poly, area2, det, cull_backfaces=cull_backfaces)
    lo_off, hi_off = (-0.5, 0.5) if jitter else (0.0, 0.0)
    big = jnp.asarray(jnp.inf, tri.dtype)
    xs = [jnp.where(e[4], e[0], big) for e in poly.edges]
    ys = [jnp.where(e[4], e[1], big) for e in poly.edges]
    xl = [jnp.where(e[4], e[0], -big) for e in poly.edges]
    yl = [jnp.where(e[4], e[1], -big) for e in poly.edges]

    def span(lo, hi, n, m):
        # Clamp before converting to int: clipped triangles can reach far outside the screen.
        lo = jnp.clip(lo - m - 0.5 - hi_off, -1.0, n + 1.0)
        hi = jnp.clip(hi + m - 0.5 - lo_off, -1.0, n + 1.0)
        first = jnp.maximum(jnp.ceil(lo).astype(jnp.int32), 0)
        last = jnp.minimum(jnp.floor(hi).astype(jnp.int32), n - 1)
        return first, jnp.maximum(last - first + 1, 0)

    def min4(a):
        return jnp.minimum(jnp.minimum(a[0], a[1]), jnp.minimum(a[2], a[3]))

    def max4(a):
        return jnp.maximum(jnp.maximum(a[0], a[1]), jnp.maximum(a[2], a[3]))

    j0, cols = span(min4(xs), max4(xl), width, margin_x)
    i0, rows = span(min4(ys), max4(yl), height, margin_y)
    ok = drawn & jnp.isfinite(min4(xs) + max4(xl) + min4(ys) + max4(yl))
    return jnp.stack([i0, j0, jnp.where(ok, rows, 0), jnp.where(ok, cols, 0)], axis=-1)

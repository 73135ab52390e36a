"""The coverage test: edge functions with the top-left rule, and the depth of a sample.

Screen ("pixel") coordinates put pixel ``(i, j)``'s centre at ``(X, Y) = (j + 0.5, i + 0.5)``:
``X = (x/w + 1) W / 2`` and ``Y = (1 - y/w) H / 2``, so Y grows downwards with the row index and
the NDC convention of the scene format holds. A sample is covered when it is on the inner side
of every edge (edge functions, Pineda 1988; lecture notes 2.1 tests the pixel centre).

**Top-left rule** (Direct3D 10 / OpenGL rasterization rules): a sample exactly on an edge belongs
to the triangle only if the edge is a *left* edge (the interior lies to its right, +X) or a
*top* edge (horizontal, interior below it, +Y). That is the same as testing ``p + (e, e^2)`` for
an infinitesimal ``e``, so every sample of a mesh without overlaps lies in exactly one triangle,
shared vertices included. An edge function is computed from the edge's endpoints in a canonical
(lexicographic) order and then negated as needed, so two triangles sharing an edge get exactly
opposite values.

Two forms live here:

- :func:`homogeneous_coverage` (= :func:`edge_table` then :func:`table_coverage`) and
  :func:`clip_boxes`, the hard rasterizer's: 2D homogeneous
  rasterization (Olano and Greer 1997) with the near and far planes ``-w <= z <= w`` applied to
  the point the sample sees, OpenGL's rules for any clip-space input; the z-buffer key is NDC
  ``z/w`` or, for geometry from one projection, clip-space ``z`` (better conditioned).
- :func:`bounding_boxes`, :func:`edge_setup` and :func:`coverage_depth` on the near-clipped
  polygon of ``_clip.near_polygon``, in pixel space: the soft rasterizer's distances to edges
  are measured on that polygon.

The hard rasterizer's edge functions are affine in the sample's position, so they are set up
once per face (:func:`edge_table`, 21 floats) and evaluated per (triangle, pixel) pair with one
row gather and a few multiply-adds (:func:`table_coverage`): half the operations per pair of
recomputing the 2D homogeneous set-up from the 12 clip coordinates in every pair, and the 10k
benchmark mesh's sweep takes about 0.6x the time (docs/raster.md). The soft rasterizer's
polygon forms are evaluated per pair.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from ._clip import NearPolygon, near_polygon

__all__ = ["coverage_depth", "coverage_key", "depth_key", "bounding_boxes", "edge_setup", "polygon_drawn",
           "homogeneous_coverage", "edge_table", "table_coverage", "EDGE_TABLE_WIDTH", "clip_boxes", "corner_boxes", "inside_volume", "DEPTH_KEYS"]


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


# --- OpenGL's rules for any clip-space input (the hard rasterizer) ----------------------------

DEPTH_KEYS = ("ndc", "clip_z")


def _lex_less(p, q):
    """``p < q`` lexicographically on ``(x, y, w)``: the canonical order of an edge's ends."""
    return (p[0] < q[0]) | ((p[0] == q[0]) & ((p[1] < q[1]) | ((p[1] == q[1]) & (p[3] < q[3]))))


def _homogeneous_det(v: list) -> Array:
    """``det[x; y; w]`` of the corners, as ``C0 . ((C1 - C0) x (C2 - C0))``: exactly 0 for a
    triangle with two equal corners even where XLA contracts products into FMAs (the expanded
    form then leaves the rounding error of one product)."""
    e1 = [v[1][c] - v[0][c] for c in (0, 1, 3)]
    e2 = [v[2][c] - v[0][c] for c in (0, 1, 3)]
    n = [e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]]
    return v[0][0] * n[0] + v[0][1] * n[1] + v[0][3] * n[2]


def _corners(tri: Float[Array, "*B 3 4"]) -> list:
    """``v[k][c]``: component ``c`` of corner ``k``, each a contiguous ``(*B,)`` array. Taken
    component-major once (one transpose, shared by every per-face pass of one call): the
    per-face fusions then read contiguous arrays, which the CPU reads faster than the
    ``(F, 3, 4)`` layout with strides."""
    flat = jnp.moveaxis(tri.reshape(tri.shape[:-2] + (12,)), -1, 0)
    return [[flat[4 * k + c] for c in range(4)] for k in range(3)]


EDGE_TABLE_WIDTH = 21  # floats per face in :func:`edge_table`


def edge_table(
    tri: Float[Array, "*B 3 4"], *, height: int, width: int, cull_backfaces: bool = False,
) -> Float[Array, "*B 21"]:
    """Per-face set-up of :func:`table_coverage`: the three edge functions as affine functions
    of the sample's pixel coordinates ``(X, Y)``, and the corners' clip ``z`` and ``w``.

    Edge ``k`` (opposite corner ``k``, between ``i`` and ``j``) with ends in canonical order
    ``u, v`` has ``lam_k(x, y) = a_u b_v - a_v b_u`` (``a = X - x W``, ``b = Y - y W``): the
    ``x y`` terms cancel, so ``lam_k = A + (X - X_r) B' + (Y - Y_r) C'`` exactly, with ``A``
    its value at a reference pixel centre ``(X_r, Y_r)`` (the pixel of the edge's first end
    that has ``w > 0``, clamped to the screen; ``X - X_r`` is exact in float) and ``B', C'``
    the pixel-space slopes ``(W_v Y_u - W_u Y_v) 2 / W`` and ``-(W_u X_v - W_v X_u) 2 / H``. Everything is computed from the edge's two ends in canonical order (the reference
    pixel too), and negated as a whole for the inward direction, so two faces sharing an edge
    get exactly opposite values at every sample (watertight); the reference keeps ``A`` and the
    terms added to it small near the edge, so the value is about as precise as evaluating the
    cross product at each sample. Columns, per edge ``k = 0, 1, 2``: ``A, B', C', +-X_r, Y_r``
    (5k .. 5k+4; ``X_r >= 1/2`` is stored negated when the edge is not a top or left edge),
    then ``z_0, z_1 - z_0, z_2 - z_0, w_0, w_1 - w_0, w_2 - w_0``.
    A face that is not drawn (zero ``det[x; y; w]``, or culled) gets ``A = -inf`` on edge 0.
    """
    v = _corners(tri)
    det = _homogeneous_det(v)
    orient = jnp.where(det > 0, 1.0, -1.0).astype(tri.dtype)
    drawn = det != 0
    if cull_backfaces:
        drawn = drawn & (det > 0)  # CCW in NDC is front-facing (OpenGL's default)
    cols = []
    for i, j in ((1, 2), (2, 0), (0, 1)):
        first = _lex_less(v[i], v[j])
        X, Y, Wc = ((jnp.where(first, v[i][c], v[j][c]), jnp.where(first, v[j][c], v[i][c]))
                    for c in (0, 1, 3))
        s = jnp.where(first, orient, -orient)  # edge u -> v in canonical order, then inward
        # Reference pixel: the projection of u (or of v when u is behind the camera), clamped.
        use_u = Wc[0] > 0
        rx, ry, rw = (jnp.where(use_u, q[0], q[1]) for q in (X, Y, Wc))
        ok = rw > 0
        rw = jnp.where(ok, rw, 1.0)
        jr = jnp.where(ok, jnp.clip(jnp.floor((rx / rw + 1) * (width / 2)), 0, width - 1), width // 2)
        ir = jnp.where(ok, jnp.clip(jnp.floor((1 - ry / rw) * (height / 2)), 0, height - 1), height // 2)
        pxr, pyr = jr + 0.5, ir + 0.5
        xr = pxr * (2.0 / width) - 1.0  # the sample formula of the pixel (ir, jr)
        yr = 1.0 - pyr * (2.0 / height)
        au, av = X[0] - xr * Wc[0], X[1] - xr * Wc[1]
        bu, bv = Y[0] - yr * Wc[0], Y[1] - yr * Wc[1]
        # Written with differences: exactly 0 for equal ends, FMA or not.
        a = s * (au * (bv - bu) - (av - au) * bu)
        b = s * (Y[0] * (Wc[1] - Wc[0]) - Wc[0] * (Y[1] - Y[0]))
        c = s * (Wc[0] * (X[1] - X[0]) - X[0] * (Wc[1] - Wc[0]))
        # b, c: d(lam)/dx, d(lam)/dy, the inward normal's direction. Pixel X grows with x and
        # pixel Y against y: the normal points to +X <=> b > 0, to +Y (down) <=> c < 0.
        top_left = (b > 0) | ((b == 0) & (c < 0))
        if not cols:
            a = jnp.where(drawn, a, -jnp.inf)
        cols += [a, b * (2.0 / width), c * (-2.0 / height),
                 jnp.where(top_left, pxr, -pxr).astype(tri.dtype), pyr.astype(tri.dtype)]
    for c in (2, 3):
        cols += [v[0][c], v[1][c] - v[0][c], v[2][c] - v[0][c]]
    return jnp.stack(cols, axis=-1)


def table_coverage(
    table: Float[Array, "*B 21"], px: Float[Array, "*B"], py: Float[Array, "*B"], *,
    depth_key: str = "ndc",
) -> Float[Array, "*B"]:
    """:func:`homogeneous_coverage` of the sample at pixel coordinates ``(px, py)`` from the
    face's :func:`edge_table` row: the z-buffer key where covered, ``+inf`` elsewhere."""
    inside = None
    lam = []
    for k in range(3):
        a, b, c, xr, yr = (table[..., 5 * k + m] for m in range(5))
        ef = a + (px - jnp.abs(xr)) * b + (py - yr) * c
        ok = (ef > 0) | ((ef == 0) & (xr > 0))
        inside = ok if inside is None else inside & ok
        lam.append(ef)
    total = lam[0] + lam[1] + lam[2]
    inv = 1.0 / jnp.where(total == 0, 1.0, total)  # 0 only where not inside; kept finite

    def at(o):
        return table[..., o] + (lam[1] * table[..., o + 1] + lam[2] * table[..., o + 2]) * inv

    zp, wp = at(15), at(18)
    covered = inside & (wp > 0) & (zp >= -wp) & (zp <= wp)
    key = zp if depth_key == "clip_z" else zp / jnp.where(wp > 0, wp, 1.0)
    return jnp.where(covered, key, jnp.inf)


def homogeneous_coverage(
    tri: Float[Array, "*B 3 4"], px: Float[Array, "*B"], py: Float[Array, "*B"], *,
    height: int, width: int, cull_backfaces: bool = False, depth_key: str = "ndc",
) -> Float[Array, "*B"]:
    """The z-buffer key of the sample ``(px, py)`` on the triangle clipped to ``-w <= z <= w``,
    ``+inf`` where it is not covered. Elementwise over leading dimensions, no gathers.

    2D homogeneous rasterization (Olano and Greer 1997), which gives exactly what clipping
    against the near and far planes before the divide gives, without building the polygon.
    With ``a_k = x_k - x w_k`` and ``b_k = y_k - y w_k`` for the sample's NDC ``(x, y)``, the
    edge function of the edge between corners ``i`` and ``j`` is ``lam_k = a_i b_j - a_j b_i``
    (``k`` the third corner); the triangle's only point seen along the sample's ray is
    ``P = sum_k lam_k C_k / sum_k lam_k``, and ``P_w = det[x; y; w] / sum_k lam_k``. So the
    sample sees a point of the triangle with ``w > 0`` exactly when every ``lam_k`` has the
    sign of ``det[x; y; w]`` (the orientation of the visible part on screen); it is covered
    when that point also satisfies ``-w <= z <= w``. Points with ``w <= 0`` are never drawn
    (they fail ``z >= -w`` or ``z <= w``), and nothing is divided by a corner's ``w``.

    Top-left rule: a sample with ``lam_k = 0`` belongs to the triangle when the edge's inward
    normal in pixel space points to +X, or to +Y (down) when it is horizontal. ``lam_k`` is
    formed from the edge's ends in a canonical order and then negated as needed, so two
    triangles sharing an edge get exactly opposite values (watertight).

    ``depth_key``: ``"ndc"`` returns ``P_z / P_w`` (OpenGL's depth test); ``"clip_z"`` returns
    ``P_z``, which orders the fragments of one perspective or orthographic projection alike
    (``z_c = a w - b`` with ``a, b >= 0`` along every ray) and keeps float32's relative
    precision at any near/far ratio. Either is written as ``z_0 + sum_k b_k (z_k - z_0)`` (and
    likewise ``w``), so a triangle of constant depth gives exactly that depth and exact ties go
    to the lower index.

    The edge functions are affine in ``(x, y)``; they are set up once per face
    (:func:`edge_table`) and evaluated per sample (:func:`table_coverage`), which is what the
    rasterizer's sweep does with a table built once per call.
    """
    table = edge_table(tri, height=height, width=width, cull_backfaces=cull_backfaces)
    return table_coverage(table, px, py, depth_key=depth_key)


def clip_boxes(
    tri: Float[Array, "N 3 4"], *, height: int, width: int, cull_backfaces: bool = False,
    jitter: bool = False,
) -> Int[Array, "N 4"]:
    """``(i0, j0, rows, cols)`` of the pixels whose sample can see each triangle clipped to
    ``-w <= z <= w`` (:func:`homogeneous_coverage`); rows = cols = 0 when it has none.

    The clipped polygon's corners are the ends of each edge's part inside both planes
    (Liang and Barsky 1984, two planes), projected, plus, when the line ``z = w = 0`` meets the
    triangle, that point: it has ``w = 0``, so the visible part reaches the border of the
    screen and the whole screen is taken. Corners with ``w <= 0`` do the same. The box is grown
    by a few float32 roundings of the corner so that a centre exactly on a corner (which the
    edge functions may count as inside) is never left out.
    """
    v = [[tri[..., k, c] for c in range(4)] for k in range(3)]
    X, Y, Wc = ([vk[c] for vk in v] for c in (0, 1, 3))
    det = _homogeneous_det(v)
    drawn = det != 0
    if cull_backfaces:
        drawn = drawn & (det > 0)
    near = [vk[2] + vk[3] for vk in v]
    far = [vk[3] - vk[2] for vk in v]
    big = jnp.asarray(jnp.inf, tri.dtype)
    lo_x = lo_y = big
    hi_x = hi_y = -big
    unbounded = jnp.zeros(det.shape, bool)
    any_edge = jnp.zeros(det.shape, bool)
    for e in range(3):
        ka, kb = e, (e + 1) % 3
        t0 = jnp.zeros_like(det)
        t1 = jnp.ones_like(det)
        ok = jnp.ones(det.shape, bool)
        for d in (near, far):
            da, db = d[ka], d[kb]
            ok = ok & ~((da < 0) & (db < 0))
            t = da / jnp.where(da == db, 1.0, da - db)
            t0 = jnp.where((da < 0) & (db >= 0), jnp.maximum(t0, t), t0)
            t1 = jnp.where((da >= 0) & (db < 0), jnp.minimum(t1, t), t1)
        ok = ok & (t0 <= t1)
        any_edge = any_edge | ok
        for t in (t0, t1):
            p = [v[ka][c] + t * (v[kb][c] - v[ka][c]) for c in (0, 1, 3)]
            # An edge end that is a corner is taken exactly (t = 0 or 1 above gives it anyway).
            p = [jnp.where(t == 0, v[ka][c], jnp.where(t == 1, v[kb][c], pc))
                 for c, pc in zip((0, 1, 3), p, strict=True)]
            w_ok = p[2] > 0
            unbounded = unbounded | (ok & ~w_ok)
            w = jnp.where(w_ok, p[2], 1.0)
            sx = (p[0] / w + 1) * (width / 2)
            sy = (1 - p[1] / w) * (height / 2)
            lo_x = jnp.where(ok, jnp.minimum(lo_x, sx), lo_x)
            hi_x = jnp.where(ok, jnp.maximum(hi_x, sx), hi_x)
            lo_y = jnp.where(ok, jnp.minimum(lo_y, sy), lo_y)
            hi_y = jnp.where(ok, jnp.maximum(hi_y, sy), hi_y)
    # The point of the triangle's plane with z = w = 0: barycentrics along Z x W.
    Z = [vk[2] for vk in v]
    cz = [Z[1] * Wc[2] - Z[2] * Wc[1], Z[2] * Wc[0] - Z[0] * Wc[2], Z[0] * Wc[1] - Z[1] * Wc[0]]
    pos = (cz[0] >= 0) & (cz[1] >= 0) & (cz[2] >= 0)
    neg = (cz[0] <= 0) & (cz[1] <= 0) & (cz[2] <= 0)
    nonzero = (cz[0] != 0) | (cz[1] != 0) | (cz[2] != 0)
    some_behind = (Wc[0] <= 0) | (Wc[1] <= 0) | (Wc[2] <= 0)
    unbounded = unbounded | ((pos | neg) & (nonzero | some_behind))
    ok = drawn & any_edge & (unbounded | jnp.isfinite(lo_x + hi_x + lo_y + hi_y))
    return _pixel_spans(lo_x, hi_x, lo_y, hi_y, unbounded, ok, height=height, width=width,
                        jitter=jitter)


def _pixel_spans(lo_x, hi_x, lo_y, hi_y, unbounded, ok, *, height: int, width: int, jitter: bool):
    """``(i0, j0, rows, cols)`` of the pixel samples in ``[lo_x, hi_x] x [lo_y, hi_y]`` (pixel
    coordinates), the whole screen where ``unbounded``, nothing where not ``ok``."""
    lo_off, hi_off = (-0.5, 0.5) if jitter else (0.0, 0.0)
    # Corner positions are good to a few ulps of their size; 2^-16 relative covers that.
    slack_x = (jnp.abs(lo_x) + jnp.abs(hi_x) + 1.0) * 2.0**-16
    slack_y = (jnp.abs(lo_y) + jnp.abs(hi_y) + 1.0) * 2.0**-16

    def span(lo, hi, n, slack):
        lo = jnp.where(unbounded, -1.0, jnp.clip(lo - slack - 0.5 - hi_off, -1.0, n + 1.0))
        hi = jnp.where(unbounded, n + 1.0, jnp.clip(hi + slack - 0.5 - lo_off, -1.0, n + 1.0))
        first = jnp.maximum(jnp.ceil(lo).astype(jnp.int32), 0)
        last = jnp.minimum(jnp.floor(hi).astype(jnp.int32), n - 1)
        return first, jnp.maximum(last - first + 1, 0)

    j0, cols = span(lo_x, hi_x, width, jnp.where(jnp.isfinite(slack_x), slack_x, 0.0))
    i0, rows = span(lo_y, hi_y, height, jnp.where(jnp.isfinite(slack_y), slack_y, 0.0))
    return jnp.stack([i0, j0, jnp.where(ok, rows, 0), jnp.where(ok, cols, 0)], axis=-1)


def inside_volume(clip: Float[Array, "*B 4"]) -> Array:
    """Whether a clip-space point lies inside the near and far planes with ``w > 0``
    (``-w <= z <= w``): a triangle whose three corners are needs no clipping."""
    z, w = clip[..., 2], clip[..., 3]
    return (w > 0) & (z >= -w) & (z <= w)


def corner_boxes(
    tri: Float[Array, "N 3 4"], *, height: int, width: int, cull_backfaces: bool = False,
    jitter: bool = False,
) -> Int[Array, "N 4"]:
    """:func:`clip_boxes` for triangles whose three corners are :func:`inside_volume`.

    Nothing of such a triangle is clipped away and every point of it has ``w > 0``, so the
    clipped polygon is the triangle and its box is the box of the three projected corners, the
    same numbers :func:`clip_boxes` gets for them (each edge's part inside both planes is the
    whole edge, ``t = 0`` and ``1``) at a fraction of its work. For other triangles the result
    means nothing: the caller picks :func:`clip_boxes` there.
    """
    v = _corners(tri)
    det = _homogeneous_det(v)
    drawn = det != 0
    if cull_backfaces:
        drawn = drawn & (det > 0)
    sx, sy = [], []
    for vk in v:
        w = jnp.where(vk[3] > 0, vk[3], 1.0)
        sx.append((vk[0] / w + 1) * (width / 2))
        sy.append((1 - vk[1] / w) * (height / 2))
    lo_x = jnp.minimum(jnp.minimum(sx[0], sx[1]), sx[2])
    hi_x = jnp.maximum(jnp.maximum(sx[0], sx[1]), sx[2])
    lo_y = jnp.minimum(jnp.minimum(sy[0], sy[1]), sy[2])
    hi_y = jnp.maximum(jnp.maximum(sy[0], sy[1]), sy[2])
    ok = drawn & jnp.isfinite(lo_x + hi_x + lo_y + hi_y)
    return _pixel_spans(lo_x, hi_x, lo_y, hi_y, jnp.zeros(det.shape, bool), ok, height=height,
                        width=width, jitter=jitter)

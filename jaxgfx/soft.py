"""The soft rasterizer (SoftRas, Liu et al. 2019) with PyTorch3D's ``softmax_rgb_blend``.

Every triangle j covers a pixel softly, with probability

    D_j = sigmoid(delta_j d_j^2 / sigma),   delta_j = +1 inside, -1 outside,

where ``d_j`` is the distance from the pixel's sample to the boundary of the triangle (clipped
to the near plane), measured with square pixels as PyTorch3D measures it: the shorter image
side spans [-1, 1], so a pixel is ``2 / min(H, W)`` wide and tall on every image shape
(:func:`square_scale`) and ``sigma`` means the same as PyTorch3D's on any image. The silhouette is
``1 - prod_j (1 - D_j)``; the colour is a softmax over normalised inverse depth,

    z_inv_j = (far - z_j) / (far - near),   w_j = D_j exp((z_inv_j - z_max) / gamma),
    C = (sum_j w_j c_j + w_b C_bg) / (sum_j w_j + w_b),   w_b = max(exp((eps - z_max)/gamma), eps),

with ``z_j`` the view depth of the point of triangle j nearest the sample (barycentrics
clamped to the triangle), ``c_j`` its Phong colour, ``z_max = max(max_j z_inv_j, eps)`` and
``eps = 1e-10``: PyTorch3D's ``softmax_rgb_blend`` term for term, with the same sigma and gamma
(and, like PyTorch3D's autograd, with ``z_max`` differentiated as the maximum it is). As sigma,
gamma -> 0 it tends to the hard rasterizer's image.

Which triangles count: only those with ``D_j > 1e-4`` somewhere, i.e. within
``d_cut = sqrt(sigma log(1/1e-4 - 1))`` of a pixel (PyTorch3D's ``blur_radius``). Every such
(triangle, pixel) pair is visited by the hard rasterizer's pair sweep over bounding boxes grown
by ``d_cut`` (``jaxgfx.raster._bins``), so *all* triangles within the cut-off are blended, not
the K nearest (PyTorch3D's ``faces_per_pixel``): the two agree whenever K is at least the
number of triangles within the cut-off of a pixel.

**Numerics** (sigma and gamma down to 1e-9 in float32, values and gradients):

- ``log(1 - D) = -softplus(delta d^2 / sigma)``: the product is a sum of logs, the silhouette
  ``-expm1`` of it;
- the softmax is max-subtracted, and the blend is written *relative to the winner* ``k`` (the
  triangle with the largest ``z_inv``, lowest index on ties):

      C = c_k + (sum_{j != k} w_j (c_j - c_k) + w_b (C_bg - c_k)) / (sum_j w_j + w_b),

  the same number as the formula above, but its derivatives are sums of small, accurately
  computed terms. In the plain form, d C / d z_inv_k is ``(w_k/gamma)(c_k - C)/W`` plus the
  path through ``z_max``; both are ~1/gamma times a difference that is zero up to rounding, so at
  gamma = 1e-9 float32 rounding of ``C`` (1e-8) came out as gradients of 10..1e3 per pixel.
  Here ``c_j - c_k`` is exactly 0 for the winner and ``C - c_k`` is formed from it, so the 1/gamma
  factors multiply quantities that are themselves accurate: they cancel analytically.
- exponents are clamped at 0 (pairs that tie with the winner up to rounding must not overflow)
  and every division is guarded.

**Layout** (what makes it fast): everything a pair needs that depends only on its triangle is
computed once per triangle before the sweep, as one row of a table (:func:`triangle_table`):
the near-clipped polygon's four edges in NDC (start, direction, 1/length^2; oriented so that
the inside is on the left, unused edges replaced by a copy of a used one), the perspective
barycentric planes ``lambda = L0 + x Lx + y Ly`` (Olano and Greer 1997), the corners' clip ``w``
and the Phong inputs (corner positions and normals). The per-pair body is then four
point-segment distances, three plane evaluations and Phong. The sums over pairs are a
``jax.custom_vjp`` whose backward sweeps the same pairs again and pulls each block back with
``jax.vjp`` of that small body to the *rows* it used; the row cotangents are scatter-added per
triangle and the table's own derivative (clipping, projection, normals) is taken once, outside
the loop, by ordinary autodiff. Memory stays at one block of pairs; nothing of size pixels x
triangles exists.

**Forward mode**: ``mode="forward"`` runs the same sums as a plain loop (no custom VJP), which
``jax.jvp`` / ``jax.jacfwd`` differentiate directly (Gauss-Newton and Levenberg-Marquardt build
their Jacobian that way); ``mode="reverse"`` (default) is the one ``jax.grad`` needs.
"""

from __future__ import annotations

import functools
import math
from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int, PRNGKeyArray

from ._safe import axis_sum, safe_div, safe_normalize
from .raster._bins import sweep
from .raster._clip import near_polygon
from .raster._coverage import bounding_boxes, edge_setup
from .raster._fragments import Fragments
from .raster._pipeline import vertex_stage, view_projection
from .raster._rasterize import check_mesh_args, perspective_barycentrics
from .scene._types import Scene
from .shading import face_forward, phong
from .tessellate import scene_triangles
from .texture import (
    apply_textures,
    has_textures,
    material_textures,
    scene_face_uvs,
    sphere_faces,
    texture_factors,
    wrap_seam,
)
from .world import material_table

__all__ = [
    "soft_silhouette",
    "soft_fragments",
    "render_soft",
    "triangle_table",
    "cutoff_distance",
    "square_scale",
    "PROBABILITY_THRESHOLD",
    "BLEND_EPS",
]

PROBABILITY_THRESHOLD = 1e-4  # D_j below this is treated as 0 (PyTorch3D's blur_radius rule)
BLEND_EPS = 1e-10  # softmax_rgb_blend's eps: background depth and weight floor
SOFT_BUDGET = 1 << 13  # pairs per block of the colour sums (measured: docs/soft.md)
SILHOUETTE_BUDGET = 1 << 14  # pairs per block of the silhouette and the z_max pass
MODES = ("reverse", "forward")


def cutoff_distance(sigma: Float[Array, ""]) -> Float[Array, ""]:
    """``d_cut = sqrt(sigma log(1/t - 1))``: beyond it (outside) ``D < t = 1e-4`` (square-pixel
    units, :func:`square_scale`)."""
    return jnp.sqrt(sigma * np.log(1.0 / PROBABILITY_THRESHOLD - 1.0))


def _check_sigma(name: str, value) -> None:
    if not isinstance(value, jax.core.Tracer):
        v = np.asarray(value)
        if v.shape != () or not np.isfinite(v) or v <= 0:
            raise ValueError(f"{name} must be a positive finite scalar, got {value!r}; "
                             "typical values are 1e-5 .. 1e-3 (smaller is sharper)")


def _check_mode(name: str, mode) -> None:
    if mode not in MODES:
        raise ValueError(f"{name}: mode must be 'reverse' (for jax.grad) or 'forward' (for "
                         f"jax.jvp / jax.jacfwd), got {mode!r}")


def _segment_dist2(px, py, ax, ay, bx, by):
    """Squared distance from ``p`` to segment ``ab`` (finite gradient for zero-length segments)."""
    dx, dy = bx - ax, by - ay
    t = jnp.clip(safe_div((px - ax) * dx + (py - ay) * dy, dx * dx + dy * dy), 0.0, 1.0)
    ex, ey = px - (ax + t * dx), py - (ay + t * dy)
    return ex * ex + ey * ey


def soft_fragments(
    tri: Float[Array, "*B 3 4"], x: Float[Array, "*B"], y: Float[Array, "*B"], *,
    height: int, width: int,
) -> tuple[Fragments, Float[Array, "*B"], Array]:
    """Soft G-buffer entries of (triangle, sample) pairs, elementwise over leading dimensions.

    Args:
      tri: clip-space corners of each pair's triangle.
      x, y: the sample's NDC position.

    Returns ``(fragments, view_depth, inside)``: ``fragments.bary`` are the perspective-correct
    barycentrics clamped to the triangle (PyTorch3D's ``clip_barycentric_coords``),
    ``fragments.depth`` the NDC depth and ``fragments.dist`` the signed squared distance to the
    clipped triangle's boundary in square-pixel units (:func:`square_scale`; negative inside); ``view_depth`` is ``sum b_k w_k``, the
    camera-space depth for a perspective projection. ``tri_id`` is left 0 (the caller knows it).

    This is the direct, per-pair form of what the renderers compute from :func:`triangle_table`
    rows (kept as the G-buffer API and as the tests' cross-check of the table).
    """
    poly = near_polygon(tri, height=height, width=width)
    edges, area2 = edge_setup(poly)
    # Distances are measured in square-pixel units (square_scale), as PyTorch3D measures them.
    m = min(height, width)
    kx, ky = square_scale(height, width)
    sx, sy = 2.0 / m, -2.0 / m  # pixel -> square-pixel units
    px, py = (x + 1) * (width / 2), (1 - y) * (height / 2)  # the sample in pixel coordinates
    qx, qy = _square(x, y, height, width)
    inside = (poly.count > 0) & (area2 != 0)
    d2 = None
    for (ux, uy, dx, dy, sign, _, valid), (ax, ay, bx, by, _) in zip(edges, poly.edges, strict=True):
        ef = sign * (dx * (py - uy) - dy * (px - ux))
        inside = inside & ((ef > 0) | ~valid)
        seg = _segment_dist2(qx, qy, ax * sx - kx, ay * sy + ky, bx * sx - kx, by * sy + ky)
        seg = jnp.where(valid, seg, jnp.inf)
        d2 = seg if d2 is None else jnp.minimum(d2, seg)
    d2 = jnp.where(jnp.isfinite(d2), d2, 0.0)
    bary, _ = perspective_barycentrics(tri, x, y)
    clamped = jnp.maximum(bary, 0.0)
    clamped = safe_div(clamped, axis_sum(clamped, -1, keepdims=True))
    view_depth = axis_sum(clamped * tri[..., 3], -1)
    depth = safe_div(axis_sum(clamped * tri[..., 2], -1), view_depth)
    dist = jnp.where(inside, -d2, d2)
    frags = Fragments(tri_id=jnp.zeros(jnp.shape(x), jnp.int32), bary=clamped, depth=depth, dist=dist)
    return frags, view_depth, inside


# --- Per-triangle table ----------------------------------------------------------------------
# Columns of a row: 4 edges x (ax, ay, dx, dy, 1/|d|^2) | L0 (3) | Lx (3) | Ly (3) | w (3) |
# corner positions (9) | corner normals (9). The silhouette uses the edges only.

_N_EDGES = 4
_EDGE_COLS = 5 * _N_EDGES
_GEOM_COLS = _EDGE_COLS + 12  # + barycentric planes and w
_SHADE_COLS = _GEOM_COLS + 18  # + positions and normals


def _edge_columns(tri: Float[Array, "F 3 4"], *, height: int, width: int) -> list:
    """The near-clipped polygon's edges in square-pixel units (:func:`square_scale`), oriented so that inside is to the left; an edge
    that is not used (both ends behind the near plane, or the near edge of an uncut triangle)
    gets ``1/|d|^2 = -1`` as its mark."""
    poly = near_polygon(tri, height=height, width=width)
    _, area2 = edge_setup(poly)
    # Pixel coordinates to square-pixel units (see square_scale): X = 0..W maps to -kx..kx.
    m = min(height, width)
    sx, sy = 2.0 / m, -2.0 / m
    kx, ky = square_scale(height, width)
    # area2 > 0 in pixel coordinates (Y down) is clockwise in NDC (y up): reverse those edges so
    # that cross(b - a, p - a) > 0 means inside for every triangle. Reversing every edge keeps
    # each polygon vertex the start of exactly one used edge.
    flip = area2 > 0
    cols = []
    for ax, ay, bx, by, valid in poly.edges:
        ax, ay, bx, by = ax * sx - kx, ay * sy + ky, bx * sx - kx, by * sy + ky
        ax, bx = jnp.where(flip, bx, ax), jnp.where(flip, ax, bx)
        ay, by = jnp.where(flip, by, ay), jnp.where(flip, ay, by)
        dx, dy = bx - ax, by - ay
        len2 = dx * dx + dy * dy
        # Double where: a zero-length edge (sliver) has 1/|d|^2 = 0 (its distance is to a point).
        inv = jnp.where(len2 > 0, 1.0 / jnp.where(len2 > 0, len2, 1.0), 0.0)
        cols += [ax, ay, dx, dy, jnp.where(valid, inv, -1.0)]
    return cols


def triangle_table(
    clip: Float[Array, "V 4"], faces: Int[Array, "F 3"], *, height: int, width: int,
    positions: Float[Array, "V 3"] | None = None, normals: Float[Array, "V 3"] | None = None,
    geometry: bool = True,
) -> Float[Array, "F C"]:
    """Per-triangle rows the soft rasterizer's pairs read (see the module docstring).

    ``geometry=False`` gives only the 20 edge columns (the silhouette); with ``positions`` and
    ``normals`` the 18 shading columns are appended. Differentiable by ordinary autodiff.
    """
    tri = clip[faces]
    cols = _edge_columns(tri, height=height, width=width)
    if geometry:
        X, Y, W = tri[..., 0], tri[..., 1], tri[..., 3]
        nxt = [(1, 2), (2, 0), (0, 1)]  # lambda_k = a_i b_j - a_j b_i, a = X - x W, b = Y - y W
        cols += [X[:, i] * Y[:, j] - X[:, j] * Y[:, i] for i, j in nxt]
        cols += [W[:, j] * Y[:, i] - W[:, i] * Y[:, j] for i, j in nxt]
        cols += [X[:, j] * W[:, i] - X[:, i] * W[:, j] for i, j in nxt]
        cols += [W[:, k] for k in range(3)]
    table = jnp.stack(cols, axis=-1)
    if positions is not None:
        f = jnp.asarray(faces)
        table = jnp.concatenate([table, positions[f].reshape(-1, 9), normals[f].reshape(-1, 9)], -1)
    return table


def _face_half_log2_ratio(
    tri: Float[Array, "F 3 4"], uvs: Float[Array, "F 3 2"], *, height: int, width: int
) -> Float[Array, " F"]:
    """Each face's ``0.5 log2(uv area / screen area in pixels)``: adding ``0.5 log2(TH TW)`` gives
    the mipmap level at which one texel of a ``(TH, TW)`` texture covers about one pixel.

    Soft pixels blend many faces, so there are no neighbouring fragments to difference; a face's
    texel-to-pixel area ratio is the constant footprint of an affine mapping (exact for an
    orthographic view, the face's mean for a perspective one). A face with a corner at ``w <= 0``
    or no screen area gets level 0 (it is clipped or edge-on; its level is a filter choice, not
    geometry, so no gradient flows through it).
    """
    tri, uvs = jax.lax.stop_gradient((tri, uvs))
    w = tri[..., 3]
    front = jnp.all(w > 0, axis=-1)
    w_safe = jnp.where(w > 0, w, 1.0)
    px = (tri[..., 0] / w_safe + 1) * (0.5 * width)
    py = (tri[..., 1] / w_safe + 1) * (0.5 * height)
    cross2 = lambda a, b: jnp.abs((a[:, 1] - a[:, 0]) * (b[:, 2] - b[:, 0])  # noqa: E731
                                  - (a[:, 2] - a[:, 0]) * (b[:, 1] - b[:, 0]))
    screen = cross2(px, py)
    texels = cross2(uvs[..., 0], uvs[..., 1])
    ok = front & (screen > 0) & (texels > 0)
    return jnp.where(ok, 0.5 * jnp.log2(jnp.where(ok, texels, 1.0) / jnp.where(ok, screen, 1.0)), 0.0)


def _coverage(row, x, y, sigma):
    """``(u, counts)`` of pairs: ``u = delta d^2 / sigma`` and whether the pair counts (inside,
    or within the cut-off).

    The squared distance to the boundary is the minimum over used edges of the distance to the
    edge's line where the foot point falls inside the edge (``0 < t < 1``) and to the edge's
    start otherwise: every polygon vertex is the start of one edge, so no two terms tie where
    the nearest point is a corner. (A tie would split the derivative of the minimum between two
    copies of the same quantity, and XLA's fusions do not always round the copies alike: they
    were then counted twice.)
    """
    d2 = inside = None
    for e in range(_N_EDGES):
        ax, ay, dx, dy, inv = (row[:, 5 * e + c] for c in range(5))
        used = inv >= 0
        qx, qy = x - ax, y - ay
        cross = dx * qy - dy * qx  # > 0 on the inner side
        t = (qx * dx + qy * dy) * inv
        s = jnp.where((t > 0) & (t < 1), cross * cross * inv, qx * qx + qy * qy)
        s = jnp.where(used, s, jnp.inf)
        left = (cross > 0) | ~used
        d2 = s if d2 is None else jnp.minimum(d2, s)
        inside = left if inside is None else inside & left
    counts = inside | (d2 < cutoff_distance(sigma) ** 2)
    return jnp.where(inside, d2, -d2) / sigma, counts


def _clamped_barycentrics(row, x, y):
    """Perspective-correct barycentrics of the sample, clamped to the triangle and renormalised
    (PyTorch3D's ``clip_barycentric_coords``), and the view depth ``sum b_k w_k``."""
    c = _EDGE_COLS
    lam = [row[:, c + k] + x * row[:, c + 3 + k] + y * row[:, c + 6 + k] for k in range(3)]
    # b = lam / sum(lam); clamping at 0 and renormalising only needs the sign of the sum.
    sign = jnp.sign(lam[0] + lam[1] + lam[2])
    lam = [jnp.maximum(sign * v, 0.0) for v in lam]
    total = lam[0] + lam[1] + lam[2]
    bary = jnp.stack([safe_div(v, total) for v in lam], -1)
    view_depth = axis_sum(bary * row[:, c + 9:c + 12], -1)
    return bary, view_depth


def _pair_colour(row, glob, statics, mat_idx, bary):
    """Phong colour of the pairs' points, as ``shade_fragments`` computes it (two-sided)."""
    c = _GEOM_COLS
    corners_p = row[:, c:c + 9].reshape(-1, 3, 3)
    corners_n = row[:, c + 9:c + 18].reshape(-1, 3, 3)
    g = eqx.combine(glob, statics)
    p = jnp.einsum("bk,bkc->bc", bary, corners_p)
    n = safe_normalize(jnp.einsum("bk,bkc->bc", bary, corners_n))
    v = safe_normalize(g["camera_position"] - p)
    n = face_forward(n, v)
    table = g["table"]
    if table.diffuse.shape[0] == 1:
        # One material: broadcast it (a gather per pair would be a scatter per pair backwards).
        mat = table.at(jnp.zeros((), jnp.int32))
    else:
        mat = table.at(mat_idx)
    if row.shape[1] > _SHADE_COLS:  # textured: uv of the pair's point, trilinear at its face's level
        uv = jnp.einsum("bk,bkc->bc", bary, row[:, _SHADE_COLS:_SHADE_COLS + 6].reshape(-1, 3, 2))
        uv = wrap_seam(uv, row[:, _SHADE_COLS + 7] > 0)
        half_log2_ratio = row[:, _SHADE_COLS + 6]
        lod = lambda shape: half_log2_ratio + 0.5 * math.log2(shape[0] * shape[1])  # noqa: E731
        mat = apply_textures(mat, *texture_factors(g["textures"], mat_idx, uv, lod))
    return phong(mat, p, n, v, g["lights"])


def square_scale(height: int, width: int) -> tuple[float, float]:
    """``(kx, ky)`` taking NDC ``(x, y)`` to square-pixel units ``(kx x, ky y)``: the shorter
    image side spans [-1, 1] and a pixel is ``2 / min(height, width)`` wide *and* tall
    (PyTorch3D's screen convention), so distances are isotropic on every image shape."""
    m = min(height, width)
    return width / m, height / m


def _square(x, y, height, width):
    kx, ky = square_scale(height, width)
    return x * kx, y * ky


def _sample_ndc(i, j, height, width, dtype):
    x = (j.astype(dtype) + 0.5) * (2.0 / width) - 1.0
    y = 1.0 - (i.astype(dtype) + 0.5) * (2.0 / height)
    return x, y


def _pixel_of(i, j, valid, width, n_pix):
    return jnp.where(valid, i * width + j, n_pix)


# --- Sums over (triangle, pixel) pairs, with a custom VJP ------------------------------------

def _sums_forward(value_fn, config, boxes, ints, rows, glob, pixel):
    """``sums[p] = sum over pairs (t, p) of value_fn(...)``: one ``(H*W + 1, K)`` array; and
    which triangles had a pair with a non-zero value."""
    width, n_pix, budget, k_out = config

    def body(carry, t, i, j, valid):
        sums, active = carry
        pix = _pixel_of(i, j, valid, width, n_pix)
        vals = value_fn(ints, rows[t], glob, pixel[pix], t, i, j, valid, pix)
        return sums.at[pix].add(vals), active.at[t].max(jnp.any(vals != 0, axis=-1))

    init = (jnp.zeros((n_pix + 1, k_out), rows.dtype), jnp.zeros(rows.shape[0], bool))
    return sweep(boxes, body, init, budget=budget)


def _box_any(mask: Array, boxes: Int[Array, "F 4"]) -> Array:
    """Whether each box ``(i0, j0, rows, cols)`` holds a True pixel of ``mask`` (H, W): four
    look-ups in a summed-area table (Crow 1984)."""
    table = jnp.pad(jnp.cumsum(jnp.cumsum(mask.astype(jnp.int32), 0), 1), ((1, 0), (1, 0)))
    i0, j0, r, c = boxes[:, 0], boxes[:, 1], boxes[:, 2], boxes[:, 3]
    i1, j1 = i0 + r, j0 + c
    return (table[i1, j1] - table[i0, j1] - table[i1, j0] + table[i0, j0]) > 0


@functools.partial(jax.custom_vjp, nondiff_argnums=(0, 1))
def _pair_sums(value_fn, config, boxes, ints, rows, glob, pixel):
    return _sums_forward(value_fn, config, boxes, ints, rows, glob, pixel)[0]


def _pair_sums_fwd(value_fn, config, boxes, ints, rows, glob, pixel):
    sums, active = _sums_forward(value_fn, config, boxes, ints, rows, glob, pixel)
    return sums, (boxes, active, ints, rows, glob, pixel)


def _pair_sums_bwd(value_fn, config, residuals, cotangent):
    boxes, active, ints, rows, glob, pixel = residuals
    width, n_pix, budget, _ = config
    # Only pairs that can have a non-zero derivative are swept again: a pair whose values were
    # all exactly 0 has a zero derivative (value_fn's contract: every output is a multiple of a
    # weight or probability that underflowed, e.g. the softmax weights of hidden surfaces), and
    # so does a pair whose pixel has a zero cotangent (e.g. the inside of a silhouette, where
    # 1 - prod(1 - D) has saturated). A triangle none of whose pairs passes both is skipped.
    nonzero = jnp.any(cotangent[:n_pix] != 0, axis=-1).reshape(n_pix // width, width)
    active = active & _box_any(nonzero, boxes)
    boxes = jnp.where(active[:, None], boxes, boxes * jnp.asarray([1, 1, 0, 0], boxes.dtype))
    # A constant leaf (e.g. a Python-float sigma) makes XLA compile the backward loop many times
    # slower (XLA specialises the loop on it); the barrier keeps every leaf a runtime value.
    glob = jax.lax.optimization_barrier(glob)
    # A hand-written derivative of the pair values, where the caller attached one (same
    # signature plus the cotangent; returns the cotangents of row, glob and pixel data).
    pullback = getattr(value_fn, "pullback", None)

    def body(acc, t, i, j, valid):
        acc_rows, acc_glob, acc_pixel = acc
        pix = _pixel_of(i, j, valid, width, n_pix)
        if pullback is None:
            _, pull = jax.vjp(lambda r, g, p: value_fn(ints, r, g, p, t, i, j, valid, pix),
                              rows[t], glob, pixel[pix])
            g_rows, g_glob, g_pixel = pull(cotangent[pix])
        else:
            g_rows, g_glob, g_pixel = pullback(ints, rows[t], glob, pixel[pix], t, i, j, valid, pix,
                                               cotangent[pix])
        return (acc_rows.at[t].add(g_rows), jax.tree.map(jnp.add, acc_glob, g_glob),
                acc_pixel.at[pix].add(g_pixel))

    init = (jnp.zeros_like(rows), jax.tree.map(jnp.zeros_like, glob), jnp.zeros_like(pixel))
    g_rows, g_glob, g_pixel = sweep(boxes, body, init, budget=budget)
    return None, jax.tree.map(lambda _: None, ints), g_rows, g_glob, g_pixel


_pair_sums.defvjp(_pair_sums_fwd, _pair_sums_bwd)


def _sums(mode, value_fn, config, boxes, ints, rows, glob, pixel):
    if mode == "reverse":
        return _pair_sums(value_fn, config, boxes, ints, rows, glob, pixel)
    return _sums_forward(value_fn, config, boxes, ints, rows, glob, pixel)[0]


def _soft_boxes(tri, sigma, *, height, width, cull_backfaces=False):
    # The cut-off is in square-pixel units: min(H, W) / 2 pixels per unit in both directions.
    cut = jax.lax.stop_gradient(cutoff_distance(sigma)) * (min(height, width) / 2)
    return bounding_boxes(jax.lax.stop_gradient(tri), height=height, width=width,
                          cull_backfaces=cull_backfaces, margin_x=cut, margin_y=cut)


# --- Silhouette ------------------------------------------------------------------------------

def soft_silhouette(
    clip: Float[Array, "V 4"],
    faces: Int[Array, "F 3"],
    *,
    height: int,
    width: int,
    sigma: float | Float[Array, ""],
    mode: Literal["reverse", "forward"] = "reverse",
) -> Float[Array, "H W"]:
    """SoftRas silhouette ``1 - prod_j (1 - D_j)`` of clip-space triangles (Liu et al. 2019).

    Differentiable in ``clip`` (and ``sigma``): in reverse mode (``jax.grad``) with the default
    ``mode="reverse"``, in forward mode (``jax.jvp``, ``jax.jacfwd``) with ``mode="forward"``.
    ``D_j = sigmoid(delta_j d_j^2 / sigma)`` with ``d_j`` the distance from pixel ``(i, j)``'s
    centre to triangle j (near-clipped) in square-pixel units (a pixel is ``2 / min(H, W)``
    wide and tall, PyTorch3D's convention), computed as a sum of ``log(1 - D_j)`` so
    that it is exact for sigma down to 1e-9.
    """
    clip, faces = check_mesh_args("soft_silhouette", clip, faces, height, width)
    _check_sigma("soft_silhouette: sigma", sigma)
    _check_mode("soft_silhouette", mode)
    if faces.shape[0] == 0:
        return jnp.zeros((height, width), clip.dtype)
    # Compiled once per image size and mesh shape, also when called eagerly; sigma is an argument.
    return _silhouette(clip, faces, jnp.asarray(sigma, clip.dtype), height=height, width=width,
                       mode=mode)


@functools.partial(jax.jit, static_argnames=("height", "width", "mode"))
def _silhouette(clip, faces, sigma, *, height, width, mode):
    boxes = _soft_boxes(clip[faces], sigma, height=height, width=width)
    rows = triangle_table(clip, faces, height=height, width=width, geometry=False)
    sigma = jnp.maximum(sigma, jnp.finfo(clip.dtype).tiny)

    def value_fn(ints, row, s, pixel, t, i, j, valid, pix):
        x, y = _square(*_sample_ndc(i, j, height, width, row.dtype), height, width)
        u, counts = _coverage(row, x, y, s)
        return jnp.where(valid & counts, -jax.nn.softplus(u), 0.0)[:, None]  # log(1 - D)

    def pullback(ints, row, s, pixel, t, i, j, valid, pix, cot):
        # d log(1 - D) / du = -sigmoid(u), then u = +-d^2 / sigma (hand-written, see
        # _blend_pullback for why).
        x, y = _square(*_sample_ndc(i, j, height, width, row.dtype), height, width)
        d2, nearest, inside, edges = _edge_distances(row, x, y)
        use = valid & (inside | (d2 < cutoff_distance(s) ** 2))
        sgn = jnp.where(inside, 1.0, -1.0)
        u = sgn * d2 / s
        u_bar = jnp.where(use, -cot[:, 0] * jax.nn.sigmoid(u), 0.0)
        g_row = jnp.stack(_edge_pullback(edges, nearest, u_bar * sgn / s), -1)
        return g_row, -jnp.sum(u_bar * u) / s, jnp.zeros_like(pixel)

    value_fn.pullback = pullback
    n_pix = height * width
    config = (width, n_pix, SILHOUETTE_BUDGET, 1)
    log_sum = _sums(mode, value_fn, config, boxes, (), rows, sigma, jnp.zeros((n_pix + 1, 0), clip.dtype))
    return -jnp.expm1(log_sum[:n_pix, 0]).reshape(height, width)


# --- Colour ----------------------------------------------------------------------------------

def _winners(boxes, rows, sigma, near, far, *, height, width):
    """Per pixel the largest ``z_inv`` over the pairs that count and its triangle (lowest index
    on ties; ``F`` where no pair counts). No gradient: the winner's values are recomputed."""
    n_pix, n_tri = height * width, rows.shape[0]

    def body(carry, t, i, j, valid):
        zmax, win = carry
        pix = _pixel_of(i, j, valid, width, n_pix)
        x, y = _sample_ndc(i, j, height, width, rows.dtype)
        row = rows[t]
        _, counts = _coverage(row, *_square(x, y, height, width), sigma)
        _, view_depth = _clamped_barycentrics(row, x, y)
        z = jnp.where(valid & counts, (far - view_depth) / (far - near), -jnp.inf)
        # One copy of z for the maximum and the comparison with it (fusions may round copies
        # differently, and a winner that does not equal its own maximum would be lost).
        z = jax.lax.optimization_barrier(z)
        new = zmax.at[pix].max(z)
        attains = (z == new[pix]) & (z > -jnp.inf)
        # A pixel whose maximum rose in this block forgets its old winner.
        win = jnp.where(new > zmax, n_tri, win).at[jnp.where(attains, pix, n_pix)].min(t)
        return new, win

    init = (jnp.full(n_pix + 1, -jnp.inf, rows.dtype), jnp.full(n_pix + 1, n_tri, jnp.int32))
    return sweep(boxes, body, init, budget=SILHOUETTE_BUDGET)


def _edge_distances(row, x, y):
    """What :func:`_coverage` computes, with each edge's share of the minimum (1 for the
    nearest; ties split evenly) and the per-edge values a derivative needs."""
    edges, d2, nearest, inside = [], None, None, None
    for e in range(_N_EDGES):
        ax, ay, dx, dy, inv = (row[:, 5 * e + c] for c in range(5))
        used = inv >= 0
        qx, qy = x - ax, y - ay
        cross = dx * qy - dy * qx
        t = (qx * dx + qy * dy) * inv
        line = (t > 0) & (t < 1)
        s = jnp.where(used, jnp.where(line, cross * cross * inv, qx * qx + qy * qy), jnp.inf)
        left = (cross > 0) | ~used
        edges.append((qx, qy, dx, dy, inv, cross, line, s))
        if d2 is None:
            d2, inside = s, left
        else:
            d2, inside = jnp.minimum(d2, s), inside & left
    # Where two different edges are equally near (a pixel centre on the medial axis, common
    # for axis-aligned squares), the derivative is split evenly, as JAX's minimum does and
    # central differences see. "Equal" allows 8 ulps: XLA may round copies of a value apart.
    ties = [jnp.where(e[-1] <= d2 * (1 + 8 * jnp.finfo(d2.dtype).eps), 1.0, 0.0) for e in edges]
    count = ties[0] + ties[1] + ties[2] + ties[3]
    nearest = [t / jnp.maximum(count, 1.0) for t in ties]
    return d2, nearest, inside, edges


def _edge_pullback(edges, nearest, d2_bar) -> list:
    """Cotangents of the 20 edge columns from that of the squared distance (to the nearest
    edge's line, ``cross^2 / |d|^2``, or to its start, ``|q|^2``)."""
    cols = []
    for share, (qx, qy, dx, dy, inv, cross, line, _) in zip(nearest, edges, strict=True):
        g = share * d2_bar
        cross_bar = jnp.where(line, g * 2.0 * cross * inv, 0.0)
        qx_bar = jnp.where(line, -cross_bar * dy, 2.0 * qx * g)
        qy_bar = jnp.where(line, cross_bar * dx, 2.0 * qy * g)
        cols += [-qx_bar, -qy_bar, cross_bar * qy, -cross_bar * qx,
                 jnp.where(line, g * cross * cross, 0.0)]
    return cols


def _blend_pullback(row, glob, statics, pixel, mat_idx, use, x, y, square, cot):
    """Hand-written reverse derivative of the colour pass's pair values ``[w, w (c - c_k)]``
    (see ``render_soft``): the geometry by hand, the Phong colour by ``jax.vjp``.

    Written out because XLA runs the autodiff version of the geometry as many small fusions,
    several times slower than its forward; this one is a few elementwise loops. Checked against
    central differences and against forward mode in tests/test_soft.py. ``use`` is the pair
    mask without the coverage test (added here); ``x, y`` the sample in NDC (barycentrics),
    ``square`` the same in square-pixel units (distances to edges).
    """
    gl = eqx.combine(glob, statics)
    sigma, gamma, near, far = gl["sigma"], gl["gamma"], gl["near"], gl["far"]
    d2, nearest, inside, edges = _edge_distances(row, *square)
    counts = inside | (d2 < cutoff_distance(sigma) ** 2)
    use = use & counts
    sgn = jnp.where(inside, 1.0, -1.0)
    u = sgn * d2 / sigma
    # Barycentrics and depth.
    c0 = _EDGE_COLS
    lam = [row[:, c0 + k] + x * row[:, c0 + 3 + k] + y * row[:, c0 + 6 + k] for k in range(3)]
    sign = jnp.sign(lam[0] + lam[1] + lam[2])
    # d max(x, 0) / dx, with 1/2 at x = 0 exactly (pixel centres on a barycentric line), as JAX.
    pos = [jnp.where(sign * v > 0, 1.0, jnp.where(sign * v == 0, 0.5, 0.0)) for v in lam]
    mu = [jnp.maximum(sign * v, 0.0) for v in lam]
    total = mu[0] + mu[1] + mu[2]
    safe_total = jnp.where(total == 0, 1.0, total)
    bary_l = [jnp.where(total == 0, 0.0, v / safe_total) for v in mu]
    wcol = [row[:, c0 + 9 + k] for k in range(3)]
    view_depth = bary_l[0] * wcol[0] + bary_l[1] * wcol[1] + bary_l[2] * wcol[2]
    span = far - near
    z = (far - view_depth) / span
    a = (z - pixel[:, 0]) / gamma
    # d min(a, 0) / da: 1 below 0, 0 above, 1/2 at a tie (a pair as near as the winner, e.g. two
    # triangles clamped to their shared corner), as JAX's minimum and central differences have it.
    unclamped = jnp.where(use, jnp.where(a < 0, 1.0, jnp.where(a == 0, 0.5, 0.0)), 0.0)
    weight = jnp.where(use, jax.nn.sigmoid(u) * jnp.exp(jnp.where(use, jnp.minimum(a, 0.0), -jnp.inf)), 0.0)
    bary = jnp.stack(bary_l, -1)
    colour, pull_colour = jax.vjp(lambda r, g, b: _pair_colour(r, g, statics, mat_idx, b), row, glob, bary)
    # Values [w, w (c - c_k)] with cotangents [o_w, o_c].
    o_w, o_c = cot[:, 0], cot[:, 1:4]
    rel = jnp.where(use[:, None], colour - pixel[:, 1:4], 0.0)
    w_bar = o_w + jnp.sum(o_c * rel, -1)
    c_bar = jnp.where(use[:, None], weight[:, None] * o_c, 0.0)
    g_row, g_glob, b_bar = pull_colour(c_bar)
    e_bar = jnp.where(use, w_bar * weight, 0.0)  # d/d(exponent) and, times (1 - D), d/du
    z_bar = unclamped * e_bar / gamma
    u_bar = e_bar * jax.nn.sigmoid(-u)  # dw/du = w (1 - D)
    d2_bar = u_bar * sgn / sigma
    vd_bar = -z_bar / span
    b_bar = [b_bar[:, k] + vd_bar * wcol[k] for k in range(3)]
    dot = b_bar[0] * bary_l[0] + b_bar[1] * bary_l[1] + b_bar[2] * bary_l[2]
    lam_bar = [jnp.where(total != 0, pos[k] * (b_bar[k] - dot) / safe_total * sign, 0.0) for k in range(3)]
    cols = _edge_pullback(edges, nearest, d2_bar)
    cols += lam_bar + [v * x for v in lam_bar] + [v * y for v in lam_bar]
    cols += [vd_bar * bary_l[k] for k in range(3)]
    geometry = jnp.stack(cols, -1)
    g_row = g_row.at[:, :_GEOM_COLS].add(geometry)
    extra = dict(sigma=-jnp.sum(u_bar * u) / sigma, gamma=-jnp.sum(unclamped * e_bar * a) / gamma,
                 far=jnp.sum(z_bar * (1.0 - z)) / span, near=jnp.sum(z_bar * z) / span)
    for name, value in extra.items():
        if g_glob.get(name) is not None:
            g_glob[name] = g_glob[name] + value.astype(g_glob[name].dtype)
    g_pixel = jnp.concatenate([-z_bar[:, None], -c_bar], -1)
    return g_row, g_glob, g_pixel


def render_soft(
    scene: Scene, key: PRNGKeyArray | None = None, *, mode: Literal["reverse", "forward"] = "reverse",
) -> Float[Array, "H W 3"]:
    """Render ``scene`` with the soft rasterizer (``method = "soft"``): Phong colours blended by
    ``softmax_rgb_blend`` with ``render.sigma``, ``render.gamma`` and the camera's near/far.

    Differentiable in everything the scene holds, vertex positions included: in reverse mode
    (``jax.grad``) with the default ``mode="reverse"``, in forward mode (``jax.jvp``,
    ``jax.jacfwd``) with ``mode="forward"``. Shadows are not computed (every light is
    unoccluded), and one sample per pixel is taken (``spp`` ignored), as in PyTorch3D.
    """
    del key  # deterministic
    _check_mode("render_soft", mode)
    r = scene.render
    height, width = r.height, r.width
    positions, normals, faces, face_material = scene_triangles(scene)
    background = r.background.astype(scene.dtype)
    if faces.shape[0] == 0:
        return jnp.broadcast_to(background, (height, width, 3)).astype(
            jnp.float32 if scene.dtype == jnp.float32 else scene.dtype)
    clip = vertex_stage(positions, view_projection(scene))
    table = material_table(scene)
    tiny = jnp.finfo(scene.dtype).tiny
    sigma = jnp.maximum(jnp.asarray(r.sigma, scene.dtype), tiny)
    gamma = jnp.maximum(jnp.asarray(r.gamma, scene.dtype), tiny)
    near, far = scene.camera.near, scene.camera.far
    n_pix = height * width
    boxes = _soft_boxes(clip[faces], sigma, height=height, width=width,
                        cull_backfaces=r.cull_backfaces)
    rows = triangle_table(clip, faces, height=height, width=width, positions=positions, normals=normals)
    if scene.camera.orthographic:
        # Clip w is 1: the depth columns (``sum b_k w_k``) take the camera-space depth instead,
        # which is linear across the screen under a parallel projection.
        depth = -vertex_stage(positions, scene.camera.world_to_camera())[:, 2]
        c = _EDGE_COLS + 9
        rows = jnp.concatenate([rows[:, :c], depth[faces].astype(rows.dtype), rows[:, c + 3:]], -1)
    if has_textures(scene):  # the faces' corner uvs and level of detail after the shading columns
        face_uvs = scene_face_uvs(scene)
        lod = _face_half_log2_ratio(clip[faces], face_uvs, height=height, width=width)
        on_sphere = jnp.asarray(sphere_faces(scene), rows.dtype)
        rows = jnp.concatenate([rows, face_uvs.reshape(-1, 6).astype(rows.dtype),
                                lod[:, None].astype(rows.dtype), on_sphere[:, None]], -1)
    glob, statics = eqx.partition(
        dict(table=table, lights=scene.lights, camera_position=scene.camera.position,
             near=near, far=far, sigma=sigma, gamma=gamma, textures=material_textures(scene)),
        eqx.is_inexact_array)
    face_material = jnp.asarray(face_material, jnp.int32)

    # Pass 1 (no gradient): the winner of every pixel.
    _, win = _winners(*jax.lax.stop_gradient((boxes, rows, sigma, near, far)), height=height, width=width)
    win = win[:n_pix]
    has = win < faces.shape[0]

    # The winners' values, per pixel (differentiable, ordinary autodiff).
    ii, jj = jnp.divmod(jnp.arange(n_pix, dtype=jnp.int32), width)
    x, y = _sample_ndc(ii, jj, height, width, scene.dtype)
    k = jnp.where(has, win, 0)
    row_k = rows[k]
    u_k, _ = _coverage(row_k, *_square(x, y, height, width), sigma)
    bary_k, depth_k = _clamped_barycentrics(row_k, x, y)
    z_k = (far - depth_k) / (far - near)
    c_k = _pair_colour(row_k, glob, statics, face_material[k], bary_k)
    c_k = jnp.where(has[:, None], c_k, background)
    z_max = jnp.where(has, jnp.maximum(z_k, BLEND_EPS), BLEND_EPS)
    w_k = jnp.where(has, jax.nn.sigmoid(u_k) * jnp.exp(jnp.minimum((z_k - z_max) / gamma, 0.0)), 0.0)

    # Pass 2: the other pairs, relative to the winner, through the custom VJP.
    def value_fn(ints, row, g, pixel, t, i, j, valid, pix):
        win_, fmat = ints
        gl = eqx.combine(g, statics)
        xs, ys = _sample_ndc(i, j, height, width, row.dtype)
        u, counts = _coverage(row, *_square(xs, ys, height, width), gl["sigma"])
        bary, view_depth = _clamped_barycentrics(row, xs, ys)
        z = (gl["far"] - view_depth) / (gl["far"] - gl["near"])
        use = valid & counts & (t != win_[pix])
        # Double where: pairs that do not count may sit far above z_max (exp overflow); pairs
        # that tie with the winner up to rounding are clamped to its weight, never above it.
        expo = jnp.where(use, jnp.minimum((z - pixel[:, 0]) / gl["gamma"], 0.0), -jnp.inf)
        weight = jnp.where(use, jax.nn.sigmoid(u) * jnp.exp(expo), 0.0)
        colour = _pair_colour(row, g, statics, fmat[t], bary)
        rel = jnp.where(use[:, None], colour - pixel[:, 1:4], 0.0)
        return jnp.concatenate([weight[:, None], weight[:, None] * rel], -1)

    def pullback(ints, row, g, pixel, t, i, j, valid, pix, cot):
        win_, fmat = ints
        xs, ys = _sample_ndc(i, j, height, width, row.dtype)
        use = valid & (t != win_[pix])
        return _blend_pullback(row, g, statics, pixel, fmat[t], use, xs, ys,
                               _square(xs, ys, height, width), cot)

    value_fn.pullback = pullback
    pixel = jnp.concatenate([z_max[:, None], c_k], -1)
    pixel = jnp.concatenate([pixel, jnp.zeros((1, 4), pixel.dtype)], 0)  # the reject slot
    ints = (jnp.append(win, faces.shape[0]).astype(jnp.int32), face_material)
    sums = _sums(mode, value_fn, (width, n_pix, SOFT_BUDGET, 4), boxes, ints, rows, glob, pixel)
    others, rel = sums[:n_pix, 0], sums[:n_pix, 1:4]
    delta = jnp.maximum(jnp.exp((BLEND_EPS - z_max) / gamma), BLEND_EPS)
    img = c_k + (rel + delta[:, None] * (background - c_k)) / (w_k + others + delta)[:, None]
    img = img.reshape(height, width, 3)
    return img.astype(jnp.float32) if scene.dtype == jnp.float32 else img

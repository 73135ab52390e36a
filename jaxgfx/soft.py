"""The soft rasterizer (SoftRas, Liu et al. 2019) with PyTorch3D's ``softmax_rgb_blend``.

Every triangle j covers a pixel softly, with probability

    D_j = sigmoid(delta_j d_j^2 / sigma),   delta_j = +1 inside, -1 outside,

where ``d_j`` is the distance, in NDC units, from the pixel's sample to the boundary of the
triangle (clipped to the near plane, as in the hard rasterizer). The silhouette is
``1 - prod_j (1 - D_j)``; the colour is a softmax over normalised inverse depth,

    z_inv_j = (far - z_j) / (far - near),   w_j = D_j exp((z_inv_j - z_max) / gamma),
    C = (sum_j w_j c_j + w_b C_bg) / (sum_j w_j + w_b),   w_b = max(exp((eps - z_max)/gamma), eps),

with ``z_j`` the view depth of the point of triangle j nearest the sample (barycentrics
clamped to the triangle), ``c_j`` its Phong colour and ``eps = 1e-10``: PyTorch3D's
``softmax_rgb_blend`` term for term, with the same sigma and gamma. As sigma, gamma -> 0 it
tends to the hard rasterizer's image.

Numerics, so that sigma and gamma down to 1e-9 stay finite in float32 (value and gradient):
``log(1 - D) = -softplus(delta d^2 / sigma)`` (the product is a sum of logs, the silhouette
``-expm1`` of it), the softmax is max-subtracted (``z_max`` per pixel, which makes every
exponent <= 0), and divisions are guarded.

Which triangles count: only those with ``D_j > 1e-4`` somewhere, i.e. within
``d_cut = sqrt(sigma log(1/1e-4 - 1))`` of a pixel (PyTorch3D's ``blur_radius``). Every such
(triangle, pixel) pair is visited by the hard rasterizer's pair sweep over bounding boxes grown
by ``d_cut`` (``jaxgfx.raster._bins``), so *all* triangles within the cut-off are blended, not
the K nearest (PyTorch3D's ``faces_per_pixel``): the two agree whenever K is at least the
number of triangles within the cut-off of a pixel.

Gradients: the sweep is a while loop, so the sums over pairs are a ``jax.custom_vjp`` whose
backward pass sweeps the same pairs again and pulls each block's cotangents back with
``jax.vjp``. Memory stays at one block of pairs; nothing of size pixels x triangles exists.
``z_max`` enters with its gradient stopped (the softmax does not depend on it except through
the ``eps`` clamp of ``w_b``, a 1e-10 relative effect).
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int, PRNGKeyArray

from ._safe import safe_div
from .raster._bins import sweep
from .raster._clip import near_polygon
from .raster._coverage import bounding_boxes, edge_setup
from .raster._fragments import Fragments
from .raster._pipeline import shade_fragments, vertex_stage, view_projection
from .raster._rasterize import check_mesh_args, perspective_barycentrics
from .scene._types import Scene
from .tessellate import scene_triangles
from .world import material_table

__all__ = [
    "soft_silhouette",
    "soft_fragments",
    "render_soft",
    "cutoff_distance",
    "PROBABILITY_THRESHOLD",
    "BLEND_EPS",
]

PROBABILITY_THRESHOLD = 1e-4  # D_j below this is treated as 0 (PyTorch3D's blur_radius rule)
BLEND_EPS = 1e-10  # softmax_rgb_blend's eps: background depth and weight floor
SOFT_BUDGET = 1 << 13  # pairs per block: the backward pass keeps Phong residuals per pair


def cutoff_distance(sigma: Float[Array, ""]) -> Float[Array, ""]:
    """``d_cut = sqrt(sigma log(1/t - 1))``: beyond it (outside) ``D < t = 1e-4`` (NDC units)."""
    return jnp.sqrt(sigma * np.log(1.0 / PROBABILITY_THRESHOLD - 1.0))


def _check_sigma(name: str, value) -> None:
    if not isinstance(value, jax.core.Tracer):
        v = np.asarray(value)
        if v.shape != () or not np.isfinite(v) or v <= 0:
            raise ValueError(f"{name} must be a positive finite scalar, got {value!r}; "
                             "typical values are 1e-5 .. 1e-3 (smaller is sharper)")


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
    ``fragments.depth`` the NDC depth and ``fragments.dist`` the signed squared NDC distance to
    the clipped triangle's boundary (negative inside); ``view_depth`` is ``sum b_k w_k``, the
    camera-space depth for a perspective projection. ``tri_id`` is left 0 (the caller knows it).
    """
    poly = near_polygon(tri, height=height, width=width)
    edges, area2 = edge_setup(poly)
    sx, sy = 2.0 / width, -2.0 / height  # pixel -> NDC scale; distances are measured in NDC
    px, py = (x + 1) * (width / 2), (1 - y) * (height / 2)  # the sample in pixel coordinates
    inside = (poly.count > 0) & (area2 != 0)
    d2 = None
    for (ux, uy, dx, dy, sign, _, valid), (ax, ay, bx, by, _) in zip(edges, poly.edges, strict=True):
        ef = sign * (dx * (py - uy) - dy * (px - ux))
        inside = inside & ((ef > 0) | ~valid)
        seg = _segment_dist2(x, y, ax * sx - 1, ay * sy + 1, bx * sx - 1, by * sy + 1)
        seg = jnp.where(valid, seg, jnp.inf)
        d2 = seg if d2 is None else jnp.minimum(d2, seg)
    d2 = jnp.where(jnp.isfinite(d2), d2, 0.0)
    bary, _ = perspective_barycentrics(tri, x, y)
    clamped = jnp.maximum(bary, 0.0)
    clamped = safe_div(clamped, jnp.sum(clamped, -1, keepdims=True))
    view_depth = jnp.sum(clamped * tri[..., 3], -1)
    depth = safe_div(jnp.sum(clamped * tri[..., 2], -1), view_depth)
    dist = jnp.where(inside, -d2, d2)
    frags = Fragments(tri_id=jnp.zeros(jnp.shape(x), jnp.int32), bary=clamped, depth=depth, dist=dist)
    return frags, view_depth, inside


# --- Sums over (triangle, pixel) pairs with a custom VJP ------------------------------------------

def _pixel_of(i, j, valid, width, n_pix):
    return jnp.where(valid, i * width + j, n_pix)


@functools.partial(jax.custom_vjp, nondiff_argnums=(0, 1))
def _pair_sums(pair_fn, config, boxes, ints, diff, pixel):
    """``sums[p] = sum over pairs (t, p) of pair_fn(...)``; a tuple of ``(H*W + 1, ...)`` arrays."""
    return _forward(pair_fn, config, boxes, ints, diff, pixel)


def _forward(pair_fn, config, boxes, ints, diff, pixel):
    width, n_pix, budget = config
    lanes = jnp.zeros(budget, jnp.int32)
    shapes = jax.eval_shape(lambda d: pair_fn(ints, d, jax.tree.map(lambda a: a[lanes], pixel),
                                              lanes, lanes, lanes, lanes > 0), diff)
    init = tuple(jnp.zeros((n_pix + 1,) + s.shape[1:], s.dtype) for s in shapes)

    def body(sums, t, i, j, valid):
        pix = _pixel_of(i, j, valid, width, n_pix)
        vals = pair_fn(ints, diff, jax.tree.map(lambda a: a[pix], pixel), t, i, j, valid)
        return tuple(s.at[pix].add(v) for s, v in zip(sums, vals, strict=True))

    return sweep(boxes, body, init, budget=budget)


def _pair_sums_fwd(pair_fn, config, boxes, ints, diff, pixel):
    return _forward(pair_fn, config, boxes, ints, diff, pixel), (boxes, ints, diff, pixel)


def _pair_sums_bwd(pair_fn, config, residuals, cotangents):
    boxes, ints, diff, pixel = residuals
    width, n_pix, budget = config
    # A constant leaf of ``diff`` (e.g. a Python-float sigma) made XLA compile this loop ~30x
    # slower (measured); the barrier keeps every leaf a runtime value.
    diff = jax.lax.optimization_barrier(diff)

    def body(acc, t, i, j, valid):
        pix = _pixel_of(i, j, valid, width, n_pix)
        pix_data = jax.tree.map(lambda a: a[pix], pixel)
        _, pull = jax.vjp(lambda d: pair_fn(ints, d, pix_data, t, i, j, valid), diff)
        (grad,) = pull(tuple(g[pix] for g in cotangents))
        return jax.tree.map(jnp.add, acc, grad)

    grads = sweep(boxes, body, jax.tree.map(jnp.zeros_like, diff), budget=budget)
    none = lambda tree: jax.tree.map(lambda _: None, tree)  # noqa: E731
    return None, none(ints), grads, none(pixel)


_pair_sums.defvjp(_pair_sums_fwd, _pair_sums_bwd)


def _sample_ndc(i, j, height, width, dtype):
    x = (j.astype(dtype) + 0.5) * (2.0 / width) - 1.0
    y = 1.0 - (i.astype(dtype) + 0.5) * (2.0 / height)
    return x, y


def _soft_boxes(tri, sigma, *, height, width, cull_backfaces=False):
    cut = jax.lax.stop_gradient(cutoff_distance(sigma))
    return bounding_boxes(jax.lax.stop_gradient(tri), height=height, width=width,
                          cull_backfaces=cull_backfaces, margin_x=cut * (width / 2),
                          margin_y=cut * (height / 2))


def _coverage_terms(frags: Fragments, inside, sigma, valid):
    """``(counts, log(1 - D))`` of pairs: counts = inside or within the cut-off."""
    sigma = jnp.maximum(sigma, jnp.finfo(frags.dist.dtype).tiny)
    d2 = jnp.abs(frags.dist)
    counts = valid & (inside | (d2 < cutoff_distance(sigma) ** 2))
    u = -frags.dist / sigma  # delta d^2 / sigma
    return counts, jnp.where(counts, -jax.nn.softplus(u), 0.0), jax.nn.sigmoid(u)


def soft_silhouette(
    clip: Float[Array, "V 4"],
    faces: Int[Array, "F 3"],
    *,
    height: int,
    width: int,
    sigma: float | Float[Array, ""],
) -> Float[Array, "H W"]:
    """SoftRas silhouette ``1 - prod_j (1 - D_j)`` of clip-space triangles (Liu et al. 2019).

    Differentiable in ``clip`` (and ``sigma``). ``D_j = sigmoid(delta_j d_j^2 / sigma)`` with
    ``d_j`` the NDC distance from pixel ``(i, j)``'s centre to triangle j (near-clipped),
    computed as a sum of ``log(1 - D_j)`` so that it is exact for sigma down to 1e-9.
    """
    clip, faces = check_mesh_args("soft_silhouette", clip, faces, height, width)
    _check_sigma("soft_silhouette: sigma", sigma)
    if faces.shape[0] == 0:
        return jnp.zeros((height, width), clip.dtype)
    # Compiled once per image size and mesh shape, also when called eagerly; sigma is an argument.
    return _silhouette(clip, faces, jnp.asarray(sigma, clip.dtype), height=height, width=width)


@functools.partial(jax.jit, static_argnames=("height", "width"))
def _silhouette(clip, faces, sigma, *, height, width):
    boxes = _soft_boxes(clip[faces], sigma, height=height, width=width)

    def pair_fn(ints, diff, pixel, t, i, j, valid):
        c, s = diff
        x, y = _sample_ndc(i, j, height, width, c.dtype)
        frags, _, inside = soft_fragments(c[ints[t]], x, y, height=height, width=width)
        _, log_q, _ = _coverage_terms(frags, inside, s, valid)
        return (log_q,)

    n_pix = height * width
    (log_sum,) = _pair_sums(pair_fn, (width, n_pix, 1 << 15), boxes, faces, (clip, sigma), ())
    return -jnp.expm1(log_sum[:n_pix]).reshape(height, width)


def render_soft(scene: Scene, key: PRNGKeyArray | None = None) -> Float[Array, "H W 3"]:
    """Render ``scene`` with the soft rasterizer (``method = "soft"``): Phong colours blended by
    ``softmax_rgb_blend`` with ``render.sigma``, ``render.gamma`` and the camera's near/far.

    Differentiable in everything the scene holds, vertex positions included. Shadows are not
    computed (every light is unoccluded), and one sample per pixel is taken (``spp`` ignored),
    as in PyTorch3D.
    """
    del key  # deterministic
    r = scene.render
    height, width = r.height, r.width
    positions, normals, faces, face_material = scene_triangles(scene)
    clip = vertex_stage(positions, view_projection(scene))
    table = material_table(scene)
    sigma = jnp.asarray(r.sigma, scene.dtype)
    gamma = jnp.asarray(r.gamma, scene.dtype)
    near, far = scene.camera.near, scene.camera.far
    n_pix = height * width
    background = r.background.astype(scene.dtype)
    if faces.shape[0] == 0:
        return jnp.broadcast_to(background, (height, width, 3)).astype(jnp.float32)
    boxes = _soft_boxes(clip[faces], sigma, height=height, width=width,
                        cull_backfaces=r.cull_backfaces)

    def inv_depth(view_depth, near, far):
        return (far - view_depth) / (far - near)

    # Pass 1 (no gradient): z_max per pixel over the pairs that count.
    clip_ng, sigma_ng = jax.lax.stop_gradient((clip, sigma))
    near_ng, far_ng = jax.lax.stop_gradient((near, far))

    def zmax_body(zmax, t, i, j, valid):
        x, y = _sample_ndc(i, j, height, width, clip_ng.dtype)
        frags, view_depth, inside = soft_fragments(clip_ng[faces[t]], x, y, height=height, width=width)
        counts, _, _ = _coverage_terms(frags, inside, sigma_ng, valid)
        pix = jnp.where(counts, _pixel_of(i, j, valid, width, n_pix), n_pix)
        return zmax.at[pix].max(jnp.where(counts, inv_depth(view_depth, near_ng, far_ng), 0.0))

    zmax = sweep(boxes, zmax_body, jnp.zeros(n_pix + 1, scene.dtype), budget=1 << 15)
    zmax = jnp.maximum(zmax, BLEND_EPS)

    # Pass 2: the sums, differentiable through the custom VJP.
    diff_tree = dict(clip=clip, positions=positions, normals=normals, table=table, scene=scene,
                     sigma=sigma, gamma=gamma)
    diff, static = eqx.partition(diff_tree, eqx.is_inexact_array)
    ints = (faces, face_material, static)

    def pair_fn(ints, diff, pixel, t, i, j, valid):
        faces_, face_material_, static_ = ints
        d = eqx.combine(diff, static_)
        (zmax_p,) = pixel
        x, y = _sample_ndc(i, j, height, width, d["clip"].dtype)
        frags, view_depth, inside = soft_fragments(d["clip"][faces_[t]], x, y,
                                                   height=height, width=width)
        frags = eqx.tree_at(lambda f: f.tri_id, frags, t)
        counts, log_q, prob = _coverage_terms(frags, inside, d["sigma"], valid)
        sc = d["scene"]
        z_inv = inv_depth(view_depth, sc.camera.near, sc.camera.far)
        g = jnp.maximum(d["gamma"], jnp.finfo(z_inv.dtype).tiny)
        # Double where: pairs that do not count may have z_inv > z_max (exp overflow).
        expo = jnp.where(counts, (z_inv - zmax_p) / g, -jnp.inf)
        weight = jnp.where(counts, prob * jnp.exp(expo), 0.0)
        colour, _, _ = shade_fragments(sc, d["table"], d["positions"], d["normals"], faces_,
                                       face_material_, frags)
        colour = jnp.where(counts[:, None], colour, 0.0)
        return log_q, weight[:, None] * colour, weight

    log_sum, num, den = _pair_sums(pair_fn, (width, n_pix, SOFT_BUDGET), boxes, ints, diff, (zmax,))
    g = jnp.maximum(gamma, jnp.finfo(gamma.dtype).tiny)
    delta = jnp.maximum(jnp.exp((BLEND_EPS - zmax) / g), BLEND_EPS)
    img = (num + delta[:, None] * background) / (den + delta)[:, None]
    img = img[:n_pix].reshape(height, width, 3)
    return img.astype(jnp.float32) if scene.dtype == jnp.float32 else img

"""``rasterize``: clip-space triangles to a G-buffer (triangle id, barycentrics, depth).

The stages of lecture notes 3.2 after the vertex shader, with OpenGL's rules for any clip-space
input (not only the kit's own projections):

1. trivial reject by outcodes (:func:`outcodes`): a face wholly outside one plane of the view
   volume costs nothing more;
2. coverage of pixel centres by the triangle clipped to ``-w <= z <= w`` (near *and* far plane,
   before the divide), with the top-left rule: 2D homogeneous rasterization (Olano and Greer
   1997, ``_coverage.homogeneous_coverage``), which needs no clipped polygon per pair and never
   divides by a corner's ``w``; only the bounding boxes are built from the clipped polygon;
3. the z-buffer (lecture notes Algorithm 1, the nearest fragment winning): binned by triangle
   size (``_bins``), each chunk of pairs merged with two scatter-min passes, depth then triangle
   index, so ties go to the lower index exactly. The depth compared is NDC ``z/w`` (OpenGL), or,
   with ``depth_key="clip_z"``, clip-space ``z``: the same order for one perspective or
   orthographic projection, and float32 keeps it apart at any near/far ratio (NDC z cannot tell
   100 from 100.5 at near/far = 1e-4/1e6). ``render_raster`` asks for the latter, since all its
   vertices come from the camera's one perspective matrix;
4. perspective-correct barycentrics of each pixel's winner with respect to the *original*
   triangle, from its homogeneous 2D coordinates: no divide by w, so they are right for
   triangles that cross the near plane too, and differentiable in ``clip``; ``depth`` is the
   winner's NDC ``z/w``.

Coverage and visibility are discrete (no gradient); barycentrics and depth are recomputed from
``clip`` per pixel, so gradients flow to interior fragments' attributes and positions, as in
nvdiffrast's ``rasterize``; :func:`jaxgfx.raster.antialias` adds the gradients at silhouettes.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .._safe import axis_sum, safe_div
from ._bins import DEFAULT_BUDGET, sweep
from ._coverage import (
    DEPTH_KEYS,
    clip_boxes,
    corner_boxes,
    edge_table,
    inside_volume,
    table_coverage,
)
from ._fragments import Fragments, check_faces

__all__ = ["rasterize", "overdraw", "outcodes", "face_survivors", "perspective_barycentrics", "sample_positions",
           "check_mesh_args", "bounding_boxes", "face_boxes"]

bounding_boxes = clip_boxes  # the boxes rasterize bins with (triangles clipped to -w <= z <= w)

_NO_TRIANGLE = np.iinfo(np.int32).max


def check_mesh_args(name: str, clip, faces, height, width) -> tuple[Array, Array]:
    """Shape and type checks before tracing (ValueError naming the argument and the fix)."""
    clip = jnp.asarray(clip)
    if clip.ndim != 2 or clip.shape[-1] != 4:
        raise ValueError(f"{name}: clip must be (V, 4) homogeneous clip-space positions, got shape "
                         f"{clip.shape}; use transform_points-style [p, 1] @ (proj @ view).T")
    if not jnp.issubdtype(clip.dtype, jnp.floating):
        raise ValueError(f"{name}: clip must be a float array, got {clip.dtype}")
    faces = check_faces(name, faces)
    for arg, v in (("height", height), ("width", width)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"{name}: {arg} must be a positive Python int, got {v!r}")
    if not isinstance(faces, jax.core.Tracer):
        f = np.asarray(faces)
        if f.size and (f.min() < 0 or f.max() >= clip.shape[0]):
            have = (f"vertices 0..{clip.shape[0] - 1}" if clip.shape[0] else
                    "no vertices: clip has shape (0, 4)")
            raise ValueError(f"{name}: faces index {have}, found {f.min()}..{f.max()}")
        if f.size and not isinstance(clip, jax.core.Tracer):
            # A non-finite corner makes every edge function NaN: its faces would vanish from
            # the image (or, through the barycentrics, poison gradients) without a word.
            bad = ~np.all(np.isfinite(np.asarray(clip)), axis=1)
            used = np.flatnonzero(bad[f].any(axis=1))
            if used.size:
                k = int(f[used[0]][bad[f[used[0]]]][0])
                raise ValueError(f"{name}: clip[{k}] = {np.asarray(clip)[k].tolist()} is not finite "
                                 f"({used.size} faces use non-finite vertices); drop those faces or "
                                 "fix the vertices")
    return clip, faces.astype(jnp.int32)


def sample_positions(
    height: int, width: int, offsets: Float[Array, "H W 2"] | None, dtype
) -> tuple[Float[Array, "H W"], Float[Array, "H W"]]:
    """Pixel coordinates ``(X, Y)`` of each pixel's sample: its centre plus ``offsets``."""
    px = jnp.broadcast_to(jnp.arange(width, dtype=dtype) + 0.5, (height, width))
    py = jnp.broadcast_to((jnp.arange(height, dtype=dtype) + 0.5)[:, None], (height, width))
    if offsets is not None:
        px = px + offsets[..., 0].astype(dtype)
        py = py + offsets[..., 1].astype(dtype)
    return px, py


def perspective_barycentrics(
    tri: Float[Array, "*S 3 4"], x: Float[Array, "*S"], y: Float[Array, "*S"]
) -> tuple[Float[Array, "*S 3"], Float[Array, "*S"]]:
    """Barycentrics and NDC depth of the point of ``tri`` seen at NDC ``(x, y)``.

    The point ``P = sum b_k C_k`` of the clip-space triangle projects to ``(x, y)`` when
    ``sum b_k (x_k - x w_k) = 0`` and ``sum b_k (y_k - y w_k) = 0``; with ``sum b_k = 1`` the
    solution is the normalised cross product of those two coefficient vectors (Olano and Greer
    1997). These are the perspective-correct (clip-space) barycentrics; depth is ``P_z / P_w``.
    """
    a = tri[..., 0] - x[..., None] * tri[..., 3]
    b = tri[..., 1] - y[..., None] * tri[..., 3]
    lam = jnp.stack([
        a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
        a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
        a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
    ], axis=-1)
    bary = safe_div(lam, axis_sum(lam, axis=-1, keepdims=True))
    depth = safe_div(axis_sum(bary * tri[..., 2], -1), axis_sum(bary * tri[..., 3], -1))
    return bary, depth


def outcodes(clip: Float[Array, "V 4"]) -> Int[Array, " V"]:
    """Cohen-Sutherland outcodes in homogeneous clip space (Blinn and Newell 1978): one bit per
    plane of the view volume the vertex is outside of: ``x < -w, x > w, y < -w, y > w,
    z < -w`` (behind the near plane), ``z > w`` (beyond the far plane)."""
    x, y, z, w = clip[:, 0], clip[:, 1], clip[:, 2], clip[:, 3]
    bits = [x < -w, x > w, y < -w, y > w, z < -w, z > w]
    return sum(b.astype(jnp.int32) << k for k, b in enumerate(bits))


def face_survivors(clip: Float[Array, "V 4"], faces: Int[Array, "F 3"]) -> Array:
    """Faces not trivially rejected: no outcode bit is shared by all three corners (see
    :func:`outcodes`). A rejected face covers no sample; a survivor may or may not."""
    cf = outcodes(clip)[faces]
    return (cf[:, 0] & cf[:, 1] & cf[:, 2]) == 0


CULL_CHUNK = 4096  # faces per chunk of the clipping pass (faces that cross the near or far plane)


def face_boxes(
    clip: Float[Array, "V 4"], faces: Int[Array, "F 3"], *, height: int, width: int,
    cull_backfaces: bool, jitter: bool, chunk: int = CULL_CHUNK,
) -> tuple[Float[Array, "F 3 4"], Int[Array, "F 4"]]:
    """Trivial reject, then each face's pixel box for :func:`sweep`: ``(tri, boxes)`` with
    ``tri`` the clip-space corners and ``boxes`` as :func:`bounding_boxes` (zero rows for faces
    that are rejected or touch no sample).

    A face whose three corners share an outcode bit lies wholly outside that plane of the view
    volume (every point of it is a convex combination of its corners, and the planes are linear
    in clip space), so no sample can see it: behind the camera or the near plane, beyond the far
    plane, or off screen to one side. A face whose three corners lie inside the near and far
    planes (``_coverage.inside_volume``, the usual case) gets the box of its projected corners
    (``_coverage.corner_boxes``). Only the rest, survivors that cross the near or far plane, need
    the clipped polygon's box (``_coverage.clip_boxes``); they are taken in chunks of ``chunk``
    faces, and a chunk without one is never visited.
    """
    n = faces.shape[0]
    tri = clip[faces]
    live = face_survivors(clip, faces)
    inner = inside_volume(clip)[faces]
    simple = inner[:, 0] & inner[:, 1] & inner[:, 2]
    boxes = corner_boxes(tri, height=height, width=width, cull_backfaces=cull_backfaces,
                         jitter=jitter)
    boxes = jnp.where((live & simple)[:, None], boxes, 0)
    need = live & ~simple
    chunk = int(min(chunk, n))
    n_chunks = -(-n // chunk)
    # The last chunk is the last ``chunk`` faces (it overlaps the one before: faces clipped twice
    # give the same box), so nothing is padded or copied.
    tail = n_chunks * chunk - n
    chunk_need = jnp.any(jnp.pad(need, (0, tail)).reshape(n_chunks, chunk), axis=1)
    n_need = jnp.sum(chunk_need).astype(jnp.int32)
    need_chunks = jnp.nonzero(chunk_need, size=n_chunks, fill_value=0)[0].astype(jnp.int32)

    def step(state):
        k, boxes = state
        first = jnp.minimum(need_chunks[k] * chunk, n - chunk).astype(jnp.int32)
        zero = jnp.int32(0)
        clipped = clip_boxes(jax.lax.dynamic_slice(tri, (first, zero, zero), (chunk, 3, 4)),
                             height=height, width=width, cull_backfaces=cull_backfaces,
                             jitter=jitter)
        mine = jax.lax.dynamic_slice(need, (first,), (chunk,))[:, None]
        old = jax.lax.dynamic_slice(boxes, (first, zero), (chunk, 4))
        return k + 1, jax.lax.dynamic_update_slice(boxes, jnp.where(mine, clipped, old), (first, zero))

    _, boxes = jax.lax.while_loop(lambda st: st[0] < n_need, step, (jnp.int32(0), boxes))
    return tri, boxes


def _visible_triangles(
    clip: Float[Array, "V 4"], faces: Int[Array, "F 3"], *, height: int, width: int,
    cull_backfaces: bool, offsets: Float[Array, "H W 2"] | None, budget: int, depth_key: str,
) -> Int[Array, "H W"]:
    """The z-buffer pass: index of the nearest triangle per pixel sample, -1 where none."""
    tri, boxes = face_boxes(clip, faces, height=height, width=width,
                            cull_backfaces=cull_backfaces, jitter=offsets is not None)
    n_pix = height * width
    if offsets is not None:
        off_x = jnp.append(offsets[..., 0].reshape(-1), 0.0).astype(tri.dtype)
        off_y = jnp.append(offsets[..., 1].reshape(-1), 0.0).astype(tri.dtype)

    # The edge functions' set-up, once per face; each pair gathers its face's row.
    table = edge_table(tri, height=height, width=width, cull_backfaces=cull_backfaces)

    def body(carry, t, i, j, valid):
        zbuf, best = carry
        pix = jnp.where(valid, i * width + j, n_pix)  # the extra last slot swallows rejects
        px = j.astype(tri.dtype) + 0.5
        py = i.astype(tri.dtype) + 0.5
        if offsets is not None:
            px, py = px + off_x[pix], py + off_y[pix]
        depth = table_coverage(table[t], px, py, depth_key=depth_key)
        depth = jnp.where(valid, depth, jnp.inf)
        ok = depth < jnp.inf
        pix = jnp.where(ok, pix, n_pix)
        new = zbuf.at[pix].min(depth)
        # Pixels whose nearest depth just dropped forget their old winner (a pass over the
        # image, no scatter); then the lowest index among this block's pairs at exactly that
        # depth wins (ties to the lower index).
        best = jnp.where(new < zbuf, _NO_TRIANGLE, best)
        best = best.at[pix].min(jnp.where(ok & (depth == new[pix]), t, _NO_TRIANGLE))
        return new, best

    init = (jnp.full(n_pix + 1, jnp.inf, tri.dtype), jnp.full(n_pix + 1, _NO_TRIANGLE, jnp.int32))
    _, best = sweep(boxes, body, init, budget=budget, max_pixels=n_pix)
    best = best[:n_pix].reshape(height, width)
    return jnp.where(best == _NO_TRIANGLE, -1, best)


def rasterize(
    clip: Float[Array, "V 4"],
    faces: Int[Array, "F 3"],
    *,
    height: int,
    width: int,
    cull_backfaces: bool = False,
    offsets: Float[Array, "H W 2"] | None = None,
    budget: int = DEFAULT_BUDGET,
    depth_key: str = "ndc",
) -> Fragments:
    """Hard rasterization of clip-space triangles into a ``(height, width)`` G-buffer.

    Args:
      clip: ``(V, 4)`` vertex positions in clip space (after the projection matrix, before the
        divide by w).
      faces: ``(F, 3)`` int vertex indices.
      height, width: image size; pixel ``(i, j)`` samples NDC ``(2(j+0.5)/W - 1, 1 - 2(i+0.5)/H)``.
      cull_backfaces: drop triangles that are clockwise in NDC (OpenGL's default front face CCW).
      offsets: optional ``(H, W, 2)`` sample offsets in pixel units in [-0.5, 0.5) (x right,
        y down, as ``jaxgfx.camera.sample_offsets``), for supersampling.
      budget: pairs per block of the binned sweep (memory / speed trade-off; results identical).
      depth_key: what the z-buffer compares. ``"ndc"`` (default, OpenGL): NDC depth ``z/w``, right
        for any clip-space input. ``"clip_z"``: clip-space ``z``, the same order when every
        vertex comes from one perspective or orthographic projection (``z_c = a w - b``,
        ``a, b >= 0``), and far better conditioned: at near/far = 1e-10, float32 NDC depth
        cannot tell 100 from 100.5, clip z can. ``render_raster`` uses it for its own geometry.

    Returns:
      :class:`Fragments` with ``tri_id (H, W)``, ``bary (H, W, 3)``, ``depth (H, W)``.
      OpenGL's rules: a pixel is covered when its sample is inside the triangle clipped to
      ``-w <= z <= w`` (near and far plane, before the divide, so no fragment has ``w <= 0``),
      by the top-left rule; the nearest covering triangle (smallest key) wins, exact ties going
      to the lower face index; ``depth`` is the winner's NDC depth ``z/w`` at the sample.
    """
    clip, faces = check_mesh_args("rasterize", clip, faces, height, width)
    if depth_key not in DEPTH_KEYS:
        raise ValueError(f"rasterize: depth_key must be one of {DEPTH_KEYS}, got {depth_key!r}; "
                         "'ndc' is right for any clip-space input")
    if offsets is not None and jnp.shape(offsets) != (height, width, 2):
        raise ValueError(f"rasterize: offsets must have shape ({height}, {width}, 2), got "
                         f"{jnp.shape(offsets)}; pass one sample's offsets, e.g. sample_offsets(...)[s]")
    if faces.shape[0] == 0:
        tri_id = jnp.full((height, width), -1, jnp.int32)
    else:
        tri_id = _visible_triangles(
            jax.lax.stop_gradient(clip), faces, height=height, width=width,
            cull_backfaces=cull_backfaces,
            offsets=None if offsets is None else jax.lax.stop_gradient(offsets), budget=budget,
            depth_key=depth_key)
    mask = tri_id >= 0
    px, py = sample_positions(height, width, offsets, clip.dtype)
    x = px * (2.0 / width) - 1.0
    y = 1.0 - py * (2.0 / height)
    if faces.shape[0] == 0:
        return Fragments(tri_id, jnp.zeros((height, width, 3), clip.dtype),
                         jnp.full((height, width), jnp.inf, clip.dtype))
    # Differentiable in ``clip``: the winners' corners, gathered per pixel (never for all faces).
    bary, depth = perspective_barycentrics(clip[faces[jnp.maximum(tri_id, 0)]], x, y)
    bary = jnp.where(mask[..., None], bary, 0.0)
    depth = jnp.where(mask, depth, jnp.inf)
    return Fragments(tri_id=tri_id, bary=bary, depth=depth)


def overdraw(
    clip: Float[Array, "V 4"],
    faces: Int[Array, "F 3"],
    *,
    height: int,
    width: int,
    cull_backfaces: bool = False,
    budget: int = DEFAULT_BUDGET,
) -> Int[Array, "H W"]:
    """How many triangles cover each pixel centre (same coverage test as :func:`rasterize`,
    before the depth test). A closed mesh seen from outside without culling gives 2 inside its
    silhouette; a mesh without overlaps gives exactly 1 wherever it is (the top-left rule)."""
    clip, faces = check_mesh_args("overdraw", clip, faces, height, width)
    n_pix = height * width
    if faces.shape[0] == 0:
        return jnp.zeros((height, width), jnp.int32)
    tri = jax.lax.stop_gradient(clip[faces])
    boxes = clip_boxes(tri, height=height, width=width, cull_backfaces=cull_backfaces)

    table = edge_table(tri, height=height, width=width, cull_backfaces=cull_backfaces)

    def body(count, t, i, j, valid):
        depth = table_coverage(table[t], j.astype(tri.dtype) + 0.5, i.astype(tri.dtype) + 0.5)
        hit = valid & (depth < jnp.inf)
        return count.at[jnp.where(hit, i * width + j, n_pix)].add(1)

    count = sweep(boxes, body, jnp.zeros(n_pix + 1, jnp.int32), budget=budget, max_pixels=n_pix)
    return count[:n_pix].reshape(height, width)

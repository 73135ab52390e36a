"""``antialias``: analytic coverage at silhouette edges, so image gradients reach the vertices
that form them (Laine et al. 2020, "Modular Primitives for High-Performance Differentiable
Rendering", section 3.3; nvdiffrast's ``antialias``).

A hard rasterizer's image is piecewise constant in the geometry wherever a pixel changes
triangle: moving a silhouette edge changes which pixels it covers only in jumps, so it has no
gradient there. This op looks at every pair of horizontally or vertically adjacent pixels
whose triangle ids differ. Of the two, the *front* triangle (the one nearer in NDC depth, or
the only one, where the other pixel is background) covers its own pixel's centre ``A``; the
edge through which the segment from ``A`` to the other centre ``B`` leaves it is found, and if
that edge is a **silhouette edge** (a mesh boundary, or one whose neighbouring triangle lies on
the same side of it on screen, i.e. folds behind), the crossing point at a distance ``t`` (in
pixels, 0..1) from ``A`` says how much of the pixel pair the front triangle covers:

- ``t < 1/2``: the edge is in ``A``'s half; ``A``'s colour becomes
  ``c_A + (1/2 - t)(c_B - c_A)``;
- ``t > 1/2``: the triangle reaches into ``B``'s half; ``c_B + (t - 1/2)(c_A - c_B)``.

For an edge across the pair this is the exact area coverage of the pixel by the half-plane
(box filter along the pair's direction). Each pair only looks at edges steeper than 45 degrees
to its direction (horizontal pairs: edges nearer vertical; vertical pairs: nearer horizontal),
so one edge is blended once. When the segment leaves the front triangle through an edge
inside the surface (not a silhouette) before reaching ``B``, the search goes on into the face
across it, up to ``WALK_STEPS`` faces: at the rim of a finely tessellated shape the faces
next to the silhouette are slivers that often hold no pixel centre. ``t`` is a smooth function of the edge's two clip-space vertices,
so its derivative moves the silhouette: ``d out / d clip`` is ``(c_B - c_A) dt/d clip`` at the
blended pixel, as in nvdiffrast's gradient kernel; where ``t`` is clamped to [0, 1] it is 0.

Everything is dense per-pixel array work with the discrete decisions (which pairs, which
triangle, which edge) taken under ``stop_gradient``: no loop, no custom derivative, so both
``jax.grad`` and ``jax.jvp`` / ``jax.jacfwd`` go through it. The silhouette test needs each
edge's neighbour and opposite vertex: :func:`edge_neighbours` finds them by sorting the
undirected edges (``O(F log F)``, once per call).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from ._fragments import Fragments
from ._rasterize import check_mesh_args

__all__ = ["antialias", "edge_opposites", "edge_neighbours", "WALK_STEPS"]

WALK_STEPS = 3  # triangles looked at along each pixel pair: the front one and 2 neighbours


def edge_neighbours(
    faces: Int[Array, "F 3"], n_vertices: int | None = None,
) -> tuple[Int[Array, "F 3"], Int[Array, "F 3"]]:
    """For edge ``k`` of each face (the edge opposite its corner ``k``, from corner ``k+1`` to
    ``k+2``): the face across it and that face's vertex off the edge; ``-1`` and the face's own
    corner ``k`` where the edge has no neighbour (a mesh boundary: always a silhouette).

    Undirected edges are sorted by their two vertex indices; an edge equal to its neighbour in
    that order has that neighbour's face across it (for a non-manifold edge, one of them).
    With ``n_vertices`` (static) below 46341 the two indices form one int32 key (one sort of
    one key, several times faster on a CPU than the two-key sort used otherwise).
    """
    faces = jnp.asarray(faces, jnp.int32)
    n = faces.shape[0]
    a = jnp.concatenate([faces[:, 1], faces[:, 2], faces[:, 0]])  # edge k: corners k+1, k+2
    b = jnp.concatenate([faces[:, 2], faces[:, 0], faces[:, 1]])
    own = jnp.concatenate([faces[:, 0], faces[:, 1], faces[:, 2]])  # the corner opposite it
    face = jnp.tile(jnp.arange(n, dtype=jnp.int32), 3)
    lo, hi = jnp.minimum(a, b), jnp.maximum(a, b)
    if n_vertices is not None and n_vertices * n_vertices < 2**31:
        order = jnp.argsort(lo * n_vertices + hi)
    else:
        order = jnp.lexsort((hi, lo))
    slo, shi, sown, sface = lo[order], hi[order], own[order], face[order]
    same_next = jnp.append((slo[1:] == slo[:-1]) & (shi[1:] == shi[:-1]), False)
    same_prev = jnp.concatenate([jnp.zeros(1, bool), same_next[:-1]])

    def across(v, none):
        nxt = jnp.append(v[1:], 0)
        prv = jnp.concatenate([jnp.zeros(1, v.dtype), v[:-1]])
        return jnp.where(same_next, nxt, jnp.where(same_prev, prv, none))

    opp = jnp.zeros_like(own).at[order].set(across(sown, sown))
    nbr = jnp.zeros_like(own).at[order].set(across(sface, jnp.full_like(sface, -1)))
    return nbr.reshape(3, n).T, opp.reshape(3, n).T


def edge_opposites(faces: Int[Array, "F 3"]) -> Int[Array, "F 3"]:
    """The second part of :func:`edge_neighbours`: the vertex across each face's edge ``k``."""
    return edge_neighbours(faces)[1]


def _screen(p: Float[Array, "*S 4"], height: int, width: int):
    """Pixel coordinates ``(X, Y)`` of clip-space points with ``w > 0`` (``w`` guarded)."""
    w = jnp.where(p[..., 3] > 0, p[..., 3], 1.0)
    return (p[..., 0] / w + 1) * (width / 2), (1 - p[..., 1] / w) * (height / 2)


def face_table(clip: Float[Array, "V 4"], faces: Int[Array, "F 3"], neighbours, opposite, *,
               height: int, width: int) -> Float[Array, "F 12"]:
    """Per face, what the walk along a pixel pair reads (no gradient): the corners' pixel
    coordinates ``X (3), Y (3)``, whether each corner has ``w > 0`` (1 or 0) and whether each
    edge is a silhouette (1 or 0). Computed once per face, gathered once per pair and step.

    Silhouette: the face across the edge (its vertex off the edge) lies on the same side of the
    edge as this face, i.e. it folds behind; a boundary edge (no face across), or one whose
    opposite vertex is behind the camera, always is.
    """
    fixed = jax.lax.stop_gradient(clip)
    corners = fixed[faces]  # (F, 3, 4)
    X, Y = _screen(corners, height, width)
    o = fixed[opposite]  # (F, 3, 4): edge k's opposite vertex
    ox, oy = _screen(o, height, width)
    area = (X[:, 1] - X[:, 0]) * (Y[:, 2] - Y[:, 0]) - (X[:, 2] - X[:, 0]) * (Y[:, 1] - Y[:, 0])
    sil = []
    for k in range(3):
        i, j = (k + 1) % 3, (k + 2) % 3
        wing = (X[:, i] - ox[:, k]) * (Y[:, j] - oy[:, k]) - (X[:, j] - ox[:, k]) * (Y[:, i] - oy[:, k])
        sil.append((wing * area > 0) | (o[:, k, 3] <= 0) | (neighbours[:, k] < 0))
    w_ok = corners[..., 3] > 0
    return jnp.concatenate([X, Y, w_ok.astype(X.dtype), jnp.stack(sil, -1).astype(X.dtype)], -1)


def _pair_blend(color, tri_id, depth, clip, faces, neighbours, table, *, axis: int):
    """The colour changes along one axis (1: pixel ``(i, j)`` and ``(i, j+1)``; 0: ``(i, j)``
    and ``(i+1, j)``): ``(delta_0, delta_1)``, what is added to the first and to the second
    pixel of each pair."""
    height, width = tri_id.shape
    n = tri_id.shape[axis] - 1
    first = [slice(None), slice(None)]
    second = [slice(None), slice(None)]
    first[axis], second[axis] = slice(0, n), slice(1, n + 1)
    t0, t1 = tri_id[tuple(first)], tri_id[tuple(second)]
    z0, z1 = depth[tuple(first)], depth[tuple(second)]
    c0, c1 = color[tuple(first)], color[tuple(second)]
    # Which pixel's triangle is in front: the covered one, or the nearer of two (lower depth).
    front_is_1 = (t0 < 0) | ((t1 >= 0) & (z1 < z0))
    front = jnp.maximum(jnp.where(front_is_1, t1, t0), 0)
    other = jnp.where(front_is_1, t0, t1)
    alive = (t0 != t1) & ((t0 >= 0) | (t1 >= 0))
    # Pixel centre A (covered by the front triangle) and the direction from A towards B.
    ii, jj = jnp.meshgrid(jnp.arange(t0.shape[0]), jnp.arange(t0.shape[1]), indexing="ij")
    shift = jnp.where(front_is_1, 1.0, 0.0)
    ax = (jj + 0.5 + (shift if axis == 1 else 0.0)).astype(clip.dtype)[..., None]
    ay = (ii + 0.5 + (shift if axis == 0 else 0.0)).astype(clip.dtype)[..., None]
    step = jnp.where(front_is_1, -1.0, 1.0).astype(clip.dtype)[..., None]

    def along(p):
        """``(u, v)``: along the pair (from A towards B, pixels) and across it, relative to A."""
        X, Y = _screen(p, height, width)
        if axis == 1:
            return (X - ax) * step, Y - ay
        return (Y - ay) * step, X - ax

    def ends(a, k):
        return (jnp.where(k == 0, a[..., 1], jnp.where(k == 1, a[..., 2], a[..., 0])),
                jnp.where(k == 0, a[..., 2], jnp.where(k == 1, a[..., 0], a[..., 1])))

    eps = 1.0 / 16.0  # tolerate 1/16 pixel of rounding at the pair's ends, as nvdiffrast
    found = jnp.zeros(t0.shape, bool)
    hit_face = front
    hit_edge = jnp.zeros(t0.shape, jnp.int32)
    cur = front
    for _ in range(WALK_STEPS):
        row = table[cur]  # (..., 12): X (3), Y (3), w > 0 (3), silhouette (3)
        X, Y = row[..., 0:3], row[..., 3:6]
        w_ok, sil = row[..., 6:9] > 0, row[..., 9:12] > 0
        if axis == 1:
            u, v = (X - ax) * step, Y - ay
        else:
            u, v = (Y - ay) * step, X - ax
        # The edge through which the segment A -> B leaves the triangle: of the edges whose
        # ends are on opposite sides of the line through A and B (both in front of the camera,
        # w > 0), the one crossing it farthest along.
        best_t = jnp.full(t0.shape, -jnp.inf, clip.dtype)
        best_k = jnp.full(t0.shape, -1, jnp.int32)
        for k in range(3):
            i, j = (k + 1) % 3, (k + 2) % 3
            crosses = ((v[..., i] > 0) != (v[..., j] > 0)) & w_ok[..., i] & w_ok[..., j]
            dv = jnp.where(crosses, v[..., j] - v[..., i], 1.0)
            t = u[..., i] - (u[..., j] - u[..., i]) * v[..., i] / dv
            take = crosses & (t > best_t)
            best_t = jnp.where(take, t, best_t)
            best_k = jnp.where(take, k, best_k)
        k = jnp.maximum(best_k, 0)
        silhouette = jnp.take_along_axis(sil, k[..., None], -1)[..., 0]
        nbr = jnp.take_along_axis(neighbours[cur], k[..., None], -1)[..., 0]
        (u1, u2), (v1, v2) = ends(u, k), ends(v, k)
        steep = jnp.abs(v2 - v1) >= jnp.abs(u2 - u1)
        exits = alive & (best_k >= 0)
        hit = exits & silhouette & steep & (best_t > -eps) & (best_t < 1 + eps)
        found = found | hit
        hit_face = jnp.where(hit, cur, hit_face)
        hit_edge = jnp.where(hit, k, hit_edge)
        # An edge inside the surface that the segment leaves through before B: go on into the
        # face across it (a sliver at the rim may hold no pixel centre of its own).
        # (Not when the face across is the other pixel's own: the surface goes on into B.)
        alive = exits & ~silhouette & (best_t < 1 + eps) & (nbr != other)
        cur = jnp.where(alive, nbr, cur)
        # Materialise the walk's state per step: otherwise XLA fuses each step's gathers into
        # the next and recomputes them (measured: 4 steps took 20x one step, not 4x).
        cur, alive, found, hit_face, hit_edge = jax.lax.optimization_barrier(
            (cur, alive, found, hit_face, hit_edge))
    # The crossing again, differentiable in the silhouette edge's two vertices.
    u, v = along(clip[faces[hit_face]])
    (u1, u2), (v1, v2) = ends(u, hit_edge), ends(v, hit_edge)
    dv = jnp.where(found, v2 - v1, 1.0)
    t = jnp.clip(u1 - (u2 - u1) * v1 / dv, 0.0, 1.0)
    alpha = jnp.where(found, 0.5 - t, 0.0)  # > 0: blend A towards B; < 0: B towards A
    c_a = jnp.where(front_is_1[..., None], c1, c0)
    c_b = jnp.where(front_is_1[..., None], c0, c1)
    to_a = jnp.maximum(alpha, 0.0)[..., None] * (c_b - c_a)
    to_b = jnp.maximum(-alpha, 0.0)[..., None] * (c_a - c_b)
    delta0 = jnp.where(front_is_1[..., None], to_b, to_a)
    delta1 = jnp.where(front_is_1[..., None], to_a, to_b)
    return delta0, delta1


def antialias(
    color: Float[Array, "H W C"],
    fragments: Fragments,
    clip: Float[Array, "V 4"],
    faces: Int[Array, "F 3"],
) -> Float[Array, "H W C"]:
    """``color`` blended across silhouette edges by their analytic coverage (see the module).

    Args:
      color: ``(H, W, C)`` image shaded from ``fragments`` (background where empty).
      fragments: what :func:`rasterize` returned for ``clip`` and ``faces`` (one sample per
        pixel, at the centre: no ``offsets``).
      clip, faces: the same clip-space vertices and faces.

    Differentiable in ``color`` and in ``clip`` (the silhouette vertices' positions), in reverse
    and in forward mode. Edges with a vertex behind the camera (``w <= 0``) are left alone.
    """
    clip, faces = check_mesh_args("antialias", clip, faces, 1, 1)
    color = jnp.asarray(color)
    tri_id = jnp.asarray(fragments.tri_id)
    if color.ndim != 3 or color.shape[:2] != tri_id.shape:
        raise ValueError(f"antialias: color must be (H, W, C) with (H, W) = fragments.tri_id.shape "
                         f"{tri_id.shape}, got {color.shape}; add a trailing axis for one channel")
    if faces.shape[0] == 0 or min(tri_id.shape) < 1:
        return color
    tri_id = jax.lax.stop_gradient(tri_id)
    depth = jax.lax.stop_gradient(fragments.depth)
    neighbours, opposite = edge_neighbours(jax.lax.stop_gradient(faces), clip.shape[0])
    table = face_table(clip, faces, neighbours, opposite, height=tri_id.shape[0], width=tri_id.shape[1])
    out = color
    if tri_id.shape[1] > 1:
        d0, d1 = _pair_blend(color, tri_id, depth, clip, faces, neighbours, table, axis=1)
        out = out.at[:, :-1].add(d0).at[:, 1:].add(d1)
    if tri_id.shape[0] > 1:
        d0, d1 = _pair_blend(color, tri_id, depth, clip, faces, neighbours, table, axis=0)
        out = out.at[:-1].add(d0).at[1:].add(d1)
    return out

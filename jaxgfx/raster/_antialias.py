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
the same side of it on screen, i.e. folds behind), both pixels move from their hard value
towards their **box coverage by the edge's half-plane** (the exact area of the pixel on the
front side of the edge's line, piecewise quadratic in the centre's distance ``s`` to it):
``A`` becomes ``c_A + w_A (1 - cov_A)(c_B - c_A)``, ``B`` becomes ``c_B + w_B cov_B (c_A - c_B)``.

A pixel near a straight edge is in at most one horizontal and one vertical pair across it,
and it is in the one along an axis exactly when ``|s| < |n_axis|`` (``n`` the edge's unit
normal). The share ``w = (|n_along| - |s|)+ / ((|n_along| - |s|)+ + (|n_across| - |s|)+)``
that a pair carries is therefore known from the edge alone: the two axes' shares sum to one
where both pairs exist, a share is 1 where only its pair exists and goes to 0 where its pair
stops crossing. So every pixel of an edge gets its exact coverage once, whatever the edge's
angle: no switch of direction at 45 degrees, and the image moves continuously with the edge
(nvdiffrast blends each edge along the one pair direction more nearly across it, 1D coverage
``1/2 -+ t``, which jumps where an edge passes 45 degrees). On the image's border the pair
that would leave the image does not exist and the other carries all. Where two silhouette
edges meet in one pixel (an outline corner) the two moves add up, which is approximate, and a
pair that one edge would have carries nothing where the other edge covers its far pixel: the
image still jumps there, by less (see docs/raster.md). When the segment leaves the front
triangle through an edge inside the surface (not a silhouette) before reaching ``B``, the
search goes on into the face across it, up to ``WALK_STEPS`` faces: at the rim of a finely
tessellated shape the faces next to the silhouette are slivers that often hold no pixel
centre. The coverage is a smooth function of the edge's two clip-space vertices (and the
shares are continuous), so its derivative moves the silhouette; where ``s`` is beyond the
pixel it is 0.

Only few pairs need the walk: a pair can be blended only when its two pixels see different
triangles and the front one lies within ``WALK_STEPS - 1`` faces of a silhouette edge
(:func:`near_silhouette`, per face). Those pairs are gathered into a buffer of
:func:`pair_capacity` pairs (``8 (H + W)`` by default; the rest of the image is never read
again) and walked there; the per-face data the walk reads (corners on screen, which edges are
silhouettes) is a table built once per call (:func:`face_table`). The discrete decisions (which
pairs, which triangle, which edge) are taken under ``stop_gradient``; no loop, no custom
derivative, so both ``jax.grad`` and ``jax.jvp`` / ``jax.jacfwd`` go through it. The silhouette
test needs each edge's neighbour and opposite vertex: :func:`edge_neighbours` matches the
undirected edges by hashing (a few scatters, ``O(F)``), on the host for a concrete mesh.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from ..geometry.mesh import face_adjacency
from ._fragments import Fragments
from ._rasterize import check_mesh_args

__all__ = ["antialias", "edge_opposites", "edge_neighbours", "near_silhouette", "pair_capacity",
           "WALK_STEPS"]

WALK_STEPS = 3  # triangles looked at along each pixel pair: the front one and 2 neighbours


def _sorted_neighbours(lo, hi, own, face):
    """Across each half-edge by sorting the undirected edges ``(lo, hi)``: an edge equal to its
    neighbour in that order has that neighbour's face (and corner) across it."""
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
    return nbr, opp


def _host_neighbours(faces: np.ndarray) -> tuple[Array, Array]:
    nbr, opp = face_adjacency(faces)
    return jnp.asarray(nbr), jnp.asarray(opp)


HASH_ROUNDS = 4  # rounds of the edge hash before the sort is used (see edge_neighbours)
_HASH_MULTIPLIERS = ((0x9E3779B1, 0x85EBCA77), (0xC2B2AE3D, 0x27D4EB2F), (0x165667B1, 0xD3A2646C),
                     (0xFD7046C5, 0xB55A4F09))


def _hash_round(lo, hi, index, done, partner, m_lo, m_hi, bits):
    """One round of :func:`_hashed_neighbours` over the half-edges ``index`` (``lo``, ``hi``
    theirs); ``done`` and ``partner`` updated for them (``partner`` as positions in ``index``)."""
    n_half = lo.shape[0]
    size = 1 << bits
    local = jnp.arange(n_half, dtype=jnp.int32)
    h = lo.astype(jnp.uint32) * jnp.uint32(m_lo) + hi.astype(jnp.uint32) * jnp.uint32(m_hi)
    slot = (h >> jnp.uint32(32 - bits)).astype(jnp.int32)
    slot = jnp.where(done, size, slot)  # resolved half-edges go to a slot nobody reads
    if n_half < 1 << 20:
        # One scatter: count << 21 plus the sum of the positions. For one or two half-edges
        # the sum is below 2^21 and both parts are exact; for three or more the count part
        # reads 3 or more (the sum only adds), which is all that is asked of it.
        packed = jnp.zeros(size + 1, jnp.int32).at[slot].add((1 << 21) + local)[slot]
        count, total = packed >> 21, packed & ((1 << 21) - 1)
    else:
        count = jnp.zeros(size + 1, jnp.int32).at[slot].add(1)[slot]
        total = jnp.zeros(size + 1, jnp.int32).at[slot].add(local)[slot]
    other = jnp.clip(total - local, 0, n_half - 1)  # the other one, where count == 2
    alone = count == 1
    pair = (count == 2) & (lo[other] == lo) & (hi[other] == hi)
    new = ~done & (alone | pair)
    return done | new, jnp.where(new & pair, other, partner)


def _table_bits(n: int) -> int:
    """Slots of a round's table: the power of two at least ``4 n`` (one edge in eight meets
    another there in a round)."""
    return min(max(int(np.ceil(np.log2(max(4 * n, 2)))), 1), 31)


def _hashed_neighbours(lo, hi, own, face):
    """Across each half-edge by hashing the undirected edges ``(lo, hi)``; also returns whether
    every half-edge was resolved.

    Each round puts the half-edges not yet resolved into a table of ``2^k >= 4 E`` slots by a
    multiplicative hash of ``(lo, hi)`` and keeps, per slot, how many half-edges arrived and the
    sum of their indices (one scatter-add; with two, the sum less one index is the other). A
    half-edge alone in its slot is on a mesh boundary (any half-edge of the same edge lands in
    the same slot); two in one slot that share ``(lo, hi)`` are each other's neighbours.
    Anything else (two edges sharing a slot, or an edge of three or more faces) waits for the
    next round's hash. With the table an eighth full (in edges) about one edge in eight meets
    another in the first round. The later rounds take only the half-edges left (both halves of
    an edge are left together: they share every slot), gathered into a buffer of a quarter of
    them with a table sized for it, so they cost a fraction of the first. After ``HASH_ROUNDS``
    rounds an unresolved half-edge is rare: a non-manifold edge or bad luck (or more left after
    the first round than the buffer holds), and then the caller sorts.
    """
    n_half = lo.shape[0]
    index = jnp.arange(n_half, dtype=jnp.int32)
    (m_lo, m_hi), rest = _HASH_MULTIPLIERS[0], _HASH_MULTIPLIERS[1:HASH_ROUNDS]
    done, partner = _hash_round(lo, hi, index, jnp.zeros(n_half, bool),
                                jnp.full(n_half, -1, jnp.int32), m_lo, m_hi, _table_bits(n_half))
    cap = min(n_half, max(n_half // 4, 64))
    left = jnp.nonzero(~done, size=cap, fill_value=n_half)[0].astype(jnp.int32)
    fits = jnp.sum(~done) <= cap
    used = left < n_half
    at = jnp.minimum(left, n_half - 1)
    sub_lo, sub_hi = lo[at], hi[at]
    sub_done = ~used
    sub_partner = jnp.full(cap, -1, jnp.int32)
    for m_lo, m_hi in rest:
        sub_done, sub_partner = _hash_round(sub_lo, sub_hi, left, sub_done, sub_partner, m_lo,
                                            m_hi, _table_bits(cap))
    found = used & (sub_partner >= 0)
    partner = partner.at[jnp.where(found, left, n_half)].set(
        left[jnp.maximum(sub_partner, 0)], mode="drop")
    has = partner >= 0
    p = jnp.maximum(partner, 0)
    nbr = jnp.where(has, face[p], -1)
    opp = jnp.where(has, own[p], own)
    return nbr, opp, fits & jnp.all(sub_done)


def edge_neighbours(
    faces: Int[Array, "F 3"], n_vertices: int | None = None,
) -> tuple[Int[Array, "F 3"], Int[Array, "F 3"]]:
    """For edge ``k`` of each face (the edge opposite its corner ``k``, from corner ``k+1`` to
    ``k+2``): the face across it and that face's vertex off the edge; ``-1`` and the face's own
    corner ``k`` where the edge has no neighbour (a mesh boundary: always a silhouette).

    The undirected edges are matched by hashing (``_hashed_neighbours``: a few scatters over
    the ``3 F`` half-edges, ``O(F)``); where that leaves one unmatched (an edge of three or more
    faces, or a rare run of hash collisions) the result comes from sorting them by their two
    vertex indices instead (``O(F log F)``), in which an edge equal to its neighbour has that
    neighbour's face across it (for a non-manifold edge, one of them). Both give the same answer
    on a mesh whose every edge has one or two faces. ``n_vertices`` is accepted for callers that
    know it; neither form needs it.
    """
    del n_vertices
    if not isinstance(faces, jax.core.Tracer):
        # A concrete mesh (outside jit): the sort on the host, in numpy. (Under jit even a mesh
        # closed over is staged as a constant, and XLA folds the traced form at compile time.)
        return _host_neighbours(np.asarray(faces, np.int32))
    faces = jnp.asarray(faces, jnp.int32)
    n = faces.shape[0]
    a = jnp.concatenate([faces[:, 1], faces[:, 2], faces[:, 0]])  # edge k: corners k+1, k+2
    b = jnp.concatenate([faces[:, 2], faces[:, 0], faces[:, 1]])
    own = jnp.concatenate([faces[:, 0], faces[:, 1], faces[:, 2]])  # the corner opposite it
    face = jnp.tile(jnp.arange(n, dtype=jnp.int32), 3)
    lo, hi = jnp.minimum(a, b), jnp.maximum(a, b)
    nbr, opp, ok = _hashed_neighbours(lo, hi, own, face)
    nbr, opp = jax.lax.cond(ok, lambda: (nbr, opp), lambda: _sorted_neighbours(lo, hi, own, face))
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
    # Per vertex first (each vertex projected once), then gathered per corner and per edge.
    vx, vy = _screen(fixed, height, width)
    v_ok = fixed[:, 3] > 0
    X, Y, w_ok = vx[faces], vy[faces], v_ok[faces]
    ox, oy, o_ok = vx[opposite], vy[opposite], v_ok[opposite]
    area = (X[:, 1] - X[:, 0]) * (Y[:, 2] - Y[:, 0]) - (X[:, 2] - X[:, 0]) * (Y[:, 1] - Y[:, 0])
    sil = []
    for k in range(3):
        i, j = (k + 1) % 3, (k + 2) % 3
        wing = (X[:, i] - ox[:, k]) * (Y[:, j] - oy[:, k]) - (X[:, j] - ox[:, k]) * (Y[:, i] - oy[:, k])
        sil.append((wing * area > 0) | ~o_ok[:, k] | (neighbours[:, k] < 0))
    return jnp.concatenate([X, Y, w_ok.astype(X.dtype), jnp.stack(sil, -1).astype(X.dtype)], -1)


def near_silhouette(table: Float[Array, "F 12"], neighbours: Int[Array, "F 3"]) -> Array:
    """Per face: whether a walk of ``WALK_STEPS`` faces that starts there can meet a silhouette
    edge, i.e. a face with one lies within ``WALK_STEPS - 1`` steps across edges. A pixel pair
    whose front face is not near a silhouette is never blended, so it is not walked."""
    near = jnp.any(table[:, 9:12] > 0, axis=1)
    across = jnp.maximum(neighbours, 0)
    for _ in range(WALK_STEPS - 1):
        near = near | jnp.any(near[across] & (neighbours >= 0), axis=1)
    return near


def _alive_pairs(tri_id, depth, near_pixel):
    """Whether each pair of adjacent pixels can be blended at all, as ``(2, H, W)`` flattened
    in scan order: first the horizontal pairs ``(i, j), (i, j+1)`` row by row, then the
    vertical ones ``(i, j), (i+1, j)`` (the last column's and the last row's entries have no
    pair: never true). A pair can be blended when its two pixels see different triangles, one
    at least is covered, and the front one's face is near a silhouette (``near_pixel``, per
    pixel). Shifted images on the image's own grid, no gather and no index arithmetic: one
    elementwise pass."""
    out = []
    for axis in (1, 0):
        def shifted(a, fill, axis=axis):
            pad = ((0, 0), (0, 1)) if axis == 1 else ((0, 1), (0, 0))
            return jnp.pad(a[:, 1:] if axis == 1 else a[1:, :], pad, constant_values=fill)

        t0, t1 = tri_id, shifted(tri_id, -1)
        z0, z1 = depth, shifted(depth, jnp.inf)
        front_is_1 = (t0 < 0) | ((t1 >= 0) & (z1 < z0))
        near = jnp.where(front_is_1, shifted(near_pixel, False), near_pixel)
        out.append((t0 != t1) & ((t0 >= 0) | (t1 >= 0)) & near)
    return jnp.stack(out).reshape(-1)


def _first_true(mask, size: int):
    """``jnp.nonzero(mask, size=size, fill_value=-1)[0]`` for a sparse ``mask``, on words of 32
    entries: each word's population count and their running count (``n / 32`` entries, not
    ``n``), a binary search of it for the word that holds each of the ``size`` first positions,
    and a 5-step binary search of the population count of the word's lower bits for the bit."""
    n = mask.shape[0]
    n_words = -(-n // 32)
    bits = jnp.pad(mask, (0, 32 * n_words - n)).reshape(n_words, 32).astype(jnp.uint32)
    words = jnp.sum(bits << jnp.arange(32, dtype=jnp.uint32), axis=1, dtype=jnp.uint32)
    count = jax.lax.population_count(words).astype(jnp.int32)
    running = jnp.cumsum(count)
    rank = jnp.arange(size, dtype=jnp.int32)
    w = jnp.minimum(jnp.searchsorted(running, rank + 1, side="left"), n_words - 1).astype(jnp.int32)
    word = words[w]
    r = rank - (running[w] - count[w])  # the wanted set bit's rank among the word's set bits
    # The largest p with fewer than r + 1 set bits below it: bit p is the wanted one.
    p = jnp.zeros(size, jnp.int32)
    for step in (16, 8, 4, 2, 1):
        below = word & ((jnp.uint32(1) << (p + step).astype(jnp.uint32)) - jnp.uint32(1))
        p = jnp.where(jax.lax.population_count(below).astype(jnp.int32) <= r, p + step, p)
    return jnp.where(rank < running[-1], 32 * w + p, -1).astype(jnp.int32)


def _pair_rows(q, tri_id, depth):
    """The pairs ``q`` (positions in :func:`_alive_pairs`'s order): the two pixels' flat
    indices, whether the pair is horizontal, which pixel is in front, its face and the other's,
    and the first pixel's row and column."""
    height, width = tri_id.shape
    n_pix = height * width
    horiz = q < n_pix
    p0 = jnp.where(horiz, q, q - n_pix)
    ii = p0 // width
    jj = p0 - ii * width
    p1 = jnp.minimum(p0 + jnp.where(horiz, 1, width), n_pix - 1)  # (clamped for unused slots)
    t_flat, z_flat = tri_id.reshape(-1), depth.reshape(-1)
    t0, t1, z0, z1 = t_flat[p0], t_flat[p1], z_flat[p0], z_flat[p1]
    # Which pixel's triangle is in front: the covered one, or the nearer of two (lower depth).
    front_is_1 = (t0 < 0) | ((t1 >= 0) & (z1 < z0))
    front = jnp.maximum(jnp.where(front_is_1, t1, t0), 0)
    other = jnp.where(front_is_1, t0, t1)
    return p0, p1, horiz, front_is_1, front, other, ii, jj


def _along(X, Y, ax, ay, step, horiz):
    """``(u, v)``: pixel coordinates along the pair (from A towards B) and across it, from A."""
    return (jnp.where(horiz, (X - ax) * step, (Y - ay) * step),
            jnp.where(horiz, Y - ay, X - ax))


def _ends(a, k):
    """The two ends of edge ``k`` (corners ``k+1`` and ``k+2``) of per-corner values ``a``."""
    return (jnp.where(k == 0, a[..., 1], jnp.where(k == 1, a[..., 2], a[..., 0])),
            jnp.where(k == 0, a[..., 2], jnp.where(k == 1, a[..., 0], a[..., 1])))


def _walk(front, other, ax, ay, step, horiz, alive, neighbours, table):
    """The discrete part (no gradient) for a set of pairs: whether a silhouette edge crosses
    the segment from A, and which face and edge it is (see the module docstring). ``ax, ay,
    step, horiz``: ``(n, 1)``, pixel centre A, the direction towards B and the pair's axis."""
    eps = 1.0 / 16.0  # tolerate 1/16 pixel of rounding at the pair's ends, as nvdiffrast

    def step_once(_, state):
        cur, alive, found, hit_face, hit_edge = state
        row = table[cur]  # (..., 12): X (3), Y (3), w > 0 (3), silhouette (3)
        X, Y = row[..., 0:3], row[..., 3:6]
        w_ok, sil = row[..., 6:9] > 0, row[..., 9:12] > 0
        u, v = _along(X, Y, ax, ay, step, horiz)
        # The edge through which the segment A -> B leaves the triangle: of the edges whose
        # ends are on opposite sides of the line through A and B (both in front of the camera,
        # w > 0), the one crossing it farthest along.
        best_t = jnp.full(front.shape, -jnp.inf, ax.dtype)
        best_k = jnp.full(front.shape, -1, jnp.int32)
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
        exits = alive & (best_k >= 0)
        hit = exits & silhouette & (best_t > -eps) & (best_t < 1 + eps)
        found = found | hit
        hit_face = jnp.where(hit, cur, hit_face)
        hit_edge = jnp.where(hit, k, hit_edge)
        # An edge inside the surface that the segment leaves through before B: go on into the
        # face across it (a sliver at the rim may hold no pixel centre of its own).
        # (Not when the face across is the other pixel's own: the surface goes on into B.)
        alive = exits & ~silhouette & (best_t < 1 + eps) & (nbr != other)
        cur = jnp.where(alive, nbr, cur)
        return cur, alive, found, hit_face, hit_edge

    # A loop, not unrolled: each step's state is materialised either way (fused into the next
    # step, XLA recomputes its gathers), and one compiled body instead of ``WALK_STEPS`` is
    # about a second less compile per antialiased program on a CPU.
    state = (front, alive, jnp.zeros(front.shape, bool), front, jnp.zeros(front.shape, jnp.int32))
    _, _, found, hit_face, hit_edge = jax.lax.fori_loop(0, WALK_STEPS, step_once, state)
    return found, hit_face, hit_edge


def _blend_pairs(out, color_flat, clip, faces, neighbours, table, pairs, valid, *,
                 height: int, width: int):
    """Blend the pairs ``pairs`` (:func:`_pair_rows`; entries with ``valid`` false do nothing)
    into ``out``, flat ``(H W, C)``: walk them, then each pixel's box coverage by the found
    edge's half-plane and its pair's share, differentiable in the edge's two clip-space
    vertices, and the colour moved across."""
    p0, p1, horiz, front_is_1, front, other, ii, jj = pairs
    shift = jnp.where(front_is_1, 1.0, 0.0)
    ax = jj.astype(clip.dtype) + 0.5 + jnp.where(horiz, shift, 0.0)
    ay = ii.astype(clip.dtype) + 0.5 + jnp.where(horiz, 0.0, shift)
    step = jnp.where(front_is_1, -1.0, 1.0).astype(clip.dtype)
    ax, ay, step, h = ax[:, None], ay[:, None], step[:, None], horiz[:, None]
    found, hit_face, hit_edge = _walk(front, other, ax, ay, step, h, valid, neighbours, table)
    X, Y = _screen(clip[faces[hit_face]], height, width)  # (n, 3)
    ax, ay, step = ax[:, 0], ay[:, 0], step[:, 0]
    bx, by = ax + jnp.where(horiz, step, 0.0), ay + jnp.where(horiz, 0.0, step)  # pixel centre B
    # The edge, oriented so that its face (its corner off the edge) lies on the side of the
    # normal (-dy, dx): the front side, the one that the segment from A leaves.
    (x1, x2), (y1, y2) = _ends(X, hit_edge), _ends(Y, hit_edge)
    xo = jnp.take_along_axis(X, hit_edge[:, None], -1)[:, 0]
    yo = jnp.take_along_axis(Y, hit_edge[:, None], -1)[:, 0]
    flip = jax.lax.stop_gradient((y1 - y2) * (xo - x1) + (x2 - x1) * (yo - y1) < 0)
    x1, x2 = jnp.where(flip, x2, x1), jnp.where(flip, x1, x2)
    y1, y2 = jnp.where(flip, y2, y1), jnp.where(flip, y1, y2)
    c0, c1 = color_flat[p0], color_flat[p1]
    c_a = jnp.where(front_is_1[:, None], c1, c0)
    c_b = jnp.where(front_is_1[:, None], c0, c1)

    def moves(x1, y1, x2, y2):
        """How far A and B move towards their box coverage by the half-plane inside the
        oriented edge (x1, y1) -> (x2, y2)."""
        ex, ey = x2 - x1, y2 - y1
        l2 = ex * ex + ey * ey
        ok = found & (l2 > 0)  # (a zero-length edge crosses nothing)
        length = jnp.sqrt(jnp.where(ok, l2, 1.0))
        nx, ny = -ey / length, ex / length
        s_a = nx * (ax - x1) + ny * (ay - y1)
        s_b = nx * (bx - x1) + ny * (by - y1)
        n_along = jnp.where(horiz, jnp.abs(nx), jnp.abs(ny))  # the normal's part along the pair
        n_across = jnp.where(horiz, jnp.abs(ny), jnp.abs(nx))
        # Each pixel of the pair moves from its hard value (1 inside, 0 outside) to its box
        # coverage by the edge's half-plane, shared between its horizontal and vertical pair.
        # A pixel on the image's border has no pair across the edge along the other axis
        # where that neighbour would lie outside the image: this pair carries all of it.
        def across(px, py, s):
            away = jnp.where(s > 0, -1.0, 1.0)  # towards the edge's other side
            qx = px + away * jnp.sign(jax.lax.stop_gradient(nx))
            qy = py + away * jnp.sign(jax.lax.stop_gradient(ny))
            inside = jnp.where(horiz, (qy > 0) & (qy < height), (qx > 0) & (qx < width))
            return jnp.where(inside, n_across, 0.0)

        d_a = _pair_weight(n_along, across(ax, ay, s_a), s_a) * (_box_coverage(nx, ny, s_a) - 1.0)
        d_b = _pair_weight(n_along, across(bx, by, s_b), s_b) * _box_coverage(nx, ny, s_b)
        return jnp.where(ok, d_a, 0.0), jnp.where(ok, d_b, 0.0)

    d_a, d_b = moves(x1, y1, x2, y2)
    d_a = d_a[:, None] * (c_a - c_b)
    d_b = d_b[:, None] * (c_a - c_b)
    delta0 = jnp.where(front_is_1[:, None], d_b, d_a)
    delta1 = jnp.where(front_is_1[:, None], d_a, d_b)
    return out.at[p0].add(delta0).at[p1].add(delta1)


def _box_coverage(nx, ny, s):
    """Area of the unit pixel (centred on 0) on the inner side of the line ``n . x = -s``,
    ``n`` a unit normal pointing inside and ``s`` the centre's signed distance (inside > 0):
    the box filter of the half-plane, piecewise quadratic in ``s``, continuous in ``n``."""
    a = jnp.maximum(jnp.abs(nx), jnp.abs(ny))  # >= 1/sqrt(2)
    b = jnp.minimum(jnp.abs(nx), jnp.abs(ny))
    u = jnp.clip(s + (a + b) / 2, 0.0, a + b)  # 0 .. a + b across the pixel
    lo = jnp.minimum(u, b)  # a corner triangle of legs u / a and u / b
    mid = jnp.clip(u - b, 0.0, a - b)  # a band of width 1 / a per unit of u
    hi = jnp.maximum(u - a, 0.0)  # less the far corner's triangle
    ab = jnp.where(b > 0, a * b, 1.0)
    return mid / a + jnp.where(b > 0, (lo * lo / 2 + b * hi - hi * hi / 2) / ab, 0.0)


def _pair_weight(n_along, n_across, s):
    """The share of a pixel's correction that one of its pairs carries: a pixel at distance
    ``|s|`` from a straight edge has a neighbour across it along the pair's axis exactly when
    ``|s| < |n_along|`` (the normal's part along that axis), so the share
    ``(|n_along| - |s|)+ / ((|n_along| - |s|)+ + (|n_across| - |s|)+)`` is 1 where only that
    pair crosses, goes to 0 where it stops crossing, and the two axes' shares sum to 1."""
    a = jnp.maximum(n_along - jnp.abs(s), 0.0)
    o = jnp.maximum(n_across - jnp.abs(s), 0.0)
    den = a + o
    return jnp.where(den > 0, a / jnp.where(den > 0, den, 1.0), 0.0)


def pair_capacity(height: int, width: int) -> int:
    """How many pixel pairs :func:`antialias` walks by default: the pairs that qualify (front
    face near a silhouette, :func:`near_silhouette`) lie along silhouettes, a few per pixel of
    outline, and 8 per pixel of the image's perimeter leaves room for outlines several times
    longer than the image's border."""
    return 8 * (height + width)


def antialias(
    color: Float[Array, "H W C"],
    fragments: Fragments,
    clip: Float[Array, "V 4"],
    faces: Int[Array, "F 3"],
    *,
    capacity: int | None = None,
    neighbours: tuple[Int[Array, "F 3"], Int[Array, "F 3"]] | None = None,
) -> Float[Array, "H W C"]:
    """``color`` blended across silhouette edges by their analytic coverage (see the module).

    Args:
      color: ``(H, W, C)`` image shaded from ``fragments`` (background where empty).
      fragments: what :func:`rasterize` returned for ``clip`` and ``faces`` (one sample per
        pixel, at the centre: no ``offsets``).
      clip, faces: the same clip-space vertices and faces.
      capacity: the most pixel pairs walked (static); default :func:`pair_capacity`.
      neighbours: ``edge_neighbours(faces)``, where the caller has it: the mesh's adjacency
        depends on its faces alone, so a caller that renders one topology many times (a fit, an
        animation, ``render`` with the adjacency the loader stored per mesh) passes it instead
        of having it matched again in every call (a hash of every edge).

    Differentiable in ``color`` and in ``clip`` (the silhouette vertices' positions), in reverse
    and in forward mode. Edges with a vertex behind the camera (``w <= 0``) are left alone.

    Only pairs of adjacent pixels with different triangles whose front face is near a
    silhouette can be blended; they are gathered into a buffer of ``capacity`` pairs and walked
    there. Where more qualify, the first ``capacity`` of them in scan order (horizontal pairs
    row by row, then vertical ones) are blended and the rest keep their hard colour and get no
    silhouette gradient: raise ``capacity`` (up to ``H (W-1) + (H-1) W``, every pair) for
    images whose outlines are longer than about four times their perimeter.
    """
    clip, faces = check_mesh_args("antialias", clip, faces, 1, 1)
    color = jnp.asarray(color)
    if not jnp.issubdtype(color.dtype, jnp.floating):
        # Blended coverage is fractional: an integer image would truncate every blended pixel.
        color = color.astype(clip.dtype)
    tri_id = jnp.asarray(fragments.tri_id)
    if color.ndim != 3 or color.shape[:2] != tri_id.shape:
        raise ValueError(f"antialias: color must be (H, W, C) with (H, W) = fragments.tri_id.shape "
                         f"{tri_id.shape}, got {color.shape}; add a trailing axis for one channel")
    if faces.shape[0] == 0 or min(tri_id.shape) < 1:
        return color
    height, width = tri_id.shape
    tri_id = jax.lax.stop_gradient(tri_id)
    depth = jax.lax.stop_gradient(fragments.depth)
    # Materialise the inputs: inside a larger program XLA would otherwise fuse the producers of
    # ``clip`` and ``color`` into the per-pair gathers below and recompute them per pair.
    color, clip, tri_id, depth = jax.lax.optimization_barrier((color, clip, tri_id, depth))
    if neighbours is None:
        neighbours, opposite = edge_neighbours(jax.lax.stop_gradient(faces))
    else:
        neighbours, opposite = (jnp.asarray(a, jnp.int32) for a in neighbours)
        if neighbours.shape != faces.shape or opposite.shape != faces.shape:
            raise ValueError(f"antialias: neighbours must be two arrays shaped like faces "
                             f"{faces.shape} (edge_neighbours(faces)), got {neighbours.shape} and "
                             f"{opposite.shape}")
    table = face_table(clip, faces, neighbours, opposite, height=height, width=width)
    near = near_silhouette(table, neighbours)
    # Materialise the per-face tables: fused into the per-pair gathers below, XLA recomputes
    # them for every pair that reads them.
    neighbours, table, near = jax.lax.optimization_barrier((neighbours, table, near))
    color_flat = color.reshape(height * width, -1)
    near_pixel = near[jnp.maximum(tri_id, 0)]
    n_pairs = height * (width - 1) + (height - 1) * width
    size = min(n_pairs, pair_capacity(height, width) if capacity is None else capacity)
    if n_pairs == 0 or size == 0:
        return color
    n_slots = 2 * height * width  # _alive_pairs' layout: a slot per pixel and axis
    # Materialised: fused into the running count below, XLA would recompute it per element.
    alive = jax.lax.optimization_barrier(_alive_pairs(tri_id, depth, near_pixel))
    if size == n_pairs:
        q, valid = jnp.arange(n_slots, dtype=jnp.int32), alive
    else:
        # The first ``size`` qualifying pairs in scan order (horizontal pairs first).
        q = _first_true(alive, size)
        q, valid = jnp.maximum(q, 0), q >= 0
    pairs = _pair_rows(q, tri_id, depth)
    out = _blend_pairs(color_flat, color_flat, clip, faces, neighbours, table, pairs, valid,
                       height=height, width=width)
    return out.reshape(color.shape)

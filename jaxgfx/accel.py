"""A bounding volume hierarchy over triangles, for ray tracing meshes of 10k+ triangles.

Why a BVH and not a uniform grid: meshes loaded from OBJ files are very uneven (a detailed
statue on a two-triangle floor), and a grid's cell size must then be either too coarse for the
statue or too fine (and too big) for the floor; a BVH adapts to the geometry and bounds the work
per ray by roughly log2(triangles) box tests plus a few leaves.

Build: in numpy at scene-load time (topology is static; JAX would recompile for every mesh).
Top-down with a binned surface-area heuristic (SAH, 16 bins along each axis),
leaves of at most ``LEAF_SIZE`` triangles.

Traversal is stackless (a "threaded" BVH, Smits 1998): at an inner node a ray tests both
children's boxes and goes to the near child if it hits its box, else to the far one, else
along the node's miss link (to the next subtree in visiting order); from a leaf, after its
triangles, along its miss link. The state of one ray is then three scalars
(node, closest t, closest triangle), with no per-ray stack: batched by ``vmap``, a stack becomes
an array of (rays x depth) rewritten by a scatter and a select at every step, which cost more
than the traversal itself. The visiting order is near child first: there is one set of miss
links per octant of ray directions (the sign of the direction along the split axis decides which
child comes first), so boxes beyond the closest hit found so far are pruned as early as with a
sorted stack. ``any_hit`` (shadow rays) stops at the first hit; it may also be given per ray,
so that the closest hits and the shadow rays of a path tracer's step share one walk (one
loop, and one tail of it, instead of two).

It returns only the *index* of the closest triangle; :mod:`jaxgfx._core.intersect` recomputes
the hit from that triangle differentiably (the discrete choice has no gradient anyway, and
``while_loop`` is not reverse-differentiable).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from ._core.triangle import edges_row, triangle_t
from ._core.vec import V3, exclusive_prefix_sum, opaque_one, share

__all__ = ["BVH", "build_bvh", "bvh_closest", "threads", "mesh_bvh", "BVH_MIN_TRIANGLES", "LEAF_SIZE",
           "MAX_DEPTH", "WALK_LANES"]

BVH_MIN_TRIANGLES = 64  # below this a brute-force loop over triangles is faster than traversal
LEAF_SIZE = 2
MAX_DEPTH = 64  # deepest tree built (a guard against degenerate splits; no stack depends on it)
WALK_LANES = 2048  # lanes of the work queue that walks a batch of rays
WALK_STEPS = 2  # steps of every lane between two hand-outs of the queue
TAIL_LANES = 256  # lanes of the queue that finishes the last walks of a batch
_BINS = 16
_ROW = max(12, 9 * LEAF_SIZE) + 2  # numbers per node row


class BVH(eqx.Module):
    """Flattened BVH. What a step of the walk reads of a node is one gathered row of
    ``nodes`` and one entry of ``miss``. On the CPU a gathered row is copied one number at a
    time, so a row holds only what a step at that node needs, :data:`_ROW` numbers:

    - an inner node: its two children's boxes (left, then right; each lower x, y, z, then
      upper x, y, z); a leaf: its triangles as ``v0, v1 - v0, v2 - v0`` (9 numbers each,
      zeros past its count);
    - the second-to-last column: for a leaf, its first triangle in BVH order; -1 otherwise;
    - the last column: for a leaf, its triangle count; for an inner node ``4 * right + axis``,
      the right child and the split axis (the left child is always the next node, ``k + 1``).

    Indices are stored as floats, exact below 2^24. ``miss[k, octant]`` (bit ``a`` of the
    octant set when the direction's component ``a`` is negative) is the node visited after
    ``k``'s subtree, or instead of it; -1 ends the walk."""

    nodes: Float[Array, "N R"]
    miss: Int[Array, "N 8"]
    order: Int[Array, " T"]  # BVH position -> original triangle index
    depth: int = eqx.field(static=True, default=0)


def threads(bvh: BVH) -> np.ndarray:
    """The links ``(hit_next, miss_next)`` of every node and octant, shape (N, 8, 2) (numpy):
    what the walk follows, spelled out."""
    nodes = np.asarray(bvh.nodes, np.float64)
    n = len(nodes)
    # With every box hit the walk goes to the near child, and from a leaf along its miss link.
    miss = np.asarray(bvh.miss, np.int64)
    leaf = nodes[:, -2] >= 0
    info = nodes[:, -1].astype(np.int64)
    octants = np.arange(8)
    negative = (octants[None] >> (info[:, None] & 3)) & 1 == 1
    near = np.where(negative, (info >> 2)[:, None], np.arange(n)[:, None] + 1)
    return np.stack([np.where(leaf[:, None], miss, near), miss], -1)


def _sah_split(cent: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """Best (axis, mask of the lower side) by binned SAH over all three axes, or None when no
    split separates the centroids."""
    n = len(cent)
    cmin, cmax = cent.min(0), cent.max(0)
    extent = cmax - cmin

    def area(mn, mx):
        d = np.maximum(mx - mn, 0)
        return 2 * (d[..., 0] * d[..., 1] + d[..., 1] * d[..., 2] + d[..., 2] * d[..., 0])

    best_cost, best = np.inf, None
    for axis in range(3):
        if extent[axis] <= 0:
            continue
        b = np.minimum(((cent[:, axis] - cmin[axis]) / extent[axis] * _BINS).astype(np.int64), _BINS - 1)
        counts = np.bincount(b, minlength=_BINS)
        bmin = np.full((_BINS, 3), np.inf)
        bmax = np.full((_BINS, 3), -np.inf)
        np.minimum.at(bmin, b, lo)
        np.maximum.at(bmax, b, hi)
        lmin, lmax = np.minimum.accumulate(bmin, 0), np.maximum.accumulate(bmax, 0)
        rmin = np.minimum.accumulate(bmin[::-1], 0)[::-1]
        rmax = np.maximum.accumulate(bmax[::-1], 0)[::-1]
        lcnt = np.cumsum(counts)[:-1]
        rcnt = n - lcnt
        with np.errstate(invalid="ignore"):  # empty sides have infinite boxes: never chosen
            cost = np.where((lcnt > 0) & (rcnt > 0),
                            area(lmin[:-1], lmax[:-1]) * lcnt + area(rmin[1:], rmax[1:]) * rcnt, np.inf)
        s = int(np.argmin(cost))
        if cost[s] < best_cost:
            best_cost, best = cost[s], (axis, b <= s)
    return best


def _threads(left: np.ndarray, right: np.ndarray, axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The links ``(hit_next, miss_next)`` of shape (N, 8) for the 8 direction octants: near
    child first, where the left child holds the lower side of the split along ``axis``.
    Parents come before their children in node order, so one pass in that order fills them."""
    n = len(left)
    hit_next = np.full((n, 8), -1, np.int64)
    miss_next = np.full((n, 8), -1, np.int64)
    octants = np.arange(8)
    for k in range(n):
        if left[k] < 0:
            hit_next[k] = miss_next[k]
            continue
        negative = (octants >> axis[k]) & 1 == 1  # the ray runs towards the lower side
        near = np.where(negative, right[k], left[k])
        far = np.where(negative, left[k], right[k])
        hit_next[k] = near
        miss_next[near, octants] = far
        miss_next[far, octants] = miss_next[k]
    return hit_next, miss_next


def mesh_bvh(meshes, *, dtype=jnp.float32) -> BVH | None:
    """The BVH over the triangles of ``meshes`` (objects with ``vertices`` and ``faces``, in
    object order, as :func:`jaxgfx.world.mesh_triangles` lays them out), or ``None`` below
    :data:`BVH_MIN_TRIANGLES` triangles. Built in numpy: the scene loader calls it once, and
    ``Scene.with_value`` again when it replaces a mesh's vertices or faces."""
    tris = [np.asarray(m.vertices, np.float64)[np.asarray(m.faces)] for m in meshes]
    if sum(len(t) for t in tris) < BVH_MIN_TRIANGLES:
        return None
    return build_bvh(np.concatenate(tris), dtype=dtype)


def build_bvh(triangles: np.ndarray, *, dtype=jnp.float32) -> BVH:
    """Build a BVH over ``triangles`` of shape (T, 3, 3) (world space, numpy)."""
    tris = np.asarray(triangles, np.float64)
    if tris.ndim != 3 or tris.shape[1:] != (3, 3) or len(tris) == 0:
        raise ValueError(f"build_bvh: triangles must have shape (T, 3, 3) with T > 0, got {tris.shape}")
    lo_all, hi_all = tris.min(1), tris.max(1)
    cent_all = tris.mean(1)
    nodes_min, nodes_max, left, right, first, count, axes = [], [], [], [], [], [], []
    order: list[np.ndarray] = []
    n_ordered = 0
    max_depth = 0
    # Explicit stack of (indices, parent slot, is_right, depth) to avoid Python recursion limits.
    stack = [(np.arange(len(tris)), -1, False, 0)]
    while stack:
        idx, parent, is_right, depth = stack.pop()
        k = len(nodes_min)
        max_depth = max(max_depth, depth)
        nodes_min.append(lo_all[idx].min(0))
        nodes_max.append(hi_all[idx].max(0))
        left.append(-1)
        right.append(-1)
        first.append(0)
        count.append(0)
        axes.append(0)
        if parent >= 0:
            (right if is_right else left)[parent] = k
        split = _sah_split(cent_all[idx], lo_all[idx], hi_all[idx]) if len(idx) > LEAF_SIZE else None
        if split is None and len(idx) > LEAF_SIZE:
            # All centroids coincide: split the list in half so leaves stay small.
            mask = np.arange(len(idx)) < len(idx) // 2
            split = (0, mask)
        if split is None:
            first[k] = n_ordered
            count[k] = len(idx)
            order.append(idx)
            n_ordered += len(idx)
            continue
        axes[k], mask = split
        stack.append((idx[~mask], k, True, depth + 1))
        stack.append((idx[mask], k, False, depth + 1))
    if max_depth > MAX_DEPTH:
        raise ValueError(f"build_bvh: tree depth {max_depth} exceeds {MAX_DEPTH}")
    order_arr = np.concatenate(order)
    _, miss_next = _threads(np.asarray(left), np.asarray(right), np.asarray(axes))
    np_dtype = np.dtype(jnp.dtype(dtype).name)
    # Edges from the vertices rounded to the working precision, as the traversal would compute them.
    ordered = tris[order_arr].astype(np_dtype)
    v0 = ordered[:, 0]
    leaf_tris = np.concatenate([v0, ordered[:, 1] - v0, ordered[:, 2] - v0], 1)
    left, right, axes = np.asarray(left), np.asarray(right), np.asarray(axes)
    is_leaf = left < 0
    boxes = np.concatenate([np.array(nodes_min), np.array(nodes_max)], 1)
    inner = ~is_leaf
    # An inner node's row holds its children's boxes, a leaf's row its triangles: one gather.
    body = np.zeros((len(boxes), _ROW - 2))
    body[inner, :6] = boxes[np.flatnonzero(inner) + 1]
    body[inner, 6:12] = boxes[right[inner]]
    first, count = np.asarray(first), np.asarray(count)
    for j in range(LEAF_SIZE):
        has = is_leaf & (count > j)
        body[has, 9 * j: 9 * j + 9] = leaf_tris[first[has] + j]
    nodes = np.concatenate([body, np.where(is_leaf, first, -1)[:, None],
                            np.where(is_leaf, count, 4 * right + axes)[:, None]], 1)
    if len(nodes) >= 1 << 22:
        raise ValueError(f"build_bvh: {len(nodes)} nodes exceed the {1 << 22} that float indices hold exactly")
    return BVH(nodes=jnp.asarray(nodes, dtype), miss=jnp.asarray(miss_next, jnp.int32),
               order=jnp.asarray(order_arr, jnp.int32), depth=max_depth)


def _ray(o, d, t_min):
    """What a step of the walk reads of its ray: origin, direction, its reciprocal (+-inf for
    axis-parallel rays, which is what the slab test wants), t_min; ten scalars."""
    inv = 1.0 / d
    return (o[0], o[1], o[2], d[0], d[1], d[2], inv[0], inv[1], inv[2], jnp.asarray(t_min, o.dtype))


def _box_hit(box, o, inv, t_best):
    """Slab test (Kay and Kajiya 1986) of ``box`` (lower x, y, z, upper x, y, z) within
    (0, t_best); fmin/fmax ignore the NaN of 0 * inf that appears when the origin lies on a
    slab plane and the direction is parallel to it."""
    near, far = [], []
    for a in range(3):
        t0 = (box[a] - o[a]) * inv[a]
        t1 = (box[3 + a] - o[a]) * inv[a]
        near.append(jnp.fmin(t0, t1))
        far.append(jnp.fmax(t0, t1))
    t_enter = jnp.maximum(jnp.maximum(near[0], near[1]), near[2])
    t_exit = jnp.minimum(jnp.minimum(far[0], far[1]), far[2])
    return (t_exit >= jnp.maximum(t_enter, 0.0)) & (t_enter <= t_best)


def _step(bvh: BVH, ray, node, t_best, best, any_hit):
    """One node of one ray's walk (``ray`` from :func:`_ray`, the rest scalars): ``(next
    node, closest t, closest triangle in BVH order)``; node -1 (done) stays -1. At an inner
    node both children's boxes are tested and the walk goes to the near one that is hit, else
    the far one, else along the miss link: a child whose box misses costs no step. A node
    reached along a miss link is entered untested, which is safe: its children's boxes lie in
    its own, and a leaf's triangle tests are exact. ``any_hit``: a Python bool, or one boolean
    per ray (traced)."""
    ox, oy, oz, dx, dy, dz, ix, iy, iz, t_min = ray
    o, d, inv = V3(ox, oy, oz), V3(dx, dy, dz), (ix, iy, iz)
    octant = (dx < 0).astype(jnp.int32) + 2 * (dy < 0) + 4 * (dz < 0)
    here = jnp.maximum(node, 0)
    row = bvh.nodes[here]
    leaf_first, info = row[_ROW - 2].astype(jnp.int32), row[_ROW - 1].astype(jnp.int32)
    is_leaf = leaf_first >= 0
    start = jnp.maximum(leaf_first, 0)
    count = jnp.where(is_leaf, info, 0)
    # The two box tests and each triangle test are computed once and stored: XLA
    # would copy a test into every fused loop that reads it (the three outputs, and the nearest
    # triangle's t and index each), so they are divided by an opaque 1 (exact; see share). The
    # triangles are tested independently of each other, then the nearest taken.
    one = opaque_one(here.astype(jnp.uint32), ox.dtype)
    ts = share(one, *(jnp.where(j < count, triangle_t(o, d, *edges_row(row[9 * j: 9 * j + 9]), t_min), jnp.inf)
                      for j in range(LEAF_SIZE)))
    hits = share(one, *(jnp.where(_box_hit(row[6 * c: 6 * c + 6], o, inv, t_best), 1.0, 0.0).astype(ox.dtype)
                        for c in range(2)))
    t_leaf, j_leaf = ts[0], jnp.int32(0)
    for j in range(1, LEAF_SIZE):
        take = ts[j] < t_leaf
        t_leaf, j_leaf = jnp.where(take, ts[j], t_leaf), jnp.where(take, j, j_leaf)
    found = (node >= 0) & (t_leaf < t_best)
    t_best = jnp.where(found, t_leaf, t_best)
    best = jnp.where(found, start + j_leaf, best)
    negative = (octant >> (info & 3)) & 1 == 1
    right = info >> 2
    near_child, far_child = jnp.where(negative, right, here + 1), jnp.where(negative, here + 1, right)
    near_hit = jnp.where(negative, hits[1], hits[0]) > 0
    far_hit = jnp.where(negative, hits[0], hits[1]) > 0
    miss = bvh.miss[here, octant]
    nxt = jnp.where(is_leaf, miss, jnp.where(near_hit, near_child, jnp.where(far_hit, far_child, miss)))
    nxt = jnp.where(node >= 0, nxt, -1)
    if any_hit is True:
        nxt = jnp.where(found, -1, nxt)
    elif any_hit is not False:
        nxt = jnp.where(found & any_hit, -1, nxt)
    return nxt, t_best, best


def _walk_one(bvh: BVH, o, d, t_min, t_max, any_hit):
    """One ray's walk: ``(closest triangle in BVH order or -1, t)``."""
    r = _ray(o, d, t_min)
    init = (jnp.int32(0), jnp.asarray(t_max, o.dtype), jnp.int32(-1))
    _, t_best, best = jax.lax.while_loop(lambda s: s[0] >= 0, lambda s: _step(bvh, r, *s, any_hit), init)
    return best, t_best


def _enters_tree(bvh: BVH, o, d, t_min, t_max):
    """Whether a ray can meet the tree at all: a non-empty interval and a box of the root's
    children hit within it (a root that is a leaf: always). Elementwise over rays."""
    row = bvh.nodes[0]
    inv = tuple(1.0 / d[..., a] for a in range(3))
    oo = tuple(o[..., a] for a in range(3))
    hit = _box_hit(row[0:6], oo, inv, t_max) | _box_hit(row[6:12], oo, inv, t_max)
    return (t_max > t_min) & (hit | (row[_ROW - 2] >= 0))


def _walk_queue(bvh: BVH, o, d, t_min, t_max, any_hit, n_lanes: int, tail: bool = False):
    """The walks of ``n`` rays (``o``, ``d``: (n, 3); ``t_min``, ``t_max``: (n,)) on a work
    queue of ``n_lanes`` lanes: a lane whose ray is done takes the next ray in the same step,
    so that the loop runs about ``n * mean steps / n_lanes + max steps`` times, not ``max
    steps`` times over all ``n`` rays (batched walks run as long as their longest).
    ``any_hit``: a Python bool, or an (n,) boolean array (one per ray, carried by its lane).
    ``tail``: finish the last walks on a narrower queue (see below).

    Only the rays that enter the tree are queued (:func:`_enters_tree`, in ray order): the
    others would take a lane for a whole hand-out to find in their first step what one
    elementwise test over all rays finds (in a path tracer that is most shadow rays, which
    leave towards a light away from the mesh or carry no light at all, and idle lanes)."""
    n = o.shape[0]
    n_lanes = min(n, n_lanes)
    enters = _enters_tree(bvh, o, d, t_min, t_max)
    # Queue position -> ray: a scatter of every entering ray to its rank among them.
    rank = exclusive_prefix_sum(enters.astype(jnp.int32))
    m = jnp.sum(enters, dtype=jnp.int32)
    queued = jnp.zeros(n, jnp.int32).at[jnp.where(enters, rank, n)].set(jnp.arange(n, dtype=jnp.int32), mode="drop")
    # Each lane carries its ray's ten numbers, one array per number: the steps read them
    # as contiguous vectors (a row gathered by ray index would be read with a stride, one
    # number at a time), and they change only when a lane takes a new ray.
    rays = jax.vmap(_ray)(o, d, t_min)
    if isinstance(any_hit, bool):
        step = jax.vmap(lambda r, node, t, b: _step(bvh, r, node, t, b, any_hit))
    else:
        rays = (*rays, jnp.broadcast_to(any_hit, (n,)))
        step = jax.vmap(lambda r, node, t, b: _step(bvh, r[:-1], node, t, b, r[-1]))

    def body(q):
        ray_id, lane_ray, node, t_best, best, next_ray, out_best, out_t = q
        for _ in range(WALK_STEPS):
            node, t_best, best = step(lane_ray, node, t_best, best)
        free = node < 0
        done = free & (ray_id < n)
        slot = jnp.where(done, ray_id, n)
        out_best = out_best.at[slot].set(best, mode="drop")
        out_t = out_t.at[slot].set(t_best, mode="drop")
        # Free lanes take the next rays, in lane order.
        new_id = next_ray + exclusive_prefix_sum(free.astype(jnp.int32))
        take = free & (new_id < m)
        src = queued[jnp.minimum(new_id, n - 1)]
        ray_id = jnp.where(free, jnp.where(take, src, n), ray_id)
        lane_ray = tuple(jnp.where(take, r[src], x) for r, x in zip(rays, lane_ray, strict=True))
        node = jnp.where(take, 0, node)
        t_best = jnp.where(take, t_max[src], t_best)
        best = jnp.where(take, -1, best)
        next_ray = jnp.minimum(next_ray + jnp.sum(free, dtype=jnp.int32), m)
        return ray_id, lane_ray, node, t_best, best, next_ray, out_best, out_t

    lane = jnp.arange(n_lanes, dtype=jnp.int32)
    first = queued[:n_lanes]
    live = lane < m
    q0 = (jnp.where(live, first, n), tuple(r[first] for r in rays), jnp.where(live, 0, -1), t_max[first],
          jnp.full(n_lanes, -1, jnp.int32), jnp.minimum(m, n_lanes), jnp.full(n, -1, jnp.int32), t_max)
    n_tail = TAIL_LANES if tail and n_lanes > 2 * TAIL_LANES else 0
    if not n_tail:
        q = jax.lax.while_loop(lambda q: jnp.any(q[2] >= 0), body, q0)
        return q[6], q[7]
    # The tail: once every ray is handed out, the lanes finish one by one while every step still
    # costs all of them, as long as the longest walk. So when at most TAIL_LANES are busy, the
    # busy ones move to a narrower queue that finishes them.
    q = jax.lax.while_loop(lambda q: (q[5] < m) | (jnp.sum(q[2] >= 0, dtype=jnp.int32) > n_tail), body, q0)
    busy = q[2] >= 0
    to = jnp.where(busy, exclusive_prefix_sum(busy.astype(jnp.int32)), n_tail)

    def narrow(x, fill):
        return jnp.full((n_tail,), fill, x.dtype).at[to].set(x, mode="drop")

    ray_id, lane_ray, node, t_best, best, next_ray, out_best, out_t = q
    qt = (narrow(ray_id, n), tuple(narrow(x, 0) for x in lane_ray), narrow(node, -1), narrow(t_best, 0),
          narrow(best, -1), next_ray, out_best, out_t)
    q = jax.lax.while_loop(lambda q: jnp.any(q[2] >= 0), body, qt)
    return q[6], q[7]


def _batched_walk(mode):
    """The walk of one ray; ``vmap``-ed, the work queue of :func:`_walk_queue` over the batch.
    ``mode``: ``any_hit`` for every ray (a bool), or ``"ray"``: the walk's last argument."""

    def flag(f):
        return f if mode == "ray" else mode

    @jax.custom_batching.custom_vmap
    def walk(bvh, o, d, t_min, t_max, any_hit):
        return _walk_one(bvh, o, d, t_min, t_max, flag(any_hit))

    @walk.def_vmap
    def rule(axis_size, in_batched, bvh, o, d, t_min, t_max, any_hit):
        bvh_b, *ray_b = in_batched
        if any(jax.tree.leaves(bvh_b)):
            # A batch of BVHs (vmap over scenes): every ray walks its own, batched as usual.
            axes = (jax.tree.map(lambda b: 0 if b else None, bvh_b), *(0 if b else None for b in ray_b))
            out = jax.vmap(lambda *a: _walk_one(*a[:-1], flag(a[-1])), in_axes=axes)(bvh, o, d, t_min, t_max, any_hit)
            return out, (True, True)
        o, d, t_min, t_max, any_hit = (x if b else jnp.broadcast_to(x, (axis_size, *jnp.shape(x)))
                                       for x, b in zip((o, d, t_min, t_max, any_hit), ray_b, strict=True))
        # The walk of mixed rays is a path tracer's, one in every path step, whose tail is
        # paid at every step: it alone finishes on the narrower queue (the image-wide walks of
        # the Whitted tracer gained nothing from it and took 1.6x as long to compile).
        return _walk_queue(bvh, o, d, t_min, t_max, flag(any_hit), WALK_LANES, tail=mode == "ray"), (True, True)

    return walk


_WALKS = {False: _batched_walk(False), True: _batched_walk(True), "ray": _batched_walk("ray")}


def bvh_closest(bvh: BVH, o: Float[Array, "3"], d: Float[Array, "3"], t_min, t_max, *,
                any_hit=False) -> tuple[Array, Array]:
    """Closest triangle hit by one ray in (t_min, t_max): ``(original triangle index or -1, t)``;
    with ``any_hit``, the first hit found (for occlusion: whether there is one). ``any_hit``
    may be a traced boolean (one per ray, when ``vmap``-ed): rays of both kinds then share
    one walk.

    Written for one ray; ``vmap``-ed over rays it runs them on a work queue
    (:data:`WALK_LANES` lanes). Not differentiable (see the module docstring); callers
    recompute the hit.
    """
    o, d = jax.lax.stop_gradient(o), jax.lax.stop_gradient(d)
    bvh = jax.lax.stop_gradient(bvh)
    dtype = o.dtype
    t_min = jax.lax.stop_gradient(jnp.asarray(t_min, dtype))
    t_max = jax.lax.stop_gradient(jnp.asarray(t_max, dtype))
    if isinstance(any_hit, (bool, np.bool_)):
        best, t_best = _WALKS[bool(any_hit)](bvh, o, d, t_min, t_max, jnp.asarray(bool(any_hit)))
    else:
        best, t_best = _WALKS["ray"](bvh, o, d, t_min, t_max, jnp.asarray(any_hit, bool))
    index = jnp.where(best >= 0, bvh.order[jnp.maximum(best, 0)], -1)
    return index, t_best

"""A bounding volume hierarchy over triangles, for ray tracing meshes of 10k+ triangles.

Why a BVH and not a uniform grid: meshes loaded from OBJ files are very uneven (a detailed
statue on a two-triangle floor), and a grid's cell size must then be either too coarse for the
statue or too fine (and too big) for the floor; a BVH adapts to the geometry and bounds the work
per ray by roughly log2(triangles) box tests plus a few leaves.

Build: in numpy at scene-load time (topology is static; JAX would recompile for every mesh).
Top-down with a binned surface-area heuristic (SAH, 12 bins along the longest centroid axis),
leaves of at most ``LEAF_SIZE`` triangles. Traversal: per ray, a ``lax.while_loop`` over a small
fixed-size stack, near child first, pruning boxes farther than the closest hit found so far.
It returns only the *index* of the closest triangle; :mod:`jaxgfx._core.intersect` recomputes the hit
from that triangle differentiably (the discrete choice has no gradient anyway, and
``while_loop`` is not reverse-differentiable).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

__all__ = ["BVH", "build_bvh", "bvh_closest", "LEAF_SIZE", "STACK_SIZE"]

LEAF_SIZE = 4
STACK_SIZE = 64
_BINS = 12


class BVH(eqx.Module):
    """Flattened BVH. Node ``k`` is a leaf when ``left[k] < 0``; its triangles are
    ``order[first[k] : first[k] + count[k]]``. ``tris`` holds the triangles in that order,
    padded with ``LEAF_SIZE`` degenerate ones so a fixed-size slice never runs off the end."""

    box_min: Float[Array, "N 3"]
    box_max: Float[Array, "N 3"]
    left: Int[Array, "N"]
    right: Int[Array, "N"]
    first: Int[Array, "N"]
    count: Int[Array, "N"]
    order: Int[Array, "T"]  # BVH position -> original triangle index
    tris: Float[Array, "T+L 3 3"]
    depth: int = eqx.field(static=True, default=0)


def _sah_split(cent: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """Best (axis, threshold) by binned SAH, or None when a leaf is cheaper."""
    n = len(cent)
    cmin, cmax = cent.min(0), cent.max(0)
    extent = cmax - cmin
    axis = int(np.argmax(extent))
    if extent[axis] <= 0:
        return None
    b = np.minimum(((cent[:, axis] - cmin[axis]) / extent[axis] * _BINS).astype(np.int64), _BINS - 1)
    counts = np.bincount(b, minlength=_BINS)
    bmin = np.full((_BINS, 3), np.inf)
    bmax = np.full((_BINS, 3), -np.inf)
    np.minimum.at(bmin, b, lo)
    np.maximum.at(bmax, b, hi)

    def area(mn, mx):
        d = np.maximum(mx - mn, 0)
        return 2 * (d[..., 0] * d[..., 1] + d[..., 1] * d[..., 2] + d[..., 2] * d[..., 0])

    lmin = np.minimum.accumulate(bmin, 0)
    lmax = np.maximum.accumulate(bmax, 0)
    rmin = np.minimum.accumulate(bmin[::-1], 0)[::-1]
    rmax = np.maximum.accumulate(bmax[::-1], 0)[::-1]
    lcnt = np.cumsum(counts)
    rcnt = n - lcnt
    cost = np.full(_BINS - 1, np.inf)
    for s in range(_BINS - 1):
        if lcnt[s] and rcnt[s]:
            cost[s] = area(lmin[s], lmax[s]) * lcnt[s] + area(rmin[s + 1], rmax[s + 1]) * rcnt[s]
    s = int(np.argmin(cost))
    if not np.isfinite(cost[s]):
        return None
    return axis, b <= s


def build_bvh(triangles: np.ndarray, *, dtype=jnp.float32) -> BVH:
    """Build a BVH over ``triangles`` of shape (T, 3, 3) (world space, numpy)."""
    tris = np.asarray(triangles, np.float64)
    if tris.ndim != 3 or tris.shape[1:] != (3, 3) or len(tris) == 0:
        raise ValueError(f"build_bvh: triangles must have shape (T, 3, 3) with T > 0, got {tris.shape}")
    lo_all, hi_all = tris.min(1), tris.max(1)
    cent_all = tris.mean(1)
    nodes_min, nodes_max, left, right, first, count = [], [], [], [], [], []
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
        _, mask = split
        stack.append((idx[~mask], k, True, depth + 1))
        stack.append((idx[mask], k, False, depth + 1))
    if max_depth + 2 > STACK_SIZE:
        raise ValueError(f"build_bvh: tree depth {max_depth} exceeds the traversal stack ({STACK_SIZE})")
    order_arr = np.concatenate(order)
    padded = np.concatenate([tris[order_arr], np.zeros((LEAF_SIZE, 3, 3))], 0)
    return BVH(
        box_min=jnp.asarray(np.array(nodes_min), dtype), box_max=jnp.asarray(np.array(nodes_max), dtype),
        left=jnp.asarray(left, jnp.int32), right=jnp.asarray(right, jnp.int32),
        first=jnp.asarray(first, jnp.int32), count=jnp.asarray(count, jnp.int32),
        order=jnp.asarray(order_arr, jnp.int32), tris=jnp.asarray(padded, dtype), depth=max_depth,
    )


def _slab(o, inv_d, bmin, bmax, t_max):
    """Ray-box slab test; returns (hit, t_enter). ``fmin``/``fmax`` ignore the NaN of 0 * inf
    that appears when the origin lies on a slab plane and the direction is parallel to it."""
    t0 = (bmin - o) * inv_d
    t1 = (bmax - o) * inv_d
    t_enter = jnp.max(jnp.fmin(t0, t1))
    t_exit = jnp.min(jnp.fmax(t0, t1))
    return (t_exit >= jnp.maximum(t_enter, 0.0)) & (t_enter <= t_max), t_enter


def moller_trumbore(o, d, tri, eps):
    """Ray/triangle intersection (Möller and Trumbore 1997): ``(t, u, v)``, t = inf on a miss."""
    v0, v1, v2 = tri[..., 0, :], tri[..., 1, :], tri[..., 2, :]
    e1, e2 = v1 - v0, v2 - v0
    pvec = jnp.cross(d, e2)
    det = jnp.sum(e1 * pvec, -1)
    ok = jnp.abs(det) > eps
    inv = 1.0 / jnp.where(ok, det, 1.0)  # double-where: degenerate triangles never divide by 0
    s = o - v0
    u = jnp.sum(s * pvec, -1) * inv
    q = jnp.cross(s, e1)
    v = jnp.sum(d * q, -1) * inv
    t = jnp.sum(e2 * q, -1) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1)
    return jnp.where(hit, t, jnp.inf), u, v


def bvh_closest(bvh: BVH, o: Float[Array, "3"], d: Float[Array, "3"], t_min, t_max) -> tuple[Array, Array]:
    """Closest triangle hit by one ray in (t_min, t_max): ``(original triangle index or -1, t)``.

    Not differentiable (see the module docstring); callers recompute the hit.
    """
    o, d = jax.lax.stop_gradient(o), jax.lax.stop_gradient(d)
    tris = jax.lax.stop_gradient(bvh.tris)
    dtype = o.dtype
    inv_d = 1.0 / d  # +-inf for axis-parallel rays is what the slab test wants
    eps = jnp.asarray(1e-12 if dtype == jnp.float64 else 1e-9, dtype)
    stack = jnp.zeros(STACK_SIZE, jnp.int32)
    init = (stack, jnp.int32(1), jnp.asarray(t_max, dtype), jnp.int32(-1))

    def cond(state):
        return state[1] > 0

    def body(state):
        stack, sp, t_best, best = state
        sp = sp - 1
        node = stack[sp]
        hit, _ = _slab(o, inv_d, bvh.box_min[node], bvh.box_max[node], t_best)
        is_leaf = bvh.left[node] < 0

        def leaf(args):
            stack, sp, t_best, best = args
            start = bvh.first[node]
            cand = jax.lax.dynamic_slice_in_dim(tris, start, LEAF_SIZE, 0)
            t, _, _ = moller_trumbore(o, d, cand, eps)
            valid = (jnp.arange(LEAF_SIZE) < bvh.count[node]) & (t > t_min) & (t < t_best)
            t = jnp.where(valid, t, jnp.inf)
            j = jnp.argmin(t)
            better = t[j] < t_best
            return stack, sp, jnp.where(better, t[j], t_best), jnp.where(better, start + j, best)

        def inner(args):
            stack, sp, t_best, best = args
            l, r = bvh.left[node], bvh.right[node]
            _, tl = _slab(o, inv_d, bvh.box_min[l], bvh.box_max[l], t_best)
            _, tr = _slab(o, inv_d, bvh.box_min[r], bvh.box_max[r], t_best)
            near, far = jnp.where(tl <= tr, l, r), jnp.where(tl <= tr, r, l)
            stack = stack.at[sp].set(far).at[sp + 1].set(near)  # near popped first
            return stack, sp + 2, t_best, best

        def skip(args):
            return args

        branch = jnp.where(hit, jnp.where(is_leaf, 0, 1), 2)
        return jax.lax.switch(branch, (leaf, inner, skip), (stack, sp, t_best, best))

    _, _, t_best, best = jax.lax.while_loop(cond, body, init)
    index = jnp.where(best >= 0, bvh.order[jnp.maximum(best, 0)], -1)
    return index, t_best

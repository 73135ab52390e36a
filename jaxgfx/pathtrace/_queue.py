"""Layout 2: a work queue of (sample, pixel) items over persistent lanes (forward; any depth)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array

from .. import sampling as S
from .._core.intersect import Hit
from .._core.vec import V3, exclusive_prefix_sum, opaque_one, sel
from ..world import flatten
from ._kernel import Kernel, Path, add_pairs, start, visible, zero_pairs
from ._plan import (
    BVH_QUEUE_LANES,
    MAX_QUEUE_ITEMS,
    MAX_UNBOUNDED_DEPTH,
    QUEUE_LANES,
    RR_START,
    Plan,
    largest_divisor_at_most,
)

__all__ = ["queue_samples", "queue_batch", "queue_render", "chunk_sums", "fold", "exclusive_prefix_sum"]


def queue_samples(scene, sp: Plan, key, first_sample, n_samples: int, n_lanes: int | None = None):
    """Per-sample radiance of samples ``first_sample ..`` of every pixel, shape
    ``(n_samples, H*W, 3)``, traced by a work queue: ``n_lanes`` lanes each follow one path
    and, when it ends, take the next unassigned (sample, pixel) item in the same loop
    iteration. So the loop runs about (total path segments) / lanes iterations however unequal
    the path lengths are (under a sphere paths are 4x longer than on the open floor).
    """
    world = flatten(scene)
    dtype = scene.dtype
    first = jnp.asarray(first_sample, jnp.uint32)
    seeds = S.sample_seeds(key, first + jnp.arange(n_samples, dtype=jnp.uint32))
    kernel = Kernel(sp, scene, world, one=opaque_one(seeds[0], dtype))
    pixels = sp.height * sp.width
    items = n_samples * pixels
    if n_lanes is None:
        n_lanes = BVH_QUEUE_LANES if sp.has_accel else QUEUE_LANES
    n_lanes = min(items, n_lanes)
    base = S.key_to_seed(key)
    depth = sp.max_depth
    # With a BVH, the shadow rays of a step and the closest hits of the next segments go
    # through one walk (see Kernel.intersect_with).
    joint = sp.has_accel and bool(sp.nee_lights)

    def random_for(stream, pseed, s):
        def random(pad):
            return S.sample_pad(sp.sampler, stream=stream, pixel_seed=pseed, sample_index=s,
                                spp=sp.spp, pad=pad, dtype=dtype)
        return random

    def item_constants(item):
        s_off = item // pixels
        pixel = (item % pixels).astype(jnp.uint32)
        return (first + s_off.astype(jnp.uint32), pixel, (pixel // sp.width).astype(dtype),
                (pixel % sp.width).astype(dtype), S.pixel_seed(base, pixel), seeds[s_off])

    class Lane(NamedTuple):
        path: Path  # the current segment (k >= 1) of the lane's item, or idle
        hit: Hit  # that segment, intersected
        k: Array  # segment number
        item: Array  # work item, -1: idle
        stream: Array
        pending: tuple  # direct light of the last vertex, not yet added
        out_item: Array  # an item that ended in the last step, to be written now (-1: none)
        out_value: V3
        u_next: tuple  # the 8 numbers (pads 2k-1, 2k) of the current vertex, drawn last step

    def start_item(item):
        """Camera ray of work ``item`` (its sample's stream and pixel)."""
        s, pixel, row, col, pseed, seed = item_constants(jnp.maximum(item, 0))
        stream = S.path_stream(seed, pixel)
        u = random_for(stream, pseed, s)(0)
        row, col, u0, u1 = kernel.share(row, col, u[0], u[1])
        return start(*kernel.camera_ray(row, col, u0, u1)), stream

    def lane_step(lane: Lane):
        """One vertex of one lane; where its path ends, the lane's next path starts."""
        busy = lane.item >= 0
        has_out = lane.out_item >= 0
        # Pending light belongs to the path that ended last step (written below), or else to
        # this path, before its next emission: the same order of additions as the scan.
        with_pending = add_pairs(lane.path.radiance, lane.pending)
        out_value = add_pairs(lane.out_value, lane.pending)
        path = lane.path._replace(radiance=sel(has_out, lane.path.radiance, with_pending))
        # The vertex's random numbers were drawn at the end of the last step (computed once
        # there, instead of inside every fused loop that uses them).
        pads = iter((lane.u_next[:4], lane.u_next[4:]))
        new, pending, u_rr, *shadow = kernel.vertex(path, lane.hit, lambda pad: next(pads), lane.k, defer=joint)
        if depth > 0:
            last = lane.k >= depth
            ended = last | ~new.alive
            # At the last segment only its emission counts (the scan stops there too).
            pending = tuple((c, jnp.where(last, 0.0, w)) for c, w in pending)
            # and its shadow ray carries nothing: it is not traced.
            shadow = [sh._replace(dist=jnp.where(last, 0.0, sh.dist)) for sh in shadow]
        else:
            # Russian roulette: survive with q = min(1, max(beta)), then beta /= q. Its number
            # must not be one that chose anything else at this vertex.
            q = jnp.minimum(1.0, new.beta.max())
            roulette = lane.k >= RR_START
            beta = new.beta.scale(jnp.where(roulette & (q > 0), 1.0 / jnp.where(q > 0, q, 1.0), 1.0))
            new = new._replace(beta=beta, alive=new.alive & (~roulette | (u_rr < q)))
            ended = ~new.alive | (lane.k >= MAX_UNBOUNDED_DEPTH)
        ended = busy & ended
        return new, pending, ended, out_value, has_out, shadow

    def draw(item, stream, k):
        s, _, _, _, pseed, _ = item_constants(jnp.maximum(item, 0))
        random = random_for(stream, pseed, s)
        return tuple(random(2 * k - 1)) + tuple(random(2 * k))

    # The per-ray functions above are called on whole arrays of lanes, not vmapped: they are
    # elementwise, and tracing them directly skips vmap's batching rule for every operation
    # traced, which is most of the step's trace time; values that do not depend on the lane come out as
    # scalars and are broadcast at the end of the step.
    class Q(NamedTuple):
        lane: Lane
        next_item: Array  # items handed out, counting each lane's first request (see below)
        before: Array  # next_item before the last step
        buf: Array

    # Every lane starts idle and "wanting work" (item -2), so that the first iteration hands
    # out the first items through the same code as later ones (no second copy to compile).
    zero = jnp.zeros((n_lanes,), dtype)
    z3 = V3(zero, zero, zero)
    lane0 = Lane(jax.vmap(start)(z3, z3), Hit(jnp.full((n_lanes,), jnp.inf, dtype), jnp.full((n_lanes,), -1, jnp.int32),
                                                jnp.zeros((n_lanes,), jnp.int32), zero, zero),
                 jnp.ones((n_lanes,), jnp.int32), jnp.full((n_lanes,), -2, jnp.int32), jnp.zeros((n_lanes,), jnp.uint32),
                 jax.vmap(lambda _: zero_pairs(sp, dtype))(zero), jnp.full((n_lanes,), -1, jnp.int32), z3,
                 (zero,) * 8)
    q0 = Q(lane0, jnp.int32(0), jnp.int32(0), jnp.zeros((items, 3), dtype))

    def cond(q):
        # Every lane asks for work in the first step, and afterwards a lane asks once for every
        # path that ends; so after a step, next_item - n_lanes paths have ended, and the ones
        # that ended before that step have been written. Done when all items are written: a
        # scalar test, where reducing over the lanes' states compiles to kernels of its own
        # and runs a reduction over all lanes in every step.
        return q.before - n_lanes < items

    def body(q):
        lane = q.lane
        new, pending, ended, out_value, has_out, shadow = lane_step(lane)
        # Paths that ended last step are written now, with their last direct light (a scatter,
        # not an add: the sums happen later, in the canonical order).
        buf = q.buf.at[jnp.where(has_out, lane.out_item, items)].set(out_value.stack(), mode="drop")
        # Lanes whose path ended (or that wait for their first item) take the next items, in
        # lane order.
        wants = ended | (lane.item == -2)
        taken = wants.astype(jnp.int32)
        new_item = q.next_item + exclusive_prefix_sum(taken)
        next_item = new_item[-1] + taken[-1]
        item = jnp.where(wants, jnp.where(new_item < items, new_item, -1), lane.item)
        fresh, fresh_stream = start_item(item)
        path = jax.tree.map(lambda a, b: jnp.where(wants, a, b), fresh, new)
        stream = jnp.where(wants, fresh_stream, lane.stream)
        if shadow:
            # Idle lanes (no item left) trace nothing.
            hit, blocked = kernel.intersect_with(path.origin, path.direction, jnp.where(item >= 0, jnp.inf, 0.0),
                                                 shadow[0])
            pending = visible(pending, blocked)
        else:
            hit = kernel.intersect(path.origin, path.direction)
        k = jnp.where(wants, 1, lane.k + 1)
        lane = Lane(path, hit, k, item, stream, pending,
                    jnp.where(ended, lane.item, -1), sel(ended, new.radiance, out_value),
                    draw(item, stream, k))
        lane = jax.tree.map(lambda x, ref: jnp.broadcast_to(x, ref.shape), lane, q.lane)
        return Q(lane, next_item, q.next_item, buf)

    q = jax.lax.while_loop(cond, body, q0)
    return q.buf.reshape(n_samples, pixels, 3)


def chunk_sums(x, chunk: int):
    """``(n, P, 3)`` per-sample values to ``(n / chunk, P, 3)`` canonical chunk sums
    ``x_0 + x_1 + ... + x_{c-1}``, added in sample order."""
    x = x.reshape(-1, chunk, *x.shape[1:])
    total = x[:, 0]
    for i in range(1, chunk):
        total = total + x[:, i]
    return total


def fold(acc, sums):
    """``acc + s_0 + s_1 + ...`` added one at a time, in order."""
    def add(a, v):
        return a + v, None

    return jax.lax.scan(add, acc, sums)[0]


def queue_batch(scene, sp: Plan, key, acc, first_chunk, n_chunks: int, n_lanes: int | None = None):
    x = queue_samples(scene, sp, key, first_chunk * sp.chunk, n_chunks * sp.chunk, n_lanes)
    return fold(acc, chunk_sums(x, sp.chunk))


def queue_render(scene, sp: Plan, key, n_lanes: int | None = None):
    """Whole render by the queue, in runs of at most :data:`MAX_QUEUE_ITEMS` items."""
    pixels = sp.height * sp.width
    per_run = largest_divisor_at_most(sp.n_chunks, max(1, MAX_QUEUE_ITEMS // (pixels * sp.chunk)))
    acc = jnp.zeros((pixels, 3), scene.dtype)

    def run(acc, r):
        return queue_batch(scene, sp, key, acc, r * per_run, per_run, n_lanes), None

    acc, _ = jax.lax.scan(run, acc, jnp.arange(sp.n_chunks // per_run, dtype=jnp.int32))
    return acc.reshape(sp.height, sp.width, 3)

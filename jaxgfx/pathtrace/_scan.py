"""Layout 1: a wavefront of samples in a fixed-length scan over bounces (differentiable)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int, PRNGKeyArray

from .. import sampling as S
from .._core.vec import opaque_one
from ..scene._types import Scene
from ..world import flatten
from ._kernel import Kernel, add_pairs, start, zero_pairs
from ._plan import Plan, plan

__all__ = ["radiance_samples", "accumulate_scan", "scan_carry"]


def _pixel_constants(sp: Plan, key, dtype):
    pix = jnp.arange(sp.height * sp.width, dtype=jnp.uint32)
    rows = (pix // sp.width).astype(dtype)
    cols = (pix % sp.width).astype(dtype)
    base = S.key_to_seed(key)
    return pix, rows, cols, S.pixel_seed(base, pix)


def scan_carry(body, carry, xs):
    """The final carry of ``lax.scan(body, carry, xs)``; a scan of length 1 is one plain call.
    (A scan's jvp and partial evaluation trace its body several times to find the
    differentiated carries: with length-1 scans over bounces and chunks, a small fit's programs
    took about 3x as long to trace.)"""
    if xs.shape[0] == 1:
        return body(carry, xs[0])[0]
    return jax.lax.scan(body, carry, xs)[0]


def radiance_samples(
    scene: Scene, key: PRNGKeyArray, first_sample: Int[Array, ""] | int, count: int, *,
    plan_: Plan | None = None,
) -> Float[Array, "count H W 3"]:
    """Per-sample radiance images of samples ``first_sample .. first_sample + count - 1``
    (bounded ``max_depth``; a fixed-length scan over bounces, reverse-differentiable).

    Sample ``s`` of pixel ``(i, j)`` depends only on ``key``, ``s`` and the pixel.
    """
    sp = plan(scene) if plan_ is None else plan_
    if sp.max_depth < 1:
        raise ValueError("radiance_samples: needs a bounded render.max_depth (>= 1); "
                         "unbounded paths are rendered by render_pathtrace / render_progressive")
    world = flatten(scene)
    dtype = scene.dtype
    samples = jnp.asarray(first_sample, jnp.uint32) + jnp.arange(count, dtype=jnp.uint32)
    seeds = S.sample_seeds(key, samples)
    kernel = Kernel(sp, scene, world, one=opaque_one(seeds[0], dtype))
    pix, rows, cols, pseeds = _pixel_constants(sp, key, dtype)

    def one(seed, s, pixel, row, col, pseed):
        stream = S.path_stream(seed, pixel)

        def random(pad):
            return S.sample_pad(sp.sampler, stream=stream, pixel_seed=pseed, sample_index=s,
                                spp=sp.spp, pad=pad, dtype=dtype)

        u = random(0)
        st = start(*kernel.camera_ray(row, col, u[0], u[1]))
        h = kernel.intersect(st.origin, st.direction)
        pending = zero_pairs(sp, dtype)

        def step(carry, k):
            st, h, pending = carry
            st = st._replace(radiance=add_pairs(st.radiance, pending))
            new, pending, _ = kernel.vertex(st, h, random, k)
            return (new, kernel.intersect(new.origin, new.direction), pending), None

        if sp.max_depth > 1:
            bounces = jnp.arange(1, sp.max_depth, dtype=jnp.int32)
            st, h, pending = scan_carry(step, (st, h, pending), bounces)
        st = st._replace(radiance=add_pairs(st.radiance, pending))
        _, _, _, rad = kernel.arrive(st, h)  # the last segment: only what it sees
        return rad.stack()

    per_pixel = jax.vmap(one, in_axes=(None, None, 0, 0, 0, 0))
    out = jax.vmap(per_pixel, in_axes=(0, 0, None, None, None, None))(seeds, samples, pix, rows, cols, pseeds)
    return out.reshape(count, sp.height, sp.width, 3)


def _chunk_sum_scan(scene, sp: Plan, key, chunk_index):
    """The canonical chunk sum ``x_0 + x_1 + ... + x_{c-1}`` (sequential, from 0)."""
    x = radiance_samples(scene, key, chunk_index * sp.chunk, sp.chunk, plan_=sp)
    total = x[0]
    for i in range(1, sp.chunk):
        total = total + x[i]
    return total


def accumulate_scan(scene, sp: Plan, key, acc, first_chunk, n_chunks):
    def body(acc, c):
        return acc + _chunk_sum_scan(scene, sp, key, c), None

    chunks = jnp.asarray(first_chunk, jnp.int32) + jnp.arange(n_chunks, dtype=jnp.int32)
    return scan_carry(body, acc, chunks)

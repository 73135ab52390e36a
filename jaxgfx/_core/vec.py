"""Vectors as triples of scalars: the layout of every per-ray kernel of the tracers.

A per-ray kernel is written for one ray with its vectors as :class:`V3` (three same-shaped
arrays). Called on one ray it works on scalars; ``vmap``-ed, or called directly on arrays of
rays, every quantity becomes one flat array over rays (structure of arrays), which XLA fuses
into long vector loops. The same code on ``(N, 3)`` arrays reads every component with a
stride, and the path tracer ran many times slower that way (docs/pathtrace.md).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Int

__all__ = ["V3", "sel", "zero3", "safe_unit", "reflect", "no_share", "share", "opaque_one", "lanes",
           "exclusive_prefix_sum"]


class V3(NamedTuple):
    """A 3-vector (or RGB colour) of three same-shaped arrays."""

    x: Array
    y: Array
    z: Array

    @staticmethod
    def of(a) -> V3:
        a = jnp.asarray(a)
        return V3(a[..., 0], a[..., 1], a[..., 2])

    def __add__(self, o):  # type: ignore[override]
        return V3(self.x + o.x, self.y + o.y, self.z + o.z)

    def __sub__(self, o):
        return V3(self.x - o.x, self.y - o.y, self.z - o.z)

    def __neg__(self):
        return V3(-self.x, -self.y, -self.z)

    def scale(self, s) -> V3:
        return V3(self.x * s, self.y * s, self.z * s)

    def times(self, o) -> V3:
        """Componentwise product (colours)."""
        return V3(self.x * o.x, self.y * o.y, self.z * o.z)

    def dot(self, o):
        return self.x * o.x + self.y * o.y + self.z * o.z

    def cross(self, o) -> V3:
        return V3(self.y * o.z - self.z * o.y, self.z * o.x - self.x * o.z, self.x * o.y - self.y * o.x)

    def mean(self):
        return (self.x + self.y + self.z) * (1.0 / 3.0)

    def max(self):
        return jnp.maximum(jnp.maximum(self.x, self.y), self.z)

    def abs_max(self):
        return jnp.maximum(jnp.maximum(jnp.abs(self.x), jnp.abs(self.y)), jnp.abs(self.z))

    def any_positive(self):
        return (self.x > 0) | (self.y > 0) | (self.z > 0)

    def stack(self):
        return jnp.stack(jnp.broadcast_arrays(self.x, self.y, self.z), -1)


def sel(c, a, b):
    """``where`` for scalars and V3s alike."""
    if isinstance(a, V3):
        return V3(jnp.where(c, a.x, b.x), jnp.where(c, a.y, b.y), jnp.where(c, a.z, b.z))
    return jnp.where(c, a, b)


def zero3(dtype) -> V3:
    z = jnp.zeros((), dtype)
    return V3(z, z, z)


def safe_unit(v: V3) -> V3:
    """``v / |v|``; 0 for v = 0, with a finite gradient (double where)."""
    sq = v.dot(v)
    ok = sq > 0
    inv = jnp.where(ok, jax.lax.rsqrt(jnp.where(ok, sq, 1.0)), 0.0)
    return v.scale(inv)


def reflect(w: V3, n: V3) -> V3:
    """``w`` (pointing away from the surface) mirrored about the unit normal ``n``."""
    return n.scale(2.0 * n.dot(w)) - w


def no_share(*xs):
    return xs


def share(one, *xs):
    """The float values in ``xs``, divided by ``one``: a traced 1 that XLA cannot fold (see
    :func:`opaque_one`), so exact (x / 1 = x). XLA duplicates chains of cheap operations into
    every fused loop that reads them, and on the CPU every SoA component (x, y, z, each colour
    channel) is its own loop: a scalar weight shared by three channels was computed three
    times. A division counts as expensive, so it is computed once, stored, and read by all
    (docs/pathtrace.md has what it bought)."""
    def div(x):
        x = jnp.asarray(x)
        return x / one.astype(x.dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x
    return jax.tree.map(div, xs)


def opaque_one(seed, dtype):
    """1.0, computed from a traced uint32 in a way XLA does not simplify (x == x + 1 is never
    true in modular arithmetic)."""
    return jnp.where(seed == seed + jnp.uint32(1), 2.0, 1.0).astype(dtype)


def lanes(fn, *args):
    """``fn`` (written for one ray: scalar arguments) applied to arguments that may be arrays
    of rays: ``vmap``-ed over their common shape (flattened), a plain call on scalars. For the
    parts of a kernel that are not elementwise (a BVH walk, a search over all triangles)."""
    leaves, treedef = jax.tree.flatten(args)
    shape = jnp.broadcast_shapes(*(jnp.shape(x) for x in leaves))
    if not shape:
        return fn(*args)
    flat = [jnp.broadcast_to(x, shape).reshape(-1) for x in leaves]
    out = jax.vmap(lambda *xs: fn(*jax.tree.unflatten(treedef, xs)))(*flat)
    return jax.tree.map(lambda x: x.reshape(shape + x.shape[1:]), out)


def exclusive_prefix_sum(x: Int[Array, " n"]) -> Int[Array, " n"]:
    """``out[i] = x[0] + ... + x[i-1]`` for small non-negative integers (sums below 2^24), as
    two small matrix products with triangular 0/1 matrices: the entries are laid out as rows of
    ``c``, summed within each row by ``rows @ strict_upper(c)`` and across rows by
    ``totals @ strict_upper(r)``. Exact in float32 (every partial sum is an integer below 2^24).
    XLA's CPU cumsum is a reduce-window (quadratic), and a log-depth
    ``lax.associative_scan`` compiles to dozens of loops (a large share of the queue body's
    kernels and of its compile time); the products are 2 library calls, and no slower at run
    time."""
    n = x.shape[0]
    c = min(128, n)
    r = -(-n // c)
    xf = jnp.pad(x.astype(jnp.float32), (0, r * c - n)).reshape(r, c)
    within = xf @ jnp.asarray(np.triu(np.ones((c, c), np.float32), 1))
    before = jnp.sum(xf, axis=1) @ jnp.asarray(np.triu(np.ones((r, r), np.float32), 1))
    return (within + before[:, None]).reshape(-1)[:n].astype(x.dtype)

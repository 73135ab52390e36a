"""Primitive assembly: clipping a triangle against the near plane in homogeneous coordinates.

A vertex ``(x, y, z, w)`` in clip space is in front of the near plane when ``z >= -w`` (NDC
``z >= -1``; lecture notes 3.1.2 maps camera ``z = -near`` to NDC -1). Clipping happens *before*
the divide by ``w``: a vertex behind the camera has ``w < 0`` and dividing first would fling it
through infinity to the wrong side of the screen. The cut of an edge is linear in clip space,
``P = A + t (B - A)`` with ``t = d_A / (d_A - d_B)`` and ``d = z + w`` (Sutherland and Hodgman
1974, one plane): 3 vertices in front give the triangle unchanged, 2 give a quad (two triangles),
1 gives a smaller triangle, 0 cull it. Orientation is kept, so back-face culling still works.

The cut is always computed from the vertex in front (``A``) towards the one behind, so two faces
sharing a cut edge produce bit-identical new vertices and stay watertight.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from .._safe import safe_div

__all__ = ["clip_near", "near_distance"]


def near_distance(clip: Float[Array, "... 4"]) -> Float[Array, "..."]:
    """``z + w``: positive in front of the near plane, 0 on it, negative behind."""
    return clip[..., 2] + clip[..., 3]


def _cut(a: Array, da: Array, b: Array, db: Array) -> Array:
    # da >= 0 > db whenever the result is used, so da - db > 0; safe_div keeps the unused
    # (masked) cases finite in value and gradient.
    t = safe_div(da, da - db)
    return a + t * (b - a)


def clip_near(tri: Float[Array, "3 4"]) -> tuple[Float[Array, "2 3 4"], Bool[Array, " 2"]]:
    """Clip one clip-space triangle against the near plane (unbatched; ``vmap`` over faces).

    Returns two triangle slots and which of them exist: ``(T, T)`` empty, ``(T, -)`` for 3 or 1
    vertices in front, ``(T, T)`` for 2 in front (the quad split along a diagonal), ``(-, -)``
    when the whole triangle is behind. A triangle wholly in front comes back bit-for-bit.
    """
    d = near_distance(tri)
    inside = d >= 0
    n = jnp.sum(inside)
    # Rotate the corners (keeping the winding) so that the odd one out comes first (n = 1:
    # the only vertex in front) or last (n = 2: the only vertex behind).
    first_in = jnp.argmax(inside)
    only_out = jnp.argmin(inside)
    start = jnp.where(n == 1, first_in, (only_out + 1) % 3)
    order = (start + jnp.arange(3)) % 3
    v, dv = tri[order], d[order]

    # n == 1: v0 in front, v1 and v2 behind.
    p01 = _cut(v[0], dv[0], v[1], dv[1])
    p02 = _cut(v[0], dv[0], v[2], dv[2])
    one = jnp.stack([v[0], p01, p02])
    # n == 2: v0, v1 in front, v2 behind: the quad v0 v1 p12 p02.
    p12 = _cut(v[1], dv[1], v[2], dv[2])
    two_a = jnp.stack([v[0], v[1], p12])
    two_b = jnp.stack([v[0], p12, p02])

    first = jnp.where(n == 3, tri, jnp.where(n == 1, one, two_a))
    second = two_b
    pieces = jnp.stack([first, second])
    valid = jnp.stack([n >= 1, n == 2])
    return pieces, valid

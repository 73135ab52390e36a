"""The ray/triangle test (Moller and Trumbore 1997), the one every tracer and the BVH walk use.

Written on :class:`~jaxgfx._core.vec.V3` triples, so that it is elementwise over rays (and
triangles) and fuses into one loop: the BVH walk calls it on a leaf's stored rows, brute force
on all triangles at once, and the closest hit recomputes the winner's ``t``, ``u``, ``v`` with
it, differentiably.
"""

from __future__ import annotations

import jax.numpy as jnp

from .vec import V3

__all__ = ["triangle_tuv", "triangle_t", "edges_row"]


def triangle_tuv(o: V3, d: V3, v0: V3, e1: V3, e2: V3):
    """``(t, u, v)`` of the ray ``o + t d`` against the plane of the triangle with vertex
    ``v0`` and edges ``e1 = v1 - v0``, ``e2 = v2 - v0``, with ``u``, ``v`` the barycentrics of
    vertices 1 and 2; ``t = inf`` for a ray parallel to the plane (or a degenerate triangle).
    No inside test: differentiable in the vertices and the ray."""
    p = d.cross(e2)
    det = e1.dot(p)
    ok = det != 0  # scale-free: a tiny triangle of a scene scaled by 1e-4 is still a triangle
    inv = 1.0 / jnp.where(ok, det, 1.0)  # double where: a degenerate triangle never divides by 0
    s = o - v0
    u = s.dot(p) * inv
    q = s.cross(e1)
    v = d.dot(q) * inv
    t = jnp.where(ok, e2.dot(q) * inv, jnp.inf)
    return t, u, v


def triangle_t(o: V3, d: V3, v0: V3, e1: V3, e2: V3, t_min):
    """Distance to the triangle along the ray when it hits it beyond ``t_min``, else inf."""
    t, u, v = triangle_tuv(o, d, v0, e1, e2)
    inside = (u >= 0) & (v >= 0) & (u + v <= 1) & (t > t_min)
    return jnp.where(inside, t, jnp.inf)


def edges_row(row) -> tuple[V3, V3, V3]:
    """``(v0, e1, e2)`` of a stored row ``(v0, v1 - v0, v2 - v0)`` of 9 numbers (last axis)."""
    return (V3(row[..., 0], row[..., 1], row[..., 2]), V3(row[..., 3], row[..., 4], row[..., 5]),
            V3(row[..., 6], row[..., 7], row[..., 8]))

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

from typing import NamedTuple

import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from .._safe import safe_div

__all__ = ["clip_near", "near_distance", "near_polygon", "NearPolygon"]


def near_distance(clip: Float[Array, "... 4"]) -> Float[Array, "..."]:
    """``z + w``: positive in front of the near plane, 0 on it, negative behind."""
    return clip[..., 2] + clip[..., 3]


def _cut(a: list, da: Array, b: list, db: Array) -> list:
    # da >= 0 > db whenever the result is used, so da - db > 0; safe_div keeps the unused
    # (masked) cases finite in value and gradient.
    t = safe_div(da, da - db)
    return [ac + t * (bc - ac) for ac, bc in zip(a, b, strict=True)]


def _select(cond: Array, a: list, b: list) -> list:
    return [jnp.where(cond, x, y) for x, y in zip(a, b, strict=True)]


def clip_near(tri: Float[Array, "*B 3 4"]) -> tuple[Float[Array, "*B 2 3 4"], Bool[Array, "*B 2"]]:
    """Clip clip-space triangles against the near plane (elementwise over leading dimensions).

    Returns two triangle slots per input and which of them exist: the triangle itself for 3
    vertices in front (bit for bit), a smaller triangle for 1, the quad split along a diagonal for
    2, nothing when the whole triangle is behind. Winding is kept.
    """
    # Written on per-component arrays (no gathers), so XLA fuses it into one loop over faces.
    v = [[tri[..., k, c] for c in range(4)] for k in range(3)]
    d = [vk[2] + vk[3] for vk in v]
    inside = [dk >= 0 for dk in d]
    n = sum(i.astype(jnp.int32) for i in inside)
    # Rotate the corners (keeping the winding) so that the odd one out comes first (n = 1: the
    # only vertex in front) or last (n = 2: the only vertex behind): start index 0, 1 or 2.
    odd = [jnp.where(n == 1, inside[k], ~inside[k]) for k in range(3)]
    start = jnp.where(odd[0], 0, jnp.where(odd[1], 1, 2))
    start = jnp.where(n == 1, start, (start + 1) % 3)

    def corner(k):
        return _select(start == 0, v[k % 3], _select(start == 1, v[(k + 1) % 3], v[(k + 2) % 3]))

    def dist(k):
        return jnp.where(start == 0, d[k % 3], jnp.where(start == 1, d[(k + 1) % 3], d[(k + 2) % 3]))

    r = [corner(k) for k in range(3)]
    dr = [dist(k) for k in range(3)]
    # n == 1: r0 in front, r1 and r2 behind.   n == 2: r0, r1 in front, r2 behind.
    p01 = _cut(r[0], dr[0], r[1], dr[1])
    p02 = _cut(r[0], dr[0], r[2], dr[2])
    p12 = _cut(r[1], dr[1], r[2], dr[2])
    one = (r[0], p01, p02)
    two_a = (r[0], r[1], p12)
    two_b = (r[0], p12, p02)
    first = [_select(n == 3, v[k], _select(n == 1, one[k], two_a[k])) for k in range(3)]
    pieces = jnp.stack([
        jnp.stack([jnp.stack(c, -1) for c in first], -2),
        jnp.stack([jnp.stack(c, -1) for c in two_b], -2),
    ], -3)
    valid = jnp.stack([n >= 1, n == 2], -1)
    return pieces, valid


class NearPolygon(NamedTuple):
    """The near-clipped triangle as a convex polygon of up to four screen-space edges.

    Every field is a list of per-component arrays with the input's leading shape. ``edges`` are
    ``(ax, ay, bx, by, valid)`` in pixel coordinates, in winding order: the three original
    edges cut to the front part (invalid when both ends are behind), then the new edge along the
    near plane (valid when the triangle was cut). ``plane`` holds three distinct polygon
    vertices ``(X, Y, Z)`` (Z = NDC depth) that fix the depth plane; ``count`` is the number of
    vertices in front (0 = culled).
    """

    edges: list
    plane: list
    count: Array


def near_polygon(tri: Float[Array, "*B 3 4"], *, height: int, width: int) -> NearPolygon:
    """Clip clip-space triangles to the near plane and map the result to pixel coordinates.

    Same clipping as :func:`clip_near`, but kept as the polygon's boundary: a pixel is inside the
    clipped triangle when it is inside every valid edge, and the two triangles of a cut quad
    never need a shared diagonal. Elementwise over leading dimensions, no gathers.
    """
    v = [[tri[..., k, c] for c in range(4)] for k in range(3)]
    d = [vk[2] + vk[3] for vk in v]
    inside = [dk >= 0 for dk in d]
    count = sum(i.astype(jnp.int32) for i in inside)

    def screen(p, used):
        # Points that are not used may have w <= 0: give them w = 1 (double where for gradients).
        w = jnp.where(used, p[3], 1.0)
        return [(p[0] / w + 1) * (width / 2), (1 - p[1] / w) * (height / 2), p[2] / w]

    corners = [screen(v[k], inside[k]) for k in range(3)]
    cuts = []
    for e in range(3):
        a, b = e, (e + 1) % 3
        crossing = inside[a] != inside[b]
        # From the vertex in front towards the one behind, whichever way the edge runs.
        p_in = _select(inside[a], v[a], v[b])
        p_out = _select(inside[a], v[b], v[a])
        d_in = jnp.where(inside[a], d[a], d[b])
        d_out = jnp.where(inside[a], d[b], d[a])
        cuts.append(screen(_cut(p_in, d_in, p_out, d_out), crossing))
    edges, starts = [], []
    for e in range(3):
        a, b = e, (e + 1) % 3
        start = _select(inside[a], corners[a], cuts[e])
        end = _select(inside[b], corners[b], cuts[e])
        edges.append((start[0], start[1], end[0], end[1], inside[a] | inside[b]))
        starts.append((start, inside[a] | inside[b]))
    # The near edge runs from the cut where the boundary leaves the front half-space to the cut
    # where it comes back.
    exits = [inside[e] & ~inside[(e + 1) % 3] for e in range(3)]
    enters = [~inside[e] & inside[(e + 1) % 3] for e in range(3)]
    exit_pt = _select(exits[0], cuts[0], _select(exits[1], cuts[1], cuts[2]))
    enter_pt = _select(enters[0], cuts[0], _select(enters[1], cuts[1], cuts[2]))
    cut = (count == 1) | (count == 2)
    edges.append((exit_pt[0], exit_pt[1], enter_pt[0], enter_pt[1], cut))
    starts.append((exit_pt, cut))
    # Depth plane through the first three valid edge starts (distinct vertices of the polygon):
    # the three corners when nothing was cut.
    plane = []
    for slot in range(3):
        pick, found = None, jnp.zeros_like(count)
        for pt, ok in starts:
            take = ok & (found == slot)
            pick = pt if pick is None else _select(take, pt, pick)
            found = found + ok.astype(found.dtype)
        plane.append(pick)
    return NearPolygon(edges=edges, plane=plane, count=count)

"""Ray-scene intersection for the tracers: closest hit, occlusion, the ray offset, normals.

Written for one ray in the :class:`~jaxgfx._core.vec.V3` layout, and callable on arrays of
rays (the parts that are not elementwise, the BVH walk and brute force over triangles, are
``vmap``-ed by :func:`~jaxgfx._core.vec.lanes`). All spheres are tested at once along a
trailing axis of objects, and all planes, so a scene's program does not grow with its object
count. Triangles go through the BVH of :mod:`jaxgfx.accel` when the scene has one (it is built
at load), else all at once. The BVH returns only the winning triangle's
index; its ``t`` and barycentrics are then recomputed from that triangle with plain
differentiable arithmetic, so gradients reach the geometry through ``t`` even though the
choice of primitive is discrete.

One offset rule for every secondary ray (:func:`offset`) and one rule for the near end of a
shadow ray (:func:`occluded`): both relative to the coordinates' magnitude, with no absolute
floor, so that a scene scaled by 1e4 does not self-intersect in float32 and one scaled by 1e-4
is not stepped over by an offset the size of itself.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from .._safe import safe_sqrt
from ..accel import bvh_closest
from ..world import World
from .layout import Layout
from .triangle import triangle_t, triangle_tuv
from .vec import V3, lanes, safe_unit, sel

__all__ = ["Hit", "ray_epsilon", "sphere_t", "closest_hit", "closest_and_occluded", "occluded", "offset", "geometric_normal", "surface_point",
           "shading_normal", "facing"]


def ray_epsilon(dtype) -> float:
    """Relative offset of secondary rays' origins (times the coordinates' magnitude)."""
    return 1e-9 if dtype == jnp.float64 else 1e-4


class Hit(NamedTuple):
    t: Array  # inf on a miss
    obj: Array  # object id (see Layout), -1 on a miss
    tri: Array  # triangle index for mesh hits (0 otherwise)
    u: Array  # barycentrics of vertices 1 and 2 of that triangle (Moller-Trumbore's u, v)
    v: Array


def sphere_t(c: V3, r, o: V3, d: V3, t_min):
    """Nearest root above t_min of |o + t d - c| = r (unit d), inf if none. The discriminant
    r^2 - |oc - (oc.d) d|^2 keeps its precision for small, far spheres (Ray Tracing Gems ch. 7)
    and the near root uses the stable form c / q."""
    oc = o - c
    b = oc.dot(d)
    cc = oc.dot(oc) - r * r
    h = oc - d.scale(b)
    disc = r * r - h.dot(h)
    ok = disc >= 0
    # safe_sqrt: sqrt'(0) is inf, and a tangent ray or a radius-0 sphere seen through its centre
    # has disc = 0 exactly; inf times the zero cotangent of the unused branch would be NaN.
    sq = safe_sqrt(disc)
    q = -b - jnp.where(b >= 0, sq, -sq)
    t1 = jnp.where(q == 0, 0.0, cc / jnp.where(q == 0, 1.0, q))
    lo, hi = jnp.minimum(t1, q), jnp.maximum(t1, q)
    t = jnp.where(lo > t_min, lo, jnp.where(hi > t_min, hi, jnp.inf))
    return jnp.where(ok, t, jnp.inf)


def _triangle_tuv(tri, o: V3, d: V3):
    """:func:`~jaxgfx._core.triangle.triangle_tuv` on the vertices ``tri`` (``(..., 3, 3)``)."""
    v0, v1, v2 = V3.of(tri[..., 0, :]), V3.of(tri[..., 1, :]), V3.of(tri[..., 2, :])
    return triangle_tuv(o, d, v0, v1 - v0, v2 - v0)


def _closest_triangle(world: World, accel, o: V3, d: V3, t_min, t_max, any_hit: bool = False):
    """Index of the closest triangle hit in (t_min, t_max), or -1 (one ray, scalars); with
    ``any_hit`` and a BVH, of the first one found."""
    o3, d3 = o.stack(), d.stack()
    if accel is not None:
        k, _ = bvh_closest(accel, o3, d3, t_min, t_max, any_hit=any_hit)
        return k
    tris = world.triangles
    v0, v1, v2 = V3.of(tris[:, 0]), V3.of(tris[:, 1]), V3.of(tris[:, 2])
    ts = triangle_t(o, d, v0, v1 - v0, v2 - v0, t_min)
    ts = jnp.where(ts < t_max, ts, jnp.inf)
    k = jnp.argmin(ts).astype(jnp.int32)
    return jnp.where(jnp.isfinite(ts[k]), k, -1)


def closest_hit(lay: Layout, world: World, accel, o: V3, d: V3, t_min, t_max, *, skip: int | None = None,
                any_hit: bool = False) -> Hit:
    """Closest hit with t in (t_min, t_max); ``d`` a unit vector. Object id ``skip`` (a sphere
    or plane, static) is left out: a shadow ray towards a point on a convex emitter cannot be
    blocked by that emitter. ``any_hit`` (occlusion): among triangles, any hit in the interval
    will do, not only the closest (the BVH walk stops at the first)."""
    best = _analytic(lay, world, o, d, t_min, skip)
    k = None
    if lay.mesh_ranges:
        t_cap = jnp.minimum(best[0], t_max)
        k = lanes(lambda *a: _closest_triangle(world, accel, V3(*a[:3]), V3(*a[3:6]), a[6], a[7], any_hit),
                  *o, *d, jnp.asarray(t_min, o.x.dtype), t_cap)
    return _with_triangle(lay, world, o, d, t_max, best, k)


def closest_and_occluded(lay: Layout, world: World, accel, o: V3, d: V3, t_max, so: V3, sd: V3, dist, *,
                         skip: int | None = None) -> tuple[Hit, Array]:
    """``closest_hit(.., o, d, 0, t_max)`` and ``occluded(.., so, sd, dist, skip=skip)`` of
    arrays of rays of one shape, the same values, with one BVH walk for both kinds of ray (a
    flag per ray says which): one loop over twice the rays, whose last steps, where few
    lanes are still busy, are paid once instead of twice."""
    if not lay.mesh_ranges or accel is None:
        return (closest_hit(lay, world, accel, o, d, 0.0, t_max),
                occluded(lay, world, accel, so, sd, dist, skip=skip))
    dtype = o.x.dtype
    s_min, s_max = _shadow_interval(so, dist)
    best_a = _analytic(lay, world, o, d, 0.0, None)
    best_b = _analytic(lay, world, so, sd, s_min, skip)
    zero = jnp.zeros((), dtype)
    per_ray = (*o, *d, zero, jnp.minimum(best_a[0], t_max), jnp.asarray(False),
               *so, *sd, s_min, jnp.minimum(best_b[0], s_max), jnp.asarray(True))
    shape = jnp.broadcast_shapes(*(jnp.shape(x) for x in per_ray))
    flat = [jnp.broadcast_to(x, shape).reshape(-1) for x in per_ray]
    both = [jnp.concatenate([a, b]) for a, b in zip(flat[:9], flat[9:], strict=True)]
    k = lanes(lambda *a: _closest_triangle(world, accel, V3(*a[:3]), V3(*a[3:6]), a[6], a[7], a[8]), *both)
    n = flat[0].shape[0]
    ka, kb = k[:n].reshape(shape), k[n:].reshape(shape)
    return (_with_triangle(lay, world, o, d, t_max, best_a, ka),
            _with_triangle(lay, world, so, sd, s_max, best_b, kb).obj >= 0)


def _analytic(lay: Layout, world: World, o: V3, d: V3, t_min, skip: int | None):
    """The closest sphere or plane hit beyond t_min: ``(t or inf, object or -1)``."""
    dtype = o.x.dtype
    inf = jnp.asarray(jnp.inf, dtype)
    best_t, best_obj = inf, jnp.int32(-1)
    # Spheres, then planes: each group tested at once, along a trailing axis of its objects, so
    # the program is that of one object whatever their number. The first of equal distances wins,
    # as in a loop over the objects with a strict "<" (argmin returns the first minimum).
    # t_min may be one per ray (occlusion): it gets the objects' axis too.
    t_lo = jnp.asarray(t_min)[..., None]
    if lay.n_spheres:
        ts = sphere_t(V3(*(world.sphere_center[:, i] for i in range(3))), world.sphere_radius,
                      _trailing(o), _trailing(d), t_lo)
        best_t, best_obj = _nearest(ts, 0, skip, inf, best_t, best_obj)
    if lay.n_planes:
        n = V3(*(world.plane_normal[:, i] for i in range(3)))
        pt = V3(*(world.plane_point[:, i] for i in range(3)))
        o1, d1 = _trailing(o), _trailing(d)
        denom = n.dot(d1)
        ok = denom != 0
        t = (pt - o1).dot(n) / jnp.where(ok, denom, 1.0)
        good = ok & (t > t_lo)
        bounded = np.asarray(lay.plane_bounded, bool)
        if bounded.any():
            rel = o1 + d1.scale(jnp.where(good, t, 0.0)) - pt
            tan = V3(*(world.plane_tangent[:, i] for i in range(3)))
            u, v = rel.dot(tan), rel.dot(n.cross(tan))
            size = world.plane_size
            inside = (jnp.abs(u) <= size) & (jnp.abs(v) <= size)
            good = good & (inside | ~bounded)
        t = jnp.where(good, t, inf)
        best_t, best_obj = _nearest(t, lay.n_spheres, skip, inf, best_t, best_obj)
    return best_t, best_obj


def _with_triangle(lay: Layout, world: World, o: V3, d: V3, t_max, best, k) -> Hit:
    """The hit: the analytic ``best`` ``(t, object)`` or the triangle ``k`` (-1: none; None:
    no meshes) found nearer, if within t_max."""
    dtype = o.x.dtype
    inf = jnp.asarray(jnp.inf, dtype)
    zero = jnp.zeros((), dtype)
    best_t, best_obj = best
    best_tri, best_u, best_v = jnp.int32(0), zero, zero
    if k is not None:
        found = k >= 0
        k = jnp.maximum(k, 0).astype(jnp.int32)
        # The search chose the triangle; t, u, v are recomputed from it (differentiable, and
        # free of the edge tests that could disagree with the search's by rounding).
        t, u, v = _triangle_tuv(world.triangles[k], o, d)
        t = jnp.where(found, t, inf)
        mesh_obj = jnp.int32(lay.first_mesh)
        for j, (start, _) in enumerate(lay.mesh_ranges[1:], start=1):
            mesh_obj = jnp.where(k >= start, jnp.int32(lay.first_mesh + j), mesh_obj)
        take = t < best_t
        best_t = jnp.where(take, t, best_t)
        best_obj = jnp.where(take, mesh_obj, best_obj)
        best_tri = jnp.where(take, k, best_tri)
        best_u, best_v = jnp.where(take, u, best_u), jnp.where(take, v, best_v)
    hit = best_t < t_max
    return Hit(jnp.where(hit, best_t, inf), jnp.where(hit, best_obj, -1), best_tri, best_u, best_v)


def _trailing(v: V3) -> V3:
    """``v`` with a trailing axis of length 1, to broadcast against a group of objects."""
    return V3(*(jnp.asarray(c)[..., None] for c in v))


def _nearest(ts, first: int, skip: int | None, inf, best_t, best_obj):
    """Fold the distances ``ts`` (``(..., K)``, objects ``first`` to ``first + K - 1``) into the
    running closest hit; object ``skip`` and NaN distances never win."""
    k = ts.shape[-1]
    ts = jnp.where(jnp.isnan(ts), inf, ts)
    if skip is not None and first <= skip < first + k:
        ts = jnp.where(np.arange(k) == skip - first, inf, ts)
    j = jnp.argmin(ts, axis=-1)
    # The winner's distance by a one-hot sum, not min: min's gradient is shared among equal
    # distances, a loop's goes to the first, as here (the other terms are exact zeros).
    t = jnp.sum(jnp.where(j[..., None] == np.arange(k), ts, 0.0), axis=-1) if k > 1 else ts[..., 0]
    take = t < best_t
    return jnp.where(take, t, best_t), jnp.where(take, (first + j).astype(jnp.int32), best_obj)


def offset(p: V3, n: V3) -> V3:
    """A secondary ray's origin: ``p`` moved off the surface along the unit normal ``n`` (on
    the side the ray leaves to), by :func:`ray_epsilon` times the coordinates' magnitude
    (relative, no absolute floor: see the module docstring)."""
    scale = jnp.maximum(p.abs_max(), jnp.finfo(p.x.dtype).tiny)
    return p + n.scale(ray_epsilon(p.x.dtype) * scale)


def occluded(lay: Layout, world: World, accel, o: V3, d: V3, dist, *, skip: int | None = None):
    """Whether anything lies between ``o`` (already offset) and ``o + dist d`` (unit ``d``),
    both ends excluded. The near end is relative to the origin's magnitude, like
    :func:`offset` (an absolute 1e-4 would be the size of a whole scene scaled by 1e-4); the far
    end stops short of the light's own surface by 10 epsilons of the distance, more than the
    rounding of a point sampled on it."""
    t_min, t_max = _shadow_interval(o, dist)
    return closest_hit(lay, world, accel, o, d, t_min, t_max, skip=skip, any_hit=True).obj >= 0


def _shadow_interval(o: V3, dist):
    """The ``(t_min, t_max)`` that :func:`occluded` tests."""
    eps = ray_epsilon(o.x.dtype)
    return eps * jnp.maximum(o.abs_max(), jnp.finfo(o.x.dtype).tiny), dist * (1 - 10 * eps)


def geometric_normal(lay: Layout, world: World, h: Hit, p: V3) -> V3:
    """Unit geometric normal at the hit point ``p`` of object ``h.obj`` (not yet faced); for
    triangles the face normal ``(v1 - v0) x (v2 - v0)``, normalised: :func:`surface_point`'s
    normal (its rebuilt point, unused, is dead code to XLA)."""
    return surface_point(lay, world, h, p)[1]


def surface_point(lay: Layout, world: World, h: Hit, p: V3) -> tuple[V3, V3]:
    """``(point, ng)``: the hit point ``p = o + t d`` put back onto the surface of object
    ``h.obj``, and the unit geometric normal there (which :func:`geometric_normal` returns
    alone), sharing its selects. On a sphere ``c + r n`` with ``n = (p - c) / |p - c|``, on a plane ``p`` less its
    height above it, on a triangle ``v0 + u e1 + v e2`` from the hit's barycentrics (PBRT's
    reprojection).

    ``o + t d`` carries the rounding of ``t``, which grows with the distance travelled: from a
    camera 10^4 radii away a sphere's hit point lies farther off it in float32 than the
    secondary rays' offset steps over (self-shadowing speckle). The point rebuilt from the
    surface is off it by a few roundings of its own coordinates, whatever the ray's length;
    mathematically it is the same point, and so are its derivatives.
    """
    dtype = p.x.dtype
    q = p
    n = V3(jnp.zeros((), dtype), jnp.ones((), dtype), jnp.zeros((), dtype))
    if lay.n_spheres:
        # The hit sphere's centre first (selects of scalars), then one normalisation: the
        # code is that of one sphere whatever their number (each SoA component is its own
        # fused loop, so this chain is compiled and run once per component).
        c = V3.of(world.sphere_center[0])
        r = world.sphere_radius[0]
        for k in range(1, lay.n_spheres):
            c = sel(h.obj == k, V3.of(world.sphere_center[k]), c)
            r = jnp.where(h.obj == k, world.sphere_radius[k], r)
        on_sphere = (h.obj >= 0) & (h.obj < lay.n_spheres)
        # (p - c) / |p - c|, not (p - c) / r: p carries the rounding of o + t d, and a normal of
        # length |p - c| / r != 1 gives the next direction that length too, which the unit-d
        # intersection turns into a hit point off the sphere again: over hundreds of bounces
        # inside a closed sphere the error grows (|d| drifted to 0.94 in 400 bounces) until
        # an origin lands outside and the path escapes (tests/test_stability.py, albedo 0.999).
        ns = safe_unit(p - c)
        n, q = sel(on_sphere, ns, n), sel(on_sphere, c + ns.scale(r), q)
    if lay.n_planes:
        # The hit plane's normal and height above it by selects, then one step.
        def height(k):
            nk = V3.of(world.plane_normal[k])
            return nk, nk.dot(p - V3.of(world.plane_point[k]))

        npl, dh = height(0)
        for k in range(1, lay.n_planes):
            hit_k = h.obj == lay.n_spheres + k
            nk, dk = height(k)
            npl, dh = sel(hit_k, nk, npl), jnp.where(hit_k, dk, dh)
        on_plane = (h.obj >= lay.n_spheres) & (h.obj < lay.first_mesh)
        n, q = sel(on_plane, npl, n), sel(on_plane, p - npl.scale(dh), q)
    if lay.mesh_ranges:
        tri = world.triangles[h.tri]
        v0, v1, v2 = V3.of(tri[..., 0, :]), V3.of(tri[..., 1, :]), V3.of(tri[..., 2, :])
        e1, e2 = v1 - v0, v2 - v0
        on_mesh = h.obj >= lay.first_mesh
        n, q = sel(on_mesh, safe_unit(e1.cross(e2)), n), sel(on_mesh, v0 + e1.scale(h.u) + e2.scale(h.v), q)
    return q, n


def shading_normal(lay: Layout, world: World, h: Hit, ng: V3) -> V3:
    """The normal the BSDF sees (not yet faced): on triangles the corners' shading normals
    (``world.triangle_normals``, resolved from each mesh's ``shading``) interpolated with the
    hit's barycentrics, ``normalize((1-u-v) N0 + u N1 + v N2)``; elsewhere ``ng``."""
    normals = getattr(world, "triangle_normals", None)
    if not lay.mesh_ranges or normals is None:
        return ng
    nc = normals[h.tri]
    w0 = 1.0 - h.u - h.v
    ns = V3.of(nc[..., 0, :]).scale(w0) + V3.of(nc[..., 1, :]).scale(h.u) + V3.of(nc[..., 2, :]).scale(h.v)
    ns = safe_unit(ns)
    # A degenerate interpolation (opposite corner normals) falls back to the face normal.
    ok = ns.dot(ns) > 0
    return sel((h.obj >= lay.first_mesh) & ok, ns, ng)


def facing(n: V3, d: V3) -> V3:
    """Two-sided surfaces: ``n`` flipped to face against the incoming direction ``d``."""
    return sel(n.dot(d) > 0, -n, n)

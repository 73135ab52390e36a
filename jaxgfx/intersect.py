"""Ray-scene intersection for one ray (batch with ``vmap``): spheres, planes, triangles.

Spheres and planes are few, so every ray tests all of them at once (vectorised over objects).
Triangles go through the BVH of :mod:`jaxgfx.accel` when the scene has one, else all at once.
The closest hit's ``t`` and normal are always recomputed from the winning primitive with
plain differentiable arithmetic, so gradients flow to the camera, lights and geometry through
``t`` even though the choice of primitive is discrete.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from ._safe import safe_normalize, safe_sqrt
from .accel import BVH, bvh_closest, moller_trumbore
from .world import World

__all__ = ["Hit", "intersect_spheres", "intersect_planes", "closest_hit", "occluded", "ray_epsilon"]


class Hit(eqx.Module):
    t: Float[Array, ""]  # inf on a miss
    normal: Float[Array, "3"]  # geometric unit normal (not yet faced towards the ray)
    material: Int[Array, ""]  # index into the material table; 0 on a miss
    hit: Bool[Array, ""]


def ray_epsilon(dtype) -> float:
    """Relative offset for secondary rays, scaled by the hit distance's magnitude by callers."""
    return 1e-9 if dtype == jnp.float64 else 1e-4


def intersect_spheres(world: World, o, d) -> Float[Array, "S 2"]:
    """Both roots (t_near, t_far) against every sphere; inf where missed.

    ``d`` is a unit vector. The discriminant is computed as r^2 - |oc - (oc.d) d|^2 (Ray
    Tracing Gems ch. 7), which keeps its precision when the sphere is tiny compared with its
    distance, and t_near uses the stable quadratic root c / q.
    """
    oc = o - world.sphere_center  # (S, 3)
    b = oc @ d
    c = jnp.sum(oc * oc, -1) - world.sphere_radius**2
    h = oc - b[:, None] * d
    disc = world.sphere_radius**2 - jnp.sum(h * h, -1)
    hit = disc >= 0
    sq = safe_sqrt(disc)
    q = -b - jnp.where(b >= 0, sq, -sq)
    q_safe = jnp.where(q == 0, 1.0, q)
    t1 = jnp.where(q == 0, 0.0, c / q_safe)
    t2 = q
    lo, hi = jnp.minimum(t1, t2), jnp.maximum(t1, t2)
    return jnp.where(hit[:, None], jnp.stack([lo, hi], -1), jnp.inf)


def intersect_planes(world: World, o, d) -> Float[Array, "P"]:
    denom = world.plane_normal @ d
    ok = jnp.abs(denom) > 1e-12
    t = jnp.sum((world.plane_point - o) * world.plane_normal, -1) / jnp.where(ok, denom, 1.0)
    p = o + t[:, None] * d
    rel = p - world.plane_point
    u = jnp.sum(rel * world.plane_tangent, -1)
    bitangent = jnp.cross(world.plane_normal, world.plane_tangent)
    v = jnp.sum(rel * bitangent, -1)
    inside = ~world.plane_bounded | ((jnp.abs(u) <= world.plane_size) & (jnp.abs(v) <= world.plane_size))
    return jnp.where(ok & inside, t, jnp.inf)


def _first_after(ts: Array, t_min) -> Array:
    return jnp.where(ts > t_min, ts, jnp.inf)


def closest_hit(
    world: World, accel: BVH | None, o: Float[Array, "3"], d: Float[Array, "3"], *,
    t_min: float | Array = 0.0, t_max: float | Array = jnp.inf,
) -> Hit:
    """The closest hit with t in (t_min, t_max). ``d`` must be a unit vector."""
    dtype = o.dtype
    inf = jnp.asarray(jnp.inf, dtype)
    best_t, best_n, best_m = inf, jnp.zeros(3, dtype), jnp.int32(0)

    if world.sphere_radius.shape[0]:
        roots = intersect_spheres(world, o, d)
        near = _first_after(roots[:, 0], t_min)
        far = _first_after(roots[:, 1], t_min)
        ts = jnp.minimum(near, far)
        k = jnp.argmin(ts)
        t = ts[k]
        t_finite = jnp.where(jnp.isfinite(t), t, 0.0)  # double where: no inf * 0 in the gradient
        n = safe_normalize(o + t_finite * d - world.sphere_center[k])
        take = t < best_t
        best_t = jnp.where(take, t, best_t)
        best_n = jnp.where(take, n, best_n)
        best_m = jnp.where(take, world.sphere_material[k], best_m)

    if world.plane_point.shape[0]:
        ts = _first_after(intersect_planes(world, o, d), t_min)
        k = jnp.argmin(ts)
        t = ts[k]
        take = t < best_t
        best_t = jnp.where(take, t, best_t)
        best_n = jnp.where(take, world.plane_normal[k], best_n)
        best_m = jnp.where(take, world.plane_material[k], best_m)

    if world.triangles.shape[0]:
        eps = 1e-12 if dtype == jnp.float64 else 1e-9
        if accel is not None:
            k, _ = bvh_closest(accel, o, d, t_min, jnp.minimum(best_t, t_max))
            found = k >= 0
            k = jnp.maximum(k, 0)
            tri = world.triangles[k]
            # The BVH chose the triangle; recompute t from its plane (differentiable, and free of
            # the edge tests that could disagree with the BVH's by rounding).
            t = jnp.where(found, _planar_t(o, d, tri), inf)
        else:
            ts, _, _ = moller_trumbore(o, d, world.triangles, eps)
            ts = _first_after(ts, t_min)
            k = jnp.argmin(ts)
            t = ts[k]
            tri = world.triangles[k]
        e1, e2 = tri[1] - tri[0], tri[2] - tri[0]
        n = safe_normalize(jnp.cross(e1, e2))
        take = t < jnp.minimum(best_t, t_max)
        best_t = jnp.where(take, t, best_t)
        best_n = jnp.where(take, n, best_n)
        best_m = jnp.where(take, world.triangle_material[k], best_m)

    hit = best_t < t_max
    return Hit(jnp.where(hit, best_t, inf), best_n, jnp.where(hit, best_m, 0), hit)


def _planar_t(o, d, tri):
    """Distance along the ray to the plane of ``tri`` (the hit point is known to be inside)."""
    n = jnp.cross(tri[1] - tri[0], tri[2] - tri[0])
    denom = jnp.dot(n, d)
    ok = jnp.abs(denom) > 0
    return jnp.where(ok, jnp.dot(tri[0] - o, n) / jnp.where(ok, denom, 1.0), jnp.inf)


def occluded(
    world: World, accel: BVH | None, o: Float[Array, "3"], d: Float[Array, "3"], t_max
) -> Bool[Array, ""]:
    """Whether anything lies on the segment from ``o`` along unit ``d`` up to ``t_max``."""
    eps = ray_epsilon(o.dtype)
    # t_min relative to the origin's magnitude, like the origin offset of secondary rays: an
    # absolute 1e-4 would be the size of a whole scene scaled by 1e-4.
    t_min = eps * jnp.maximum(jnp.max(jnp.abs(o)), jnp.finfo(o.dtype).tiny)
    h = closest_hit(world, accel, o, d, t_min=t_min, t_max=t_max * (1 - eps))
    return h.hit

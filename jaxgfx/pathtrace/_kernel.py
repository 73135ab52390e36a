"""The per-ray path tracing step on the renderer core (:mod:`jaxgfx._core`), shared by the scan
and work-queue layouts and by the distribution ray tracer."""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax.numpy as jnp
from jaxtyping import Array

from .._core import bsdf as B
from .._core import lights as L
from .._core.intersect import (
    Hit,
    closest_and_occluded,
    closest_hit,
    facing,
    geometric_normal,
    occluded,
    offset,
    shading_normal,
)
from .._core.rays import camera_basis, camera_ray, film_ndc
from .._core.vec import V3, no_share, share, zero3
from ..scene._types import Scene
from ..texture import apply_textures, has_textures, hit_factors, pixel_spread
from ..world import World
from ._plan import Plan

__all__ = ["Path", "start", "Kernel", "ShadowRay", "next_event", "visible", "add_pairs", "zero_pairs", "nee_lights"]


class Path(NamedTuple):
    origin: V3
    direction: V3
    beta: V3  # throughput: product of f cos / pdf so far
    radiance: V3  # estimate accumulated so far (without the pending direct light)
    alive: Array
    prev_pdf: Array  # density of the direction just sampled (MIS)
    prev_delta: Array  # the camera or a delta lobe: emission found counts fully
    prev_point: V3  # the vertex the direction was sampled at (not offset)
    prev_obj: Array


def start(o: V3, d: V3) -> Path:
    dtype = o.x.dtype
    one = jnp.ones((), dtype)
    return Path(o, d, V3(one, one, one), zero3(dtype), jnp.asarray(True), jnp.zeros((), dtype),
                jnp.asarray(True), o, jnp.int32(-1))


def nee_lights(sp: Plan, scene: Scene, world: World) -> tuple:
    """The light objects next-event estimation samples: the scene's lights and an emitter for
    every emissive sphere, bounded plane and mesh (:mod:`jaxgfx._core.lights`)."""
    out = []
    emission = world.materials.emission
    for kind, i in sp.nee_lights:
        if kind == "light":
            out.append(scene.lights[i])
            continue
        obj = sp.emitter_object(kind, i)
        le = emission[sp.object_material[obj]]
        if kind == "sphere":
            out.append(L.SphereEmitter(radiance=le, obj=obj, center=world.sphere_center[i],
                                       radius=world.sphere_radius[i]))
        elif kind == "plane":
            out.append(L.PlaneEmitter(radiance=le, obj=obj, point=world.plane_point[i], normal=world.plane_normal[i],
                                      tangent=world.plane_tangent[i], size=world.plane_size[i]))
        else:
            first, end = sp.mesh_ranges[i]
            out.append(L.MeshEmitter.of(world.triangles[first:end], le, obj))
    return tuple(out)


class ShadowRay(NamedTuple):
    """A shadow ray not yet traced: what :func:`~jaxgfx._core.intersect.occluded` takes."""
    origin: V3
    direction: V3
    dist: Array  # 0 where the ray carries no light (nothing to trace)
    skip: int | None


def next_event(sp: Plan, lights: tuple, world: World, accel, mat: B.Mat, u, p: V3, n: V3, ngf: V3, wo: V3,
               obj_here, beta: V3, alive, *, share=no_share, defer: bool = False):
    """Direct light at vertex ``p`` from one sampled light, as pairs ``(colour, scalar)`` whose
    products sum to ``beta * f * cos * Le / pdf * visibility`` (times the light strategy's MIS
    weight): one pair per BSDF lobe. Keeping the geometry (light sample, shadow ray, MIS) in one
    scalar per lobe lets XLA compute it once instead of once per colour channel.

    ``n`` is the faced shading normal, ``ngf`` the faced geometric one (the shadow ray's
    offset); the geometry is that of ``p`` itself, only the shadow ray starts off the surface.

    ``defer``: return ``(pairs, ShadowRay)``, the pairs without the shadow ray's visibility,
    for the caller to trace the ray (with others) and apply it by :func:`visible`."""
    terms = sp.terms
    s = L.sample_one(lights, u, p, obj_here)
    cos_i = n.dot(s.wi)
    w = jnp.where(alive & (cos_i > 0), cos_i * s.scale, 0.0)
    if sp.estimator == "mis":
        pdf_b = mat.p_smooth * B.pdf_smooth(sp.estimator, terms, mat, n, wo, s.wi)
        w = w * jnp.where(s.delta, 1.0, L.power_heuristic(s.pdf, pdf_b))
    # With a single light that is a sphere or a bounded plane, the shadow ray ends on that
    # convex emitter, which cannot block it: leave it out of the test (statically).
    skip = None
    if len(sp.nee_lights) == 1 and sp.nee_lights[0][0] in ("sphere", "plane"):
        skip = sp.emitter_object(*sp.nee_lights[0])
    origin = offset(p, ngf)
    if defer:
        (w,) = share(w)
        shadow = ShadowRay(origin, s.wi, jnp.where(w > 0, s.dist, 0.0), skip)
    else:
        blocked = occluded(sp, world, accel, origin, s.wi, s.dist, skip=skip)
        (w,) = share(jnp.where(blocked, 0.0, w))
    lit = beta.times(s.colour)
    pairs = tuple((lit.times(c), w * scalar) for c, scalar in B.smooth_lobes(terms, mat, n, wo, s.wi))
    return (pairs, shadow) if defer else pairs


def visible(pairs, blocked):
    """Deferred direct light (:func:`next_event` with ``defer``) where its shadow ray is not
    ``blocked``."""
    return tuple((c, jnp.where(blocked, 0.0, w)) for c, w in pairs)


def add_pairs(rad: V3, pairs) -> V3:
    for colour, scalar in pairs:
        rad = rad + colour.scale(scalar)
    return rad


def zero_pairs(sp: Plan, dtype):
    n = (("diffuse" in sp.terms) + ("specular" in sp.terms)) if sp.nee_lights else 0
    return tuple((zero3(dtype), jnp.zeros((), dtype)) for _ in range(n))


class Kernel:
    """The per-ray path tracing step for one scene (static structure, traced arrays).

    A vertex step takes the current segment *already intersected* (``h``) and returns the next
    segment, to be intersected by the caller, and the vertex's direct light as pending pairs,
    to be added before the next segment's emission. Both layouts (scan and queue) carry the
    hit and the pending light to the next step; that order of additions is the same in both,
    and it keeps the two expensive parts (intersection, light sample) each computed once."""

    def __init__(self, sp: Plan, scene: Scene, world: World, *, one=None):
        self.sp, self.scene, self.world = sp, scene, world
        self.accel = scene.accel
        self.consts = {m: B.material_consts(sp, world, m) for m in sp.materials}
        self.lights = nee_lights(sp, scene, world)
        self.env = V3.of(scene.environment.radiance)
        self.share = no_share if one is None else functools.partial(share, one)
        self.camera = camera_basis(scene.camera, sp.width, sp.height)
        self.textured = has_textures(scene)

    def camera_ray(self, row, col, u0, u1):
        """The ray through film position (col + u0, row + u1) in pixel units (box filter)."""
        return camera_ray(self.camera, *film_ndc(row, col, u0, u1, self.sp.width, self.sp.height))

    def intersect(self, o: V3, d: V3) -> Hit:
        return closest_hit(self.sp, self.world, self.accel, o, d, 0.0, jnp.inf)

    def intersect_with(self, o: V3, d: V3, t_max, shadow: ShadowRay):
        """``(intersect(o, d) within t_max, whether the shadow ray is blocked)``, one BVH walk
        for both (:func:`~jaxgfx._core.intersect.closest_and_occluded`)."""
        return closest_and_occluded(self.sp, self.world, self.accel, o, d, t_max, shadow.origin, shadow.direction,
                                    shadow.dist, skip=shadow.skip)

    def arrive(self, st: Path, h: Hit):
        """Add what the current segment sees: the environment or an emitter."""
        sp = self.sp
        hit = h.obj >= 0
        x = st.origin + st.direction.scale(jnp.where(hit, h.t, 0.0))  # double where: t = inf
        ng = geometric_normal(sp, self.world, h, x)
        mat = B.material_at(sp, self.consts, h.obj)
        if self.textured:  # textures multiply the hit's diffuse and emission (jaxgfx.texture)
            mat = apply_textures(mat, *hit_factors(self.scene, sp, self.world, h, x, cos_view=ng.dot(st.direction),
                                                   spread=pixel_spread(self.scene.camera, sp.height)))
        e = self.env.scale(jnp.where(hit, 0.0, 1.0))
        if "emission" in sp.terms:
            w = jnp.where(hit, 1.0, 0.0)
            if sp.estimator in ("nee", "mis") and any(not lt.delta for lt in self.lights):
                pdf_l = L.pdf_hit_any(self.lights, st.prev_point, st.prev_obj, h.obj, x, ng, st.direction)
                sampled = pdf_l > 0
                if sp.estimator == "nee":
                    wl = jnp.where(sampled, 0.0, 1.0)
                else:
                    wl = jnp.where(sampled, L.power_heuristic(st.prev_pdf, pdf_l), 1.0)
                w = w * jnp.where(st.prev_delta, 1.0, wl)
            (w,) = self.share(w)
            e = e + mat.emission.scale(w)
        rad = st.radiance + st.beta.times(e).scale(jnp.where(st.alive, 1.0, 0.0))
        return x, ng, mat, rad

    def frame(self, h: Hit, ng: V3, d: V3):
        """``(shading normal, geometric normal)``, both faced against ``d`` (two-sided)."""
        return facing(shading_normal(self.sp, self.world, h, ng), d), facing(ng, d)

    def vertex(self, st: Path, h: Hit, random, k, *, defer: bool = False):
        """Segment ``k`` (intersected: ``h``) arrives; add its emission, light the vertex and
        sample the next segment.

        Returns ``(next state, pending direct light, Russian-roulette number)``; the next
        state's radiance includes this segment's emission but not the pending light. With
        ``defer`` (and a light to sample), a fourth: the pending light's :class:`ShadowRay`,
        not yet traced (see :func:`next_event`)."""
        sp = self.sp
        p, ng, mat, rad = self.arrive(st, h)
        d = st.direction
        alive = st.alive & (h.obj >= 0)
        n, ngf = self.frame(h, ng, d)
        p, ng, n, ngf = self.share(p, ng, n, ngf)
        u_scatter = random(2 * k - 1)  # (direction 2D, lobe choice, Fresnel choice)
        u_light = random(2 * k)  # (point on the light 2D, light choice, Russian roulette)
        pending, shadow = (), None
        if sp.nee_lights:
            pending = next_event(sp, self.lights, self.world, self.accel, mat, u_light, p, n, ngf, -d, h.obj,
                                 st.beta, alive, share=self.share, defer=defer)
            if defer:
                pending, shadow = pending
        sc = B.scatter(sp.estimator, sp.terms, mat, u_scatter, p, n, ng, d, share=self.share)
        new = Path(sc.origin, sc.direction, st.beta.times(sc.weight), rad, alive & sc.ok,
                   sc.pdf, sc.delta, p, h.obj)
        if defer and shadow is not None:
            return new, pending, u_light[3], shadow
        return new, pending, u_light[3]

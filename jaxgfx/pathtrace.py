"""Path tracing: a Monte Carlo estimator of the rendering equation (Kajiya 1986; exam answers 2).

    L(P, wo) = Le(P, wo) + integral over the sphere of  L_in(P, wi) f_s(P, wi, wo) (wi . n) dwi
               [A]                                      [B]          [C]             [D]

Per pixel and sample, one path is followed *depth first*: at each hit the emitted radiance (A)
is added, and the integral is estimated with one direction ``wi`` drawn from a density ``pdf``:
``L_in f cos / pdf``, where ``L_in`` (B) is itself estimated by continuing the path. So a path's
value is a sum over its vertices of ``Le`` times the *throughput*, the product of ``f cos / pdf``
(C and D over the sampling density) along the way.

Physical reading of the scene keys (SCENES.md): ``diffuse`` is a Lambertian albedo (BRDF
``Cd / pi``), ``specular`` and ``shininess`` a normalised Phong lobe ``Cs (f+2)/(2 pi)
max(0, wr . wi)^f``, ``mirror`` a perfect mirror, ``transmission`` a smooth dielectric with
index ``ior`` (exact Fresnel), ``emission`` emitted radiance (an object with emission is an area
light), point lights have radiant intensity ``color`` (W/sr, always inverse-square here),
directional lights irradiance ``color``, the environment a constant radiance; ``ambient`` is
ignored. Surfaces are two-sided, emission too.

Estimators (``render.estimator``), all unbiased:

* ``"uniform"``, ``"cosine"``: directions from the uniform / cosine-weighted hemisphere; area
  lights count only when a path happens to hit them.
* ``"brdf"``: directions from the BRDF's own lobes (cosine for the diffuse part, the Phong lobe
  for the specular part), chosen in proportion to their albedos.
* ``"nee"``: next-event estimation: at every vertex one light is sampled directly (a shadow ray);
  hits on those lights by BRDF-sampled rays are then not counted again.
* ``"mis"`` (default): both, weighted by the power heuristic (Veach and Guibas 1995).

Point and directional lights are delta lights that no ray can hit; every estimator samples them
with next-event estimation. Spheres are sampled by the cone of directions they subtend (by area
from inside), bounded planes by area (Shirley et al. 1996). Meshes and infinite planes with
emission are found by BRDF sampling only.

``max_depth`` counts path segments as Mitsuba 3 does: 1 = emitters seen directly, 2 = direct
lighting, ...; bounded paths run in a fixed-length ``lax.scan`` (reverse-differentiable with a
fixed key), ``-1`` runs a ``lax.while_loop`` until Russian roulette (Arvo and Kirk 1990) ends
every path. The survival probability is ``min(1, max throughput)``: with it the re-weighted
throughput never exceeds 1, so even a closed room of albedo 0.99 keeps a finite variance
(a survival cap below the albedo, such as pbrt's 0.95, gives such a room infinite variance).

Samples are grouped into *wavefronts* of ``chunk`` samples of every pixel; a wavefront is one
vectorised call of the per-ray kernel (``vmap``), and chunks are summed in sample order by a
``lax.scan``. Each sample draws its random numbers from ``fold_in(key, sample_index)``, so
:func:`render_progressive` (batches of chunks) gives the same image as :func:`render_pathtrace`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int, PRNGKeyArray

from . import sampling as S
from ._safe import safe_normalize, safe_pow
from .accel import bvh_closest, moller_trumbore
from .camera import film_points
from .intersect import ray_epsilon
from .scene._types import (
    ESTIMATORS,
    AmbientLight,
    DirectionalLight,
    Plane,
    PointLight,
    Scene,
    Sphere,
)
from .world import World, flatten

__all__ = [
    "render_pathtrace",
    "render_progressive",
    "render_pathtrace_sharded",
    "radiance_samples",
    "plan",
    "Plan",
    "MAX_UNBOUNDED_DEPTH",
    "RR_START",
    "RAYS_PER_WAVEFRONT",
]

MAX_UNBOUNDED_DEPTH = 1 << 16  # a safety net for max_depth = -1; P(reaching it) is negligible
RR_START = 3  # Russian roulette from the 3rd bounce on (max_depth = -1 only)
RAYS_PER_WAVEFRONT = 1 << 15  # samples x pixels traced together; sets the chunk size


# ----------------------------------------------------------------------------------------------
# The static plan: what the compiled program looks like for a scene.


@dataclass(frozen=True)
class Plan:
    """Compile-time facts about a render, derived from the scene's static fields only."""

    height: int
    width: int
    spp: int
    chunk: int  # samples per wavefront; divides spp
    max_depth: int  # -1: unbounded
    estimator: str
    sampler: str
    # Lights for next-event estimation: ("point", i) / ("directional", i) index scene.lights;
    # ("sphere", k) / ("plane", k) index the world's sphere / plane arrays.
    nee_lights: tuple
    # world sphere/plane index -> slot in nee_lights, for the MIS weight of a BRDF-sampled hit.
    sphere_slot: tuple
    plane_slot: tuple
    terms: frozenset

    @property
    def n_chunks(self) -> int:
        return self.spp // self.chunk


def _largest_divisor_at_most(n: int, limit: int) -> int:
    best = 1
    for c in range(1, min(n, max(limit, 1)) + 1):
        if n % c == 0:
            best = c
    return best


def plan(scene: Scene, *, chunk: int | None = None) -> Plan:
    """The static plan of ``scene`` (raises ``ValueError`` for settings it cannot render)."""
    r = scene.render
    if r.estimator not in ESTIMATORS:
        raise ValueError(f"render.estimator: expected one of {ESTIMATORS}, got {r.estimator!r}")
    if r.sampler not in S.SAMPLERS:
        raise ValueError(f"render.sampler: expected one of {S.SAMPLERS}, got {r.sampler!r}")
    if r.spp < 1:
        raise ValueError(f"render.spp: expected >= 1, got {r.spp}")
    if r.max_depth == 0 or r.max_depth < -1:
        raise ValueError(f"render.max_depth: expected >= 1, or -1 for no limit; got {r.max_depth}")
    pixels = r.height * r.width
    if chunk is None:
        chunk = _largest_divisor_at_most(r.spp, RAYS_PER_WAVEFRONT // pixels)
    elif chunk < 1 or r.spp % chunk:
        raise ValueError(f"chunk: expected a divisor of render.spp = {r.spp}, got {chunk}")
    spheres = [o for o in scene.objects if isinstance(o, Sphere)]
    planes = [o for o in scene.objects if isinstance(o, Plane)]
    lights: list = []
    for i, lt in enumerate(scene.lights):
        if isinstance(lt, PointLight):
            lights.append(("point", i))
        elif isinstance(lt, DirectionalLight):
            lights.append(("directional", i))
        elif not isinstance(lt, AmbientLight):  # pragma: no cover - loader only makes these
            raise ValueError(f"lights[{i}]: pathtrace cannot sample a {type(lt).__name__}")
    sphere_slot = [-1] * len(spheres)
    plane_slot = [-1] * len(planes)
    if r.estimator in ("nee", "mis"):
        for k, o in enumerate(spheres):
            if "emission" in scene.materials[o.material].terms:
                sphere_slot[k] = len(lights)
                lights.append(("sphere", k))
        for k, o in enumerate(planes):
            if o.bounded and "emission" in scene.materials[o.material].terms:
                plane_slot[k] = len(lights)
                lights.append(("plane", k))
    from .world import scene_terms

    return Plan(
        height=r.height, width=r.width, spp=r.spp, chunk=chunk, max_depth=r.max_depth,
        estimator=r.estimator, sampler=r.sampler, nee_lights=tuple(lights),
        sphere_slot=tuple(sphere_slot), plane_slot=tuple(plane_slot), terms=scene_terms(scene),
    )


# ----------------------------------------------------------------------------------------------
# Intersection for one ray, with the primitive's identity (needed for MIS weights).


class _Hit(eqx.Module):
    t: Float[Array, ""]
    normal: Float[Array, "3"]  # geometric unit normal, not faced
    material: Int[Array, ""]
    kind: Int[Array, ""]  # 0 miss, 1 sphere, 2 plane, 3 triangle
    index: Int[Array, ""]  # index within its kind
    hit: Bool[Array, ""]


def _dot(a, b):
    return jnp.sum(a * b, axis=-1)


def _sphere_roots(center, radius, o, d):
    """Both ray parameters of the sphere(s), inf where missed (Ray Tracing Gems ch. 7 form)."""
    oc = o - center
    b = _dot(oc, d)
    c = _dot(oc, oc) - radius * radius
    h = oc - b[..., None] * d
    disc = radius * radius - _dot(h, h)
    ok = disc >= 0
    sq = jnp.sqrt(jnp.where(ok, disc, 0.0))
    q = -b - jnp.where(b >= 0, sq, -sq)  # stable root (no cancellation)
    q_safe = jnp.where(q == 0, 1.0, q)
    t1 = jnp.where(q == 0, 0.0, c / q_safe)
    lo, hi = jnp.minimum(t1, q), jnp.maximum(t1, q)
    inf = jnp.asarray(jnp.inf, o.dtype)
    return jnp.where(ok, lo, inf), jnp.where(ok, hi, inf)


def _intersect(world: World, accel, o, d, t_min, t_max) -> _Hit:
    """Closest hit of one ray with t in (t_min, t_max); ``d`` is a unit vector."""
    dtype = o.dtype
    inf = jnp.asarray(jnp.inf, dtype)
    best_t, best_n = inf, jnp.zeros(3, dtype)
    best_m, best_kind, best_idx = jnp.int32(0), jnp.int32(0), jnp.int32(0)

    if world.sphere_radius.shape[0]:
        lo, hi = _sphere_roots(world.sphere_center, world.sphere_radius, o, d)
        lo = jnp.where(lo > t_min, lo, inf)
        hi = jnp.where(hi > t_min, hi, inf)
        ts = jnp.minimum(lo, hi)
        k = jnp.argmin(ts)
        t = ts[k]
        take = t < jnp.minimum(best_t, t_max)
        t_safe = jnp.where(take, t, 0.0)  # double where: no inf * 0 in the gradient
        n = (o + t_safe * d - world.sphere_center[k]) / world.sphere_radius[k]
        best_t = jnp.where(take, t, best_t)
        best_n = jnp.where(take, n, best_n)
        best_m = jnp.where(take, world.sphere_material[k].astype(jnp.int32), best_m)
        best_kind = jnp.where(take, jnp.int32(1), best_kind)
        best_idx = jnp.where(take, k.astype(jnp.int32), best_idx)

    if world.plane_point.shape[0]:
        denom = _dot(world.plane_normal, d)
        ok = jnp.abs(denom) > 1e-12
        ts = _dot(world.plane_point - o, world.plane_normal) / jnp.where(ok, denom, 1.0)
        rel = o + ts[:, None] * d - world.plane_point
        bitangent = jnp.cross(world.plane_normal, world.plane_tangent)
        u = _dot(rel, world.plane_tangent)
        v = _dot(rel, bitangent)
        inside = ~world.plane_bounded | ((jnp.abs(u) <= world.plane_size) & (jnp.abs(v) <= world.plane_size))
        ts = jnp.where(ok & inside & (ts > t_min), ts, inf)
        k = jnp.argmin(ts)
        t = ts[k]
        take = t < jnp.minimum(best_t, t_max)
        best_t = jnp.where(take, t, best_t)
        best_n = jnp.where(take, world.plane_normal[k], best_n)
        best_m = jnp.where(take, world.plane_material[k], best_m)
        best_kind = jnp.where(take, jnp.int32(2), best_kind)
        best_idx = jnp.where(take, k.astype(jnp.int32), best_idx)

    if world.triangles.shape[0]:
        if accel is not None:
            k, _ = bvh_closest(accel, o, d, t_min, jnp.minimum(best_t, t_max))
            found = k >= 0
            k = jnp.maximum(k, 0)
            tri = world.triangles[k]
            e1, e2 = tri[1] - tri[0], tri[2] - tri[0]
            ng = jnp.cross(e1, e2)
            den = _dot(ng, d)
            okd = jnp.abs(den) > 0
            t = jnp.where(found & okd, _dot(tri[0] - o, ng) / jnp.where(okd, den, 1.0), inf)
        else:
            eps = 1e-12 if dtype == jnp.float64 else 1e-9
            ts, _, _ = moller_trumbore(o, d, world.triangles, eps)
            ts = jnp.where(ts > t_min, ts, inf)
            k = jnp.argmin(ts)
            t = ts[k]
            tri = world.triangles[k]
            ng = jnp.cross(tri[1] - tri[0], tri[2] - tri[0])
        take = t < jnp.minimum(best_t, t_max)
        best_t = jnp.where(take, t, best_t)
        best_n = jnp.where(take, safe_normalize(ng), best_n)
        best_m = jnp.where(take, world.triangle_material[k], best_m)
        best_kind = jnp.where(take, jnp.int32(3), best_kind)
        best_idx = jnp.where(take, k.astype(jnp.int32), best_idx)

    hit = best_t < t_max
    return _Hit(best_t, best_n, best_m, best_kind, best_idx, hit)


def _occluded(world, accel, o, d, dist) -> Bool[Array, ""]:
    """Whether anything lies between ``o`` and ``o + dist d`` (the end point excluded)."""
    eps = ray_epsilon(o.dtype)
    return _intersect(world, accel, o, d, eps, dist * (1 - 10 * eps)).hit


def _offset(p, n):
    """Move a secondary ray's origin off the surface along ``n`` (scaled to the coordinates'
    magnitude, as in :mod:`jaxgfx.raytrace`)."""
    scale = jnp.maximum(1.0, jnp.max(jnp.abs(p)))
    return p + n * (ray_epsilon(p.dtype) * scale)


# ----------------------------------------------------------------------------------------------
# The BSDF: diffuse + normalised Phong (the non-delta part), mirror and dielectric (delta lobes).


def _lobe_weights(mat, terms):
    """Albedo-like weights (mean over RGB) of the lobes present, used to choose one."""
    zero = jnp.zeros((), mat.diffuse.dtype)
    w_d = jnp.mean(mat.diffuse) if "diffuse" in terms else zero
    w_s = jnp.mean(mat.specular) if "specular" in terms else zero
    w_m = jnp.mean(mat.mirror) if "mirror" in terms else zero
    w_t = jnp.mean(mat.transmission) if "transmission" in terms else zero
    return w_d, w_s, w_m, w_t


def _eval_smooth(mat, terms, n, wo, wi) -> Float[Array, "3"]:
    """``f_s(wi, wo)`` of the non-delta lobes (reflection only: 0 below the surface)."""
    cos_i = _dot(n, wi)
    out = jnp.zeros(3, n.dtype)
    if "diffuse" in terms:
        out = out + mat.diffuse / np.pi
    if "specular" in terms:
        wr = 2.0 * _dot(n, wo) * n - wo
        f = mat.shininess
        out = out + mat.specular * ((f + 2.0) / (2 * np.pi) * safe_pow(_dot(wr, wi), f))
    return jnp.where(cos_i > 0, out, 0.0)


def _pdf_smooth(estimator, mat, terms, n, wo, wi) -> Float[Array, ""]:
    """Density (solid angle) of the non-delta sampling strategy, given that it was chosen."""
    cos_i = _dot(n, wi)
    if estimator == "uniform":
        return S.uniform_hemisphere_pdf(cos_i)
    if estimator == "cosine" or "specular" not in terms:
        return S.cosine_hemisphere_pdf(cos_i)
    w_d, w_s, _, _ = _lobe_weights(mat, terms)
    wr = 2.0 * _dot(n, wo) * n - wo
    p_spec = S.phong_lobe_pdf(_dot(wr, wi), mat.shininess)
    p = (w_d * S.cosine_hemisphere_pdf(cos_i) + w_s * p_spec) / jnp.where(w_d + w_s > 0, w_d + w_s, 1.0)
    return jnp.where(cos_i > 0, p, 0.0)


def _fresnel_dielectric(cos_i, eta):
    """Unpolarised Fresnel reflectance of a smooth dielectric; ``eta = n_from / n_to``,
    ``cos_i`` the (positive) cosine on the incident side. 1 on total internal reflection."""
    sin2_t = eta * eta * jnp.maximum(0.0, 1.0 - cos_i * cos_i)
    tir = sin2_t >= 1.0
    cos_t = jnp.sqrt(jnp.maximum(0.0, 1.0 - jnp.where(tir, 0.0, sin2_t)))
    rs_den = eta * cos_i + cos_t
    rp_den = cos_i + eta * cos_t
    rs = (eta * cos_i - cos_t) / jnp.where(rs_den > 0, rs_den, 1.0)
    rp = (cos_i - eta * cos_t) / jnp.where(rp_den > 0, rp_den, 1.0)
    return jnp.where(tir, 1.0, 0.5 * (rs * rs + rp * rp)), cos_t


class _Scatter(eqx.Module):
    origin: Float[Array, "3"]
    direction: Float[Array, "3"]
    weight: Float[Array, "3"]  # f cos / pdf (or the delta lobe's weight / its probability)
    pdf: Float[Array, ""]  # solid-angle density of the strategy for MIS (0 for delta lobes)
    delta: Bool[Array, ""]
    ok: Bool[Array, ""]


def _scatter(estimator, terms, mat, u, p, n, ng, d) -> _Scatter:
    """Sample the next direction at ``p`` (faced normal ``n``, geometric ``ng``, incoming ``d``)."""
    dtype = p.dtype
    wo = -d
    w_d, w_s, w_m, w_t = _lobe_weights(mat, terms)
    total = w_d + w_s + w_m + w_t
    ok = total > 0
    inv_total = 1.0 / jnp.where(ok, total, 1.0)
    p_smooth = (w_d + w_s) * inv_total
    p_mirror = w_m * inv_total
    u_lobe = u[2]
    p_off = _offset(p, n)

    smooth = ("diffuse" in terms) or ("specular" in terms)
    # Non-delta lobes.
    if smooth:
        if estimator == "uniform":
            wi = S.to_world(S.square_to_uniform_hemisphere(u[:2]), n)
        elif estimator == "cosine" or "specular" not in terms:
            wi = S.to_world(S.square_to_cosine_hemisphere(u[:2]), n)
        else:
            # Choose diffuse or Phong by their weights, reusing the lobe number rescaled.
            u_sub = u_lobe / jnp.where(p_smooth > 0, p_smooth, 1.0)
            pick_diffuse = u_sub * (w_d + w_s) < w_d
            wi_d = S.to_world(S.square_to_cosine_hemisphere(u[:2]), n)
            wr = 2.0 * _dot(n, wo) * n - wo
            wi_s = S.to_world(S.square_to_phong_lobe(u[:2], mat.shininess), wr)
            wi = jnp.where(pick_diffuse, wi_d, wi_s)
        cos_i = _dot(n, wi)
        pdf = p_smooth * _pdf_smooth(estimator, mat, terms, n, wo, wi)
        f = _eval_smooth(mat, terms, n, wo, wi)
        good = (cos_i > 0) & (pdf > 0)
        weight_s = jnp.where(good, f * cos_i / jnp.where(good, pdf, 1.0), 0.0)
        out = _Scatter(p_off, wi, weight_s, jnp.where(good, pdf, 0.0), jnp.asarray(False), ok & good)
        if not (("mirror" in terms) or ("transmission" in terms)):
            return out
    else:
        zero3 = jnp.zeros(3, dtype)
        out = _Scatter(p_off, n, zero3, jnp.zeros((), dtype), jnp.asarray(False), jnp.asarray(False))

    choose_smooth = u_lobe < p_smooth
    if "mirror" in terms:
        take = ~choose_smooth & (u_lobe < p_smooth + p_mirror)
        wm = mat.mirror / jnp.where(p_mirror > 0, p_mirror, 1.0)
        mirror = _Scatter(p_off, 2.0 * _dot(n, wo) * n - wo, wm, jnp.zeros((), dtype), jnp.asarray(True), ok)
        out = jax.tree.map(lambda a, b: jnp.where(take, a, b), mirror, out)
    if "transmission" in terms:
        take = u_lobe >= p_smooth + p_mirror
        p_trans = w_t * inv_total
        entering = _dot(ng, d) < 0
        eta = jnp.where(entering, 1.0 / mat.ior, mat.ior)  # n_from / n_to along the camera path
        cos_i = jnp.abs(_dot(n, wo))
        fr, cos_t = _fresnel_dielectric(cos_i, eta)
        reflect = u[3] < fr
        wr = 2.0 * _dot(n, wo) * n - wo
        wt = safe_normalize(eta * d + (eta * cos_i - cos_t) * n)  # Snell, n faces wo
        # Radiance is compressed by (n_to/n_from)^2 entering a denser medium (pbrt 8.2).
        scale = jnp.where(reflect, 1.0, eta * eta)
        wtw = mat.transmission * scale / jnp.where(p_trans > 0, p_trans, 1.0)
        origin = jnp.where(reflect, p_off, _offset(p, -n))
        trans = _Scatter(origin, jnp.where(reflect, wr, wt), wtw, jnp.zeros((), dtype), jnp.asarray(True), ok)
        out = jax.tree.map(lambda a, b: jnp.where(take, a, b), trans, out)
    return out


# ----------------------------------------------------------------------------------------------
# Lights


def _sphere_cone(c, r, p, on_sphere):
    """``(inside, 1 - cos_max, dist to centre^2)`` of the cone that sphere (c, r) subtends at
    p. A point on the sphere itself counts as inside (its own sphere fills a hemisphere, and
    the near intersection would be the point itself), whatever the rounding of |p - c|."""
    oc = c - p
    dc2 = _dot(oc, oc)
    inside = on_sphere | (dc2 <= r * r)
    sin2 = jnp.where(inside, 0.0, r * r / jnp.where(inside, 1.0, dc2))
    cos_max = jnp.sqrt(jnp.maximum(0.0, 1.0 - sin2))
    return inside, sin2 / (1.0 + cos_max), dc2


def _light_pdf_at_hit(plan_: Plan, world: World, prev_p, prev_kind, prev_index, d, h: _Hit, x):
    """Solid-angle density with which next-event estimation at the previous vertex ``prev_p``
    (on primitive ``prev_kind``/``prev_index``) would have chosen the direction ``d`` that
    reached the emitter hit ``h`` at point ``x``; 0 if that emitter is not sampled. It repeats the sampling
    code's geometry exactly (same point, same inside/outside rule), as MIS requires."""
    k_lights = len(plan_.nee_lights)
    pdf = jnp.zeros((), prev_p.dtype)
    if k_lights == 0:
        return pdf
    for k, slot in enumerate(plan_.sphere_slot):
        if slot < 0:
            continue
        c, r = world.sphere_center[k], world.sphere_radius[k]
        on = (prev_kind == 1) & (prev_index == k)
        inside, omc, _ = _sphere_cone(c, r, prev_p, on)
        pc = S.cone_pdf(jnp.where(inside, 1.0, omc))
        dist2 = _dot(x - prev_p, x - prev_p)
        cos_l = jnp.abs(_dot(h.normal, d))
        pa = dist2 / (4 * np.pi * r * r * jnp.where(cos_l > 0, cos_l, 1.0))
        mine = (h.kind == 1) & (h.index == k)
        pdf = jnp.where(mine, jnp.where(inside, pa, pc), pdf)
    for k, slot in enumerate(plan_.plane_slot):
        if slot < 0:
            continue
        s = world.plane_size[k]
        dist2 = _dot(x - prev_p, x - prev_p)
        cos_l = jnp.abs(_dot(world.plane_normal[k], d))
        pa = dist2 / (4 * s * s * jnp.where(cos_l > 0, cos_l, 1.0))
        mine = (h.kind == 2) & (h.index == k)
        pdf = jnp.where(mine, pa, pdf)
    return pdf / k_lights


def _sample_light(plan_: Plan, scene: Scene, world: World, u, p, kind_here, index_here):
    """One light chosen uniformly, and a point or direction on it, seen from the vertex ``p``
    (which lies on primitive ``kind_here``/``index_here``).

    Returns ``(wi, dist, radiance_over_pdf (3,), pdf (solid angle, incl. the choice), delta)``.
    """
    dtype = p.dtype
    lights = plan_.nee_lights
    k_lights = len(lights)
    choice = jnp.minimum((u[2] * k_lights).astype(jnp.int32), k_lights - 1)
    cands = []
    for kind, i in lights:
        if kind == "point":
            lt = scene.lights[i]
            to = lt.position - p
            d2 = _dot(to, to)
            dist = jnp.sqrt(d2)
            wi = to / jnp.where(dist > 0, dist, 1.0)
            val = lt.color / jnp.where(d2 > 0, d2, 1.0)
            cands.append((wi, dist, val, jnp.zeros((), dtype), True))
        elif kind == "directional":
            lt = scene.lights[i]
            cands.append((-lt.direction, jnp.asarray(jnp.inf, dtype), lt.color, jnp.zeros((), dtype), True))
        elif kind == "sphere":
            c, r = world.sphere_center[i], world.sphere_radius[i]
            le = world.materials.emission[world.sphere_material[i]]
            inside, omc, dc2 = _sphere_cone(c, r, p, (kind_here == 1) & (index_here == i))
            # Outside: uniform in the subtended cone. Inside: uniform on the surface by area.
            axis = (c - p) / jnp.sqrt(jnp.where(inside, 1.0, dc2))
            wi_c = S.to_world(S.square_to_cone(u[:2], jnp.where(inside, 1.0, omc)), axis)
            oc = c - p
            b = _dot(oc, wi_c)
            hvec = oc - b * wi_c
            disc = jnp.maximum(r * r - _dot(hvec, hvec), 0.0)
            dist_c = b - jnp.sqrt(disc)
            pdf_c = S.cone_pdf(jnp.where(inside, 1.0, omc))
            q = c + r * S.square_to_uniform_sphere(u[:2])
            to = q - p
            dist_a = jnp.sqrt(_dot(to, to))
            wi_a = to / jnp.where(dist_a > 0, dist_a, 1.0)
            cos_l = jnp.abs(_dot((q - c) / r, wi_a))
            pdf_a = dist_a * dist_a / (4 * np.pi * r * r * jnp.where(cos_l > 0, cos_l, 1.0))
            pdf_a = jnp.where(cos_l > 0, pdf_a, 0.0)
            wi = jnp.where(inside, wi_a, wi_c)
            dist = jnp.where(inside, dist_a, dist_c)
            pdf = jnp.where(inside, pdf_a, pdf_c)
            val = jnp.where(pdf > 0, le / jnp.where(pdf > 0, pdf, 1.0), 0.0)
            cands.append((wi, dist, val, pdf, False))
        else:  # bounded plane, by area
            pt, nrm, tan, s = (world.plane_point[i], world.plane_normal[i], world.plane_tangent[i],
                               world.plane_size[i])
            le = world.materials.emission[world.plane_material[i]]
            bit = jnp.cross(nrm, tan)
            q = pt + (2 * u[0] - 1) * s * tan + (2 * u[1] - 1) * s * bit
            to = q - p
            dist = jnp.sqrt(_dot(to, to))
            wi = to / jnp.where(dist > 0, dist, 1.0)
            cos_l = jnp.abs(_dot(nrm, wi))
            good = cos_l > 0
            pdf = jnp.where(good, dist * dist / (4 * s * s * jnp.where(good, cos_l, 1.0)), 0.0)
            val = jnp.where(pdf > 0, le / jnp.where(pdf > 0, pdf, 1.0), 0.0)
            cands.append((wi, dist, val, pdf, False))
    if k_lights == 1:
        wi, dist, val, pdf, delta = cands[0]
        delta = jnp.asarray(delta)
    else:
        pick = lambda xs: jnp.stack([jnp.asarray(x) for x in xs])[choice]  # noqa: E731
        wi = pick([c[0] for c in cands])
        dist = pick([c[1] for c in cands])
        val = pick([c[2] for c in cands])
        pdf = pick([c[3] for c in cands])
        delta = pick([c[4] for c in cands])
    return wi, dist, val * k_lights, pdf / k_lights, delta


def _power_heuristic(a, b):
    a2, b2 = a * a, b * b
    s = a2 + b2
    return jnp.where(s > 0, a2 / jnp.where(s > 0, s, 1.0), 0.0)


def _next_event(plan_, scene, world, accel, mat, u, p, n, wo, kind_here, index_here) -> Float[Array, "3"]:
    """Direct light at vertex ``p`` from one sampled light: ``f cos Le / pdf`` times visibility
    (and the MIS weight of the light strategy). The geometry is that of ``p`` itself; only the
    shadow ray starts from a point moved off the surface."""
    terms = plan_.terms
    wi, dist, val, pdf_l, delta = _sample_light(plan_, scene, world, u, p, kind_here, index_here)
    cos_i = _dot(n, wi)
    f = _eval_smooth(mat, terms, n, wo, wi)
    if plan_.estimator == "mis":
        w_d, w_s, w_m, w_t = _lobe_weights(mat, terms)
        total = w_d + w_s + w_m + w_t
        p_smooth = (w_d + w_s) / jnp.where(total > 0, total, 1.0)
        pdf_b = p_smooth * _pdf_smooth(plan_.estimator, mat, terms, n, wo, wi)
        w = jnp.where(delta, 1.0, _power_heuristic(pdf_l, pdf_b))
    else:
        w = 1.0
    lit = (cos_i > 0) & jnp.any(f > 0) & jnp.any(val > 0)
    blocked = _occluded(world, scene.accel, _offset(p, n), wi, dist)
    contrib = f * jnp.maximum(cos_i, 0.0) * val * w
    return jnp.where(lit & ~blocked, contrib, 0.0)


# ----------------------------------------------------------------------------------------------
# One path


def _emitted_weight(plan_: Plan, world, prev, d, h: _Hit, x, prev_pdf, prev_delta) -> Float[Array, ""]:
    """The weight of the emission found by a BRDF-sampled ray (1 after the camera or a delta
    lobe, or for emitters that next-event estimation does not sample)."""
    dtype = d.dtype
    if plan_.estimator not in ("nee", "mis") or len(plan_.nee_lights) == 0:
        return jnp.ones((), dtype)
    pdf_l = _light_pdf_at_hit(plan_, world, *prev, d, h, x)
    sampled = pdf_l > 0
    if plan_.estimator == "nee":
        w = jnp.where(sampled, 0.0, 1.0)
    else:
        w = jnp.where(sampled, _power_heuristic(prev_pdf, pdf_l), 1.0)
    return jnp.where(prev_delta, 1.0, w).astype(dtype)


class _PathState(eqx.Module):
    origin: Float[Array, "3"]
    direction: Float[Array, "3"]
    beta: Float[Array, "3"]  # throughput: product of f cos / pdf so far
    radiance: Float[Array, "3"]  # estimate accumulated so far
    alive: Bool[Array, ""]
    prev_pdf: Float[Array, ""]  # density of the direction just sampled (MIS)
    prev_delta: Bool[Array, ""]  # the camera, or a delta lobe: emission found counts fully
    prev_point: Float[Array, "3"]  # the vertex the direction was sampled at (not offset)
    prev_kind: Int[Array, ""]
    prev_index: Int[Array, ""]


def trace_path(
    plan_: Plan, scene: Scene, world: World, o: Float[Array, "3"], d: Float[Array, "3"],
    random: Callable[[Array], Float[Array, "4"]],
) -> Float[Array, "3"]:
    """Radiance carried by one camera ray (unbatched; ``vmap`` over rays).

    ``random(pad)`` returns the four uniform numbers of pad ``pad`` of this sample (the
    path's vertex ``k`` uses pads ``2k - 1`` (scattering) and ``2k`` (light sample)).
    """
    dtype = o.dtype
    terms = plan_.terms
    env = scene.environment.radiance
    accel = scene.accel
    has_emission = "emission" in terms
    do_nee = len(plan_.nee_lights) > 0

    def arrive(st: _PathState):
        """Trace the current segment; add what it sees (the environment or an emitter)."""
        h = _intersect(world, accel, st.origin, st.direction, 0.0, jnp.inf)
        x = st.origin + jnp.where(h.hit, h.t, 0.0) * st.direction  # double where: t = inf on a miss
        e = jnp.where(h.hit, 0.0, env)
        if has_emission:
            le = world.materials.emission[h.material]
            prev = (st.prev_point, st.prev_kind, st.prev_index)
            w = _emitted_weight(plan_, world, prev, st.direction, h, x, st.prev_pdf, st.prev_delta)
            e = e + jnp.where(h.hit, le * w, 0.0)
        rad = st.radiance + jnp.where(st.alive, st.beta * e, 0.0)
        return h, x, rad

    def vertex(st: _PathState, k):
        """Segment k arrives; add its emission, then light the vertex and scatter."""
        h, p, rad = arrive(st)
        d = st.direction
        alive = st.alive & h.hit
        n = jnp.where(_dot(h.normal, d) > 0, -h.normal, h.normal)  # two-sided: face the viewer
        mat = world.materials.at(h.material)
        u_scatter = random(2 * k - 1)  # (direction 2D, lobe choice, Fresnel choice)
        u_light = random(2 * k)  # (point on the light 2D, light choice, Russian roulette)
        if do_nee:
            direct = _next_event(plan_, scene, world, accel, mat, u_light, p, n, -d, h.kind, h.index)
            rad = rad + jnp.where(alive, st.beta * direct, 0.0)
        sc = _scatter(plan_.estimator, terms, mat, u_scatter, p, n, h.normal, d)
        new = _PathState(sc.origin, sc.direction, st.beta * sc.weight, rad, alive & sc.ok, sc.pdf,
                         sc.delta, p, h.kind, h.index)
        return new, u_light[3]

    zero3 = jnp.zeros(3, dtype)
    st = _PathState(o, d, jnp.ones(3, dtype), zero3, jnp.asarray(True), jnp.zeros((), dtype),
                    jnp.asarray(True), o, jnp.int32(0), jnp.int32(0))

    if plan_.max_depth > 0:
        def step(st, k):
            new, _ = vertex(st, k)
            return new, None

        if plan_.max_depth > 1:
            st, _ = jax.lax.scan(step, st, jnp.arange(1, plan_.max_depth, dtype=jnp.int32))
        _, _, rad = arrive(st)  # the last segment: only what it sees
        return rad

    def cond(carry):
        st, k = carry
        return st.alive & (k < MAX_UNBOUNDED_DEPTH)

    def body(carry):
        st, k = carry
        new, u_rr = vertex(st, k)
        # Russian roulette: survive with q = min(1, max(beta)), then beta /= q (unbiased). Its
        # number must not be one that chose anything else at this vertex.
        q = jnp.minimum(1.0, jnp.max(new.beta))
        apply = (k >= RR_START) & (q > 0)
        beta = jnp.where(apply, new.beta / jnp.where(q > 0, q, 1.0), new.beta)
        alive = new.alive & ((k < RR_START) | (u_rr < q))
        new = eqx.tree_at(lambda s: (s.beta, s.alive), new, (beta, alive))
        return new, k + 1

    st, _ = jax.lax.while_loop(cond, body, (st, jnp.int32(1)))
    return st.radiance


# ----------------------------------------------------------------------------------------------
# Wavefronts of samples


def radiance_samples(
    scene: Scene, key: PRNGKeyArray, first_sample: Int[Array, ""] | int, count: int, *,
    plan_: Plan | None = None, world: World | None = None,
) -> Float[Array, "count H W 3"]:
    """Per-sample radiance images of samples ``first_sample .. first_sample + count - 1``.

    Sample ``s`` of pixel ``(i, j)`` depends only on ``key``, ``s`` and the pixel, never on
    how samples are grouped (the seed is ``fold_in(key, s)``).
    """
    plan_ = plan(scene) if plan_ is None else plan_
    world = flatten(scene) if world is None else world
    h_, w_ = plan_.height, plan_.width
    dtype = scene.dtype
    base = S.key_to_seed(key)
    samples = jnp.asarray(first_sample, jnp.uint32) + jnp.arange(count, dtype=jnp.uint32)
    seeds = S.sample_seeds(key, samples)
    pix = jnp.arange(h_ * w_, dtype=jnp.uint32)
    rows = (pix // w_).astype(dtype)
    cols = (pix % w_).astype(dtype)
    cam = scene.camera
    aspect = w_ / h_

    def one(seed, s, pixel, row, col):
        def random(pad):
            return S.sample_pad(plan_.sampler, seed=seed, base=base, pixel=pixel, sample_index=s,
                                spp=plan_.spp, pad=pad, dtype=dtype)

        u = random(0)
        ndc = jnp.stack([2 * (col + u[0]) / w_ - 1, 1 - 2 * (row + u[1]) / h_])
        film = film_points(cam, ndc, aspect)
        d = safe_normalize(film - cam.position)
        return trace_path(plan_, scene, world, cam.position, d, random)

    per_pixel = jax.vmap(one, in_axes=(None, None, 0, 0, 0))
    per_sample = jax.vmap(per_pixel, in_axes=(0, 0, None, None, None))
    out = per_sample(seeds, samples, pix, rows, cols)
    return out.reshape(count, h_, w_, 3)


def _chunk_sum(scene, world, plan_, key, chunk_index):
    x = radiance_samples(scene, key, chunk_index * plan_.chunk, plan_.chunk, plan_=plan_, world=world)
    return jnp.sum(x, axis=0)


def _accumulate(scene, key, acc, first_chunk, n_chunks, plan_):
    """``acc`` plus the sums of chunks ``first_chunk ..``, added one chunk at a time in order."""
    world = flatten(scene)

    def body(acc, c):
        return acc + _chunk_sum(scene, world, plan_, key, c), None

    chunks = jnp.asarray(first_chunk, jnp.int32) + jnp.arange(n_chunks, dtype=jnp.int32)
    acc, _ = jax.lax.scan(body, acc, chunks)
    return acc


def _default_key(scene: Scene, key):
    if key is None:
        return jax.random.key(scene.render.seed)
    if isinstance(key, int):
        return jax.random.key(key)
    return key


def _finish(scene, img):
    return img.astype(jnp.float32) if scene.dtype == jnp.float32 else img


def render_pathtrace(
    scene: Scene, key: PRNGKeyArray | None = None, *, chunk: int | None = None
) -> Float[Array, "H W 3"]:
    """Path-traced image (mean of ``render.spp`` samples per pixel, box filter).

    Pure and jittable (:func:`jaxgfx.render` jits it); reverse-differentiable in the scene's
    float leaves when ``max_depth >= 1`` (the key fixes the random numbers).

    Args:
      chunk: samples per wavefront (a divisor of spp); the default fills about
        :data:`RAYS_PER_WAVEFRONT` rays. Results agree for any chunk up to the float rounding
        of the sums; bit for bit for equal chunks.
    """
    plan_ = plan(scene, chunk=chunk)
    key = _default_key(scene, key)
    acc = jnp.zeros((plan_.height, plan_.width, 3), scene.dtype)
    acc = _accumulate(scene, key, acc, 0, plan_.n_chunks, plan_)
    return _finish(scene, acc / plan_.spp)


# ----------------------------------------------------------------------------------------------
# Any-time rendering


def _batch_chunks(plan_: Plan, batch_spp: int | None) -> int:
    """Chunks per batch: a divisor of the chunk count (so all batches share one program)."""
    n = plan_.n_chunks
    if batch_spp is None:
        # Aim for at least 8 batches (a running error estimate) of at most 64 samples.
        target = max(1, min(n // 8 if n >= 8 else 1, max(1, 64 // plan_.chunk)))
    else:
        if batch_spp < 1:
            raise ValueError(f"batch_spp: expected a positive sample count, got {batch_spp}")
        target = max(1, batch_spp // plan_.chunk)
    return _largest_divisor_at_most(n, target)


def render_progressive(
    scene: Scene, *, key: PRNGKeyArray | None = None, progress: bool = True,
    batch_spp: int | None = None, callback: Callable[[np.ndarray, dict], None] | None = None,
    chunk: int | None = None,
) -> tuple[Float[Array, "H W 3"], dict]:
    """Render ``render.spp`` samples in batches, showing the error as it falls; stop any time.

    Each batch is one call of a jitted function that adds the batch's samples to the running
    sum; the running mean is always a valid (unbiased) image. ``Ctrl-C`` (KeyboardInterrupt)
    stops after the last finished batch and returns that image. With the same key the full
    render equals :func:`render_pathtrace`.

    Args:
      key: PRNG key (``None``: ``render.seed``).
      progress: show a tqdm bar with the running relative standard error.
      batch_spp: samples per batch, rounded down to a multiple of the wavefront chunk that
        divides the chunk count (default: at least 8 batches of at most 64 samples).
      callback: called as ``callback(image, stats)`` after every batch (numpy image).
      chunk: samples per wavefront, as in :func:`render_pathtrace`.

    Returns:
      ``(image, stats)``; ``stats`` has ``compile_s``, ``render_s``, ``spp_done``,
      ``rel_stderr`` (RMS over pixels of the standard error of the pixel mean, estimated from
      the spread of the batch means, over the mean pixel value; NaN with one batch),
      ``interrupted``, ``batch_spp`` and ``samples_per_s`` (pixel samples per second).
    """
    plan_ = plan(scene, chunk=chunk)
    key = _default_key(scene, key)
    per_batch = _batch_chunks(plan_, batch_spp)
    n_batches = plan_.n_chunks // per_batch
    b_spp = per_batch * plan_.chunk
    dynamic, static = eqx.partition(scene, eqx.is_array)

    def batch(dynamic, key, acc, first_chunk):
        sc = eqx.combine(dynamic, static)
        new = _accumulate(sc, key, acc, first_chunk, per_batch, plan_)
        return new, new - acc

    acc = jnp.zeros((plan_.height, plan_.width, 3), scene.dtype)
    t0 = time.perf_counter()
    compiled = jax.jit(batch).lower(dynamic, key, acc, jnp.int32(0)).compile()
    compile_s = time.perf_counter() - t0

    sum_m = np.zeros((plan_.height, plan_.width, 3))
    sum_m2 = np.zeros_like(sum_m)
    done = 0
    interrupted = False
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=plan_.spp, unit="spp", desc="pathtrace")
    rel = float("nan")
    t1 = time.perf_counter()
    try:
        for b in range(n_batches):
            new_acc, batch_sum = compiled(dynamic, key, acc, jnp.int32(b * per_batch))
            m = np.asarray(batch_sum, np.float64) / b_spp  # waits for the batch
            acc = new_acc
            done += 1
            sum_m += m
            sum_m2 += m * m
            rel = _relative_stderr(sum_m, sum_m2, done)
            if bar is not None:
                bar.update(b_spp)
                bar.set_postfix(rel_err=f"{rel:.3g}")
            if callback is not None:
                callback(np.asarray(acc, np.float64) / (done * b_spp),
                         {"spp_done": done * b_spp, "rel_stderr": rel})
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if bar is not None:
            bar.close()
    render_s = time.perf_counter() - t1
    spp_done = done * b_spp
    img = acc / max(spp_done, 1)
    stats = {
        "compile_s": compile_s, "render_s": render_s, "spp_done": spp_done, "rel_stderr": rel,
        "interrupted": interrupted, "batch_spp": b_spp,
        "samples_per_s": spp_done * plan_.height * plan_.width / render_s if render_s > 0 else float("nan"),
    }
    return _finish(scene, img), stats


def _relative_stderr(sum_m, sum_m2, n):
    """RMS standard error of the pixel means (from ``n`` batch means) over the mean pixel."""
    if n < 2:
        return float("nan")
    mean = sum_m / n
    var = np.maximum(sum_m2 / n - mean * mean, 0.0) * n / (n - 1)  # of one batch mean
    stderr2 = var / n
    level = float(np.mean(mean))
    return float(np.sqrt(np.mean(stderr2)) / level) if level > 0 else float("nan")


# ----------------------------------------------------------------------------------------------
# Scale-out: samples sharded across devices


def render_pathtrace_sharded(
    scene: Scene, key: PRNGKeyArray | None = None, *, devices=None, chunk: int | None = None,
) -> Float[Array, "H W 3"]:
    """:func:`render_pathtrace` with the wavefront chunks spread over ``devices`` (default
    ``jax.devices()``) by ``jax.sharding``: a one-axis ``Mesh`` named ``"samples"`` shards the
    chunk axis; every device computes its chunks' sums, and the sums are then added in chunk
    order exactly as the single-device render adds them, so the image is the same.
    """
    from jax.sharding import Mesh, NamedSharding
    from jax.sharding import PartitionSpec as P

    plan_ = plan(scene, chunk=chunk)
    key = _default_key(scene, key)
    devices = list(jax.devices() if devices is None else devices)
    n_dev = len(devices)
    n = plan_.n_chunks
    padded = -(-n // n_dev) * n_dev  # extra chunks beyond n are computed and dropped
    mesh = Mesh(np.array(devices), ("samples",))
    dynamic, static = eqx.partition(scene, eqx.is_array)

    def local(dynamic, key, chunks):
        sc = eqx.combine(dynamic, static)
        world = flatten(sc)
        return jax.lax.map(lambda c: _chunk_sum(sc, world, plan_, key, c), chunks)

    # check_vma=False: the per-device loops start from replicated zeros and become per-device
    # values; that is intended here (each device owns its chunks).
    sharded = jax.shard_map(local, mesh=mesh, in_specs=(P(), P(), P("samples")), out_specs=P("samples"),
                            check_vma=False)

    @jax.jit
    def run(dynamic, key, chunks):
        sums = sharded(dynamic, key, chunks)[:n]

        def add(acc, x):
            return acc + x, None

        acc, _ = jax.lax.scan(add, jnp.zeros(sums.shape[1:], sums.dtype), sums)
        return acc

    chunks = jax.device_put(jnp.arange(padded, dtype=jnp.int32), NamedSharding(mesh, P("samples")))
    acc = run(dynamic, key, chunks)
    return _finish(scene, acc / plan_.spp)

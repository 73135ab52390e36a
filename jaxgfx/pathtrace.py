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
from inside or on them), bounded planes by area (Shirley et al. 1996). Meshes and infinite planes
with emission are found by BRDF sampling only.

``max_depth`` counts path segments as Mitsuba 3 does: 1 = emitters seen directly, 2 = direct
lighting, ...; ``-1`` = no limit: Russian roulette (Arvo and Kirk 1990) ends paths, with survival
probability ``min(1, max throughput)`` from the third bounce on. With that rule the re-weighted
throughput never exceeds 1, so even a closed room of albedo 0.99 keeps a finite variance (a cap
below the albedo, such as pbrt's 0.95, gives such a room infinite variance).

How the work is laid out (what made it fast on a CPU; see docs/pathtrace.md for the numbers):

* Per-ray kernels are written for one ray with vectors as *triples of scalars* (:class:`V3`),
  then ``vmap``-ed: every quantity becomes one flat array over rays (structure of arrays), which
  XLA fuses into long vector loops. The same code on ``(N, 3)`` arrays ran 15x slower.
* The scene's object list is static: intersection loops over the spheres and planes in Python
  (unrolled), and a hit's material is chosen by a chain of selects, not a gather.
* Random numbers come from a counter-based integer hash (:mod:`jaxgfx.sampling`), not threefry.
* :func:`render_progressive` keeps one *lane* per pixel busy: when a lane's path ends it starts
  its pixel's next sample in the same loop iteration (path regeneration), so no lane idles while
  others finish long paths; :func:`render_pathtrace` renders with it too. Its derivatives (and
  :func:`render_pathtrace_scan`) trace ``chunk`` samples of every pixel in a fixed-length
  ``lax.scan`` over bounces instead, which is differentiable in both modes with a fixed key
  (unbounded depth uses the lanes only: a ``while_loop`` has a jvp but no transpose, so it is
  forward-differentiable only).

Randomness and sums are defined per sample, so every layout gives the same image: sample ``s``
of pixel ``p`` draws its numbers from a hash of the key's data, ``s`` and ``p``; a pixel's
samples are summed in sample order, in groups of ``chunk`` (``acc = acc + (x_0 + ... +
x_{c-1})``).
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int, PRNGKeyArray

from . import sampling as S
from ._safe import safe_pow
from .accel import bvh_closest, moller_trumbore
from .intersect import ray_epsilon
from .scene._types import (
    ESTIMATORS,
    AmbientLight,
    DirectionalLight,
    Mesh,
    Plane,
    PointLight,
    Scene,
    Sphere,
)
from .world import World, flatten, scene_terms

__all__ = [
    "render_pathtrace",
    "render_progressive",
    "rel_stderr_text",
    "render_pathtrace_sharded",
    "render_pathtrace_scan",
    "radiance_samples",
    "plan",
    "Plan",
    "V3",
    "RR_START",
    "RAYS_PER_WAVEFRONT",
    "QUEUE_LANES",
    "MAX_UNBOUNDED_DEPTH",
]

RR_START = 3  # Russian roulette from the 3rd bounce on (max_depth = -1 only)
RAYS_PER_WAVEFRONT = 1 << 15  # samples x pixels per scan wavefront; sets the chunk size
QUEUE_LANES = 1 << 13  # lanes of the work queue (8192 ran 15 % faster than 32768 on 2 cores)
MAX_UNBOUNDED_DEPTH = 1 << 20  # safety net for max_depth = -1; P(reaching it) is negligible


# ----------------------------------------------------------------------------------------------
# Vectors as triples of scalars


class V3(NamedTuple):
    """A 3-vector (or RGB colour) of three same-shaped arrays. Per-ray code is written for
    scalars and runs on flat arrays over rays: ``vmap``-ed in the scan layout, called on
    arrays of lanes directly in the work queue."""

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

    def any_positive(self):
        return (self.x > 0) | (self.y > 0) | (self.z > 0)

    def stack(self):
        return jnp.stack([self.x, self.y, self.z], -1)


def _sel(c, a, b):
    """``where`` for scalars, V3s and tuples alike."""
    if isinstance(a, V3):
        return V3(jnp.where(c, a.x, b.x), jnp.where(c, a.y, b.y), jnp.where(c, a.z, b.z))
    return jnp.where(c, a, b)


def _zero3(dtype) -> V3:
    z = jnp.zeros((), dtype)
    return V3(z, z, z)


def _safe_unit(v: V3) -> V3:
    """``v / |v|``; 0 for v = 0, with a finite gradient (double where)."""
    sq = v.dot(v)
    ok = sq > 0
    inv = jnp.where(ok, jax.lax.rsqrt(jnp.where(ok, sq, 1.0)), 0.0)
    return v.scale(inv)


def _no_share(*xs):
    return xs


def _share(one, *xs):
    """The float values in ``xs``, divided by ``one``: a traced 1 that XLA cannot fold (see
    :func:`_opaque_one`), so exact (x / 1 = x). XLA duplicates chains of cheap operations into
    every fused loop that reads them, and on the CPU every SoA component (x, y, z, each colour
    channel) is its own loop: a scalar weight shared by three channels was computed three
    times. A division counts as expensive, so it is computed once, stored, and read by all.
    Both layouts use it at the values read by many loops: the work queue ran ~15 % faster, and
    a small fit's Jacobian program through the scan compiled in 5.0 s instead of 7.8 s (XLA had
    fused whole duplicated sub-programs into kernels of up to 3400 operations)."""
    def div(x):
        x = jnp.asarray(x)
        return x / one.astype(x.dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x
    return jax.tree.map(div, xs)


def _opaque_one(seed, dtype):
    """1.0, computed from a traced uint32 in a way XLA does not simplify (x == x + 1 is never
    true in modular arithmetic)."""
    return jnp.where(seed == seed + jnp.uint32(1), 2.0, 1.0).astype(dtype)


def _reflect(wo: V3, n: V3) -> V3:
    return n.scale(2.0 * n.dot(wo)) - wo


# ----------------------------------------------------------------------------------------------
# The static plan: what the compiled program looks like for a scene.


@dataclass(frozen=True)
class Plan:
    """Compile-time facts about a render, derived from the scene's static fields only.

    Objects get global ids: spheres first (in scene order), then planes, then meshes; that id
    is what a hit records. ``nee_lights`` lists what next-event estimation samples:
    ``("point", i)`` / ``("directional", i)`` index ``scene.lights``; ``("sphere", k)`` /
    ``("plane", k)`` index the world's sphere / plane arrays.
    """

    height: int
    width: int
    spp: int
    chunk: int  # samples per group of the canonical sum; divides spp
    max_depth: int  # -1: unbounded
    estimator: str
    sampler: str
    n_spheres: int
    n_planes: int
    plane_bounded: tuple
    mesh_ranges: tuple  # (first triangle, end) per mesh object
    object_material: tuple  # material table index per object id
    materials: tuple  # the material indices used (sorted)
    nee_lights: tuple
    terms: frozenset
    has_accel: bool

    @property
    def n_chunks(self) -> int:
        return self.spp // self.chunk

    @property
    def n_objects(self) -> int:
        return len(self.object_material)

    def emitter_object(self, kind: str, k: int) -> int:
        return k if kind == "sphere" else self.n_spheres + k


def _largest_divisor_at_most(n: int, limit: int) -> int:
    best = 1
    for c in range(1, min(n, max(limit, 1)) + 1):
        if n % c == 0:
            best = c
    return best


def plan(scene: Scene, *, chunk: int | None = None) -> Plan:
    """The static plan of ``scene`` (raises ``ValueError`` for settings it cannot render)."""
    r = scene.render
    if not isinstance(scene, Scene):
        raise TypeError(f"pathtrace: expected a Scene from jaxgfx.load_scene, got {type(scene).__name__}")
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
    elif not isinstance(chunk, int) or chunk < 1 or r.spp % chunk:
        raise ValueError(f"chunk: expected a divisor of render.spp = {r.spp}, got {chunk!r}")
    names = scene.material_names
    spheres = [o for o in scene.objects if isinstance(o, Sphere)]
    planes = [o for o in scene.objects if isinstance(o, Plane)]
    meshes = [o for o in scene.objects if isinstance(o, Mesh)]
    obj_mat = tuple(names.index(o.material) for o in (*spheres, *planes, *meshes))
    ranges, start = [], 0
    for m in meshes:
        ranges.append((start, start + int(m.faces.shape[0])))
        start += int(m.faces.shape[0])
    lights: list = []
    for i, lt in enumerate(scene.lights):
        if isinstance(lt, PointLight):
            lights.append(("point", i))
        elif isinstance(lt, DirectionalLight):
            lights.append(("directional", i))
        elif not isinstance(lt, AmbientLight):  # pragma: no cover - loader only makes these
            raise ValueError(f"lights[{i}]: pathtrace cannot sample a {type(lt).__name__}")
    if r.estimator in ("nee", "mis"):
        for k, o in enumerate(spheres):
            if "emission" in scene.materials[o.material].terms:
                lights.append(("sphere", k))
        for k, o in enumerate(planes):
            if o.bounded and "emission" in scene.materials[o.material].terms:
                lights.append(("plane", k))
    return Plan(
        height=r.height, width=r.width, spp=r.spp, chunk=chunk, max_depth=r.max_depth,
        estimator=r.estimator, sampler=r.sampler, n_spheres=len(spheres), n_planes=len(planes),
        plane_bounded=tuple(o.bounded for o in planes), mesh_ranges=tuple(ranges),
        object_material=obj_mat, materials=tuple(sorted(set(obj_mat))), nee_lights=tuple(lights),
        terms=scene_terms(scene), has_accel=scene.accel is not None,
    )


# ----------------------------------------------------------------------------------------------
# Intersection (one ray; static loop over objects)


class _Hit(NamedTuple):
    t: Array  # inf on a miss
    obj: Array  # object id, -1 on a miss
    tri: Array  # triangle index for mesh hits (0 otherwise)


def _sphere_t(c: V3, r, o: V3, d: V3, t_min):
    """Nearest root above t_min of |o + t d - c| = r (unit d), inf if none. The discriminant
    r^2 - |oc - (oc.d) d|^2 keeps its precision for small, far spheres (Ray Tracing Gems ch. 7)
    and the near root uses the stable form c / q."""
    oc = o - c
    b = oc.dot(d)
    cc = oc.dot(oc) - r * r
    h = oc - d.scale(b)
    disc = r * r - h.dot(h)
    ok = disc >= 0
    sq = jnp.sqrt(jnp.where(ok, disc, 0.0))
    q = -b - jnp.where(b >= 0, sq, -sq)
    t1 = jnp.where(q == 0, 0.0, cc / jnp.where(q == 0, 1.0, q))
    lo, hi = jnp.minimum(t1, q), jnp.maximum(t1, q)
    t = jnp.where(lo > t_min, lo, jnp.where(hi > t_min, hi, jnp.inf))
    return jnp.where(ok, t, jnp.inf)


def _intersect(sp: Plan, world: World, accel, o: V3, d: V3, t_min, t_max, *, skip: int | None = None) -> _Hit:
    """Closest hit with t in (t_min, t_max); ``d`` a unit vector. Object id ``skip`` (a sphere
    or plane, static) is left out: a shadow ray towards a point on a convex emitter cannot be
    blocked by that emitter."""
    dtype = o.x.dtype
    inf = jnp.asarray(jnp.inf, dtype)
    best_t, best_obj, best_tri = inf, jnp.int32(-1), jnp.int32(0)
    for k in range(sp.n_spheres):
        if k == skip:
            continue
        t = _sphere_t(V3.of(world.sphere_center[k]), world.sphere_radius[k], o, d, t_min)
        take = t < best_t
        best_t, best_obj = jnp.where(take, t, best_t), jnp.where(take, jnp.int32(k), best_obj)
    for k in range(sp.n_planes):
        if sp.n_spheres + k == skip:
            continue
        n = V3.of(world.plane_normal[k])
        pt = V3.of(world.plane_point[k])
        denom = n.dot(d)
        ok = denom != 0
        t = (pt - o).dot(n) / jnp.where(ok, denom, 1.0)
        good = ok & (t > t_min)
        if sp.plane_bounded[k]:
            rel = o + d.scale(jnp.where(good, t, 0.0)) - pt
            tan = V3.of(world.plane_tangent[k])
            u, v = rel.dot(tan), rel.dot(n.cross(tan))
            size = world.plane_size[k]
            good = good & (jnp.abs(u) <= size) & (jnp.abs(v) <= size)
        t = jnp.where(good, t, inf)
        take = t < best_t
        best_t, best_obj = jnp.where(take, t, best_t), jnp.where(take, jnp.int32(sp.n_spheres + k), best_obj)
    if sp.mesh_ranges:
        o3, d3 = o.stack(), d.stack()
        if sp.has_accel:
            k, _ = bvh_closest(accel, o3, d3, t_min, jnp.minimum(best_t, t_max))
            found = k >= 0
            k = jnp.maximum(k, 0).astype(jnp.int32)
            t = jnp.where(found, _triangle_plane_t(world.triangles[k], o, d), inf)
        else:
            eps = 1e-12 if dtype == jnp.float64 else 1e-9
            ts, _, _ = moller_trumbore(o3, d3, world.triangles, eps)
            ts = jnp.where(ts > t_min, ts, inf)
            k = jnp.argmin(ts).astype(jnp.int32)
            t = ts[k]
        mesh_obj = jnp.int32(sp.n_spheres + sp.n_planes)
        for j, (start, _) in enumerate(sp.mesh_ranges[1:], start=1):
            mesh_obj = jnp.where(k >= start, jnp.int32(sp.n_spheres + sp.n_planes + j), mesh_obj)
        take = t < best_t
        best_t = jnp.where(take, t, best_t)
        best_obj = jnp.where(take, mesh_obj, best_obj)
        best_tri = jnp.where(take, k, best_tri)
    hit = best_t < t_max
    return _Hit(jnp.where(hit, best_t, inf), jnp.where(hit, best_obj, -1), best_tri)


def _triangle_plane_t(tri, o: V3, d: V3):
    """Distance to the plane of the triangle the BVH chose (differentiable in the vertices)."""
    v0, v1, v2 = V3.of(tri[0]), V3.of(tri[1]), V3.of(tri[2])
    n = (v1 - v0).cross(v2 - v0)
    den = n.dot(d)
    ok = den != 0
    return jnp.where(ok, (v0 - o).dot(n) / jnp.where(ok, den, 1.0), jnp.inf)


def _geometric_normal(sp: Plan, world: World, h: _Hit, p: V3) -> V3:
    """Unit geometric normal at the hit point ``p`` of object ``h.obj`` (not yet faced)."""
    dtype = p.x.dtype
    n = V3(jnp.zeros((), dtype), jnp.ones((), dtype), jnp.zeros((), dtype))
    if sp.n_spheres:
        # The hit sphere's centre first (selects of scalars), then one normalisation: the
        # code is that of one sphere whatever their number (each SoA component is its own
        # fused loop, so this chain is compiled and run once per component).
        c = V3.of(world.sphere_center[0])
        for k in range(1, sp.n_spheres):
            c = _sel(h.obj == k, V3.of(world.sphere_center[k]), c)
        # (p - c) / |p - c|, not (p - c) / r: p carries the rounding of o + t d, and a normal of
        # length |p - c| / r != 1 gives the next direction that length too, which the unit-d
        # intersection turns into a hit point off the sphere again: over hundreds of bounces
        # inside a closed sphere the error grows (|d| drifted to 0.94 in 400 bounces) until
        # an origin lands outside and the path escapes (tests/test_stability.py, albedo 0.999).
        n = _sel((h.obj >= 0) & (h.obj < sp.n_spheres), _safe_unit(p - c), n)
    for k in range(sp.n_planes):
        n = _sel(h.obj == sp.n_spheres + k, V3.of(world.plane_normal[k]), n)
    if sp.mesh_ranges:
        tri = world.triangles[h.tri]
        v0, v1, v2 = V3.of(tri[0]), V3.of(tri[1]), V3.of(tri[2])
        nm = _safe_unit((v1 - v0).cross(v2 - v0))
        n = _sel(h.obj >= sp.n_spheres + sp.n_planes, nm, n)
    return n


def _occluded(sp, world, accel, o: V3, d: V3, dist, *, skip: int | None = None):
    """Whether anything lies between ``o`` and ``o + dist d`` (the end point excluded)."""
    eps = ray_epsilon(o.x.dtype)
    return _intersect(sp, world, accel, o, d, eps, dist * (1 - 10 * eps), skip=skip).obj >= 0


def _offset(p: V3, n: V3) -> V3:
    """Move a secondary ray's origin off the surface along ``n``, scaled to the coordinates'
    magnitude (as :mod:`jaxgfx.raytrace` does) so that large scenes do not self-intersect."""
    scale = jnp.maximum(1.0, jnp.maximum(jnp.maximum(jnp.abs(p.x), jnp.abs(p.y)), jnp.abs(p.z)))
    return p + n.scale(ray_epsilon(p.x.dtype) * scale)


# ----------------------------------------------------------------------------------------------
# Materials: the hit's parameters by a select chain over the materials in use


class _Mat(NamedTuple):
    emission: V3
    diffuse: V3
    specular: V3
    shininess: Array
    mirror: V3
    transmission: V3
    ior: Array
    p_smooth: Array  # probability of choosing the non-delta lobes (diffuse + Phong)
    p_mirror: Array
    p_trans: Array
    q_diffuse: Array  # within the non-delta lobes: probability of the diffuse one


def _material_consts(sp: Plan, world: World, m: int) -> _Mat:
    mt, terms = world.materials, sp.terms
    dtype = mt.diffuse.dtype
    zero = jnp.zeros((), dtype)
    z3 = _zero3(dtype)
    diffuse = V3.of(mt.diffuse[m]) if "diffuse" in terms else z3
    specular = V3.of(mt.specular[m]) if "specular" in terms else z3
    mirror = V3.of(mt.mirror[m]) if "mirror" in terms else z3
    trans = V3.of(mt.transmission[m]) if "transmission" in terms else z3
    w_d, w_s, w_m, w_t = diffuse.mean(), specular.mean(), mirror.mean(), trans.mean()
    total = w_d + w_s + w_m + w_t
    inv = jnp.where(total > 0, 1.0 / jnp.where(total > 0, total, 1.0), 0.0)
    smooth = w_d + w_s
    return _Mat(
        emission=V3.of(mt.emission[m]) if "emission" in terms else z3,
        diffuse=diffuse, specular=specular, shininess=mt.shininess[m] if "specular" in terms else zero,
        mirror=mirror, transmission=trans, ior=mt.ior[m],
        p_smooth=smooth * inv, p_mirror=w_m * inv, p_trans=w_t * inv,
        q_diffuse=jnp.where(smooth > 0, w_d / jnp.where(smooth > 0, smooth, 1.0), 1.0),
    )


def _material_at(sp: Plan, consts: dict, obj) -> _Mat:
    """The material of object ``obj`` (any object id; misses get the first material)."""
    mats = sp.materials
    out = consts[mats[0]]
    if len(mats) == 1:
        return out
    mat_idx = jnp.int32(sp.object_material[0])
    for j, m in enumerate(sp.object_material[1:], start=1):
        mat_idx = jnp.where(obj == j, jnp.int32(m), mat_idx)
    for m in mats[1:]:
        out = jax.tree.map(lambda a, b, m=m: jnp.where(mat_idx == m, a, b), consts[m], out)
    return out


# ----------------------------------------------------------------------------------------------
# The BSDF: diffuse + normalised Phong (the non-delta part), mirror and dielectric (delta lobes)


def _eval_smooth(terms, mat: _Mat, n: V3, wo: V3, wi: V3) -> V3:
    """``f_s(wi, wo)`` of the non-delta lobes (reflection only: 0 below the surface)."""
    cos_i = n.dot(wi)
    dtype = cos_i.dtype
    f = _zero3(dtype)
    if "diffuse" in terms:
        f = f + mat.diffuse.scale(1.0 / np.pi)
    if "specular" in terms:
        e = mat.shininess
        lobe = (e + 2.0) * (1.0 / (2 * np.pi)) * safe_pow(_reflect(wo, n).dot(wi), e)
        f = f + mat.specular.scale(lobe)
    return f.scale(jnp.where(cos_i > 0, 1.0, 0.0))


def _pdf_smooth(estimator, terms, mat: _Mat, n: V3, wo: V3, wi: V3):
    """Density (solid angle) of the non-delta sampling strategy, given that it was chosen."""
    cos_i = n.dot(wi)
    if estimator == "uniform":
        return S.uniform_hemisphere_pdf(cos_i)
    if estimator == "cosine" or "specular" not in terms:
        return S.cosine_hemisphere_pdf(cos_i)
    p_spec = S.phong_lobe_pdf(_reflect(wo, n).dot(wi), mat.shininess)
    p = mat.q_diffuse * S.cosine_hemisphere_pdf(cos_i) + (1.0 - mat.q_diffuse) * p_spec
    return jnp.where(cos_i > 0, p, 0.0)


def _fresnel_dielectric(cos_i, eta):
    """Unpolarised Fresnel reflectance of a smooth dielectric; ``eta = n_from / n_to``,
    ``cos_i`` the (positive) cosine on the incident side; 1 on total internal reflection.
    Returns ``(F, cos_t)``."""
    sin2_t = eta * eta * jnp.maximum(0.0, 1.0 - cos_i * cos_i)
    tir = sin2_t >= 1.0
    cos_t = jnp.sqrt(jnp.maximum(0.0, 1.0 - jnp.where(tir, 0.0, sin2_t)))
    rs_den = eta * cos_i + cos_t
    rp_den = cos_i + eta * cos_t
    rs = (eta * cos_i - cos_t) / jnp.where(rs_den > 0, rs_den, 1.0)
    rp = (cos_i - eta * cos_t) / jnp.where(rp_den > 0, rp_den, 1.0)
    return jnp.where(tir, 1.0, 0.5 * (rs * rs + rp * rp)), cos_t


class _Scatter(NamedTuple):
    origin: V3
    direction: V3
    weight: V3  # f cos / pdf, or the delta lobe's weight over its probability
    pdf: Array  # solid-angle density for MIS (0 for delta lobes)
    delta: Array
    ok: Array


def _scatter(estimator, terms, mat: _Mat, u, p: V3, n: V3, ng: V3, d: V3, *, share=_no_share) -> _Scatter:
    """Sample the next direction at ``p`` (faced normal ``n``, geometric ``ng``, incoming ``d``).

    ``u`` = (two numbers for the direction, the lobe choice, the Fresnel choice)."""
    dtype = p.x.dtype
    wo = -d
    u0, u1, u_lobe, u_fresnel = u
    ok = (mat.p_smooth + mat.p_mirror + mat.p_trans) > 0
    p_off = _offset(p, n)
    false = jnp.asarray(False)
    zero = jnp.zeros((), dtype)
    has_smooth = ("diffuse" in terms) or ("specular" in terms)
    has_delta = ("mirror" in terms) or ("transmission" in terms)
    if has_smooth:
        if estimator == "uniform":
            wi = V3(*S.to_world_xyz(*S.uniform_hemisphere_xyz(u0, u1), *n))
        elif estimator == "cosine" or "specular" not in terms:
            wi = V3(*S.to_world_xyz(*S.cosine_hemisphere_xyz(u0, u1), *n))
        else:
            # Diffuse or Phong by their weights, reusing the lobe number rescaled to [0, 1).
            u_sub = u_lobe / jnp.where(mat.p_smooth > 0, mat.p_smooth, 1.0)
            wi_d = V3(*S.to_world_xyz(*S.cosine_hemisphere_xyz(u0, u1), *n))
            wr = _reflect(wo, n)
            wi_s = V3(*S.to_world_xyz(*S.phong_lobe_xyz(u0, u1, mat.shininess), *wr))
            wi = _sel(u_sub < mat.q_diffuse, wi_d, wi_s)
        cos_i = n.dot(wi)
        pdf = mat.p_smooth * _pdf_smooth(estimator, terms, mat, n, wo, wi)
        f = _eval_smooth(terms, mat, n, wo, wi)
        good = (cos_i > 0) & (pdf > 0)
        (w,) = share(jnp.where(good, cos_i / jnp.where(good, pdf, 1.0), 0.0))
        weight = f.scale(w)
        out = _Scatter(p_off, wi, weight, jnp.where(good, pdf, 0.0), false, ok & good)
        if not has_delta:
            return out
    else:
        out = _Scatter(p_off, n, _zero3(dtype), zero, false, false)
    choose_smooth = u_lobe < mat.p_smooth
    if "mirror" in terms:
        take = ~choose_smooth & (u_lobe < mat.p_smooth + mat.p_mirror)
        wm = mat.mirror.scale(1.0 / jnp.where(mat.p_mirror > 0, mat.p_mirror, 1.0))
        mirror = _Scatter(p_off, _reflect(wo, n), wm, zero, jnp.asarray(True), ok)
        out = jax.tree.map(lambda a, b: jnp.where(take, a, b), mirror, out)
    if "transmission" in terms:
        take = u_lobe >= mat.p_smooth + mat.p_mirror
        entering = ng.dot(d) < 0
        eta = jnp.where(entering, 1.0 / mat.ior, mat.ior)  # n_from / n_to along the camera path
        cos_i = jnp.abs(n.dot(wo))
        fr, cos_t = _fresnel_dielectric(cos_i, eta)
        refl = u_fresnel < fr
        wt = _safe_unit(d.scale(eta) + n.scale(eta * cos_i - cos_t))  # Snell, n faces wo
        # Radiance is compressed by (n_from/n_to)^2 on refraction (pbrt 3rd ed., 8.2.3).
        scale = jnp.where(refl, 1.0, eta * eta) / jnp.where(mat.p_trans > 0, mat.p_trans, 1.0)
        origin = _sel(refl, p_off, _offset(p, -n))
        trans = _Scatter(origin, _sel(refl, _reflect(wo, n), wt), mat.transmission.scale(scale),
                         zero, jnp.asarray(True), ok)
        out = jax.tree.map(lambda a, b: jnp.where(take, a, b), trans, out)
    return out


# ----------------------------------------------------------------------------------------------
# Lights


def _sphere_cone(c: V3, r, p: V3, on_sphere):
    """``(inside, 1 - cos_max)`` of the cone that sphere (c, r) subtends at p. A point on the
    sphere itself counts as inside (its sphere fills a hemisphere there, and the near
    intersection would be the point itself), whatever the rounding of |p - c|."""
    oc = c - p
    dc2 = oc.dot(oc)
    inside = on_sphere | (dc2 <= r * r)
    sin2 = jnp.where(inside, 0.0, r * r / jnp.where(inside, 1.0, dc2))
    cos_max = jnp.sqrt(jnp.maximum(0.0, 1.0 - sin2))
    return inside, jnp.where(inside, 1.0, sin2 / (1.0 + cos_max))


def _light_pdf_at_hit(sp: Plan, world: World, prev_p: V3, prev_obj, d: V3, h: _Hit, x: V3, ng: V3):
    """Solid-angle density with which next-event estimation at the previous vertex ``prev_p``
    (on object ``prev_obj``) would have chosen the direction ``d`` that reached the emitter
    hit ``h`` at ``x`` (geometric normal ``ng``); 0 if that emitter is not sampled. It repeats
    the sampling code's geometry exactly (same point, same inside rule), as MIS requires."""
    k_lights = len(sp.nee_lights)
    pdf = jnp.zeros((), x.x.dtype)
    to = x - prev_p
    dist2 = to.dot(to)
    cos_l = jnp.abs(ng.dot(d))
    inv_cos = 1.0 / jnp.where(cos_l > 0, cos_l, 1.0)
    for kind, k in sp.nee_lights:
        obj = sp.emitter_object(kind, k) if kind in ("sphere", "plane") else None
        if kind == "sphere":
            c, r = V3.of(world.sphere_center[k]), world.sphere_radius[k]
            inside, omc = _sphere_cone(c, r, prev_p, prev_obj == obj)
            pa = dist2 * inv_cos / (4 * np.pi * r * r)
            pdf = jnp.where(h.obj == obj, jnp.where(inside, pa, S.cone_pdf(omc)), pdf)
        elif kind == "plane":
            s = world.plane_size[k]
            pdf = jnp.where(h.obj == obj, dist2 * inv_cos / (4 * s * s), pdf)
    return pdf * (1.0 / k_lights)


def _sample_light(sp: Plan, scene: Scene, world: World, u, p: V3, obj_here):
    """One light chosen uniformly and a point or direction on it, seen from vertex ``p`` (on
    object ``obj_here``).

    Returns ``(wi, dist, colour, scale, pdf, delta)``: the light's contribution before the BRDF
    and cosine is ``colour * scale``, with ``colour`` the emitted radiance or intensity (times
    the number of lights, for the uniform choice) and ``scale`` the geometric part (1 / pdf for
    area lights, 1 / d^2 for point lights); ``pdf`` is the solid-angle density including the
    choice (0 for delta lights)."""
    dtype = p.x.dtype
    u0, u1, u_choice, _ = u
    k_lights = len(sp.nee_lights)
    cands = []
    zero = jnp.zeros((), dtype)
    one = jnp.ones((), dtype)
    for kind, i in sp.nee_lights:
        if kind == "point":
            lt = scene.lights[i]
            to = V3.of(lt.position) - p
            d2 = to.dot(to)
            ok = d2 > 0
            inv = jnp.where(ok, jax.lax.rsqrt(jnp.where(ok, d2, 1.0)), 0.0)
            cands.append((to.scale(inv), d2 * inv, V3.of(lt.color), inv * inv, zero, True))
        elif kind == "directional":
            lt = scene.lights[i]
            cands.append((-V3.of(lt.direction), jnp.asarray(jnp.inf, dtype), V3.of(lt.color), one, zero, True))
        elif kind == "sphere":
            obj = sp.emitter_object(kind, i)
            c, r = V3.of(world.sphere_center[i]), world.sphere_radius[i]
            le = V3.of(world.materials.emission[sp.object_material[obj]])
            inside, omc = _sphere_cone(c, r, p, obj_here == obj)
            oc = c - p
            # Outside: uniform in the subtended cone (the first hit along it is on the sphere).
            axis = _safe_unit(oc)
            wi_c = V3(*S.to_world_xyz(*S.cone_xyz(u0, u1, omc), *axis))
            b = oc.dot(wi_c)
            hv = oc - wi_c.scale(b)
            dist_c = b - jnp.sqrt(jnp.maximum(r * r - hv.dot(hv), 0.0))
            pdf_c = S.cone_pdf(omc)
            # Inside or on it: uniform by area, converted to solid angle.
            q = c + V3(*S.uniform_sphere_xyz(u0, u1)).scale(r)
            to = q - p
            d2 = to.dot(to)
            okd = d2 > 0
            inv = jnp.where(okd, jax.lax.rsqrt(jnp.where(okd, d2, 1.0)), 0.0)
            wi_a = to.scale(inv)
            cos_l = jnp.abs((q - c).dot(wi_a)) / r
            good = okd & (cos_l > 0)
            pdf_a = jnp.where(good, d2 / (4 * np.pi * r * r * jnp.where(good, cos_l, 1.0)), 0.0)
            wi = _sel(inside, wi_a, wi_c)
            dist = jnp.where(inside, d2 * inv, dist_c)
            pdf = jnp.where(inside, pdf_a, pdf_c)
            cands.append((wi, dist, le, jnp.where(pdf > 0, 1.0 / jnp.where(pdf > 0, pdf, 1.0), 0.0), pdf, False))
        else:  # bounded plane, by area
            obj = sp.emitter_object(kind, i)
            pt, nrm = V3.of(world.plane_point[i]), V3.of(world.plane_normal[i])
            tan, s = V3.of(world.plane_tangent[i]), world.plane_size[i]
            le = V3.of(world.materials.emission[sp.object_material[obj]])
            q = pt + tan.scale((2 * u0 - 1) * s) + nrm.cross(tan).scale((2 * u1 - 1) * s)
            to = q - p
            d2 = to.dot(to)
            okd = d2 > 0
            inv = jnp.where(okd, jax.lax.rsqrt(jnp.where(okd, d2, 1.0)), 0.0)
            wi = to.scale(inv)
            cos_l = jnp.abs(nrm.dot(wi))
            good = okd & (cos_l > 0)
            pdf = jnp.where(good, d2 / (4 * s * s * jnp.where(good, cos_l, 1.0)), 0.0)
            cands.append((wi, d2 * inv, le, jnp.where(pdf > 0, 1.0 / jnp.where(pdf > 0, pdf, 1.0), 0.0), pdf, False))
    wi, dist, colour, scale, pdf, delta = cands[0]
    delta = jnp.asarray(delta)
    if k_lights > 1:
        choice = jnp.minimum((u_choice * k_lights).astype(jnp.int32), k_lights - 1)
        for j, (wj, dj, cj, sj, pj, delj) in enumerate(cands[1:], start=1):
            take = choice == j
            wi, dist, colour = _sel(take, wj, wi), jnp.where(take, dj, dist), _sel(take, cj, colour)
            scale, pdf, delta = jnp.where(take, sj, scale), jnp.where(take, pj, pdf), jnp.where(take, delj, delta)
    return wi, dist, colour.scale(float(k_lights)), scale, pdf * (1.0 / k_lights), delta


def _power_heuristic(a, b):
    a2, b2 = a * a, b * b
    s = a2 + b2
    return jnp.where(s > 0, a2 / jnp.where(s > 0, s, 1.0), 0.0)


def _next_event(sp, scene, world, accel, mat: _Mat, u, p: V3, n: V3, wo: V3, obj_here, beta: V3, alive, *,
                share=_no_share):
    """Direct light at vertex ``p`` from one sampled light, as pairs ``(colour, scalar)`` whose
    products sum to ``beta * f * cos * Le / pdf * visibility`` (times the light strategy's MIS
    weight): one pair per BRDF lobe. Keeping the geometry (light sample, shadow ray, MIS) in one
    scalar per lobe lets XLA compute it once instead of once per colour channel.

    The geometry is that of ``p`` itself; only the shadow ray starts off the surface."""
    terms = sp.terms
    wi, dist, colour, scale, pdf_l, delta = _sample_light(sp, scene, world, u, p, obj_here)
    cos_i = n.dot(wi)
    w = jnp.where(alive & (cos_i > 0), cos_i * scale, 0.0)
    if sp.estimator == "mis":
        pdf_b = mat.p_smooth * _pdf_smooth(sp.estimator, terms, mat, n, wo, wi)
        w = w * jnp.where(delta, 1.0, _power_heuristic(pdf_l, pdf_b))
    # With a single light that is a sphere or a bounded plane, the shadow ray ends on that
    # convex emitter, which cannot block it: leave it out of the test (statically).
    skip = None
    if len(sp.nee_lights) == 1 and sp.nee_lights[0][0] in ("sphere", "plane"):
        skip = sp.emitter_object(*sp.nee_lights[0])
    blocked = _occluded(sp, world, accel, _offset(p, n), wi, dist, skip=skip)
    (w,) = share(jnp.where(blocked, 0.0, w))
    lit = beta.times(colour)
    pairs = []
    if "diffuse" in terms:
        pairs.append((lit.times(mat.diffuse), w * (1.0 / np.pi)))
    if "specular" in terms:
        e = mat.shininess
        lobe = (e + 2.0) * (1.0 / (2 * np.pi)) * safe_pow(_reflect(wo, n).dot(wi), e)
        pairs.append((lit.times(mat.specular), w * lobe))
    return tuple(pairs)


def _add_pairs(rad: V3, pairs) -> V3:
    for colour, scalar in pairs:
        rad = rad + colour.scale(scalar)
    return rad


def _zero_pairs(sp: Plan, dtype):
    n = (("diffuse" in sp.terms) + ("specular" in sp.terms)) if sp.nee_lights else 0
    return tuple((_zero3(dtype), jnp.zeros((), dtype)) for _ in range(n))


# ----------------------------------------------------------------------------------------------
# One path: the vertex step shared by the scan and the queue renderers


class _Path(NamedTuple):
    origin: V3
    direction: V3
    beta: V3  # throughput: product of f cos / pdf so far
    radiance: V3  # estimate accumulated so far (without the pending direct light)
    alive: Array
    prev_pdf: Array  # density of the direction just sampled (MIS)
    prev_delta: Array  # the camera or a delta lobe: emission found counts fully
    prev_point: V3  # the vertex the direction was sampled at (not offset)
    prev_obj: Array


def _start(o: V3, d: V3) -> _Path:
    dtype = o.x.dtype
    one = jnp.ones((), dtype)
    return _Path(o, d, V3(one, one, one), _zero3(dtype), jnp.asarray(True), jnp.zeros((), dtype),
                 jnp.asarray(True), o, jnp.int32(-1))


class _Kernel:
    """The per-ray path tracing step for one scene (static structure, traced arrays).

    A vertex step takes the current segment *already intersected* (``h``) and returns the next
    segment, to be intersected by the caller, and the vertex's direct light as pending pairs,
    to be added before the next segment's emission. Both layouts (scan and queue) carry the
    hit and the pending light to the next step; that order of additions is the same in both,
    and it keeps the two expensive parts (intersection, light sample) each computed once."""

    def __init__(self, sp: Plan, scene: Scene, world: World, *, one=None):
        self.sp, self.scene, self.world = sp, scene, world
        self.accel = scene.accel
        self.consts = {m: _material_consts(sp, world, m) for m in sp.materials}
        self.env = V3.of(scene.environment.radiance)
        self.share = _no_share if one is None else functools.partial(_share, one)

    def intersect(self, o: V3, d: V3) -> _Hit:
        return _intersect(self.sp, self.world, self.accel, o, d, 0.0, jnp.inf)

    def arrive(self, st: _Path, h: _Hit):
        """Add what the current segment sees: the environment or an emitter."""
        sp = self.sp
        hit = h.obj >= 0
        x = st.origin + st.direction.scale(jnp.where(hit, h.t, 0.0))  # double where: t = inf
        ng = _geometric_normal(sp, self.world, h, x)
        mat = _material_at(sp, self.consts, h.obj)
        e = self.env.scale(jnp.where(hit, 0.0, 1.0))
        if "emission" in sp.terms:
            w = jnp.where(hit, 1.0, 0.0)
            if sp.estimator in ("nee", "mis") and any(k in ("sphere", "plane") for k, _ in sp.nee_lights):
                pdf_l = _light_pdf_at_hit(sp, self.world, st.prev_point, st.prev_obj, st.direction, h, x, ng)
                sampled = pdf_l > 0
                if sp.estimator == "nee":
                    wl = jnp.where(sampled, 0.0, 1.0)
                else:
                    wl = jnp.where(sampled, _power_heuristic(st.prev_pdf, pdf_l), 1.0)
                w = w * jnp.where(st.prev_delta, 1.0, wl)
            (w,) = self.share(w)
            e = e + mat.emission.scale(w)
        rad = st.radiance + st.beta.times(e).scale(jnp.where(st.alive, 1.0, 0.0))
        return x, ng, mat, rad

    def vertex(self, st: _Path, h: _Hit, random, k):
        """Segment ``k`` (intersected: ``h``) arrives; add its emission, light the vertex and
        sample the next segment.

        Returns ``(next state, pending direct light, Russian-roulette number)``; the next
        state's radiance includes this segment's emission but not the pending light."""
        sp = self.sp
        p, ng, mat, rad = self.arrive(st, h)
        d = st.direction
        alive = st.alive & (h.obj >= 0)
        n = _sel(ng.dot(d) > 0, -ng, ng)  # two-sided: face the viewer
        p, ng, n = self.share(p, ng, n)
        u_scatter = random(2 * k - 1)  # (direction 2D, lobe choice, Fresnel choice)
        u_light = random(2 * k)  # (point on the light 2D, light choice, Russian roulette)
        pending = ()
        if sp.nee_lights:
            pending = _next_event(sp, self.scene, self.world, self.accel, mat, u_light, p, n, -d, h.obj,
                                  st.beta, alive, share=self.share)
        sc = _scatter(sp.estimator, sp.terms, mat, u_scatter, p, n, ng, d, share=self.share)
        new = _Path(sc.origin, sc.direction, st.beta.times(sc.weight), rad, alive & sc.ok,
                    sc.pdf, sc.delta, p, h.obj)
        return new, pending, u_light[3]


def _camera_setup(scene: Scene, sp: Plan):
    """Camera basis as V3s: ``(eye, right * rx, up * ry, back)``."""
    cam = scene.camera
    rx, ry = cam.half_extents(sp.width / sp.height)
    rot = cam.world_to_camera()[:3, :3]  # rows: right, up, back
    return V3.of(cam.position), V3.of(rot[0]).scale(rx), V3.of(rot[1]).scale(ry), V3.of(rot[2])


def _camera_ray(cam, sp: Plan, row, col, u0, u1):
    """The ray through film position (col + u0, row + u1) in pixel units (box filter)."""
    eye, right, up, back = cam
    x = 2.0 * (col + u0) / sp.width - 1.0
    y = 1.0 - 2.0 * (row + u1) / sp.height
    return eye, _safe_unit(right.scale(x) + up.scale(y) - back)


# ----------------------------------------------------------------------------------------------
# Layout 1: a wavefront of samples in a fixed-length scan (differentiable)


def _pixel_constants(sp: Plan, key, dtype):
    pix = jnp.arange(sp.height * sp.width, dtype=jnp.uint32)
    rows = (pix // sp.width).astype(dtype)
    cols = (pix % sp.width).astype(dtype)
    base = S.key_to_seed(key)
    return pix, rows, cols, S.pixel_seed(base, pix)


def _scan_carry(body, carry, xs):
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
    kernel = _Kernel(sp, scene, world, one=_opaque_one(seeds[0], dtype))
    cam = _camera_setup(scene, sp)
    pix, rows, cols, pseeds = _pixel_constants(sp, key, dtype)

    def one(seed, s, pixel, row, col, pseed):
        stream = S.path_stream(seed, pixel)

        def random(pad):
            return S.sample_pad(sp.sampler, stream=stream, pixel_seed=pseed, sample_index=s,
                                spp=sp.spp, pad=pad, dtype=dtype)

        u = random(0)
        st = _start(*_camera_ray(cam, sp, row, col, u[0], u[1]))
        h = kernel.intersect(st.origin, st.direction)
        pending = _zero_pairs(sp, dtype)

        def step(carry, k):
            st, h, pending = carry
            st = st._replace(radiance=_add_pairs(st.radiance, pending))
            new, pending, _ = kernel.vertex(st, h, random, k)
            return (new, kernel.intersect(new.origin, new.direction), pending), None

        if sp.max_depth > 1:
            bounces = jnp.arange(1, sp.max_depth, dtype=jnp.int32)
            st, h, pending = _scan_carry(step, (st, h, pending), bounces)
        st = st._replace(radiance=_add_pairs(st.radiance, pending))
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


def _accumulate_scan(scene, sp: Plan, key, acc, first_chunk, n_chunks):
    def body(acc, c):
        return acc + _chunk_sum_scan(scene, sp, key, c), None

    chunks = jnp.asarray(first_chunk, jnp.int32) + jnp.arange(n_chunks, dtype=jnp.int32)
    return _scan_carry(body, acc, chunks)


# ----------------------------------------------------------------------------------------------
# Layout 2: a work queue of (sample, pixel) items over persistent lanes (forward; any depth)


def _queue_samples(scene, sp: Plan, key, first_sample, n_samples: int, n_lanes: int | None = None):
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
    kernel = _Kernel(sp, scene, world, one=_opaque_one(seeds[0], dtype))
    cam = _camera_setup(scene, sp)
    pixels = sp.height * sp.width
    items = n_samples * pixels
    n_lanes = min(items, QUEUE_LANES if n_lanes is None else n_lanes)
    base = S.key_to_seed(key)
    depth = sp.max_depth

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
        path: _Path  # the current segment (k >= 1) of the lane's item, or idle
        hit: _Hit  # that segment, intersected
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
        return _start(*_camera_ray(cam, sp, row, col, u0, u1)), stream

    def lane_step(lane: Lane):
        """One vertex of one lane; where its path ends, the lane's next path starts."""
        busy = lane.item >= 0
        has_out = lane.out_item >= 0
        # Pending light belongs to the path that ended last step (written below), or else to
        # this path, before its next emission: the same order of additions as the scan.
        with_pending = _add_pairs(lane.path.radiance, lane.pending)
        out_value = _add_pairs(lane.out_value, lane.pending)
        path = lane.path._replace(radiance=_sel(has_out, lane.path.radiance, with_pending))
        # The vertex's random numbers were drawn at the end of the last step (computed once
        # there, instead of inside every fused loop that uses them).
        pads = iter((lane.u_next[:4], lane.u_next[4:]))
        new, pending, u_rr = kernel.vertex(path, lane.hit, lambda pad: next(pads), lane.k)
        if depth > 0:
            last = lane.k >= depth
            ended = last | ~new.alive
            # At the last segment only its emission counts (the scan stops there too).
            pending = tuple((c, jnp.where(last, 0.0, w)) for c, w in pending)
        else:
            # Russian roulette: survive with q = min(1, max(beta)), then beta /= q. Its number
            # must not be one that chose anything else at this vertex.
            q = jnp.minimum(1.0, new.beta.max())
            roulette = lane.k >= RR_START
            beta = new.beta.scale(jnp.where(roulette & (q > 0), 1.0 / jnp.where(q > 0, q, 1.0), 1.0))
            new = new._replace(beta=beta, alive=new.alive & (~roulette | (u_rr < q)))
            ended = ~new.alive | (lane.k >= MAX_UNBOUNDED_DEPTH)
        ended = busy & ended
        return new, pending, ended, out_value, has_out

    def draw(item, stream, k):
        s, _, _, _, pseed, _ = item_constants(jnp.maximum(item, 0))
        random = random_for(stream, pseed, s)
        return tuple(random(2 * k - 1)) + tuple(random(2 * k))

    # The per-ray functions above are called on whole arrays of lanes, not vmapped: they are
    # elementwise, and tracing them directly is about 0.2 s faster (vmap's batching costs
    # about 0.1 ms per operation traced); values that do not depend on the lane come out as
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
    lane0 = Lane(jax.vmap(_start)(z3, z3), _Hit(jnp.full((n_lanes,), jnp.inf, dtype), jnp.full((n_lanes,), -1, jnp.int32),
                                                jnp.zeros((n_lanes,), jnp.int32)),
                 jnp.ones((n_lanes,), jnp.int32), jnp.full((n_lanes,), -2, jnp.int32), jnp.zeros((n_lanes,), jnp.uint32),
                 jax.vmap(lambda _: _zero_pairs(sp, dtype))(zero), jnp.full((n_lanes,), -1, jnp.int32), z3,
                 (zero,) * 8)
    q0 = Q(lane0, jnp.int32(0), jnp.int32(0), jnp.zeros((items, 3), dtype))

    def cond(q):
        # Every lane asks for work in the first step, and afterwards a lane asks once for every
        # path that ends; so after a step, next_item - n_lanes paths have ended, and the ones
        # that ended before that step have been written. Done when all items are written: a
        # scalar test, where reducing over the lanes' states compiled to 4 kernels (and ran
        # a reduction over all lanes in every step).
        return q.before - n_lanes < items

    def body(q):
        lane = q.lane
        new, pending, ended, out_value, has_out = lane_step(lane)
        # Paths that ended last step are written now, with their last direct light (a scatter,
        # not an add: the sums happen later, in the canonical order).
        buf = q.buf.at[jnp.where(has_out, lane.out_item, items)].set(out_value.stack(), mode="drop")
        # Lanes whose path ended (or that wait for their first item) take the next items, in
        # lane order.
        wants = ended | (lane.item == -2)
        taken = wants.astype(jnp.int32)
        new_item = q.next_item + _exclusive_prefix_sum(taken)
        next_item = new_item[-1] + taken[-1]
        item = jnp.where(wants, jnp.where(new_item < items, new_item, -1), lane.item)
        fresh, fresh_stream = start_item(item)
        path = jax.tree.map(lambda a, b: jnp.where(wants, a, b), fresh, new)
        stream = jnp.where(wants, fresh_stream, lane.stream)
        hit = kernel.intersect(path.origin, path.direction)
        k = jnp.where(wants, 1, lane.k + 1)
        lane = Lane(path, hit, k, item, stream, pending,
                    jnp.where(ended, lane.item, -1), _sel(ended, new.radiance, out_value),
                    draw(item, stream, k))
        lane = jax.tree.map(lambda x, ref: jnp.broadcast_to(x, ref.shape), lane, q.lane)
        return Q(lane, next_item, q.next_item, buf)

    q = jax.lax.while_loop(cond, body, q0)
    return q.buf.reshape(n_samples, pixels, 3)


def _exclusive_prefix_sum(x: Int[Array, " n"]) -> Int[Array, " n"]:
    """``out[i] = x[0] + ... + x[i-1]`` for small non-negative integers (sums below 2^24), as
    two small matrix products with triangular 0/1 matrices: the entries are laid out as rows of
    ``c``, summed within each row by ``rows @ strict_upper(c)`` and across rows by
    ``totals @ strict_upper(r)``. Exact in float32 (every partial sum is an integer below 2^24).
    XLA's CPU cumsum is a reduce-window (quadratic), and a log-depth
    ``lax.associative_scan`` compiled to about 40 loops (a third of the queue body's kernels,
    0.5 s of compile time); the products are 2 library calls, and faster at run time too
    (32 vs 40 us per 8192 lanes)."""
    n = x.shape[0]
    c = min(128, n)
    r = -(-n // c)
    xf = jnp.pad(x.astype(jnp.float32), (0, r * c - n)).reshape(r, c)
    within = xf @ jnp.asarray(np.triu(np.ones((c, c), np.float32), 1))
    before = jnp.sum(xf, axis=1) @ jnp.asarray(np.triu(np.ones((r, r), np.float32), 1))
    return (within + before[:, None]).reshape(-1)[:n].astype(x.dtype)


def _chunk_sums(x, chunk: int):
    """``(n, P, 3)`` per-sample values to ``(n / chunk, P, 3)`` canonical chunk sums
    ``x_0 + x_1 + ... + x_{c-1}``, added in sample order."""
    x = x.reshape(-1, chunk, *x.shape[1:])
    total = x[:, 0]
    for i in range(1, chunk):
        total = total + x[:, i]
    return total


def _fold(acc, sums):
    """``acc + s_0 + s_1 + ...`` added one at a time, in order."""
    def add(a, v):
        return a + v, None

    return jax.lax.scan(add, acc, sums)[0]


def _queue_batch(scene, sp: Plan, key, acc, first_chunk, n_chunks: int, n_lanes: int | None = None):
    x = _queue_samples(scene, sp, key, first_chunk * sp.chunk, n_chunks * sp.chunk, n_lanes)
    return _fold(acc, _chunk_sums(x, sp.chunk))


MAX_QUEUE_ITEMS = 1 << 21  # per queue run (the per-sample buffer: 24 MiB in float32)


def _queue_render(scene, sp: Plan, key, n_lanes: int | None = None):
    """Whole render by the queue, in runs of at most :data:`MAX_QUEUE_ITEMS` items."""
    pixels = sp.height * sp.width
    per_run = _largest_divisor_at_most(sp.n_chunks, max(1, MAX_QUEUE_ITEMS // (pixels * sp.chunk)))
    acc = jnp.zeros((pixels, 3), scene.dtype)

    def run(acc, r):
        return _queue_batch(scene, sp, key, acc, r * per_run, per_run, n_lanes), None

    acc, _ = jax.lax.scan(run, acc, jnp.arange(sp.n_chunks // per_run, dtype=jnp.int32))
    return acc.reshape(sp.height, sp.width, 3)


# ----------------------------------------------------------------------------------------------
# Entry points


def _default_key(scene: Scene, key):
    if key is None:
        return jax.random.key(scene.render.seed)
    if isinstance(key, int):
        return jax.random.key(key)
    return key


def _finish(scene, img):
    return img.astype(jnp.float32) if scene.dtype == jnp.float32 else img


def _split(scene):
    """``(float leaves, other arrays, static)``: what is differentiated, what is not."""
    floats, rest = eqx.partition(scene, eqx.is_inexact_array)
    others, static = eqx.partition(rest, eqx.is_array)
    return floats, others, static


def _scan_render(floats, others, key, meta):
    """The bounded-depth estimate as a fixed-length scan over bounces (plain JAX AD)."""
    sp, static = meta.value
    scene = eqx.combine(floats, others, static)
    acc = jnp.zeros((sp.height, sp.width, 3), scene.dtype)
    return _accumulate_scan(scene, sp, key, acc, 0, sp.n_chunks)


@functools.partial(jax.custom_jvp, nondiff_argnums=(3,))
def _differentiable_render(floats, others, key, meta):
    sp, static = meta.value
    return _queue_render(eqx.combine(floats, others, static), sp, key)


@_differentiable_render.defjvp
def _render_jvp(meta, primals, tangents):
    # Differentiated, the render is the same estimator (same per-sample random numbers, same
    # sums) written as a fixed-length scan over bounces: its jvp gives both the value and the
    # tangent. The value equals the work queue's up to float rounding; it is not taken from the
    # queue, whose while loop would be a second render to run and to compile in every
    # differentiated program (a fit's Jacobian program compiled in 8.3 s with it). The tangent
    # is linear in ``t_floats`` and the scan is transposable, so reverse mode (grad, vjp)
    # transposes it: forward (jvp, jacfwd) and reverse mode both work. (A while loop's jvp is
    # not transposable, which is why the queue itself is not differentiated.)
    floats, others, key = primals
    return jax.jvp(lambda fl: _scan_render(fl, others, key, meta), (floats,), (tangents[0],))


class _Static(eqx.Module):
    """Carries non-array data through ``custom_jvp`` as a pytree with no leaves."""

    value: tuple = eqx.field(static=True)


def render_pathtrace(
    scene: Scene, key: PRNGKeyArray | None = None, *, chunk: int | None = None
) -> Float[Array, "H W 3"]:
    """Path-traced image: the mean of ``render.spp`` samples per pixel (box filter).

    Pure and jittable (:func:`jaxgfx.render` jits it). Rendered without derivatives, it is the
    work-queue renderer (the same image as :func:`render_progressive` with the same key). With
    bounded ``max_depth`` it is differentiable in the scene's float leaves with a fixed key, in
    both modes (``jax.jvp``/``jacfwd`` and ``jax.grad``/``vjp``): a ``custom_jvp`` that, when
    differentiated, traces the same samples in a fixed-length ``lax.scan`` over bounces and
    takes value and tangent from it (the value equals the queue's up to float rounding;
    reverse mode transposes the linear tangent). With ``max_depth = -1`` (Russian roulette needs a
    ``while_loop``) forward mode works through the loop and reverse mode raises JAX's
    ``while_loop`` error.

    Args:
      chunk: samples per group of the canonical sum (a divisor of spp); the default fills
        about :data:`RAYS_PER_WAVEFRONT` rays per wavefront of the backward pass.
    """
    sp = plan(scene, chunk=chunk)
    key = _default_key(scene, key)
    if sp.max_depth < 0:
        # Forward mode goes through the queue's while loop itself (jvp of a while loop is
        # defined; its transpose is not, so reverse mode raises JAX's while_loop error).
        img = _queue_render(scene, sp, key)
    else:
        floats, others, static = _split(scene)
        img = _differentiable_render(floats, others, key, _Static((sp, static)))
    return _finish(scene, img / sp.spp)


def render_pathtrace_scan(
    scene: Scene, key: PRNGKeyArray | None = None, *, chunk: int | None = None
) -> Float[Array, "H W 3"]:
    """The same estimate as :func:`render_pathtrace`, traced as wavefronts of ``chunk`` samples
    in a fixed-length scan over bounces (plain JAX AD end to end; bounded depth only)."""
    sp = plan(scene, chunk=chunk)
    if sp.max_depth < 0:
        raise ValueError("render_pathtrace_scan: needs a bounded render.max_depth (>= 1)")
    key = _default_key(scene, key)
    acc = jnp.zeros((sp.height, sp.width, 3), scene.dtype)
    return _finish(scene, _accumulate_scan(scene, sp, key, acc, 0, sp.n_chunks) / sp.spp)


def _batch_chunks(sp: Plan, batch_spp: int | None) -> int:
    """Chunks per batch: a divisor of the chunk count (so all batches share one program)."""
    n = sp.n_chunks
    pixels = sp.height * sp.width
    if batch_spp is None:
        # At least 8 batches when there are enough chunks (a running error estimate); each of
        # at most MAX_QUEUE_ITEMS items.
        limit = max(1, MAX_QUEUE_ITEMS // (pixels * sp.chunk))
        target = max(1, min(n // 8 if n >= 8 else 1, limit))
    else:
        if not isinstance(batch_spp, int) or batch_spp < 1:
            raise ValueError(f"batch_spp: expected a positive sample count, got {batch_spp!r}")
        target = max(1, batch_spp // sp.chunk)
    return _largest_divisor_at_most(n, target)


_COMPILED: dict = {}  # compiled batch programs by static signature (reuse, not results)

BAKE_MAX_SIZE = 16  # scene arrays of at most this many entries are compiled in as constants


def _compiled_batch(sp: Plan, per_batch: int, small, large, static, key, acc):
    """The batch program and its compile seconds (wall, process CPU); ``(program, 0, 0)`` when
    one compiled for the same signature is reused. ``small`` and ``large`` are the scene's
    arrays split by :func:`_bake_split`; the program is called as
    ``program(large, key, acc, first_chunk)``.

    The scene's small arrays (camera, materials, spheres, planes: at most
    :data:`BAKE_MAX_SIZE` entries each) are compiled in as constants rather than passed in:
    XLA then folds the setup computed from them (camera basis, material constants, ...) at
    compile time. Passed in, that setup compiled to about 40 scalar kernels of their own, which
    cost about 10 % of the compile time, since each kernel has a fixed cost of some 10 ms.
    Large arrays (meshes) stay arguments, so that XLA never folds work done on them.
    """
    leaves, treedef = jax.tree.flatten(large)
    # The batch program depends on spp only through the stratified and Sobol samplers; the
    # independent sampler's program is shared by renders of any sample count.
    sp_sig = dataclasses.replace(sp, spp=0) if sp.sampler == "independent" else sp
    baked = tuple((x.shape, x.dtype.str, x.tobytes()) for x in jax.tree.leaves(small))
    sig = (sp_sig, per_batch, treedef, jax.tree.structure(small), baked, jax.tree.structure(static),
           tuple(jax.tree.leaves(static)), tuple((x.shape, x.dtype) for x in leaves),
           str(jax.eval_shape(lambda: key)))
    try:
        hash(sig)
    except TypeError:  # pragma: no cover - unhashable static parts: do not cache
        sig = None
    if sig is not None and sig in _COMPILED:
        return _COMPILED[sig], 0.0, 0.0

    def batch(large, key, acc, first_chunk):
        sc = eqx.combine(small, large, static)
        new = _queue_batch(sc, sp, key, acc, first_chunk, per_batch)
        return new, new - acc

    t0, c0 = time.perf_counter(), time.process_time()
    compiled = jax.jit(batch).lower(large, key, acc, jnp.int32(0)).compile()
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    if sig is not None:
        if len(_COMPILED) > 16:
            _COMPILED.clear()
        _COMPILED[sig] = compiled
    return compiled, dt, dc


def _bake_split(dynamic):
    """``(small, large)``: the scene's arrays of at most :data:`BAKE_MAX_SIZE` entries as numpy
    constants, and the others as they are (each tree has ``None`` where the other has a leaf)."""
    small, large = eqx.partition(dynamic, lambda x: x.size <= BAKE_MAX_SIZE)
    return jax.tree.map(np.asarray, small), large


def render_progressive(
    scene: Scene, *, key: PRNGKeyArray | None = None, progress: bool = True,
    batch_spp: int | None = None, callback: Callable[[np.ndarray, dict], None] | None = None,
    chunk: int | None = None,
) -> tuple[Float[Array, "H W 3"], dict]:
    """Render ``render.spp`` samples in batches, showing the error as it falls; stop any time.

    Each batch is one call of a compiled function (the work queue) that adds the batch's
    samples to the running sum; the running mean is always an unbiased image. ``Ctrl-C``
    (KeyboardInterrupt) stops after the last finished batch and returns that image. With the
    same key the full render equals :func:`render_pathtrace`.

    Args:
      key: PRNG key (``None``: ``render.seed``).
      progress: show a tqdm bar with the running relative standard error.
      batch_spp: samples per batch, rounded down to a multiple of the chunk that divides the
        chunk count (default: at least 8 batches).
      callback: called as ``callback(image, stats)`` after every batch (numpy image).
      chunk: the canonical sum's group size, as in :func:`render_pathtrace`.

    Returns:
      ``(image, stats)``; ``stats`` has ``compile_s`` (0 when a compiled program was reused),
      ``render_s`` (wall seconds), ``compile_cpu_s`` and ``render_cpu_s`` (process CPU seconds), ``spp_done``, ``rel_stderr`` (RMS over pixels of the standard error of the
      pixel mean, estimated from the spread of the batch means, over the mean pixel value; NaN
      with fewer than two batches), ``rel_stderr_text`` (the same for display:
      ``"n/a (one batch)"`` instead of NaN), ``batches``, ``interrupted``, ``batch_spp`` and
      ``samples_per_s`` (pixel samples per second).
    """
    sp = plan(scene, chunk=chunk)
    key = _default_key(scene, key)
    per_batch = _batch_chunks(sp, batch_spp)
    n_batches = sp.n_chunks // per_batch
    b_spp = per_batch * sp.chunk
    # The batch program reads the settings from the plan; the seed (the key is an argument)
    # and, for the independent sampler, the sample count are left out of the scene's static
    # part so that renders differing only in those share one compiled program.
    generic = scene.replace_render(seed=0, **({"spp": 1} if sp.sampler == "independent" else {}))
    dynamic, static = eqx.partition(generic, eqx.is_array)
    acc = jnp.zeros((sp.height * sp.width, 3), scene.dtype)
    small, large = _bake_split(dynamic)
    compiled, compile_s, compile_cpu_s = _compiled_batch(sp, per_batch, small, large, static, key,
                                                         acc)

    shape = (sp.height, sp.width, 3)
    sum_m = np.zeros(shape)
    sum_m2 = np.zeros(shape)
    done = 0
    interrupted = False
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=sp.spp, unit="spp", desc="pathtrace")
    rel = float("nan")
    t1, c1 = time.perf_counter(), time.process_time()
    try:
        for b in range(n_batches):
            new_acc, batch_sum = compiled(large, key, acc, jnp.int32(b * per_batch))
            m = np.asarray(batch_sum, np.float64).reshape(shape) / b_spp  # waits for the batch
            acc = new_acc
            done += 1
            sum_m += m
            sum_m2 += m * m
            rel = _relative_stderr(sum_m, sum_m2, done)
            if bar is not None:
                bar.update(b_spp)
                bar.set_postfix(rel_err=rel_stderr_text(rel, done))
            if callback is not None:
                callback(np.asarray(acc, np.float64).reshape(shape) / (done * b_spp),
                         {"spp_done": done * b_spp, "rel_stderr": rel})
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if bar is not None:
            bar.close()
    render_s, render_cpu_s = time.perf_counter() - t1, time.process_time() - c1
    spp_done = done * b_spp
    img = acc.reshape(shape) / max(spp_done, 1)
    stats = {
        "compile_s": compile_s, "compile_cpu_s": compile_cpu_s, "render_s": render_s,
        "render_cpu_s": render_cpu_s, "spp_done": spp_done, "rel_stderr": rel,
        "rel_stderr_text": rel_stderr_text(rel, done), "batches": done,
        "interrupted": interrupted, "batch_spp": b_spp,
        "samples_per_s": spp_done * sp.height * sp.width / render_s if render_s > 0 else float("nan"),
    }
    return _finish(scene, img), stats


def rel_stderr_text(rel: float, batches: int) -> str:
    """The running relative standard error for display: ``"n/a (one batch)"`` (or ``"n/a (no
    batch yet)"``) where the spread of batch means cannot estimate it, else 3 digits."""
    if batches < 2:
        return "n/a (one batch)" if batches == 1 else "n/a (no batch yet)"
    return f"{rel:.3g}"


def _relative_stderr(sum_m, sum_m2, n):
    """RMS standard error of the pixel means (from ``n`` batch means) over the mean pixel."""
    if n < 2:
        return float("nan")
    mean = sum_m / n
    var = np.maximum(sum_m2 / n - mean * mean, 0.0) * n / (n - 1)  # of one batch mean
    level = float(np.mean(mean))
    return float(np.sqrt(np.mean(var / n)) / level) if level > 0 else float("nan")


# ----------------------------------------------------------------------------------------------
# Scale-out: samples sharded across devices


def render_pathtrace_sharded(
    scene: Scene, key: PRNGKeyArray | None = None, *, devices=None, chunk: int | None = None,
) -> Float[Array, "H W 3"]:
    """:func:`render_pathtrace` with the samples spread over ``devices`` (default
    ``jax.devices()``) by ``jax.sharding``: a one-axis ``Mesh`` named ``"samples"`` shards the
    axis of sample chunks; every device traces its chunks (work queue) and returns their
    canonical sums, which are then added in chunk order exactly as the single-device render
    adds them, so the image is the same (forward only).
    """
    from jax.sharding import Mesh, NamedSharding
    from jax.sharding import PartitionSpec as P

    sp = plan(scene, chunk=chunk)
    key = _default_key(scene, key)
    devices = list(jax.devices() if devices is None else devices)
    n_dev = len(devices)
    n = sp.n_chunks
    per_dev = -(-n // n_dev)  # chunks beyond n (padding) are traced and dropped
    mesh = Mesh(np.array(devices), ("samples",))
    dynamic, static = eqx.partition(scene, eqx.is_array)

    def local(dynamic, key, first):
        sc = eqx.combine(dynamic, static)
        x = _queue_samples(sc, sp, key, first[0] * sp.chunk, per_dev * sp.chunk)
        return _chunk_sums(x, sp.chunk)

    # check_vma=False: each device's loops start from replicated zeros and become per-device
    # values, which is what is intended (every device owns its chunks).
    sharded = jax.shard_map(local, mesh=mesh, in_specs=(P(), P(), P("samples")), out_specs=P("samples"),
                            check_vma=False)

    @jax.jit
    def run(dynamic, key, firsts):
        sums = sharded(dynamic, key, firsts)[:n]
        return _fold(jnp.zeros(sums.shape[1:], sums.dtype), sums)

    firsts = jax.device_put(jnp.arange(n_dev, dtype=jnp.int32) * per_dev, NamedSharding(mesh, P("samples")))
    acc = run(dynamic, key, firsts).reshape(sp.height, sp.width, 3)
    return _finish(scene, acc / sp.spp)

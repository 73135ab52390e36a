"""Lights: every kind of light is one class here, with what each method of rendering asks of it.

:class:`AbstractLight` is the extension point. A light answers

* ``incidence(p)``: the course Phong model's ``(wi, distance, atten)`` at points ``p``
  (raster, soft, Whitted; :func:`jaxgfx.shading.phong`), and ``ambient()``, its share of the
  ambient intensity ``Ia``;
* ``sample(p, here, u)``: one sample of its light at ``p`` for next-event estimation (path and
  distribution tracing), a :class:`LightSample`;
* ``pdf_hit(...)``: the solid-angle density with which ``sample`` would have chosen a direction
  that a BSDF-sampled ray found it along (0 for delta lights, which no ray can hit), for MIS.

The scene's lights (:class:`PointLight`, :class:`DirectionalLight`, :class:`AmbientLight`) are
pytrees of the scene (:mod:`jaxgfx.scene`); the *area lights* (:class:`SphereEmitter`,
:class:`PlaneEmitter`, :class:`MeshEmitter`) are built by the tracers from the objects whose
material has emission. A new light type is one subclass here plus its entry in the scene loader.
"""

from __future__ import annotations

from typing import ClassVar, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .. import sampling as S
from .vec import V3, safe_unit, sel

__all__ = ["LightSample", "AbstractLight", "PointLight", "DirectionalLight", "AmbientLight",
           "AbstractEmitter", "SphereEmitter", "PlaneEmitter", "MeshEmitter", "sample_one", "pdf_hit_any", "power_heuristic"]


class LightSample(NamedTuple):
    """One light sample seen from a point. Its contribution before the BSDF and the cosine is
    ``colour * scale``: ``colour`` the emitted radiance (area lights), intensity (point) or
    irradiance (directional), ``scale`` the geometric part (1 / pdf for area lights, 1 / d^2 for
    point lights); ``pdf`` the solid-angle density (0 for delta lights)."""

    wi: V3
    dist: Array
    colour: V3
    scale: Array
    pdf: Array
    delta: bool


class AbstractLight(eqx.Module):
    """A light. ``delta`` lights (points, directions) are sampled only by next-event
    estimation; ``in_pathtrace = False`` lights (ambient) are ignored by the physical tracers.
    Every light has a static ``cast_shadows`` field (shadow rays / shadow maps for it)."""

    delta: ClassVar[bool] = True
    in_pathtrace: ClassVar[bool] = True
    # The rasterizer's shadow map for a light that casts shadows: "point" (a cube map around
    # ``self.position``), "directional" (an orthographic map along ``self.direction``), or None
    # (shadow rays only: the raster methods refuse ``cast_shadows`` for it).
    shadow_map: ClassVar[str | None] = None

    def ambient(self):
        """This light's share of the ambient intensity ``Ia`` (course Phong), or None."""
        return None

    def incidence(self, p: V3) -> tuple[V3, Array, Array]:
        """Course Phong: ``(wi, distance, atten)`` from the points ``p`` to the light."""
        raise TypeError(f"{type(self).__name__} does not light the course Phong model directly")

    def sample(self, p: V3, here, u) -> LightSample:
        """A sample seen from ``p`` (on object ``here``) with the numbers ``u = (u0, u1,
        u_sub)`` in [0, 1)."""
        raise TypeError(f"{type(self).__name__} is not sampled by the path tracer")

    def pdf_hit(self, prev_p: V3, prev_obj, hit_obj, dist2, inv_cos):
        """Solid-angle density of ``sample`` at ``prev_p`` for the direction that hit object
        ``hit_obj`` at squared distance ``dist2`` and ``1 / |cos|`` there; 0 where it is not
        this light. Delta lights are never hit."""
        return None


def _towards(to: V3):
    """``(unit direction, distance, 1 / distance^2)`` of the vector ``to``; 0s for ``to = 0``."""
    d2 = to.dot(to)
    ok = d2 > 0
    inv = jnp.where(ok, jax.lax.rsqrt(jnp.where(ok, d2, 1.0)), 0.0)
    return to.scale(inv), d2 * inv, inv * inv


class PointLight(AbstractLight):
    """Isotropic point light with intensity ``color`` (W/sr in ``pathtrace``)."""

    position: Float[Array, "3"]
    color: Float[Array, "3"]
    falloff: str = eqx.field(static=True, default="none")  # "none" | "inverse_square"
    cast_shadows: bool = eqx.field(static=True, default=False)
    shadow_map: ClassVar[str | None] = "point"

    def incidence(self, p: V3):
        wi, dist, inv_d2 = _towards(V3.of(self.position) - p)
        if self.falloff == "inverse_square":
            # A light exactly on the surface has infinite irradiance; clamp to the largest float
            # rather than produce inf * 0 = nan further down.
            big = jnp.finfo(p.x.dtype).max
            atten = jnp.where(dist > 0, jnp.minimum(inv_d2, big), big)
        else:
            atten = jnp.ones_like(dist)
        return wi, dist, atten

    def sample(self, p: V3, here, u) -> LightSample:
        # Physical reading: always inverse-square.
        wi, dist, inv_d2 = _towards(V3.of(self.position) - p)
        return LightSample(wi, dist, V3.of(self.color), inv_d2, jnp.zeros((), p.x.dtype), True)


class DirectionalLight(AbstractLight):
    """Light from infinitely far away; ``direction`` points from the light towards the scene."""

    direction: Float[Array, "3"]
    color: Float[Array, "3"]
    cast_shadows: bool = eqx.field(static=True, default=False)
    falloff: str = eqx.field(static=True, default="none")
    shadow_map: ClassVar[str | None] = "directional"

    def incidence(self, p: V3):
        dtype = p.x.dtype
        return -V3.of(self.direction), jnp.asarray(jnp.inf, dtype), jnp.ones((), dtype)

    def sample(self, p: V3, here, u) -> LightSample:
        dtype = p.x.dtype
        return LightSample(-V3.of(self.direction), jnp.asarray(jnp.inf, dtype), V3.of(self.color),
                           jnp.ones((), dtype), jnp.zeros((), dtype), True)


class AmbientLight(AbstractLight):
    """Constant ambient light Ia (course Phong only)."""

    color: Float[Array, "3"]
    cast_shadows: bool = eqx.field(static=True, default=False)
    in_pathtrace: ClassVar[bool] = False

    def ambient(self):
        return self.color


# ----------------------------------------------------------------------------------------------
# Area lights: objects with emission


def _area_sample(q: V3, nrm_at_q: V3, p: V3, area, radiance: V3) -> LightSample:
    """A point ``q`` drawn uniformly by area (total ``area``) seen from ``p``, as a solid-angle
    sample: pdf = d^2 / (area |cos_l|)."""
    wi, dist, _ = _towards(q - p)
    d2 = dist * dist
    cos_l = jnp.abs(nrm_at_q.dot(wi))
    good = (dist > 0) & (cos_l > 0)
    pdf = jnp.where(good, d2 / (area * jnp.where(good, cos_l, 1.0)), 0.0)
    return LightSample(wi, dist, radiance, jnp.where(pdf > 0, 1.0 / jnp.where(pdf > 0, pdf, 1.0), 0.0),
                       pdf, False)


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


class AbstractEmitter(AbstractLight):
    """An object whose material has emission, as a light: emitted ``radiance`` and the global
    object id ``obj`` (:mod:`jaxgfx._core.layout`) of the surface it samples. Built by the
    tracers, keyword arguments only; area lights always cast shadows."""

    radiance: Float[Array, "3"]
    obj: int = eqx.field(static=True)
    cast_shadows: ClassVar[bool] = True
    delta: ClassVar[bool] = False


class SphereEmitter(AbstractEmitter):
    """An emissive sphere: sampled uniformly in the cone of directions it subtends from
    outside, by area from inside or on it (Shirley et al. 1996)."""

    center: Float[Array, "3"]
    radius: Float[Array, ""]

    def sample(self, p: V3, here, u) -> LightSample:
        u0, u1, _ = u
        c, r = V3.of(self.center), self.radius
        inside, omc = _sphere_cone(c, r, p, here == self.obj)
        oc = c - p
        # Outside: uniform in the subtended cone (the first hit along it is on the sphere).
        axis = safe_unit(oc)
        wi_c = V3(*S.to_world_xyz(*S.cone_xyz(u0, u1, omc), *axis))
        b = oc.dot(wi_c)
        hv = oc - wi_c.scale(b)
        dist_c = b - jnp.sqrt(jnp.maximum(r * r - hv.dot(hv), 0.0))
        pdf_c = S.cone_pdf(omc)
        # Inside or on it: uniform by area, converted to solid angle.
        unit = V3(*S.uniform_sphere_xyz(u0, u1))
        by_area = _area_sample(c + unit.scale(r), unit, p, 4 * np.pi * r * r, V3.of(self.radiance))
        pdf = jnp.where(inside, by_area.pdf, pdf_c)
        return LightSample(sel(inside, by_area.wi, wi_c), jnp.where(inside, by_area.dist, dist_c),
                           V3.of(self.radiance), jnp.where(pdf > 0, 1.0 / jnp.where(pdf > 0, pdf, 1.0), 0.0),
                           pdf, False)

    def pdf_hit(self, prev_p: V3, prev_obj, hit_obj, dist2, inv_cos):
        r = self.radius
        inside, omc = _sphere_cone(V3.of(self.center), r, prev_p, prev_obj == self.obj)
        pa = dist2 * inv_cos / (4 * np.pi * r * r)
        return jnp.where(hit_obj == self.obj, jnp.where(inside, pa, S.cone_pdf(omc)), 0.0)


class PlaneEmitter(AbstractEmitter):
    """An emissive bounded plane (a square of half-extent ``size``), sampled by area."""

    point: Float[Array, "3"]
    normal: Float[Array, "3"]
    tangent: Float[Array, "3"]
    size: Float[Array, ""]

    def sample(self, p: V3, here, u) -> LightSample:
        u0, u1, _ = u
        pt, nrm, tan, s = V3.of(self.point), V3.of(self.normal), V3.of(self.tangent), self.size
        q = pt + tan.scale((2 * u0 - 1) * s) + nrm.cross(tan).scale((2 * u1 - 1) * s)
        return _area_sample(q, nrm, p, 4 * s * s, V3.of(self.radiance))

    def pdf_hit(self, prev_p: V3, prev_obj, hit_obj, dist2, inv_cos):
        s = self.size
        return jnp.where(hit_obj == self.obj, dist2 * inv_cos / (4 * s * s), 0.0)


class MeshEmitter(AbstractEmitter):
    """An emissive mesh: a triangle chosen in proportion to its area (a CDF over the areas),
    then a point uniform on it, so the whole mesh is sampled uniformly by area."""

    triangles: Float[Array, "tris 3 3"]
    cdf: Float[Array, " tris"]  # cumulative area fractions, last entry 1
    area: Float[Array, ""]

    @staticmethod
    def of(triangles, radiance, obj: int) -> MeshEmitter:
        e1, e2 = triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]
        areas = 0.5 * jnp.sqrt(jnp.sum(jnp.cross(e1, e2) ** 2, -1))
        total = jnp.sum(areas)
        cdf = jnp.cumsum(jax.lax.stop_gradient(areas)) / jax.lax.stop_gradient(total)
        return MeshEmitter(radiance=radiance, obj=obj, triangles=triangles, cdf=cdf, area=total)

    def sample(self, p: V3, here, u) -> LightSample:
        u0, u1, u_sub = u
        n_tri = self.triangles.shape[0]
        k = jnp.clip(jnp.searchsorted(self.cdf, u_sub, side="right"), 0, n_tri - 1)
        tri = self.triangles[k]
        v0, v1, v2 = V3.of(tri[..., 0, :]), V3.of(tri[..., 1, :]), V3.of(tri[..., 2, :])
        # Uniform on the triangle: barycentrics (1 - sqrt(u0), sqrt(u0)(1 - u1), sqrt(u0) u1).
        su = jnp.sqrt(u0)
        q = v0.scale(1.0 - su) + v1.scale(su * (1.0 - u1)) + v2.scale(su * u1)
        nrm = safe_unit((v1 - v0).cross(v2 - v0))
        return _area_sample(q, nrm, p, self.area, V3.of(self.radiance))

    def pdf_hit(self, prev_p: V3, prev_obj, hit_obj, dist2, inv_cos):
        return jnp.where(hit_obj == self.obj, dist2 * inv_cos / self.area, 0.0)


# ----------------------------------------------------------------------------------------------
# Choosing one light


def sample_one(lights: tuple, u, p: V3, here) -> LightSample:
    """One of ``lights`` chosen uniformly with ``u[2]`` (rescaled to [0, 1) for the light's own
    use), sampled with ``u[0], u[1]``. The colour carries the number of lights and the pdf the
    choice, so ``colour * scale`` is the estimate of the sum over all lights."""
    u0, u1, u_choice = u[0], u[1], u[2]
    k = len(lights)
    if k == 1:
        s = lights[0].sample(p, here, (u0, u1, u_choice))
        return s._replace(delta=jnp.asarray(s.delta))
    scaled = u_choice * k
    choice = jnp.minimum(scaled.astype(jnp.int32), k - 1)
    u_sub = jnp.clip(scaled - choice, 0.0, 1.0 - jnp.finfo(scaled.dtype).epsneg)
    cands = [lt.sample(p, here, (u0, u1, u_sub)) for lt in lights]
    out = cands[0]._replace(delta=jnp.asarray(cands[0].delta))
    for j, c in enumerate(cands[1:], start=1):
        take = choice == j
        out = LightSample(sel(take, c.wi, out.wi), jnp.where(take, c.dist, out.dist), sel(take, c.colour, out.colour),
                          jnp.where(take, c.scale, out.scale), jnp.where(take, c.pdf, out.pdf),
                          jnp.where(take, c.delta, out.delta))
    return out._replace(colour=out.colour.scale(float(k)), pdf=out.pdf * (1.0 / k))


def pdf_hit_any(lights: tuple, prev_p: V3, prev_obj, hit_obj, x: V3, ng: V3, d: V3):
    """The density (solid angle, including the uniform choice) with which :func:`sample_one`
    at ``prev_p`` would have chosen direction ``d`` that reached ``x`` (geometric normal ``ng``)
    on object ``hit_obj``; 0 if no sampled light is there. It repeats the sampling code's
    geometry exactly (same point, same inside rule), as MIS requires."""
    to = x - prev_p
    dist2 = to.dot(to)
    cos_l = jnp.abs(ng.dot(d))
    inv_cos = 1.0 / jnp.where(cos_l > 0, cos_l, 1.0)
    pdf = jnp.zeros((), x.x.dtype)
    for lt in lights:
        p = lt.pdf_hit(prev_p, prev_obj, hit_obj, dist2, inv_cos)
        if p is not None:
            pdf = pdf + p  # objects are distinct, so at most one term is non-zero
    return pdf * (1.0 / len(lights))


def power_heuristic(a, b):
    """Veach and Guibas (1995), exponent 2: ``a^2 / (a^2 + b^2)``, 0 where both are 0.

    Both densities are divided by the larger first: an area light seen edge-on from a far
    point has a solid-angle pdf ``d^2 / (A cos)`` above 1e19, whose square overflows float32
    (inf / inf = NaN, which then poisons the pixel). Infinite densities count as the largest
    finite one."""
    big = jnp.finfo(jnp.result_type(a, b)).max
    a, b = jnp.minimum(a, big), jnp.minimum(b, big)
    m = jnp.maximum(a, b)
    ok = m > 0
    r = jnp.minimum(a, b) / jnp.where(ok, m, 1.0)  # in [0, 1]
    r2 = r * r
    return jnp.where(ok, jnp.where(a >= b, 1.0, r2) / (1.0 + r2), 0.0)

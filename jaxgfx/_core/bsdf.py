"""Materials and the BSDF of the physically based tracers (path and distribution tracing).

The physical reading of a material's keys: ``diffuse`` a Lambertian albedo (BRDF ``Cd / pi``),
``specular`` and ``shininess`` a normalised Phong lobe ``Cs (f+2)/(2 pi) max(0, wr . wi)^f``
(Lafortune and Willems 1994), ``mirror`` a perfect mirror, ``transmission`` a smooth
dielectric of index ``ior`` with exact (unpolarised) Fresnel, ``emission`` emitted radiance.

The BSDF's non-delta part is a list of *lobes*, each a colour times a scalar
(:func:`smooth_lobes`): evaluation, light sampling and the derivatives all read that one list,
so a new term is one entry there plus its sampling strategy in :func:`scatter`. The course
Phong model of the other methods is :func:`jaxgfx.shading.phong`.

A hit's material is chosen by a chain of selects over the materials in use (few), with the
constants each material needs for sampling (lobe probabilities) computed once per material.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from .. import sampling as S
from .._safe import safe_pow
from ..world import World
from .intersect import facing, offset
from .layout import Layout
from .vec import V3, no_share, reflect, safe_unit, sel, zero3

__all__ = ["Mat", "material_consts", "material_at", "smooth_lobes", "eval_smooth", "pdf_smooth",
           "fresnel_dielectric", "Scatter", "scatter"]


class Mat(NamedTuple):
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


def material_consts(lay: Layout, world: World, m: int) -> Mat:
    mt, terms = world.materials, lay.terms
    dtype = mt.diffuse.dtype
    zero = jnp.zeros((), dtype)
    z3 = zero3(dtype)
    diffuse = V3.of(mt.diffuse[m]) if "diffuse" in terms else z3
    specular = V3.of(mt.specular[m]) if "specular" in terms else z3
    mirror = V3.of(mt.mirror[m]) if "mirror" in terms else z3
    trans = V3.of(mt.transmission[m]) if "transmission" in terms else z3
    w_d, w_s, w_m, w_t = diffuse.mean(), specular.mean(), mirror.mean(), trans.mean()
    total = w_d + w_s + w_m + w_t
    inv = jnp.where(total > 0, 1.0 / jnp.where(total > 0, total, 1.0), 0.0)
    smooth = w_d + w_s
    return Mat(
        emission=V3.of(mt.emission[m]) if "emission" in terms else z3,
        diffuse=diffuse, specular=specular, shininess=mt.shininess[m] if "specular" in terms else zero,
        mirror=mirror, transmission=trans, ior=mt.ior[m],
        p_smooth=smooth * inv, p_mirror=w_m * inv, p_trans=w_t * inv,
        q_diffuse=jnp.where(smooth > 0, w_d / jnp.where(smooth > 0, smooth, 1.0), 1.0),
    )


def material_at(lay: Layout, consts: dict, obj) -> Mat:
    """The material of object ``obj`` (any object id; misses get the first material)."""
    mats = lay.materials
    out = consts[mats[0]]
    if len(mats) == 1:
        return out
    mat_idx = jnp.int32(lay.object_material[0])
    for j, m in enumerate(lay.object_material[1:], start=1):
        mat_idx = jnp.where(obj == j, jnp.int32(m), mat_idx)
    for m in mats[1:]:
        out = jax.tree.map(lambda a, b, m=m: jnp.where(mat_idx == m, a, b), consts[m], out)
    return out


def smooth_lobes(terms, mat: Mat, n: V3, wo: V3, wi: V3) -> tuple:
    """The non-delta lobes at ``(wi, wo)`` as pairs ``(colour, scalar)`` whose products sum to
    ``f_s(wi, wo)`` above the surface: ``(Cd, 1/pi)`` and ``(Cs, (f+2)/(2 pi) max(0, wr.wi)^f)``.
    Kept apart so that a caller can fold one scalar per lobe (computed once) into colours."""
    pairs = []
    if "diffuse" in terms:
        pairs.append((mat.diffuse, jnp.asarray(1.0 / np.pi, n.x.dtype)))
    if "specular" in terms:
        e = mat.shininess
        # max(0, wr.wi)^f is 0 where wr.wi <= 0 for every f, 0 included (the normalisation
        # (f + 2) / (2 pi) and the lobe sampler are those of the hemisphere around wr); the
        # course Phong model of shading.py keeps 0^0 = 1 instead.
        c = reflect(wo, n).dot(wi)
        pairs.append((mat.specular, jnp.where(c > 0, (e + 2.0) * (1.0 / (2 * np.pi)) * safe_pow(c, e), 0.0)))
    return tuple(pairs)


def eval_smooth(terms, mat: Mat, n: V3, wo: V3, wi: V3) -> V3:
    """``f_s(wi, wo)`` of the non-delta lobes (reflection only: 0 below the surface)."""
    f = zero3(n.x.dtype)
    for colour, scalar in smooth_lobes(terms, mat, n, wo, wi):
        f = f + colour.scale(scalar)
    return f.scale(jnp.where(n.dot(wi) > 0, 1.0, 0.0))


def pdf_smooth(estimator, terms, mat: Mat, n: V3, wo: V3, wi: V3):
    """Density (solid angle) of the non-delta sampling strategy, given that it was chosen."""
    cos_i = n.dot(wi)
    if estimator == "uniform":
        return S.uniform_hemisphere_pdf(cos_i)
    if estimator == "cosine" or "specular" not in terms:
        return S.cosine_hemisphere_pdf(cos_i)
    p_spec = S.phong_lobe_pdf(reflect(wo, n).dot(wi), mat.shininess)
    p = mat.q_diffuse * S.cosine_hemisphere_pdf(cos_i) + (1.0 - mat.q_diffuse) * p_spec
    return jnp.where(cos_i > 0, p, 0.0)


def fresnel_dielectric(cos_i, eta):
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


class Scatter(NamedTuple):
    origin: V3
    direction: V3
    weight: V3  # f cos / pdf, or the delta lobe's weight over its probability
    pdf: Array  # solid-angle density for MIS (0 for delta lobes)
    delta: Array
    ok: Array


def scatter(estimator, terms, mat: Mat, u, p: V3, n: V3, ng: V3, d: V3, *, share=no_share) -> Scatter:
    """Sample the next direction at ``p`` (shading normal ``n`` faced against ``d``, geometric
    normal ``ng`` as it is, incoming direction ``d``).

    ``u`` = (two numbers for the direction, the lobe choice, the Fresnel choice). Origins are
    offset along the geometric normal, on the side the new ray leaves to."""
    dtype = p.x.dtype
    wo = -d
    u0, u1, u_lobe, u_fresnel = u
    ok = (mat.p_smooth + mat.p_mirror + mat.p_trans) > 0
    ngf = facing(ng, d)
    p_off = offset(p, ngf)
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
            wr = reflect(wo, n)
            wi_s = V3(*S.to_world_xyz(*S.phong_lobe_xyz(u0, u1, mat.shininess), *wr))
            wi = sel(u_sub < mat.q_diffuse, wi_d, wi_s)
        cos_i = n.dot(wi)
        pdf = mat.p_smooth * pdf_smooth(estimator, terms, mat, n, wo, wi)
        f = eval_smooth(terms, mat, n, wo, wi)
        good = (cos_i > 0) & (pdf > 0)
        (w,) = share(jnp.where(good, cos_i / jnp.where(good, pdf, 1.0), 0.0))
        weight = f.scale(w)
        out = Scatter(p_off, wi, weight, jnp.where(good, pdf, 0.0), false, ok & good)
        if not has_delta:
            return out
    else:
        out = Scatter(p_off, n, zero3(dtype), zero, false, false)
    choose_smooth = u_lobe < mat.p_smooth
    if "mirror" in terms:
        take = ~choose_smooth & (u_lobe < mat.p_smooth + mat.p_mirror)
        wm = mat.mirror.scale(1.0 / jnp.where(mat.p_mirror > 0, mat.p_mirror, 1.0))
        mirror = Scatter(p_off, reflect(wo, n), wm, zero, jnp.asarray(True), ok)
        out = jax.tree.map(lambda a, b: jnp.where(take, a, b), mirror, out)
    if "transmission" in terms:
        take = u_lobe >= mat.p_smooth + mat.p_mirror
        entering = ng.dot(d) < 0
        eta = jnp.where(entering, 1.0 / mat.ior, mat.ior)  # n_from / n_to along the camera path
        cos_i = jnp.abs(n.dot(wo))
        fr, cos_t = fresnel_dielectric(cos_i, eta)
        refl = u_fresnel < fr
        wt = safe_unit(d.scale(eta) + n.scale(eta * cos_i - cos_t))  # Snell, n faces wo
        # Radiance is compressed by (n_from/n_to)^2 on refraction (pbrt 3rd ed., 8.2.3).
        scale = jnp.where(refl, 1.0, eta * eta) / jnp.where(mat.p_trans > 0, mat.p_trans, 1.0)
        origin = sel(refl, p_off, offset(p, -ngf))
        trans = Scatter(origin, sel(refl, reflect(wo, n), wt), mat.transmission.scale(scale),
                        zero, jnp.asarray(True), ok)
        out = jax.tree.map(lambda a, b: jnp.where(take, a, b), trans, out)
    return out

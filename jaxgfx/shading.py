"""The course Phong model (Phong 1975; exam answers 1, lecture notes 2.2), as docs/scene-format.md states it:

    C = Ce + Ca * Ia + sum_lights I * vis * atten * (Cd max(0, n.wi) + Cs max(0, v.wr)^f)

``wi`` points from the surface to the light, ``wr = 2 (n.wi) n - wi`` is its mirror direction,
``v`` points to the viewer, the specular term is 0 where ``n.wi <= 0``, ``Ia`` is the sum of the
ambient lights' colours or (1, 1, 1) when the scene has none, and ``atten`` is 1 or 1/d^2.

All functions broadcast over leading dimensions: one call shades a whole image.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax.numpy as jnp
from jaxtyping import Array, Float

from ._core.vec import V3
from ._safe import axis_sum, safe_normalize, safe_pow
from .scene._types import Material

__all__ = [
    "reflect",
    "refract",
    "face_forward",
    "ambient_intensity",
    "light_direction",
    "phong",
    "phong_terms",
    "BLACK_RUBBER",
    "GLOSSY_PLASTIC",
    "material_preset",
]

Vec = Float[Array, "... 3"]


def _dot(a: Array, b: Array) -> Array:
    return axis_sum(a * b, axis=-1)


def reflect(w: Vec, n: Vec) -> Vec:
    """Mirror ``w`` (pointing away from the surface) about the unit normal: ``2 (n.w) n - w``."""
    return 2.0 * _dot(n, w)[..., None] * n - w


def refract(d: Vec, n: Vec, eta: Float[Array, "..."]) -> tuple[Vec, Float[Array, "..."]]:
    """Refract the incoming direction ``d`` (towards the surface) through unit normal ``n``
    facing against ``d``, with ``eta = n_from / n_to`` (Snell's law).

    Returns the refracted direction and a boolean-like mask that is 0 on total internal
    reflection (where the direction returned is the mirror direction instead), from the
    critical angle on (``sin^2 t >= 1``, where the Fresnel reflectance is 1, as
    ``fresnel_dielectric`` of the path tracer has it).
    """
    # A Python float eta (the usual 1 / 1.5) has no ``[..., None]``.
    eta = jnp.asarray(eta, jnp.result_type(d, float))
    cos_i = -_dot(n, d)
    sin2_t = eta**2 * jnp.maximum(0.0, 1.0 - cos_i**2)
    tir = sin2_t >= 1.0
    cos_t = jnp.sqrt(jnp.maximum(0.0, 1.0 - jnp.where(tir, 0.0, sin2_t)))
    t = eta[..., None] * d + (eta * cos_i - cos_t)[..., None] * n
    mirror = d + 2.0 * cos_i[..., None] * n
    return jnp.where(tir[..., None], mirror, safe_normalize(t)), (~tir).astype(d.dtype)


def face_forward(n: Vec, v: Vec) -> Vec:
    """Two-sided surfaces: flip ``n`` so that it faces ``v`` (the direction to the viewer)."""
    return jnp.where((_dot(n, v) < 0)[..., None], -n, n)


def ambient_intensity(lights: Sequence, dtype=jnp.float32) -> Float[Array, "3"]:
    """Ia: the sum of ambient lights' colours, (1, 1, 1) when the scene has none."""
    amb = [lt.ambient() for lt in lights if lt.ambient() is not None]
    if not amb:
        return jnp.ones(3, dtype)
    return sum(amb[1:], amb[0])


def light_direction(light, p: Vec) -> tuple[Vec, Float[Array, "..."], Float[Array, "..."]]:
    """``(wi, distance, atten)`` from surface points ``p`` to ``light``: the light's own
    ``incidence`` (:mod:`jaxgfx._core.lights`), broadcast to the points."""
    wi, dist, atten = light.incidence(V3.of(p))
    shape = p.shape[:-1]
    return (jnp.broadcast_to(wi.stack(), p.shape), jnp.broadcast_to(dist, shape).astype(p.dtype),
            jnp.broadcast_to(atten, shape).astype(p.dtype))


def phong_terms(
    mat: Material, n: Vec, v: Vec, wi: Vec
) -> tuple[Float[Array, "... 3"], Float[Array, "... 3"]]:
    """The diffuse and specular parts ``(Cd max(0, n.wi), Cs max(0, v.wr)^f [n.wi > 0])`` for
    one light direction. ``mat.terms`` (static) decides which parts are computed at all."""
    ndotl = _dot(n, wi)
    lit = ndotl > 0
    zero = jnp.zeros(n.shape[:-1] + (3,), n.dtype)
    diffuse = mat.diffuse * jnp.maximum(ndotl, 0.0)[..., None] if "diffuse" in mat.terms else zero
    if "specular" in mat.terms:
        wr = reflect(wi, n)
        spec = safe_pow(_dot(v, wr), mat.shininess)
        specular = mat.specular * jnp.where(lit, spec, 0.0)[..., None]
    else:
        specular = zero
    return diffuse, specular


def phong(
    mat: Material,
    p: Vec,
    n: Vec,
    v: Vec,
    lights: Sequence,
    *,
    visibility: Sequence[Float[Array, "..."] | None] | None = None,
) -> Float[Array, "... 3"]:
    """Course Phong colour at points ``p`` with unit normals ``n`` and unit view vectors ``v``.

    Args:
      mat: material with arrays broadcastable to ``p[..., :1]`` (e.g. from ``MaterialTable.at``).
      lights: the scene's lights; ambient lights only contribute to Ia.
      visibility: one array per light (shadow term in [0, 1]) or ``None`` for fully visible.
    """
    n = face_forward(n, v)
    dtype = p.dtype
    out = jnp.zeros(p.shape[:-1] + (3,), dtype)
    if "emission" in mat.terms:
        out = out + mat.emission
    if "ambient" in mat.terms:
        out = out + mat.ambient * ambient_intensity(lights, dtype)
    for k, light in enumerate(lights):
        if light.ambient() is not None:
            continue
        wi, _, atten = light_direction(light, p)
        diffuse, specular = phong_terms(mat, n, v, wi)
        weight = atten
        if visibility is not None and visibility[k] is not None:
            weight = weight * visibility[k]
        out = out + light.color * weight[..., None] * (diffuse + specular)
    return out


# Exam answers 1: black rubber has no emission, ambient, diffuse or specular colour and a low
# exponent (f < 10); glossy plastic has a coloured diffuse term, a white specular Cs = (1,1,1)
# (ks <= 1) and an exponent between 10 and 100.
def _material(**kw) -> Material:
    base = dict(emission=[0, 0, 0], ambient=[0, 0, 0], diffuse=[0, 0, 0], specular=[0, 0, 0],
                shininess=1.0, mirror=[0, 0, 0], transmission=[0, 0, 0], ior=1.5)
    base.update(kw)
    arrays = {k: jnp.asarray(v, jnp.float32) for k, v in base.items()}
    terms = frozenset(k for k in ("emission", "ambient", "diffuse", "specular", "mirror", "transmission")
                      if bool(jnp.any(arrays[k] > 0)))
    return Material(**arrays, terms=terms)


BLACK_RUBBER = dict(emission=[0, 0, 0], ambient=[0, 0, 0], diffuse=[0, 0, 0], specular=[0, 0, 0],
                    shininess=1.0)
GLOSSY_PLASTIC = dict(emission=[0, 0, 0], ambient=[0, 0, 0], diffuse=[0.8, 0.1, 0.1],
                      specular=[1.0, 1.0, 1.0], shininess=50.0)


def material_preset(name: str, *, diffuse=None) -> Material:
    """``"black_rubber"`` or ``"glossy_plastic"`` (optionally with another plastic colour)."""
    presets = {"black_rubber": BLACK_RUBBER, "glossy_plastic": GLOSSY_PLASTIC}
    if name not in presets:
        raise ValueError(f"material_preset: unknown name {name!r}; choose one of {sorted(presets)}")
    kw = dict(presets[name])
    if diffuse is not None:
        if name != "glossy_plastic":
            raise ValueError("material_preset: only glossy_plastic takes a diffuse colour")
        kw["diffuse"] = diffuse
    return _material(**kw)

"""Tests of exercise 06 (Phong); references from :mod:`jaxgfx.shading` and the seed-sphere scene."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from ... import camera as Cam
from ... import shading as S
from ...scene import load_scene
from ...scene._types import Material, PointLight
from .. import _refs
from . import _quiz
from ._case import Case, arr, call, f32, f64, unit

MODULE = "06_phong"
REFERENCE = "jaxgfx.shading (reflect, phong); seed sphere: jaxgfx.scenes seed-sphere + jaxgfx.camera.camera_rays"

ALL_TERMS = frozenset({"emission", "ambient", "diffuse", "specular"})


def _material(ce, ca, cd, cs, f) -> Material:
    z = jnp.zeros(3, jnp.float64)
    return Material(emission=jnp.asarray(ce), ambient=jnp.asarray(ca), diffuse=jnp.asarray(cd),
                    specular=jnp.asarray(cs), shininess=jnp.asarray(f), mirror=z, transmission=z,
                    ior=jnp.asarray(1.5), terms=ALL_TERMS)


def _lib_phong(p, n, eye, light, color, ce, ca, cd, cs, f) -> np.ndarray:
    """The library's course Phong for one point light (no falloff), unit vectors as it expects."""
    p, n, eye, light, color = (f64(x) for x in (p, n, eye, light, color))
    nn = n / np.linalg.norm(n)
    v = (eye - p) / np.linalg.norm(eye - p)
    mat = _material(*(f64(x) for x in (ce, ca, cd, cs, f)))
    lights = (PointLight(position=jnp.asarray(light), color=jnp.asarray(color)),)
    return arr(S.phong(mat, jnp.asarray(p), jnp.asarray(nn), jnp.asarray(v), lights))


def _random_config(rng, *, backlit=False, scale_n=1.0):
    n = unit(rng)
    p = rng.uniform(-1, 1, 3)
    tangent = unit(rng)
    tangent -= (tangent @ n) * n
    tangent /= np.linalg.norm(tangent)
    eye = p + (0.3 + rng.uniform()) * n * 4 + tangent * rng.uniform(-2, 2)
    side = -1.0 if backlit else 1.0
    light = p + side * n * rng.uniform(0.5, 3) + unit(rng) * rng.uniform(0, 1)
    if (light - p) @ n * side <= 0.05:
        light = p + side * n * 2.0
    mat = [rng.uniform(0, 0.3, 3), rng.uniform(0, 0.3, 3), rng.uniform(0, 1, 3), rng.uniform(0, 1, 3),
           float(rng.uniform(1, 60))]
    color = rng.uniform(0.2, 1.5, 3)
    args = [f32(p), f32(n * scale_n), f32(eye), f32(light), f32(color)]
    kw = dict(zip(("emission", "ambient", "diffuse", "specular"), (f32(m) for m in mat[:4]), strict=True))
    kw["shininess"] = f32(mat[4])
    return args, kw


def _case_list(rng, k, **opts):
    calls, exp = [], []
    for _ in range(k):
        args, kw = _random_config(rng, **opts)
        calls.append(call(*args, **kw))
        exp.append(_lib_phong(*args, kw["emission"], kw["ambient"], kw["diffuse"], kw["specular"],
                              kw["shininess"]))
    return calls, exp


def build(rng: np.random.Generator, *, hidden: bool, seed: int) -> list[Case]:
    cases = []
    ws, ns = f32(unit(rng, 6)), f32(unit(rng, 6))
    cases.append(Case(
        "reflect.values", "reflect", 1.0, [call(w, n) for w, n in zip(ws, ns, strict=True)],
        [arr(S.reflect(f64(w), f64(n))) for w, n in zip(ws, ns, strict=True)],
        {"kind": "allclose", "atol": 2e-6, "partial": True}, forbid=("jaxgfx.shading.reflect",),
        description="mirror direction 2 (n . w) n - w",
    ))
    forbid = ("jaxgfx.shading.phong", "jaxgfx.shading.phong_terms")
    # Colours <= 0.6 + 1.5 * 2: the specular power x^f (f <= 60) has relative error ~f ulp of x:
    # 60 * 1.2e-7 * 3.6 ~ 3e-5; normalisations add a few ulp. 1e-4 absolute.
    calls, exp = _case_list(rng, 8)
    cases.append(Case("phong.values", "phong", 3.0, calls, exp,
                      {"kind": "allclose", "atol": 1e-4, "partial": True}, forbid=forbid,
                      description="the course Phong model at random points, lights and materials"))
    calls, exp = _case_list(rng, 4, backlit=True)
    cases.append(Case("phong.backlit", "phong", 1.0, calls, exp, {"kind": "allclose", "atol": 1e-4},
                      forbid=forbid, description="light behind the surface: only Ce + Ca remain (clamp n . l)"))
    calls, exp = _case_list(rng, 4, scale_n=3.7)
    cases.append(Case("phong.unnormalised", "phong", 1.5, calls, exp, {"kind": "allclose", "atol": 1e-4},
                      forbid=forbid, description="normals of length 3.7 must be normalised first"))
    # Grazing light: exactly in the tangent plane (n . wi = 0 up to rounding).
    calls, exp = [], []
    for _ in range(3):
        args, kw = _random_config(rng)
        p, n = f64(args[0]), f64(args[1])
        t = unit(rng)
        t -= (t @ n) * n
        args[3] = f32(p + 2 * t / np.linalg.norm(t))
        calls.append(call(*args, **kw))
        exp.append(_lib_phong(*args, kw["emission"], kw["ambient"], kw["diffuse"], kw["specular"],
                              kw["shininess"]))
    # At n . wi ~ 0 the diffuse term is ~|Cd| 1e-7 and the specular 0 or a tiny power: 1e-4.
    cases.append(Case("phong.grazing", "phong", 0.5, calls, exp, {"kind": "allclose", "atol": 1e-4},
                      forbid=forbid, tags=("stability",), description="light in the tangent plane: finite, no highlight"))
    cases.append(Case("phong.jit", "phong", 0.5, calls[:1], None,
                      {"kind": "consistent", "atol": 1e-5, "rtol": 1e-5}, mode="jit", forbid=forbid,
                      tags=("contract",), description="traceable under jax.jit"))
    # The seed sphere (docs/scene-format.md): the library's camera ray through the centre pixel of the
    # 65 x 65 image, its hit on the sphere, and the library's Phong there.
    scene = load_scene("seed-sphere", dtype=jnp.float64)
    h, w = scene.render.height, scene.render.width
    o, d = Cam.camera_rays(scene.camera, h, w)
    o, d = f64(o)[h // 2, w // 2], f64(d)[h // 2, w // 2]
    sph = scene.objects[0]
    t = _refs.ray_sphere(o, d, f64(sph.center), float(sph.radius))
    hit = o + t * d
    n = (hit - f64(sph.center)) / float(sph.radius)
    mat = scene.materials[sph.material]
    lights, k_calls = scene.lights, [call()]
    if hidden:  # the light moved to another place in front of the hit point (n . wi > 0)
        pos = f32(np.concatenate([rng.uniform(1.5, 3.0, 1), rng.uniform(-1.5, 1.5, 2)]))
        lights = [dataclasses.replace(scene.lights[0], position=jnp.asarray(f64(pos)))]
        k_calls = [call(light=pos)]
    k = arr(S.phong(mat, jnp.asarray(hit), jnp.asarray(n), jnp.asarray(-d), lights))[0]
    # k = 1/sqrt(2) in float32 (the exam's light): a handful of roundings of values <= 1.
    cases.append(Case(
        "seed_sphere_k.value", "seed_sphere_k", 1.5, k_calls, [np.float64(k)],
        {"kind": "allclose", "atol": 2e-6}, forbid=forbid + ("jaxgfx.render",),
        description="exam answers 1's centre pixel (from the library's seed-sphere scene)",
    ))
    # Answer key: exam answers 1 and lecture notes 2.2 (ambient = base colour, diffuse = rough,
    # brighter head-on, specular = highlight into the eye; f the specular exponent).
    key = {"Ce": "A", "Ca": "B", "Cd": "C", "Cs": "D", "f": "E"}
    quiz_calls = [call()]
    if hidden:  # the same meanings under other letters
        choices, key = _quiz.relettered(rng, _quiz.COMPONENT_CHOICES, key)
        quiz_calls = [call(choices=choices)]
    cases.append(Case(
        "phong_components.quiz", "phong_components", 1.5, quiz_calls, [key], {"kind": "choice", "partial": True},
        tags=("concept",), description="what each symbol of the Phong model stands for",
    ))
    return cases

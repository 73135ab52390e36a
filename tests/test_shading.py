"""Course Phong (docs/scene-format.md, "Shading, by method") and the exam's material presets."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgfx
from jaxgfx.scene import AmbientLight, DirectionalLight, PointLight
from jaxgfx.shading import phong, reflect, refract

# Compiling is most of this module's time: its programs are compiled unoptimised
# (tests/conftest.py, unoptimised_programs).
pytestmark = pytest.mark.usefixtures("unoptimised_programs")


def mat(**kw):
    base = dict(emission=[0, 0, 0], ambient=[0, 0, 0], diffuse=[0, 0, 0], specular=[0, 0, 0],
                shininess=1.0, mirror=[0, 0, 0], transmission=[0, 0, 0], ior=1.5)
    base.update(kw)
    arr = {k: jnp.asarray(v, jnp.float32) for k, v in base.items()}
    terms = frozenset(k for k in ("emission", "ambient", "diffuse", "specular") if np.any(np.asarray(base[k]) > 0))
    return jaxgfx.Material(**arr, terms=terms)


def f32(x):
    return jnp.asarray(x, jnp.float32)


def test_presets_satisfy_exam_constraints():
    rubber = jaxgfx.material_preset("black_rubber")
    plastic = jaxgfx.material_preset("glossy_plastic", diffuse=[0.1, 0.6, 0.2])
    for m in (rubber, plastic):
        assert np.all(np.asarray(m.emission) == 0) and np.all(np.asarray(m.ambient) == 0)
    assert np.all(np.asarray(rubber.diffuse) == 0) and np.all(np.asarray(rubber.specular) == 0)
    assert float(rubber.shininess) < 10
    assert np.allclose(plastic.specular, 1.0)  # white highlight, ks <= 1
    assert 10 <= float(plastic.shininess) <= 100
    assert np.allclose(plastic.diffuse, [0.1, 0.6, 0.2])


def test_two_lights_ambient_and_falloff_by_hand():
    m = mat(ambient=[0.2, 0.2, 0.2], diffuse=[0.5, 0.4, 0.3], specular=[0.3, 0.3, 0.3], shininess=4.0)
    p, n, v = f32([0, 0, 0]), f32([0, 0, 1]), f32([0, 0, 1])
    lights = (
        PointLight(f32([0, 3, 4]), f32([1, 1, 1]), falloff="inverse_square"),
        DirectionalLight(f32([0, 0, -1]), f32([0.5, 0.5, 0.5])),
        AmbientLight(f32([0.1, 0.2, 0.3])), AmbientLight(f32([0.1, 0.0, 0.1])),
    )
    out = np.asarray(phong(m, p, n, v, lights))
    # Light 1: d = 5, wi = (0, .6, .8): n.wi = .8, wr = (0, -.6, .8), v.wr = .8, atten 1/25.
    l1 = (np.array([0.5, 0.4, 0.3]) * 0.8 + 0.3 * 0.8**4) / 25
    # Light 2: wi = (0,0,1) head-on: n.wi = 1, wr = n, v.wr = 1.
    l2 = 0.5 * (np.array([0.5, 0.4, 0.3]) + 0.3)
    amb = 0.2 * np.array([0.2, 0.2, 0.4])
    assert np.allclose(out, l1 + l2 + amb, atol=1e-6)


def test_no_ambient_light_means_ia_one_and_backlight_has_no_highlight():
    m = mat(ambient=[0.25, 0.25, 0.25], diffuse=[1, 1, 1], specular=[1, 1, 1])
    light = (PointLight(f32([0, 0, -2]), f32([1, 1, 1])),)  # behind the surface
    out = np.asarray(phong(m, f32([0, 0, 0]), f32([0, 0, 1]), f32([0, 0.6, 0.8]), light))
    assert np.allclose(out, 0.25)  # Ia = 1; no diffuse, no specular from behind


def test_grazing_and_extreme_exponents_finite():
    m = mat(diffuse=[1, 1, 1], specular=[1, 1, 1], shininess=1e4)
    light = (PointLight(f32([5, 0, 0]), f32([1, 1, 1])),)  # in the tangent plane: n.wi = 0
    g = jax.grad(lambda s: jnp.sum(phong(mat(diffuse=[1, 1, 1], specular=[1, 1, 1], shininess=s),
                                         f32([0, 0, 0]), f32([0, 0, 1]), f32([0, 0, 1]), light)))(f32(1e4))
    out = phong(m, f32([0, 0, 0]), f32([0, 0, 1]), f32([0, 0, 1]), light)
    assert np.all(np.isfinite(out)) and np.isfinite(g)
    assert np.allclose(out, 0, atol=1e-6)


def test_reflect_refract():
    d = jnp.array([1.0, -1.0, 0.0]) / jnp.sqrt(2.0)
    n = jnp.array([0.0, 1.0, 0.0])
    assert np.allclose(reflect(-d, n), [1 / np.sqrt(2), 1 / np.sqrt(2), 0], atol=1e-6)
    t, ok = refract(d, n, jnp.asarray(1 / 1.5))
    sin_t = np.sin(np.pi / 4) / 1.5  # Snell
    assert float(ok) == 1 and np.allclose(t, [sin_t, -np.sqrt(1 - sin_t**2), 0], atol=1e-6)
    _, ok = refract(d, n, jnp.asarray(1.5))  # sin_t = 1.06 > 1: total internal reflection
    assert float(ok) == 0

"""Each renderer's XLA compile options (jaxgfx._xla): which methods get which, when jaxgfx steps
aside, and that the chosen code generator renders the image XLA's default one does."""

import equinox as eqx
import jax
import numpy as np
import pytest

from jaxgfx import _xla, load_scene
from jaxgfx.render import _render_jit, render_fn

ELEMENTAL = {"xla_cpu_use_fusion_emitters": False}


@pytest.fixture
def clean_env(monkeypatch):
    monkeypatch.delenv(_xla.ENV_DEFAULTS, raising=False)
    monkeypatch.setenv("XLA_FLAGS", "")
    return monkeypatch


def test_options_by_method(clean_env):
    for method in ("raster", "soft", "raytrace"):
        assert _xla.compiler_options(method) == ELEMENTAL
    assert _xla.compiler_options("pathtrace") is None


def test_path_tracer_options_follow_its_pixel_samples(clean_env):
    """A small path-tracer render compiles with the elemental emitters (compiling is most of
    its time), a large one with XLA's default (running is); the other methods at any size."""
    limit = _xla.PATHTRACE_ELEMENTAL_SAMPLES
    scene = load_scene("sphere-on-floor")
    r = scene.render
    assert r.width * r.height * r.spp <= limit  # the built-in scene's first image is small
    assert _xla.compiler_options(scene) == ELEMENTAL
    edge = scene.replace_render(width=64, height=64, spp=limit // 4096)
    assert _xla.compiler_options(edge) == ELEMENTAL
    assert _xla.compiler_options(edge.replace_render(spp=limit // 4096 + 1)) is None
    for method in ("raster", "soft", "raytrace"):
        assert _xla.compiler_options(edge.replace_render(method=method, spp=limit)) == ELEMENTAL
    clean_env.setenv(_xla.ENV_DEFAULTS, "1")
    assert _xla.compiler_options(scene) is None


@pytest.mark.parametrize("setting", [("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=true"),
                                     ("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=false"),
                                     (_xla.ENV_DEFAULTS, "1")])
def test_user_choice_wins(clean_env, setting):
    clean_env.setenv(*setting)
    for method in ("raster", "soft", "raytrace", "pathtrace"):
        assert _xla.compiler_options(method) is None


def test_one_program_per_option_set(clean_env):
    scene = load_scene("seed-sphere", overrides={"render": {"method": "raytrace", "width": 12, "height": 12}})
    key = jax.random.key(0)
    text = _render_jit.lower(scene, key).as_text()
    clean_env.setenv(_xla.ENV_DEFAULTS, "1")
    assert _render_jit.lower(scene, key).as_text() == text  # the options change the compile, not the trace
    assert _xla._jitted(render_fn("raytrace"), ()) is not _xla._jitted(render_fn("raytrace"), tuple(ELEMENTAL.items()))


@pytest.mark.parametrize("name, method", [("seed-sphere", "raster"), ("seed-sphere", "raytrace"),
                                          ("sphere-on-floor", "pathtrace")])
def test_elemental_renders_what_fusion_renders(name, method):
    """Both code generators compile the same operations; they may round a few results
    differently (contracted multiply-adds), so pixels agree to a few float32 ulps of values in
    [0, 1], not bit for bit. The path tracer takes either, by the size of its render, so its
    random paths must not depend on which: the same samples, the same image to rounding."""
    scene = load_scene(name, overrides={"render": {"method": method, "width": 16, "height": 16, "spp": 2}})
    key = jax.random.key(0)
    fn = render_fn(method)
    fusion = eqx.filter_jit(fn, compiler_options={"xla_cpu_use_fusion_emitters": True})(scene, key)
    elemental = eqx.filter_jit(fn, compiler_options=ELEMENTAL)(scene, key)
    assert np.isfinite(np.asarray(elemental)).all()
    if method == "pathtrace":
        # A path of up to max_depth = 8 bounces multiplies 8 throughputs, each a few rounded
        # operations, and sums its light at every vertex: about 2 roundings a bounce, 16 ulps.
        np.testing.assert_allclose(np.asarray(elemental), np.asarray(fusion),
                                   rtol=16 * np.finfo(np.float32).eps, atol=0)
    else:
        np.testing.assert_allclose(np.asarray(elemental), np.asarray(fusion), rtol=0, atol=5e-7)


def test_inside_other_transformations(clean_env):
    """Under a caller's jit, grad or vmap the renderer is an inner program and takes no options
    of its own (JAX refuses them there); its value is the top-level render's."""
    import jaxgfx

    scene = load_scene("seed-sphere", overrides={"render": {"method": "raytrace", "width": 12, "height": 12}})
    key = jax.random.key(0)
    top = jaxgfx.render(scene, key=key)
    inner = jax.jit(lambda s: jaxgfx.render(s, key=key))(scene)
    np.testing.assert_allclose(np.asarray(inner), np.asarray(top), rtol=0, atol=5e-7)  # see above: ulps
    g = jax.grad(lambda c: jaxgfx.render(scene.with_value("materials.grey.diffuse", c), key=key).sum())
    assert np.isfinite(np.asarray(g(scene.materials["grey"].diffuse))).all()

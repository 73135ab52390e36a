"""Textures through the renderers: a textured quad against a numpy bilinear lookup written here,
raster against raytrace on an oblique textured plane, every method on textured objects, and the
gradient with respect to the texture leaf."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgfx
from jaxgfx.scene import SceneError, load_scene, scene_to_dict

# Compiling is most of this module's time: its programs are compiled unoptimised
# (tests/conftest.py, unoptimised_programs).
pytestmark = pytest.mark.usefixtures("unoptimised_programs")

SIZE = 32
RNG = np.random.default_rng(7)
TEX = RNG.random((4, 6, 3))
DIST, HALF = 3.0, 0.8  # camera distance; half-extent of the view at the quad (inside the quad)
FOV = float(np.degrees(2 * np.arctan(HALF / DIST)))

# A unit-facing quad [-1, 1]^2 at z = 0, uv = ((x + 1) / 2, (y + 1) / 2), lit head-on by a
# directional light of colour 1 with diffuse 1: the Phong colour is the texture value itself.
QUAD = {
    "render": {"width": SIZE, "height": SIZE},
    "camera": {"position": [0, 0, DIST], "target": [0, 0, 0], "fov_y": FOV},
    "lights": [{"type": "directional", "direction": [0, 0, -1]}],
    "materials": {"t": {"diffuse": [1, 1, 1], "diffuse_texture": TEX.tolist()}},
    "objects": [{"type": "mesh", "vertices": [[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]],
                 "faces": [[0, 1, 2], [0, 2, 3]], "uvs": [[0, 0], [1, 0], [1, 1], [0, 1]], "material": "t"}],
}


def np_bilinear(tex, u, v):
    """Repeat-wrapped bilinear lookup, texel (i, j) centred at ((j + 0.5) / W, 1 - (i + 0.5) / H)."""
    h, w, _ = tex.shape
    x, y = u * w - 0.5, (1 - v) * h - 0.5
    j0, i0 = np.floor(x).astype(int), np.floor(y).astype(int)
    a, b = (x - j0)[..., None], (y - i0)[..., None]
    t = lambda i, j: tex[i % h, j % w]  # noqa: E731
    return ((1 - b) * ((1 - a) * t(i0, j0) + a * t(i0, j0 + 1))
            + b * ((1 - a) * t(i0 + 1, j0) + a * t(i0 + 1, j0 + 1)))


def quad_reference():
    # Pixel (i, j) centre at NDC (2 (j + 0.5) / W - 1, 1 - 2 (i + 0.5) / H); its ray meets z = 0 at
    # NDC * HALF (the view spans +-HALF there), so uv = (NDC * HALF + 1) / 2.
    c = (np.arange(SIZE) + 0.5) / SIZE * 2 - 1
    x, y = np.meshgrid(c * HALF, -c * HALF)
    return np_bilinear(TEX, (x + 1) / 2, (y + 1) / 2)


@pytest.mark.parametrize("method", ["raster", "raytrace"])
def test_textured_quad_equals_numpy_bilinear(method):
    scene = load_scene(QUAD, overrides={"render": {"method": method}})
    img = np.asarray(jaxgfx.render(scene))
    # The footprint is 1/5 of a texel (level of detail < 0): level 0 only, so bilinear exactly.
    # float32: uv carries ~1e-7 relative rounding; texel steps are < 1 per 1/6 of u, so 1e-5.
    np.testing.assert_allclose(img, quad_reference(), atol=1e-5)


def np_clamped(tex, u, v):
    """Clamp-wrapped bilinear lookup: the edge texels continue outside [0, 1]."""
    h, w, _ = tex.shape
    x, y = u * w - 0.5, (1 - v) * h - 0.5
    j0, i0 = np.floor(x).astype(int), np.floor(y).astype(int)
    a, b = (x - j0)[..., None], (y - i0)[..., None]
    t = lambda i, j: tex[np.clip(i, 0, h - 1), np.clip(j, 0, w - 1)]  # noqa: E731
    return ((1 - b) * ((1 - a) * t(i0, j0) + a * t(i0, j0 + 1))
            + b * ((1 - a) * t(i0 + 1, j0) + a * t(i0 + 1, j0 + 1)))


@pytest.mark.parametrize("method", ["raster", "raytrace"])
def test_clamp_wrap_continues_the_edge_texels(method):
    # The quad's uvs span [-0.5, 1.5]: uv = x + 0.5 at z = 0, so about a third of the view lies
    # outside [0, 1]^2 on each side, where repeat and clamp differ.
    table = {**QUAD, "materials": {"t": {**QUAD["materials"]["t"], "texture_wrap": "clamp"}},
             "objects": [{**QUAD["objects"][0], "uvs": [[-0.5, -0.5], [1.5, -0.5], [1.5, 1.5], [-0.5, 1.5]]}]}
    scene = load_scene(table, overrides={"render": {"method": method}})
    assert scene.materials["t"].texture_wrap == "clamp"
    assert load_scene(scene_to_dict(scene)).materials["t"].texture_wrap == "clamp"  # written back
    bad = {**table, "materials": {"t": {**table["materials"]["t"], "texture_wrap": "mirror"}}}
    with pytest.raises(SceneError, match=r"materials\.t\.texture_wrap.*'repeat', 'clamp'"):
        load_scene(bad)
    img = np.asarray(jaxgfx.render(scene))
    c = (np.arange(SIZE) + 0.5) / SIZE * 2 - 1
    x, y = np.meshgrid(c * HALF, -c * HALF)
    ref = np_clamped(TEX, x + 0.5, y + 0.5)
    assert np.max(np.abs(ref - np_bilinear(TEX, x + 0.5, y + 0.5))) > 0.1  # the wraps differ here
    # Footprint 2/5 of a texel (level of detail < 0): level 0, bilinear; float32 as above.
    np.testing.assert_allclose(img, ref, atol=1e-5)


OBLIQUE = {
    "render": {"width": SIZE, "height": SIZE},
    "camera": {"position": [0.3, 1.2, 1.5], "target": [0.1, 0, -0.2], "fov_y": 50},
    "lights": [{"type": "directional", "direction": [-0.2, -1, -0.3]}],
    "materials": {"t": {"diffuse": [0.9, 0.9, 0.9], "diffuse_texture": TEX.tolist()},
                  "g": {"diffuse": [0.8, 0.2, 0.2], "diffuse_texture": RNG.random((3, 5, 3)).tolist()}},
    "objects": [{"type": "plane", "point": [0, 0, 0], "normal": [0, 1, 0], "tangent": [1, 0, 0.3],
                 "size": 4, "material": "t"},
                {"type": "plane", "point": [0, 0.2, -0.5], "normal": [0, 0.3, 1], "size": 0.3, "material": "g"}],
}


def test_raster_agrees_with_raytrace_on_textured_planes():
    scenes = [load_scene(OBLIQUE, overrides={"render": {"method": m}}) for m in ("raster", "raytrace")]
    raster, ray = (np.asarray(jaxgfx.render(s)) for s in scenes)
    # Both sample level 0 here (4 texels over 8 world units of the big square; the small one is
    # magnified too); pixels on the small square's edge may be covered by one method only.
    inside = np.all(np.abs(raster - ray) < 1e-4, axis=-1)
    assert inside.mean() > 0.97
    np.testing.assert_allclose(np.median(np.abs(raster - ray)), 0.0, atol=1e-5)


SCENE = {
    "render": {"width": 12, "height": 12, "max_depth": 2, "spp": 1},
    "camera": {"position": [0, 1, 5], "target": [0, 0, 0]},
    "lights": [{"type": "point", "position": [2, 3, 4]}],
    "materials": {"t": {"diffuse": [1, 1, 1], "diffuse_texture": TEX.tolist()},
                  "e": {"emission": [1, 1, 1], "emission_texture": TEX[::-1].tolist()}},
    "objects": [
        {"type": "mesh", "vertices": [[-2, -1, -1], [-1, -1, -1], [-1, 0, -1]], "faces": [[0, 1, 2]],
         "uvs": [[0, 0], [1, 0], [1, 1]], "material": "t"},
        {"type": "sphere", "center": [0.5, 0, 0], "radius": 0.7, "material": "t"},
        {"type": "sphere", "center": [-0.8, 0.8, 0], "radius": 0.3, "material": "e"},
        {"type": "plane", "point": [0, -1, 0], "normal": [0, 1, 0], "material": "t"},
        {"type": "plane", "point": [1.5, 0, -1], "normal": [0, 0, 1], "size": 0.5, "material": "e"}],
}


@pytest.mark.parametrize("method", ["raster", "soft", "raytrace", "pathtrace"])
def test_every_method_renders_textured_objects(method):
    scene = load_scene(SCENE, overrides={"render": {"method": method}})
    # The reference: white textures (factor 1), the same program and, for the path tracer, the
    # same random numbers (the lobe choice does not depend on the texture).
    white = scene
    for path in ("materials.t.diffuse_texture", "materials.e.emission_texture"):
        white = white.with_value(path, np.ones_like(scene.get(path)))
    img, ref = np.asarray(jaxgfx.render(scene)), np.asarray(jaxgfx.render(white))
    assert np.all(np.isfinite(img))
    # Texels lie in [0, 1): a texture can only darken what white gives, and it must change it
    # somewhere (each object of the scene is textured). 1e-5: float32 rounding of the sums.
    assert np.all(img <= ref + 1e-5)
    assert np.abs(img - ref).max() > 1e-2


# Left out for time: pathtrace, whose reverse pass compiled for minutes on 2 cores (its texture
# code is the raytrace one, through the same hit_factors), and raster, whose derivatives the
# texture fit below uses (jvp and vjp) and checks by recovering the texture.
@pytest.mark.parametrize("method", ["soft", "raytrace"])
def test_texture_gradients_match_central_differences(method):
    scene = load_scene(SCENE, overrides={"render": {"method": method}})
    paths = ("materials.t.diffuse_texture", "materials.e.emission_texture")

    def total(textures):
        s = scene
        for path, t in zip(paths, textures, strict=True):
            s = s.with_value(path, t)
        return jnp.sum(jaxgfx.render(s))

    textures = tuple(scene.get(p) for p in paths)
    grads = jax.grad(total)(textures)
    assert all(np.all(np.isfinite(np.asarray(g))) for g in grads)
    rng = np.random.default_rng(0)
    direction = tuple(jnp.asarray(rng.standard_normal(t.shape), t.dtype) for t in textures)
    h = 1e-2
    plus = float(total(tuple(t + h * d for t, d in zip(textures, direction, strict=True))))
    minus = float(total(tuple(t - h * d for t, d in zip(textures, direction, strict=True))))
    along = sum(float(jnp.sum(g * d)) for g, d in zip(grads, direction, strict=True))
    # The sum of 432 float32 values of order 0.1-1 rounds to ~1e-5; over 2h that is 5e-4 of
    # the difference quotient; the truncation error (h^2, the image is at most quadratic in the
    # textures for these path lengths) is below that.
    assert along == pytest.approx((plus - minus) / (2 * h), rel=1e-3, abs=2e-3)
    assert abs(along) > 0.1


@pytest.mark.parametrize("method", ["raster", "raytrace"])
def test_untextured_scene_traces_no_texture_code(method):
    from jaxgfx import leaveout as L

    textured = load_scene(QUAD, overrides={"render": {"method": method}})
    d = {**QUAD, "materials": {"t": {"diffuse": [1, 1, 1]}}}
    plain = load_scene(d, overrides={"render": {"method": method}})
    on, off = L.program_size(textured), L.program_size(plain)
    # Each bilinear lookup floors the texel position (two per lookup): those floors are absent.
    assert off.count("floor") + 2 <= on.count("floor")
    assert off.equations < on.equations


def test_texture_fit_recovers_the_texture_from_four_views():
    # The fit is the docs' maintainer tool (tools/ is not installed): import it from the checkout.
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from tools.docs_figures.texture import fit_texture

    out = fit_texture(size=8, views=4, image=32)
    assert out["result"] == "successful"
    assert out["start_rmse"] > 0.1
    # The residual is linear in the texture and every texel is seen (3 pixels per texel across);
    # CG stops at a relative residual of 1e-6, and the normal equations of a magnified bilinear
    # map are well conditioned (each texel's weight dominates its pixels), so 1e-4 is a margin
    # of 100 over rtol; float32 rounding of the texels is 6e-8.
    assert out["texel_max_error"] < 1e-4


@pytest.mark.parametrize("method", ["raster", "raytrace", "soft"])
def test_minified_texture_is_filtered_by_its_mipmaps(method):
    # A one-texel checkerboard of 64x64 texels on the quad, seen 8 pixels across: about 8 texels
    # per pixel (level of detail ~3). Every level >= 1 of its box pyramid is exactly 0.5, so a
    # trilinear lookup gives 0.5 wherever the footprint is found (level 0 alone gives 0 or 1).
    checker = np.indices((64, 64)).sum(0) % 2
    tex = np.repeat(checker[..., None], 3, -1).astype(np.float64)
    far = {**QUAD, "materials": {"t": {"diffuse": [1, 1, 1], "diffuse_texture": tex.tolist()}},
           # Off-centre by a fraction of a texel, so that pixel centres do not fall half-way
           # between texels (where level 0 alone would give 0.5 too).
           "camera": {"position": [0.0107, 0.0061, DIST], "target": [0.0107, 0.0061, 0],
                      "fov_y": float(np.degrees(2 * np.arctan(2.0 / DIST)))}}
    scene = load_scene(far, overrides={"render": {"method": method, "width": 16, "height": 16}})
    img = np.asarray(jaxgfx.render(scene))
    if method == "soft":
        # Soft pixels blend the quad's faces with the background: compare with the same view of
        # a uniform texture of the pyramid's mean 0.5 (same program), which blends the same way.
        grey = scene.with_value("materials.t.diffuse_texture", jnp.full((64, 64, 3), 0.5, jnp.float32))
        ref = np.asarray(jaxgfx.render(grey))
        assert np.mean(ref.max(-1) > 0.25) > 0.15  # the quad is in view
        # float32 rounding of the level weights and texel sums, times blend weights <= 1.
        np.testing.assert_allclose(img, ref, atol=1e-5)
        return
    on_quad = img.max(-1) > 0
    assert on_quad.sum() >= 7 * 7
    # float32 rounding of the level weights and texel sums only.
    np.testing.assert_allclose(img[on_quad], 0.5, atol=1e-5)

"""Textures: lookups and mipmaps against numpy references written here, gradients, uv rules."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from jaxgfx import texture as T

# Compiling is most of this module's time: its programs are compiled unoptimised
# (tests/conftest.py, unoptimised_programs).
pytestmark = pytest.mark.usefixtures("unoptimised_programs")
# One compiled program per function and shape, rather than every operation dispatched (and
# compiled) one by one.
bilinear = jax.jit(T.bilinear, static_argnames=("wrap",))
mipmaps = jax.jit(T.mipmaps)
trilinear = jax.jit(T.trilinear, static_argnames=("wrap",))
screen_uv_derivatives = jax.jit(T.screen_uv_derivatives, static_argnames=("periodic",))


def np_bilinear(tex, uv, wrap):
    """Reference: texel (i, j) has its centre at u = (j + 0.5) / W, v = 1 - (i + 0.5) / H."""
    h, w, _ = tex.shape
    out = np.zeros((len(uv), tex.shape[2]))
    for n, (u, v) in enumerate(uv):
        x, y = u * w - 0.5, (1 - v) * h - 0.5
        j0, i0 = int(np.floor(x)), int(np.floor(y))
        a, b = x - j0, y - i0
        for di, wy in ((0, 1 - b), (1, b)):
            for dj, wx in ((0, 1 - a), (1, a)):
                i, j = i0 + di, j0 + dj
                if wrap == "repeat":
                    i, j = i % h, j % w
                else:
                    i, j = min(max(i, 0), h - 1), min(max(j, 0), w - 1)
                out[n] += wy * wx * tex[i, j]
    return out


def np_box_level(img, m_h, m_w):
    """Reference box filter: replicate each texel m times (a common refinement of the input and
    output grids), then average blocks of n replicas: the overlap-weighted mean."""
    h, w, c = img.shape
    up = np.repeat(np.repeat(img, m_h, 0), m_w, 1)  # (h m_h, w m_w)
    return up.reshape(m_h, h, m_w, w, c).mean(axis=(1, 3))


@pytest.mark.parametrize("wrap", ["repeat", "clamp"])
def test_bilinear_matches_numpy(wrap):
    rng = np.random.default_rng(0)
    tex = rng.random((5, 7, 3))
    uv = rng.uniform(-1.5, 2.5, (200, 2))
    got = bilinear(jnp.asarray(tex, jnp.float32), jnp.asarray(uv, jnp.float32), wrap=wrap)
    # float32 texel positions of |uv| < 3 times 7: rounding ~1e-6 of a texel, values in [0, 1).
    np.testing.assert_allclose(np.asarray(got), np_bilinear(tex, uv, wrap), atol=2e-5)


def test_texel_centres_and_rows():
    tex = np.arange(12, dtype=np.float32).reshape(3, 4, 1)
    i, j = np.meshgrid(np.arange(3), np.arange(4), indexing="ij")
    uv = np.stack([(j + 0.5) / 4, 1 - (i + 0.5) / 3], -1).reshape(-1, 2)
    got = np.asarray(bilinear(jnp.asarray(tex), jnp.asarray(uv, jnp.float32)))
    np.testing.assert_allclose(got.reshape(3, 4), tex[..., 0], atol=1e-5)
    # Row 0 is at v = 1 (the top); repeat wrap is periodic with period 1.
    top = np.asarray(bilinear(jnp.asarray(tex), jnp.asarray([[0.125, 5 / 6], [1.125, -1 / 6]], jnp.float32)))
    np.testing.assert_allclose(top[:, 0], [0.0, 0.0], atol=1e-4)


@pytest.mark.parametrize("shape", [(8, 8), (7, 5), (6, 1), (1, 9), (3, 3)])
def test_mipmaps_match_numpy(shape):
    rng = np.random.default_rng(1)
    tex = rng.random((*shape, 3))
    levels = mipmaps(jnp.asarray(tex, jnp.float64) if jax.config.jax_enable_x64 else jnp.asarray(tex))
    sizes = T.mip_level_sizes(*shape)
    assert [lv.shape[:2] for lv in levels] == list(sizes)
    assert sizes[-1] == (1, 1)
    ref = tex
    for level, (h, w) in zip(levels[1:], sizes[1:], strict=True):
        ref = np_box_level(ref, h, w)
        np.testing.assert_allclose(np.asarray(level), ref, atol=1e-5)
    # The box filter keeps the mean at every level, odd sizes included.
    np.testing.assert_allclose(np.asarray(levels[-1])[0, 0], tex.mean(axis=(0, 1)), atol=1e-5)


def test_trilinear_blends_levels():
    rng = np.random.default_rng(2)
    tex = jnp.asarray(rng.random((8, 8, 3)), jnp.float32)
    levels = mipmaps(tex)
    uv = jnp.asarray(rng.random((50, 2)), jnp.float32)
    lod = jnp.asarray(rng.uniform(-1, 5, 50), jnp.float32)
    got = np.asarray(trilinear(levels, uv, lod))
    lc = np.clip(np.asarray(lod), 0, len(levels) - 1)
    lo = np.floor(lc).astype(int)
    hi = np.minimum(lo + 1, len(levels) - 1)
    f = (lc - lo)[:, None]
    lvl = [np.asarray(lv, np.float64) for lv in levels]
    ref = np.stack([(1 - f[n]) * np_bilinear(lvl[lo[n]], np.asarray(uv)[n:n + 1], "repeat")[0]
                    + f[n] * np_bilinear(lvl[hi[n]], np.asarray(uv)[n:n + 1], "repeat")[0] for n in range(50)])
    np.testing.assert_allclose(got, ref, atol=2e-5)


def test_level_of_detail():
    # A footprint of 4 texels along x on a 64-wide texture is level 2; magnification is below 0.
    d = jnp.asarray([[4 / 64, 0.0]], jnp.float32)
    assert float(T.level_of_detail(d, jnp.zeros_like(d), (32, 64))[0]) == pytest.approx(2.0)
    assert float(T.level_of_detail(jnp.zeros((1, 2)), jnp.zeros((1, 2)), (8, 8))[0]) < -60  # log2 of float32 tiny, squared


def test_gradients_finite_and_correct():
    with jax.enable_x64(True):
        rng = np.random.default_rng(3)
        tex = jnp.asarray(rng.random((4, 6, 3)))
        uv = jnp.asarray(rng.uniform(0.05, 0.95, (9, 2)))
        # Each function jitted: check_grads evaluates it and its VJP several times, one compiled
        # program each instead of every operation dispatched (and compiled) one by one.
        check_grads(jax.jit(lambda t, q: T.bilinear(t, q)), (tex, uv), order=1, modes=["rev"], eps=1e-6)
        check_grads(jax.jit(lambda t: T.trilinear(T.mipmaps(t), uv, jnp.full(9, 0.6))), (tex,), order=1,
                    modes=["rev"])
        g = jax.jit(jax.grad(lambda d: jnp.sum(T.sphere_uv(d))))(jnp.asarray([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0]]))
        assert np.all(np.isfinite(np.asarray(g)))


def test_sphere_uv_convention():
    d = jnp.asarray([[0, 0, 1], [1, 0, 0], [0, 1, 0], [0, -1, 0]], jnp.float32)
    np.testing.assert_allclose(np.asarray(T.sphere_uv(d)), [[0.5, 0.5], [0.75, 0.5], [0.5, 1.0], [0.5, 0.0]],
                               atol=1e-6)


def test_screen_derivatives_ignore_other_surfaces():
    uv = jnp.asarray(np.random.default_rng(4).random((4, 5, 2)), jnp.float32)
    surface = jnp.asarray([[0, 0, 0, 1, 1]] * 4)
    dx, dy = screen_uv_derivatives(uv, surface)
    u = np.asarray(uv)
    # Pixel (1, 2): neighbours (1, 1) on its surface, (1, 3) not: the backward difference.
    np.testing.assert_allclose(np.asarray(dx)[1, 2], u[1, 2] - u[1, 1], atol=1e-7)
    fwd, bwd = u[2, 1] - u[1, 1], u[1, 1] - u[0, 1]
    np.testing.assert_allclose(np.asarray(dy)[1, 1], fwd if fwd @ fwd <= bwd @ bwd else bwd, atol=1e-7)


def _scene_dict(texture, mesh):
    return {"camera": {"position": [0, 0, 3], "target": [0, 0, 0]},
            "materials": {"t": {"diffuse": [1, 1, 1], "diffuse_texture": texture}},
            "objects": [dict(mesh, type="mesh", material="t")]}


def test_scene_reads_texture_files_and_vt(tmp_path):
    from jaxgfx.io import read_image, write_image
    from jaxgfx.scene import load_scene, scene_to_dict

    rng = np.random.default_rng(5)
    img = rng.random((5, 4, 3)).astype(np.float32)
    write_image(tmp_path / "t.png", img)
    (tmp_path / "q.obj").write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"
                                    "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nf 1/1 2/2 3/3\nf 1/1 3/3 4/4\n")
    # Paths in a scene file are relative to the file.
    (tmp_path / "s.json").write_text(json.dumps(_scene_dict("t.png", {"path": "q.obj", "translate": [1, 2, 3]})))
    scene = load_scene(tmp_path / "s.json")
    # sRGB decoded to linear (what read_image gives), and the corners' vt kept by the transform.
    tex = np.asarray(scene.materials["t"].diffuse_texture)
    np.testing.assert_allclose(tex, read_image(tmp_path / "t.png"), atol=1e-6)
    # 8-bit sRGB: half a step (1/510) times the decoding slope, at most 2.4 / 1.055 = 2.27 (at 1).
    assert np.abs(tex - img).max() < 2.28 / 510
    np.testing.assert_allclose(np.asarray(scene.objects[0].uvs),
                               [[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]])
    # A texture is a leaf with a key path, and a scene written back out loads the same.
    again = load_scene(scene_to_dict(scene.with_value("materials.t.diffuse_texture", img)))
    np.testing.assert_allclose(np.asarray(again.materials["t"].diffuse_texture), img, atol=1e-6)
    np.testing.assert_allclose(np.asarray(again.objects[0].uvs), np.asarray(scene.objects[0].uvs))


@pytest.mark.parametrize("where, value, message", [
    ("materials.t.diffuse_texture", [[1, 2, 3]], "shape (H, W, 3)"),
    ("materials.t.diffuse_texture", "missing.png", "file not found"),
    ("materials.t.diffuse_texture", [[[0, -1, 0]]], "non-negative"),
    ("objects[0].uvs", [[0, 0], [1, 0]], "one [u, v] per vertex"),
    ("objects[0].uvs", None, "no texture coordinates"),
])
def test_scene_texture_errors_name_the_key(where, value, message):
    from jaxgfx.scene import SceneError, load_scene

    mesh = {"vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0]], "faces": [[0, 1, 2]], "uvs": [[0, 0], [1, 0], [0, 1]]}
    d = _scene_dict([[[0.5, 0.5, 0.5]]], mesh)
    if where.startswith("materials"):
        d["materials"]["t"]["diffuse_texture"] = value
    elif value is None:
        del d["objects"][0]["uvs"]
    else:
        d["objects"][0]["uvs"] = value
    with pytest.raises(SceneError) as e:
        load_scene(d)
    assert str(e.value).startswith(where) and message in str(e.value)


def test_per_corner_uvs_and_untextured_scenes_compile_no_texture():
    from jaxgfx.scene import load_scene
    from jaxgfx.texture import has_textures
    from jaxgfx.world import flatten

    mesh = {"vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0]], "faces": [[0, 1, 2]],
            "uvs": [[[0.1, 0.2], [0.3, 0.4], [0.5, 0.6]]]}
    scene = load_scene(_scene_dict([[[0.5, 0.5, 0.5]]], mesh))
    np.testing.assert_allclose(np.asarray(scene.objects[0].uvs), [[[0.1, 0.2], [0.3, 0.4], [0.5, 0.6]]], atol=1e-7)
    assert has_textures(scene) and flatten(scene).triangle_uvs is not None
    plain = load_scene("seed-sphere")
    assert not has_textures(plain) and flatten(plain).triangle_uvs is None
    assert all(m.diffuse_texture is None and m.emission_texture is None for m in plain.materials.values())


def test_screen_derivatives_across_a_periodic_seam():
    # Down a pixel column on a sphere's seam the true u runs 0.97, 0.99, 1.01, 1.03, but faces
    # lifted by 1 and faces that are not alternate: pixel 2 reads 0.01 between 0.99 and 1.03.
    # Modulo 1 every difference is the true 0.02; without, pixel 2 sees a jump on both sides.
    u = np.array([[0.97], [0.99], [0.01], [1.03]], np.float32)
    uv = jnp.asarray(np.stack([u, np.zeros_like(u)], -1))  # (4, 1, 2)
    surface = jnp.zeros((4, 1), jnp.int32)
    _, dy = screen_uv_derivatives(uv, surface, periodic=True)
    np.testing.assert_allclose(np.abs(np.asarray(dy)[..., 0]), 0.02, atol=1e-6)
    _, dy = screen_uv_derivatives(uv, surface)
    assert np.abs(np.asarray(dy)[2, 0, 0]) > 0.9

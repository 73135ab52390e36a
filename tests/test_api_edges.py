"""Edge cases of the public API: wrong shapes and dtypes caught before tracing with a message
naming the argument, and integer inputs promoted instead of truncating the float operand."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgfx as g
from jaxgfx import texture
from jaxgfx.geometry import cardinal_spline, face_normals, vertex_normals
from jaxgfx.raster import antialias, interpolate, rasterize

CLIP = np.array([[-0.9, -0.9, 0.0, 1.0], [0.9, -0.9, 0.0, 1.0], [0.0, 0.9, 0.0, 1.0]], np.float32)
FACES = np.array([[0, 1, 2]], np.int32)


def test_integer_points_are_promoted_not_truncating_the_matrix():
    m = g.rotate_z(0.5)
    want = [np.cos(0.5), np.sin(0.5), 0.0]
    np.testing.assert_allclose(g.transform_points(m, np.array([1, 0, 0])), want, atol=1e-6)
    np.testing.assert_allclose(g.transform_vectors(m, np.array([1, 0, 0])), want, atol=1e-6)
    np.testing.assert_allclose(g.to_homogeneous(np.array([1, 2, 3]), 0.5), [1, 2, 3, 0.5])
    np.testing.assert_allclose(
        g.local_to_world_affine(np.eye(3, dtype=int), [0.5, 0, 0], [[1, 0, 0]]), [[1.5, 0, 0]])


@pytest.mark.parametrize("call, match", [
    (lambda: g.translate([1.0]), r"translate: t must have shape \(3,\)"),
    (lambda: g.scale([1.0, 2.0]), r"scale: s must be one number or shape \(3,\)"),
    (lambda: g.rotate_x(jnp.array([0.1, 0.2])), r"rotate_x: theta must be a scalar.*vmap"),
    (lambda: g.rotate_axis([1.0, 0.0], 0.3), r"rotate_axis: axis must have shape \(3,\)"),
    (lambda: g.look_at([1.0, 2.0], [0.0, 0.0], [0.0, 1.0]), r"look_at: eye must have shape"),
    (lambda: g.look_at([1.0, 2, 3], [1.0, 2, 3], [0.0, 1, 0]), r"look_at: eye and target"),
    (lambda: g.look_at([0.0, 5, 0], [0.0, 0, 0], [0.0, 1, 0]), r"look_at: up .* parallel"),
    (lambda: g.transform_points(np.eye(3), [1.0, 2, 3]), r"transform_points: m must be a 4x4"),
    (lambda: g.transform_points(np.eye(4), [1.0, 2]), r"transform_points: p must have shape"),
    (lambda: g.compose(np.eye(4), np.eye(3)), r"compose: matrices\[1\] must be a 4x4"),
    (lambda: g.from_homogeneous([1.0, 2, 3]), r"from_homogeneous: p must have shape \(\.\.\., 4\)"),
])
def test_transform_shape_errors_name_the_argument(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_raster_inputs():
    # The calls that succeed run jitted (one program each, not every operation compiled on its
    # own); the dtype promotion happens at trace time, so it is the same under jit. The value
    # checks (indices, finiteness) run on concrete arguments only, so those calls stay eager:
    # they raise before anything runs.
    frags = jax.jit(lambda c, f: rasterize(c, f, height=4, width=4))(CLIP, FACES)
    covered = np.asarray(frags.mask)
    assert covered.any()
    ints = np.array([[0, 10], [10, 0], [5, 5]])
    both = jax.jit(lambda a, f, fr: (interpolate(a, f, fr), interpolate(a.astype(jnp.float32), f, fr)))
    from_ints, from_floats = both(ints, FACES, frags)
    assert jnp.issubdtype(from_ints.dtype, jnp.floating)
    np.testing.assert_allclose(np.asarray(from_ints)[covered], np.asarray(from_floats)[covered])
    with pytest.raises(ValueError, match=r"interpolate: faces index vertices 0\.\.2 but attributes has 2"):
        interpolate(jnp.ones((2, 3)), FACES, frags)
    with pytest.raises(ValueError, match="interpolate: faces must be integers"):
        interpolate(jnp.ones((3, 3)), FACES.astype(np.float32), frags)
    with pytest.raises(ValueError, match=r"rasterize: clip\[0\] .* is not finite"):
        rasterize(CLIP.copy() * np.array([np.nan, 1, 1, 1], np.float32), FACES, height=4, width=4)
    with pytest.raises(ValueError, match="clip has shape"):
        rasterize(np.zeros((0, 4), np.float32), FACES, height=4, width=4)
    colour = np.where(covered[..., None], 200, 0).astype(np.int32)
    out = jax.eval_shape(antialias, colour, frags, CLIP, FACES)  # the promotion is in the trace
    assert jnp.issubdtype(out.dtype, jnp.floating)


def test_geometry_texture_shading_inputs():
    v, f = g.icosphere(0)
    with pytest.raises(ValueError, match=r"face_normals: faces index vertices 1\.\.12, but there are 12"):
        face_normals(v, f + 1)
    with pytest.raises(ValueError, match=r"vertex_normals: vertices must have shape \(V, 3\)"):
        vertex_normals(v[:, :2], f)
    with pytest.raises(ValueError, match="s must be a scalar tension"):
        cardinal_spline(np.zeros((5, 2)), 0.5, s=np.array([0.1, 0.2]))
    tex = np.arange(8).reshape(2, 2, 2)  # integer texels
    np.testing.assert_allclose(texture.bilinear(tex, jnp.array([0.25, 0.75])), [0.0, 1.0])
    np.testing.assert_allclose(texture.mipmaps(tex)[1][0, 0], [3.0, 4.0])
    with pytest.raises(ValueError, match=r"bilinear: uv must have shape \(\.\.\., 2\)"):
        texture.bilinear(tex, jnp.array([0.5, 0.5, 0.5]))
    t, ok = g.refract(jnp.array([0.6, 0.0, -0.8]), jnp.array([0.0, 0.0, 1.0]), 1 / 1.5)
    np.testing.assert_allclose(t[0], 0.4, atol=1e-6)
    assert ok == 1
    cam = g.camera.camera_from_table({"position": [0.0, 0, 3], "target": [0.0, 0, 0], "fov_y": 40.0})
    with pytest.raises(ValueError, match="camera_rays: height must be a positive int"):
        g.camera_rays(cam, 0, 4)

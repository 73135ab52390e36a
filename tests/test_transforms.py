"""Matrices against the lecture notes' formulas and independent references (exam answers 3)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgfx as g


def lecture_rotation(axis, t):
    """Lecture notes 1.1, typed from the printed matrices (3x3)."""
    c, s = math.cos(t), math.sin(t)
    return {
        "x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
        "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
        "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
    }[axis]


def quaternion_rotation(axis_vec, t):
    """Independent reference: rotate by the unit quaternion q = (cos t/2, sin t/2 k), v' = q v q*."""
    k = np.asarray(axis_vec, float) / np.linalg.norm(axis_vec)
    w, xyz = math.cos(t / 2), math.sin(t / 2) * k

    def qmul(a, b):
        aw, av = a
        bw, bv = b
        return aw * bw - av @ bv, aw * bv + bw * av + np.cross(av, bv)

    cols = []
    for e in np.eye(3):
        _, v = qmul(qmul((w, xyz), (0.0, e)), (w, -xyz))
        cols.append(v)
    return np.stack(cols, 1)


@pytest.mark.parametrize("axis,fn,vec", [("x", g.rotate_x, [1, 0, 0]), ("y", g.rotate_y, [0, 1, 0]),
                                         ("z", g.rotate_z, [0, 0, 1])])
def test_rotations(axis, fn, vec):
    for t in (0.0, 0.3, -1.2, math.pi / 2, 2.5):
        m = np.asarray(fn(t))
        assert m.dtype == np.float32 and m.shape == (4, 4)
        assert np.allclose(m[:3, :3], lecture_rotation(axis, t), atol=1e-6)
        assert np.allclose(m[:3, :3], quaternion_rotation(vec, t), atol=1e-6)
        assert np.allclose(m[3], [0, 0, 0, 1]) and np.allclose(m[:3, 3], 0)
        assert np.allclose(np.asarray(g.rotate_axis(vec, t))[:3, :3], quaternion_rotation(vec, t), atol=1e-6)


def test_rotate_axis_general():
    axis = [1.0, -2.0, 0.5]
    assert np.allclose(np.asarray(g.rotate_axis(axis, 0.7))[:3, :3], quaternion_rotation(axis, 0.7), atol=1e-6)


def test_right_handed_active():
    # +90 degrees about z takes +x to +y (counter-clockwise seen from +z).
    p = g.transform_points(g.rotate_z(math.pi / 2), jnp.array([1.0, 0, 0]))
    assert np.allclose(p, [0, 1, 0], atol=1e-6)


def test_translate_scale_shear_homogeneous():
    t = np.asarray(g.translate([1.0, 2.0, 3.0]))
    assert np.allclose(t, [[1, 0, 0, 1], [0, 1, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1]])
    # The notes print diag(s1, s1, s3); the intended scaling is diag(s1, s2, s3).
    assert np.allclose(np.asarray(g.scale([2.0, 3.0, 4.0]))[:3, :3], np.diag([2, 3, 4]))
    assert np.allclose(np.asarray(g.shear(xz=1.0, yz=1.0))[:3, :3], [[1, 0, 1], [0, 1, 1], [0, 0, 1]])
    # Block form of lecture notes 1.2: [[M, t], [0, 1]] [x, 1] = [M x + t, 1].
    m, tv, x = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 2.0]]), np.array([1, 2, 3.0]), np.array([0.5, -1, 2])
    h = g.local_to_world(m, tv)
    assert np.allclose(np.asarray(h) @ np.append(x, 1), np.append(m @ x + tv, 1), atol=1e-6)


def test_local_to_world_with_and_without_homogeneous():
    r = np.asarray(g.rotate_axis([0.3, 1.0, -0.2], 1.1))[:3, :3]
    t = np.array([4.0, -1.0, 2.0])
    pts = np.random.default_rng(0).normal(size=(10, 3))
    a = g.transform_points(g.local_to_world(r, t), pts)
    b = g.local_to_world_affine(r, t, pts)
    assert np.allclose(a, b, atol=1e-5)
    assert np.allclose(b, pts @ r.T + t, atol=1e-5)


def test_compose_order():
    # compose(A, B) applies B first: rotate then translate.
    m = g.compose(g.translate([1.0, 0, 0]), g.rotate_z(math.pi / 2))
    assert np.allclose(g.transform_points(m, jnp.array([1.0, 0, 0])), [1, 1, 0], atol=1e-6)


@pytest.mark.parametrize("near,far", [(0.1, 100.0), (1.0, 2.0), (1e-3, 1e4)])
def test_perspective_maps_near_far(near, far):
    with jax.enable_x64(True):
        rx, ry = 0.7, 0.4
        p = np.asarray(g.perspective(rx, ry, near, far), np.float64)
        # Lecture notes 3.1.2, entry by entry.
        expect = np.array([[1 / rx, 0, 0, 0], [0, 1 / ry, 0, 0],
                           [0, 0, (near + far) / (near - far), 2 * near * far / (near - far)], [0, 0, -1, 0]])
        assert np.allclose(p, expect)
        for z, ndc in ((-near, -1.0), (-far, 1.0)):
            c = p @ np.array([0.0, 0.0, z, 1.0])
            assert np.isclose(c[2] / c[3], ndc, rtol=1e-12, atol=1e-12)
        # Film corners (x = rx |z|, y = ry |z|) map to NDC +-1.
        c = p @ np.array([rx * 5, -ry * 5, -5.0, 1.0])
        assert np.allclose(c[:2] / c[3], [1, -1])


def test_look_at_and_viewport():
    m = g.look_at(jnp.array([3.0, 0, 0]), jnp.array([0.0, 0, 0]), jnp.array([0.0, 0, 1]))
    # The target is straight ahead on -z at distance 3; world up (z) is camera +y.
    assert np.allclose(g.transform_points(m, jnp.zeros(3)), [0, 0, -3], atol=1e-6)
    assert np.allclose(g.transform_vectors(m, jnp.array([0.0, 0, 1])), [0, 1, 0], atol=1e-6)
    assert np.allclose(np.asarray(m)[:3, :3] @ np.asarray(m)[:3, :3].T, np.eye(3), atol=1e-6)
    vp = g.viewport(8, 4)
    # Pixel (i=1, j=2) centre: NDC x = 2*2.5/8 - 1, y = 1 - 2*1.5/4 maps to window (2.5, 1.5).
    x, y = 2 * 2.5 / 8 - 1, 1 - 2 * 1.5 / 4
    assert np.allclose(np.asarray(vp) @ np.array([x, y, -1, 1.0]), [2.5, 1.5, 0, 1])


def test_pinhole():
    h, a, b = 2.0, 0.1, -0.2
    q = np.asarray(g.pinhole(h, a, b)) @ np.array([1.0, 2.0, 4.0, 1.0])
    assert np.allclose(q[:3] / q[3], [h * 1 / 4 + a, h * 2 / 4 + b, h])


def test_describe_exam_matrices():
    t1 = np.eye(4)
    t2 = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 1], [0, 0, 0, 1.0]])
    t3 = np.array([[0, 1, 0, 0], [-1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    t4 = np.array([[1, 0, 1, 0], [0, 1, 1, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    assert g.describe_matrix(t1).kind == "identity"
    d2 = g.describe_matrix(t2)
    assert d2.kind == "translation" and np.allclose(d2.translation, [0, 0, 1])
    d3 = g.describe_matrix(t3)
    assert d3.kind == "rotation" and np.allclose(d3.axis, [0, 0, 1]) and np.isclose(d3.angle_deg, -90)
    assert np.allclose(t3, np.asarray(g.rotate_z(-math.pi / 2)), atol=1e-7)  # exam's T3 = Rz(-90 deg)
    d4 = g.describe_matrix(t4)
    assert d4.kind == "shear" and "x += 1 z" in d4.text and "y += 1 z" in d4.text
    assert g.describe_matrix(np.asarray(g.perspective(1, 1, 0.1, 10))).kind == "projection"
    assert g.describe_matrix(np.asarray(g.scale([1, 2, 3]))).kind == "scale"
    with pytest.raises(ValueError, match="shape"):
        g.describe_matrix(np.eye(3))


def test_transforms_differentiable_and_jittable():
    f = jax.jit(lambda t: jnp.sum(g.rotate_z(t) @ jnp.array([1.0, 0, 0, 1])))
    assert np.isclose(float(jax.grad(f)(0.0)), 1.0)  # d/dt (cos t + sin t) at 0

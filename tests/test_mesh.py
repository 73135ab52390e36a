"""Mesh generators, normals, validation and OBJ files."""

from __future__ import annotations

from collections import Counter

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgfx.geometry.mesh import (
    cube,
    euler_characteristic,
    face_normals,
    icosphere,
    plane_mesh,
    uv_sphere,
    validate_mesh,
    vertex_normals,
)
from jaxgfx.geometry.obj import read_obj, write_obj

# Compiling is most of this module's time: its programs are compiled unoptimised
# (tests/conftest.py, unoptimised_programs).
pytestmark = pytest.mark.usefixtures("unoptimised_programs")


def edge_face_counts(faces: np.ndarray) -> Counter:
    """Independent edge count: how many faces hold each undirected edge."""
    c: Counter = Counter()
    for a, b, cc in faces.tolist():
        for p, q in ((a, b), (b, cc), (cc, a)):
            c[frozenset((p, q))] += 1
    return c


def check_closed_outward(verts: np.ndarray, faces: np.ndarray) -> None:
    counts = edge_face_counts(faces)
    assert set(counts.values()) == {2}, "every edge in exactly two faces"
    v_count, e_count, f_count = len(np.unique(faces)), len(counts), len(faces)
    assert v_count - e_count + f_count == 2  # Euler characteristic of a sphere
    assert euler_characteristic(faces) == 2
    a, b, c = (verts[faces[:, k]] for k in range(3))
    # Convex, centred at the origin: the CCW normal points the same way as the centroid.
    assert np.all(np.einsum("fi,fi->f", np.cross(b - a, c - a), a + b + c) > 0)
    # Consistent orientation: each directed edge appears once (its twin runs the other way).
    directed = Counter(
        (p, q) for f in faces.tolist() for p, q in zip(f, f[1:] + f[:1], strict=True)
    )
    assert max(directed.values()) == 1


@pytest.mark.parametrize("level", [0, 1, 2, 3])
def test_icosphere(level):
    verts, faces = icosphere(level)
    assert verts.dtype == np.float64 and faces.dtype == np.int32
    assert faces.shape == (20 * 4**level, 3)
    assert verts.shape == (10 * 4**level + 2, 3)
    # Each vertex is normalised once in float64: |v| = 1 to a few ulps.
    np.testing.assert_allclose(np.linalg.norm(verts, axis=1), 1.0, rtol=0, atol=1e-15 * 4)
    check_closed_outward(verts, faces)
    if level == 0:  # the regular icosahedron: all 30 edges equal
        counts = edge_face_counts(faces)
        lengths = [np.linalg.norm(verts[min(e)] - verts[max(e)]) for e in counts]
        np.testing.assert_allclose(lengths, lengths[0], rtol=1e-14)


def test_other_generators():
    for verts, faces in (uv_sphere(5, 7), cube()):
        check_closed_outward(verts, faces)
    verts, faces = uv_sphere(5, 7)
    assert faces.shape == (2 * 7 * 4, 3) and verts.shape == (4 * 7 + 2, 3)
    np.testing.assert_allclose(np.linalg.norm(verts, axis=1), 1.0, atol=1e-15 * 4)
    verts, faces = cube()
    assert verts.shape == (8, 3) and faces.shape == (12, 3)
    np.testing.assert_array_equal(np.abs(verts), 1.0)
    verts, faces = plane_mesh(2.0, 3)
    assert verts.shape == (16, 3) and faces.shape == (18, 3)
    np.testing.assert_array_equal(verts.min(0), [-2, -2, 0])
    np.testing.assert_array_equal(verts.max(0), [2, 2, 0])
    a, b, c = (verts[faces[:, k]] for k in range(3))
    assert np.all(np.cross(b - a, c - a)[:, 2] > 0)  # faces +z
    report = validate_mesh(verts, faces)
    assert report.ok and report.n_boundary_edges == 12 and not report.closed
    assert euler_characteristic(faces) == 1  # a disc
    with pytest.raises(ValueError, match="level"):
        icosphere(-1)
    with pytest.raises(ValueError, match="n_lon"):
        uv_sphere(4, 2)


def test_vertex_normals_of_sphere_are_positions():
    verts, faces = icosphere(3)
    normals = np.asarray(vertex_normals(verts, faces))
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-6)
    # Area-weighted normals are first-order accurate in general (Meek & Walton 2000): the angle to
    # the true normal is O(h), h the longest edge (0.165 at level 3). The icosphere's rings are
    # not symmetric, so the O(h) term is there: measured 0.072 h at levels 2-5 (0.0118 rad here).
    # Allow h / 4; a flipped or badly weighted sum misses by far more.
    edge = np.linalg.norm(verts[faces[:, 0]] - verts[faces[:, 1]], axis=1).max()
    cos = np.sum(normals * verts, axis=1)
    assert np.min(cos) > np.cos(edge / 4)
    # Independent reference for the weighting: sum over faces of area * unit normal, per vertex.
    ref = np.zeros_like(verts)
    for a, b, c in faces.tolist():
        cross = np.cross(verts[b] - verts[a], verts[c] - verts[a])
        area, unit = 0.5 * np.linalg.norm(cross), cross / np.linalg.norm(cross)
        for i in (a, b, c):
            ref[i] += area * unit
    ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    np.testing.assert_allclose(normals, ref, rtol=0, atol=1e-6)  # float32: a few ulps of 1
    fn = np.asarray(face_normals(verts, faces))
    centroids = verts[faces].mean(axis=1)
    centroids /= np.linalg.norm(centroids, axis=1, keepdims=True)
    assert np.min(np.sum(fn * centroids, axis=1)) > np.cos(0.05)  # flat face vs sphere, ~edge/2


def test_vertex_normals_safe_at_zero_area():
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0], [5, 5, 5]], np.float32)
    faces = np.array([[0, 1, 2], [0, 1, 3]])  # face 1 is collinear (zero area); vertex 4 unused
    n = np.asarray(vertex_normals(verts, faces))
    np.testing.assert_allclose(n[:3], [[0, 0, 1]] * 3, atol=1e-7)
    np.testing.assert_array_equal(n[3:], 0.0)  # only in the zero-area face / in no face
    np.testing.assert_array_equal(np.asarray(face_normals(verts, faces))[1], 0.0)
    g = jax.grad(lambda v: jnp.sum(vertex_normals(v, faces) ** 2))(jnp.asarray(verts))
    assert np.all(np.isfinite(np.asarray(g)))


def test_validate_mesh_reports_by_index():
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [np.nan, 0, 0], [2, 0, 0.0]])
    faces = np.array(
        [[0, 1, 2], [0, 1, 3], [0, 1, 5], [0, 1, 9], [2, 2, 3], [1, 2, 4]]
    )  # 2: zero area & edge (0,1) in 3 faces, 3: out of range, 4: repeated index, 5: NaN vertex
    r = validate_mesh(verts, faces)
    assert r.out_of_range_faces.tolist() == [3]
    assert r.nonfinite_vertices.tolist() == [4]
    assert r.repeated_index_faces.tolist() == [4]
    assert 2 in r.zero_area_faces.tolist() and 4 in r.zero_area_faces.tolist()
    assert r.nonmanifold_edges.tolist() == [[0, 1]]
    assert not r.ok and len(r.errors) == 2
    assert "faces [3]" in str(r) and "vertices [4]" in str(r)
    assert validate_mesh(*icosphere(1)).ok
    with pytest.raises(ValueError, match=r"faces must have shape \(F, 3\)"):
        validate_mesh(verts, faces[:, :2])


def test_obj_roundtrip(tmp_path):
    rng = np.random.default_rng(0)
    verts, faces = icosphere(1)
    verts = verts * rng.uniform(0.5, 2.0, (len(verts), 1))  # arbitrary float64 bits
    path = tmp_path / "ball.obj"
    write_obj(path, verts, faces)
    v2, f2 = read_obj(path)
    assert v2.dtype == np.float64 and f2.dtype == np.int32
    np.testing.assert_array_equal(v2, verts)  # repr round-trips float64 exactly
    np.testing.assert_array_equal(f2, faces)


def test_read_obj_forms(tmp_path):
    text = """# a quad and a triangle, written every way OBJ allows
mtllib x.mtl
o thing
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0 1.0
v 0 0 2 2.0
vt 0 0
vn 0 0 1
usemtl red
s off
f 1/1/1 2/1/1 3/1/1 4/1/1
f -1//1 -5//1 \\
  -4//1
f 2/1 3/1 5/1
"""
    path = tmp_path / "forms.obj"
    path.write_text(text)
    v, f = read_obj(path)
    np.testing.assert_array_equal(v[4], [0, 0, 1])  # w = 2 divides
    # Quad fan-triangulated (0, k, k+1); negative indices count back from the newest vertex.
    np.testing.assert_array_equal(f, [[0, 1, 2], [0, 2, 3], [4, 0, 1], [1, 2, 4]])


@pytest.mark.parametrize(
    "body, line, message",
    [
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 0\n", 4, "index 0 is invalid"),
        ("v 0 0 0\nv 1 0 0\n\nf 1 2 3\n", 4, "not defined yet"),
        ("v 0 0 0\nv 1 x 0\n", 2, "must be numbers"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\n", 4, "at least 3"),
        ("v 0 0 0\nvv 1 0 0\n", 2, "unknown OBJ statement"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 a/2 3\n", 4, "must start with an integer"),
        ("v 0 nan 0\n", 1, "NaN/inf"),
    ],
)
def test_read_obj_errors_name_the_line(tmp_path, body, line, message):
    path = tmp_path / "bad.obj"
    path.write_text(body)
    with pytest.raises(ValueError, match=rf"bad\.obj:{line}: .*{message}"):
        read_obj(path)


def test_write_obj_refuses_bad_input(tmp_path):
    verts, faces = cube()
    with pytest.raises(ValueError, match="outside"):
        write_obj(tmp_path / "x.obj", verts, faces + 8)
    bad = verts.copy()
    bad[3] = np.inf
    with pytest.raises(ValueError, match=r"vertices \[3\]"):
        write_obj(tmp_path / "x.obj", bad, faces)

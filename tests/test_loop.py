"""Loop subdivision against an independent, loop-based float64 reference, plus its properties."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgfx.geometry.loop import (
    loop_apply,
    loop_limit_positions,
    loop_subdivide,
    loop_topology,
)
from jaxgfx.geometry.mesh import cube, validate_mesh

# Compiling is most of this module's time: its programs are compiled unoptimised
# (tests/conftest.py, unoptimised_programs).
pytestmark = pytest.mark.usefixtures("unoptimised_programs")

# ---------------------------------------------------------------------------------------------
# Reference: one Loop step written the slow, obvious way (dicts and Python loops, float64).
# ---------------------------------------------------------------------------------------------


def reference_beta(n: int) -> float:
    # Loop (1987): beta(n) = (1/n) (5/8 - (3/8 + 1/4 cos(2 pi / n))^2)
    c = 3.0 / 8.0 + 0.25 * math.cos(2.0 * math.pi / n)
    return (5.0 / 8.0 - c * c) / n


def reference_loop_step(verts: np.ndarray, faces: np.ndarray):
    """Returns (moved old vertices (V, 3), {edge (a, b) with a < b: new edge point})."""
    edge_opposite: dict[tuple[int, int], list[int]] = {}
    neighbours: dict[int, set[int]] = {i: set() for i in range(len(verts))}
    for a, b, c in faces.tolist():
        for p, q, r in ((a, b, c), (b, c, a), (c, a, b)):
            edge_opposite.setdefault((min(p, q), max(p, q)), []).append(r)
            neighbours[p].add(q)
            neighbours[q].add(p)
    boundary_neighbours: dict[int, list[int]] = {i: [] for i in range(len(verts))}
    for (p, q), opp in edge_opposite.items():
        if len(opp) == 1:
            boundary_neighbours[p].append(q)
            boundary_neighbours[q].append(p)

    edge_points = {}
    for (p, q), opp in edge_opposite.items():
        if len(opp) == 2:
            edge_points[(p, q)] = (
                3 / 8 * verts[p] + 3 / 8 * verts[q] + 1 / 8 * verts[opp[0]] + 1 / 8 * verts[opp[1]]
            )
        else:
            edge_points[(p, q)] = 0.5 * verts[p] + 0.5 * verts[q]

    moved = np.array(verts, dtype=np.float64)
    for i in range(len(verts)):
        if boundary_neighbours[i]:
            b1, b2 = boundary_neighbours[i]
            moved[i] = 1 / 8 * verts[b1] + 3 / 4 * verts[i] + 1 / 8 * verts[b2]
        elif neighbours[i]:
            n = len(neighbours[i])
            beta = reference_beta(n)
            total = np.zeros(3)
            for j in neighbours[i]:
                total += verts[j]
            moved[i] = (1 - n * beta) * verts[i] + beta * total
    return moved, edge_points


# ---------------------------------------------------------------------------------------------
# Test meshes: a closed bipyramid and an open fan around a vertex of valence n.
# ---------------------------------------------------------------------------------------------


def bipyramid(n: int, rng: np.random.Generator):
    """Closed: two apices of valence n, n equator vertices of valence 4. Jittered positions."""
    ang = 2 * np.pi * np.arange(n) / n
    ring = np.stack([np.cos(ang), np.sin(ang), np.zeros(n)], 1)
    verts = np.concatenate([ring, [[0, 0, 1.0], [0, 0, -1.0]]])
    verts = verts + 0.1 * rng.standard_normal(verts.shape)
    top, bottom = n, n + 1
    faces = [[i, (i + 1) % n, top] for i in range(n)] + [[(i + 1) % n, i, bottom] for i in range(n)]
    return verts, np.array(faces)


def fan(n: int, rng: np.random.Generator):
    """Open: centre vertex 0 interior with valence n, ring vertices on the boundary."""
    ang = 2 * np.pi * np.arange(n) / n
    ring = np.stack([np.cos(ang), np.sin(ang), 0.3 * np.sin(2 * ang)], 1)
    verts = np.concatenate([[[0, 0, 0.5]], ring]) + 0.05 * rng.standard_normal((n + 1, 3))
    faces = [[0, 1 + i, 1 + (i + 1) % n] for i in range(n)]
    return verts, np.array(faces)


VALENCES = [3, 4, 5, 6, 7, 8]


def test_beta_known_values():
    # beta(3) = 3/16 (Warren's simplification agrees there); beta(6) = 1/16 is the regular case.
    topo3 = loop_topology(np.array([[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]]), 4)  # tetrahedron
    row0 = topo3.rows == 0
    weights = dict(zip(topo3.cols[row0].tolist(), topo3.weights[row0].tolist(), strict=True))
    # Exact in float64: 3/16 and 1 - 3 * 3/16 = 7/16 are dyadic rationals, computed with one
    # rounding each from cos(2 pi / 3) = -1/2 (+- 1 ulp), so 1e-15 is a few ulps.
    assert weights[0] == pytest.approx(7 / 16, abs=1e-15)
    for j in (1, 2, 3):
        assert weights[j] == pytest.approx(3 / 16, abs=1e-15)
    assert reference_beta(6) == pytest.approx(1 / 16, abs=1e-16)


@pytest.mark.parametrize("builder", [bipyramid, fan], ids=["closed", "open"])
def test_one_step_matches_reference(builder):
    rng = np.random.default_rng(7)
    with jax.enable_x64(True):
        for n in VALENCES:
            verts, faces = builder(n, rng)
            out_v, out_f = loop_subdivide(jnp.asarray(verts), faces)
            out_v = np.asarray(out_v)
            assert out_v.dtype == np.float64
            moved, edge_points = reference_loop_step(verts, faces)
            # Both sides sum at most n + 1 float64 terms of size ~1: a few ulps, 1e-13 is ample.
            np.testing.assert_allclose(out_v[: len(verts)], moved, rtol=0, atol=1e-13)
            # Documented layout: children of face f are rows 4f..4f+3, (a, ab, ca), (b, bc, ab), ...
            assert out_f.shape == (4 * len(faces), 3)
            for fi, (a, b, c) in enumerate(faces.tolist()):
                kids = out_f[4 * fi : 4 * fi + 4]
                assert kids[:3, 0].tolist() == [a, b, c]
                ab, bc, ca = kids[0, 1], kids[1, 1], kids[2, 1]
                assert kids.tolist() == [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
                for (p, q), new in ((a, b), ab), ((b, c), bc), ((c, a), ca):
                    ref = edge_points[(min(p, q), max(p, q))]
                    np.testing.assert_allclose(out_v[new], ref, rtol=0, atol=1e-13)
            assert len(out_v) == len(verts) + len(edge_points)


def test_jit_matches_eager_and_weights_are_affine():
    rng = np.random.default_rng(1)
    verts, faces = fan(5, rng)
    topo = loop_topology(faces, len(verts))
    # Every row of S sums to 1 (affine invariance); exact up to float64 rounding of ~n terms.
    sums = np.bincount(topo.rows, weights=topo.weights, minlength=topo.n_out)
    np.testing.assert_allclose(sums, 1.0, rtol=0, atol=1e-15 * 8)
    eager = loop_apply(verts.astype(np.float32), topo)
    jitted = jax.jit(loop_apply)(verts.astype(np.float32), topo)
    # Same ops, same order; XLA may fuse differently, so allow a float32 ulp or two.
    np.testing.assert_allclose(np.asarray(jitted), np.asarray(eager), rtol=0, atol=1e-6)


def test_cube_converges():
    verts, faces = cube()
    v, f = verts.astype(np.float32), faces
    displacement = []
    for _ in range(4):
        new_v, new_f = loop_subdivide(v, f)
        new_v = np.asarray(new_v)
        # Old vertices keep their indices, so rows [:V] are the same vertices, moved.
        displacement.append(float(np.max(np.linalg.norm(new_v[: len(v)] - v, axis=1))))
        v, f = new_v, new_f
    assert all(b < a for a, b in zip(displacement, displacement[1:], strict=False)), displacement
    # Why 1/4: S reproduces linear functions, so a vertex moves only by the quadratic (and higher)
    # part of its neighbourhood, and that part shrinks each step by the eigenvalue of the quadratic
    # modes: 3/8 + cos(4 pi / n) / 4 or 5/8 - n beta(n), which is 1/4 at valence 6 and below 1/4 at
    # valence 4 (1/8 and 0.14). Higher modes decay faster, so the ratio tends to 1/4 from below;
    # 0.3 leaves room for the transient of the first step and float32 rounding.
    ratios = np.array(displacement[1:]) / np.array(displacement[:-1])
    assert np.all(ratios < 0.3), ratios
    report = validate_mesh(np.asarray(v), f)
    assert report.closed and not report.errors


def test_limit_positions_are_invariant_under_subdivision():
    # The limit point of a vertex does not depend on the level: the limit mask is the left
    # eigenvector (eigenvalue 1) of the local subdivision matrix. This checks chi(n) and the
    # 1/6-2/3-1/6 boundary mask (fan: boundary ring + interior valence 5; cube: valences 4 and 6).
    rng = np.random.default_rng(3)
    with jax.enable_x64(True):
        for verts, faces in [fan(5, rng), cube(), bipyramid(7, rng)]:
            v0 = jnp.asarray(verts, jnp.float64)
            lim0 = loop_limit_positions(v0, faces)
            v1, f1 = loop_subdivide(v0, faces, iterations=2)
            lim2 = loop_limit_positions(v1, f1)
            # Sums of O(10) terms through two levels: float64 rounding, 1e-12 leaves margin.
            np.testing.assert_allclose(
                np.asarray(lim2[: len(verts)]), np.asarray(lim0), rtol=0, atol=1e-12
            )
            # And the same through loop_subdivide(limit=True).
            v_lim, _ = loop_subdivide(v0, faces, iterations=2, limit=True)
            np.testing.assert_allclose(np.asarray(v_lim), np.asarray(lim2), rtol=0, atol=1e-12)
            # It is not the identity: a non-trivial check.
            assert np.max(np.abs(np.asarray(lim0) - verts)) > 1e-3


def test_gradient_matches_finite_differences():
    rng = np.random.default_rng(11)
    verts, faces = fan(5, rng)
    with jax.enable_x64(True):
        n_out = loop_subdivide(verts, faces, iterations=2)[0].shape[0]
        weights = jnp.asarray(rng.standard_normal((n_out, 3)))

        def loss(v):
            out, _ = loop_subdivide(v, faces, iterations=2)
            return jnp.sum(jnp.sin(3.0 * out) * weights)

        v0 = jnp.asarray(verts, jnp.float64)
        grad = np.asarray(jax.grad(loss)(v0))
        assert np.all(np.isfinite(grad)) and np.max(np.abs(grad)) > 1e-3
        h = 1e-5
        for _ in range(3):
            d = rng.standard_normal(verts.shape)
            fd = (float(loss(v0 + h * d)) - float(loss(v0 - h * d))) / (2 * h)
            # Central differences: truncation ~ h^2 |f'''| / 6 ~ 1e-10 * 27 * sum|w| (~30) ~ 1e-8;
            # rounding ~ eps |f| / h ~ 1e-16 * 30 / 1e-5 ~ 3e-10. 1e-6 absolute is a safe margin.
            assert np.sum(grad * d) == pytest.approx(fd, abs=1e-6)


def test_refuses_bad_input():
    tet = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]])
    verts = np.eye(4, 3)
    nonmanifold = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])  # edge (0, 1) in three faces
    with pytest.raises(ValueError, match=r"edge \(0, 1\) is shared by 3 faces \[0, 1, 2\]"):
        loop_subdivide(np.zeros((5, 3)), nonmanifold)
    with pytest.raises(ValueError, match=r"faces\[3\] = \[1, 3, 9\]"):
        loop_subdivide(verts, np.array([[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 9]]))
    bad = verts.copy()
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"vertices\[2\]"):
        loop_subdivide(bad, tet)
    with pytest.raises(ValueError, match=r"faces\[1\] = \[2, 2, 3\] repeats"):
        loop_subdivide(verts, np.array([[0, 1, 2], [2, 2, 3]]))
    bowtie = np.array([[0, 1, 2], [0, 3, 4]])  # two triangles touching at vertex 0
    with pytest.raises(ValueError, match="vertex 0 lies on 4 boundary edges"):
        loop_subdivide(np.zeros((5, 3)), bowtie)
    with pytest.raises(ValueError, match="iterations"):
        loop_subdivide(verts, tet, iterations=-1)
    with pytest.raises(ValueError, match="shape"):
        loop_subdivide(np.zeros((4, 2)), tet)


# ---------------------------------------------------------------------------------------------
# Against trimesh's subdivide_loop: the same scheme, written by others.
# ---------------------------------------------------------------------------------------------


def _by_position(ours_v, ours_f, theirs_v, theirs_f):
    """Match trimesh's output vertices to ours by position; return (max distance, same faces)."""
    d = np.linalg.norm(theirs_v[:, None, :] - ours_v[None, :, :], axis=-1)
    match = d.argmin(axis=1)
    faces_theirs = {tuple(sorted(match[f])) for f in theirs_f}
    faces_ours = {tuple(sorted(f)) for f in np.asarray(ours_f)}
    return d.min(axis=1).max(), faces_theirs == faces_ours


def _boundary_neighbour_counts(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per boundary vertex: how many boundary vertices it shares an edge with (any edge)."""
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    u, count = np.unique(e, axis=0, return_counts=True)
    boundary = np.unique(u[count == 1])
    on = np.isin(u, boundary).all(axis=1)
    return boundary, np.array([np.sum(on & (u == b).any(axis=1)) for b in boundary])


def test_matches_trimesh_where_both_follow_loops_rules():
    """trimesh 4's ``remesh.subdivide_loop`` on closed meshes (valences 3 to 6, a torus) and on
    an open one (an icosphere with one vertex's fan cut out): the same vertices to 1e-12 and the
    same faces. trimesh's boundary rule averages every boundary vertex that a boundary vertex
    shares an edge with, which is Loop's ``3/4 v + 1/8 (b1 + b2)`` only while the two
    boundary-edge neighbours are the only ones; on a triangulated grid a corner's diagonal
    joins two boundary vertices across an interior edge, and there (only there) trimesh's
    vertices differ while ours follow the rule (docs/geometry.md)."""
    trimesh = pytest.importorskip("trimesh")
    from trimesh import remesh

    rng = np.random.default_rng(7)
    ico = trimesh.creation.icosphere(subdivisions=1)
    holed = ico.faces[~(ico.faces == 0).any(axis=1)]
    torus = trimesh.creation.torus(1.0, 0.3, major_sections=8, minor_sections=6)
    meshes = {
        "tetrahedron": ([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]],
                        [[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]]),
        "box": (trimesh.creation.box().vertices, trimesh.creation.box().faces),
        "icosphere": (ico.vertices, ico.faces),
        "torus": (torus.vertices, torus.faces),
        "icosphere with a hole": (ico.vertices[1:], holed - 1),
    }
    for name, (v, f) in meshes.items():
        v = np.asarray(v, np.float64) + 0.05 * rng.normal(size=np.shape(v))
        f = np.asarray(f)
        with jax.enable_x64(True):
            ov, of = loop_subdivide(v, f, iterations=1)
            ov = np.asarray(ov)
        tv, tf = remesh.subdivide_loop(v, f, iterations=1)
        dist, same_faces = _by_position(ov, of, tv, tf)
        assert len(tv) == len(ov) and same_faces, name
        assert dist < 1e-12, (name, dist)

    # A 5 x 4 grid of quads split along one diagonal: two corners' diagonals join boundary
    # vertices. Old vertices come first in both outputs.
    gx, gy = np.meshgrid(np.arange(5.0), np.arange(4.0))
    v = np.stack([gx.ravel(), gy.ravel(), np.zeros(20)], -1) + 0.05 * rng.normal(size=(20, 3))
    quads = [(r * 5 + c, r * 5 + c + 1, (r + 1) * 5 + c + 1, (r + 1) * 5 + c)
             for r in range(3) for c in range(4)]
    f = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])
    with jax.enable_x64(True):
        ov = np.asarray(loop_subdivide(v, f, iterations=1)[0])
    tv, _ = remesh.subdivide_loop(v, f, iterations=1)
    boundary, neighbours = _boundary_neighbour_counts(f)
    ref_even, _ = reference_loop_step(v, f)
    np.testing.assert_allclose(ov[:20], ref_even, rtol=0, atol=1e-12)
    differs = np.abs(tv[:20] - ov[:20]).max(axis=1) > 1e-9
    np.testing.assert_array_equal(np.flatnonzero(differs), boundary[neighbours > 2])
    assert differs.sum() >= 2

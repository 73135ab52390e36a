"""Tests of exercise 11 (Loop subdivision); references from :mod:`jaxgfx.geometry`
(``loop_beta``, ``loop_subdivide``, ``loop_topology``, ``icosphere``, ``plane_mesh``)."""

from __future__ import annotations

import numpy as np

from ...geometry import icosphere, loop_beta, loop_subdivide, loop_topology, plane_mesh
from ._case import Case, arr, call, f32, f64

MODULE = "11_loop"
REFERENCE = "jaxgfx.geometry (loop_beta, loop_subdivide, loop_topology, icosphere, plane_mesh)"

FORBID = ("jaxgfx.geometry.loop.loop_subdivide", "jaxgfx.geometry.loop.loop_apply",
          "jaxgfx.geometry.loop.loop_topology", "jaxgfx.geometry.loop.loop_beta")


def _fan(rng, n):
    """A centre vertex 0 with a closed ring of n neighbours 1..n: the centre is interior, the
    ring edges are boundary edges."""
    angles = np.sort(rng.uniform(0, 2 * np.pi, n)) if n > 3 else np.array([0.0, 2.1, 4.2])
    ring = np.stack([np.cos(angles), np.sin(angles), rng.uniform(-0.3, 0.3, n)], 1) * rng.uniform(0.8, 1.2, (n, 1))
    verts = np.concatenate([rng.uniform(-0.1, 0.1, (1, 3)), ring])
    faces = np.array([[0, 1 + i, 1 + (i + 1) % n] for i in range(n)])
    return f32(verts), faces


def build(rng: np.random.Generator, *, hidden: bool, seed: int) -> list[Case]:
    cases = []
    ns = np.arange(3, 13)
    if hidden:  # other valences too, in another order
        ns = rng.permutation(np.concatenate([ns, rng.integers(13, 64, 6)]))
    ns = f32(ns)
    cases.append(Case(
        "loop_beta.values", "loop_beta", 1.5, [call(ns)], [np.asarray(loop_beta(f64(ns)))],
        {"kind": "allclose", "atol": 1e-7, "rtol": 1e-5}, forbid=FORBID,
        description="beta(n) for valences 3..12 (beta(3) = 3/16, beta(6) = 1/16)",
    ))
    calls, exp = [], []
    for _ in range(4):
        a, b, c, d = rng.uniform(-1, 1, (4, 3))
        verts = f32([a, b, c, d])
        faces = np.array([[0, 1, 2], [1, 0, 3]])
        out = arr(loop_subdivide(f64(verts), faces)[0])
        e = int(np.flatnonzero((loop_topology(faces, 4).edges == [0, 1]).all(1))[0])
        calls.append(call(*verts))
        exp.append(out[4 + e])  # odd vertices follow the 4 old ones, in the topology's edge order
    # Weighted sums of 4 points of size <= 1.7: a few roundings.
    cases.append(Case(
        "odd_vertex.values", "odd_vertex", 1.5, calls, exp, {"kind": "allclose", "atol": 2e-6, "partial": True},
        forbid=FORBID, description="3/8 (a + b) + 1/8 (c + d) (from the library's subdivision of two triangles)",
    ))
    calls, exp = [], []
    for n in (3, 5, 6, 7):
        verts, faces = _fan(rng, n)
        out = arr(loop_subdivide(f64(verts), faces)[0])
        calls.append(call(verts[0], verts[1:]))
        exp.append(out[0])
    cases.append(Case(
        "even_vertex.values", "even_vertex", 1.5, calls, exp, {"kind": "allclose", "atol": 2e-6, "partial": True},
        forbid=FORBID, description="interior vertex of valence 3, 5, 6, 7 (from the library on a fan)",
    ))
    calls_o, exp_o, calls_e, exp_e = [], [], [], []
    for n in (4, 6):
        verts, faces = _fan(rng, n)
        out = arr(loop_subdivide(f64(verts), faces)[0])
        edges = loop_topology(faces, len(verts)).edges
        e = int(np.flatnonzero((edges == [1, 2]).all(1))[0])
        calls_o.append(call(verts[1], verts[2]))
        exp_o.append(out[len(verts) + e])
        calls_e.append(call(verts[2], verts[1], verts[3]))  # ring vertex 2: boundary neighbours 1, 3
        exp_e.append(out[2])
    cases.append(Case(
        "boundary_odd.values", "boundary_odd", 1.0, calls_o, exp_o, {"kind": "allclose", "atol": 2e-6},
        forbid=FORBID, description="boundary edge: the midpoint",
    ))
    cases.append(Case(
        "boundary_even.values", "boundary_even", 1.0, calls_e, exp_e, {"kind": "allclose", "atol": 2e-6},
        forbid=FORBID, description="boundary vertex: 1/8, 3/4, 1/8",
    ))
    tet_v = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float) + rng.uniform(-0.2, 0.2, (4, 3))
    tet_f = np.array([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]])
    ico_v, ico_f = icosphere(0)
    ico_v = ico_v * rng.uniform(0.8, 1.2, (len(ico_v), 1))
    calls, exp = [], []
    for v, f in ((tet_v, tet_f), (ico_v, ico_f)):
        v32 = f32(v)
        out = arr(loop_subdivide(f64(v32), f)[0])
        calls.append(call(v32, np.asarray(f, np.int32)))
        exp.append((out, np.int64(4 * len(f))))
    # Positions are short weighted sums of coordinates <= 1.4: a few ulp.
    cases.append(Case(
        "subdivide.closed", "subdivide", 2.0, calls, exp, {"kind": "loop_mesh", "atol": 1e-5, "partial": True},
        forbid=FORBID, description="one step of a tetrahedron and an icosahedron (valences 3 and 5)",
    ))
    pv, pf = plane_mesh(1.0, 2)
    pv = pv + np.concatenate([rng.uniform(-0.1, 0.1, (len(pv), 2)), rng.uniform(-0.3, 0.3, (len(pv), 1))], 1)
    pv32 = f32(pv)
    out = arr(loop_subdivide(f64(pv32), pf)[0])
    cases.append(Case(
        "subdivide.open", "subdivide", 1.5, [call(pv32, np.asarray(pf, np.int32))], [(out, np.int64(4 * len(pf)))],
        {"kind": "loop_mesh", "atol": 1e-5}, forbid=FORBID,
        description="one step of an open grid: boundary edges and vertices follow the boundary rules",
    ))
    return cases

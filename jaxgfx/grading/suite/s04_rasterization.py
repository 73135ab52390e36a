"""Tests of exercise 04 (rasterization); reference: the library rasterizer when it exists
(``jaxgfx.raster.rasterize``), else the float64 loops of :mod:`jaxgfx.grading._refs`.

Vertices lie on a grid of 1/32 NDC units and pixel centres are odd multiples of 1/W, so every
edge function is a small dyadic rational, exact in float32 as in float64: coverage (including the
ties of the top-left rule) must match bit for bit, with no tolerance.
"""

from __future__ import annotations

import numpy as np

from .. import _refs
from ._case import Case, call, f32

MODULE = "04_rasterization"
REFERENCE = "jaxgfx.grading._refs (float64 loops); rasterize: jaxgfx.raster.rasterize when it agrees with them"


def _grid_tri(rng, lo=-1.0, hi=1.0, min_area=0.05):
    while True:
        v = np.round(rng.uniform(lo, hi, (3, 2)) * 32) / 32
        if abs(_refs.edge(v[0], v[1], v[2])) >= 2 * min_area:
            return v


def _centres(h, w):
    x = 2 * (np.arange(w) + 0.5) / w - 1
    y = 1 - 2 * (np.arange(h) + 0.5) / h
    return np.stack(np.meshgrid(x, y), -1).reshape(-1, 2)


def _raster_reference(tris, colors, h, w):
    try:  # the library rasterizer where it imports: same conventions (docs/conventions.md), clip = (x, y, z, 1)
        import jax.numpy as jnp

        from ...raster import rasterize  # type: ignore[import-not-found]

        clip = np.concatenate([tris.reshape(-1, 3), np.ones((tris.shape[0] * 3, 1))], 1)
        faces = np.arange(tris.shape[0] * 3, dtype=np.int32).reshape(-1, 3)
        frags = rasterize(jnp.asarray(clip), jnp.asarray(faces), height=h, width=w)
        tri_id = np.asarray(frags.tri_id)
        depth = np.where(tri_id >= 0, np.asarray(frags.depth, np.float64), np.inf)
        image = np.where((tri_id >= 0)[..., None], np.asarray(colors, np.float64)[np.maximum(tri_id, 0)], 0.0)
        ref_img, ref_depth = _refs.rasterize(tris, colors, h, w)
        if np.array_equal(tri_id >= 0, np.isfinite(ref_depth)) and np.allclose(image, ref_img) and np.allclose(
                np.where(np.isfinite(depth), depth, 0), np.where(np.isfinite(ref_depth), ref_depth, 0), atol=1e-9):
            return image, depth, "jaxgfx.raster.rasterize (agrees with jaxgfx.grading._refs.rasterize)"
    except Exception:  # noqa: BLE001 - not written yet (or a different API): use the loops
        pass
    return (*_refs.rasterize(tris, colors, h, w), "jaxgfx.grading._refs.rasterize (float64 loops)")


def build(rng: np.random.Generator, *, hidden: bool, seed: int) -> list[Case]:
    cases = []
    pts = f32(rng.uniform(-1, 1, (6, 3, 2)))
    # A 2x2 determinant of values <= 2: two products and a difference, |E| <= 8.
    cases.append(Case(
        "edge_function.values", "edge_function", 1.0, [call(*p) for p in pts],
        [np.float64(_refs.edge(*p.astype(np.float64))) for p in pts],
        {"kind": "allclose", "atol": 4e-6, "partial": True}, description="2D cross product E(a, b, p)",
    ))
    tris = [f32(_grid_tri(rng, min_area=0.1)) for _ in range(5)]
    ps = f32(rng.uniform(-1, 1, (5, 2)))
    # Ratios of edge functions over an area >= 0.2 (E >= 0.2): relative error a few ulp of values
    # up to |E| / area <= 8 / 0.2 = 40 -> 4e-5 absolute at worst, typical 1e-6.
    cases.append(Case(
        "barycentric.values", "barycentric", 1.5, [call(t, p) for t, p in zip(tris, ps, strict=True)],
        [_refs.barycentric(t.astype(np.float64), p.astype(np.float64)) for t, p in zip(tris, ps, strict=True)],
        {"kind": "allclose", "atol": 4e-5, "rtol": 1e-6, "partial": True},
        description="barycentric coordinates (also outside the triangle)",
    ))
    degenerate = [f32([[0, 0], [1, 1], [2, 2]]), f32([[0.5, 0.5], [0.5, 0.5], [-1, 0]]), f32(np.zeros((3, 2)))]
    cases.append(Case(
        "barycentric.degenerate", "barycentric", 1.0, [call(t, f32([0.25, 0.25])) for t in degenerate],
        [np.zeros(3) for _ in degenerate], {"kind": "allclose", "atol": 0.0}, tags=("stability",),
        description="zero-area triangles give (0, 0, 0), not NaN",
    ))
    calls, exp = [], []
    centres = _centres(8, 8)
    for _ in range(3):
        t = _grid_tri(rng)
        if rng.uniform() < 0.5:
            t = t[[0, 2, 1]]  # clockwise ones too
        for q in centres[rng.choice(len(centres), 12, replace=False)]:
            calls.append(call(f32(t), f32(q)))
            exp.append(np.bool_(_refs.covers(t, q)))
    cases.append(Case(
        "covers.values", "covers", 1.0, calls, exp, {"kind": "allclose", "dtype": "bool", "partial": True},
        description="pixel-centre coverage of random triangles (either orientation)",
    ))
    # Two triangles sharing edges that run through pixel centres (diagonal, horizontal and
    # vertical edges on the centre grid of a 4x4 image): every centre on a shared edge must be
    # covered by exactly one of them.
    c = 2 * (np.arange(4) + 0.5) / 4 - 1  # -0.75, -0.25, 0.25, 0.75
    quad = [np.array([[c[0], c[0]], [c[3], c[0]], [c[3], c[3]]]), np.array([[c[0], c[0]], [c[3], c[3]], [c[0], c[3]]])]
    strip = [np.array([[c[0], c[1]], [c[3], c[1]], [c[3], c[2]]]), np.array([[c[0], c[1]], [c[3], c[2]], [c[0], c[2]]])]
    calls, exp = [], []
    for pair in (quad, strip):
        for q in _centres(4, 4):
            for t in pair:
                calls.append(call(f32(t), f32(q)))
                exp.append(np.bool_(_refs.covers(t, q)))
    cases.append(Case(
        "covers.top_left", "covers", 1.5, calls, exp, {"kind": "allclose", "dtype": "bool"},
        description="centres exactly on shared edges belong to exactly one triangle (top-left rule)",
    ))
    h = w = 32  # a power of two: pixel centres are dyadic, exact in float32
    n_tri = 6
    tris3 = []
    bases = rng.permutation(np.linspace(-0.6, 0.8, n_tri))  # well separated depth planes, in random order
    for k in range(n_tri):
        t2 = _grid_tri(rng, -1.1, 1.1, min_area=0.2)
        z = bases[k] + np.round(rng.uniform(-0.03, 0.03, 3) * 256) / 256
        tris3.append(np.concatenate([t2, z[:, None]], axis=1))
    tris3 = f32(tris3)
    colors = f32(rng.uniform(0.1, 1.0, (n_tri, 3)))
    img, depth, source = _raster_reference(tris3.astype(np.float64), colors.astype(np.float64), h, w)
    r_call = [call(tris3, colors, height=h, width=w)]
    cases.append(Case(
        "rasterize.image", "rasterize", 2.0, r_call, [img],
        {"kind": "allclose", "atol": 1e-6, "select": 0, "returns": ["image", "depth"], "image": True},
        description="z-buffered image of overlapping triangles (nearest wins)", reference=source,
    ))
    # Depth: a dot product of barycentrics (ratios, exact-ish) with z in [-0.7, 0.9]: 1e-5.
    cases.append(Case(
        "rasterize.depth", "rasterize", 1.0, r_call, [depth],
        {"kind": "allclose", "atol": 1e-5, "select": 1, "returns": ["image", "depth"], "image": True},
        description="z-buffer contents: interpolated NDC z, +inf where empty", reference=source,
    ))
    # Two coplanar overlapping triangles at exactly the same depth: the lower index wins.
    t_a = np.array([[-0.75, -0.75, 0.25], [0.75, -0.75, 0.25], [0.0, 0.75, 0.25]])
    t_b = np.array([[-0.75, 0.75, 0.25], [0.0, -0.75, 0.25], [0.75, 0.75, 0.25]])
    tie_tris = f32([t_a, t_b])
    tie_cols = f32([[1, 0, 0], [0, 0, 1]])
    timg, _, tie_source = _raster_reference(tie_tris.astype(np.float64), tie_cols.astype(np.float64), h, w)
    cases.append(Case(
        "rasterize.ties", "rasterize", 0.5, [call(tie_tris, tie_cols, height=h, width=w)], [timg],
        {"kind": "allclose", "atol": 1e-6, "select": 0, "returns": ["image", "depth"], "image": True},
        description="equal depths: the triangle with the lower index stays", reference=tie_source,
    ))
    cases.append(Case(
        "rasterize.jit", "rasterize", 0.5, [call(tie_tris, tie_cols, height=h, width=w)], None,
        {"kind": "consistent", "atol": 1e-6}, mode="jit", tags=("contract",),
        description="traceable under jax.jit (sizes static)",
    ))
    return cases

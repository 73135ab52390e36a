"""G-buffer cases: zero-area and sliver triangles, vertices exactly on pixel centres (clip w = 1,
so that clip x, y are NDC), in the hard and soft rasterizers and the ray tracer."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from ..raster import rasterize
from ..render import render
from ..scene import load_scene
from ..soft import soft_silhouette
from ._common import EPS32, N, scene_grad
from ._suite import case, check, require


def _ndc_row(i):
    return 1 - (2 * i + 1) / N  # NDC y of row i's pixel centres


def _ndc_col(j):
    return 2 * (j + 0.5) / N - 1


_D = 0.001 * 2 / N  # a thousandth of a pixel, in NDC


def _sliver_mesh():
    """Triangles that stress setup, each in its own part of the 16x16 screen (NDC corners):

    0: a sliver 0.002 px wide at its base, whose median runs along row 3's centres (it covers
       them, by 5e-5 px at the thin end);  1: the same sliver between rows 5 and 6 (no centre);
    2: three collinear corners on row 8's centres (zero area);  3: a repeated corner (zero area);
    4: a vertical needle along column 12's centres, rows 10..15.
    """
    y3, y8, x12 = _ndc_row(3), _ndc_row(8), _ndc_col(12)
    tris = [
        [(-0.9, y3), (0.9, y3 - _D), (0.9, y3 + _D)],
        [(-0.9, 0.25), (0.9, 0.25 - _D), (0.9, 0.25 + _D)],
        [(-0.9, y8), (0.0, y8), (0.9, y8)],
        [(-0.5, -0.5), (-0.5, -0.5), (0.4, -0.6)],
        [(x12, -0.3), (x12 - _D, -0.95), (x12 + _D, -0.95)],
    ]
    xy = np.asarray(tris, np.float64).reshape(-1, 2)
    clip = np.concatenate([xy, np.zeros((len(xy), 1)), np.ones((len(xy), 1))], 1)
    faces = np.arange(len(xy), dtype=np.int32).reshape(-1, 3)
    return _pad(clip, faces)


_V, _F = 16, 8  # every G-buffer case is padded to this size, so they share compiled programs


def _pad(clip, faces):
    """Pad to _V vertices and _F faces with repeated-corner (zero-area, never drawn) faces."""
    clip = np.concatenate([clip, np.tile([[0.0, 0.0, 0.0, 1.0]], (_V - len(clip), 1))])
    faces = np.concatenate([faces, np.full((_F - len(faces), 3), _V - 1, np.int32)]).astype(np.int32)
    return clip, faces


def _cross2(u, v):
    return u[0] * v[1] - u[1] * v[0]


def _np_coverage(clip, faces):
    """Float64 reference: id of the (lowest-index) triangle whose interior holds each pixel
    centre (no centre of these meshes lies on an edge), -1 elsewhere; zero-area triangles cover
    nothing."""
    ids = -np.ones((N, N), int)
    for t, f in enumerate(faces):
        a, b, c = clip[f, :2]
        area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        if area == 0:
            continue
        for i in range(N):
            for j in range(N):
                p = np.array([_ndc_col(j), _ndc_row(i)])
                e = [_cross2(v1 - v0, p - v0) for v0, v1 in ((a, b), (b, c), (c, a))]
                if (all(x > 0 for x in e) or all(x < 0 for x in e)) and ids[i, j] < 0:
                    ids[i, j] = t
    return ids


@functools.cache
def _rasterize_jit():
    return jax.jit(lambda clip, faces: rasterize(clip, faces, height=N, width=N))


@functools.cache
def _bary_grad():
    return jax.jit(jax.grad(lambda c, f: jnp.sum(_rasterize_jit()(c, f).bary ** 2)))


@functools.cache
def _silhouette_jit():
    fn = jax.jit(lambda c, f, s: soft_silhouette(c, f, height=N, width=N, sigma=s))
    return fn, jax.jit(jax.grad(lambda c, f, s: jnp.sum(fn(c, f, s))))


@case
def sliver_and_zero_area_triangles_raster():
    clip, faces = _sliver_mesh()
    ref = _np_coverage(clip, faces)
    require((ref == 0).sum() == 14 and (ref == 4).sum() == 6 and not np.isin([1, 2, 3], ref).any(),
            "the float64 reference covers 14 pixels with the sliver, 6 with the needle, none with the others")
    frags = _rasterize_jit()(jnp.asarray(clip, jnp.float32), jnp.asarray(faces))
    ids = np.asarray(frags.tri_id)
    check("raster: sliver and zero-area triangles, pixels covered differently from float64",
          int((ids != ref).sum()), 0)
    require(np.all(np.isfinite(np.asarray(frags.bary)[ids >= 0])), "finite barycentrics where covered")
    # Gradients of the barycentrics (what shading interpolates) in the corners: finite.
    g = _bary_grad()(jnp.asarray(clip, jnp.float32), jnp.asarray(faces))
    require(np.all(np.isfinite(np.asarray(g))), "the gradient is finite")


def _np_soft_silhouette(clip, faces, sigma):
    """Float64 SoftRas silhouette 1 - prod(1 - sigmoid(delta d^2 / sigma)), d the NDC distance
    from the centre to the triangle's boundary; zero-area faces skipped (as PyTorch3D does)."""
    keep = np.ones((N, N))
    for f in faces:
        a, b, c = clip[f, :2]
        area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        if area == 0:
            continue
        for i in range(N):
            for j in range(N):
                p = np.array([_ndc_col(j), _ndc_row(i)])
                d2 = np.inf
                for v0, v1 in ((a, b), (b, c), (c, a)):
                    t = np.clip((p - v0) @ (v1 - v0) / ((v1 - v0) @ (v1 - v0)), 0, 1)
                    d2 = min(d2, float(np.sum((p - v0 - t * (v1 - v0)) ** 2)))
                e = [_cross2(v1 - v0, p - v0) for v0, v1 in ((a, b), (b, c), (c, a))]
                inside = all(x > 0 for x in e) or all(x < 0 for x in e)
                u = (d2 if inside else -d2) / sigma
                keep[i, j] *= 0.5 * (1 - np.tanh(u / 2))  # 1 - sigmoid(u), no overflow
    return 1 - keep


@case(params=[(1e-4,), (1e-9,)])
def sliver_and_zero_area_triangles_soft(sigma):
    clip, faces = _sliver_mesh()
    ref = _np_soft_silhouette(clip, faces, sigma)
    fn, grad = _silhouette_jit()
    sil = np.asarray(fn(jnp.asarray(clip, jnp.float32), jnp.asarray(faces), jnp.float32(sigma)), np.float64)
    # D = sigmoid(d^2/sigma); float32 knows d to about 4 eps (coordinates of size <= 1), so
    # |dD| <= 1/4 * 2 d (4 eps) / sigma, largest where D still moves, d ~ 3 sqrt(sigma):
    # 1/4 * 2 * 3 sqrt(sigma) * 4 eps / sigma = 6 eps / sqrt(sigma) (2e-4 at 1e-9, 7e-5 at 1e-4).
    check(f"soft: sliver and zero-area triangles, silhouette (sigma {sigma:g}) vs float64",
          np.max(np.abs(sil - ref)), 6 * EPS32 / np.sqrt(sigma) + 4 * EPS32)
    g = grad(jnp.asarray(clip, jnp.float32), jnp.asarray(faces), jnp.float32(sigma))
    require(np.all(np.isfinite(np.asarray(g))), "the gradient is finite")


@case
def sliver_and_zero_area_triangles_raytrace():
    # The same triangles in world space at z = 0, seen by a camera at (0, 0, 1) with a 90 degree
    # field of view: the pixel centre rays cross z = 0 at exactly the NDC positions above.
    clip, faces = _sliver_mesh()
    clip, faces = clip[:15], faces[:5]  # the padding is for the G-buffer programs only
    verts = np.concatenate([clip[:, :2], np.zeros((len(clip), 1))], 1)
    scene = load_scene({
        "render": {"method": "raytrace", "width": N, "height": N},
        "camera": {"position": [0, 0, 1], "target": [0, 0, 0], "up": [0, 1, 0], "fov_y": 90.0},
        "lights": [{"type": "ambient", "color": [1, 1, 1]}],
        "materials": {"m": {"ambient": [1, 1, 1]}},
        "objects": [{"type": "mesh", "vertices": verts.tolist(), "faces": faces.tolist(), "material": "m"}],
    })
    img = np.asarray(render(scene))
    require(np.all(np.isfinite(img)), "the image is finite")
    ref = _np_coverage(clip, faces) >= 0
    check("raytrace: sliver and zero-area triangles, pixels hit differently from float64",
          int(((img[..., 0] > 0.5) != ref).sum()), 0)
    require(np.all(np.isfinite(np.asarray(scene_grad(scene).objects[0].vertices))),
            "finite gradient in the vertices")


@case
def vertices_on_pixel_centres_top_left_rule():
    # A 2x2 grid of quads (8 triangles) whose 9 vertices all sit on pixel centres: columns 3, 7,
    # 11 and rows 2, 6, 10. Every centre inside the big square [3, 11] x [2, 10] lies in exactly
    # one triangle by the top-left rule, which for this axis-aligned square means: the centres
    # with column in [3, 11) and row in [2, 10) are covered (left and top edges included, right
    # and bottom excluded), each by one triangle -- edges and vertices shared by up to six
    # triangles included. Counted analytically: 8 x 8 = 64 pixels.
    cols, rows = [3, 7, 11], [2, 6, 10]
    verts = [(_ndc_col(j), _ndc_row(i)) for i in rows for j in cols]
    faces = []
    for r in range(2):
        for c in range(2):
            a, b, d, e = 3 * r + c, 3 * r + c + 1, 3 * (r + 1) + c, 3 * (r + 1) + c + 1
            faces += [[a, d, b], [b, d, e]] if (r + c) % 2 else [[a, d, e], [a, e, b]]
    clip, faces = _pad(np.array([[x, y, 0.0, 1.0] for x, y in verts]), np.asarray(faces, np.int32))
    ids = np.asarray(_rasterize_jit()(jnp.asarray(clip, jnp.float32), jnp.asarray(faces)).tri_id)
    want = np.zeros((N, N), bool)
    want[2:10, 3:11] = True
    check("raster: vertices on pixel centres, pixels off the top-left rule", int(((ids >= 0) != want).sum()), 0)
    # Exactly once: rasterize each triangle alone and count how often every centre is taken.
    count = np.zeros((N, N), int)
    fn = _rasterize_jit()
    for k in range(8):
        alone = np.where(np.arange(_F)[:, None] == k, faces, _V - 1).astype(np.int32)
        count += np.asarray(fn(jnp.asarray(clip, jnp.float32), jnp.asarray(alone)).tri_id) >= 0
    check("raster: vertices on pixel centres, centres covered twice or missed", int(np.abs(count - want).sum()), 0)

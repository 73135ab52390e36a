"""Hard rasterizer against an independent float64 numpy rasterizer, watertightness of the
top-left rule, near-plane clipping, the seed sphere, gradients and the shadow hook.

The reference below is written from docs/conventions.md and the Direct3D/OpenGL rasterization rules, not
from jaxgfx's code: it clips each triangle to the near and far planes as a *polygon*
(Sutherland-Hodgman in homogeneous coordinates, ``-w <= z <= w``), tests every pixel centre
against the polygon's edges by the top-left rule, checks that against a per-pixel test (the
perspective-correct barycentrics of the original triangle from a 3x3 linear system: the point
on the pixel's ray is seen when they are all >= 0 and it lies in the view volume), and keeps
the nearest NDC depth ``z/w`` (ties: the lower index, as the loop runs upwards and replaces
only on strictly nearer), as OpenGL does.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgfx
from jaxgfx import transforms as T
from jaxgfx.raster import clip_near, interpolate, overdraw, rasterize
from jaxgfx.scene import load_scene
from jaxgfx.tessellate import UNBOUNDED_PLANE_RINGS, scene_triangles

# Compiling is most of this module's time: its programs are compiled unoptimised
# (tests/conftest.py; docs/benchmarks.md, "Test suite").
pytestmark = pytest.mark.usefixtures("unoptimised_programs")

H, W = 24, 32  # every rasterize test uses this size, so it compiles once per dtype


# --- Reference rasterizer (plain float64 numpy loops) ---------------------------------------

def _clip_plane(poly, dist):
    out = []
    for k in range(len(poly)):
        cur, nxt = poly[k], poly[(k + 1) % len(poly)]
        dc, dn = dist(cur), dist(nxt)
        if dc >= 0:
            out.append(cur)
        if (dc >= 0) != (dn >= 0):
            a, b, da, db = (cur, nxt, dc, dn) if dc >= 0 else (nxt, cur, dn, dc)
            out.append(a + da / (da - db) * (b - a))
    return out


def _clip_polygon(poly):
    """Sutherland-Hodgman in homogeneous clip space: near ``z >= -w``, then far ``z <= w``."""
    poly = _clip_plane(poly, lambda p: p[2] + p[3])
    return _clip_plane(poly, lambda p: p[3] - p[2]) if poly else poly


def _segment_distance(px, py, ax, ay, bx, by):
    dx, dy = bx - ax, by - ay
    t = np.clip(((px - ax) * dx + (py - ay) * dy) / max(dx * dx + dy * dy, 1e-300), 0, 1)
    return np.hypot(px - ax - t * dx, py - ay - t * dy)


def reference_rasterize(clip, faces, height, width, cull=False):
    """Returns (tri_id, depth, bary, margin, gap): ``margin`` is the distance in pixels from
    the pixel centre to the nearest polygon boundary (where rounding may legitimately decide
    differently), ``gap`` the depth difference between the two nearest covering triangles.

    Loops over triangles and polygon edges; the pixels of one triangle are a numpy array."""
    clip = np.asarray(clip, np.float64)
    px, py = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    x, y = 2 * px / width - 1, 1 - 2 * py / height
    tri_id = np.full((height, width), -1)
    depth = np.full((height, width), np.inf)
    second = np.full((height, width), np.inf)
    bary = np.zeros((height, width, 3))
    margin = np.full((height, width), np.inf)
    for f, face in enumerate(np.asarray(faces)):
        tri = clip[face]
        poly = np.array(_clip_polygon(list(tri)))
        if len(poly) < 3:
            continue
        det = np.linalg.det(tri[:, [0, 1, 3]])
        # The clipped polygon keeps the triangle's winding: on screen it is counter-clockwise in
        # NDC (front-facing) when det[x; y; w] > 0 (each corner's w > 0 scales it positively).
        if det == 0 or (cull and det < 0):
            continue
        orient = np.sign(det)
        # Edges as homogeneous lines A x B in (x, y, w): right even for a polygon corner at
        # w ~ 0 (the point z = w = 0 of the triangle, whose visible part then reaches infinity).
        hom = poly[:, [0, 1, 3]]
        n = len(poly)
        inside = np.ones((height, width), bool)
        tri_margin = np.full((height, width), np.inf)
        for k in range(n):
            lx, ly, lw = orient * np.cross(hom[k], hom[(k + 1) % n])
            e = lx * x + ly * y + lw
            # Pixel X grows with x, pixel Y against y: the inward normal is (lx, -ly) on screen.
            top_left = lx > 0 or (lx == 0 and -ly > 0)
            inside &= (e > 0) | ((e == 0) & top_left)
            ends = poly[[k, (k + 1) % n]]
            if np.all(ends[:, 3] > 1e-9 * np.abs(ends[:, :2]).max()):
                sx = (ends[:, 0] / ends[:, 3] + 1) * width / 2
                sy = (1 - ends[:, 1] / ends[:, 3]) * height / 2
                d = _segment_distance(px, py, sx[0], sy[0], sx[1], sy[1])
            else:  # an end at infinity: the distance to the whole line (never larger)
                d = np.abs(e) / np.hypot(2 * lx / width, 2 * ly / height)
            margin = np.minimum(margin, d)
            tri_margin = np.minimum(tri_margin, d)
        # Per pixel, the point of the original triangle on the pixel's ray: barycentrics from
        # sum b_k (x_k - x w_k) = sum b_k (y_k - y w_k) = 0, sum b_k = 1. It is seen when it lies
        # in the triangle (b >= 0) and in the view volume (w > 0, -w <= z <= w): the same set as
        # the clipped polygon's inside, away from its boundary.
        a = np.stack([tri[:, 0] - x[..., None] * tri[:, 3], tri[:, 1] - y[..., None] * tri[:, 3],
                      np.ones((height, width, 3))], -2)
        b_all = np.linalg.solve(a, np.broadcast_to([0.0, 0.0, 1.0], (height, width, 3))[..., None])[..., 0]
        p = b_all @ tri
        seen = np.all(b_all >= 0, -1) & (p[..., 3] > 0) & (np.abs(p[..., 2]) <= p[..., 3])
        clear = tri_margin > 1e-6
        assert np.array_equal(seen[clear], inside[clear]), f"reference disagrees with itself, face {f}"
        for i, j in zip(*np.nonzero(inside), strict=True):
            b = b_all[i, j]
            z = (b @ tri[:, 2]) / (b @ tri[:, 3])
            if z < depth[i, j]:  # strictly nearer: on a tie the earlier (lower) index stays
                second[i, j] = depth[i, j]
                tri_id[i, j], depth[i, j], bary[i, j] = f, z, b
            else:
                second[i, j] = min(second[i, j], z)
    gap = np.where(np.isinf(depth), np.inf, second - np.where(np.isinf(depth), 0, depth))
    return tri_id, depth, bary, margin, gap


# One compiled rasterizer for every float32 call: inputs are padded to fixed sizes with
# zero-area faces (never drawn), so the tests share a single compilation.
_MAX_V, _MAX_F = 108, 80
_raster32 = jax.jit(lambda c, f: rasterize(c, f, height=H, width=W))
_raster32_cull = jax.jit(lambda c, f: rasterize(c, f, height=H, width=W, cull_backfaces=True))


def raster(clip, faces, *, cull=False):
    clip = np.asarray(clip, np.float32)
    faces = np.asarray(faces, np.int32)
    assert len(clip) <= _MAX_V and len(faces) <= _MAX_F
    c = np.zeros((_MAX_V, 4), np.float32)
    c[:, 3] = 1
    c[: len(clip)] = clip
    f = np.zeros((_MAX_F, 3), np.int32)
    f[: len(faces)] = faces
    fr = (_raster32_cull if cull else _raster32)(jnp.asarray(c), jnp.asarray(f))
    return fr


def random_triangles(seed, n=36):
    """Camera-space triangles in front of, across and behind the near plane (z = -0.5)."""
    rng = np.random.default_rng(seed)
    cam = rng.uniform([-3, -2.5, -1.5], [3, 2.5, 1.5], (n, 3, 3))
    cam[..., 2] += rng.uniform(-8, 2.5, (n, 1))  # each triangle around its own depth
    proj = np.asarray(T.perspective_fov(60.0, W / H, 0.5, 20.0), np.float64)
    hom = np.concatenate([cam, np.ones((n, 3, 1))], -1)
    clip = (hom @ proj.T).reshape(-1, 4).astype(np.float32)
    return clip, np.arange(3 * n, dtype=np.int32).reshape(n, 3), cam


def _classify(cam, near=0.5):
    in_front = (cam[..., 2] <= -near).sum(-1)
    return int((in_front == 3).sum()), int(((in_front > 0) & (in_front < 3)).sum()), int((in_front == 0).sum())


@pytest.mark.parametrize("cull", [False, True])
def test_matches_reference_float32(cull):
    clip, faces, cam = random_triangles(1)
    full, crossing, behind = _classify(cam)
    assert crossing >= 5 and behind >= 3 and full >= 5  # the data exercises all clipping cases
    fr = raster(clip, faces, cull=cull)
    ref_id, ref_depth, ref_bary, margin, gap = reference_rasterize(clip, faces, H, W, cull=cull)
    tid = np.asarray(fr.tri_id)
    assert (ref_id >= 0).sum() > 0.5 * H * W  # most pixels covered, many by several triangles
    # float32 screen coordinates are good to ~1e-5 px here (|X| < 1e3 px after clipping, eps
    # 6e-8); a centre closer than 1e-3 px to an edge may go either way. Nowhere else.
    # Likewise float32 depths (below) are good to ~1e-6, so near-ties may go either way.
    sure = (margin > 1e-3) & (gap > 1e-5)
    assert sure.mean() > 0.9
    assert np.array_equal(tid[sure], ref_id[sure]), np.argwhere((tid != ref_id) & sure)[:5]
    assert (tid != ref_id).sum() <= (~sure).sum()
    both = (tid == ref_id) & (ref_id >= 0)
    # NDC depth: a handful of float32 roundings of values <= 1 in magnitude, amplified by at most
    # |dz/dX| * W ~ 10 for these triangles: 1e-5 absolute is ~100 ulps.
    np.testing.assert_allclose(np.asarray(fr.depth)[both], ref_depth[both], atol=1e-5)
    # Barycentrics from a 2x2 cross product of float32 terms of size ~10: ~1e-5 relative.
    np.testing.assert_allclose(np.asarray(fr.bary)[both], ref_bary[both], atol=2e-4)


def test_matches_reference_float64_exactly():
    clip, faces, cam = random_triangles(2)
    with jax.enable_x64(True):
        fr = jax.jit(lambda c, f: rasterize(c, f, height=H, width=W))(jnp.asarray(clip, jnp.float64),
                                                                        jnp.asarray(faces))
        tid = np.asarray(fr.tri_id)
        depth = np.asarray(fr.depth)
    ref_id, ref_depth, _, margin, gap = reference_rasterize(clip, faces, H, W)
    # Same float64 inputs, only the order of operations differs: rounding at 1e-13 px.
    sure = (margin > 1e-9) & (gap > 1e-12)
    assert sure.mean() > 0.99
    assert np.array_equal(tid[sure], ref_id[sure])
    cov = ref_id >= 0
    np.testing.assert_allclose(depth[cov & sure], ref_depth[cov & sure], atol=1e-12)


def random_clip_space(seed, n=36):
    """Clip-space triangles with unrelated ``z`` and ``w`` per corner: mixed signs of ``w``,
    corners behind the near plane, beyond the far plane and inside, as a user's own clip-space
    source (not one projection matrix) gives them."""
    rng = np.random.default_rng(seed)
    w = rng.uniform(-1.5, 3.0, (n, 3))
    xy = rng.uniform(-1.6, 1.6, (n, 3, 2)) * np.abs(w)[..., None] + rng.normal(0, 0.3, (n, 3, 2))
    z = rng.uniform(-1.6, 1.6, (n, 3)) * np.abs(w) + rng.normal(0, 0.3, (n, 3))
    clip = np.concatenate([xy, z[..., None], w[..., None]], -1).reshape(-1, 4).astype(np.float32)
    return clip, np.arange(3 * n, dtype=np.int32).reshape(n, 3)


@pytest.mark.parametrize("seed", [11, 12])
def test_any_clip_space_input_matches_reference(seed):
    clip, faces = random_clip_space(seed)
    tri = clip.reshape(-1, 3, 4).astype(np.float64)
    w, near, far = tri[..., 3], tri[..., 2] + tri[..., 3], tri[..., 3] - tri[..., 2]
    mixed_w = ((w > 0).any(1) & (w < 0).any(1)).sum()
    crosses_near = ((near > 0).any(1) & (near < 0).any(1)).sum()
    crosses_far = ((far > 0).any(1) & (far < 0).any(1)).sum()
    assert mixed_w >= 10 and crosses_near >= 10 and crosses_far >= 10  # every case is exercised
    fr = raster(clip, faces)
    ref_id, ref_depth, ref_bary, margin, gap = reference_rasterize(clip, faces, H, W)
    tid = np.asarray(fr.tri_id)
    assert (ref_id >= 0).mean() > 0.5
    # As in test_matches_reference_float32: centres within 1e-3 px of a clipped polygon's edge
    # (the near and far cuts included) and depth near-ties may go either way in float32.
    sure = (margin > 1e-3) & (gap > 1e-5)
    assert sure.mean() > 0.85
    assert np.array_equal(tid[sure], ref_id[sure]), np.argwhere((tid != ref_id) & sure)[:5]
    both = (tid == ref_id) & (ref_id >= 0)
    depth = np.asarray(fr.depth)
    assert np.all(np.abs(depth[tid >= 0]) <= 1 + 1e-6)  # only points inside -w <= z <= w, w > 0
    # NDC depth z/w: float32 roundings amplified by the winner's depth slope and by 1/w (w down
    # to ~1e-2 here); 1e-4 relative to the depth's range of 2.
    np.testing.assert_allclose(depth[both], ref_depth[both], atol=2e-4)
    np.testing.assert_allclose(np.asarray(fr.bary)[both], ref_bary[both], atol=2e-3)


_raster32_clip_z = jax.jit(lambda c, f: rasterize(c, f, height=H, width=W, depth_key="clip_z"))


def test_depth_keys_for_one_projection():
    # Geometry from one perspective matrix: clip-space z orders fragments as NDC z does, so
    # the pipeline's better-conditioned key gives the same winners and the same NDC depth.
    clip, faces, _ = random_triangles(4)
    pad_c = np.tile(np.float32([0, 0, 0, 1]), (_MAX_V, 1))
    pad_c[: len(clip)] = clip
    pad_f = np.zeros((_MAX_F, 3), np.int32)
    pad_f[: len(faces)] = faces
    ndc = raster(clip, faces)
    cz = _raster32_clip_z(jnp.asarray(pad_c), jnp.asarray(pad_f))
    _, _, _, margin, gap = reference_rasterize(clip, faces, H, W)
    sure = gap > 1e-5
    assert sure.mean() > 0.9
    assert np.array_equal(np.asarray(ndc.tri_id)[sure], np.asarray(cz.tri_id)[sure])
    np.testing.assert_array_equal(np.asarray(ndc.depth)[sure], np.asarray(cz.depth)[sure])

    # near/far = 1e-10 (1e-4 to 1e6): two full-screen triangles at distances 100.5 (listed first)
    # and 100. Their float32 NDC depths round to one value (1 - 2e-6 and 1 - 1.99e-6 differ by
    # less than half an ulp of 1), so OpenGL's key ties and keeps the lower index, the farther
    # one; clip-space z (100.5 vs 100 up to a common scale) keeps the nearer one.
    proj = np.asarray(T.perspective_fov(60.0, W / H, 1e-4, 1e6), np.float64)
    cam = np.array([[[-3 * d, -2 * d, -d], [3 * d, -2 * d, -d], [0, 3 * d, -d]] for d in (100.5, 100.0)])
    far_near = (np.concatenate([cam, np.ones((2, 3, 1))], -1) @ proj.T).reshape(-1, 4).astype(np.float32)
    pad_c[:6] = far_near
    pad_f[:2] = [[0, 1, 2], [3, 4, 5]]
    pad_f[2:] = 0
    ndc = np.asarray(_raster32(jnp.asarray(pad_c), jnp.asarray(pad_f)).tri_id)
    cz = np.asarray(_raster32_clip_z(jnp.asarray(pad_c), jnp.asarray(pad_f)).tri_id)
    assert np.all(cz == 1)
    assert np.all(ndc == 0)


def _grid_mesh(n_x, n_y, x0, y0, step):
    """Vertices on a grid of pixel centres, alternating diagonals; edges run horizontally,
    vertically and diagonally through pixel centres."""
    vs = np.array([[x0 + step * a, y0 + step * b] for b in range(n_y + 1) for a in range(n_x + 1)], float)
    faces = []
    for b in range(n_y):
        for a in range(n_x):
            v00, v10 = b * (n_x + 1) + a, b * (n_x + 1) + a + 1
            v01, v11 = v00 + n_x + 1, v10 + n_x + 1
            if (a + b) % 2:
                faces += [[v00, v10, v11], [v00, v11, v01]]
            else:
                faces += [[v00, v10, v01], [v10, v11, v01]]
    return vs, np.array(faces, np.int32)


_overdraw = jax.jit(lambda c, f: overdraw(c, f, height=H, width=W))


def _coverage_count(clip, faces):
    """How many triangles cover each pixel centre (rasterize's coverage test, no depth test)."""
    return np.asarray(_overdraw(jnp.asarray(clip, jnp.float32), jnp.asarray(faces, jnp.int32)))


def test_shared_edges_cover_every_pixel_exactly_once():
    # Cells of 3x3 pixels from the centre (3.5, 4.5): every corner is a pixel centre, and its NDC
    # coordinates x = X/16 - 1, y = 1 - Y/12 are exact binary fractions (Y = 1.5 + 3m), so the
    # rasterizer sees them exactly on the centres. Diagonals pass through centres too.
    px, faces = _grid_mesh(8, 5, 3.5, 4.5, 3.0)  # 80 triangles
    ndc = np.stack([2 * px[:, 0] / W - 1, 1 - 2 * px[:, 1] / H], -1)
    clip = np.concatenate([ndc, np.zeros((len(ndc), 1)), np.ones((len(ndc), 1))], 1).astype(np.float32)
    count = _coverage_count(clip, faces)
    jj, ii = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    # The grid spans X in [3.5, 27.5], Y in [4.5, 19.5]; its outer boundary follows the top-left
    # rule too: centres on the left and top border are in, on the right and bottom border out.
    inside = (jj >= 3.5) & (jj < 27.5) & (ii >= 4.5) & (ii < 19.5)
    assert np.array_equal(count, inside.astype(int)), np.argwhere(count != inside)[:5]

    # The same mesh through an arbitrary projective map (w != 1, no exact values anywhere):
    # the canonical edge functions keep it watertight.
    rng = np.random.default_rng(0)
    m = np.eye(4) + 0.05 * rng.normal(size=(4, 4))
    clip2 = (clip.astype(np.float64) @ m.T).astype(np.float32)
    count2 = _coverage_count(clip2, faces)
    assert count2.max() == 1
    hull = raster(clip2, faces).tri_id >= 0
    assert np.array_equal(count2, np.asarray(hull).astype(int))
    assert count2.sum() > 0.3 * H * W


def test_ties_go_to_the_lower_index_and_clipping_keeps_face_ids():
    # Two overlapping quads at exactly the same constant depth; the second is listed first.
    def quad(x0, x1, y0, y1, z):
        v = np.array([[x0, y0, z, 1], [x1, y0, z, 1], [x1, y1, z, 1], [x0, y1, z, 1]], np.float32)
        return v, np.array([[0, 1, 2], [0, 2, 3]])
    va, fa = quad(-0.8, 0.4, -0.7, 0.5, 0.25)
    vb, fb = quad(-0.2, 0.9, -0.4, 0.9, 0.25)
    clip = np.concatenate([vb, va])
    faces = np.concatenate([fb, fa + 4]).astype(np.int32)  # faces 0, 1: quad b; 2, 3: quad a
    tid = np.asarray(raster(clip, faces).tri_id)
    jj, ii = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    x, y = 2 * jj / W - 1, 1 - 2 * ii / H
    in_b = (x > -0.2) & (x < 0.9) & (y > -0.4) & (y < 0.9)
    in_a = (x > -0.8) & (x < 0.4) & (y > -0.7) & (y < 0.5)
    assert np.all(np.isin(tid[in_b], [0, 1]))  # quad b (lower indices) wins the overlap
    assert np.all(np.isin(tid[in_a & ~in_b], [2, 3]))

    # A triangle with two corners behind the camera: clipped, never wrapped through infinity,
    # and its pixels still carry its own id with barycentrics of the original corners.
    proj = np.asarray(T.perspective_fov(60.0, W / H, 0.5, 20.0))
    cam = np.array([[0.0, 0.0, -3.0], [2.0, 1.0, 4.0], [-2.0, 1.0, 4.0]])
    tri_clip = (np.concatenate([cam, np.ones((3, 1))], 1) @ proj.T).astype(np.float32)
    pieces, valid = clip_near(jnp.asarray(tri_clip))
    assert valid.tolist() == [True, False]
    assert np.all(np.asarray(pieces)[0, :, 3] > 0)
    fr = raster(tri_clip, [[0, 1, 2]])
    ref_id, _, ref_bary, margin, _ = reference_rasterize(tri_clip, [[0, 1, 2]], H, W)
    assert (ref_id == 0).sum() > 20
    sure = margin > 1e-3
    assert np.array_equal(np.asarray(fr.tri_id)[sure], ref_id[sure])
    cov = (ref_id == 0) & sure
    np.testing.assert_allclose(np.asarray(fr.bary)[cov], ref_bary[cov], atol=2e-4)
    # interpolate() of the corner positions gives points on the original triangle.
    cam_padded = np.zeros((_MAX_V, 3), np.float32)
    cam_padded[:3] = cam
    pts = np.asarray(interpolate(jnp.asarray(cam_padded), jnp.zeros((_MAX_F, 3), jnp.int32).at[0].set(jnp.arange(3)), fr))
    normal = np.cross(cam[1] - cam[0], cam[2] - cam[0])
    np.testing.assert_allclose((pts[cov] - cam[0]) @ normal, 0.0, atol=1e-4 * np.linalg.norm(normal))


def test_clip_near_cases():
    base = np.array([[0, 0, 0, 1], [1, 0, 0, 1], [0, 1, 0, 1]], np.float32)
    pieces, valid = clip_near(jnp.asarray(base))
    assert valid.tolist() == [True, False]
    assert np.array_equal(np.asarray(pieces)[0], base)  # untouched, bit for bit
    one_behind = base.copy()
    one_behind[2, 2] = -3.0  # z + w = -2 < 0
    pieces, valid = clip_near(jnp.asarray(one_behind))
    assert valid.tolist() == [True, True]
    p = np.asarray(pieces)
    assert np.all(p[..., 2] + p[..., 3] >= -1e-6)  # both pieces in front of the near plane
    all_behind = base.copy()
    all_behind[:, 2] = -2.0
    assert clip_near(jnp.asarray(all_behind))[1].tolist() == [False, False]


def test_bad_arguments_raise_before_tracing():
    clip = jnp.zeros((3, 4))
    with pytest.raises(ValueError, match="clip must be"):
        rasterize(jnp.zeros((3, 3)), jnp.zeros((1, 3), jnp.int32), height=4, width=4)
    with pytest.raises(ValueError, match="faces must be integers"):
        rasterize(clip, jnp.zeros((1, 3)), height=4, width=4)
    with pytest.raises(ValueError, match="faces index vertices"):
        rasterize(clip, jnp.asarray([[0, 1, 3]]), height=4, width=4)
    with pytest.raises(ValueError, match="height must be"):
        rasterize(clip, jnp.asarray([[0, 1, 2]]), height=0, width=4)


# --- The scene pipeline ----------------------------------------------------------------------

def seed_sphere_centre_value():
    """Exam answers 1 from the formula: centre ray hits h = (1, 0, 0) on the unit sphere."""
    h = np.array([1.0, 0, 0])
    wi = (np.array([2.0, 0, 1]) - h) / np.linalg.norm([1.0, 0, 1])
    v = np.array([1.0, 0, 0])
    wr = 2 * (h @ wi) * h - wi
    return 0.5 * max(0.0, h @ wi) + 0.5 * max(0.0, v @ wr) ** 1.0


def test_seed_sphere_centre_pixel():
    k = seed_sphere_centre_value()
    assert abs(k - 1 / np.sqrt(2)) < 1e-15
    img = np.asarray(jaxgfx.render(load_scene("seed-sphere", overrides={"render": {"method": "raster"}})))
    assert img.shape == (65, 65, 3) and img.dtype == np.float32
    assert np.all(np.abs(img[32, 32] - k) < 0.01), img[32, 32]


def test_scene_triangles_shapes_and_geometry():
    d = _small_scene()
    d["materials"]["floor"] = {"diffuse": [0.5, 0.5, 0.5]}
    d["objects"][1]["material"] = "floor"
    d["objects"].append({"type": "plane", "point": [0, 0, -2], "normal": [0, 0, 1], "tangent": [1, 0, 0],
                         "size": 0.5, "material": "m"})
    s = load_scene(d, overrides={"render": {"tessellation": 1}})
    pos, nrm, faces, mat = scene_triangles(s)
    # Sphere with its own tessellation = 2; an unbounded floor: a centre and K + 1 rings of 8
    # vertices, 8 fan faces and 16 per ring gap; a bounded square: 4 vertices, 2 faces.
    k = UNBOUNDED_PLANE_RINGS
    n_floor_v, n_floor_f = 1 + 8 * (k + 1), 8 + 16 * k
    assert faces.shape == (20 * 4**2 + n_floor_f + 2, 3) and mat.shape == (faces.shape[0],)
    n_sphere = 10 * 4**2 + 2
    sphere = np.asarray(pos[:n_sphere])
    np.testing.assert_allclose(np.linalg.norm(sphere, axis=1), 0.8, atol=1e-6)
    np.testing.assert_allclose(np.asarray(nrm[:n_sphere]), sphere / 0.8, atol=1e-6)
    floor = np.asarray(pos[n_sphere:n_sphere + n_floor_v], np.float64)
    np.testing.assert_allclose(floor[:, 1], -0.8, atol=1e-5)
    # Unbounded: nested squares around the camera's foot point, the innermost of half-size the
    # camera's height above the floor, the outermost 2 * far; together they tile that square.
    cam = np.asarray(s.camera.position, np.float64)
    foot = cam * [1, 0, 1] + [0, -0.8, 0]
    d_inf = np.abs(floor - foot)[:, [0, 2]].max(1)
    np.testing.assert_allclose(d_inf[0], 0, atol=1e-6)
    np.testing.assert_allclose(d_inf[1:9], cam[1] + 0.8, rtol=1e-5)
    np.testing.assert_allclose(d_inf[-8:], 2 * float(s.camera.far), rtol=1e-6)
    assert np.all(np.diff(d_inf[1::8]) > 0)
    ff = np.asarray(faces[20 * 16:20 * 16 + n_floor_f]) - n_sphere
    tri = floor[ff][:, :, [0, 2]]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    signed = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]  # in (x, z): the normal +y turns it negative
    assert np.all(signed < 0), "every floor face counter-clockwise seen from +y"
    np.testing.assert_allclose(0.5 * np.abs(signed).sum(), (4 * float(s.camera.far)) ** 2, rtol=1e-5)
    square = np.asarray(pos[n_sphere + n_floor_v:])
    np.testing.assert_allclose(np.sort(square[:, 0]), [-0.5, -0.5, 0.5, 0.5], atol=1e-6)
    names = s.material_names
    assert int(mat[0]) == names.index("m") and int(mat[20 * 16]) == names.index("floor")


def _small_scene(**render):
    d = {
        "render": {"method": "raster", "width": 32, "height": 24, **render},
        "camera": {"position": [0, 0.4, 3.0], "target": [0, 0, 0], "up": [0, 1, 0], "fov_y": 45},
        "lights": [{"type": "point", "position": [1.5, 2.0, 2.0], "color": [1, 1, 1]},
                   {"type": "ambient", "color": [0.1, 0.1, 0.1]}],
        "materials": {"m": {"ambient": [0.3, 0.2, 0.1], "diffuse": [0.6, 0.5, 0.4],
                            "specular": [0.3, 0.3, 0.3], "shininess": 8.0}},
        "objects": [{"type": "sphere", "center": [0, 0, 0], "radius": 0.8, "material": "m",
                     "tessellation": 2},
                    {"type": "plane", "point": [0, -0.8, 0], "normal": [0, 1, 0], "material": "m"}],
    }
    return d


def test_gradients_match_central_differences_float64():
    with jax.enable_x64(True):
        s = load_scene(_small_scene(), dtype=jnp.float64)
        weights = jnp.asarray(np.random.default_rng(0).uniform(size=(24, 32, 3)))

        def loss(light, diffuse):
            sc = s.with_value("lights[0].position", light).with_value("materials.m.diffuse", diffuse)
            return jnp.sum(jaxgfx.render(sc) * weights)

        x0 = (np.array([1.5, 2.0, 2.0]), np.array([0.6, 0.5, 0.4]))
        h = 1e-6  # central differences: error O(h^2 f''') ~ 1e-12, round-off 1e-16 |f| / h ~ 1e-9
        # x0, then x0 +- h e for each coordinate of each argument: all through one compiled
        # value-and-gradient program (lax.map), instead of a gradient and a forward program.
        points = [x0]
        for arg in (0, 1):
            for e in np.eye(3):
                for sign in (1, -1):
                    x = list(x0)
                    x[arg] = x0[arg] + sign * h * e
                    points.append(tuple(x))
        lights, diffuses = (jnp.asarray(np.stack([p[k] for p in points])) for k in (0, 1))
        values, (g_light, g_diffuse) = jax.jit(lambda xs: jax.lax.map(
            lambda x: jax.value_and_grad(loss, argnums=(0, 1))(*x), xs))((lights, diffuses))
        values = np.asarray(values)
        fd = (values[1::2] - values[2::2]) / (2 * h)  # 6 central differences, light then diffuse
        np.testing.assert_allclose(np.asarray(g_light[0]), fd[:3], rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(np.asarray(g_diffuse[0]), fd[3:], rtol=1e-6, atol=1e-7)


def test_supersampling_is_a_box_filter():
    # A vertical edge through the middle of pixel column 16: with 16 stratified samples (a 4x4
    # grid of cells, one jittered sample each) exactly 8 fall on each side, so the coverage of
    # that column is 1/2, whatever the jitter.
    x_edge = 2 * 16.5 / W - 1
    clip = jnp.asarray([[-2, -2, 0, 1], [x_edge, -2, 0, 1], [x_edge, 2, 0, 1], [-2, 2, 0, 1]], jnp.float32)
    faces = jnp.asarray([[0, 1, 2], [0, 2, 3]], jnp.int32)
    # One program: the offsets and all 16 rasterizations (eager calls compile op by op).
    covered = jax.jit(lambda key: jax.lax.map(
        lambda o: rasterize(clip, faces, height=H, width=W, offsets=o).tri_id >= 0,
        jaxgfx.camera.sample_offsets(key, 16, H, W)))(jax.random.key(3))
    frac = np.mean(np.asarray(covered), axis=0)
    assert np.all(frac[:, :16] == 1) and np.all(frac[:, 17:] == 0)
    np.testing.assert_array_equal(frac[:, 16], 0.5)


def test_shadow_pass_only_for_shadow_casting_lights(monkeypatch):
    import jaxgfx.raster._pipeline as pipeline

    calls = []

    def fake_pass(scene):
        def visibility(scene, positions, faces, points, normals):
            calls.append(points.shape)
            return [None if not getattr(lt, "cast_shadows", False) else jnp.zeros(points.shape[:-1])
                    for lt in scene.lights]
        return visibility

    monkeypatch.setattr(pipeline, "_shadow_pass", fake_pass)
    import equinox as eqx

    from jaxgfx.raster import render_raster

    # The fake pass runs at trace time: tracing alone shows whether a shadow pass exists.
    s = load_scene(_small_scene())
    eqx.filter_make_jaxpr(render_raster)(s)
    assert calls == []  # no light casts shadows: no shadow pass at all
    d = _small_scene()
    d["lights"][0]["cast_shadows"] = True
    dark = np.asarray(eqx.filter_jit(render_raster)(load_scene(d)))
    assert calls == [(24, 32, 3)]
    # Fully shadowed point light: only Ce + Ca Ia remains, Ca Ia = (0.03, 0.02, 0.01) here, on
    # every pixel the sphere or the floor covers (most of the image; the background is black).
    covered = dark.sum(-1) > 0
    assert covered.mean() > 0.5
    np.testing.assert_allclose(dark[covered], np.broadcast_to([0.03, 0.02, 0.01], dark[covered].shape),
                               atol=1e-6)


# --- Optional: the fill rule against OpenGL (Mesa llvmpipe) -------------------------------------

def _opengl(clip, faces):
    """Face id and window depth per pixel from OpenGL (Mesa llvmpipe through moderngl/EGL)."""
    moderngl = pytest.importorskip("moderngl")
    try:
        ctx = moderngl.create_standalone_context(backend="egl")
    except Exception as err:  # no EGL on this machine
        pytest.skip(f"no OpenGL context: {err}")
    prog = ctx.program(
        vertex_shader="#version 330\nin vec4 p; in float id; flat out float v_id;\n"
                      "void main() { gl_Position = p; v_id = id; }",
        fragment_shader="#version 330\nflat in float v_id; out vec4 c;\n"
                        "void main() { c = vec4(v_id, gl_FragCoord.z, 0, 1); }",
    )
    data = np.concatenate([clip[faces.reshape(-1)],
                           np.repeat(np.arange(len(faces), dtype=np.float32), 3)[:, None]], 1)
    vbo = ctx.buffer(data.astype("f4").tobytes())
    vao = ctx.vertex_array(prog, [(vbo, "4f 1f", "p", "id")])
    fbo = ctx.framebuffer(color_attachments=[ctx.texture((W, H), 4, dtype="f4")],
                          depth_attachment=ctx.depth_renderbuffer((W, H)))
    fbo.use()
    ctx.enable(moderngl.DEPTH_TEST)
    fbo.clear(-1.0, 0.0, 0.0, 1.0, depth=1.0)
    vao.render()
    gl = np.frombuffer(fbo.read(components=4, dtype="f4"), np.float32).reshape(H, W, 4)[::-1]
    ctx.release()
    return gl[..., 0].round().astype(int), gl[..., 1]


@pytest.mark.parametrize("source", ["camera", "clip_space"])
def test_fill_rule_and_depth_match_opengl(source):
    if source == "camera":
        clip, faces, _ = random_triangles(3)
    else:
        clip, faces = random_clip_space(13)
    gl_id, gl_depth = _opengl(clip, faces)
    fr = raster(clip, faces)
    tid = np.asarray(fr.tri_id)
    _, _, _, margin, gap = reference_rasterize(clip, faces, H, W)
    # GL snaps vertices to 1/256 pixel (8 sub-pixel bits) before its top-left test, so centres
    # within 1/128 px of an edge may differ; its depth buffer is 24-bit fixed point over the NDC
    # range [-1, 1] (2 / 2^24 = 1.2e-7 apart) and clip-space vertices it cuts are rounded in its
    # own way, so depth gaps below 1e-5 may differ too.
    sure = (margin > 1 / 128) & (gap > 1e-5)
    assert sure.mean() > 0.9
    assert np.array_equal(gl_id[sure], tid[sure]), np.argwhere((gl_id != tid) & sure)[:5]
    # Window depth (NDC z + 1) / 2 of the winner; GL interpolates it linearly in screen space
    # from the clipped polygon's corners, in float32 (with its snapped positions): 1e-4.
    both = sure & (tid >= 0)
    np.testing.assert_allclose(gl_depth[both], (np.asarray(fr.depth)[both] + 1) / 2, atol=1e-4)


def test_corner_boxes_equal_clip_boxes_inside_the_volume():
    # The fast box (projected corners) must be the general clipped-polygon box for triangles
    # whose corners all lie inside -w <= z <= w with w > 0: random such triangles of every
    # size, on and off screen, jittered samples or not; integers, so exact.
    from jaxgfx.raster._coverage import clip_boxes, corner_boxes, inside_volume

    rng = np.random.default_rng(11)
    w = rng.uniform(0.2, 3.0, (400, 3))
    tri = np.stack([rng.uniform(-1.6, 1.6, (400, 3)) * w, rng.uniform(-1.6, 1.6, (400, 3)) * w,
                    rng.uniform(-0.99, 0.99, (400, 3)) * w, w], -1).astype(np.float32)
    tri[::7, 1:] = tri[::7, :1] + 0.01 * (tri[::7, 1:] - tri[::7, :1])  # small ones
    tri = jnp.asarray(tri)
    assert bool(jnp.all(inside_volume(tri)))
    for jitter in (False, True):
        for cull in (False, True):
            kw = dict(height=24, width=32, cull_backfaces=cull, jitter=jitter)
            np.testing.assert_array_equal(np.asarray(corner_boxes(tri, **kw)), np.asarray(clip_boxes(tri, **kw)))


def test_pair_rank_float_division_is_exact_below_2_22():
    # The sweep finds a pair's row and column in its box with a float32 division when every box
    # holds fewer than 2^22 pixels; compared with numpy's integer divmod over that whole range
    # (every column count up to 2048, ranks up to 2^22 - 1, both ends included).
    from jaxgfx.raster._bins import _floor_divmod

    rng = np.random.default_rng(0)
    k = np.concatenate([np.arange(0, 2**22, 37), 2**22 - 1 - np.arange(64)]).astype(np.int32)
    cols = rng.integers(1, 2049, size=k.shape).astype(np.int32)
    cols[:2048] = np.arange(1, 2049)
    q, r = _floor_divmod(jnp.asarray(k), jnp.asarray(cols), True)
    q_ref, r_ref = np.divmod(k, cols)
    np.testing.assert_array_equal(np.asarray(q), q_ref)
    np.testing.assert_array_equal(np.asarray(r), r_ref)

"""``antialias``: exact coverage of straight edges, the silhouette test, gradients with respect
to silhouette vertices against central differences (reverse and forward mode), and the
``render.antialias`` flag of the raster method."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgfx
from jaxgfx import _xla
from jaxgfx import transforms as T
from jaxgfx.geometry.mesh import icosphere
from jaxgfx.raster import antialias, edge_neighbours, edge_opposites, interpolate, rasterize
from jaxgfx.scene import load_scene

H, W = 24, 32

# Compiling is most of this module's time (small images, each program run a few times): its
# programs are compiled unoptimised (tests/conftest.py; docs/benchmarks.md, "Test suite"), with
# every assertion unchanged.
pytestmark = pytest.mark.usefixtures("unoptimised_programs")

# The compile options ``render`` gives raster programs (XLA's elemental CPU emitters): the same
# results, about half the compile time, which is most of this module's cost.
_jit = functools.partial(jax.jit, compiler_options=_xla.compiler_options("raster"))


def _aa_image(clip, faces, colours, background=0.0):
    fr = rasterize(clip, faces, height=H, width=W)
    col = jnp.where(fr.mask[..., None], interpolate(colours, faces, fr), background)
    return antialias(col, fr, clip, faces), col


def _half_plane(edge_x, edge_y):
    """A white quad over black whose right edge is the vertical line at pixel X = edge_x and
    whose bottom edge is the horizontal line at pixel Y = edge_y (NDC from pixels)."""
    x = 2 * edge_x / W - 1
    y = 1 - 2 * edge_y / H
    clip = jnp.stack([jnp.stack([-3.0, y, 0.0, 1.0]), jnp.stack([x, y, 0.0, 1.0]),
                      jnp.stack([x, 3.0, 0.0, 1.0]), jnp.stack([-3.0, 3.0, 0.0, 1.0])])
    return clip, jnp.asarray([[0, 1, 2], [0, 2, 3]], jnp.int32)


def test_straight_edges_get_their_exact_coverage_and_gradient():
    with jax.enable_x64(True):
        def image(ex, ey):
            clip, faces = _half_plane(ex, ey)
            return _aa_image(clip, faces, jnp.ones((4, 1)))[0][..., 0]

        ex, ey = 20.3, 15.8  # the quad covers X < 20.3, Y < 15.8

        def everything(ex, ey):
            # One compiled program: the image, its gradient and tangent with respect to the edge
            # positions, and the gradient of the image without antialias.
            total = lambda a, b: image(a, b).sum()  # noqa: E731
            tx = jax.jvp(lambda a: total(a, ey), (ex,), (jnp.ones_like(ex),))[1]
            hard = jax.grad(lambda a: _aa_image(*_half_plane(a, ey), jnp.ones((4, 1)))[1].sum())(ex)
            return image(ex, ey), jax.grad(total, argnums=(0, 1))(ex, ey), tx, hard

        out, (gx, gy), tx, g_hard = _jit(everything)(jnp.float64(ex), jnp.float64(ey))
        out = np.asarray(out)
        # Box-filter coverage of each pixel by the quad, from the geometry.
        cx = np.clip(ex - np.arange(W), 0, 1)
        cy = np.clip(ey - np.arange(H), 0, 1)
        exact = cy[:, None] * cx[None, :]
        inner = (np.arange(H)[:, None] != 15) | (np.arange(W)[None, :] != 20)
        np.testing.assert_allclose(out[inner], exact[inner], atol=1e-12)
        # The pixel at the corner is blended along one pair only (from its left neighbour):
        # 0.3, where the exact area is 0.3 x 0.8 (the op is exact for edges, not corners).
        assert abs(out[15, 20] - 0.3) < 1e-12
        # d(sum of the image)/d(edge position): rate 1 for each row the vertical edge crosses
        # (rows 0..15: 16) and each column the horizontal one crosses (0..19: 20); the area's
        # own derivatives, 15.8 and 20.3, differ by the corner pixel's share.
        np.testing.assert_allclose([float(gx), float(gy)], [16.0, 20.0], rtol=1e-12)
        np.testing.assert_allclose(float(tx), float(gx), rtol=1e-12)
        # Without antialiasing the image is piecewise constant: no gradient at all.
        assert abs(float(g_hard)) < 1e-12  # (rounding of barycentrics that sum to 1)


def test_edge_opposites():
    v, faces = icosphere(1)
    opp = np.asarray(edge_opposites(jnp.asarray(faces)))
    f = np.asarray(faces)
    for t in range(len(f)):
        for k in range(3):
            a, b = f[t, (k + 1) % 3], f[t, (k + 2) % 3]
            # The other face on edge (a, b) holds a, b and the opposite vertex.
            others = [s for s in range(len(f)) if s != t and a in f[s] and b in f[s]]
            assert len(others) == 1
            assert opp[t, k] in f[others[0]] and opp[t, k] not in (a, b)
    # An open strip of two faces sharing edge (1, 2): across it each sees the other's third
    # vertex (3 and 0); boundary edges have no neighbour and give the face's own corner.
    strip = jnp.asarray([[0, 1, 2], [2, 1, 3]], jnp.int32)
    assert np.asarray(edge_opposites(strip)).tolist() == [[3, 1, 2], [2, 1, 0]]


def _sphere_clip(centre, level=2):
    proj = T.perspective_fov(50.0, W / H, 0.5, 20.0) @ T.look_at(
        jnp.asarray([0.0, 0.0, 3.0]), jnp.zeros(3), jnp.asarray([0.0, 1.0, 0.0]))
    v, faces = icosphere(level)
    p = 0.8 * jnp.asarray(v, centre.dtype) + centre
    return jnp.concatenate([p, jnp.ones((len(p), 1), p.dtype)], 1) @ proj.T.astype(p.dtype), jnp.asarray(faces)


def test_only_silhouette_edges_are_blended():
    # A closed sphere in one colour: every blended pixel is on the silhouette, where the image
    # goes from the sphere to the background; interior edges between faces change nothing.
    clip, faces = _sphere_clip(jnp.asarray([0.1, 0.0, 0.0]))
    out, hard = _jit(_aa_image)(clip, faces, jnp.ones((clip.shape[0], 1)))
    out, hard = np.asarray(out[..., 0]), np.asarray(hard[..., 0])
    changed = np.abs(out - hard) > 0
    mask = hard > 0
    border = np.zeros_like(mask)
    border[:, :-1] |= mask[:, :-1] != mask[:, 1:]
    border[:, 1:] |= mask[:, :-1] != mask[:, 1:]
    border[:-1] |= mask[:-1] != mask[1:]
    border[1:] |= mask[:-1] != mask[1:]
    assert changed.sum() > 20 and np.all(border[changed])
    assert np.all((out >= 0) & (out <= 1 + 1e-6))


def test_gradients_match_central_differences_float64():
    # Smoothly coloured sphere over a grey background: interior gradients (barycentrics) and
    # silhouette gradients (antialias) together, w.r.t. the sphere's centre and every vertex.
    with jax.enable_x64(True):
        rng = np.random.default_rng(0)
        v, faces = icosphere(2)
        colours = jnp.asarray(rng.uniform(0.2, 1.0, (len(v), 3)))
        weights = jnp.asarray(rng.uniform(size=(H, W, 3)))
        proj = T.perspective_fov(50.0, W / H, 0.5, 20.0) @ T.look_at(
            jnp.asarray([0.0, 0.0, 3.0]), jnp.zeros(3), jnp.asarray([0.0, 1.0, 0.0]))
        base = 0.8 * jnp.asarray(v, jnp.float64) * jnp.asarray(rng.uniform(0.9, 1.1, (len(v), 1)))
        f = jnp.asarray(faces)

        def loss(points):
            clip = jnp.concatenate([points, jnp.ones((len(points), 1))], 1) @ proj.T
            return jnp.sum(weights * _aa_image(clip, f, colours, background=0.3)[0])

        x0 = base + jnp.asarray([0.13, -0.07, 0.0])
        dirs = jnp.asarray(rng.normal(size=(3, len(v), 3)))
        dirs = dirs.at[0].set(jnp.broadcast_to(jnp.asarray([1.0, 0.4, -0.2]), (len(v), 3)))  # a pose
        h = 1e-6
        grad = _jit(jax.grad(loss))(x0)
        f_jit = _jit(loss)
        jvp = _jit(lambda d: jax.jvp(loss, (x0,), (d,))[1])
        for d in dirs:
            fd = (float(f_jit(x0 + h * d)) - float(f_jit(x0 - h * d))) / (2 * h)
            rev = float(jnp.sum(grad * d))
            # h = 1e-6 moves no edge across a pixel centre here (checked: the discrete parts
            # are the same at x0 +- h d); error O(h^2) ~ 1e-12 relative plus 1e-16 / h.
            np.testing.assert_allclose(rev, fd, rtol=1e-6, atol=1e-8)
            np.testing.assert_allclose(float(jvp(d)), rev, rtol=1e-10)
        # The silhouette term is really there: without antialias the pose derivative differs.
        def hard_loss(points):
            clip = jnp.concatenate([points, jnp.ones((len(points), 1))], 1) @ proj.T
            return jnp.sum(weights * _aa_image(clip, f, colours, background=0.3)[1])

        hard = float(jnp.sum(_jit(jax.grad(hard_loss))(x0) * dirs[0]))
        assert abs(hard - float(jnp.sum(grad * dirs[0]))) > 0.1 * abs(hard)


@pytest.mark.parametrize("flag", [False, True])
def test_render_antialias_flag(flag):
    scene = {
        "render": {"method": "raster", "width": W, "height": H, "antialias": flag},
        "camera": {"position": [0, 0.0, 3.0], "target": [0, 0, 0], "up": [0, 1, 0], "fov_y": 45},
        "lights": [{"type": "ambient", "color": [1, 1, 1]}],
        "materials": {"m": {"ambient": [1.0, 1.0, 1.0], "diffuse": [0, 0, 0], "specular": [0, 0, 0]}},
        "objects": [{"type": "sphere", "center": [0.05, 0, 0], "radius": 0.7, "material": "m",
                     "tessellation": 2}],
    }
    s = load_scene(scene)
    assert s.render.antialias is flag
    img = np.asarray(jaxgfx.render(s))
    grey = np.unique(np.round(img[..., 0], 6))
    if flag:
        assert len(grey) > 5  # fractional coverage at the silhouette
        # d(image sum)/d(sphere centre x) is 0 by symmetry only at the exact centre; here the
        # silhouette moves with it: a non-zero derivative from the raster method.
        ramp = jnp.linspace(0.0, 1.0, W)
        g = jax.grad(lambda c: jnp.sum(jaxgfx.render(s.with_value("objects[0].center", c))[..., 0]
                                       * ramp))(jnp.asarray([0.05, 0.0, 0.0]))
        assert abs(float(g[0])) > 1.0
    else:
        assert set(grey.tolist()) <= {0.0, 1.0}
    assert load_scene(scene).render.antialias is flag


def test_bad_arguments():
    clip, faces = _half_plane(10.0, 10.0)
    fr = _jit(functools.partial(rasterize, height=H, width=W))(clip, faces)
    with pytest.raises(ValueError, match="color must be"):
        antialias(jnp.zeros((H, W)), fr, clip, faces)
    with pytest.raises(ValueError, match="faces must be"):
        antialias(jnp.zeros((H, W, 3)), fr, clip, faces.astype(jnp.float32))
    with pytest.raises(ValueError, match="neighbours must be two arrays shaped like faces"):
        antialias(jnp.zeros((H, W, 3)), fr, clip, faces, neighbours=(faces[:1], faces))


def test_fit_through_raster_antialias_accepts_hidden_vertices():
    # A mesh's vertices through the hard rasterizer: the back half of the sphere is hidden, its
    # Jacobian columns are exactly zero, and the fit goes on with them (only a mesh none of
    # whose vertices shows is refused).
    v, f = icosphere(1)
    d = {
        "render": {"method": "raster", "width": W, "height": H, "antialias": True},
        "camera": {"position": [0, 0.0, 3.0], "target": [0, 0, 0], "up": [0, 1, 0], "fov_y": 45},
        "lights": [{"type": "ambient", "color": [1, 1, 1]}],
        "materials": {"m": {"ambient": [1.0, 1.0, 1.0], "diffuse": [0, 0, 0], "specular": [0, 0, 0]}},
        "objects": [{"type": "mesh", "vertices": (0.7 * v).tolist(), "faces": f.tolist(), "material": "m"}],
    }
    truth = load_scene({**d, "objects": [{**d["objects"][0], "vertices": (0.75 * v).tolist()}]})
    target = np.asarray(jaxgfx.render(truth))
    res = jaxgfx.fit(load_scene(d), target, ["objects[0].vertices"], solver="adam", jac="bwd", max_steps=5,
                     learning_rate=0.01)
    assert res.history[-1] < res.history[0]
    got = np.asarray(res.values["objects[0].vertices"])
    back = v[:, 2] < -0.5  # hidden from the camera at +z: left where they were
    np.testing.assert_array_equal(got[back], np.float32(0.7 * v[back]))
    d["objects"][0]["vertices"] = (0.7 * v + [0, 0, 10.0]).tolist()  # behind the camera: no effect
    with pytest.raises(ValueError, match="does not affect the image"):
        jaxgfx.fit(load_scene(d), target, ["objects[0].vertices"], solver="adam", jac="bwd", max_steps=1)


def test_extreme_clip_space_input_stays_finite():
    # The general case a user of rasterize(clip, faces) feeds: random clip-space triangles with
    # mixed signs of w (vertices behind the camera), crossing near and far, plus a zero-area
    # triangle (two equal corners) and a sliver (three nearly collinear corners). Values and
    # gradients with respect to every clip coordinate stay finite.
    rng = np.random.default_rng(7)
    n = 24
    clip = rng.uniform(-1.5, 1.5, (3 * n, 4))
    clip[:, 3] = rng.uniform(-0.5, 2.0, 3 * n)
    clip[3 * 5 + 1] = clip[3 * 5]  # zero area
    clip[3 * 6 + 2] = clip[3 * 6] + 1e-7 * (clip[3 * 6 + 1] - clip[3 * 6])  # sliver
    clip = jnp.asarray(clip, jnp.float32)
    faces = jnp.arange(3 * n, dtype=jnp.int32).reshape(n, 3)
    colours = jnp.asarray(rng.uniform(size=(3 * n, 3)), jnp.float32)
    weights = jnp.asarray(rng.uniform(size=(H, W, 3)), jnp.float32)

    def loss(c):
        return jnp.sum(weights * _aa_image(c, faces, colours)[0])

    value, grad = _jit(jax.value_and_grad(loss))(clip)
    image, hard = _jit(lambda c: _aa_image(c, faces, colours))(clip)
    assert bool(jnp.all(jnp.isfinite(image)))
    assert bool(jnp.isfinite(value)) and bool(jnp.all(jnp.isfinite(grad)))
    # Some silhouette is blended, so the check is not vacuous.
    assert bool(jnp.any(image != hard))


def test_edge_neighbours_hashed_in_jit_match_the_sort():
    # Under jit the edges are matched by hashing; on a concrete mesh by a sort on the host. Both
    # must agree on a closed mesh, an open one (boundary edges), and a mesh with an edge shared
    # by three faces (non-manifold: the hash cannot match it, so the traced path sorts too).
    _, ico = icosphere(2)
    strip = np.asarray([[0, 1, 2], [2, 1, 3], [2, 3, 4]], np.int32)
    fan = np.asarray([[0, 1, 2], [1, 0, 3], [0, 1, 4], [2, 1, 5]], np.int32)
    traced = _jit(edge_neighbours)
    for faces in (np.asarray(ico, np.int32), strip, fan):
        host = edge_neighbours(faces)
        for got, want in zip(traced(jnp.asarray(faces)), host, strict=True):
            np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    # The fan's edge (0, 1) has three faces: each gets one of the others across it.
    nbr = np.asarray(edge_neighbours(fan)[0])
    assert nbr[0, 2] in (1, 2) and nbr[1, 2] in (0, 2) and nbr[2, 2] in (0, 1)


def test_first_true_equals_nonzero():
    # The packed-word search for the first qualifying pairs against jnp.nonzero, on masks of
    # every density, lengths that are and are not a multiple of 32, and sizes past the count.
    from jaxgfx.raster._antialias import _first_true

    rng = np.random.default_rng(5)
    first = _jit(_first_true, static_argnums=1)
    for n, density, size in [(4093, 0.02, 64), (33, 0.9, 40), (64, 0.0, 8), (1000, 0.5, 1000)]:
        mask = rng.random(n) < density
        want = np.full(size, -1)
        hits = np.flatnonzero(mask)[:size]
        want[:len(hits)] = hits
        np.testing.assert_array_equal(np.asarray(first(jnp.asarray(mask), size)), want)


def _two_meshes(shading):
    v, f = icosphere(1)
    strip_v = [[-1.5, -0.9, 0.0], [-0.5, -0.9, 0.0], [-1.5, -0.2, 0.0], [-0.5, -0.2, 0.2]]
    return load_scene({
        "render": {"method": "raster", "width": W, "height": H, "antialias": True},
        "camera": {"position": [0, 0.0, 3.0], "target": [0, 0, 0], "up": [0, 1, 0], "fov_y": 45},
        "lights": [{"type": "point", "position": [2, 2, 3], "color": [1, 1, 1]}],
        "materials": {"m": {"diffuse": [0.6, 0.5, 0.4]}},
        "objects": [{"type": "sphere", "center": [0.6, 0.3, -0.5], "radius": 0.4, "material": "m",
                     "tessellation": 1},
                    {"type": "mesh", "vertices": (0.6 * v).tolist(), "faces": f.tolist(),
                     "material": "m", "shading": shading},
                    {"type": "mesh", "vertices": strip_v, "faces": [[0, 1, 2], [2, 1, 3]],
                     "material": "m", "shading": shading}],
    })


def _welded_neighbours(positions, faces):
    """edge_neighbours of the faces with vertices at one position made one (the truth for a
    flat-shaded mesh, whose corners are separate vertices of scene_triangles)."""
    _, first, inverse = np.unique(np.round(np.asarray(positions), 9), axis=0, return_index=True,
                                  return_inverse=True)
    nbr, opp = edge_neighbours(inverse.reshape(-1)[np.asarray(faces)])
    return np.asarray(nbr), first[np.asarray(opp)]


@pytest.mark.parametrize("shading", ["smooth", "flat"])
def test_scene_adjacency_follows_each_objects_topology(shading):
    # The pipeline gives antialias each object's own adjacency (the loader's Mesh.edges): across
    # the shared edges of a flat-shaded mesh too, whose corners are separate vertices, so only
    # outlines are silhouettes. Checked against the faces with coincident vertices welded, under
    # jit and not; with_value renews it for a mesh's new faces.
    from jaxgfx.tessellate import scene_edge_neighbours, scene_triangles

    s = _two_meshes(shading)
    positions, _, faces, _ = scene_triangles(s, with_normals=False)
    nbr, first_of = _welded_neighbours(positions, faces)
    _, first, inverse = np.unique(np.round(np.asarray(positions), 9), axis=0, return_index=True,
                                  return_inverse=True)
    for got_nbr, got_opp in (scene_edge_neighbours(s), _jit(scene_edge_neighbours)(s)):
        np.testing.assert_array_equal(np.asarray(got_nbr), nbr)
        np.testing.assert_array_equal(first[inverse.reshape(-1)[np.asarray(got_opp)]], first_of)
    assert (nbr < 0).sum() == 4  # the strip's outline; the sphere and the closed mesh have none
    mesh = s.objects[1]
    swapped = jnp.asarray(np.asarray(mesh.faces)[:, ::-1].copy())
    s2 = s.with_value("objects[1].faces", swapped)
    positions2, _, faces2, _ = scene_triangles(s2, with_normals=False)
    np.testing.assert_array_equal(np.asarray(_jit(scene_edge_neighbours)(s2)[0]),
                                  _welded_neighbours(positions2, faces2)[0])
    # The pipeline's adjacency blends as the welded mesh (the same triangles, each position one
    # vertex) with its own adjacency does; a flat mesh's own corner numbering makes every edge
    # an outline and blends more pixels.
    proj = T.perspective_fov(45.0, W / H, 0.5, 20.0) @ T.look_at(
        jnp.asarray([0.0, 0.0, 3.0]), jnp.zeros(3), jnp.asarray([0.0, 1.0, 0.0]))
    welded_faces = jnp.asarray(inverse.reshape(-1)[np.asarray(faces)], jnp.int32)

    def clip_of(p):
        return jnp.concatenate([p, jnp.ones((len(p), 1), p.dtype)], 1) @ proj.T.astype(p.dtype)

    @_jit
    def blended(clip, faces, neighbours):
        fr = rasterize(clip, faces, height=H, width=W)
        col = jnp.where(fr.mask[..., None], interpolate(clip[:, :3], faces, fr), 0.1)
        return col, antialias(col, fr, clip, faces, neighbours=neighbours)

    clip, welded_clip = clip_of(positions), clip_of(positions[first])
    col, given = (np.asarray(x) for x in blended(clip, faces, scene_edge_neighbours(s)))
    welded = np.asarray(blended(welded_clip, welded_faces, edge_neighbours(np.asarray(welded_faces)))[1])
    np.testing.assert_allclose(given, welded, atol=1e-6)
    changed = np.any(np.abs(given - col) > 1e-6, axis=-1).sum()
    assert changed > 0
    if shading == "flat":
        every_edge = np.asarray(blended(clip, faces, edge_neighbours(np.asarray(faces)))[1])
        assert np.any(np.abs(every_edge - col) > 1e-6, axis=-1).sum() > changed


def test_pair_capacity_bounds_the_walk_and_not_the_result():
    # The default buffer holds every qualifying pair here, so it gives what walking every pixel
    # pair of the image gives (the same sums; 1e-6 leaves room for the order of float32
    # additions). With capacity 0 nothing is blended; with a few dozen (not every qualifying
    # pair is a hit), at most two pixels per walked pair change, and fewer than with all.
    clip, faces = _sphere_clip(jnp.asarray([0.05, -0.1, 0.0]))
    colours = jnp.asarray(np.random.default_rng(3).uniform(size=(clip.shape[0], 3)), jnp.float32)
    fr = _jit(functools.partial(rasterize, height=H, width=W))(clip, faces)
    col = jnp.where(fr.mask[..., None], interpolate(colours, faces, fr), 0.2)
    every = H * (W - 1) + (H - 1) * W
    blend = _jit(antialias, static_argnames="capacity")
    full = np.asarray(blend(col, fr, clip, faces, capacity=every))
    np.testing.assert_allclose(np.asarray(blend(col, fr, clip, faces)), full, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(blend(col, fr, clip, faces, capacity=0)), np.asarray(col))
    few = np.asarray(blend(col, fr, clip, faces, capacity=40))
    changed = np.any(np.abs(few - np.asarray(col)) > 0, axis=-1)
    assert 0 < changed.sum() <= 80
    assert np.any(np.abs(full - np.asarray(col)) > 0, axis=-1).sum() > changed.sum()


def _square_area_inside(centre, normal, offset):
    """Area of the unit pixel around ``centre`` where ``normal . x > offset``: the square
    clipped by the half-plane (Sutherland-Hodgman), then the shoelace formula (float64)."""
    cx, cy = centre
    poly = [(cx - 0.5, cy - 0.5), (cx + 0.5, cy - 0.5), (cx + 0.5, cy + 0.5), (cx - 0.5, cy + 0.5)]
    f = [normal[0] * x + normal[1] * y - offset for x, y in poly]
    out = []
    for k in range(4):
        (p, fp), (q, fq) = (poly[k], f[k]), (poly[(k + 1) % 4], f[(k + 1) % 4])
        if fp > 0:
            out.append(p)
        if (fp > 0) != (fq > 0):
            r = fp / (fp - fq)
            out.append((p[0] + r * (q[0] - p[0]), p[1] + r * (q[1] - p[1])))
    return 0.5 * abs(sum(a[0] * b[1] - b[0] * a[1] for a, b in zip(out, out[1:] + out[:1], strict=True)))


def test_rotating_edge_gets_exact_coverage_and_is_continuous_across_45_degrees(optimised_programs):
    # (Optimised: its time is running 401 rotations, 12.6 s unoptimised against 6.8 s.)
    # One straight edge through the image (the triangle's other edges far outside), rotated
    # from 40 to 50 degrees about a point away from the image's corners: every pixel gets its
    # exact box coverage by the half-plane, whichever pair direction carries it, so the image
    # moves continuously where the edge passes 45 degrees (a one-direction blend switches there).
    with jax.enable_x64(True):
        h, w = 16, 24
        centre = np.asarray([12.3, 7.9])  # pixels; the line meets the border 2.9..22 from a corner
        faces = jnp.asarray([[0, 1, 2]], jnp.int32)

        def image(theta):
            d = jnp.stack([jnp.cos(theta), jnp.sin(theta)])
            n = jnp.stack([-d[1], d[0]])
            pts = jnp.stack([centre + 40 * d, centre - 40 * d, centre + 40 * n])
            clip = jnp.stack([2 * pts[:, 0] / w - 1, 1 - 2 * pts[:, 1] / h, jnp.zeros(3), jnp.ones(3)], -1)
            fr = rasterize(clip, faces, height=h, width=w)
            col = jnp.where(fr.mask[..., None], 1.0, 0.0)
            return antialias(col, fr, clip, faces)[..., 0]

        step = np.radians(10.0) / 400
        thetas = np.radians(40.0) + step * np.arange(401)
        imgs = np.asarray(_jit(jax.vmap(image))(jnp.asarray(thetas)))
        for k in (0, 190, 200, 210, 400):  # 40, 44.75, 45, 45.25, 50 degrees
            n = np.asarray([-np.sin(thetas[k]), np.cos(thetas[k])])
            exact = np.asarray([[_square_area_inside((j + 0.5, i + 0.5), n, n @ centre) for j in range(w)]
                                for i in range(h)])
            np.testing.assert_allclose(imgs[k], exact, atol=1e-9)  # float64 rounding of the areas
        # Continuity: a rotation by `step` about `centre` moves each point of the line inside a
        # pixel whose centre is at distance rho by at most (rho + sqrt(2)/2) step, along a chord
        # of at most sqrt(2): the pixel's coverage changes by at most that swept area.
        jj, ii = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
        rho = np.hypot(jj - centre[0], ii - centre[1])
        bound = np.sqrt(2) * (rho + np.sqrt(2) / 2) * step
        assert np.all(np.abs(np.diff(imgs, axis=0)) <= bound + 1e-12)

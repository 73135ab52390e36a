"""Shadow maps (jaxgfx.shadows) against exact shadow rays.

The reference is an independent float64 numpy shadow-ray test (Moller-Trumbore against every
triangle) on the *same* triangles the shadow map rasterizes, so what is measured is the shadow
map's error, not tessellation. Receivers are points sampled on the floor directly (no camera),
which keeps the tests small; the raster pipeline's own call is checked by the hook tests below.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgfx import load_scene
from jaxgfx import shadows as S
from jaxgfx.geometry import cube, icosphere, plane_mesh

# Compiling is most of this module's time: its programs are compiled unoptimised
# (tests/conftest.py, unoptimised_programs).
pytestmark = pytest.mark.usefixtures("unoptimised_programs")

# ---------------------------------------------------------------------------------------------
# Helpers


def _sphere(c, r, level):
    v, f = icosphere(level)
    return v * r + np.asarray(c, float), f


def _floor(y, size, n):
    v, f = plane_mesh(size, n)
    v = v[:, [0, 2, 1]].copy()  # plane z = 0 -> y = 0
    v[:, 1] = y
    return v, f


def _box(lo, hi):
    v, f = cube()
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return lo + (v + 1) / 2 * (hi - lo), f


def _merge(meshes):
    vs, fs, off = [], [], 0
    for v, f in meshes:
        vs.append(v)
        fs.append(f + off)
        off += len(v)
    return np.concatenate(vs), np.concatenate(fs).astype(np.int32)


def _scene(lights, render=None, dtype=jnp.float32):
    d = {"render": {"method": "raster", "width": 8, "height": 8, **(render or {})},
         "camera": {"position": [0, 3, 6], "target": [0, 0, 0], "up": [0, 1, 0], "fov_y": 45},
         "lights": lights, "materials": {"m": {"diffuse": [0.8, 0.8, 0.8]}},
         "objects": [{"type": "sphere", "center": [0, 0, 0], "radius": 1.0, "material": "m"}]}
    return load_scene(d, dtype=dtype)


def _exact(points, tris, light):
    """float64 shadow rays: 1 where nothing lies between the point and the light."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    tris = np.asarray(tris, np.float64)
    if light["type"] == "point":
        d = np.asarray(light["position"], float) - p
        dist = np.linalg.norm(d, axis=1)
        d = d / dist[:, None]
    else:
        d = -np.asarray(light["direction"], float)
        d = np.broadcast_to(d / np.linalg.norm(d), p.shape)
        dist = np.full(len(p), np.inf)
    v0, e1, e2 = tris[:, 0], tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
    out = np.ones(len(p))
    for s in range(0, len(p), 256):
        o, dd = p[s:s + 256, None], d[s:s + 256, None]
        pv = np.cross(dd, e2[None])
        det = np.sum(e1[None] * pv, -1)
        ok = np.abs(det) > 1e-14
        inv = 1 / np.where(ok, det, 1)
        sv = o - v0[None]
        u = np.sum(sv * pv, -1) * inv
        q = np.cross(sv, e1[None])
        v = np.sum(dd * q, -1) * inv
        t = np.sum(e2[None] * q, -1) * inv
        # Self-intersection guard of 1e-6 relative: float64 rounding is ~1e-15 of that.
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-6) & (t < dist[s:s + 256, None] * (1 - 1e-9))
        out[s:s + 256] = np.where(hit.any(-1), 0.0, 1.0)
    return out.reshape(np.shape(points)[:-1])


def _floor_points(y, half, n):
    g = (np.arange(n) + 0.5) / n * 2 * half - half
    x, z = np.meshgrid(g, g)
    pts = np.stack([x, np.full_like(x, y), z], -1)
    return pts, np.broadcast_to([0.0, 1.0, 0.0], pts.shape).copy(), 2 * half / n


# Compile time dominates these tests, so they share programs: every mesh is padded to the same
# vertex and face counts (padding: copies of vertex 0 and faces (0, 0, 0), which have no area,
# are never drawn and occlude nothing), every set of receivers is a 48 x 48 grid, and the light
# kinds use one map size and PCF width each (directional 256, point 128, PCF 3).
_PAD_V, _PAD_F = 361, 672  # the ring of spheres: 8 x 42 + 25 vertices, 8 x 80 + 32 faces
GRID = 48
DIR_MAP, POINT_MAP = {"shadow_map_size": 256, "pcf": 3}, {"shadow_map_size": 128, "pcf": 3}


def _padded(meshes):
    pos, fac = _merge(meshes)
    assert len(pos) <= _PAD_V and len(fac) <= _PAD_F
    pos = np.concatenate([pos, np.repeat(pos[:1], _PAD_V - len(pos), 0)])
    fac = np.concatenate([fac, np.zeros((_PAD_F - len(fac), 3), np.int32)])
    return pos, fac


_shadow_visibility = eqx.filter_jit(S.shadow_visibility)


def _visibility(lights, meshes, points, normals, dtype=jnp.float32, **render):
    sc = _scene(lights, render, dtype)
    pos, fac = _padded(meshes)
    assert np.shape(points) == (GRID, GRID, 3)
    out = _shadow_visibility(sc, jnp.asarray(pos, dtype), jnp.asarray(fac), jnp.asarray(points, dtype),
                             jnp.asarray(normals, dtype))
    return [None if v is None else np.asarray(v) for v in out], pos[fac]


def _dilate(mask, r):
    """Cells within r cells (Chebyshev) of a True cell."""
    out = mask.copy()
    for di in range(-r, r + 1):
        for dj in range(-r, r + 1):
            out |= np.roll(np.roll(mask, di, 0), dj, 1)
    return out


SPHERE_ON_FLOOR = [_sphere([0, 0, 0], 1.0, 2), _floor(-1.0, 4.0, 4)]
SUN = {"type": "directional", "direction": [-0.4, -1.0, -0.3], "color": [1, 1, 1], "cast_shadows": True}
BULB = {"type": "point", "position": [1.5, 3.0, 1.0], "color": [1, 1, 1], "cast_shadows": True}


# ---------------------------------------------------------------------------------------------
# Texel geometry (no rasterizer involved)


@pytest.mark.parametrize("kind", ["point", "directional"])
def test_texel_rays_locate_their_own_texel(kind):
    """texel_ray and locate are inverses: the centre ray of texel (m, i, j) lands back in it,
    including the first and last rows and columns of every cube face (the seams)."""
    pos, fac = _merge(SPHERE_ON_FLOOR)
    light = S.PointLight(jnp.asarray([0.3, 2.0, -0.2]), jnp.ones(3)) if kind == "point" else \
        S.DirectionalLight(jnp.asarray(np.array([-0.4, -1, -0.3]) / np.linalg.norm([-0.4, -1, -0.3]), jnp.float32), jnp.ones(3))
    size = 8
    m_count = 6 if kind == "point" else 1
    m, i, j = np.meshgrid(np.arange(m_count), np.arange(size), np.arange(size), indexing="ij")

    @jax.jit  # one program (eager calls would compile every small op on its own)
    def run(light, pos, m, i, j):
        if kind == "point":
            views, projs = S.cube_faces(light.position, pos[fac])
            eye = light.position
        else:
            view, proj, eye = S.fit_directional(light.direction, pos, size=size)
            views, projs = view[None], proj[None]
        sm = S.ShadowMap(views, projs, jnp.zeros((m_count, size, size), jnp.int32), jnp.zeros((1, 3, 3)),
                         jnp.zeros((1, 3), jnp.int32), eye, kind=kind)

        def back(m, i, j):
            o, w = S.texel_ray(sm, m, i, j)
            return S.locate(sm, o + 2.0 * w)

        return jax.vmap(back)(m, i, j)

    mm, u, v = run(light, jnp.asarray(pos, jnp.float32), m.ravel(), i.ravel(), j.ravel())
    assert np.array_equal(np.asarray(mm), m.ravel())
    # Texel centres sit half a texel from every edge; float32 rounding is ~1e-5 texels.
    np.testing.assert_allclose(np.asarray(u), j.ravel() + 0.5, atol=1e-3)
    np.testing.assert_allclose(np.asarray(v), i.ravel() + 0.5, atol=1e-3)


def test_edge_neighbours_of_a_closed_mesh():
    """Every edge of a closed icosphere has exactly one neighbour, and it points back."""
    _, f = icosphere(1)
    nb = np.asarray(jax.jit(S.edge_neighbours)(jnp.asarray(f)))
    assert (nb >= 0).all()
    for t in range(len(f)):
        for k in range(3):
            assert t in nb[nb[t, k]]


# ---------------------------------------------------------------------------------------------
# Depth pass


@pytest.mark.parametrize("light", [SUN, BULB], ids=["directional", "point"])
def test_depth_map_matches_ray_cast_depths(light):
    """The stored linear depth of every texel equals the float64 distance to the first surface
    along the texel's ray, except on the few texels whose centre is within rounding of a
    triangle edge (where either neighbour may win)."""
    sc = _scene([light])
    pos, fac = _merge(SPHERE_ON_FLOOR)
    size = 24

    @jax.jit
    def run(light):
        sm = S.depth_pass(light, jnp.asarray(pos, jnp.float32), jnp.asarray(fac), size=size)
        m, i, j = jnp.meshgrid(jnp.arange(sm.tri_id.shape[0]), jnp.arange(size), jnp.arange(size), indexing="ij")
        o, w = jax.vmap(lambda m, i, j: S.texel_ray(sm, m, i, j))(m.ravel(), i.ravel(), j.ravel())
        return S.depth_map(sm), o, w

    depth, o, w = (np.asarray(x) for x in run(sc.lights[0]))
    o, w = o.astype(np.float64), w.astype(np.float64)
    tris = pos[fac]
    v0, e1, e2 = tris[:, 0], tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
    pv = np.cross(w[:, None], e2[None])
    det = np.sum(e1[None] * pv, -1)
    inv = 1 / np.where(np.abs(det) > 1e-14, det, 1)
    s = o[:, None] - v0[None]
    u = np.sum(s * pv, -1) * inv
    q = np.cross(s, e1[None])
    v = np.sum(w[:, None] * q, -1) * inv
    t = np.sum(e2[None] * q, -1) * inv
    lo = -np.inf if light["type"] == "directional" else 0.0
    hit = (np.abs(det) > 1e-14) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > lo)
    ref = np.where(hit, t, np.inf).min(1).reshape(depth.shape)
    both = np.isfinite(ref) & np.isfinite(depth)
    assert np.mean(np.isfinite(ref) == np.isfinite(depth)) > 0.99
    # float32 depths of magnitude ~5: rounding ~1e-6 relative; 1e-4 absolute leaves margin.
    close = np.abs(depth[both] - ref[both]) < 1e-4
    assert close.mean() > 0.98, close.mean()


# ---------------------------------------------------------------------------------------------
# Acne, leaking, grazing light


@pytest.mark.parametrize("light", [SUN, BULB], ids=["directional", "point"])
def test_no_acne_on_the_lit_floor(light):
    """At the default bias (0.005) and PCF 3, every floor point that the exact test says is lit,
    and whose neighbourhood is lit too (so the filter cannot reach a shadow), is exactly 1."""
    pts, nrm, spacing = _floor_points(-1.0, 3.8, GRID)
    (vis,), tris = _visibility([light], SPHERE_ON_FLOOR, pts, nrm,
                               **(DIR_MAP if light["type"] == "directional" else POINT_MAP))
    exact = _exact(pts, tris, light)
    # The maps span about 8 world units (a 256 map fitted to the floor; a 128 cube face at
    # distance ~3-6): 1.5 texels (PCF 3) is < 0.1, under a cell (0.16) of the grid.
    safe = ~_dilate(exact < 0.5, 2)
    assert safe.sum() > 1000
    assert np.all(vis[safe] == 1.0), np.sum(vis[safe] < 1)
    # And the shadow itself is there: the points deep inside it are 0.
    deep = ~_dilate(exact > 0.5, 2)
    assert deep.sum() > 20 and np.all(vis[deep] == 0.0)


def test_no_light_leak_at_a_box_on_the_floor():
    """A box resting on the floor, light at 45 degrees from +x: along lines on the floor running
    away from the box's shadowed side (-x), the shadow map's boundary is within one sample (0.02)
    of the exact one, and the strip touching the box (the contact) is dark in both."""
    box = _box([-0.5, -1.0, -0.5], [0.5, 0.0, 0.5])
    light = {"type": "directional", "direction": [-1.0, -1.0, 0.0], "color": [1, 1, 1], "cast_shadows": True}
    meshes = [box, _floor(-1.0, 3.0, 2)]
    xs = -(0.5 + 0.01 + 0.02 * np.arange(75))  # from the box's shadowed wall (x = -0.5) out
    zs = np.linspace(-0.4, 0.4, 9)
    x, z = np.meshgrid(xs, zs)
    pts = np.stack([x, np.full_like(x, -1.0), z], -1)
    # Into the shared 48 x 48 receiver grid: the 9 x 75 points, then copies of them (the same
    # points, so the map is fitted to the same box).
    flat = pts.reshape(-1, 3)
    grid = flat[np.arange(GRID * GRID) % len(flat)].reshape(GRID, GRID, 3)
    nrm = np.broadcast_to([0.0, 1.0, 0.0], grid.shape).copy()
    # The map is fitted to these receivers: about 1.1 world units across the light in 256 texels,
    # so a texel is ~0.006 on the floor and the PCF 3 kernel reaches 0.006 either side, under a
    # third of the spacing of the points (0.02).
    (vis,), tris = _visibility([light], meshes, grid, nrm, **DIR_MAP)
    vis = vis.reshape(-1)[: len(flat)].reshape(pts.shape[:-1])
    exact = _exact(pts, tris, light)
    assert np.all(exact[:, 0] == 0) and np.all(vis[:, 0] == 0)  # contact strip dark
    # Exact shadow: x from -0.5 to -1.5 (box height 1 at 45 degrees).
    for row_v, row_e in zip(vis, exact, strict=True):
        edge_v = np.argmax(row_v > 0.5)
        edge_e = np.argmax(row_e > 0.5)
        assert abs(int(edge_v) - int(edge_e)) <= 1
        assert np.all(row_v[:edge_v] < 0.5)  # no lit gap inside the shadow (no leak)


def test_grazing_light_finite_and_no_acne():
    """Light 3 degrees above the horizon: the slope bias saturates, yet the lit floor stays 1 and
    every value is finite; the long shadow of a box is there."""
    elev = np.deg2rad(3.0)
    light = {"type": "directional", "direction": [-np.cos(elev), -np.sin(elev), 0.0], "color": [1, 1, 1],
             "cast_shadows": True}
    meshes = [_box([-0.2, -1.0, -0.2], [0.2, -0.8, 0.2]), _floor(-1.0, 4.0, 4)]
    pts, nrm, _ = _floor_points(-1.0, 3.8, GRID)
    for smooth in (False, True):
        (vis,), tris = _visibility([light], meshes, pts, nrm, **DIR_MAP, smooth_shadows=smooth)
        exact = _exact(pts, tris, light)
        assert np.all(np.isfinite(vis))
        safe = ~_dilate(exact < 0.5, 2)
        # Smooth comparisons give sigmoid(8) = 0.99966 on a lit flat receiver.
        assert np.all(vis[safe] >= (1.0 if not smooth else 0.999)), vis[safe].min()
        assert np.sum(exact < 0.5) > 30 and np.mean(vis[exact < 0.5] < 0.5) > 0.8


# ---------------------------------------------------------------------------------------------
# Omnidirectional light


def test_point_light_in_a_ring_shadows_every_direction():
    """Eight spheres around a point light (four of them centred on the seams between side
    faces of the cube map), their shadows crossing the side/bottom seam on the floor: every
    shadow is where the exact test puts it."""
    light = {"type": "point", "position": [0.0, 1.0, 0.0], "color": [1, 1, 1], "cast_shadows": True}
    angles = np.deg2rad(np.arange(8) * 45.0)
    ring = [_sphere([0.8 * np.cos(a), 0.5, 0.8 * np.sin(a)], 0.2, 1) for a in angles]
    meshes = ring + [_floor(0.0, 4.0, 4)]
    pts, nrm, _ = _floor_points(0.0, 3.5, GRID)
    (vis,), tris = _visibility([light], meshes, pts, nrm, **POINT_MAP)
    exact = _exact(pts, tris, light)
    # Each sphere's shadow centre is on the floor at radius 1.6 along its azimuth.
    for a in angles:
        c = np.array([1.6 * np.cos(a), 0.0, 1.6 * np.sin(a)])
        k = np.argmin(np.linalg.norm(pts - c, axis=-1))
        assert exact.ravel()[k] == 0 and vis.ravel()[k] == 0, np.rad2deg(a)
        # Between two shadows (azimuth + 22.5 degrees) the floor is lit.
        b = a + np.deg2rad(22.5)
        k = np.argmin(np.linalg.norm(pts - [1.6 * np.cos(b), 0, 1.6 * np.sin(b)], axis=-1))
        assert exact.ravel()[k] == 1 and vis.ravel()[k] == 1, np.rad2deg(b)
    # Overall: disagreements only on shadow boundaries (a 128 map: texel ~ 0.015-0.03 at the
    # floor, the PCF 3 kernel 1.5 texels either side, both under a cell of 0.15).
    wrong = np.abs(vis - exact) > 0.5
    edge = _dilate(exact < 0.5, 1) & _dilate(exact > 0.5, 1)
    assert np.all(~wrong | edge)


# ---------------------------------------------------------------------------------------------
# Smooth shadows: gradients


def test_smooth_shadow_gradient_matches_central_differences(optimised_programs):
    """jax.grad of the summed floor visibility w.r.t. the point light's position is finite, has
    the sign of central differences in every component, and integrates to the finite difference.
    (Optimised: running its programs is most of its time, 17 s unoptimised against 13 s.)

    The smooth shadow is continuous in the light position (except rare candidate changes), so the
    mean of the derivative over [x - h, x + h] must equal (f(x + h) - f(x - h)) / 2h. The sum over
    a grid is itself a sampled integral whose derivative varies from one light position to the
    next, hence the comparison of the central difference with the derivative's mean over the
    same interval (7 samples), to 15%: the jumps measured at this setting were < 5% of the change."""
    with jax.enable_x64(True):
        light = dict(BULB)
        sc = _scene([light], {"shadow_map_size": 96, "pcf": 1, "smooth_shadows": True}, jnp.float64)
        pos, fac = _merge(SPHERE_ON_FLOOR)
        pts, nrm, _ = _floor_points(-1.0, 3.5, 40)
        P, F = jnp.asarray(pos), jnp.asarray(fac)
        pts, nrm = jnp.asarray(pts), jnp.asarray(nrm)

        def loss(x):
            return jnp.sum(S.shadow_visibility(sc.with_value("lights[0].position", x), P, F, pts, nrm)[0])

        x0 = sc.get("lights[0].position")
        h = 0.05
        ts = np.linspace(-h, h, 7)  # includes -h and +h: the central difference's two points
        # Every light position the test needs (x0 + t e_k), through one compiled value-and-gradient
        # program (lax.map: one call; vmap would batch the rasterizer's while loops, slower).
        xs = jnp.asarray(np.concatenate([np.asarray(x0)[None] + ts[:, None] * np.eye(3)[k] for k in range(3)]))
        values, grads = jax.jit(lambda xs: jax.lax.map(jax.value_and_grad(loss), xs))(xs)
        values, grads = np.asarray(values).reshape(3, 7), np.asarray(grads).reshape(3, 7, 3)
        g0 = grads[0, 3]  # t = 0
        assert np.all(np.isfinite(grads))
        for k in range(3):
            fd = float((values[k, -1] - values[k, 0]) / (2 * h))
            mean_grad = float(np.mean(grads[k, :, k]))
            assert np.sign(mean_grad) == np.sign(fd), (k, mean_grad, fd)
            assert abs(mean_grad - fd) <= 0.15 * abs(fd), (k, mean_grad, fd)
            assert np.sign(g0[k]) == np.sign(fd), (k, g0[k], fd)


# ---------------------------------------------------------------------------------------------
# No depth pass without shadow-casting lights; the raster hook; input checks


def test_no_depth_pass_without_shadow_casting_lights():
    """Lights without cast_shadows get None and trace nothing: the jaxpr is empty."""
    sc = _scene([{"type": "point", "position": [1, 2, 1], "color": [1, 1, 1]},
                 {"type": "ambient", "color": [0.1, 0.1, 0.1]}])
    pos, fac = _merge(SPHERE_ON_FLOOR)
    pts = jnp.zeros((4, 4, 3))
    out = S.shadow_visibility(sc, jnp.asarray(pos, jnp.float32), jnp.asarray(fac), pts, pts)
    assert out == [None, None]
    jaxpr = jax.make_jaxpr(lambda p: S.shadow_visibility(sc, jnp.asarray(pos, jnp.float32), jnp.asarray(fac), p, p))(pts)
    assert len(jaxpr.eqns) == 0


def test_render_raster_runs_the_shadow_pass_only_when_a_light_casts_shadows(monkeypatch):
    """render(method='raster') calls shadow_visibility exactly when a light casts shadows, and
    the scene without shadows has a shorter program (no second rasterization)."""
    from jaxgfx.raster import render_raster

    def counting(*args):
        counting.calls += 1
        return real(*args)

    real = S.shadow_visibility
    counting.calls = 0
    monkeypatch.setattr(S, "shadow_visibility", counting)
    base = load_scene("default", overrides={"render": {"method": "raster", "width": 16, "height": 16,
                                                         "shadow_map_size": 32, "tessellation": 1}})
    off = eqx.tree_at(lambda s: s.lights[0], base,
                      S.PointLight(base.lights[0].position, base.lights[0].color, cast_shadows=False))
    n_off = len(jax.make_jaxpr(lambda s: render_raster(s))(off).eqns)
    assert counting.calls == 0
    jaxpr_on = jax.make_jaxpr(lambda s: render_raster(s))(base)
    assert counting.calls == 1
    assert len(jaxpr_on.eqns) > n_off


def test_bad_inputs_raise_before_tracing():
    sc = _scene([SUN])
    pos, fac = _merge(SPHERE_ON_FLOOR)
    p = jnp.zeros((4, 4, 3))
    with pytest.raises(ValueError, match="positions"):
        S.shadow_visibility(sc, jnp.zeros((5, 2)), jnp.asarray(fac), p, p)
    with pytest.raises(ValueError, match="faces"):
        S.shadow_visibility(sc, jnp.asarray(pos), jnp.zeros((3, 3)), p, p)
    with pytest.raises(ValueError, match="normals"):
        S.shadow_visibility(sc, jnp.asarray(pos), jnp.asarray(fac), p, jnp.zeros((4, 3)))
    with pytest.raises(ValueError, match="receiver"):
        S.visibility_at(None, jnp.zeros(3), jnp.zeros(3), bias=0.0, receiver="nope")


def test_supersampling_runs_the_depth_pass_once_per_image():
    """With spp > 1 the shadow maps are built once, outside the per-sample loop: the scans of
    the program (lax.map over samples, and over points in the lookup) hold exactly as many
    rasterizer while loops as those of the same scene without shadows (the camera's own), for a
    directional light, whose map is fitted to the visible points (so XLA cannot hoist it)."""
    from jax.extend import core as jcore

    from jaxgfx.leaveout import iter_equations
    from jaxgfx.raster import render_raster

    def whiles_inside_scans(jaxpr):
        n = 0
        for eqn in iter_equations(jaxpr):
            if eqn.primitive.name == "scan":
                n += sum(e.primitive.name == "while" for sub in jcore.jaxprs_in_params(eqn.params)
                         for e in iter_equations(sub))
        return n

    def program(cast):
        sun = dict(SUN, cast_shadows=cast)
        sc = _scene([sun], {"spp": 4, "shadow_map_size": 32, "tessellation": 1})
        return eqx.filter_make_jaxpr(render_raster)(sc)[0]

    with_shadows, without = program(True), program(False)
    assert whiles_inside_scans(without) > 0  # the camera's rasterizer, once per sample
    assert whiles_inside_scans(with_shadows) == whiles_inside_scans(without)
    # ... and the depth pass is there, outside: more while loops in the whole program.
    count = lambda j: sum(e.primitive.name == "while" for e in iter_equations(j))  # noqa: E731
    assert count(with_shadows) > count(without)

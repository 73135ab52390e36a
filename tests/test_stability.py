"""Stiff and extreme cases: values and gradients stay finite and accurate (issue 9).

Every case compares with an independent reference (float64 numpy, an analytic answer, another
method or the unscaled scene, float64 finite differences or one-sided differences) under a
tolerance derived in a comment. Each case also records its measured error with :func:`_record`; when the
environment variable ``JAXGFX_STABILITY_JSON`` names a file, the records are written there at
the end of the module (``jaxgfx report`` runs this file that way to build its stability table).

Images are 16x16 (8x8 for the path tracer) and scenes share their static structure where they
can, so that one compiled program serves several cases.
"""

from __future__ import annotations

import functools
import json
import os

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgfx.render import render
from jaxgfx.scene import load_scene

EPS32 = float(np.finfo(np.float32).eps)  # 1.19e-7
N = 16  # image side shared by the cases

# ----------------------------------------------------------------------------------------------
# Recording measured errors (for the report's table)

_RECORDS: list[dict] = []


def _record(case: str, error: float, tol: float, *, note: str = "") -> None:
    """Remember ``(case, error, tolerance)`` and assert ``error <= tol`` (finite)."""
    error = float(error)
    test = os.environ.get("PYTEST_CURRENT_TEST", "").split(" ")[0]
    _RECORDS.append({"case": case, "error": error, "tol": float(tol), "note": note, "test": test,
                     "passed": bool(np.isfinite(error) and error <= tol)})
    assert np.isfinite(error), f"{case}: error is not finite ({error})"
    assert error <= tol, f"{case}: error {error:.3g} > tolerance {tol:.3g} {note}"


@pytest.fixture(scope="module", autouse=True)
def _write_records():
    yield
    path = os.environ.get("JAXGFX_STABILITY_JSON")
    if path and os.environ.get("PYTEST_XDIST_WORKER"):  # pytest -n: one file per worker
        path = f"{path}.{os.environ['PYTEST_XDIST_WORKER']}"
    if path:
        with open(path, "w") as fh:
            json.dump(_RECORDS, fh, indent=1)


def _finite_tree(tree) -> bool:
    return all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(eqx.filter(tree, eqx.is_inexact_array)))


# ----------------------------------------------------------------------------------------------
# An independent float64 reference of the course Phong model (SCENES.md, exam answers 1)


def _np_phong(p, n, v, light, cd, cs, f):
    """``Cd max(0, n.wi) + Cs max(0, v.wr)^f [n.wi > 0]`` for one white point light, float64."""
    p, n, v, light = (np.asarray(x, np.float64) for x in (p, n, v, light))
    wi = (light - p) / np.linalg.norm(light - p)
    ndl = n @ wi
    wr = 2 * ndl * n - wi
    spec = max(0.0, v @ wr) ** f if ndl > 0 else 0.0
    return cd * max(0.0, ndl) + cs * spec


def _jax_phong(light, shininess, *, p, n, v, cd=0.5, cs=0.5):
    from jaxgfx.scene._types import Material, PointLight
    from jaxgfx.shading import phong

    dt = light.dtype
    z = jnp.zeros(3, dt)
    mat = Material(emission=z, ambient=z, diffuse=jnp.full(3, cd, dt), specular=jnp.full(3, cs, dt),
                   shininess=shininess, mirror=z, transmission=z, ior=jnp.asarray(1.5, dt),
                   terms=frozenset({"diffuse", "specular"}))
    lt = PointLight(position=light, color=jnp.ones(3, dt))
    return phong(mat, jnp.asarray(p, dt), jnp.asarray(n, dt), jnp.asarray(v, dt), [lt])[0]


def _fd(fun, x, h):
    """Central differences of a float64 numpy function at ``x`` (vector), step ``h``."""
    x = np.asarray(x, np.float64)
    g = np.zeros_like(x)
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = h
        g[i] = (fun(x + e) - fun(x - e)) / (2 * h)
    return g


# ----------------------------------------------------------------------------------------------
# Shininess 0 and 1e4


@pytest.mark.parametrize("f", [0.0, 1e4])
def test_shininess_extremes(f):
    # A point on the unit sphere seen from the seed camera, the light placed so that v.wr is
    # just below 1: cos(alpha) = 1 - 5e-5, where 1e4 gives (1 - 5e-5)^1e4 = e^-0.5 = 0.61, a
    # highlight neither 0 nor 1, so the value and its gradient are both informative.
    p, n, v = np.array([1.0, 0, 0]), np.array([1.0, 0, 0]), np.array([1.0, 0, 0])
    alpha = np.arccos(1 - 5e-5)
    light = p + 2.0 * np.array([np.cos(alpha), 0, np.sin(alpha)])  # wi, hence wr, at alpha from n = v
    ref = _np_phong(p, n, v, light, 0.5, 0.5, f)
    fun = jax.jit(jax.value_and_grad(lambda x, s: _jax_phong(x, s, p=p, n=n, v=v), argnums=(0, 1)))
    val, (g_light, g_f) = fun(jnp.asarray(light, jnp.float32), jnp.float32(f))
    # Value: (v.wr)^f has condition number f |ln(v.wr)|... more simply, d ln(x^f) = f dx/x, and
    # v.wr carries about 4 float32 roundings (normalise, dot, reflect, dot): |dx| <= 4 eps.
    # So |err| <= Cs x^f f 4 eps + 4 eps (diffuse part); f = 0: 8 eps.
    tol = 0.5 * np.exp(-0.5 if f else 0.0) * max(f, 1.0) * 4 * EPS32 + 8 * EPS32
    _record(f"shading: shininess {f:g}, value vs float64 numpy", abs(float(val) - ref), tol)
    # Gradient in the light position against float64 central differences. The spec term's
    # gradient is f x^(f-1) dx/dlight; float32 evaluates it with relative error ~ f * (4 eps)
    # (the same conditioning as the value). Both terms' gradients are also projections
    # (I - wi wi^T) c / |l| of O(1) vectors c nearly parallel to wi (alpha = 0.01 rad): a
    # difference of terms of size P = (Cd + Cs f x^(f-1)) / |l| that cancel to ~ P sin(alpha),
    # so its float32 rounding (~10 eps) is relative to P, not to the (100x smaller) result.
    fd = _fd(lambda x: _np_phong(p, n, v, x, 0.5, 0.5, f), light, 1e-6)
    scale = np.max(np.abs(fd)) + 1e-3
    err = np.max(np.abs(np.asarray(g_light, np.float64) - fd)) / scale
    x_dot = np.cos(alpha)
    big = (0.5 + (0.5 * f * x_dot ** (f - 1) if f else 0.0)) / np.linalg.norm(light - p)
    tol_g = (max(f, 1.0) * 4 * EPS32 * np.max(np.abs(fd)) + 10 * EPS32 * big) / scale
    _record(f"shading: shininess {f:g}, d/d light vs float64 central differences", err,
            tol_g + 1e-6)  # + FD truncation/rounding (h^2, 1e-16/h)
    # d/df = Cs x^f ln x (0 where the term is off); for f = 0: Cs ln x.
    x = np.cos(alpha)
    dref = 0.5 * x**f * np.log(x)
    # ln x for x = 1 - 5e-5 carries a relative error of eps / 5e-5 in float32 (x itself is
    # only known to eps); so |err| <= |dref| * 4 eps / 5e-5 (times f for the x^f factor).
    tol_f = abs(dref) * (4 * EPS32 / 5e-5) * max(1.0, f * 5e-5) + 1e-9
    _record(f"shading: shininess {f:g}, d/df vs analytic Cs x^f ln x", abs(float(g_f) - dref), tol_f)


# ----------------------------------------------------------------------------------------------
# Light in the tangent plane


def test_light_in_tangent_plane_shading():
    # n = +z, light exactly in the plane z = 0 (n.wi = 0): diffuse and specular are 0. The
    # viewer is on the far side (v.wi > 0), so v.wr = -v.wi < 0 and the specular term stays off
    # on both sides of the plane: the colour is max(0, Cd n.wi), a kink, not a jump. Its
    # gradient must be finite and a subgradient: between the one-sided derivatives.
    p, n = np.zeros(3), np.array([0.0, 0, 1])
    v = np.array([1.0, 0, 1]) / np.sqrt(2)
    light = np.array([2.0, 0, 0])
    fun = jax.jit(jax.value_and_grad(lambda x: _jax_phong(x, jnp.float32(20.0), p=p, n=n, v=v)))
    val, g = fun(jnp.asarray(light, jnp.float32))
    _record("shading: light in the tangent plane, value (exactly 0)", abs(float(val)), 0.0)
    f64 = lambda x: _np_phong(p, n, v, x, 0.5, 0.5, 20.0)  # noqa: E731
    h = 1e-6
    up = (f64(light + [0, 0, h]) - f64(light)) / h  # one-sided derivatives along z
    down = (f64(light) - f64(light - [0, 0, h])) / h
    gz = float(g[2])
    lo, hi = min(up, down), max(up, down)
    # Outside [lo, hi] by more than float32 rounding of Cd / |l - p| (a few eps) fails.
    err = max(0.0, lo - gz, gz - hi)
    _record("shading: light in the tangent plane, d/dz is a subgradient", err, 8 * EPS32)
    assert np.all(np.isfinite(np.asarray(g)))


# ----------------------------------------------------------------------------------------------
# The shared sphere-on-floor scene (default.toml's layout), at any scale


def _floor_scene(s=1.0, *, method="raytrace", dtype=jnp.float32, light=(2.5, 4.0, 3.0), radius=1.0,
                 shadows=True):
    """default.toml's sphere on a floor with every length multiplied by ``s`` (falloff "none",
    so the course Phong image is scale-invariant). Same static structure for every ``s``."""
    d = {
        "render": {"method": method, "width": N, "height": N, "background": [0.05, 0.06, 0.08],
                   "shadow_bias": 0.005 * s, "shadow_map_size": 64, "pcf": 1},
        "camera": {"position": [0, 1.2 * s, 4.5 * s], "target": [0, 0.1 * s, 0], "up": [0, 1, 0],
                   "fov_y": 40.0, "near": 0.1 * s, "far": 100.0 * s},
        "lights": [{"type": "point", "position": [c * s for c in light], "color": [0.9, 0.9, 0.85],
                    "cast_shadows": shadows},
                   {"type": "ambient", "color": [0.15, 0.15, 0.18]}],
        "materials": {"plastic": {"ambient": [0.8, 0.2, 0.15], "diffuse": [0.8, 0.2, 0.15],
                                  "specular": [0.6, 0.6, 0.6], "shininess": 40.0},
                      "floor": {"ambient": [0.6, 0.6, 0.6], "diffuse": [0.6, 0.6, 0.6]}},
        "objects": [{"type": "sphere", "center": [0, 0, 0], "radius": radius * s, "material": "plastic",
                     "tessellation": 2},
                    {"type": "plane", "point": [0, -1 * s, 0], "normal": [0, 1, 0], "size": 6.0 * s,
                     "material": "floor"}],
    }
    return load_scene(d, dtype=dtype)


def _scene_grad(scene):
    """d(sum of the image)/d(every float leaf), reverse mode through ``jaxgfx.render`` (which
    is jitted: the linearised program is compiled once per scene structure and reused)."""
    return eqx.filter_grad(lambda sc: render(sc).sum())(scene)


def _light_grad(scene):
    return np.asarray(_scene_grad(scene).lights[0].position, np.float64)


# Ray tracer at 1e4 and 1e-4: camera ray directions are built in camera space and rotated (never
# (position + offset) - position, which at 1e4 loses the offset's low bits: ulp(4.5e4) = 4e-3),
# and secondary-ray offsets and shadow-ray t_min are relative to the coordinates' magnitude with
# no absolute floor (an absolute 1e-4 is the size of the whole scene scaled by 1e-4).


# Float32 error budget of one pixel of this scene, derived: the colour is Ca Ia + I (Cd n.wi +
# Cs (v.wr)^f); n, wi, v and wr each carry about 16 float32 roundings (hit point, normalisations,
# reflection), and (v.wr)^f multiplies a relative error by f = 40: |dC| <= Cs f 16 eps + 16 eps,
# 0.6 * 40 * 16 + 16 = 400 eps (5e-5), for the images of the scene at any scale alike.
_PIXEL_BUDGET = 400 * EPS32


@pytest.mark.parametrize("method,s", [
    ("raytrace", 1e4), ("raytrace", 1e-4),
    ("raster", 1e4), ("raster", 1e-4),
])
def test_scaled_scene_matches_unscaled(method, s):
    img1 = np.asarray(render(_floor_scene(1.0, method=method)), np.float64)
    img = np.asarray(render(_floor_scene(s, method=method)), np.float64)
    assert np.all(np.isfinite(img))
    # Scaling every length by s leaves every direction, hence the image, unchanged (falloff
    # "none", shadow bias scaled with the scene). Floating point keeps relative precision at any
    # scale, so both images are within the pixel budget of the exact one: 2 budgets apart.
    _record(f"{method}: scene scaled by {s:g} vs unscaled (max pixel difference)",
            np.max(np.abs(img - img1)), 2 * _PIXEL_BUDGET)
    # Gradient: d image / d light scales as 1/s, so s * grad(s) = grad(1). Each pixel's gradient
    # carries the same relative budget; the N^2 pixel errors of the summed gradient add like a
    # random walk, sqrt(N^2) = N of them: 2 budgets x N x max|grad(1)|.
    g1 = _light_grad(_floor_scene(1.0, method=method))
    gs = _light_grad(_floor_scene(s, method=method)) * s
    _record(f"{method}: scene scaled by {s:g}, s * d/d light vs unscaled",
            np.max(np.abs(gs - g1)), 2 * _PIXEL_BUDGET * N * np.max(np.abs(g1)))


# ----------------------------------------------------------------------------------------------
# A light inside an object (shares the floor scene's compiled program)


@pytest.mark.parametrize("method", ["raytrace", "raster"])
def test_light_inside_sphere(method):
    # The light at the sphere's centre: every surface point outside sees it through the sphere,
    # so with shadows the whole image is the ambient term Ca * Ia (or the background) -- the
    # sphere's outside faces away from the light too (n.wi < 0 for the outward, viewer-facing
    # normal). Reference: the same scene with the point light's colour set to 0 (analytic:
    # Phong with I = 0 is exactly the ambient term).
    scene = _floor_scene(1.0, method=method, light=(0.0, 0.0, 0.0))
    img = np.asarray(render(scene), np.float64)
    ref = np.asarray(render(scene.with_value("lights[0].color", jnp.zeros(3))), np.float64)
    # Exact in exact arithmetic (the light's whole term is multiplied by a visibility of 0 or a
    # clamped n.wi of 0); float32 rounding of Ca * Ia: a few eps.
    _record(f"{method}: point light inside a sphere (all ambient)", np.max(np.abs(img - ref)), 8 * EPS32)
    g = _light_grad(scene)
    assert np.all(np.isfinite(g))


# ----------------------------------------------------------------------------------------------
# Zero-area and sliver triangles; vertices on pixel centres (G-buffer level, clip w = 1 so that
# clip x, y are NDC)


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
    from jaxgfx.raster import rasterize

    return jax.jit(lambda clip, faces: rasterize(clip, faces, height=N, width=N))


@functools.cache
def _bary_grad():
    return jax.jit(jax.grad(lambda c, f: jnp.sum(_rasterize_jit()(c, f).bary ** 2)))


@functools.cache
def _silhouette_jit():
    from jaxgfx.soft import soft_silhouette

    fn = jax.jit(lambda c, f, s: soft_silhouette(c, f, height=N, width=N, sigma=s))
    return fn, jax.jit(jax.grad(lambda c, f, s: jnp.sum(fn(c, f, s))))


def test_sliver_and_zero_area_triangles_raster():
    clip, faces = _sliver_mesh()
    ref = _np_coverage(clip, faces)
    assert (ref == 0).sum() == 14 and (ref == 4).sum() == 6 and not np.isin([1, 2, 3], ref).any()
    frags = _rasterize_jit()(jnp.asarray(clip, jnp.float32), jnp.asarray(faces))
    ids = np.asarray(frags.tri_id)
    _record("raster: sliver and zero-area triangles, pixels covered differently from float64",
            int((ids != ref).sum()), 0)
    assert np.all(np.isfinite(np.asarray(frags.bary)[ids >= 0]))
    # Gradients of the barycentrics (what shading interpolates) in the corners: finite.
    g = _bary_grad()(jnp.asarray(clip, jnp.float32), jnp.asarray(faces))
    assert np.all(np.isfinite(np.asarray(g)))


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


@pytest.mark.parametrize("sigma", [1e-4, 1e-9])
def test_sliver_and_zero_area_triangles_soft(sigma):
    clip, faces = _sliver_mesh()
    ref = _np_soft_silhouette(clip, faces, sigma)
    fn, grad = _silhouette_jit()
    sil = np.asarray(fn(jnp.asarray(clip, jnp.float32), jnp.asarray(faces), jnp.float32(sigma)), np.float64)
    # D = sigmoid(d^2/sigma); float32 knows d to about 4 eps (coordinates of size <= 1), so
    # |dD| <= 1/4 * 2 d (4 eps) / sigma, largest where D still moves, d ~ 3 sqrt(sigma):
    # 1/4 * 2 * 3 sqrt(sigma) * 4 eps / sigma = 6 eps / sqrt(sigma) (2e-4 at 1e-9, 7e-5 at 1e-4).
    _record(f"soft: sliver and zero-area triangles, silhouette (sigma {sigma:g}) vs float64",
            np.max(np.abs(sil - ref)), 6 * EPS32 / np.sqrt(sigma) + 4 * EPS32)
    g = grad(jnp.asarray(clip, jnp.float32), jnp.asarray(faces), jnp.float32(sigma))
    assert np.all(np.isfinite(np.asarray(g)))


def test_sliver_and_zero_area_triangles_raytrace():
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
    assert np.all(np.isfinite(img))
    ref = _np_coverage(clip, faces) >= 0
    _record("raytrace: sliver and zero-area triangles, pixels hit differently from float64",
            int(((img[..., 0] > 0.5) != ref).sum()), 0)
    assert np.all(np.isfinite(np.asarray(_scene_grad(scene).objects[0].vertices)))


def test_vertices_on_pixel_centres_top_left_rule():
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
    _record("raster: vertices on pixel centres, pixels off the top-left rule", int(((ids >= 0) != want).sum()), 0)
    # Exactly once: rasterize each triangle alone and count how often every centre is taken.
    count = np.zeros((N, N), int)
    fn = _rasterize_jit()
    for k in range(8):
        alone = np.where(np.arange(_F)[:, None] == k, faces, _V - 1).astype(np.int32)
        count += np.asarray(fn(jnp.asarray(clip, jnp.float32), jnp.asarray(alone)).tri_id) >= 0
    _record("raster: vertices on pixel centres, centres covered twice or missed", int(np.abs(count - want).sum()), 0)




# ----------------------------------------------------------------------------------------------
# Two one-triangle meshes, one structure: the near-plane, near/far 1e10 and soft-limit cases
# (raster, soft and raytrace each compile it once for values and once for gradients)


def _two_triangles(method, tri_a, tri_b, *, near, far, light=(0.0, 2.0, -3.0), light_color=1.0,
                   dtype=jnp.float32, faces_a=((0, 1, 2), (0, 1, 2)), faces_b=((0, 1, 2), (0, 1, 2)),
                   **render_extra):
    """Camera at the origin looking down -z; triangle ``tri_a`` (material a, blue) and
    ``tri_b`` (material b, red), a point light and an ambient light Ia = 1. Each mesh has two
    faces (by default the same face twice: coincident, same winding, same normal, the lower
    index winning the tie), so that the cancelling sheet below has the same structure."""
    return load_scene({
        "render": {"method": method, "width": N, "height": N, **render_extra},
        "camera": {"position": [0, 0, 0], "target": [0, 0, -1], "up": [0, 1, 0], "fov_y": 60.0,
                   "near": near, "far": far},
        "lights": [{"type": "point", "position": list(light), "color": [light_color] * 3},
                   {"type": "ambient", "color": [1.0, 1.0, 1.0]}],
        "materials": {"a": {"ambient": [0, 0, 0.1], "diffuse": [0.2, 0.3, 0.7]},
                      "b": {"ambient": [0.1, 0, 0], "diffuse": [0.7, 0.3, 0.2]}},
        "objects": [{"type": "mesh", "vertices": tri_a, "faces": [list(f) for f in faces_a], "material": "a"},
                    {"type": "mesh", "vertices": tri_b, "faces": [list(f) for f in faces_b], "material": "b"}],
    }, dtype=dtype)


def _near_plane_scene(method, dtype=jnp.float32, **extra):
    """A floor triangle with two corners behind the camera (clip w < 0) and one 20 units ahead,
    and a triangle with one corner exactly on the near plane (z = -near = -0.1). Every
    pixel-centre ray meets the mesh at depth >= 0.1, so near clipping removes nothing visible:
    the ray tracer (which does not clip) is the reference. No edge passes through a centre."""
    floor = [[-5, -0.5, 2], [0, -0.5, -20], [5, -0.5, 2]]
    near_tri = [[0.013, 0.007, -0.1], [0.29, 0.3, -1], [-0.31, 0.27, -1]]
    return _two_triangles(method, floor, near_tri, near=0.1, far=100.0, dtype=dtype, **extra)


def test_vertices_on_and_behind_the_near_plane_raster():
    img = np.asarray(render(_near_plane_scene("raster")), np.float64)
    ref = np.asarray(render(_near_plane_scene("raytrace")), np.float64)
    assert np.all(np.isfinite(img))
    covered = ref.max(-1) > 0
    assert covered.sum() > N * N // 3  # the floor and the near triangle fill much of the view
    _record("raster: vertices on/behind the near plane vs ray tracer (coverage)",
            int(((img.max(-1) > 0) != covered).sum()), 0)
    # Same Phong colour where covered: the raster's perspective-correct position (clipped
    # corners, barycentrics from 2x2 cross products) carries a relative error of about 16 eps of
    # the largest |clip w| (20), so |dp| <= 20 * 16 eps; the diffuse term changes by at most
    # |Cd I| |dp| / (distance to the light >= 1): 0.7 * 320 eps; the float32 ray tracer's hit
    # point (ray-plane intersection, t up to 20) about 20 * 8 eps more: 0.7 * 480 eps in all.
    _record("raster: vertices on/behind the near plane vs ray tracer (colour)",
            np.max(np.abs(img - ref)[covered]), 0.7 * 480 * EPS32)
    g = _scene_grad(_near_plane_scene("raster"))
    assert np.all(np.isfinite(np.asarray(g.objects[1].vertices)))  # the corner on the near plane
    assert _finite_tree(g)


def test_soft_tiny_sigma_gamma_matches_raster():
    soft = _near_plane_scene("soft", sigma=1e-9, gamma=1e-9)
    hard = _near_plane_scene("raster")
    a, b = np.asarray(render(soft), np.float64), np.asarray(render(hard), np.float64)
    assert np.all(np.isfinite(a))
    # With sigma = 1e-9 a centre farther than sqrt(17 sigma) = 1.3e-4 NDC from every edge has
    # D = sigmoid(>= 17) = 1 - 4e-8 (or 0), and gamma = 1e-9 makes the depth softmax a hard
    # minimum for normalised depth gaps above 17 gamma; so soft = hard up to the float32
    # rounding of the Phong sum (8 eps of values <= 1) except at centres within 1.3e-4 NDC of a
    # silhouette. None of the 256 centres is (the nearest is 1e-3 NDC away): we require none.
    bad = np.abs(a - b).max(-1) > 8 * EPS32
    _record("soft: sigma = gamma = 1e-9, pixels differing from raster", int(bad.sum()), 0)


# At sigma = gamma = 1e-9 the blend is computed relative to the winning triangle, so the 1/gamma
# factors of the softmax cancel analytically and its gradients match the hard rasterizer's.


def test_soft_tiny_sigma_gamma_gradient_matches_raster():
    soft = _near_plane_scene("soft", sigma=1e-9, gamma=1e-9)
    hard = _near_plane_scene("raster")
    ga, gb = _scene_grad(soft), _scene_grad(hard)
    assert _finite_tree(ga)
    # Same pixels, same Phong gradients (vertex positions through the interpolated position and
    # the light): agreement to the float32 rounding of a sum of 256 pixel gradients, about
    # sqrt(256) * 8 eps relative to the largest entry.
    for name, x, y in (("light", ga.lights[0].position, gb.lights[0].position),
                       ("vertices", ga.objects[0].vertices, gb.objects[0].vertices)):
        x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
        _record(f"soft: sigma = gamma = 1e-9, d/d {name} vs raster (relative)",
                np.max(np.abs(x - y)) / np.max(np.abs(y)), 16 * 8 * EPS32)


def _two_planes(method, **extra):
    """Two large triangles facing the camera at depths 100.5 (a, blue, first: it wins depth
    ties) and 100 (b, red), 0.5 % apart, with near = 1e-4 and far = 1e6. The point light is
    black, so the image is the ambient term: red (0.1, 0, 0) where b is seen, analytically."""
    def tri(z):
        return [[-3 * z, -2 * z, -z], [3 * z, -2 * z, -z], [0, 3 * z, -z]]

    return _two_triangles(method, tri(100.5), tri(100.0), near=1e-4, far=1e6, light_color=0.0, **extra)


# In float32 NDC z = 1 - 2 near/depth rounds depths 100 and 100.5 to the same value (they differ
# by 1e-8 < ulp(1) / 2 = 6e-8), so a z-buffer of NDC z keeps the first (farther) triangle.
# The raster z-buffer compares the sample's clip-space z (interpolated perspective-correctly,
# relative to corner 0): its float32 values for depths 100 and 100.5 differ by 0.5 (not 1e-8).


@pytest.mark.parametrize("method,extra", [
    ("raytrace", {}), ("raster", {}),
    ("soft", {"sigma": 1e-9, "gamma": 1e-9}),
])
def test_near_far_ratio_1e10_nearer_surface_wins(method, extra):
    scene = _two_planes(method, **extra)
    img = np.asarray(render(scene), np.float64)
    # Analytic: every pixel sees b: (0.1, 0, 0) up to float32 rounding of 0.1 (and the soft
    # blend's background weight 1e-10).
    err = np.max(np.abs(img - np.array([0.1, 0, 0])))
    _record(f"{method}: near/far = 1e-10, nearer of two surfaces 0.5 % apart", err, 4 * EPS32)


@pytest.mark.parametrize("method,extra", [
    ("raytrace", {}), ("raster", {}),
    ("soft", {"sigma": 1e-9, "gamma": 1e-9}),
])
def test_near_far_ratio_1e10_gradient(method, extra):
    scene = _two_planes(method, **extra)
    # d(sum of the image)/d(b's ambient) = pixels x Ia = N^2 per channel, exactly.
    g = np.asarray(_scene_grad(scene).materials["b"].ambient, np.float64)
    _record(f"{method}: near/far = 1e-10, d/d(ambient of the nearer) vs analytic N^2 (relative)",
            np.max(np.abs(g - N * N)) / (N * N), 8 * EPS32)


# ----------------------------------------------------------------------------------------------
# Albedo 0.999 and no depth limit (path tracer): L = Le / (1 - rho)


def _furnace_room(max_depth, spp, *, rho=0.999, n=8):
    """The camera inside a closed sphere of albedo rho emitting Le = 1 - rho, black outside.
    With cosine sampling every path vertex adds Le and carries rho on (f cos / pdf = rho
    exactly), so a path of k vertices is worth Le (1 - rho^k) / (1 - rho); with no limit L = 1."""
    return load_scene({
        "render": {"method": "pathtrace", "width": n, "height": n, "spp": spp, "max_depth": max_depth,
                   "estimator": "cosine"},
        "camera": {"position": [0, 0, 0], "target": [0, 0, -1], "up": [0, 1, 0], "fov_y": 60.0},
        "materials": {"wall": {"diffuse": [rho] * 3, "emission": [1 - rho] * 3}},
        "objects": [{"type": "sphere", "center": [0, 0, 0], "radius": 1.0, "material": "wall"}],
    })


# The closed sphere used to leak paths: the normal (p - c) / r had length |p - c| / r, not 1, and
# the next direction inherited it; the unit-direction intersection then drifted off the sphere
# over hundreds of bounces (192 of 4096 paths lost at depth 400). It is now (p - c) / |p - c|.


def test_albedo_0999_bounded_depth_exact_value_and_gradient():
    # Every path of max_depth = K segments is worth exactly Le (1 - rho^K) / (1 - rho) whatever
    # its directions: no noise at all. K = 400.
    k, rho = 400, 0.999
    scene = _furnace_room(k, 4, n=4)
    img = np.asarray(render(scene), np.float64)
    want = 1 - rho**k  # Le = 1 - rho
    # A sum of K float32 terms of relative rounding eps each, and the product rho^K: 2 K eps.
    _record("pathtrace: albedo 0.999, max_depth 400, value vs analytic", np.max(np.abs(img - want)),
            2 * k * EPS32 * want)
    # d/d rho of Le sum_{j<K} rho^j, Le fixed: Le (1 - K rho^(K-1) + (K-1) rho^K) / (1 - rho)^2,
    # for the sum over all pixels and channels of the image: times 4 x 4 pixels, per channel.
    g = np.asarray(_scene_grad(scene).materials["wall"].diffuse, np.float64)
    dwant = 16 * (1 - rho) * (1 - k * rho ** (k - 1) + (k - 1) * rho**k) / (1 - rho) ** 2
    _record("pathtrace: albedo 0.999, max_depth 400, d/d albedo vs analytic (relative)",
            float(np.max(np.abs(g - dwant)) / dwant), 4 * k * EPS32)


def test_albedo_0999_unbounded_depth_statistical():
    # Russian roulette keeps the estimator unbiased; the mean over pixels and samples must be
    # within 4 standard errors (estimated from the pixels' spread) of L = 1.
    scene = _furnace_room(-1, 16)
    img = np.asarray(render(scene), np.float64)[..., 0]
    assert np.all(np.isfinite(img))
    se = img.std(ddof=1) / np.sqrt(img.size)
    _record("pathtrace: albedo 0.999, unbounded depth, |mean - 1| in standard errors",
            abs(img.mean() - 1.0) / se, 4.0, note=f"(mean {img.mean():.4f}, se {se:.3g})")
    # Emission enters linearly: dL/dLe = L / Le for the same random numbers (forward mode: the
    # while loop is not reverse-differentiable). Float32 sums of ~1000 terms: 1e3 eps relative.
    le = scene.get("materials.wall.emission")
    _, tangent = jax.jvp(lambda e: render(scene.with_value("materials.wall.emission", e)),
                         (le,), (jnp.ones(3, le.dtype),))
    t = np.asarray(tangent, np.float64)[..., 0]
    _record("pathtrace: albedo 0.999, unbounded depth, dL/dLe vs L/Le (relative)",
            np.max(np.abs(t - img / 0.001)) / np.max(img / 0.001), 1e3 * EPS32)


# ----------------------------------------------------------------------------------------------
# Zero-length normals (degenerate triangles' normals are covered by the sliver cases above)


def test_sphere_normal_at_its_centre():
    # A sphere of radius 0 at the origin, seen by the seed camera (odd size: the centre pixel's
    # ray passes exactly through the origin): that ray "hits" at p = centre, where the normal
    # (p - c) / |p - c| is 0 / 0. safe_normalize gives n = 0, so the Phong sum is Ce + Ca Ia = 0.
    scene = load_scene("seed-sphere", overrides={"render": {"width": 9, "height": 9}})
    scene = scene.with_value("objects[0].radius", jnp.float32(0.0))
    img = np.asarray(render(scene))
    _record("raytrace: sphere normal at the centre (radius 0), |value|", np.max(np.abs(img)), 0.0)
    assert _finite_tree(_scene_grad(scene))


def test_zero_length_vertex_normals_raster():
    # Two coincident triangles with opposite windings sharing their corners: the area-weighted
    # vertex normals cancel to exactly 0, so the interpolated shading normal is 0 and
    # safe_normalize keeps it 0: n.wi = 0, no diffuse, and the colour is Ca Ia = (0, 0, 0.1)
    # exactly (analytic) wherever the sheet is drawn, the background (0) elsewhere. (Material
    # b's triangle is behind the camera, out of view.)
    sheet = [[-1, -1, -3], [1, -1, -3], [0, 1, -3]]
    hidden = [[0, 0, 1], [1, 0, 1], [0, 1, 1]]
    scene = _two_triangles("raster", sheet, hidden, near=0.1, far=100.0, light=(0, 0, -2),
                           faces_a=((0, 1, 2), (0, 2, 1)))
    img = np.asarray(render(scene), np.float64)
    drawn = img.max(-1) > 0
    assert drawn.sum() > 20
    _record("raster: zero-length vertex normals (cancelling sheet) vs analytic Ca Ia",
            np.max(np.abs(img[drawn] - [0, 0, 0.1])), 2 * EPS32)
    assert _finite_tree(_scene_grad(scene))


# Reverse mode *inside* one jit (jax.jit(jax.grad(...)), what an optimiser loop compiles). It gave
# NaN in the camera and sphere leaves of this scene while the eager evaluation of the same jaxpr
# was finite (XLA's algebraic simplifier, on the backward of safe_normalize's max-abs rescaling;
# finite with --xla_disable_hlo_passes=algsimp). safe_normalize now stops the gradient of its
# scale (x / |x| does not depend on it, so this is exact).
def test_gradient_inside_jit_is_finite_raytrace():
    from jaxgfx.render import render_fn

    scene = _floor_scene(1.0, method="raytrace", shadows=False)
    key = jax.random.key(0)
    g = eqx.filter_jit(eqx.filter_grad(lambda sc: render_fn("raytrace")(sc, key).sum()))(scene)
    bad = [jax.tree_util.keystr(p) for p, x in
           jax.tree_util.tree_flatten_with_path(eqx.filter(g, eqx.is_inexact_array))[0]
           if not np.all(np.isfinite(np.asarray(x)))]
    _record("raytrace: jit(grad(render)) leaves with non-finite gradients", len(bad), 0, note=", ".join(bad))

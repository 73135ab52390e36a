"""Cameras: intrinsics against the pinhole formula written here, pose matrices against look-at,
orthographic projection against its formula, many cameras at once, and the loader's errors.

The convention under test (docs/cameras.md): OpenCV camera axes (x right, y down, z forward);
the centre of pixel (row i, column j) is at (u, v) = (j, i); a perspective camera maps a
camera-space point to ``u = fx x / z + cx``, ``v = fy y / z + cy``, an orthographic one to
``u = fx x + cx``, ``v = fy y + cy``.
"""

import importlib

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

import jaxgfx
from jaxgfx.camera import camera_from_matrix, camera_from_table
from jaxgfx.camera import camera_rays as _camera_rays
from jaxgfx.distribution import render_distribution
from jaxgfx.scene import SceneError, load_scene, scene_to_dict

# Compiling is most of this module's time: its programs are compiled unoptimised
# (tests/conftest.py, unoptimised_programs).
pytestmark = pytest.mark.usefixtures("unoptimised_programs")

W, H = 32, 24  # non-square on purpose
FX, FY, CX, CY = 30.0, 26.0, 13.3, 9.6  # fx != fy, principal point off the image centre
METHODS = ("raster", "soft", "raytrace", "pathtrace")
# Pixels the test points aim at (row, column), jittered by less than 0.1 px below.
TARGETS = np.array([(3, 5), (17, 26), (10, 14), (21, 2)])
RNG = np.random.default_rng(18)
render_module = importlib.import_module("jaxgfx.render")  # the attribute jaxgfx.render is the function
# One compiled program per kind of camera, rather than one per operation run eagerly.
camera_rays = jax.jit(_camera_rays, static_argnums=(1, 2))


def random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def opencv_project(points, w2c, *, orthographic=False):
    """``(u, v)`` of world points through an OpenCV camera ``[R | t]`` (float64 numpy)."""
    cam = points @ w2c[:3, :3].T + w2c[:3, 3]
    if orthographic:
        return FX * cam[:, 0] + CX, FY * cam[:, 1] + CY
    return FX * cam[:, 0] / cam[:, 2] + CX, FY * cam[:, 1] / cam[:, 2] + CY


# The pose: a random rotation and camera centre, as an OpenCV world-to-camera matrix.
ROT = random_rotation(RNG)
CENTRE = RNG.uniform(-2, 2, 3)
W2C = np.eye(4)
W2C[:3, :3], W2C[:3, 3] = ROT, -ROT @ CENTRE
DEPTH = RNG.uniform(3.0, 5.0, len(TARGETS))
JITTER = RNG.uniform(-0.1, 0.1, (len(TARGETS), 2))


def world_points(orthographic):
    """World points whose (u, v) is within 0.1 px of a target pixel centre (built with the
    inverse of the formula; the test projects them forward again, with the formula)."""
    u, v = TARGETS[:, 1] + JITTER[:, 0], TARGETS[:, 0] + JITTER[:, 1]
    if orthographic:
        cam = np.stack([(u - CX) / FX, (v - CY) / FY, DEPTH], -1)
    else:
        cam = np.stack([(u - CX) / FX * DEPTH, (v - CY) / FY * DEPTH, DEPTH], -1)
    return (cam - W2C[:3, 3]) @ W2C[:3, :3]  # camera -> world, R orthonormal


BOX_SAMPLED = ("pathtrace", "distribution")  # one random point of the pixel per sample
SPP = 64  # path tracer samples per pixel: a dot of area p = pi 0.3^2 = 0.28 px is missed by all
# 64 with probability (1 - p)^64 < 1e-9


def dot_scene(method, orthographic):
    """Small green emitters at the points and, for the orthographic camera, a large red emitter
    behind them (the nearer surface must win in every method). Emission only: the colour a
    pixel shows is its surface's, whatever the lights."""
    points = world_points(orthographic)
    # Radius in pixels at the point (times z / fx in world units for perspective). 0.6 px for the
    # methods that sample pixel centres: the pixel aimed at (centre within 0.1 px) is covered,
    # its neighbours (at least 0.9 px away, less 0.1 px for the perspective stretch of a sphere
    # this far off axis) are not. The path tracer integrates the pixel's box (one random point
    # per sample): 0.3 px keeps the dot inside its pixel (0.1 + 0.3 * 1.15 < 0.5).
    radius_px = 0.3 if method in BOX_SAMPLED else 0.6
    radius = radius_px / FX if orthographic else radius_px * DEPTH / FX
    objects = [{"type": "sphere", "center": p.tolist(), "radius": float(r), "material": "green"}
               for p, r in zip(points, np.broadcast_to(radius, len(points)), strict=True)]
    camera = {"world_to_camera": W2C.tolist(), "axes": "opencv", "fx": FX, "fy": FY, "cx": CX, "cy": CY}
    materials = {"green": {"emission": [0, 1, 0], "diffuse": [0, 0, 0]}}
    if orthographic:
        camera["projection"] = "orthographic"
        back = W2C[:3, :3].T @ (np.array([0, 0, 9.0]) - W2C[:3, 3])  # on the axis, behind the dots
        objects.append({"type": "sphere", "center": back.tolist(), "radius": 3.0, "material": "red"})
        materials["red"] = {"emission": [1, 0, 0], "diffuse": [0, 0, 0]}
    # sigma and gamma small: the soft rasterizer's coverage and depth blend are near-hard.
    # Icosphere level 1: every face at least 0.93 r from the centre, so the dots stay covered.
    render = {"method": "pathtrace" if method == "distribution" else method, "width": W, "height": H,
              "spp": SPP if method in BOX_SAMPLED else 1, "max_depth": 1, "sigma": 1e-7, "gamma": 1e-5,
              "tessellation": 1}
    return load_scene({"render": render, "camera": camera, "materials": materials, "objects": objects}), points


# Every method through a perspective camera with intrinsics and through an orthographic one, and
# the distribution tracer (which runs the path tracer's kernel breadth first) through the latter.
DOT_CASES = [(m, False) for m in METHODS] + [(m, True) for m in (*METHODS, "distribution")]


@pytest.mark.parametrize("method, orthographic", DOT_CASES)
def test_dots_land_where_the_formula_says(method, orthographic):
    scene, points = dot_scene(method, orthographic)
    u, v = opencv_project(points, W2C, orthographic=orthographic)
    expected = sorted(zip(np.rint(v).astype(int).tolist(), np.rint(u).astype(int).tolist(), strict=True))
    assert expected == sorted(map(tuple, TARGETS.tolist()))  # the points aim where intended
    if method == "distribution":
        img = np.asarray(render_distribution(scene, branching=1, depth=1)[0])
    else:
        img = np.asarray(jaxgfx.render(scene))
    if method in BOX_SAMPLED:
        # The pixel value is the fraction of its samples that hit the dot: a binomial mean with
        # p = pi (0.3 px)^2 (up to 15 % more for the perspective stretch), std sqrt(p (1-p) / 64).
        lit = sorted(map(tuple, np.argwhere(img[..., 1] > 0).tolist()))
        assert lit == expected
        p = np.pi * 0.3**2
        hits = img[..., 1][tuple(np.array(expected).T)]
        assert np.all(np.abs(hits - p) < 4 * np.sqrt(p * (1 - p) / SPP) + 0.15 * p)
    else:
        # Emission 1 on a black background: a covered pixel is 1, an uncovered one 0 (soft: the
        # sigmoid of a squared distance over sigma = 1e-7 is 0 or 1 to float32 precision).
        lit = sorted(map(tuple, np.argwhere(img[..., 1] > 0.5).tolist()))
        assert lit == expected
    if orthographic:  # elsewhere on the screen the red backdrop shows: depth ordering works
        if method not in BOX_SAMPLED:
            assert np.all(img[..., 0][img[..., 1] > 0.5] < 0.5)
        assert np.mean(img[..., 0] > 0.5) > 0.5


LOOK = {"position": [1.0, 1.5, 3.0], "target": [0.2, 0.1, -0.3], "up": [0.1, 1.0, 0.0]}


def look_at_poses():
    """The look-at camera as the four pose matrices (float64, built here from its axes)."""
    eye, target, up = (np.asarray(LOOK[k], np.float64) for k in ("position", "target", "up"))
    back = (eye - target) / np.linalg.norm(eye - target)
    right = np.cross(up, back)
    right /= np.linalg.norm(right)
    true_up = np.cross(back, right)
    c2w_gl = np.eye(4)
    c2w_gl[:3, :3] = np.stack([right, true_up, back], 1)
    c2w_gl[:3, 3] = eye
    c2w_cv = c2w_gl @ np.diag([1.0, -1.0, -1.0, 1.0])  # OpenCV axes: y and z flipped
    return {("camera_to_world", "opengl"): c2w_gl, ("world_to_camera", "opengl"): np.linalg.inv(c2w_gl),
            ("camera_to_world", "opencv"): c2w_cv, ("world_to_camera", "opencv"): np.linalg.inv(c2w_cv)}


VIEW_SCENE = {
    "render": {"method": "raytrace", "width": 20, "height": 16},
    "camera": {**LOOK, "fov_y": 50.0},
    "lights": [{"type": "point", "position": [2, 3, 2]}],
    "materials": {"m": {"diffuse": [0.7, 0.4, 0.2]}},
    "objects": [{"type": "sphere", "center": [0, 0, 0], "radius": 0.8, "material": "m"}],
}


def test_pose_matrices_give_the_look_at_camera():
    ref = load_scene(VIEW_SCENE)
    o_ref, d_ref = camera_rays(ref.camera, 16, 20)
    img_ref = np.asarray(jaxgfx.render(ref))
    for (kind, axes), m in look_at_poses().items():
        cam = camera_from_matrix(m, kind=kind, axes=axes, fov_y=50.0)
        # float32: the pose's position and axes are rounded once (1 ulp ~ 2e-7 at |x| ~ 3), so
        # the matrix and the unit ray directions agree to a few ulps.
        np.testing.assert_allclose(cam.world_to_camera(), ref.camera.world_to_camera(), atol=2e-6)
        o, d = camera_rays(cam, 16, 20)
        np.testing.assert_allclose(o, o_ref, atol=2e-6)
        np.testing.assert_allclose(d, d_ref, atol=2e-6)
        # The same pose through a scene file, rendered (one compiled program for all four): rays
        # that differ by 1e-6 move a smooth image by about that (no pixel centre lies within
        # 1e-6 px of the silhouette here), so 1e-4 leaves room for shading's rounding only.
        scene = load_scene({**VIEW_SCENE, "camera": {kind: m.tolist(), "axes": axes, "fov_y": 50.0}})
        np.testing.assert_allclose(np.asarray(jaxgfx.render(scene)), img_ref, atol=1e-4)


# raster: the host-side culling of leaveout sees traced cameras under vmap and must step aside.
@pytest.mark.parametrize("method", ["raytrace", "raster"])
def test_render_views_is_one_program_equal_to_separate_renders(monkeypatch, method):
    table = {**VIEW_SCENE, "render": {**VIEW_SCENE["render"], "method": method}}
    scene = load_scene(table)
    positions = ([1.0, 1.5, 3.0], [-2.0, 0.5, 2.5], [0.5, 3.0, 1.0])
    cams = [load_scene({**table, "camera": {**LOOK, "position": p, "fov_y": 50.0}}).camera for p in positions]
    traces = []
    inner = render_module.render_fn
    monkeypatch.setattr(render_module, "render_fn", lambda m: traces.append(m) or inner(m))
    views = np.asarray(jaxgfx.render_views(scene, cams))
    views_again = np.asarray(jaxgfx.render_views(scene, cams[::-1]))
    # Per call, the early method check; then one trace of the vmapped renderer for both calls.
    assert len(traces) == 3
    monkeypatch.setattr(render_module, "render_fn", inner)
    np.testing.assert_array_equal(views_again, views[::-1])
    for cam, view in zip(cams, views, strict=True):
        one = np.asarray(jaxgfx.render(eqx.tree_at(lambda s: s.camera, scene, cam)))
        # vmap batches the same operations: equal up to the float32 rounding of a reordered sum.
        np.testing.assert_allclose(view, one, atol=1e-5)
    assert views.shape == (3, 16, 20, 3) and np.ptp(views[:, 8, 10, 0]) > 0.05  # the views differ


def test_film_of_every_kind_matches_the_formulas():
    # Perspective rays: the ray through pixel (i, j) projects back to (u, v) = (j, i).
    cam = camera_from_matrix(W2C, kind="world_to_camera", axes="opencv", fx=FX, fy=FY, cx=CX, cy=CY)
    o, d = (np.asarray(a, np.float64) for a in camera_rays(cam, H, W))
    cam_d = d @ ROT.T  # directions into OpenCV camera space
    jj, ii = np.meshgrid(np.arange(W), np.arange(H))
    # float32 directions: relative error ~1e-7, times fx / z <= 30 px: 1e-4 px.
    np.testing.assert_allclose(FX * cam_d[..., 0] / cam_d[..., 2] + CX, jj, atol=1e-4)
    np.testing.assert_allclose(FY * cam_d[..., 1] / cam_d[..., 2] + CY, ii, atol=1e-4)
    np.testing.assert_allclose(o, np.broadcast_to(CENTRE, o.shape), atol=1e-6)
    # Orthographic rays are parallel (the view axis) and start where u = fx x + cx puts the pixel.
    ortho = camera_from_matrix(W2C, kind="world_to_camera", axes="opencv", fx=FX, fy=FY, cx=CX, cy=CY,
                               projection="orthographic")
    o, d = (np.asarray(a, np.float64) for a in camera_rays(ortho, H, W))
    np.testing.assert_allclose(d, np.broadcast_to(ROT[2], d.shape), atol=1e-6)
    cam_o = o @ ROT.T + W2C[:3, 3]
    # float32 origins near |x| ~ 3: 1e-6 absolute, times fx = 30: 3e-5 px.
    np.testing.assert_allclose(FX * cam_o[..., 0] + CX, jj, atol=1e-4)
    np.testing.assert_allclose(FY * cam_o[..., 1] + CY, ii, atol=1e-4)
    np.testing.assert_allclose(cam_o[..., 2], 0.0, atol=1e-5)  # on the plane through the camera
    # ortho_height h is fx = fy = H / h pixels per unit with the principal point at the centre;
    # fov_y is fx = fy = H / (2 tan(fov_y / 2)), likewise centred.
    for film, same in (({"projection": "orthographic", "ortho_height": 2.5},
                        {"projection": "orthographic", "fx": H / 2.5, "fy": H / 2.5}),
                       ({"fov_y": 50.0}, {"fx": H / (2 * np.tan(np.radians(25))), "fy": H / (2 * np.tan(np.radians(25)))})):
        a = camera_from_table({**LOOK, **film})
        b = camera_from_table({**LOOK, **same, "cx": W / 2 - 0.5, "cy": H / 2 - 0.5})
        for x, y in zip(camera_rays(a, H, W), camera_rays(b, H, W), strict=True):
            np.testing.assert_allclose(x, y, atol=2e-6)  # float32 rounding of two routes
        np.testing.assert_allclose(a.projection(W / H), b.projection(W / H, width=W, height=H), rtol=1e-5, atol=1e-6)


def test_camera_keys_round_trip_and_are_fit_leaves():
    scene, _ = dot_scene("raytrace", True)
    again = load_scene(scene_to_dict(scene))
    assert again.camera.orthographic
    for k in ("position", "target", "up", "fx", "fy", "cx", "cy", "near", "far"):
        np.testing.assert_allclose(getattr(again.camera, k), getattr(scene.camera, k), rtol=1e-6)
    assert again.camera.fov_y is None and again.camera.ortho_height is None
    paths = jaxgfx.scene.float_paths(scene)
    assert {"camera.fx", "camera.fy", "camera.cx", "camera.cy"} <= set(paths) and "camera.fov_y" not in paths
    assert float(scene.with_value("camera.fx", 40.0).get("camera.fx")) == 40.0


def test_intrinsics_are_differentiable_leaves():
    # Rays through pixel centres are smooth in fx, fy, cx, cy: reverse-mode derivatives against
    # float64 central differences (check_grads' own tolerance for float64).
    with jax.enable_x64(True):
        cam = camera_from_table({**LOOK, "fx": FX, "fy": FY, "cx": CX, "cy": CY}, dtype=jnp.float64)

        def directions(k):
            c = eqx.tree_at(lambda c: (c.fx, c.fy, c.cx, c.cy), cam, tuple(k))
            return camera_rays(c, 6, 8)[1]

        # Jitted: one compiled program for the several evaluations check_grads makes.
        check_grads(jax.jit(directions), (jnp.array([FX, FY, CX, CY]),), order=1, modes=["rev"])


def edit(change, camera=None):
    cam = dict({"position": [0, 0, 3], "target": [0, 0, 0]} if camera is None else camera)
    cam.update(change)
    return {"camera": cam, "objects": [{"type": "sphere", "center": [0, 0, 0], "radius": 1}]}


SHEAR = np.eye(4)
SHEAR[0, 1] = 0.2
MIRROR = np.diag([1.0, 1.0, -1.0, 1.0])
PROJECTIVE = np.eye(4)
PROJECTIVE[3, 2] = -1.0
POSE = {"camera_to_world": np.eye(4).tolist()}


@pytest.mark.parametrize("data, path, words", [
    (edit({"fx": 30, "fy": 30, "cx": 10}), "camera.cy", "all four"),
    (edit({"fx": 30, "fy": 30, "cx": 10, "cy": 8, "fov_y": 40}), "camera.fov_y", "fx, fy, cx, cy"),
    (edit({"fx": -30, "fy": 30, "cx": 10, "cy": 8}), "camera.fx", "> 0"),
    (edit({"camera_to_world": SHEAR.tolist()}, {}), "camera.camera_to_world", "not a rotation"),
    (edit({"world_to_camera": MIRROR.tolist()}, {}), "camera.world_to_camera", "determinant -1"),
    (edit({"camera_to_world": PROJECTIVE.tolist()}, {}), "camera.camera_to_world", "last row"),
    (edit({"camera_to_world": [[1, 0, 0], [0, 1, 0]]}, {}), "camera.camera_to_world", "4x4"),
    (edit({**POSE, "world_to_camera": np.eye(4).tolist()}, {}), "camera.camera_to_world", "not both"),
    (edit(POSE, {"position": [0, 0, 3]}), "camera.position", "gives the pose"),
    (edit({**POSE, "axes": "colmap"}, {}), "camera.axes", "'opencv'"),
    (edit({"axes": "opencv"}), "camera.axes", "pose matrix"),
    (edit({"projection": "fisheye"}), "camera.projection", "'orthographic'"),
    (edit({"projection": "orthographic"}), "camera.ortho_height", "needs its film"),
    (edit({"projection": "orthographic", "fov_y": 30, "ortho_height": 2}), "camera.fov_y", "no field of view"),
    (edit({"ortho_height": 2}), "camera.ortho_height", "perspective"),
    (edit({"projection": "orthographic", "ortho_height": 0}), "camera.ortho_height", "> 0"),
    (edit({}, {"target": [0, 0, 0]}), "camera.position", "missing"),
])
def test_bad_camera_tables_name_the_key(data, path, words):
    with pytest.raises(SceneError) as err:
        load_scene(data)
    assert err.value.path == path and words in str(err.value)


def test_bad_camera_arguments():
    cam = camera_from_table({**LOOK, "fx": 30.0, "fy": 30.0, "cx": 10.0, "cy": 8.0})
    with pytest.raises(ValueError, match="width= and height="):
        cam.projection(1.5)
    with pytest.raises(ValueError, match="film_window"):
        cam.half_extents(1.5)
    with pytest.raises(ValueError, match=r"cameras\[1\]: its film"):
        render_module.stack_cameras([cam, camera_from_table({**LOOK, "fov_y": 40.0})])
    with pytest.raises(ValueError, match="kind"):
        camera_from_matrix(np.eye(4), kind="extrinsics")
    with pytest.raises(ValueError, match=r"cameras: one Camera"):
        jaxgfx.render_views(load_scene(VIEW_SCENE), cam)

"""Depth at its extremes: vertices on and behind the near plane, the soft rasterizer's limit as
sigma and gamma go to 0, a near/far ratio of 10^10, and vertex normals that cancel to 0."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ..render import render
from ..scene import load_scene
from ._common import EPS32, N, finite_tree, scene_grad
from ._suite import case, check, require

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


@case
def vertices_on_and_behind_the_near_plane_raster():
    img = np.asarray(render(_near_plane_scene("raster")), np.float64)
    ref = np.asarray(render(_near_plane_scene("raytrace")), np.float64)
    require(np.all(np.isfinite(img)), "the image is finite")
    covered = ref.max(-1) > 0
    require(covered.sum() > N * N // 3, "the floor and the near triangle fill much of the view")
    check("raster: vertices on/behind the near plane vs ray tracer (coverage)",
          int(((img.max(-1) > 0) != covered).sum()), 0)
    # Same Phong colour where covered: the raster's perspective-correct position (clipped
    # corners, barycentrics from 2x2 cross products) carries a relative error of about 16 eps of
    # the largest |clip w| (20), so |dp| <= 20 * 16 eps; the diffuse term changes by at most
    # |Cd I| |dp| / (distance to the light >= 1): 0.7 * 320 eps; the float32 ray tracer's hit
    # point (ray-plane intersection, t up to 20) about 20 * 8 eps more: 0.7 * 480 eps in all.
    check("raster: vertices on/behind the near plane vs ray tracer (colour)",
          np.max(np.abs(img - ref)[covered]), 0.7 * 480 * EPS32)
    g = scene_grad(_near_plane_scene("raster"))
    require(np.all(np.isfinite(np.asarray(g.objects[1].vertices))),
            "finite gradient at the corner on the near plane")
    require(finite_tree(g), "every gradient leaf is finite")


@case
def soft_tiny_sigma_gamma_matches_raster():
    soft = _near_plane_scene("soft", sigma=1e-9, gamma=1e-9)
    hard = _near_plane_scene("raster")
    a, b = np.asarray(render(soft), np.float64), np.asarray(render(hard), np.float64)
    require(np.all(np.isfinite(a)), "the image is finite")
    # With sigma = 1e-9 a centre farther than sqrt(17 sigma) = 1.3e-4 NDC from every edge has
    # D = sigmoid(>= 17) = 1 - 4e-8 (or 0), and gamma = 1e-9 makes the depth softmax a hard
    # minimum for normalised depth gaps above 17 gamma; so soft = hard up to the float32
    # rounding of the Phong sum (8 eps of values <= 1) except at centres within 1.3e-4 NDC of a
    # silhouette. None of the 256 centres is (the nearest is 1e-3 NDC away): we require none.
    bad = np.abs(a - b).max(-1) > 8 * EPS32
    check("soft: sigma = gamma = 1e-9, pixels differing from raster", int(bad.sum()), 0)


# At sigma = gamma = 1e-9 the blend is computed relative to the winning triangle, so the 1/gamma
# factors of the softmax cancel analytically and its gradients match the hard rasterizer's.


@case
def soft_tiny_sigma_gamma_gradient_matches_raster():
    soft = _near_plane_scene("soft", sigma=1e-9, gamma=1e-9)
    hard = _near_plane_scene("raster")
    ga, gb = scene_grad(soft), scene_grad(hard)
    require(finite_tree(ga), "every gradient leaf is finite")
    # Same pixels, same Phong gradients (vertex positions through the interpolated position and
    # the light): agreement to the float32 rounding of a sum of 256 pixel gradients, about
    # sqrt(256) * 8 eps relative to the largest entry.
    for name, x, y in (("light", ga.lights[0].position, gb.lights[0].position),
                       ("vertices", ga.objects[0].vertices, gb.objects[0].vertices)):
        x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
        check(f"soft: sigma = gamma = 1e-9, d/d {name} vs raster (relative)",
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


_LIMIT = {"soft": {"sigma": 1e-9, "gamma": 1e-9}}  # the soft rasterizer next to its hard limit


@case(params=[("raytrace",), ("raster",), ("soft",)])
def near_far_ratio_1e10_nearer_surface_wins(method):
    scene = _two_planes(method, **_LIMIT.get(method, {}))
    img = np.asarray(render(scene), np.float64)
    # Analytic: every pixel sees b: (0.1, 0, 0) up to float32 rounding of 0.1 (and the soft
    # blend's background weight 1e-10).
    err = np.max(np.abs(img - np.array([0.1, 0, 0])))
    check(f"{method}: near/far = 1e-10, nearer of two surfaces 0.5 % apart", err, 4 * EPS32)


@case(params=[("raytrace",), ("raster",), ("soft",)])
def near_far_ratio_1e10_gradient(method):
    scene = _two_planes(method, **_LIMIT.get(method, {}))
    # d(sum of the image)/d(b's ambient) = pixels x Ia = N^2 per channel, exactly.
    g = np.asarray(scene_grad(scene).materials["b"].ambient, np.float64)
    check(f"{method}: near/far = 1e-10, d/d(ambient of the nearer) vs analytic N^2 (relative)",
          np.max(np.abs(g - N * N)) / (N * N), 8 * EPS32)


# ----------------------------------------------------------------------------------------------
# Zero-length vertex normals

@case
def zero_length_vertex_normals_raster():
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
    require(drawn.sum() > 20, "the cancelling sheet is drawn on more than 20 pixels")
    check("raster: zero-length vertex normals (cancelling sheet) vs analytic Ca Ia",
          np.max(np.abs(img[drawn] - [0, 0, 0.1])), 2 * EPS32)
    require(finite_tree(scene_grad(scene)), "every gradient leaf is finite")

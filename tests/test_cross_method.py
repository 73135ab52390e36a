"""Every object type through every method, and the methods held together where they compute the
same thing.

The matrix: every built-in scene and a scene of meshes (an OBJ cube written with quads and one
``vn`` per face, as a flat-shaded export writes it; a closed icosphere mesh with area-weighted
normals; an open, bumpy grid; a transformed instance; an emissive mesh), each rendered by
``raster``, ``soft``, ``raytrace`` and ``pathtrace``. Images are small (the matrix is about which
code runs, not about resolution) and every case must be finite.

Agreement, judged away from object edges (a pixel whose 3x3 neighbourhood in the rasterizer's
object-id buffer holds one object only; edges are where sampling a tessellated sphere or a pixel
footprint legitimately differs):

- ``raster`` and ``raytrace`` shade by one rule (course Phong, the same shading normals):
  without shadows at least 97% of the interior pixels within 0.03 of each other, with shadow
  maps against shadow rays at least 95%;
- ``pathtrace`` against ``raytrace`` where the physics coincide: diffuse surfaces lit directly
  (``max_depth = 2``) by a small emissive sphere of radius r and radiance Le, against a point
  light of intensity Le r^2 at its centre with inverse-square falloff. A sphere light wholly
  above a surface point's horizon gives it irradiance E = pi Le (r/d)^2 cos(theta) exactly, and
  a Lambertian surface of albedo Cd reflects (Cd/pi) E = Cd (Le r^2) cos(theta)/d^2, the Whitted
  tracer's value. Judged per pixel by a t-test over independent path-traced images.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

import jaxgfx
from jaxgfx.geometry import icosphere, plane_mesh
from jaxgfx.raster import rasterize, vertex_stage, view_projection
from jaxgfx.tessellate import face_objects, scene_triangles

METHODS = ("raster", "soft", "raytrace", "pathtrace")
SIZE = 32


def write_flat_cube_obj(path):
    """A cube of half-size 1 at the origin in quads, one ``vn`` per face (a flat-shaded export)."""
    v = [(-1, -1, -1), (1, -1, -1), (1, 1, -1), (-1, 1, -1), (-1, -1, 1), (1, -1, 1), (1, 1, 1), (-1, 1, 1)]
    quads = [((0, 3, 2, 1), (0, 0, -1)), ((4, 5, 6, 7), (0, 0, 1)), ((0, 1, 5, 4), (0, -1, 0)),
             ((2, 3, 7, 6), (0, 1, 0)), ((1, 2, 6, 5), (1, 0, 0)), ((0, 4, 7, 3), (-1, 0, 0))]
    lines = [f"v {x} {y} {z}" for x, y, z in v] + [f"vn {x} {y} {z}" for _, (x, y, z) in quads]
    lines += ["f " + " ".join(f"{i + 1}//{k + 1}" for i in q) for k, (q, _) in enumerate(quads)]
    path.write_text("\n".join(lines) + "\n")
    return path


def bumpy_grid(n=4, size=1.5, height=0.15):
    """An open mesh: a grid with a smooth bump, so its smooth normals vary across it."""
    v, f = plane_mesh(size, n)  # in the xy plane, normal +z
    v = np.asarray(v, float)
    r2 = (v[:, 0] ** 2 + v[:, 1] ** 2) / size**2
    v[:, 2] = height * np.exp(-3 * r2)
    # lay it down as a floor (y up): (x, y, z) -> (x, z, -y) keeps the normal pointing up
    return np.stack([v[:, 0], v[:, 2], -v[:, 1]], -1), np.asarray(f)


def mesh_scene(obj_path, *, method="raytrace", shadows=False, emissive=True, shading=None):
    ico_v, ico_f = icosphere(2)
    grid_v, grid_f = bumpy_grid()
    cube = {"type": "mesh", "path": str(obj_path), "material": "red", "scale": 0.35,
            "translate": [-0.7, 0.35, 0.1]}
    instance = {"type": "mesh", "path": str(obj_path), "material": "blue", "scale": 0.22,
                "rotate_deg": [0, 35, 20], "translate": [0.75, 0.25, 0.55]}
    if shading is not None:
        cube["shading"] = instance["shading"] = shading
    objects = [
        cube,
        instance,
        {"type": "mesh", "vertices": (0.4 * ico_v + [0.35, 0.45, -0.6]).tolist(),
         "faces": ico_f.tolist(), "material": "grey"},
        {"type": "mesh", "vertices": grid_v.tolist(), "faces": grid_f.tolist(), "material": "grey",
         "translate": [0, -0.02, 0]},
        {"type": "sphere", "center": [-0.2, 0.2, 0.8], "radius": 0.2, "material": "grey"},
    ]
    if emissive:
        objects.append({"type": "mesh", "vertices": [[-0.2, 1.6, -0.2], [0.2, 1.6, -0.2], [0.2, 1.6, 0.2],
                                                    [-0.2, 1.6, 0.2]],
                        "faces": [[0, 1, 2], [0, 2, 3]], "material": "lamp"})
    return {
        "render": {"method": method, "width": SIZE, "height": SIZE, "spp": 4 if method == "pathtrace" else 1,
                   "max_depth": 3, "shadow_map_size": 256, "background": [0.05, 0.05, 0.05]},
        "camera": {"position": [0.4, 1.6, 3.0], "target": [0, 0.2, 0], "up": [0, 1, 0], "fov_y": 45},
        "lights": [{"type": "point", "position": [1.5, 2.5, 2.0], "color": [0.9, 0.9, 0.9],
                    "cast_shadows": shadows},
                   {"type": "ambient", "color": [0.1, 0.1, 0.1]}],
        "materials": {
            "red": {"diffuse": [0.7, 0.2, 0.15], "ambient": [0.7, 0.2, 0.15], "specular": [0.3, 0.3, 0.3],
                    "shininess": 20},
            "blue": {"diffuse": [0.15, 0.25, 0.7], "ambient": [0.15, 0.25, 0.7]},
            "grey": {"diffuse": [0.6, 0.6, 0.6], "ambient": [0.6, 0.6, 0.6]},
            "lamp": {"emission": [6, 6, 6], "diffuse": [0, 0, 0]},
        },
        "objects": objects,
    }


@pytest.fixture(scope="module")
def cube_obj(tmp_path_factory):
    return write_flat_cube_obj(tmp_path_factory.mktemp("meshes") / "cube.obj")


def interior_mask(scene) -> np.ndarray:
    """Pixels whose 3x3 neighbourhood in the raster object-id buffer is one object (or empty)."""
    positions, _, faces, _ = scene_triangles(scene, with_normals=False)
    r = scene.render
    frags = rasterize(vertex_stage(positions, view_projection(scene)), faces, height=r.height, width=r.width)
    tri = np.asarray(frags.tri_id)
    ids = np.where(tri >= 0, face_objects(scene)[np.maximum(tri, 0)], -1)
    pad = np.pad(ids, 1, mode="edge")
    same = np.ones(ids.shape, bool)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            same &= pad[1 + di:1 + di + ids.shape[0], 1 + dj:1 + dj + ids.shape[1]] == ids
    return same


def agreement(a, b, mask, tol=0.03):
    close = np.max(np.abs(np.asarray(a) - np.asarray(b)), -1) <= tol
    return float(close[mask].mean())


# --- The matrix ------------------------------------------------------------------------------


def _builtin(name, method):
    over = {"method": method, "width": SIZE, "height": SIZE,
            "spp": 4 if method == "pathtrace" else 1, "shadow_map_size": 256}
    return jaxgfx.load_scene(name, overrides={"render": over})


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("name", jaxgfx.scenes.names())
def test_builtin_scene_renders_finite_through_every_method(name, method):
    img = np.asarray(jaxgfx.render(_builtin(name, method)))
    assert img.shape == (SIZE, SIZE, 3)
    assert np.all(np.isfinite(img)), f"{name} through {method}: non-finite pixels"
    assert img.max() > 0, f"{name} through {method}: an all-black image"


@pytest.mark.parametrize("method", METHODS)
def test_mesh_scene_renders_finite_through_every_method(cube_obj, method):
    scene = jaxgfx.load_scene(mesh_scene(cube_obj, method=method))
    img = np.asarray(jaxgfx.render(scene))
    assert np.all(np.isfinite(img)), f"mesh scene through {method}: non-finite pixels"
    mask = interior_mask(scene)
    ids = _object_ids(scene)
    for k, o in enumerate(scene.objects):
        seen = mask & (ids == k)
        if seen.sum() == 0:
            continue
        # Every object that is drawn is lit (or glows): no object renders black by a dropped
        # normal, a missing mesh path or an unhandled object type.
        assert img[seen].max() > 0.02, f"object {k} ({type(o).__name__}) is black through {method}"


def _object_ids(scene):
    positions, _, faces, _ = scene_triangles(scene, with_normals=False)
    r = scene.render
    frags = rasterize(vertex_stage(positions, view_projection(scene)), faces, height=r.height, width=r.width)
    tri = np.asarray(frags.tri_id)
    return np.where(tri >= 0, face_objects(scene)[np.maximum(tri, 0)], -1)


# --- raster against raytrace ------------------------------------------------------------------


@functools.cache
def _pair(kind: str, shadows: bool, obj_path: str):
    if kind == "meshes":
        scenes = [jaxgfx.load_scene(mesh_scene(obj_path, method=m, shadows=shadows)) for m in ("raster", "raytrace")]
    else:
        over = lambda m: {"render": {"method": m, "width": SIZE, "height": SIZE, "spp": 1,  # noqa: E731
                                     "shadow_map_size": 512}}
        scenes = [jaxgfx.load_scene(kind, overrides=over(m)) for m in ("raster", "raytrace")]
        if not shadows:
            scenes = [_without_shadows(s) for s in scenes]
    return [np.asarray(jaxgfx.render(s)) for s in scenes], interior_mask(scenes[0])


def _without_shadows(scene):
    import dataclasses

    import equinox as eqx

    lights = tuple(dataclasses.replace(lt, cast_shadows=False) for lt in scene.lights)
    return eqx.tree_at(lambda s: s.lights, scene, lights)


@pytest.mark.parametrize("kind", ["meshes", "default", "cornell"])
def test_raster_agrees_with_raytrace_without_shadows(cube_obj, kind):
    (a, b), mask = _pair(kind, False, str(cube_obj))
    share = agreement(a, b, mask)
    assert mask.mean() > 0.4, "the interior mask left too few pixels to judge"
    assert share >= 0.97, f"{kind}: only {share:.1%} of interior pixels agree within 0.03"


@pytest.mark.parametrize("kind", ["meshes", "default", "cornell"])
def test_raster_shadow_maps_agree_with_shadow_rays(cube_obj, kind):
    (a, b), mask = _pair(kind, True, str(cube_obj))
    share = agreement(a, b, mask)
    assert share >= 0.95, f"{kind}: only {share:.1%} of interior pixels agree within 0.03 with shadows"


def test_flat_cube_with_face_normals_renders_the_same_smooth_or_flat(cube_obj):
    """A cube whose ``vn`` are its face normals: ``smooth`` interpolates them, ``flat`` takes the
    geometric normal; the two are the same normal, so every method gives the same image."""
    for method in ("raster", "raytrace"):
        imgs = [np.asarray(jaxgfx.render(jaxgfx.load_scene(
            mesh_scene(cube_obj, method=method, emissive=False, shading=sh)))) for sh in ("smooth", "flat")]
        np.testing.assert_allclose(imgs[0], imgs[1], atol=1e-5, err_msg=method)


def test_smooth_and_flat_differ_on_a_curved_mesh():
    """On an icosphere mesh without normals of its own, smooth shading interpolates area-weighted
    vertex normals and flat shading shows the facets: the images must differ, in both methods,
    and each method's smooth image must be closer to the analytic sphere than its flat one."""
    v, f = icosphere(2)
    def scene(method, obj):
        return jaxgfx.load_scene({
            "render": {"method": method, "width": SIZE, "height": SIZE},
            "camera": {"position": [0, 0, 3], "target": [0, 0, 0], "up": [0, 1, 0], "fov_y": 40},
            "lights": [{"type": "point", "position": [2, 2, 3]}],
            "materials": {"m": {"diffuse": [0.8, 0.8, 0.8]}},
            "objects": [obj]})
    sphere = {"type": "sphere", "center": [0, 0, 0], "radius": 1.0, "material": "m"}
    mesh = {"type": "mesh", "vertices": v.tolist(), "faces": f.tolist(), "material": "m"}
    for method in ("raster", "raytrace"):
        exact = np.asarray(jaxgfx.render(scene("raytrace", sphere)))
        smooth = np.asarray(jaxgfx.render(scene(method, mesh)))
        flat = np.asarray(jaxgfx.render(scene(method, {**mesh, "shading": "flat"})))
        inside = np.linalg.norm(np.stack(np.meshgrid(*(2 * [np.arange(SIZE) - SIZE / 2 + 0.5]))), axis=0) < SIZE * 0.3
        err_s = np.abs(smooth - exact)[inside].mean()
        err_f = np.abs(flat - exact)[inside].mean()
        assert err_s < 0.5 * err_f, f"{method}: smooth error {err_s:.4f} vs flat {err_f:.4f}"


# --- pathtrace against raytrace -----------------------------------------------------------------


def _direct_light_scenes(obj_path):
    """Diffuse surfaces, one small emitter near the camera (so the shadows fall behind the
    objects, out of view), direct light only; and its Whitted twin with a point light."""
    le, radius = 40.0, 0.04
    light_at = [0.6, 1.9, 3.0]
    base = mesh_scene(obj_path, emissive=False)
    for m in base["materials"].values():
        m.pop("specular", None), m.pop("shininess", None), m.pop("ambient", None)
    pt = {**base, "lights": [],
          "render": {**base["render"], "method": "pathtrace", "max_depth": 2, "spp": 8, "background": [0, 0, 0]},
          "materials": {**base["materials"], "lamp": {"emission": [le] * 3, "diffuse": [0, 0, 0]}},
          "objects": base["objects"] + [{"type": "sphere", "center": light_at, "radius": radius, "material": "lamp"}]}
    rt = {**base, "render": {**base["render"], "method": "raytrace", "spp": 256, "background": [0, 0, 0]},
          "lights": [{"type": "point", "position": light_at, "color": [le * radius**2] * 3,
                      "falloff": "inverse_square", "cast_shadows": True}]}
    return jaxgfx.load_scene(pt), jaxgfx.load_scene(rt)


def test_path_tracer_direct_light_matches_whitted_point_light(cube_obj):
    import jax

    pt, rt = _direct_light_scenes(cube_obj)
    # Whitted at 256 jittered samples per pixel: the same box filter over the pixel as the path
    # tracer's samples, integrated finely enough to be the reference.
    ref = np.asarray(jaxgfx.render(rt))
    runs = 16
    imgs = np.stack([np.asarray(jaxgfx.render(pt, key=jax.random.key(100 + k))) for k in range(runs)])
    mean = imgs.mean(0)
    stderr = imgs.std(0, ddof=1) / np.sqrt(runs)
    mask = interior_mask(rt) & (_object_ids(rt) >= 0)
    # Per pixel a t-test with 15 degrees of freedom: |t| > 4.5 has probability 4e-4 where the two
    # agree, so well under 1% of the pixels may fail by chance; the rest is the penumbra and the
    # Whitted reference's own jitter noise (256 samples; bounded by the 2e-3 absolute term).
    ok = np.abs(mean - ref) <= 4.5 * stderr + 2e-3
    share = ok.all(-1)[mask].mean()
    assert share >= 0.99, f"only {share:.2%} of the lit interior pixels agree"
    # And no bias overall: the mean over all judged pixels agrees within 4.5 combined errors.
    diff = (mean - ref)[mask]
    assert abs(diff.mean()) <= 4.5 * np.sqrt((stderr[mask] ** 2).sum()) / diff.size + 2e-4

"""Every object type through every method, and the methods held together where they compute the
same thing.

The matrix: every built-in scene and a scene of meshes (an OBJ cube written with quads and one
``vn`` per face, as a flat-shaded export writes it; a closed icosphere mesh with area-weighted
normals; an open, bumpy grid; a transformed instance of the cube; an emissive mesh; and a
sphere), each rendered by ``raster``, ``soft``, ``raytrace`` and ``pathtrace``. Images are small
(the matrix is about which code runs, not about resolution), every render is made once and
shared by the tests below, and every image must be finite.

Agreement, judged away from object edges (a pixel whose 3x3 neighbourhood in the rasterizer's
object-id buffer holds one object only; edges are where a tessellated sphere and the analytic
one, or two pixel footprints, legitimately differ):

- ``raster`` and ``raytrace`` shade by one rule (course Phong, the same shading normals):
  without shadows at least 97% of the interior pixels within 0.03 of each other, with shadow
  maps against shadow rays at least 95%;
- in every method the cube renders the same with ``shading = "flat"`` as with ``"smooth"``
  (its ``vn`` are its face normals) and the curved meshes do not;
- ``pathtrace`` against ``raytrace`` where the physics coincide: diffuse surfaces lit directly
  (``max_depth = 2``) by a small emissive sphere of radius r and radiance Le, against a point
  light of intensity Le r^2 at its centre with inverse-square falloff. A sphere light wholly
  above a surface point's horizon gives it irradiance E = pi Le (r/d)^2 cos(theta) exactly, and
  a Lambertian surface of albedo Cd reflects (Cd/pi) E = Cd (Le r^2) cos(theta)/d^2, the Whitted
  tracer's value. Both images are box-filtered over the pixel by jittered samples, so both are
  estimates; they are judged by the spread of independent renders of each (Welch's t per
  pixel, and a z-test of the mean difference over all judged pixels).
"""

from __future__ import annotations

import dataclasses
import functools

import equinox as eqx
import jax
import numpy as np
import pytest

import jaxgfx
from jaxgfx.geometry import icosphere, plane_mesh
from jaxgfx.raster import rasterize, vertex_stage, view_projection
from jaxgfx.shading import ambient_intensity
from jaxgfx.tessellate import face_objects, scene_triangles

METHODS = ("raster", "soft", "raytrace", "pathtrace")
SIZE = 32
PT_SPP = 4  # path tracer samples per pixel in the matrix (finite, not converged)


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
    objects = [
        cube,
        instance,
        {"type": "mesh", "vertices": (0.4 * ico_v + [0.35, 0.45, -0.6]).tolist(),
         "faces": ico_f.tolist(), "material": "grey"},
        {"type": "mesh", "vertices": grid_v.tolist(), "faces": grid_f.tolist(), "material": "grey",
         "translate": [0, -0.02, 0]},
        {"type": "sphere", "center": [-0.2, 0.2, 0.8], "radius": 0.2, "material": "grey"},
    ]
    if shading is not None:
        for o in objects[:4]:
            o["shading"] = shading
    if emissive:
        objects.append({"type": "mesh", "vertices": [[-0.45, 1.3, -0.3], [0.05, 1.3, -0.3], [0.05, 1.0, 0.3],
                                                    [-0.45, 1.0, 0.3]],
                        "faces": [[0, 1, 2], [0, 2, 3]], "material": "lamp"})
    return {
        "render": {"method": method, "width": SIZE, "height": SIZE, "spp": PT_SPP if method == "pathtrace" else 1,
                   "max_depth": 2, "shadow_map_size": 256, "background": [0.05, 0.05, 0.05]},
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


# Compiling is most of this module's time (some 30 programs, each run on a 32x32 image a few
# times): its programs are compiled unoptimised (tests/conftest.py).
pytestmark = pytest.mark.usefixtures("unoptimised_programs")


@pytest.fixture(scope="module")
def cube_obj(tmp_path_factory):
    return str(write_flat_cube_obj(tmp_path_factory.mktemp("meshes") / "cube.obj"))


def _without_shadows(scene):
    lights = tuple(dataclasses.replace(lt, cast_shadows=False) if hasattr(lt, "cast_shadows") else lt
                   for lt in scene.lights)
    return eqx.tree_at(lambda s: s.lights, scene, lights)


@functools.cache
def scene_of(kind: str, method: str, shadows: bool = True, shading: str | None = None, obj_path: str = ""):
    """A built-in scene by name at the matrix's size, or ``kind = "meshes"``."""
    if kind == "meshes":
        return jaxgfx.load_scene(mesh_scene(obj_path, method=method, shadows=shadows, shading=shading))
    over = {"method": method, "width": SIZE, "height": SIZE, "spp": PT_SPP if method == "pathtrace" else 1,
            "shadow_map_size": 512}
    scene = jaxgfx.load_scene(kind, overrides={"render": over})
    return scene if shadows else _without_shadows(scene)


@functools.cache
def image_of(*args) -> np.ndarray:
    """The render of ``scene_of(*args)``, made once for all the tests that compare it."""
    return np.asarray(jaxgfx.render(scene_of(*args)))


@eqx.filter_jit  # one program instead of the rasterizer's operations dispatched one by one
def _triangle_ids(scene):
    positions, _, faces, _ = scene_triangles(scene, with_normals=False)
    r = scene.render
    return rasterize(vertex_stage(positions, view_projection(scene)), faces, height=r.height, width=r.width).tri_id


def object_ids(scene) -> np.ndarray:
    """(H, W) the scene object each pixel centre sees (through the rasterizer), -1 for none."""
    tri = np.asarray(_triangle_ids(scene))
    return np.where(tri >= 0, face_objects(scene)[np.maximum(tri, 0)], -1)


@functools.cache
def ids_of(kind: str, obj_path: str = "") -> np.ndarray:
    """:func:`object_ids` of a scene of the matrix: the geometry (and so the ids) is the same
    whatever the method, shadows or shading."""
    return object_ids(scene_of(kind, "raster", True, None, obj_path))


def interior_mask(ids: np.ndarray) -> np.ndarray:
    """Pixels whose 3x3 neighbourhood in the object-id buffer ``ids`` is one object (or empty)."""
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


def _unlit_colours(scene) -> np.ndarray:
    """What course Phong can give without a direct light: the background, or a material's
    ``Ce + Ca * Ia`` (the light sum is empty)."""
    ia = np.asarray(ambient_intensity(scene.lights))
    cols = [np.asarray(scene.render.background)]
    cols += [np.asarray(m.emission) + np.asarray(m.ambient) * ia for m in scene.materials.values()]
    return np.stack(cols)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("name", jaxgfx.scenes.names())
def test_builtin_scene_renders_finite_through_every_method(name, method):
    scene = scene_of(name, method)
    img = image_of(name, method)
    assert img.shape == (SIZE, SIZE, 3)
    assert np.all(np.isfinite(img)), f"{name} through {method}: non-finite pixels"
    assert img.min() >= 0, f"{name} through {method}: negative radiance"
    if method == "pathtrace" or any(lt.ambient() is None for lt in scene.lights):
        assert img.max() > 0, f"{name} through {method}: an all-black image"
        return
    # A scene made for the path tracer (no lights of the Phong model): every pixel is one of
    # the unlit colours; soft blends them, so it stays within their range.
    cols = _unlit_colours(scene)
    if method == "soft":
        assert np.all(img <= cols.max(0) + 1e-5), f"{name} through soft: brighter than any unlit colour"
    else:
        dist = np.abs(img[:, :, None, :] - cols[None, None]).max(-1).min(-1)
        assert dist.max() <= 1e-5, f"{name} through {method}: a pixel lit without a light"


@pytest.mark.parametrize("method", METHODS)
def test_mesh_scene_renders_finite_through_every_method(cube_obj, method):
    scene = scene_of("meshes", method, False, None, cube_obj)
    img = image_of("meshes", method, False, None, cube_obj)
    assert np.all(np.isfinite(img)), f"mesh scene through {method}: non-finite pixels"
    ids = ids_of("meshes", cube_obj)
    mask = interior_mask(ids)
    drawn = 0
    for k, o in enumerate(scene.objects):
        seen = mask & (ids == k)
        if seen.sum() == 0:
            continue
        drawn += 1
        # Every object that is drawn is lit (or glows): no object renders black by a dropped
        # normal, a missing mesh path or an unhandled object type.
        assert img[seen].max() > 0.02, f"object {k} ({type(o).__name__}) is black through {method}"
    assert drawn == len(scene.objects), "the camera should see every object of the mesh scene"


# --- raster against raytrace ------------------------------------------------------------------


def _pair(kind, shadows, obj_path):
    a, b = (image_of(kind, m, shadows, None, obj_path) for m in ("raster", "raytrace"))
    return a, b, interior_mask(ids_of(kind, obj_path))


def test_raster_agrees_with_raytrace_without_shadows(cube_obj):
    a, b, mask = _pair("meshes", False, cube_obj)
    share = agreement(a, b, mask)
    assert mask.mean() > 0.4, "the interior mask left too few pixels to judge"
    assert share >= 0.97, f"meshes: only {share:.1%} of interior pixels agree within 0.03"


@pytest.mark.parametrize("kind", ["meshes", "default", "cornell"])
def test_raster_shadow_maps_agree_with_shadow_rays(cube_obj, kind):
    a, b, mask = _pair(kind, True, cube_obj)
    share = agreement(a, b, mask)
    assert mask.mean() > 0.4, "the interior mask left too few pixels to judge"
    assert share >= 0.95, f"{kind}: only {share:.1%} of interior pixels agree within 0.03 with shadows"


@pytest.mark.parametrize("method", METHODS)
def test_flat_and_smooth_shading_in_every_method(cube_obj, method):
    """The cube's ``vn`` are its face normals: ``smooth`` interpolates them, ``flat`` takes the
    geometric normal, the same normal, so the cube and its instance render the same either way
    (the path tracer, direct light only, the same image in expectation). The
    icosphere and the bumpy grid have no normals of their own: smooth interpolates their
    area-weighted vertex normals and flat shows the facets, so there they differ."""
    smooth = image_of("meshes", method, False, None, cube_obj)  # smooth is the default
    flat = image_of("meshes", method, False, "flat", cube_obj)
    ids = ids_of("meshes", cube_obj)
    mask = interior_mask(ids)
    same = mask & np.isin(ids, [0, 1])
    curved = mask & np.isin(ids, [2, 3])
    assert same.sum() > 50 and curved.sum() > 50
    if method != "pathtrace":
        # float32 rounding of the interpolated normal against the face normal: a few ulp
        np.testing.assert_allclose(flat[same], smooth[same], atol=1e-4, err_msg=f"{method}: the cube")
    else:
        # The same normal up to that rounding, but the sampling frame built on it may turn
        # (a face normal's zero component gaining a sign), so some pixels draw other samples
        # of the same distribution: the differences over the cube's pixels (independent) are
        # judged by a one-sample t-test on their mean, |t| <= 4.
        d = (flat[same] - smooth[same]).mean(-1)
        if np.any(d != 0):
            t = d.mean() / (d.std(ddof=1) / np.sqrt(d.size))
            assert abs(t) <= 4.0, f"pathtrace: the cube is {t:.1f} standard errors brighter flat than smooth"
    assert np.abs(flat[curved] - smooth[curved]).max() > 0.02, f"{method}: flat and smooth curved meshes agree"


# --- pathtrace against raytrace -----------------------------------------------------------------


def _direct_light_scenes(obj_path):
    """Diffuse surfaces, one small emitter beside the camera (so the shadows fall behind the
    objects, mostly out of view), direct light only; and its Whitted twin with a point light."""
    le, radius = 2500.0, 0.04  # intensity Le r^2 = 4
    light_at = [0.6, 1.9, 3.0]
    base = mesh_scene(obj_path, emissive=False)
    for m in base["materials"].values():
        m.pop("specular", None), m.pop("shininess", None), m.pop("ambient", None)
    pt = {**base, "lights": [],
          "render": {**base["render"], "method": "pathtrace", "max_depth": 2, "spp": 4, "background": [0, 0, 0]},
          "materials": {**base["materials"], "lamp": {"emission": [le] * 3, "diffuse": [0, 0, 0]}},
          "objects": base["objects"] + [{"type": "sphere", "center": light_at, "radius": radius, "material": "lamp"}]}
    rt = {**base, "render": {**base["render"], "method": "raytrace", "spp": 4, "background": [0, 0, 0]},
          "lights": [{"type": "point", "position": light_at, "color": [le * radius**2] * 3,
                      "falloff": "inverse_square", "cast_shadows": True}]}
    return jaxgfx.load_scene(pt), jaxgfx.load_scene(rt)


def _runs(scene, n, seed):
    """``n`` independent renders (channel means), one key each: ``(n, H, W)``."""
    return np.stack([np.asarray(jaxgfx.render(scene, key=jax.random.key(seed + k))).mean(-1) for k in range(n)])


def test_path_tracer_direct_light_matches_whitted_point_light(cube_obj):
    pt, rt = _direct_light_scenes(cube_obj)
    a = _runs(pt, 12, 100)  # 12 x 4 path-traced samples per pixel
    b = _runs(rt, 8, 200)  # 8 x 4 stratified jittered Whitted samples per pixel
    ids = object_ids(rt)
    mask = interior_mask(ids) & (ids >= 0)
    assert mask.sum() > 200, "too few pixels to judge"
    diff = (a.mean(0) - b.mean(0))[mask]
    se2 = (a.var(0, ddof=1) / len(a) + b.var(0, ddof=1) / len(b))[mask]
    assert np.median(a.mean(0)[mask]) > 0.05, "the judged pixels should be lit"
    # Per pixel, Welch's t: |t| > 4.5 has probability below 3e-3 at the 7 to 18 degrees of
    # freedom here where the two agree. Pixels whose samples all agree in both (se = 0: wholly
    # in shadow, or flat light) must agree to rounding. Up to 2% may fail: the pixels across a
    # shadow edge, where a sphere light of radius 0.04 and a point differ (its penumbra).
    ok = np.where(se2 > 0, np.abs(diff) <= 4.5 * np.sqrt(se2), np.abs(diff) <= 1e-5)
    assert ok.mean() >= 0.98, f"only {ok.mean():.2%} of the judged pixels agree"
    # No bias overall: the mean difference over the judged pixels against its standard error
    # (pixels independent: variances add), two-sided, |z| <= 4 (probability 6e-5 by chance).
    z = diff.mean() / np.sqrt(se2.sum() / diff.size**2)
    assert abs(z) <= 4.0, f"mean difference {diff.mean():.2e} is {z:.1f} standard errors from 0"

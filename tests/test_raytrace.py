"""Whitted ray tracer against the seed sphere's closed form and an independent numpy ray caster."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgfx
from jaxgfx.scene import load_scene

# Compiling is most of this module's time: its programs are compiled unoptimised
# (tests/conftest.py, unoptimised_programs).
pytestmark = pytest.mark.usefixtures("unoptimised_programs")


def seed_sphere_centre_value():
    """Exam answers 1, derived from the formula (not typed): the centre ray hits h = (1, 0, 0)."""
    h = np.array([1.0, 0, 0])
    n = h / np.linalg.norm(h)  # unit sphere at the origin: normal = position
    wi = np.array([2.0, 0, 1]) - h
    wi /= np.linalg.norm(wi)
    v = np.array([3.0, 0, 0]) - h
    v /= np.linalg.norm(v)
    wr = 2 * (n @ wi) * n - wi
    cd = cs = 0.5
    f = 1.0
    return cd * max(0.0, n @ wi) + cs * max(0.0, v @ wr) ** f


def test_seed_sphere_centre_pixel():
    k = seed_sphere_centre_value()
    assert abs(k - 1 / np.sqrt(2)) < 1e-15  # the exam's k, confirmed independently
    img = np.asarray(jaxgfx.render(load_scene("seed-sphere")))
    assert img.shape == (65, 65, 3) and img.dtype == np.float32
    assert np.allclose(img[32, 32], k, atol=1e-5), img[32, 32]


# --- Independent float64 ray caster (plain numpy, per pixel) ------------------------------------

def numpy_raycast(d):
    """Spheres + point/directional/ambient lights, course Phong, hard shadows. Written from
    docs/scene-format.md independently of jaxgfx (loops over pixels, textbook quadratic)."""
    r, cam = d["render"], d["camera"]
    w, h = r["width"], r["height"]
    eye, target = np.array(cam["position"], float), np.array(cam["target"], float)
    up = np.array(cam.get("up", [0, 1, 0]), float)
    fwd = target - eye
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, up)
    right /= np.linalg.norm(right)
    cup = np.cross(right, fwd)
    ry = np.tan(np.deg2rad(cam.get("fov_y", 45.0)) / 2)
    rx = ry * w / h
    mats = d["materials"]
    spheres = [(np.array(o["center"], float), float(o["radius"]), mats[o["material"]]) for o in d["objects"]]
    amb = [np.array(lt["color"], float) for lt in d["lights"] if lt["type"] == "ambient"]
    ia = sum(amb) if amb else np.ones(3)

    def hit(o, dirn, tmin=1e-6):
        best = (np.inf, None)
        for c, rad, m in spheres:
            oc = o - c
            b = oc @ dirn
            disc = b * b - (oc @ oc - rad * rad)
            if disc < 0:
                continue
            for t in (-b - np.sqrt(disc), -b + np.sqrt(disc)):
                if tmin < t < best[0]:
                    best = (t, (c, m))
                    break
        return best

    img = np.zeros((h, w, 3))
    for i in range(h):
        for j in range(w):
            x, y = 2 * (j + 0.5) / w - 1, 1 - 2 * (i + 0.5) / h
            dirn = fwd + x * rx * right + y * ry * cup
            dirn /= np.linalg.norm(dirn)
            t, obj = hit(eye, dirn)
            if obj is None:
                img[i, j] = r.get("background", [0, 0, 0])
                continue
            c, m = obj
            p = eye + t * dirn
            n = (p - c) / np.linalg.norm(p - c)
            v = -dirn
            if n @ v < 0:
                n = -n
            col = np.array(m.get("emission", [0, 0, 0]), float) + np.array(m.get("ambient", [0, 0, 0]), float) * ia
            for lt in d["lights"]:
                if lt["type"] == "ambient":
                    continue
                if lt["type"] == "point":
                    to_l = np.array(lt["position"], float) - p
                    dist = np.linalg.norm(to_l)
                    wi = to_l / dist
                    att = 1 / dist**2 if lt.get("falloff") == "inverse_square" else 1.0
                else:
                    wi = -np.array(lt["direction"], float)
                    wi /= np.linalg.norm(wi)
                    dist, att = np.inf, 1.0
                if lt.get("cast_shadows") and hit(p + 1e-6 * n, wi)[0] < dist:
                    continue
                ndl = n @ wi
                diff = np.array(m.get("diffuse", [0.5] * 3), float) * max(0.0, ndl)
                wr = 2 * ndl * n - wi
                spec = np.array(m.get("specular", [0, 0, 0]), float) * (max(0.0, v @ wr) ** m.get("shininess", 1.0) if ndl > 0 else 0.0)
                col += np.array(lt.get("color", [1, 1, 1]), float) * att * (diff + spec)
            img[i, j] = col
    return img


SCENE_A = {
    "render": {"width": 24, "height": 20, "background": [0.1, 0.2, 0.3]},
    "camera": {"position": [0.5, 1.0, 6.0], "target": [0, 0, 0], "up": [0, 1, 0], "fov_y": 50.0},
    "lights": [
        {"type": "point", "position": [3, 4, 3], "color": [0.8, 0.7, 0.6], "cast_shadows": True},
        {"type": "point", "position": [-3, 1, 2], "color": [0.3, 0.3, 0.5], "falloff": "inverse_square"},
        {"type": "directional", "direction": [0.2, -1, -0.3], "color": [0.2, 0.2, 0.2], "cast_shadows": True},
        {"type": "ambient", "color": [0.1, 0.1, 0.1]},
    ],
    "materials": {
        "red": {"ambient": [0.5, 0.1, 0.1], "diffuse": [0.7, 0.2, 0.2], "specular": [0.5, 0.5, 0.5], "shininess": 30.0},
        "blue": {"diffuse": [0.1, 0.2, 0.8], "specular": [0.2, 0.2, 0.2], "shininess": 5.0, "emission": [0.05, 0, 0]},
    },
    "objects": [
        {"type": "sphere", "center": [0, 0, 0], "radius": 1.0, "material": "red"},
        {"type": "sphere", "center": [1.2, 1.4, -0.5], "radius": 0.5, "material": "blue"},
        {"type": "sphere", "center": [-1.5, -0.5, 0.8], "radius": 0.6, "material": "blue"},
    ],
}


def test_whole_image_matches_numpy_raycaster():
    ref = numpy_raycast(SCENE_A)
    with jax.enable_x64(True):
        img = np.asarray(jaxgfx.render(load_scene(SCENE_A, dtype=jnp.float64)))
    # float64 on both sides: differences come only from the shadow-ray offset (1e-9 vs 1e-6
    # along the normal), which can only flip pixels whose shadow ray grazes a silhouette.
    diff = np.abs(img - ref).max(-1)
    assert np.mean(diff > 1e-6) <= 1 / ref[..., 0].size * 2, np.argwhere(diff > 1e-6)
    assert np.median(diff) < 1e-9
    img32 = np.asarray(jaxgfx.render(load_scene(SCENE_A)))
    # float32: relative rounding ~1e-7 per operation, a few dozen operations per pixel.
    assert np.mean(np.abs(img32 - ref).max(-1) > 1e-4) <= 2 / ref[..., 0].size


def test_seed_sphere_whole_image_matches_numpy_raycaster():
    import tomllib

    d = tomllib.loads(jaxgfx.scenes.path("seed-sphere").read_text())
    d["render"].update(width=33, height=33)
    d["camera"]["target"] = [0, 0, 0]
    del d["camera"]["direction"]
    ref = numpy_raycast(d)
    img = np.asarray(jaxgfx.render(load_scene(d)))
    # float32 against float64: a handful of roundings per pixel, values <= 1.
    assert np.abs(img - ref).max() < 1e-5
    assert np.allclose(img[16, 16], 2**-0.5, atol=1e-6)


def test_mirror_and_refraction_recursion():
    d = {
        "render": {"width": 16, "height": 16, "max_depth": 3, "background": [0.2, 0.4, 0.6]},
        "camera": {"position": [0, 0, 4], "target": [0, 0, 0]},
        "lights": [{"type": "ambient", "color": [0, 0, 0]}],
        "materials": {"m": {"diffuse": [0, 0, 0], "mirror": [0.5, 0.5, 0.5]},
                      "glass": {"diffuse": [0, 0, 0], "transmission": [0.9, 0.9, 0.9], "ior": 1.0}},
        "objects": [{"type": "sphere", "center": [0, 0, 0], "radius": 1.0, "material": "m"}],
    }
    img = np.asarray(jaxgfx.render(load_scene(d)))
    # A black mirror with weight 0.5 in front of a constant background: every reflected ray
    # misses (a convex sphere cannot see itself), so the sphere shows 0.5 * background.
    assert np.allclose(img[8, 8], 0.5 * np.array([0.2, 0.4, 0.6]), atol=1e-5)
    # Glass with ior = 1 bends nothing: two refractions (in and out) of weight 0.9 each.
    d["objects"][0]["material"] = "glass"
    img = np.asarray(jaxgfx.render(load_scene(d)))
    assert np.allclose(img[8, 8], 0.81 * np.array([0.2, 0.4, 0.6]), atol=1e-5)
    # max_depth = 2 allows only the entry refraction: the exit segment is cut, leaving black.
    d["render"]["max_depth"] = 2
    img = np.asarray(jaxgfx.render(load_scene(d)))
    assert np.allclose(img[8, 8], 0.0, atol=1e-6)


def test_bvh_matches_brute_force():
    from jaxgfx.geometry.mesh import icosphere
    from jaxgfx.world import flatten

    v, f = icosphere(3)  # 1280 triangles: above the BVH threshold
    d = {
        "render": {"width": 20, "height": 20},
        "camera": {"position": [0.3, 0.2, 3.0], "target": [0, 0, 0]},
        "lights": [{"type": "point", "position": [2, 2, 2], "cast_shadows": True}],
        "materials": {"g": {"diffuse": [0.6, 0.6, 0.6], "specular": [0.3, 0.3, 0.3], "shininess": 8.0}},
        "objects": [
            {"type": "mesh", "vertices": np.asarray(v).tolist(), "faces": np.asarray(f).tolist(), "material": "g"},
            {"type": "mesh", "vertices": (np.asarray(v) * 0.3 + [0.8, 0.8, 0.8]).tolist(), "faces": np.asarray(f).tolist(), "material": "g"},
        ],
    }
    s = load_scene(d)
    assert s.accel is not None
    brute = jax.tree_util.tree_map(lambda x: x, s)
    import equinox as eqx
    brute = eqx.tree_at(lambda z: z.accel, s, None, is_leaf=lambda x: x is None)
    a, b = np.asarray(jaxgfx.render(s)), np.asarray(jaxgfx.render(brute))
    assert np.allclose(a, b, atol=1e-5)
    # And per ray: same hit distance for random rays.
    from jaxgfx._core.intersect import closest_hit
    from jaxgfx._core.layout import layout
    from jaxgfx._core.vec import V3
    world, lay = flatten(s), layout(s)
    rng = np.random.default_rng(1)
    o = rng.normal(size=(64, 3)) * 3
    dirs = -o + rng.normal(size=(64, 3)) * 0.5
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    o3, d3 = V3.of(jnp.asarray(o, jnp.float32)), V3.of(jnp.asarray(dirs, jnp.float32))
    ha = np.asarray(closest_hit(lay, world, s.accel, o3, d3, 0.0, jnp.inf).t)
    hb = np.asarray(closest_hit(lay, world, None, o3, d3, 0.0, jnp.inf).t)
    assert np.array_equal(np.isfinite(ha), np.isfinite(hb)) and np.isfinite(ha).sum() > 20
    assert np.allclose(ha[np.isfinite(ha)], hb[np.isfinite(hb)], rtol=1e-5)


GRAD_PATHS = ["materials.red.diffuse", "materials.red.specular", "materials.red.shininess",
              "lights[0].position", "lights[1].position", "camera.position", "camera.fov_y"]


def test_gradients_match_central_differences():
    """The gradient with respect to every leaf of GRAD_PATHS at once (one gradient program and
    one loss program for all of them: 2 compiles instead of 14) against central differences of
    the loss in each component."""
    from jaxgfx.raytrace import render_raytrace

    small = dict(SCENE_A, render={"width": 12, "height": 10, "background": [0.1, 0.2, 0.3]})
    with jax.enable_x64(True):
        s = load_scene(small, dtype=jnp.float64)
        x0 = tuple(s.get(p) for p in GRAD_PATHS)
        target = jnp.asarray(np.random.default_rng(0).uniform(0, 1, (10, 12, 3)))

        @jax.jit
        def loss(xs):
            sc = s
            for p, x in zip(GRAD_PATHS, xs, strict=True):
                sc = sc.with_value(p, x)
            img = render_raytrace(sc, jax.random.key(0))
            return jnp.mean((img - target) ** 2)

        grads = jax.grad(loss)(x0)
        e = 1e-6
        for i, (path, x, g) in enumerate(zip(GRAD_PATHS, x0, grads, strict=True)):
            g = np.asarray(g)
            assert np.all(np.isfinite(g)), path
            basis = np.eye(x.size).reshape((x.size, *x.shape))

            def moved(b, i=i):
                return tuple(xj + b if j == i else xj for j, xj in enumerate(x0))

            fd = np.array([(loss(moved(e * b)) - loss(moved(-e * b))) / (2 * e) for b in basis]).reshape(x.shape)
            # Central differences are exact to O(e^2) ~ 1e-12 for a smooth loss; a pixel whose
            # visibility changes within +-e would break this, which does not happen at e = 1e-6.
            assert np.allclose(g, fd, rtol=1e-5, atol=1e-9), (path, g, fd)


def test_every_float_leaf_has_finite_gradient():
    import equinox as eqx

    s = load_scene("default", overrides={"render": {"width": 16, "height": 16}})
    g = eqx.filter_grad(lambda sc: jnp.mean(jaxgfx.render(sc) ** 2))(s)
    leaves = jax.tree_util.tree_leaves(eqx.filter(g, eqx.is_inexact_array))
    assert leaves and all(bool(jnp.all(jnp.isfinite(x))) for x in leaves)


def test_antialiasing_spp_and_key():
    s = load_scene("seed-sphere", overrides={"render": {"spp": 4, "width": 16, "height": 16}})
    a = jaxgfx.render(s, key=jax.random.key(1))
    b = jaxgfx.render(s, key=jax.random.key(1))
    c = jaxgfx.render(s, key=jax.random.key(2))
    assert np.array_equal(np.asarray(a), np.asarray(b)) and not np.array_equal(np.asarray(a), np.asarray(c))


# --- closest_hit against a float64 loop over the objects ----------------------------------------

def _numpy_closest(spheres, planes, o, d, t_min, skip):
    """Nearest hit per ray, objects visited one by one (spheres, then planes), the first of equal
    distances kept: the textbook quadratic and ray-plane formulas in float64."""
    best_t, best_obj = np.inf, -1
    objects = [("s", s) for s in spheres] + [("p", p) for p in planes]
    for k, (kind, obj) in enumerate(objects):
        if k == skip:
            continue
        if kind == "s":
            oc = o - np.asarray(obj["center"], float)
            b, c = oc @ d, oc @ oc - obj["radius"] ** 2
            disc = b * b - c
            if disc < 0:
                continue
            roots = [r for r in (-b - np.sqrt(disc), -b + np.sqrt(disc)) if r > t_min]
            t = roots[0] if roots else np.inf
        else:
            n, pt = np.asarray(obj["normal"], float), np.asarray(obj["point"], float)
            denom = n @ d
            t = (pt - o) @ n / denom if denom != 0 else np.inf
            if not t > t_min:
                t = np.inf
            elif "size" in obj:
                tan = np.asarray(obj["tangent"], float)
                rel = o + t * d - pt
                if max(abs(rel @ tan), abs(rel @ np.cross(n, tan))) > obj["size"]:
                    t = np.inf
        if t < best_t:
            best_t, best_obj = t, k
    return best_t, best_obj


def test_closest_hit_tests_every_object_of_a_type_at_once():
    # Random spheres and planes (bounded and not), random rays from inside the cloud, one
    # per-ray t_min (as occlusion passes) and a skipped object: the vectorised test must pick the
    # object and distance of a plain loop.
    from jaxgfx._core.intersect import closest_hit
    from jaxgfx._core.layout import layout
    from jaxgfx._core.vec import V3
    from jaxgfx.world import flatten

    rng = np.random.default_rng(7)
    spheres = [{"type": "sphere", "center": rng.uniform(-2, 2, 3).tolist(),
                "radius": float(rng.uniform(0.2, 0.8)), "material": "m"} for _ in range(4)]
    planes = []
    for i in range(5):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        tan = np.cross(n, rng.normal(size=3))
        tan /= np.linalg.norm(tan)
        p = {"type": "plane", "point": rng.uniform(-2, 2, 3).tolist(), "normal": n.tolist(),
             "material": "m"}
        if i % 2 == 0:
            p.update(tangent=tan.tolist(), size=float(rng.uniform(0.5, 1.5)))
        planes.append(p)
    scene = load_scene({"render": {"method": "raytrace", "width": 4, "height": 4},
                        "camera": {"position": [0, 0, 6], "target": [0, 0, 0], "up": [0, 1, 0]},
                        "materials": {"m": {"diffuse": [0.5, 0.5, 0.5]}},
                        "objects": spheres + planes})
    # The loader keeps objects in file order; the layout numbers spheres first, then planes,
    # which is the order of the lists above.
    lay, world = layout(scene), flatten(scene)
    n_rays = 256
    o = rng.uniform(-2.5, 2.5, (n_rays, 3))
    d = rng.normal(size=(n_rays, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t_min = rng.uniform(0.0, 0.5, n_rays)
    skip = 5  # the second plane
    hit = jax.jit(lambda o, d, t0: closest_hit(lay, world, None, V3.of(o), V3.of(d), t0, jnp.inf,
                                               skip=skip))(o.astype(np.float32), d.astype(np.float32),
                                                           t_min.astype(np.float32))
    got_t, got_obj = np.asarray(hit.t, np.float64), np.asarray(hit.obj)
    checked = 0
    for i in range(n_rays):
        t_ref, obj_ref = _numpy_closest(spheres, planes, o[i], d[i], t_min[i], skip)
        # Rays whose two nearest candidates are within float32 rounding of each other (or of
        # t_min, or of a bounded plane's edge) may pick either: compare those only loosely, by
        # their distance. float32 rounding of t is about 1e-6 relative here (t below 20, no
        # grazing cancellation beyond a few ulp); 1e-4 leaves room for the inputs' own rounding.
        assert np.isfinite(got_t[i]) == np.isfinite(t_ref), (i, got_t[i], t_ref)
        if np.isfinite(t_ref):
            assert abs(got_t[i] - t_ref) <= 1e-4 * max(1.0, t_ref), (i, got_t[i], t_ref)
            checked += got_obj[i] == obj_ref
        else:
            assert got_obj[i] == -1
    # Every ray that hits something has the loop's object, up to the near-ties allowed above.
    hits = sum(np.isfinite(_numpy_closest(spheres, planes, o[i], d[i], t_min[i], skip)[0])
               for i in range(n_rays))
    assert hits > n_rays // 2 and checked >= hits - 2, (checked, hits)


def _far_camera_scene(distance: float, dtype=jnp.float32):
    """Two spheres (one a mirror, one a tessellated mesh) on a mesh floor, shadows on, seen
    from ``distance`` along a fixed direction with the field of view narrowed to keep the same
    framing: the image hardly depends on the distance (perspective flattens a little)."""
    import math

    eye = np.array([0.0, 1.1, 4.4]) / np.linalg.norm([0.0, 1.1, 4.4]) * distance
    return load_scene(dtype=dtype, src={
        "render": {"method": "raytrace", "width": 24, "height": 24, "background": [0.05, 0.06, 0.08]},
        "camera": {"position": eye.tolist(), "target": [0, 0.1, 0], "fov_y": 2 * math.degrees(math.atan(2.2 / distance)),
                   "near": 0.02 * distance, "far": 100.0 * distance},
        "lights": [{"type": "point", "position": [2.5, 4.0, 3.0], "color": [0.9, 0.9, 0.85], "falloff": "none"},
                   {"type": "ambient", "color": [0.15, 0.15, 0.18]}],
        "materials": {"p": {"diffuse": [0.8, 0.2, 0.15], "specular": [0.6, 0.6, 0.6], "shininess": 40.0,
                            "mirror": [0.3, 0.3, 0.3]},
                      "f": {"ambient": [0.6, 0.6, 0.6], "diffuse": [0.6, 0.6, 0.6]}},
        "objects": [{"type": "sphere", "center": [0, 0, 0], "radius": 1.0, "material": "p"},
                    {"type": "mesh", "vertices": [[1.0, -0.4, 0.8], [2.2, -0.4, 0.8], [1.6, 0.2, 0.8], [1.6, -0.4, 1.4]],
                     "faces": [[0, 2, 1], [0, 3, 2], [1, 2, 3], [0, 1, 3]], "material": "p"},
                    {"type": "mesh", "vertices": [[-3, -1, -3], [3, -1, -3], [3, -1, 3], [-3, -1, 3]],
                     "faces": [[0, 2, 1], [0, 3, 2]], "material": "f"}],
    })


def test_far_camera_has_no_self_shadowing():
    """From 10^4 scene sizes away, float32 ``o + t d`` lies about 1e-3 off the surface, ten
    times the secondary rays' offset: shadow and mirror rays hit their own surface (speckles
    that darkened the image by 5 %). Hit points are rebuilt on the surface
    (``_core.intersect.surface_point``), so the float32 image is the float64 one (same camera,
    offsets of 1e-9) to float32 shading error."""
    img = np.asarray(jaxgfx.render(_far_camera_scene(1e4)))
    with jax.enable_x64(True):
        ref = np.asarray(jaxgfx.render(_far_camera_scene(1e4, jnp.float64)))
    assert np.isfinite(img).all()
    np.testing.assert_allclose(img, ref, atol=0.01)

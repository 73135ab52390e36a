"""``jaxgfx bench pathtrace``: error against samples and against seconds, our estimators and Mitsuba 3.

The scene is the built-in ``sphere-on-floor``: 128 x 128, box filter, max_depth 8,
45 degree vertical field of view, a diffuse sphere on a diffuse square floor under a small
spherical area light, black environment. Mitsuba 3, when installed, renders the same scene
(built from a Python dict: ``fov_axis = "y"``, box ``rfilter``, ``path`` integrator with the
same ``max_depth``, independent sampler); it is a benchmark peer only, never a dependency.

What is measured, all in one run so that ratios compare like with like:

1. A reference image: Mitsuba at ``--ref-spp`` (or, without Mitsuba, our MIS estimator at that
   count, which then cannot check agreement). Our MIS image at ``--check-spp`` is compared with
   it (mean relative difference of the image means, and the RMSE between the two images against
   the RMSE their own noise predicts).
2. For each estimator and for Mitsuba, at each sample count of ``--spp``: the render time
   (compiled programs reused; best of ``--repeat``), the wall and process CPU time, and the
   RMSE against the reference. Log-log slopes of RMSE against spp and against seconds (Monte
   Carlo: -1/2), and the *time to equal error* relative to Mitsuba: with RMSE^2 * t constant
   for an unbiased estimator, ours needs (RMSE_ours^2 t_ours) / (RMSE_mi^2 t_mi) times
   Mitsuba's time to reach the same error.
3. Compile time of the first image against the render time of 1024 spp (MIS), and samples
   per second.
4. ``--ablations``: what the speed-ups bought, timed (render and compile) in the same run: the
   fixed-length scan against the work queue, JAX's threefry against the hash generator, the
   queue's prefix sum by ``associative_scan`` against two matrix products, shared values
   recomputed in every fused loop against materialised once, XLA's ``sin``/``cos`` against the
   polynomial, and arrays of (N, 3) vectors against structure of arrays (on the intersection
   kernel alone).

``--mesh``: the same scene with its sphere replaced by a sphere mesh of 20,000 flat-shaded
triangles, written to an OBJ file in a temporary folder and read back (Mitsuba loads the same
file as ``"type": "obj"`` with ``face_normals``), after a table of rays per second through the
BVH at 20,000 and 200,000 triangles: camera rays (closest hit) and shadow rays (occlusion),
ours against Mitsuba's ``ray_intersect_preliminary`` and ``ray_test`` on the same rays.

Writes a table and a plot: ``--md`` (the ``## Path tracer`` section of docs/benchmarks.md, or
``## Path tracer on a mesh`` with ``--mesh``, is replaced, other sections are left alone) and
``--plot`` (PNG); ``--from-json`` writes them again from the ``--json`` of a run.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import re
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

ESTIMATORS = ("uniform", "cosine", "brdf", "nee", "mis")


# ----------------------------------------------------------------------------------------------
# Mitsuba peer


def _point_drjit_at_llvm() -> None:
    """Set ``DRJIT_LIBLLVM_PATH`` to the newest ``libLLVM-N.so`` of the system's library folders
    when it is not set. Dr.Jit otherwise may load an older LLVM that the system has for another
    program; on Debian 12 with LLVM 15 the first render aborted the process inside LLVM
    ("Cannot select: fmaximum"), with Debian's ``libllvm19`` installed it runs."""
    if os.environ.get("DRJIT_LIBLLVM_PATH"):
        return
    found = []
    for folder in ("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib", "/usr/local/lib"):
        for path in glob.glob(os.path.join(folder, "libLLVM-*.so")):
            m = re.search(r"libLLVM-(\d+)\.so$", path)
            if m:
                found.append((int(m.group(1)), path))
    if found:
        os.environ["DRJIT_LIBLLVM_PATH"] = max(found)[1]


def machine() -> str:
    """``"N cores, CPU model"`` of this machine (Linux: from /proc/cpuinfo)."""
    model = "unknown CPU"
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:  # pragma: no cover - not Linux
        pass
    return f"{os.cpu_count()} cores, {model}"


def mitsuba_available() -> str | None:
    """The Mitsuba variant to use (``llvm_ad_rgb`` if it runs, else ``scalar_rgb``), or None."""
    _point_drjit_at_llvm()
    try:
        import mitsuba as mi
    except Exception:  # noqa: BLE001 - any import failure means "unavailable"
        return None
    for variant in ("llvm_ad_rgb", "scalar_rgb"):
        try:
            mi.set_variant(variant)
            return variant
        except Exception:  # noqa: BLE001 - e.g. llvm without libLLVM
            continue
    return None


def write_obj(path, vertices, faces) -> None:
    """A triangle mesh as a Wavefront OBJ (vertices printed to round-trip exactly)."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64) + 1
    with open(path, "w") as fh:
        fh.write("".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in v.tolist()))
        fh.write("".join(f"f {a} {b} {c}\n" for a, b, c in f.tolist()))


def mitsuba_scene(scene, variant: str, folder: str | None = None):
    """The same scene for Mitsuba 3, from our Scene (camera, spheres, bounded planes, meshes).

    Meshes are written as OBJ files into ``folder`` (a temporary folder when None, removed once
    Mitsuba has read them) and loaded as ``"type": "obj"``, with ``face_normals`` for a mesh
    shaded ``flat``. Diffuse BSDFs are wrapped in ``twosided``: Mitsuba's are one-sided,
    jaxgfx surfaces two-sided."""
    if folder is None:
        with tempfile.TemporaryDirectory(prefix="jaxgfx-mitsuba-") as tmp:
            return mitsuba_scene(scene, variant, tmp)
    import mitsuba as mi

    from ..scene._types import Mesh, Plane, Sphere

    r, cam = scene.render, scene.camera
    if cam.fov_y is None or cam.orthographic:
        raise ValueError("scene.camera: the Mitsuba scene is written for a perspective camera with "
                         "fov_y; give the camera fov_y instead of fx, fy, cx, cy or ortho_height")
    mi.set_variant(variant)
    T = mi.ScalarTransform4f
    d = {
        "type": "scene",
        "integrator": {"type": "path", "max_depth": int(r.max_depth)},
        "sensor": {
            "type": "perspective", "fov": float(cam.fov_y), "fov_axis": "y",
            "near_clip": float(cam.near), "far_clip": float(cam.far),
            "to_world": T().look_at(origin=np.asarray(cam.position).tolist(),
                                    target=np.asarray(cam.target).tolist(), up=np.asarray(cam.up).tolist()),
            "film": {"type": "hdrfilm", "width": r.width, "height": r.height, "rfilter": {"type": "box"},
                     "pixel_format": "rgb"},
            "sampler": {"type": "independent", "sample_count": 1},
        },
    }
    env = np.asarray(scene.environment.radiance, np.float64)
    if np.any(env > 0):
        d["env"] = {"type": "constant", "radiance": {"type": "rgb", "value": env.tolist()}}
    for i, o in enumerate(scene.objects):
        m = scene.materials[o.material]
        bsdf = {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": {
            "type": "rgb", "value": np.asarray(m.diffuse).tolist()}}}
        if isinstance(o, Sphere):
            obj = {"type": "sphere", "center": np.asarray(o.center).tolist(), "radius": float(o.radius), "bsdf": bsdf}
        elif isinstance(o, Plane) and o.bounded:
            n, t = np.asarray(o.normal, np.float64), np.asarray(o.tangent, np.float64)
            b = np.cross(n, t)
            s = float(o.size)
            m4 = np.eye(4)
            m4[:3, 0], m4[:3, 1], m4[:3, 2], m4[:3, 3] = t * s, b * s, n, np.asarray(o.point)
            obj = {"type": "rectangle", "to_world": T(m4.tolist()), "bsdf": bsdf}
        elif isinstance(o, Mesh):
            path = os.path.join(folder, f"object{i}.obj")
            write_obj(path, o.vertices, o.faces)
            obj = {"type": "obj", "filename": path, "face_normals": o.shading == "flat", "bsdf": bsdf}
        else:
            raise ValueError(f"objects[{i}]: the Mitsuba peer handles spheres, bounded planes and meshes only")
        if "emission" in m.terms:
            obj["emitter"] = {"type": "area", "radiance": {"type": "rgb", "value": np.asarray(m.emission).tolist()}}
        d[f"shape{i}"] = obj
    return mi.load_dict(d)


def mitsuba_render(mscene, spp: int, seed: int) -> tuple[np.ndarray, float, float]:
    """``(image, wall s, cpu s)``; the image is row 0 at the top, linear RGB."""
    import mitsuba as mi

    t0, c0 = time.perf_counter(), time.process_time()
    img = np.asarray(mi.render(mscene, spp=spp, seed=seed), np.float64)
    return img, time.perf_counter() - t0, time.process_time() - c0


# ----------------------------------------------------------------------------------------------
# The mesh variant of the benchmark scene

MESH_TRIANGLES = 20_000
RAY_TRIANGLES = (20_000, 200_000)


def sphere_mesh(n_triangles: int) -> tuple[np.ndarray, np.ndarray]:
    """A unit latitude-longitude sphere of about ``n_triangles`` faces: ``2 n_lon (n_lat - 1)``
    with ``n_lon`` about ``sqrt(n / 2)`` (20,000 exactly at 20,000)."""
    from ..geometry.mesh import uv_sphere

    n_lon = max(3, round(np.sqrt(n_triangles / 2)))
    n_lat = max(2, round(n_triangles / (2 * n_lon)) + 1)
    return uv_sphere(n_lat, n_lon)


def mesh_scene(folder: str, n_triangles: int = MESH_TRIANGLES, **overrides):
    """``sphere-on-floor`` with its unit sphere replaced by a sphere mesh of about
    ``n_triangles`` flat-shaded triangles, written to ``folder/sphere.obj`` and read back from
    there."""
    import tomllib

    from ..scene import load_scene
    from ..scenes import path as scene_path

    with open(scene_path("sphere-on-floor"), "rb") as fh:
        d = tomllib.load(fh)
    sphere = d["objects"][0]
    v, f = sphere_mesh(n_triangles)
    obj = os.path.join(folder, "sphere.obj")
    write_obj(obj, np.asarray(v) * sphere["radius"] + np.asarray(sphere["center"]), f)
    d["objects"][0] = {"type": "mesh", "path": obj, "shading": "flat", "material": sphere["material"]}
    for k, v in overrides.items():
        d[k] = {**d.get(k, {}), **v}
    return load_scene(d)


def _best_time(fn, repeat: int) -> tuple[float, float]:
    """Best wall and process CPU seconds of ``fn()`` over ``repeat`` calls (after one warm-up)."""
    fn()
    best_w, best_c = np.inf, np.inf
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        best_w, best_c = min(best_w, time.perf_counter() - w0), min(best_c, time.process_time() - c0)
    return best_w, best_c


def ray_rates(scene, variant: str | None, repeat: int = 3, size: int = 256, folder: str | None = None) -> list[dict]:
    """Rays per second through the scene's closest hit with its BVH, ours against Mitsuba's,
    on the same rays: ``size`` x ``size`` camera rays (closest hit: object, triangle, t and
    barycentrics; Mitsuba's ``ray_intersect_preliminary``), then from the points they hit a
    shadow ray to the centre of the light sphere, stopped short of its surface (occlusion:
    ours ``occluded``, with the BVH walk stopping at the first hit; Mitsuba's ``ray_test``)."""
    from .._core.intersect import closest_hit, occluded, offset
    from .._core.layout import layout
    from .._core.vec import V3
    from ..camera import camera_rays
    from ..scene._types import Sphere
    from ..world import flatten

    lay, world, accel = layout(scene), flatten(scene), scene.accel
    o, d = camera_rays(scene.camera, size, size)
    o = np.asarray(jnp.broadcast_to(o, d.shape).reshape(-1, 3), np.float32)
    d = np.asarray(d.reshape(-1, 3), np.float32)

    @jax.jit
    def camera(o, d):
        h = closest_hit(lay, world, accel, V3.of(o), V3.of(d), 0.0, jnp.inf)
        return h.obj, h.tri, h.t, h.u, h.v

    obj, _, t, _, _ = (np.asarray(x) for x in camera(o, d))
    light = [x for x in scene.objects if isinstance(x, Sphere) and "emission" in scene.materials[x.material].terms][0]
    c, r = np.asarray(light.center, np.float64), float(light.radius)
    hit = obj >= 0
    p = o[hit].astype(np.float64) + t[hit, None] * d[hit]
    to = c - p
    dist = np.linalg.norm(to, axis=1)
    s_d = (to / dist[:, None]).astype(np.float32)
    s_max = (dist - 1.01 * r).astype(np.float32)
    # The shadow ray's origin leaves the surface towards the light, by the one offset rule.
    s_o = np.asarray(offset(V3.of(jnp.asarray(p, jnp.float32)), V3.of(jnp.asarray(s_d))).stack(), np.float32)

    @jax.jit
    def shadow(o, d, dist):
        return occluded(lay, world, accel, V3.of(o), V3.of(d), dist)

    ours_cam = _best_time(lambda: jax.block_until_ready(camera(o, d)), repeat)
    ours_sh = _best_time(lambda: jax.block_until_ready(shadow(s_o, s_d, s_max)), repeat)
    blocked = np.asarray(shadow(s_o, s_d, s_max))
    n_tri = int(sum(int(x.faces.shape[0]) for x in scene.objects if hasattr(x, "faces")))
    rows = [{"by": "jaxgfx", "triangles": n_tri, "kind": "camera", "rays": len(o), "wall_s": ours_cam[0],
             "cpu_s": ours_cam[1], "hits": int(hit.sum())},
            {"by": "jaxgfx", "triangles": n_tri, "kind": "shadow", "rays": len(s_o), "wall_s": ours_sh[0],
             "cpu_s": ours_sh[1], "hits": int(blocked.sum())}]
    if variant and variant.startswith("llvm"):
        import drjit as dr
        import mitsuba as mi

        mscene = mitsuba_scene(scene, variant, folder)

        def rays(o, d, maxt=None):
            ray = mi.Ray3f(mi.Point3f(*(np.ascontiguousarray(o[:, k]) for k in range(3))),
                           mi.Vector3f(*(np.ascontiguousarray(d[:, k]) for k in range(3))))
            if maxt is not None:
                ray.maxt = mi.Float(np.ascontiguousarray(maxt))
            dr.eval(ray)
            return ray

        cam_rays, sh_rays = rays(o, d), rays(s_o, s_d, s_max)
        out = {}

        def m_camera():
            pi = mscene.ray_intersect_preliminary(cam_rays)
            dr.eval(pi.t, pi.prim_index, pi.shape_index, pi.prim_uv)
            dr.sync_thread()
            out["cam"] = pi

        def m_shadow():
            b = mscene.ray_test(sh_rays)
            dr.eval(b)
            dr.sync_thread()
            out["sh"] = b

        mi_cam = _best_time(m_camera, repeat)
        mi_sh = _best_time(m_shadow, repeat)
        m_hits = int(np.sum(np.isfinite(np.asarray(out["cam"].t))))
        rows += [{"by": f"mitsuba {variant}", "triangles": n_tri, "kind": "camera", "rays": len(o),
                  "wall_s": mi_cam[0], "cpu_s": mi_cam[1], "hits": m_hits},
                 {"by": f"mitsuba {variant}", "triangles": n_tri, "kind": "shadow", "rays": len(s_o),
                  "wall_s": mi_sh[0], "cpu_s": mi_sh[1], "hits": int(np.sum(np.asarray(out["sh"])))}]
    for row in rows:
        row["rays_per_s"] = row["rays"] / row["wall_s"]
        row["rays_per_cpu_s"] = row["rays"] / row["cpu_s"]
        print(f"  {row['by']:22s} {row['triangles']:7d} tris {row['kind']:6s} {row['rays']:6d} rays  "
              f"{row['rays_per_s']:.3g} rays/s  ({row['rays_per_cpu_s']:.3g} per CPU s)  hits {row['hits']}",
              flush=True)
    return rows


# ----------------------------------------------------------------------------------------------
# Ours


def ours_render(scene, spp: int, seed: int, *, batch_spp: int | None = None):
    """``(image, wall s, cpu s, compile s)`` through render_progressive (compiled batches are
    reused across calls with the same structure)."""
    from ..pathtrace import render_progressive

    sc = scene.replace_render(spp=spp)
    img, st = render_progressive(sc, key=jax.random.key(seed), progress=False,
                                 batch_spp=batch_spp if batch_spp else min(spp, 16))
    return np.asarray(img, np.float64), st["render_s"], st["render_cpu_s"], st["compile_s"]


def rmse(a, b) -> float:
    return float(np.sqrt(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2)))


def loglog_slope(x, y) -> float:
    x, y = np.log(np.asarray(x, float)), np.log(np.asarray(y, float))
    return float(np.polyfit(x, y, 1)[0])


# ----------------------------------------------------------------------------------------------
# Ablations: the same render with one part swapped for its naive version


def _ablations(scene, spp: int, repeat: int) -> list[dict]:
    from .. import pathtrace as PT
    from .. import sampling as S
    from ..pathtrace import _kernel as PTK
    from ..pathtrace import _queue as PTQ

    rows = []
    sc = scene.replace_render(spp=spp, estimator="mis")
    key = jax.random.key(11)

    def timed(fn, label):
        # A new function object each time, so that JAX traces again (and sees the swapped part)
        # instead of reusing the cached trace of the shipped version.
        t0, p0 = time.perf_counter(), time.process_time()
        c = jax.jit(lambda s, k: fn(s, k)).lower(sc, key).compile()
        comp_w, comp_c = time.perf_counter() - t0, time.process_time() - p0
        jax.block_until_ready(c(sc, key))
        best_w, best_c = np.inf, np.inf
        for _ in range(repeat):
            w0, c0 = time.perf_counter(), time.process_time()
            jax.block_until_ready(c(sc, key))
            best_w, best_c = min(best_w, time.perf_counter() - w0), min(best_c, time.process_time() - c0)
        rows.append({"variant": label, "wall_s": best_w, "cpu_s": best_c, "compile_s": comp_w,
                     "compile_cpu_s": comp_c})
        print(f"  {label:58s} wall {best_w:7.3f} s  cpu {best_c:7.3f} s  compile {comp_w:6.2f} s "
              f"(cpu {comp_c:6.2f} s)", flush=True)

    timed(PT.render_pathtrace, "work queue, hash RNG, polynomial sincos (shipped)")
    timed(PT.render_pathtrace_scan, "fixed-length scan over 8 bounces (the backward pass)")

    # Threefry: every pad's four numbers from jax.random on a key folded from the counters.
    orig_pad = S.sample_pad

    def threefry_pad(kind, *, stream, pixel_seed, sample_index, spp, pad, dtype=jnp.float32):
        def one(st, pd):
            k = jax.random.fold_in(jax.random.fold_in(jax.random.key(0), st), pd)
            return jax.random.uniform(k, (4,), dtype)

        # The queue calls this on arrays of lanes (stream and pad per lane), the scan on scalars.
        st = jnp.asarray(stream)
        pd = jnp.broadcast_to(jnp.asarray(pad, jnp.uint32), st.shape)
        u = jax.vmap(one)(st.reshape(-1), pd.reshape(-1)).reshape(*st.shape, 4)
        return u[..., 0], u[..., 1], u[..., 2], u[..., 3]

    S.sample_pad = threefry_pad
    try:
        timed(PT.render_pathtrace, "threefry instead of the hash generator")
    finally:
        S.sample_pad = orig_pad

    # The queue's prefix sum (which lanes take which items) as a log-depth associative scan.
    orig_ps = PTQ.exclusive_prefix_sum
    PTQ.exclusive_prefix_sum = lambda x: jax.lax.associative_scan(jnp.add, x) - x
    try:
        timed(PT.render_pathtrace, "prefix sum by associative_scan, not 2 matrix products")
    finally:
        PTQ.exclusive_prefix_sum = orig_ps

    # No materialised shared values: XLA recomputes them in every fused loop that reads them.
    orig_share = PTK.share
    PTK.share = lambda one, *xs: xs
    try:
        timed(PT.render_pathtrace, "shared weights/geometry recomputed per consumer loop")
    finally:
        PTK.share = orig_share

    orig_cs = S.cos_sin_2pi
    S.cos_sin_2pi = lambda u: (jnp.cos(2 * np.pi * u), jnp.sin(2 * np.pi * u))
    try:
        timed(PT.render_pathtrace, "XLA cos/sin instead of the polynomial")
    finally:
        S.cos_sin_2pi = orig_cs

    rows += _aos_vs_soa(repeat)
    return rows


def _aos_vs_soa(repeat: int) -> list[dict]:
    """The closest-hit kernel of the benchmark scene (2 spheres + the floor) for 2^15 rays over
    8 bounces, written on (3,) vectors and vmapped (arrays of shape (N, 3)) against written on
    scalar triples and vmapped (three arrays of shape (N,))."""
    n = 1 << 15
    centres = jnp.asarray([[0.0, 0, 0], [2, 3, 2]])
    radii = jnp.asarray([1.0, 0.25])

    def aos(o, d):
        oc = o - centres
        b = jnp.sum(oc * d, -1)
        c = jnp.sum(oc * oc, -1) - radii**2
        disc = b * b - c
        t = jnp.where(disc > 0, -b - jnp.sqrt(jnp.maximum(disc, 0)), jnp.inf)
        t = jnp.where(t > 1e-4, t, jnp.inf)
        k = jnp.argmin(t)
        tp = (-1 - o[1]) / d[1]
        tp = jnp.where(tp > 1e-4, tp, jnp.inf)
        tb = jnp.minimum(t[k], tp)
        p = o + jnp.where(jnp.isfinite(tb), tb, 0) * d
        nrm = jnp.where(t[k] < tp, (p - centres[k]) / radii[k], jnp.asarray([0.0, 1, 0]))
        nd = jnp.roll(d, 1) * 0.5 + nrm
        return p + 1e-4 * nrm, nd / jnp.linalg.norm(nd)

    def soa(o, d):
        (ox, oy, oz), (dx, dy, dz) = o, d
        best, nx, ny, nz = jnp.inf, 0.0, 1.0, 0.0
        for k in range(2):
            cx, cy, cz = centres[k]
            r = radii[k]
            ax, ay, az = ox - cx, oy - cy, oz - cz
            b = ax * dx + ay * dy + az * dz
            disc = b * b - (ax * ax + ay * ay + az * az - r * r)
            t = jnp.where(disc > 0, -b - jnp.sqrt(jnp.maximum(disc, 0)), jnp.inf)
            t = jnp.where(t > 1e-4, t, jnp.inf)
            take = t < best
            best = jnp.where(take, t, best)
            nx = jnp.where(take, (ax + t * dx) / r, nx)
            ny = jnp.where(take, (ay + t * dy) / r, ny)
            nz = jnp.where(take, (az + t * dz) / r, nz)
        tp = (-1 - oy) / dy
        tp = jnp.where(tp > 1e-4, tp, jnp.inf)
        take = tp < best
        best = jnp.where(take, tp, best)
        nx, ny, nz = jnp.where(take, 0.0, nx), jnp.where(take, 1.0, ny), jnp.where(take, 0.0, nz)
        tb = jnp.where(jnp.isfinite(best), best, 0)
        px, py, pz = ox + tb * dx, oy + tb * dy, oz + tb * dz
        ex, ey, ez = dz * 0.5 + nx, dx * 0.5 + ny, dy * 0.5 + nz
        inv = jax.lax.rsqrt(ex * ex + ey * ey + ez * ez)
        return (px + 1e-4 * nx, py + 1e-4 * ny, pz + 1e-4 * nz), (ex * inv, ey * inv, ez * inv)

    o = jnp.tile(jnp.asarray([0.0, 1.5, 5.0]), (n, 1))
    d = jax.random.normal(jax.random.key(0), (n, 3))
    d = d / jnp.linalg.norm(d, axis=-1, keepdims=True)

    @jax.jit
    def run_aos(o, d):
        return jax.lax.scan(lambda c, _: (jax.vmap(aos)(*c), None), (o, d), None, length=8)[0]

    @jax.jit
    def run_soa(o, d):
        return jax.lax.scan(lambda c, _: (jax.vmap(soa)(*c), None), (tuple(o.T), tuple(d.T)), None, length=8)[0]

    rows = []
    for label, f in (("intersection kernel on (N, 3) arrays (vmapped 3-vectors)", run_aos),
                     ("intersection kernel on scalar triples (structure of arrays)", run_soa)):
        jax.block_until_ready(f(o, d))
        best_w, best_c = np.inf, np.inf
        for _ in range(max(repeat, 3)):
            w0, c0 = time.perf_counter(), time.process_time()
            jax.block_until_ready(f(o, d))
            best_w, best_c = min(best_w, time.perf_counter() - w0), min(best_c, time.process_time() - c0)
        rows.append({"variant": label, "wall_s": best_w, "cpu_s": best_c})
        print(f"  {label:58s} wall {best_w:7.3f} s  cpu {best_c:7.3f} s", flush=True)
    return rows


# ----------------------------------------------------------------------------------------------
# The run


def run(*, spp_list=(1, 4, 16, 64, 256), ref_spp=8192, check_spp=2048, repeat=2,
        estimators=ESTIMATORS, use_mitsuba=True, ablations=False, first_spp=1024, mesh: int | None = None,
        ray_triangles=RAY_TRIANGLES, ray_size: int = 256) -> dict:
    """All the measurements of the module docstring; with ``mesh``, on the scene whose sphere
    is a mesh of that many triangles, after the rays-per-second table at ``ray_triangles``."""
    from ..scene import load_scene

    with tempfile.TemporaryDirectory(prefix="jaxgfx-bench-") as folder:
        if mesh is None:
            scene, name = load_scene("sphere-on-floor"), "sphere-on-floor"
        else:
            scene = mesh_scene(folder, mesh)
            n = int(scene.objects[0].faces.shape[0])
            name = f"sphere-on-floor with the sphere as a {n:,}-triangle mesh (flat normals)"
        return _run(scene, name, folder, spp_list=spp_list, ref_spp=ref_spp, check_spp=check_spp, repeat=repeat,
                    estimators=estimators, use_mitsuba=use_mitsuba, ablations=ablations, first_spp=first_spp,
                    ray_triangles=ray_triangles if mesh is not None else (), ray_size=ray_size)


def _run(scene, name, folder, *, spp_list, ref_spp, check_spp, repeat, estimators, use_mitsuba, ablations,
         first_spp, ray_triangles, ray_size) -> dict:
    r = scene.render
    out: dict = {"scene": name, "size": [r.width, r.height], "max_depth": r.max_depth, "ray_size": ray_size,
                 "machine": machine(),
                 "spp": list(spp_list), "ref_spp": ref_spp, "device": str(jax.devices()[0]),
                 "rows": [], "time": time.strftime("%Y-%m-%d %H:%M", time.gmtime())}
    try:
        out["load_average"] = [round(float(x), 2) for x in os.getloadavg()]
    except OSError:  # pragma: no cover
        pass
    variant = mitsuba_available() if use_mitsuba else None
    out["mitsuba"] = variant or "unavailable"
    print(f"mitsuba: {out['mitsuba']}", flush=True)
    if ray_triangles:
        print(f"rays per second ({ray_size}x{ray_size} camera rays and their shadow rays):", flush=True)
        out["rays"] = []
        for n in ray_triangles:
            with tempfile.TemporaryDirectory(dir=folder) as sub:
                out["rays"] += ray_rates(mesh_scene(sub, n), variant, repeat=max(repeat, 2), size=ray_size,
                                         folder=sub)

    # 1. First image: compile time against the render time of first_spp samples (MIS).
    from ..pathtrace import _render as PTR
    from ..pathtrace import render_progressive

    PTR._COMPILED.clear()
    load0 = os.getloadavg()[0]
    _, st = render_progressive(scene.replace_render(spp=first_spp), key=jax.random.key(1), progress=False,
                               batch_spp=max(1, first_spp // 8))
    w = st["render_s"]
    out["first"] = {"spp": first_spp, "compile_s": st["compile_s"], "compile_cpu_s": st["compile_cpu_s"],
                    "render_s": w, "render_cpu_s": st["render_cpu_s"],
                    "samples_per_s": first_spp * r.width * r.height / w,
                    "load_1min": [round(load0, 2), round(os.getloadavg()[0], 2)]}
    print(f"first image: compile {st['compile_s']:.2f} s (cpu {st['compile_cpu_s']:.2f}), {first_spp} spp render "
          f"{w:.2f} s (cpu {st['render_cpu_s']:.2f}) ({out['first']['samples_per_s']:.3g} samples/s), "
          f"1-min load {out['first']['load_1min']}", flush=True)

    # 2. Reference and agreement.
    mscene = None
    if variant:
        mscene = mitsuba_scene(scene, variant, folder)
        t0 = time.perf_counter()
        mitsuba_render(mscene, 1, 0)
        out["mitsuba_first_render_s"] = time.perf_counter() - t0
        ref, w, c = mitsuba_render(mscene, ref_spp, 12345)
        out["reference"] = {"by": f"mitsuba {variant}", "spp": ref_spp, "wall_s": w}
        ours_hi, w2, _, _ = ours_render(scene, check_spp, 999, batch_spp=min(check_spp, 128))
        # Two independent estimates: RMSE(ours, ref)^2 = var(ours) + var(ref) if both are unbiased;
        # each image's variance is predicted from the lower-spp RMSEs below (RMSE^2 * spp).
        out["agreement"] = {"ours_spp": check_spp, "ours_mean": float(ours_hi.mean()), "ref_mean": float(ref.mean()),
                            "mean_rel_diff": float(ours_hi.mean() / ref.mean() - 1),
                            "rmse": rmse(ours_hi, ref), "ours_wall_s": w2}
        print(f"agreement: our MIS {check_spp} spp mean {ours_hi.mean():.5f} vs Mitsuba {ref_spp} spp "
              f"{ref.mean():.5f} ({out['agreement']['mean_rel_diff']:+.2%}), RMSE {out['agreement']['rmse']:.4g}",
              flush=True)
    else:
        ref, w, _, _ = ours_render(scene.replace_render(estimator="mis"), ref_spp, 12345,
                                   batch_spp=min(ref_spp, 128))
        out["reference"] = {"by": "ours (mis)", "spp": ref_spp, "wall_s": w}

    # 3. Error against samples and seconds.
    def record(name, spp, img, wall, cpu):
        row = {"method": name, "spp": spp, "wall_s": wall, "cpu_s": cpu, "rmse": rmse(img, ref),
               "mean": float(img.mean())}
        out["rows"].append(row)
        print(f"  {name:14s} {spp:5d} spp  wall {wall:8.3f} s  cpu {cpu:8.3f} s  RMSE {row['rmse']:.4g}", flush=True)

    for est in estimators:
        sc = scene.replace_render(estimator=est)
        for spp in spp_list:
            ours_render(sc, spp, 7)  # compile / warm up this batch size
            best = None
            for rep in range(repeat):
                img, w, c, _ = ours_render(sc, spp, 100 + spp + 1000 * rep)
                if best is None or w < best[1]:
                    best = (img, w, c)
            record(est, spp, *best)
    if mscene is not None:
        for spp in spp_list:
            mitsuba_render(mscene, spp, 1)  # kernels for this size
            best = None
            for rep in range(repeat):
                img, w, c = mitsuba_render(mscene, spp, 100 + spp + 1000 * rep)
                if best is None or w < best[1]:
                    best = (img, w, c)
            record("mitsuba", spp, *best)

    # 4. Slopes and time to equal error.
    out["summary"] = summarize(out)
    if ablations:
        print("ablations (MIS, 64 spp):", flush=True)
        out["ablations"] = _ablations(scene, 64, repeat)
    return out


def summarize(out: dict) -> dict:
    rows = out["rows"]
    methods = list(dict.fromkeys(r["method"] for r in rows))
    summ = {}
    mi = {r["spp"]: r for r in rows if r["method"] == "mitsuba"}
    for m in methods:
        rs = sorted((r for r in rows if r["method"] == m), key=lambda r: r["spp"])
        s = {"slope_spp": loglog_slope([r["spp"] for r in rs], [r["rmse"] for r in rs]),
             "slope_s": loglog_slope([r["wall_s"] for r in rs], [r["rmse"] for r in rs])}
        # Inverse efficiency RMSE^2 * t at the counts where per-call overheads are small.
        big = [r for r in rs if r["spp"] >= 16] or rs
        s["rmse2_t"] = float(np.median([r["rmse"] ** 2 * r["wall_s"] for r in big]))
        s["rmse2_cpu"] = float(np.median([r["rmse"] ** 2 * r["cpu_s"] for r in big]))
        if mi:
            ratios = [(r["rmse"] ** 2 * r["wall_s"]) / (mi[r["spp"]]["rmse"] ** 2 * mi[r["spp"]]["wall_s"])
                      for r in big if r["spp"] in mi]
            ratios_c = [(r["rmse"] ** 2 * r["cpu_s"]) / (mi[r["spp"]]["rmse"] ** 2 * mi[r["spp"]]["cpu_s"])
                        for r in big if r["spp"] in mi]
            s["time_to_equal_error_vs_mitsuba"] = float(np.median(ratios))
            s["cpu_to_equal_error_vs_mitsuba"] = float(np.median(ratios_c))
            s["time_per_sample_vs_mitsuba"] = float(np.median([r["wall_s"] / mi[r["spp"]]["wall_s"]
                                                                for r in big if r["spp"] in mi]))
        summ[m] = s
    return summ


# ----------------------------------------------------------------------------------------------
# Reporting


SECTION = "Path tracer"
TARGET_VS_MITSUBA = 2.0  # time to equal error, MIS against Mitsuba
MESH_SECTION = "Path tracer on a mesh"


def rays_table(rows: list[dict]) -> list[str]:
    """The rays-per-second rows as a Markdown table, with ours relative to Mitsuba's."""
    lines = ["| triangles | kind | by | rays | seconds | CPU s | rays/s | rays per CPU s | ours / Mitsuba (wall) "
             "| ours / Mitsuba (CPU) |", "|---:|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    peer = {(r["triangles"], r["kind"]): r for r in rows if r["by"].startswith("mitsuba")}
    for r in rows:
        m = peer.get((r["triangles"], r["kind"]))
        ratio = ratio_c = ""
        if m is not None and not r["by"].startswith("mitsuba"):
            ratio = f"{r['rays_per_s'] / m['rays_per_s']:.3f}"
            ratio_c = f"{r['rays_per_cpu_s'] / m['rays_per_cpu_s']:.3f}"
        lines.append(f"| {r['triangles']:,} | {r['kind']} | {r['by']} | {r['rays']} | {r['wall_s']:.4f} | "
                     f"{r['cpu_s']:.4f} | {r['rays_per_s']:.3g} | {r['rays_per_cpu_s']:.3g} | {ratio} | {ratio_c} |")
    return lines


def _load_note(load) -> str:
    """A warning after the load average where other jobs shared the cores during the run."""
    try:
        busy = float(load[0]) > 0.75 * (os.cpu_count() or 1)
    except (TypeError, ValueError, IndexError):
        return ""
    return (" (the cores were shared with other jobs: absolute seconds are inflated, ratios "
            "measured in the same run much less)") if busy else ""


def markdown(out: dict, plot_name: str | None, *, section: str = SECTION, command: str = "jaxgfx bench pathtrace") -> str:
    s = out["summary"]
    lines = [f"## {section}", ""]
    if "rays" in out:
        lines.append(f"Rays per second through the BVH (`{command}`, same run): {out.get('ray_size', 256)}² camera "
                     "rays of the benchmark camera (closest hit: object, triangle, t, barycentrics; Mitsuba's "
                     "`ray_intersect_preliminary`), then one shadow ray from each point they hit to the light "
                     "sphere, stopped short of it (occlusion: any hit; Mitsuba's `ray_test`). Same rays for "
                     "both; the scene holds the floor and the light sphere too. Best of the repeats, "
                     "compiled programs and Dr.Jit kernels reused.")
        lines.append("")
        lines += rays_table(out["rays"])
        lines.append("")
    lines.append(f"`{command}` on `{out['scene']}` ({out['size'][0]}x{out['size'][1]}, box filter, "
                 f"max_depth {out['max_depth']}); reference: {out['reference']['by']} at "
                 f"{out['reference']['spp']} spp. Mitsuba: {out['mitsuba']}. Measured {out['time']} UTC on "
                 f"{out['device']} ({out.get('machine', '?')}), load average {out.get('load_average', '?')}"
                 f"{_load_note(out.get('load_average'))}.")
    lines.append("")
    if "agreement" in out:
        a = out["agreement"]
        lines.append(f"Agreement: our MIS image at {a['ours_spp']} spp has mean {a['ours_mean']:.5f}, Mitsuba's "
                     f"{a['ref_mean']:.5f} ({a['mean_rel_diff']:+.2%}); RMSE between the two images "
                     f"{a['rmse']:.4g}.")
        lines.append("")
    f = out["first"]
    cpu = (f" (process CPU: compile {f['compile_cpu_s']:.2f} s, render {f['render_cpu_s']:.2f} s; "
           f"1-minute load {f['load_1min'][0]} before, {f['load_1min'][1]} after)") if "compile_cpu_s" in f else ""
    lines.append(f"First image: compile {f['compile_s']:.2f} s; {f['spp']} spp then render in {f['render_s']:.2f} s "
                 f"({f['samples_per_s']:.3g} pixel samples/s, MIS){cpu}.")
    lines.append("")
    lines.append("| method | spp | seconds | CPU s | RMSE |")
    lines.append("|---|---:|---:|---:|---:|")
    for r in out["rows"]:
        lines.append(f"| {r['method']} | {r['spp']} | {r['wall_s']:.3f} | {r['cpu_s']:.3f} | {r['rmse']:.4g} |")
    lines.append("")
    has_mi = any("time_to_equal_error_vs_mitsuba" in v for v in s.values())
    head = "| method | slope vs spp | slope vs s | RMSE² · s |"
    if has_mi:
        head += " time to equal error / Mitsuba | CPU to equal error / Mitsuba | time per sample / Mitsuba |"
    lines.append(head)
    lines.append("|---|---:|---:|---:|" + ("---:|---:|---:|" if has_mi else ""))
    for m, v in s.items():
        row = f"| {m} | {v['slope_spp']:.2f} | {v['slope_s']:.2f} | {v['rmse2_t']:.3g} |"
        if has_mi:
            row += (f" {v.get('time_to_equal_error_vs_mitsuba', float('nan')):.2f} |"
                    f" {v.get('cpu_to_equal_error_vs_mitsuba', float('nan')):.2f} |"
                    f" {v.get('time_per_sample_vs_mitsuba', float('nan')):.2f} |")
        lines.append(row)
    lines.append("")
    lines.append("Time to equal error: an unbiased estimator's RMSE² · t is constant, so the ratio of "
                 "RMSE² · t (median over 16 spp and up) is the ratio of the times both need for the same error.")
    mis = s.get("mis", {})
    if "time_to_equal_error_vs_mitsuba" in mis:
        ratio, ratio_c = mis["time_to_equal_error_vs_mitsuba"], mis["cpu_to_equal_error_vs_mitsuba"]
        verdict = "met" if ratio <= TARGET_VS_MITSUBA else "**not met**"
        lines.append("")
        lines.append(f"Target: MIS at most {TARGET_VS_MITSUBA:g}x Mitsuba's time to equal error. Measured "
                     f"{ratio:.3g}x in wall time ({ratio_c:.3g}x in process CPU time): {verdict}.")
    if "ablations" in out:
        lines.append("")
        lines.append("Ablations (MIS, 64 spp, same run): one part swapped for its naive version.")
        lines.append("")
        lines.append("| variant | seconds | CPU s | compile s | compile CPU s |")
        lines.append("|---|---:|---:|---:|---:|")
        for r in out["ablations"]:
            comp = (f" {r['compile_s']:.2f} | {r['compile_cpu_s']:.2f} |" if "compile_s" in r else " | |")
            lines.append(f"| {r['variant']} | {r['wall_s']:.3f} | {r['cpu_s']:.3f} |{comp}")
    if plot_name:
        lines.append("")
        lines.append(f"![RMSE against samples and seconds](img/{plot_name})")
    lines.append("")
    return "\n".join(lines)


def plot(out: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    methods = list(dict.fromkeys(r["method"] for r in out["rows"]))
    for m in methods:
        rs = sorted((r for r in out["rows"] if r["method"] == m), key=lambda r: r["spp"])
        style = dict(marker="o", ms=3, lw=1.5 if m in ("mis", "mitsuba") else 1, ls="--" if m == "mitsuba" else "-")
        axes[0].loglog([r["spp"] for r in rs], [r["rmse"] for r in rs], label=m, **style)
        axes[1].loglog([r["wall_s"] for r in rs], [r["rmse"] for r in rs], label=m, **style)
    axes[0].set_xlabel("samples per pixel")
    axes[1].set_xlabel("seconds")
    for ax in axes:
        ax.set_ylabel("RMSE")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{out['scene']}: error against samples and time (reference {out['reference']['by']})", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def replace_section(md_path: str, section: str, heading: str = SECTION) -> None:
    """Replace the ``## heading`` section of ``md_path`` (create the file if absent)."""
    p = Path(md_path)
    text = p.read_text() if p.exists() else "# Benchmarks\n\n"
    m = re.search(rf"^## {re.escape(heading)}\n", text, re.M)
    start = m.start() if m else -1
    if start < 0:
        text = text.rstrip() + "\n\n" + section
    else:
        nxt = text.find("\n## ", start + 1)
        text = text[:start] + section.rstrip() + "\n" + ("\n" + text[nxt + 1:] if nxt >= 0 else "")
    p.write_text(text)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="jaxgfx bench pathtrace", description=__doc__.split("\n")[0])
    ap.add_argument("--spp", default="1,4,16,64,256", help="comma-separated sample counts")
    ap.add_argument("--ref-spp", type=int, default=8192)
    ap.add_argument("--check-spp", type=int, default=2048, help="our MIS image compared with the reference")
    ap.add_argument("--first-spp", type=int, default=1024, help="render time compared with the compile time")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--estimators", default=",".join(ESTIMATORS))
    ap.add_argument("--no-mitsuba", action="store_true")
    ap.add_argument("--ablations", action="store_true")
    ap.add_argument("--quick", action="store_true", help="spp 1,4,16,64; reference 2048; repeat 1")
    ap.add_argument("--mesh", type=int, nargs="?", const=MESH_TRIANGLES, metavar="TRIANGLES",
                    help=f"the sphere as a flat-shaded mesh of about this many triangles (default "
                         f"{MESH_TRIANGLES}), after a table of rays per second through the BVH")
    ap.add_argument("--ray-triangles", default=",".join(str(n) for n in RAY_TRIANGLES),
                    help="with --mesh: the mesh sizes of the rays-per-second table ('' for none)")
    ap.add_argument("--ray-size", type=int, default=256, help="with --mesh: camera rays per side")
    ap.add_argument("--md", help="markdown file whose '## Path tracer' section ('## Path tracer on a mesh' "
                                 "with --mesh) is replaced")
    ap.add_argument("--plot", help="PNG of RMSE against spp and seconds")
    ap.add_argument("--json", help="write all numbers as JSON")
    ap.add_argument("--from-json", help="measure nothing: write --md / --plot from a --json file of a run")
    a = ap.parse_args(argv)
    spp = [int(x) for x in a.spp.split(",")]
    ref_spp, check_spp, repeat = a.ref_spp, a.check_spp, a.repeat
    if a.quick:
        spp, ref_spp, check_spp, repeat = [1, 4, 16, 64], 2048, 512, 1
    ests = tuple(e for e in a.estimators.split(",") if e)
    bad = [e for e in ests if e not in ESTIMATORS]
    if bad:
        ap.error(f"--estimators: unknown {bad}; choose from {ESTIMATORS}")
    if a.from_json:
        out = json.loads(Path(a.from_json).read_text())
        out.setdefault("machine", machine())  # a file without it: this machine, which must be the one it ran on
        section = MESH_SECTION if "rays" in out else SECTION
        if a.plot:
            plot(out, a.plot)
        if a.md:
            replace_section(a.md, markdown(out, Path(a.plot).name if a.plot else None, section=section,
                                           command=out.get("command", "jaxgfx bench pathtrace")), section)
            print(f"wrote the {section} section of {a.md}")
        return 0
    if a.mesh is not None and a.mesh < 20:
        ap.error(f"--mesh: expected at least 20 triangles, got {a.mesh}")
    try:
        ray_tris = tuple(int(x) for x in a.ray_triangles.split(",") if x.strip())
    except ValueError:
        ap.error(f"--ray-triangles: expected comma-separated integers, got {a.ray_triangles!r}")
    if a.ray_size < 1:
        ap.error(f"--ray-size: expected a positive integer, got {a.ray_size}")
    out = run(spp_list=spp, ref_spp=ref_spp, check_spp=check_spp, repeat=repeat, estimators=ests,
              use_mitsuba=not a.no_mitsuba, ablations=a.ablations, first_spp=a.first_spp, mesh=a.mesh,
              ray_triangles=ray_tris, ray_size=a.ray_size)
    args = list(argv if argv is not None else sys.argv[3:])
    if "--json" in args:  # where the numbers were saved is no part of how they were measured
        i = args.index("--json")
        del args[i:i + 2]
    out["command"] = " ".join(["jaxgfx bench pathtrace", *args])
    print(json.dumps(out["summary"], indent=1))
    if a.plot:
        plot(out, a.plot)
        print(f"wrote {a.plot}")
    if a.md:
        section = SECTION if a.mesh is None else MESH_SECTION
        replace_section(a.md, markdown(out, Path(a.plot).name if a.plot else None, section=section,
                                       command=out["command"]), section)
        print(f"wrote the {section} section of {a.md}")
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))
    return 0

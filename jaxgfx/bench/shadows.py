"""``jaxgfx bench shadows``: shadow-map error and time against exact shadow rays.

Scene: a unit sphere loaded as a mesh (icosphere) resting on a floor mesh, one shadow-casting
light. Both shadow terms are evaluated at the *same* visible points (the camera's primary hits
on those triangles) so that the table measures the shadow map's error, not tessellation or
primary visibility:

- exact: the ray tracer's shadow rays (:func:`jaxgfx.raytrace.shadow_rays` through the BVH),
- shadow map: :func:`jaxgfx.shadows.shadow_visibility` (depth pass with the raster method's
  rasterizer, then the lookup) for each map size and PCF width.

Reported per row: the fraction of visible pixels whose shadow terms differ by more than 0.05,
and the run time (compile excluded, best of ``--repeat``) as a ratio to the exact shadow rays
measured in the same run.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["main", "bench_scene", "measure"]


def bench_scene(*, light: str, level: int, width: int, floor: float = 4.0, floor_cells: int = 2):
    """The icosphere of ``level`` on a floor mesh of half-extent ``floor`` (``floor_cells``
    quads a side): ``(scene, positions, faces)``, the last two all triangles in one array."""
    from ..geometry import icosphere, plane_mesh
    from ..scene import load_scene

    v, f = icosphere(level)
    fv, ff = plane_mesh(floor, floor_cells)
    fv = fv[:, [0, 2, 1]].copy()
    fv[:, 1] = -1.0
    if light == "directional":
        lt = {"type": "directional", "direction": [-0.5, -1.0, -0.35], "color": [1, 1, 1], "cast_shadows": True}
    else:
        lt = {"type": "point", "position": [2.5, 4.0, 3.0], "color": [1, 1, 1], "cast_shadows": True}
    d = {"render": {"method": "raster", "width": width, "height": width},
         "camera": {"position": [0, 1.2, 4.5], "target": [0, -0.3, 0], "up": [0, 1, 0], "fov_y": 50},
         "lights": [lt], "materials": {"m": {"diffuse": [0.8, 0.8, 0.8]}},
         "objects": [{"type": "mesh", "vertices": v.tolist(), "faces": f.tolist(), "material": "m"},
                     {"type": "mesh", "vertices": fv.tolist(), "faces": ff.tolist(), "material": "m"}]}
    scene = load_scene(d)
    positions = jnp.asarray(np.concatenate([v, fv]), jnp.float32)
    faces = jnp.asarray(np.concatenate([f, ff + len(v)]), jnp.int32)
    return scene, positions, faces


def _surface(scene, o, d):
    """Primary hits of the rays ``(o, d)`` (any leading shape) through the tracers' core:
    ``(points, unit normals faced towards the camera, hit mask)``."""
    from .._core.intersect import closest_hit, facing, geometric_normal
    from .._core.layout import layout
    from .._core.vec import V3
    from ..world import flatten

    lay, world = layout(scene), flatten(scene)
    o3, d3 = V3.of(o), V3.of(d)
    h = closest_hit(lay, world, scene.accel, o3, d3, 0.0, jnp.inf)
    found = h.obj >= 0
    p = o3 + d3.scale(jnp.where(found, h.t, 0.0))  # double where: t = inf on a miss
    return p.stack(), facing(geometric_normal(lay, world, h, p), d3).stack(), found


def _primary(scene):
    from ..camera import camera_rays

    r = scene.render
    o, d = camera_rays(scene.camera, r.height, r.width)
    return jax.jit(lambda o, d: _surface(scene, o, d))(o, d)


def _exact_fn(scene):
    from .._core.layout import layout
    from .._core.vec import V3
    from ..raytrace import shadow_rays
    from ..world import flatten

    light = scene.lights[0]

    @jax.jit
    def exact(points, normals):
        return shadow_rays(scene, layout(scene), flatten(scene), light, V3.of(points), V3.of(normals))

    return exact


def _timed(fn, *args, repeat: int):
    out = jax.block_until_ready(fn(*args))  # compile + first run
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t)
    return out, best


def measure(*, light: str, sizes, pcfs, width: int, level: int, repeat: int, smooth: bool = False,
            on_row=None):
    """Rows ``(size, pcf, frac_differ, seconds, ratio_to_exact)`` plus the exact time."""
    from ..shadows import shadow_visibility

    scene, positions, faces = bench_scene(light=light, level=level, width=width)
    points, normals, hit = _primary(scene)
    exact, t_exact = _timed(_exact_fn(scene), points, normals, repeat=repeat)
    exact, hit = np.asarray(exact), np.asarray(hit)
    rows = []
    for size in sizes:
        for pcf in pcfs:
            sc = scene.replace_render(shadow_map_size=size, pcf=pcf, smooth_shadows=smooth)
            fn = jax.jit(lambda s, p, n: shadow_visibility(s, positions, faces, p, n)[0])
            vis, t = _timed(fn, sc, points, normals, repeat=repeat)
            diff = np.abs(np.asarray(vis) - exact)[hit]
            rows.append((size, pcf, float(np.mean(diff > 0.05)), t, t / t_exact))
            if on_row is not None:
                on_row(rows[-1], t_exact, int(hit.sum()))
    return rows, t_exact, int(hit.sum())


def footprints(name: str, size: int):
    """Texel footprint / pixel footprint on the visible surfaces of a built-in scene: how many
    pixels one shadow-map texel covers (percentiles 50, 95, 99 over visible pixels and lights)."""
    from ..camera import camera_rays
    from ..scene import load_scene
    from ..shadows import ShadowMap, casts_shadows, cube_faces, fit_directional, texel_footprint
    from ..tessellate import scene_triangles

    scene = load_scene(name)
    r = scene.render
    o, d = camera_rays(scene.camera, r.height, r.width)
    p, n, hit = _surface(scene, o, d)
    ok = np.asarray(hit)
    t = jnp.linalg.norm(p - o, axis=-1)
    # Pixel footprint: side of the pixel's square at distance t, stretched by 1/|cos| on the surface.
    ry = np.tan(np.deg2rad(float(scene.camera.fov_y)) / 2)
    pixel = t * (2 * ry / r.height) / jnp.sqrt(jnp.maximum(jnp.abs(jnp.sum(n * d, -1)), 1e-3))
    positions, _, faces, _ = scene_triangles(scene)
    ratios = []
    for light in scene.lights:
        if not casts_shadows(light):
            continue
        if hasattr(light, "position"):
            views, projs = cube_faces(light.position, positions[faces])
            sm = ShadowMap(views, projs, jnp.zeros((6, size, size), jnp.int32), positions[faces[:1]],
                           jnp.zeros((1, 3), jnp.int32), light.position, kind="point")
        else:
            view, proj, eye = fit_directional(light.direction, positions, size=size,
                                              receivers=p.reshape(-1, 3), receiver_mask=hit.reshape(-1))
            sm = ShadowMap(view[None], proj[None], jnp.zeros((1, size, size), jnp.int32), positions[faces[:1]],
                           jnp.zeros((1, 3), jnp.int32), eye, kind="directional")
        tex = jax.vmap(jax.vmap(texel_footprint, (None, 0, 0)), (None, 0, 0))(sm, p, n)
        ratios.append(np.asarray(tex / pixel)[ok])
    q = np.percentile(np.concatenate(ratios), [50, 95, 99])
    return q


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="jaxgfx bench shadows", description=__doc__.split("\n")[0])
    ap.add_argument("--light", choices=["directional", "point"], default="directional")
    ap.add_argument("--sizes", type=int, nargs="+", default=[256, 512, 1024, 2048, 4096])
    ap.add_argument("--pcf", type=int, nargs="+", default=[1, 3, 5, 7])
    ap.add_argument("--width", type=int, default=128, help="image width = height (default 128)")
    ap.add_argument("--level", type=int, default=3, help="icosphere level of the sphere mesh")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--smooth", action="store_true", help="smooth (differentiable) shadows")
    ap.add_argument("--footprint", nargs="*", metavar="SCENE",
                    help="instead: texel/pixel footprint ratios of built-in scenes at --sizes")
    args = ap.parse_args(argv)
    if args.footprint is not None:
        print("| scene | map size | texel / pixel footprint: median | 95th percentile | 99th percentile |")
        print("| --- | ---: | ---: | ---: | ---: |")
        for name in args.footprint or ["default", "cornell"]:
            for size in args.sizes:
                q = footprints(name, size)
                print(f"| {name} | {size} | {q[0]:.2f} | {q[1]:.2f} | {q[2]:.2f} |", flush=True)
        return 0
    def header(t_exact, n):
        print(f"# {args.light} light, {args.width}x{args.width} image ({n} visible pixels), icosphere level "
              f"{args.level}, {'smooth' if args.smooth else 'hard'} comparisons, device {jax.devices()[0].platform}")
        print(f"# exact shadow rays (BVH): {t_exact * 1e3:.1f} ms")
        print("| map size | PCF | pixels differing > 0.05 | time (ms) | time / exact rays |")
        print("| ---: | ---: | ---: | ---: | ---: |", flush=True)

    def on_row(row, t_exact, n):
        if not printed:
            header(t_exact, n)
            printed.append(True)
        size, pcf, frac, t, ratio = row
        print(f"| {size} | {pcf} | {100 * frac:.2f}% | {t * 1e3:.1f} | {ratio:.2f} |", flush=True)

    printed: list = []
    measure(light=args.light, sizes=args.sizes, pcfs=args.pcf, width=args.width, level=args.level,
            repeat=args.repeat, smooth=args.smooth, on_row=on_row)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

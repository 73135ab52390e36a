"""Many cameras at once, for docs/cameras.md: ``python -m tools.docs_figures.cameras [--views N]``;
``--fit`` instead recovers ``camera.fx`` and ``camera.cx`` from an image with ``jaxgfx.fit``.

Renders one scene from ``views`` cameras on a circle, with intrinsics (an off-centre principal
point), two ways in the same run: ``jaxgfx.render_views`` (one vmapped program) and a loop of
``jaxgfx.render`` (one program, called once per camera). Each is timed on its first call
(compiling included) and then as the median of ``repeat`` calls, interleaved, so that a
neighbour slowing the shared machine slows both. Prints one JSON object per method.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import time

import equinox as eqx
import jax
import numpy as np

import jaxgfx
from jaxgfx.camera import camera_from_table


def scene_and_cameras(method: str, views: int, size: int):
    scene = jaxgfx.load_scene({
        "render": {"method": method, "width": size, "height": size, "spp": 4, "max_depth": 3},
        "camera": {"position": [0, 1, 3.5], "target": [0, 0, 0], "fov_y": 40.0},
        "lights": [{"type": "point", "position": [2, 3, 2]}],
        "materials": {"ball": {"diffuse": [0.7, 0.4, 0.2], "specular": [0.3, 0.3, 0.3], "shininess": 30},
                      "floor": {"diffuse": [0.6, 0.6, 0.6]}},
        "objects": [{"type": "sphere", "center": [0, 0, 0], "radius": 0.8, "material": "ball"},
                    {"type": "plane", "point": [0, -0.8, 0], "normal": [0, 1, 0], "material": "floor"}],
    })
    f = 1.2 * size
    cams = []
    for a in 2 * np.pi * np.arange(views) / views:
        table = {"position": [3.5 * np.sin(a), 1.0, 3.5 * np.cos(a)], "target": [0, 0, 0],
                 "fx": f, "fy": f, "cx": 0.45 * size, "cy": 0.55 * size}
        cams.append(camera_from_table(table))
    return scene, cams


def timed(fn):
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    return time.perf_counter() - t0


def fit_intrinsics() -> dict:
    """Render a lit sphere through a camera with intrinsics, then fit ``fx`` and ``cx`` back
    from a start 10 % and 1 px off (Levenberg-Marquardt through the ray tracer)."""
    truth = jaxgfx.load_scene({
        "render": {"method": "raytrace", "width": 32, "height": 24},
        "camera": {"position": [0, 0, 3.5], "target": [0, 0, 0], "fx": 30.0, "fy": 28.0, "cx": 14.0, "cy": 12.5},
        "lights": [{"type": "point", "position": [2, 3, 3]}],
        "materials": {"m": {"diffuse": [0.7, 0.4, 0.2], "specular": [0.3, 0.3, 0.3], "shininess": 10}},
        "objects": [{"type": "sphere", "center": [0, 0, 0], "radius": 1.0, "material": "m"}],
    })
    res = jaxgfx.fit(truth, jaxgfx.render(truth), {"camera.fx": 33.0, "camera.cx": 15.0})
    return {"converged": bool(res.converged), "fx": float(res.values["camera.fx"]),
            "cx": float(res.values["camera.cx"]), "truth": {"fx": 30.0, "cx": 14.0}, "steps": res.steps,
            "seconds": round(res.seconds, 1), "nproc": os.cpu_count(), "load": os.getloadavg()[0]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--size", type=int, default=48)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--methods", default="raytrace,raster")
    ap.add_argument("--fit", action="store_true", help="fit fx and cx instead of timing views")
    args = ap.parse_args()
    if args.fit:
        print(json.dumps(fit_intrinsics()))
        return
    for method in args.methods.split(","):
        scene, cams = scene_and_cameras(method, args.views, args.size)
        scenes = [eqx.tree_at(lambda s: s.camera, scene, c) for c in cams]
        together = functools.partial(jaxgfx.render_views, scene, cams)

        def one_by_one(scenes=scenes):
            return [jaxgfx.render(s) for s in scenes]

        first = {"render_views": timed(together), "render loop": timed(one_by_one)}
        runs = {"render_views": [], "render loop": []}
        for _ in range(args.repeat):
            runs["render_views"].append(timed(together))
            runs["render loop"].append(timed(one_by_one))
        diff = float(np.max(np.abs(np.asarray(together()) - np.stack([np.asarray(x) for x in one_by_one()]))))
        med = {k: float(np.median(v)) for k, v in runs.items()}
        print(json.dumps({
            "method": method, "views": args.views, "size": args.size, "spp": 4,
            "first_call_s": {k: round(v, 2) for k, v in first.items()},
            "median_s": {k: round(v, 3) for k, v in med.items()},
            "loop_over_views_ratio": round(med["render loop"] / med["render_views"], 2),
            "max_abs_difference": diff, "nproc": os.cpu_count(), "load": os.getloadavg()[0],
        }))


if __name__ == "__main__":
    main()

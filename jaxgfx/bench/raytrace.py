"""``jaxgfx bench raytrace``: rays per second and compile time of the Whitted ray tracer.

Cases: the built-in ``default`` scene at 256x256, and a 10k+ triangle mesh (a bumpy icosphere)
at 256x256 through the BVH, with brute force over all triangles measured in the same run as the
peer (so the BVH's speed-up is a ratio, not a machine-dependent number).
"""

from __future__ import annotations

import argparse
import time

import equinox as eqx
import jax
import numpy as np


def _time(scene, repeats: int):
    from ..render import _render_jit

    key = jax.random.key(0)
    t0 = time.perf_counter()
    compiled = _render_jit.lower(scene, key).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(scene, key))  # warm-up
    best, best_cpu = np.inf, np.inf
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(compiled(scene, key))
        best, best_cpu = min(best, time.perf_counter() - t0), min(best_cpu, time.process_time() - c0)
    return compile_s, best, best_cpu


def bumpy_mesh_scene(level: int = 5, size: int = 256) -> dict:
    from ..geometry.mesh import icosphere

    v, f = icosphere(level)
    v = np.asarray(v, np.float64)
    # Deterministic bumps so the mesh is not a sphere the BVH could exploit trivially.
    r = 1 + 0.08 * np.sin(7 * v[:, 0]) * np.sin(5 * v[:, 1] + 1) * np.cos(6 * v[:, 2])
    v = v * r[:, None]
    return {
        "render": {"method": "raytrace", "width": size, "height": size},
        "camera": {"position": [0, 0.5, 3.2], "target": [0, 0, 0], "fov_y": 40.0},
        "lights": [{"type": "point", "position": [3, 4, 3], "cast_shadows": True},
                   {"type": "ambient", "color": [0.1, 0.1, 0.1]}],
        "materials": {"clay": {"ambient": [0.6, 0.5, 0.4], "diffuse": [0.6, 0.5, 0.4],
                               "specular": [0.3, 0.3, 0.3], "shininess": 20.0}},
        "objects": [{"type": "mesh", "vertices": v.tolist(), "faces": np.asarray(f).tolist(), "material": "clay"}],
    }


def run(size: int = 256, repeats: int = 3, level: int = 5, brute: bool = True) -> list[dict]:
    from ..scene import load_scene

    rows = []
    s = load_scene("default", overrides={"render": {"width": size, "height": size}})
    c, t, cpu = _time(s, repeats)
    rows.append({"case": f"default {size}x{size}", "triangles": 0, "compile_s": c, "render_s": t, "cpu_s": cpu,
                 "rays_per_s": size * size / t})
    s = load_scene(bumpy_mesh_scene(level, size))
    n_tri = int(s.objects[0].faces.shape[0])
    c, t, cpu = _time(s, repeats)
    rows.append({"case": f"mesh {size}x{size}, BVH", "triangles": n_tri, "compile_s": c, "render_s": t, "cpu_s": cpu,
                 "rays_per_s": size * size / t})
    if brute:
        # The peer tests every ray against every triangle; at full size that takes minutes, so it
        # renders a 1/16-size image and the two are compared in rays per second.
        small = max(size // 16, 8)
        s_brute = load_scene(bumpy_mesh_scene(level, small))
        s_brute = eqx.tree_at(lambda z: z.accel, s_brute, None, is_leaf=lambda x: x is None)
        c, t_b, cpu = _time(s_brute, 1)
        rate = small * small / t_b
        rows.append({"case": f"mesh {small}x{small}, brute force (peer)", "triangles": n_tri,
                     "compile_s": c, "render_s": t_b, "cpu_s": cpu, "rays_per_s": rate,
                     "ratio": (size * size / t) / rate})
    return rows


def table(rows: list[dict]) -> str:
    out = ["| case | triangles | compile (s) | render (s) | render CPU (s) | camera rays/s | "
           "camera rays per CPU s | BVH speed-up |",
           "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        ratio = f"{r['ratio']:.1f}x" if "ratio" in r else ""
        pixels = r["rays_per_s"] * r["render_s"]
        out.append(f"| {r['case']} | {r['triangles']} | {r['compile_s']:.2f} | {r['render_s']:.3f} | "
                   f"{r['cpu_s']:.3f} | {r['rays_per_s']:.3g} | {pixels / r['cpu_s']:.3g} | {ratio} |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="jaxgfx bench raytrace", description=__doc__)
    p.add_argument("--size", type=int, default=256)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--level", type=int, default=5, help="icosphere level of the mesh (5: 20480 triangles)")
    p.add_argument("--no-brute", action="store_true", help="skip the brute-force peer")
    p.add_argument("--out", help="also write the Markdown table to this file")
    a = p.parse_args(argv)
    rows = run(a.size, a.repeats, a.level, brute=not a.no_brute)
    text = table(rows)
    print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}); each camera ray also "
          "casts one shadow ray per shadow-casting light at a hit")
    print(text)
    if a.out:
        with open(a.out, "w") as fh:
            fh.write(text + "\n")
    return 0

"""``jaxgfx bench soft``: the soft rasterizer, forward plus backward, and its sigma -> 0 limit.

    jaxgfx bench soft              # 10k triangles at 256x256: render_soft and soft_silhouette,
                                   # forward + backward (gradient w.r.t. all vertex positions)
    jaxgfx bench soft --forward    # also forward mode: one jax.jvp (a Jacobian column, what
                                   # Gauss-Newton / Levenberg-Marquardt need per parameter)
    jaxgfx bench soft --iou-table  # IoU of the 0.5 level set of the silhouette with the hard
                                   # coverage, per sigma

Reference point (no PyTorch here to run it in the same session): PyTorch3D's CPU rasterizer,
K = 10 faces per pixel, takes 5.4 s hard and 22.7 s soft forward plus backward for this size on
a machine like this one (figures from the issue).
"""

from __future__ import annotations

import argparse
import os
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .raster import SIZES, _median_time, _table, bumpy_sphere, mesh_scene


def bench_fwd_bwd(size: int, repeats: int, sigma: float, gamma: float, forward: bool = False) -> list[dict]:
    from ..raster import rasterize, vertex_stage, view_projection
    from ..scene import load_scene
    from ..soft import render_soft, soft_silhouette

    v, f = bumpy_sphere(*SIZES["10k"])
    d = mesh_scene(v, f, size)
    d["render"].update(method="soft", sigma=sigma, gamma=gamma)
    scene = load_scene(d)
    weights = jnp.asarray(np.random.default_rng(0).uniform(size=(size, size, 3)), jnp.float32)
    verts = scene.objects[0].vertices

    def colour_loss(vv):
        return jnp.sum(render_soft(scene.with_value("objects[0].vertices", vv)) * weights)

    clip_of = lambda vv: vertex_stage(vv, view_projection(scene))  # noqa: E731
    faces = jnp.asarray(f)

    def silhouette_loss(vv):
        return jnp.sum(soft_silhouette(clip_of(vv), faces, height=size, width=size, sigma=sigma) * weights[..., 0])

    def hard_loss(vv):  # hard rasterizer + interpolation, for scale (gradients of interiors only)
        fr = rasterize(clip_of(vv), faces, height=size, width=size)
        return jnp.sum(fr.bary * weights)

    def colour_jvp(vv):  # one directional derivative in forward mode (mode="forward")
        return jax.jvp(lambda x: jnp.sum(render_soft(scene.with_value("objects[0].vertices", x),
                                                     mode="forward") * weights), (vv,), (tangent,))

    tangent = jnp.asarray(np.random.default_rng(1).normal(size=verts.shape), verts.dtype)
    cases = [("render_soft (Phong, softmax blend)", jax.value_and_grad(colour_loss)),
             ("soft_silhouette", jax.value_and_grad(silhouette_loss)),
             ("rasterize (hard)", jax.value_and_grad(hard_loss))]
    if forward:
        cases.insert(1, ("render_soft, forward mode (one jvp)", colour_jvp))
    rows = []
    for name, fn in cases:
        g = eqx.filter_jit(fn)
        t0 = time.perf_counter()
        jax.block_until_ready(g(verts))
        compile_s = time.perf_counter() - t0
        t = _median_time(lambda g=g: g(verts), repeats)
        rows.append(dict(what=name, faces=len(f), size=f"{size}x{size}", fwd_bwd_s=t, compile_s=compile_s,
                         vs_pytorch3d_soft=22.7 / t, load=os.getloadavg()[0]))
    return rows


def bench_iou(size: int = 128, sigmas=(1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-9)) -> list[dict]:
    from ..raster import rasterize, vertex_stage, view_projection
    from ..scene import load_scene
    from ..soft import soft_silhouette

    v, f = bumpy_sphere(*SIZES["10k"])
    scene = load_scene(mesh_scene(v, f, size))
    clip = vertex_stage(scene.objects[0].vertices, view_projection(scene))
    faces = jnp.asarray(f)
    hard = np.asarray(rasterize(clip, faces, height=size, width=size).tri_id >= 0)
    sil = jax.jit(lambda s: soft_silhouette(clip, faces, height=size, width=size, sigma=s))
    rows = []
    for s in sigmas:
        soft = np.asarray(sil(jnp.float32(s))) > 0.5
        rows.append(dict(sigma=s, iou=float((soft & hard).sum() / (soft | hard).sum()),
                         differing_pixels=int((soft != hard).sum())))
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="jaxgfx bench soft", description=__doc__.split("\n")[0])
    p.add_argument("--size", type=int, default=256)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--sigma", type=float, default=1e-4)
    p.add_argument("--gamma", type=float, default=1e-4)
    p.add_argument("--forward", action="store_true", help="also time forward mode (one jax.jvp)")
    p.add_argument("--iou-table", action="store_true")
    a = p.parse_args(argv)
    print(f"device: {jax.devices()[0].device_kind}, load average {os.getloadavg()[0]:.1f} "
          f"on {os.cpu_count()} cores")
    if a.iou_table:
        print(_table(bench_iou()))
    else:
        print(_table(bench_fwd_bwd(a.size, a.repeats, a.sigma, a.gamma, a.forward)))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())

"""The texture fit of docs/inverse.md: ``python -m tools.docs_figures.texture [--out DIR]``.

An albedo texture (``materials.quad.diffuse_texture``, ``size`` x ``size`` texels) is recovered
from ``views`` renders of a textured quad seen from different sides, the classic demo of
nvdiffrast and Mitsuba. The residual (all views' pixels) is linear in the texture for this
scene (Phong diffuse times the texture, no shadows), so one Gauss-Newton step of optimistix
solves it, its normal equations by conjugate gradients (lineax ``NormalCG``), matrix-free
through ``jax.jvp`` and ``jax.vjp`` of the renderer: no Jacobian is formed (a 64x64 texture has
12288 unknowns). Prints one JSON object (time, texel error) and writes ``texture_fit.png``.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxgfx.scene import load_scene

PATH = "materials.quad.diffuse_texture"


def truth_texture(size: int) -> np.ndarray:
    """A ``(size, size, 3)`` albedo in (0, 1) with detail at every scale: a checkerboard of 8x8
    squares in green, a smooth wave in red, a radial ramp in blue."""
    c = (np.arange(size) + 0.5) / size
    u, v = np.meshgrid(c, 1 - c)
    checker = ((np.floor(u * 8) + np.floor(v * 8)) % 2).astype(np.float64)
    red = 0.5 + 0.4 * np.sin(2 * np.pi * 3 * u) * np.cos(2 * np.pi * 2 * v)
    blue = 0.1 + 0.8 * np.clip(np.hypot(u - 0.5, v - 0.5) * 1.4, 0, 1)
    return np.stack([red, 0.2 + 0.6 * checker, blue], -1)


def view_positions(views: int) -> np.ndarray:
    """Camera positions on a cone of half-angle 35 degrees around the quad's normal (+z)."""
    a = 2 * np.pi * (np.arange(views) + 0.5) / views
    s, c = np.sin(np.radians(35)), np.cos(np.radians(35))
    return 3.2 * np.stack([s * np.cos(a), s * np.sin(a), np.full(views, c)], -1)


def quad_scene(size: int, image: int, method: str = "raster"):
    """The quad [-1, 1]^2 at z = 0 with uv over [0, 1]^2, a grey start texture, lit head-on by a
    directional light of colour 1 (diffuse 1: each pixel is the filtered texture itself)."""
    return load_scene({
        "render": {"method": method, "width": image, "height": image},
        "camera": {"position": [0, 0, 3.2], "target": [0, 0, 0], "fov_y": 45},
        "lights": [{"type": "directional", "direction": [0, 0, -1]}],
        "materials": {"quad": {"diffuse": [1, 1, 1], "diffuse_texture": np.full((size, size, 3), 0.5).tolist()}},
        "objects": [{"type": "mesh", "vertices": [[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]],
                     "faces": [[0, 1, 2], [0, 2, 3]], "uvs": [[0, 0], [1, 0], [1, 1], [0, 1]],
                     "material": "quad"}],
    })


def render_views(scene, texture, positions):
    """``(V, H, W, 3)``: the scene with ``texture`` seen from each camera position (one program
    for all views, ``vmap`` over the camera position)."""
    from jaxgfx.render import render_fn

    draw = render_fn(scene.render.method)
    scene = scene.with_value(PATH, texture)
    return jax.vmap(lambda p: draw(scene.with_value("camera.position", p)))(positions)


def fit_texture(*, size: int = 64, views: int = 4, image: int = 128, max_cg: int = 400, max_steps: int = 10,
                rtol: float = 1e-6, atol: float = 1e-7, method: str = "raster") -> dict:
    """Recover the :func:`truth_texture` from ``views`` renders; returns the numbers and images."""
    import lineax as lx
    import optimistix as optx

    scene = quad_scene(size, image, method)
    positions = jnp.asarray(view_positions(views), scene.dtype)
    truth = jnp.asarray(truth_texture(size), scene.dtype)
    start = scene.get(PATH)

    def residual(t, target):
        return (render_views(scene, t, positions) - target).reshape(-1)

    solver = optx.GaussNewton(rtol=rtol, atol=atol,
                              linear_solver=lx.Normal(lx.CG(rtol=rtol, atol=atol, max_steps=max_cg)))

    def run(t_start, t_true):
        # One program: the target views, the solve, and the final image error.
        target = render_views(scene, t_true, positions)
        sol = optx.least_squares(residual, solver, t_start, args=target, max_steps=max_steps, throw=False)
        mse = jnp.mean(residual(sol.value, target) ** 2)
        return sol.value, sol.result, sol.stats["num_steps"], mse, target

    t0 = time.perf_counter()
    compiled = jax.jit(run).lower(start, truth).compile()
    t1 = time.perf_counter()
    fitted, result, steps, mse, target = jax.block_until_ready(compiled(start, truth))
    t2 = time.perf_counter()
    err = np.abs(np.asarray(fitted, np.float64) - np.asarray(truth, np.float64))
    return dict(size=size, views=views, image=image, method=method,
                compile_s=round(t1 - t0, 2), solve_s=round(t2 - t1, 2),
                steps=int(steps), result="successful" if result == optx.RESULTS.successful else
                optx.RESULTS[result],
                texel_rmse=float(np.sqrt(np.mean(err ** 2))), texel_max_error=float(err.max()),
                start_rmse=float(np.sqrt(np.mean((np.asarray(start) - np.asarray(truth)) ** 2))),
                image_mse=float(mse),
                images=dict(truth=np.asarray(truth), start=np.asarray(start), fitted=np.asarray(fitted),
                            views=np.asarray(target)))


def figure(out: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxgfx.fit import linear_to_srgb

    ims = out["images"]
    n = len(ims["views"])
    fig, axes = plt.subplots(1, 3 + n, figsize=(2.0 * (3 + n), 2.3))
    panels = [(v, f"view {k + 1}") for k, v in enumerate(ims["views"])]
    panels += [(ims["start"], "start"), (ims["fitted"], f"fitted (rmse {out['texel_rmse']:.1e})"),
               (ims["truth"], "truth")]
    for ax, (img, title) in zip(axes, panels, strict=True):
        ax.imshow(linear_to_srgb(np.clip(img, 0, 1)), interpolation="nearest")
        ax.set_title(title, fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/img")
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--image", type=int, default=128)
    ap.add_argument("--no-figure", action="store_true")
    args = ap.parse_args(argv)
    out = fit_texture(size=args.size, views=args.views, image=args.image)
    print(json.dumps({k: v for k, v in out.items() if k != "images"}))
    if not args.no_figure:
        os.makedirs(args.out, exist_ok=True)
        figure(out, os.path.join(args.out, "texture_fit.png"))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())

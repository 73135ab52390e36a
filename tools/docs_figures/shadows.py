"""Figures of docs/shadows.md: acne and bias, PCF, fitting. ``python -m tools.docs_figures.shadows``.

Each panel shades the camera's primary hits (ray cast on the same triangles the shadow map
rasterizes) with ``0.1 + 0.8 * vis * max(0, n.l)``, so only the shadow term differs.
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import numpy as np

from jaxgfx.bench.shadows import _exact_fn, _primary, bench_scene
from jaxgfx.shadows import depth_pass, light_visibility

OUT = Path(__file__).resolve().parents[2] / "docs" / "img"


def _shade(vis, points, normals, hit, light_dir):
    ndotl = np.clip(np.sum(np.asarray(normals) * -np.asarray(light_dir), -1), 0, 1)
    img = 0.1 + 0.8 * np.asarray(vis) * ndotl
    return np.where(np.asarray(hit), img, 0.02)


def _save(path: Path, panels, labels, *, rgb: bool = False):
    """Panels side by side: grey images gamma-encoded, or (``rgb``) colour maps shown as they are."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w, h = (2.6, 2.8) if rgb else (2.3, 2.6)
    fig, axes = plt.subplots(1, len(panels), figsize=(w * len(panels), h), dpi=80)
    for ax, img, lab in zip(axes, panels, labels, strict=True):
        if rgb:
            ax.imshow(np.clip(img, 0, 1), interpolation="nearest")
        else:
            ax.imshow(np.clip(img, 0, 1) ** (1 / 2.2), cmap="gray", vmin=0, vmax=1)
        ax.set_title(lab, fontsize=8)
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    print(f"wrote {path} ({path.stat().st_size // 1024} KB)")


def acne_and_pcf(width: int = 128) -> None:
    scene, positions, faces = bench_scene(light="directional", level=3, width=width)
    points, normals, hit = _primary(scene)
    light = scene.lights[0]
    d = light.direction

    def vis(size, *, bias, pcf, receiver="plane", smooth=False):
        sm = depth_pass(light, positions, faces, size=size, receivers=points.reshape(-1, 3),
                        receiver_mask=hit.reshape(-1), pcf=pcf)
        return light_visibility(sm, points, normals, bias=bias, pcf=pcf, receiver=receiver, smooth=smooth)

    run = jax.jit(vis, static_argnames=("size", "pcf", "receiver", "smooth"))
    exact = _exact_fn(scene)(points, normals)
    shade = lambda v: _shade(v, points, normals, hit, d)  # noqa: E731
    _save(OUT / "shadows_acne.png",
          [shade(run(512, bias=0.0, pcf=1, receiver="point")),
           shade(run(512, bias=0.005, pcf=3, receiver="point")),
           shade(run(512, bias=0.0, pcf=3)),
           shade(run(512, bias=0.005, pcf=3)),
           shade(exact)],
          ["own depth, bias 0", "own depth, bias 0.005, PCF 3", "receiver plane, bias 0",
           "receiver plane, 0.005, PCF 3", "exact shadow rays"])
    _save(OUT / "shadows_pcf.png",
          [shade(run(128, bias=0.005, pcf=1)), shade(run(128, bias=0.005, pcf=3)),
           shade(run(128, bias=0.005, pcf=7)), shade(run(128, bias=0.005, pcf=3, smooth=True)),
           shade(exact)],
          ["128 map, PCF 1", "PCF 3", "PCF 7", "smooth, pcf 3", "exact"])


def fitting(width: int = 128) -> None:
    """A large floor (half-extent 40) of which the camera sees a few units: the same 256 map
    fitted to all geometry or to the visible points."""
    scene, positions, faces = bench_scene(light="directional", level=3, width=width, floor=40.0, floor_cells=8)
    points, normals, hit = _primary(scene)
    light = scene.lights[0]

    def vis(fit_receivers):
        sm = depth_pass(light, positions, faces, size=256, pcf=1,
                        receivers=points.reshape(-1, 3) if fit_receivers else None,
                        receiver_mask=hit.reshape(-1) if fit_receivers else None)
        return light_visibility(sm, points, normals, bias=0.005, pcf=1)

    run = jax.jit(vis, static_argnums=0)
    exact = _exact_fn(scene)(points, normals)
    shade = lambda v: _shade(v, points, normals, hit, light.direction)  # noqa: E731
    _save(OUT / "shadows_fitting.png", [shade(run(False)), shade(run(True)), shade(exact)],
          ["256 map fitted to all geometry", "256 map fitted to visible points", "exact"])


def pcf_error_map(width: int = 128, size: int = 2048) -> None:
    """Where a 2048 map with PCF 3 differs from exact shadow rays by more than 0.05 (the metric
    of ``jaxgfx bench shadows``), without and with the facing-away rule of the hard lookup:
    red, receivers whose normal faces away from the light (the sphere beyond its terminator);
    yellow, the others (shadow boundaries on the floor). Printed: the counts."""
    scene, positions, faces = bench_scene(light="directional", level=3, width=width)
    points, normals, hit = _primary(scene)
    light = scene.lights[0]

    def vis(pcf, facing_check):
        sm = depth_pass(light, positions, faces, size=size, receivers=points.reshape(-1, 3),
                        receiver_mask=hit.reshape(-1), pcf=pcf)
        return light_visibility(sm, points, normals, bias=scene.render.shadow_bias, pcf=pcf,
                                facing_check=facing_check)

    run = jax.jit(vis, static_argnums=(0, 1))
    exact = np.asarray(_exact_fn(scene)(points, normals))
    hit_np = np.asarray(hit)
    away = (np.asarray(normals) @ -np.asarray(light.direction)) <= 0
    base = _shade(exact, points, normals, hit, light.direction)
    panels, labels = [], []
    for pcf, check in ((3, False), (3, True), (7, True)):
        v = np.asarray(run(pcf, check))
        bad = (np.abs(v - exact) > 0.05) & hit_np
        img = np.repeat(0.35 * base[..., None], 3, -1)
        img[bad & away] = [1.0, 0.1, 0.1]
        img[bad & ~away] = [1.0, 0.9, 0.1]
        n_vis = int(hit_np.sum())
        frac = 100 * bad.sum() / n_vis
        print(f"PCF {pcf}, facing rule {check}: {bad.sum()} of {n_vis} pixels differ "
              f"({frac:.2f}%): {int((bad & away).sum())} facing away, {int((bad & ~away).sum())} others")
        panels.append(img)
        labels.append(f"PCF {pcf}{'' if check else ', no facing rule'}: {frac:.2f}%")
    _save(OUT / "shadows_pcf_error.png", panels, labels, rgb=True)


def main(argv=None) -> int:
    OUT.mkdir(parents=True, exist_ok=True)
    acne_and_pcf()
    fitting()
    pcf_error_map()
    return 0


if __name__ == "__main__":
    sys.exit(main())

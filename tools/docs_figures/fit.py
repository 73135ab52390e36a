"""Make the pictures of docs/inverse.md: ``python -m tools.docs_figures.fit [--out DIR] [--only NAME]``.

Each figure shows a fit's progress: the target, the render at the start, at an intermediate step
and at the end, and the loss (or parameter error) per step. All images are rendered by jaxgfx
from the values the fit recorded (``FitResult.value_history``).

* ``fit_material.png``: diffuse, specular, shininess and light position through ``raytrace``.
* ``fit_shininess.png``: loss curves for shininess truths 1..200 through ``raytrace`` and ``raster``.
* ``fit_pose.png``: a box's pose from its soft silhouette (``soft``), BFGS.
* ``fit_shadow.png``: a point light's position from its shadow (``raster``, smooth shadow map).
* ``fit_albedo.png``: an albedo through ``pathtrace``, Levenberg-Marquardt / BFGS against Adam.
"""

from __future__ import annotations

import argparse
import os

import jax
import numpy as np

from jaxgfx.bench import fit as cases
from jaxgfx.fit import linear_to_srgb

FIGURES = ("material", "shininess", "pose", "shadow", "albedo")


def _render_values(scene, values, key=None):
    from jaxgfx.render import render

    for path, v in values.items():
        scene = scene.with_value(path, v)
    return np.asarray(render(scene, key=key))


def _strip(axes, images, titles):
    for ax, img, title in zip(axes, images, titles, strict=True):
        ax.imshow(linear_to_srgb(img), interpolation="nearest")
        ax.set_title(title, fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])


def _save(fig, out, name):
    path = os.path.join(out, name)
    fig.savefig(path, dpi=90)
    import matplotlib.pyplot as plt

    plt.close(fig)
    print(f"wrote {path} ({os.path.getsize(path) // 1024} KB)")


def material(out: str) -> None:
    import matplotlib.pyplot as plt

    from jaxgfx.scene import load_scene

    res, truth, _ = cases.material_light_case("raytrace", 50.0, size=48)
    scene = load_scene(cases.ball_scene(truth, size=48))
    target = _render_values(scene, {})
    k = min(3, res.steps)
    imgs = [target] + [_render_values(scene, res.value_history[i]) for i in (0, k, res.steps)]
    fig, axes = plt.subplots(1, 5, figsize=(10, 2.3), gridspec_kw={"width_ratios": [1, 1, 1, 1, 1.6]})
    _strip(axes[:4], imgs, ["target", "step 0 (start)", f"step {k}", f"step {res.steps} (final)"])
    ax = axes[4]
    ax.semilogy(np.arange(len(res.history)), res.history, "o-", ms=3)
    ax.set_xlabel("step", fontsize=8)
    ax.set_ylabel("mean squared error", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.set_title("Levenberg-Marquardt, 10 numbers", fontsize=8)
    fig.tight_layout()
    _save(fig, out, "fit_material.png")


def shininess(out: str) -> None:
    import matplotlib.pyplot as plt

    methods = [m for m in ("raytrace", "raster") if cases.available(m)]
    fig, axes = plt.subplots(1, len(methods), figsize=(4.2 * len(methods), 2.8), squeeze=False)
    for ax, method in zip(axes[0], methods, strict=True):
        for f in cases.SHININESS:
            res, _, _ = cases.material_light_case(method, f)
            ax.semilogy(res.history, "o-", ms=2.5, label=f"f = {f:g}")
        ax.set_title(f"{method}: loss per step (start f = 20)", fontsize=9)
        ax.set_xlabel("step", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("mean squared error", fontsize=8)
    fig.tight_layout()
    _save(fig, out, "fit_shininess.png")


def pose(out: str) -> None:
    import jax.numpy as jnp
    import matplotlib.pyplot as plt

    from jaxgfx.fit import posed_vertices, silhouette
    from jaxgfx.scene import load_scene

    res, truth, _ = cases.pose_case()
    base = load_scene(cases.box_scene())
    v0 = base.objects[0].vertices

    def sil(p):
        s = base.with_value("objects[0].vertices", posed_vertices(v0, jnp.asarray(p, base.dtype)))
        return np.repeat(np.asarray(silhouette(s))[..., None], 3, axis=-1)

    k = min(10, res.steps)
    imgs = [np.repeat(np.asarray(silhouette(truth))[..., None], 3, -1)] + [
        sil(res.value_history[i]["objects[0].pose"]) for i in (0, k, res.steps)]
    fig, axes = plt.subplots(1, 5, figsize=(10, 2.3), gridspec_kw={"width_ratios": [1, 1, 1, 1, 1.6]})
    _strip(axes[:4], imgs, ["target silhouette", "step 0 (as loaded)", f"step {k}", f"step {res.steps} (final)"])
    ax = axes[4]
    ax.semilogy(np.arange(len(res.history)), res.history, "o-", ms=2.5)
    ax.set_xlabel("step", fontsize=8)
    ax.set_ylabel("mean squared error", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.set_title("BFGS, 6 numbers (rotation, translation)", fontsize=8)
    fig.tight_layout()
    _save(fig, out, "fit_pose.png")


def shadow(out: str) -> None:
    import matplotlib.pyplot as plt

    from jaxgfx.scene import load_scene

    res, _ = cases.shadow_case()
    target = _render_values(load_scene(cases.shadow_scene(cases.SHADOW_LIGHT_TRUTH)), {})
    scene = load_scene(cases.shadow_scene(cases.SHADOW_LIGHT_START))
    k = min(12, res.steps)
    imgs = [target] + [_render_values(scene, res.value_history[i]) for i in (0, k, res.steps)]
    fig, axes = plt.subplots(1, 5, figsize=(10, 2.3), gridspec_kw={"width_ratios": [1, 1, 1, 1, 1.6]})
    _strip(axes[:4], imgs, ["target", "step 0 (start)", f"step {k}", f"step {res.steps} (final)"])
    ax = axes[4]
    ax.semilogy(np.arange(len(res.history)), res.history, "o-", ms=2.5)
    ax.set_xlabel("step", fontsize=8)
    ax.set_ylabel("mean squared error", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.set_title("Levenberg-Marquardt, light position", fontsize=8)
    fig.tight_layout()
    _save(fig, out, "fit_shadow.png")


def albedo(out: str) -> None:
    import matplotlib.pyplot as plt

    from jaxgfx.scene import load_scene

    _, results = cases.albedo_case(lm_keys=(0,))
    first = "lm" if ("lm", 0) in results else "bfgs"
    lm, lm_err = results[(first, 0)]
    scene = load_scene(cases.albedo_scene(cases.ALBEDO_TRUTH, spp=128))
    target = _render_values(scene, {}, key=jax.random.key(1234))
    fit_scene = load_scene(cases.albedo_scene(cases.ALBEDO_START, spp=32))
    key = jax.random.key(0)
    imgs = [target] + [_render_values(fit_scene, lm.value_history[i], key) for i in (0, 2, lm.steps)]
    fig, axes = plt.subplots(1, 5, figsize=(10, 2.3), gridspec_kw={"width_ratios": [1, 1, 1, 1, 1.6]})
    label = {"lm": "LM", "bfgs": "BFGS"}[first]
    _strip(axes[:4], imgs, ["target (128 spp)", f"{label} step 0", f"{label} step 2", f"{label} step {lm.steps}"])
    ax = axes[4]
    for name in ("lm", "bfgs"):
        if (name, 0) in results:
            ax.semilogy(results[(name, 0)][1], "o-", ms=3, label={"lm": "Levenberg-Marquardt", "bfgs": "BFGS"}[name])
    for name in ("adam lr 0.05", "adam lr 0.05, decay 0.99/step"):
        _, err = results[(name, 0)]
        ax.semilogy(err, "-", lw=1, label=name)
    ax.axhline(0.01, color="grey", lw=0.6, ls="--")
    ax.set_xlabel("step", fontsize=8)
    ax.set_ylabel("albedo error", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.legend(fontsize=6)
    fig.tight_layout()
    _save(fig, out, "fit_albedo.png")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.docs_figures.fit")
    parser.add_argument("--out", default="docs/img")
    parser.add_argument("--only", choices=FIGURES, action="append")
    args = parser.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    for name in args.only or FIGURES:
        needs = {"albedo": "pathtrace", "pose": "soft", "shadow": "shadows"}.get(name)
        if needs and not cases.available(needs):
            print(f"skipped fit_{name}.png: jaxgfx.{needs} is not in this checkout")
            continue
        globals()[name](args.out)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())

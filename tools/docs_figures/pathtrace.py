"""Figures of docs/pathtrace.md. ``python -m tools.docs_figures.pathtrace [names...]``.

* ``pathtrace_noise.png``: the benchmark scene with MIS at 1, 16 and 256 spp.
* ``pathtrace_estimators.png``: the five estimators at 16 spp (same key).
* ``pathtrace_compare.png``: the Cornell box through basic (Whitted) ray tracing, distribution
  ray tracing and path tracing, with the rays each traced (exam answers 2's comparison).
* ``pathtrace_samplers.png``: RMSE against spp for independent, stratified and Sobol samples.

(``pathtrace_error_vs_time.png`` comes from ``jaxgfx bench pathtrace --plot``.)
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import numpy as np

from jaxgfx.pathtrace import render_progressive
from jaxgfx.scene import load_scene

OUT = Path(__file__).resolve().parents[2] / "docs" / "img"


def _srgb(x):
    x = np.clip(np.asarray(x, np.float64), 0, 1)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)


def _save(path: Path, panels, labels, *, width=2.3):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(panels), figsize=(width * len(panels), width + 0.35), dpi=80)
    for ax, img, lab in zip(np.atleast_1d(axes), panels, labels, strict=True):
        ax.imshow(_srgb(img), interpolation="nearest")
        ax.set_title(lab, fontsize=7)
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    print(f"wrote {path} ({path.stat().st_size // 1024} KB)")


def _render(scene, spp, seed, **render):
    sc = scene.replace_render(spp=spp, **render)
    img, _ = render_progressive(sc, key=jax.random.key(seed), progress=False, batch_spp=min(spp, 64))
    return np.asarray(img)


def noise() -> None:
    scene = load_scene("sphere-on-floor")
    panels = [_render(scene, n, 1) for n in (1, 16, 256)]
    _save(OUT / "pathtrace_noise.png", panels, ["MIS, 1 spp", "16 spp", "256 spp"])


def estimators() -> None:
    scene = load_scene("sphere-on-floor")
    names = ("uniform", "cosine", "brdf", "nee", "mis")
    panels = [_render(scene, 16, 2, estimator=e) for e in names]
    _save(OUT / "pathtrace_estimators.png", panels, [f"{e}, 16 spp" for e in names], width=1.9)


def compare(size: int = 64) -> None:
    """Cornell box: Whitted (course Phong, point light), distribution ray tracing (N = 4,
    depth 3) and path tracing at about the same number of rays, and a 1024-spp reference."""
    from jaxgfx.distribution import render_distribution
    from jaxgfx.render import render

    over = {"render": {"width": size, "height": size}}
    base = load_scene("cornell", overrides=over)
    whitted = np.asarray(render(base.replace_render(method="raytrace", spp=1)))
    pt_scene = base.replace_render(method="pathtrace", max_depth=3)
    dist, st = render_distribution(pt_scene.replace_render(spp=1), jax.random.key(3), branching=4, depth=3)
    # The path tracer with the same depth, given the distribution tracer's ray budget: it traces
    # at most 3 segments plus 2 shadow rays per sample.
    spp_equal = max(1, round(st["total"] / (size * size * 5)))
    path = _render(pt_scene, spp_equal, 4)
    ref = _render(pt_scene, 1024, 5)
    rays_whitted = size * size * 2  # camera ray + one shadow ray (the mirror sphere adds a few)
    labels = [f"Whitted: ~{rays_whitted // 1000}k rays, biased",
              f"distribution N=4, depth 3: {st['total'] // 1000}k rays",
              f"path tracing {spp_equal} spp: <= {size * size * spp_equal * 5 // 1000}k rays",
              "path tracing, 1024 spp"]
    _save(OUT / "pathtrace_compare.png", [whitted, np.asarray(dist), path, ref], labels, width=2.2)
    rmse = lambda a: float(np.sqrt(np.mean((np.asarray(a) - ref) ** 2)))  # noqa: E731
    print(f"RMSE vs 1024 spp: distribution {rmse(dist):.4f}, path tracing {rmse(path):.4f}")


def samplers(spp_list=(1, 4, 16, 64)) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scene = load_scene("sphere-on-floor", overrides={"render": {"width": 64, "height": 64}})
    ref = _render(scene, 2048, 99)
    fig, ax = plt.subplots(figsize=(3.6, 2.8), dpi=80)
    for smp in ("independent", "stratified", "sobol"):
        errs = [float(np.sqrt(np.mean((_render(scene, n, 7, sampler=smp) - ref) ** 2))) for n in spp_list]
        ax.loglog(spp_list, errs, marker="o", ms=3, label=smp)
        print(smp, dict(zip(spp_list, np.round(errs, 5), strict=True)))
    ax.set_xlabel("samples per pixel")
    ax.set_ylabel("RMSE (64x64, MIS)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path = OUT / "pathtrace_samplers.png"
    fig.savefig(path)
    plt.close(fig)
    print(f"wrote {path} ({path.stat().st_size // 1024} KB)")


FIGURES = {"noise": noise, "estimators": estimators, "compare": compare, "samplers": samplers}


def main(argv: list[str] | None = None) -> int:
    names = (sys.argv[1:] if argv is None else argv) or list(FIGURES)
    OUT.mkdir(parents=True, exist_ok=True)
    for n in names:
        FIGURES[n]()
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

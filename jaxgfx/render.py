"""``render(scene, *, key=None)``: one entry point, dispatching on ``scene.render.method``.

Each method lives in its own module (``raster``, ``soft``, ``raytrace``, ``pathtrace``) and is
imported on first use. The dispatch is wrapped in ``eqx.filter_jit``: the scene's static fields
(method, size, spp, which terms and lights exist) are part of the compiled program's key, its
arrays are arguments, so re-rendering with new colours or positions does not recompile.
The first call also turns on jaxgfx's persistent compilation cache (``jaxgfx._cache``), so a
second process rendering the same scene loads the compiled program instead of compiling it.
"""

from __future__ import annotations

import equinox as eqx
import jax
from jaxtyping import Array, Float, PRNGKeyArray

from . import _cache
from .scene._types import METHODS, Scene

__all__ = ["render", "render_fn"]


def render_fn(method: str):
    """The un-jitted renderer ``f(scene, key) -> image`` of one method."""
    if method == "raytrace":
        from .raytrace import render_raytrace

        return render_raytrace
    if method == "raster":
        from .raster import render_raster

        return render_raster
    if method == "soft":
        from .soft import render_soft

        return render_soft
    if method == "pathtrace":
        from .pathtrace import render_pathtrace

        return render_pathtrace
    raise ValueError(f"render.method: expected one of {', '.join(METHODS)}, got {method!r}")


@eqx.filter_jit
def _render_jit(scene: Scene, key) -> Array:
    return render_fn(scene.render.method)(scene, key)


def render(scene: Scene, *, key: PRNGKeyArray | None = None) -> Float[Array, "H W 3"]:
    """Linear radiance image of shape ``(height, width, 3)``, row 0 at the top.

    ``float32`` for scenes loaded with the default dtype (``float64`` scenes render in float64).
    ``key`` seeds every random choice (jitter, Monte Carlo); ``None`` uses ``render.seed``.
    The same key gives the same image. Differentiable with respect to the scene's float leaves.
    """
    if not isinstance(scene, Scene):
        raise TypeError(f"render: expected a Scene from jaxgfx.load_scene, got {type(scene).__name__}; "
                        "load a file or dict first: jaxgfx.render(jaxgfx.load_scene(path))")
    render_fn(scene.render.method)  # fail early, outside tracing, on an unknown method
    _cache.enable()  # once per process, before the first compile; JAXGFX_CACHE=0 opts out
    if key is None:
        key = jax.random.key(scene.render.seed)
    elif isinstance(key, int):
        key = jax.random.key(key)
    return _render_jit(scene, key)

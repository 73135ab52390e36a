"""``render(scene, *, key=None)``: one entry point, dispatching on ``scene.render.method``;
``render_views(scene, cameras)``: the same renderer ``vmap``-ed over many cameras.

Each method lives in its own module (``raster``, ``soft``, ``raytrace``, ``pathtrace``) and is
imported on first use. The dispatch is wrapped in ``eqx.filter_jit``: the scene's static fields
(method, size, spp, which terms and lights exist) are part of the compiled program's key, its
arrays are arguments, so re-rendering with new colours or positions does not recompile.
The first call also turns on jaxgfx's persistent compilation cache (``jaxgfx._cache``), so a
second process rendering the same scene loads the compiled program instead of compiling it.
Called outside any JAX transformation, ``render`` also keeps the traced program
(``jaxgfx._exported``), so that second process does not trace the renderer either. Each
method's programs compile with the XLA options of ``jaxgfx._xla`` (on the CPU, the code
generator that compiles that renderer fastest without slowing it).
"""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, PRNGKeyArray

from . import _cache, _exported, _xla
from .scene._types import METHODS, Camera, Scene

__all__ = ["render", "render_fn", "render_views", "stack_cameras", "lower_render"]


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


@_xla.method_jit(lambda scene, key: scene)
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
    render_one = render_fn(scene.render.method)  # fail early, outside tracing, on an unknown method
    state = _cache.enable()  # once per process, before the first compile; JAXGFX_CACHE=0 opts out
    if key is None:
        key = jax.random.key(scene.render.seed)
    elif isinstance(key, int):
        key = jax.random.key(key)
    prog = _exported.prepare(scene, key, _export_folder(state), render_one)
    if prog is not None:
        try:
            return prog.call(*prog.args)
        except Exception:  # noqa: BLE001 - a stored program that does not run: trace instead
            if prog.how == "exported":
                raise  # made by this process: the renderer's own error, raised as it is
            _exported.forget(prog.digest)
    return _render_jit(scene, key)


def _export_folder(state: _cache.CacheState):
    """The folder of exported programs: jaxgfx's cache folder when jaxgfx's cache is on."""
    return state.directory if state.enabled and state.owner == "jaxgfx" else None


def lower_render(scene: Scene, key):
    """``(lowered, args, how)``: ``render(scene, key=key)``'s program lowered, not yet compiled.

    ``lowered.compile()(*args)`` is the image ``render`` gives. ``how`` says where the program
    came from: ``"read"`` (an exported program kept by an earlier process), ``"exported"``
    (traced and kept now), ``"memo"`` (kept earlier in this process) or ``"traced"`` (the
    ordinary trace, with the cache off or a scene that cannot be exported). The command line and
    ``jaxgfx bench compile`` use it to time the stages apart.
    """
    render_one = render_fn(scene.render.method)
    prog = _exported.prepare(scene, key, _export_folder(_cache.enable()), render_one)
    if prog is None:
        return _render_jit.lower(scene, key), (scene, key), "traced"
    return prog.call.lower(*prog.args), prog.args, prog.how


def stack_cameras(cameras: Sequence[Camera], *, dtype=None) -> Camera:
    """One :class:`~jaxgfx.Camera` whose every leaf has a leading axis of ``len(cameras)``.

    The cameras must have the same kind of film (all ``fov_y``, all intrinsics or all
    ``ortho_height``) and projection: those decide the compiled program.
    """
    cameras = list(cameras)
    if not cameras:
        raise ValueError("cameras: expected at least one jaxgfx.Camera, got none")
    for i, cam in enumerate(cameras):
        if not isinstance(cam, Camera):
            raise ValueError(f"cameras[{i}]: expected a jaxgfx.Camera, got {type(cam).__name__}; "
                             "load one with jaxgfx.load_scene(...).camera or "
                             "jaxgfx.camera.camera_from_matrix")
    first = jax.tree.structure(cameras[0])
    for i, cam in enumerate(cameras[1:], 1):
        if jax.tree.structure(cam) != first:
            raise ValueError(f"cameras[{i}]: its film or projection differs from cameras[0] (fov_y, "
                             "fx/fy/cx/cy, ortho_height, perspective or orthographic); cameras "
                             "rendered together must share them")
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *cameras)
    if dtype is not None:
        stacked = jax.tree.map(lambda x: x.astype(dtype), stacked)
    return stacked


@_xla.method_jit(lambda scene, cameras, key: scene.render.method)
def _render_views_jit(scene: Scene, cameras: Camera, key) -> Array:
    render_one = render_fn(scene.render.method)

    def view(camera):
        return render_one(eqx.tree_at(lambda s: s.camera, scene, camera), key)

    return jax.vmap(view)(cameras)


def render_views(
    scene: Scene, cameras: Sequence[Camera] | Camera, *, key: PRNGKeyArray | None = None,
) -> Float[Array, "N H W 3"]:
    """``scene`` seen from each of ``cameras``: one image per camera, ``(N, height, width, 3)``.

    The cameras are stacked (:func:`stack_cameras`) and the scene's renderer is ``jax.vmap``-ed
    over them inside one ``jit``: one compiled program renders all views, and rendering other
    cameras of the same kind and number reuses it. ``cameras`` is a list of cameras, or one
    camera whose leaves already have a leading axis. Every view uses the same ``key``.
    Differentiable with respect to the scene and the cameras, as :func:`render`.
    """
    if not isinstance(scene, Scene):
        raise TypeError(f"render_views: expected a Scene from jaxgfx.load_scene, got {type(scene).__name__}")
    render_fn(scene.render.method)
    if isinstance(cameras, Camera):
        if jnp.ndim(cameras.position) != 2:
            raise ValueError("cameras: one Camera must hold a stack of views (position of shape "
                             f"(N, 3)), got position of shape {jnp.shape(cameras.position)}; pass a "
                             "list of cameras instead")
        stacked = jax.tree.map(lambda x: x.astype(scene.dtype), cameras)
    else:
        stacked = stack_cameras(cameras, dtype=scene.dtype)
    _cache.enable()
    if key is None:
        key = jax.random.key(scene.render.seed)
    elif isinstance(key, int):
        key = jax.random.key(key)
    return _render_views_jit(scene, stacked, key)

"""Distribution ray tracing (Cook, Porter and Carpenter 1984): the rendering equation's integral
estimated with ``N`` secondary rays at *every* hit, level by level (breadth first).

Exam answers 2 contrasts three ways to evaluate the rendering equation:

* basic (Whitted) ray tracing, :mod:`jaxgfx.raytrace`: one ray per pixel, at each hit one shadow
  ray per light plus the mirror and refraction rays; few rays and no noise, but biased (no
  indirect diffuse light, no soft shadows from area lights);
* distribution ray tracing, this module: at each hit the integral over directions is estimated
  with ``N`` sampled directions, each traced recursively; unbiased, but the number of rays grows
  as ``N^depth`` (the combinatorial explosion);
* path tracing, :mod:`jaxgfx.pathtrace`: ``N = 1`` (one secondary ray per hit, depth first) and
  many samples per pixel instead; the same expected value for a fraction of the rays.

Here every level is one batched (``vmap``) call on ``rays * N`` rays: level ``k`` holds
``pixels * spp * N^(k-1)`` rays. Each hit adds its emission and one light sample (next-event
estimation, as ``estimator = "nee"`` in the path tracer) and spawns ``N`` children sampled from
the BRDF, each carrying ``1 / N`` of the parent's throughput; a child's emission counts only
where next-event estimation could not have sampled it (after a mirror or glass bounce, or on
emitters it does not sample), so nothing is counted twice. The expected image is the path
tracer's with the same ``max_depth``; :func:`ray_counts` gives the cost.
"""

from __future__ import annotations

import time

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, PRNGKeyArray

from . import sampling as S
from ._core.bsdf import scatter
from ._core.vec import zero3
from .pathtrace._kernel import Kernel, Path, add_pairs, next_event, start
from .pathtrace._plan import plan
from .scene._types import Scene
from .world import flatten

__all__ = ["render_distribution", "ray_counts", "MAX_RAYS"]

MAX_RAYS = 1 << 22  # rays in the deepest level; beyond that the render is refused before tracing


def ray_counts(pixels: int, spp: int, branching: int, depth: int) -> dict:
    """Rays a distribution ray tracer traces: ``pixels * spp * N^(k-1)`` at level ``k`` for
    ``k = 1 .. depth`` (level 1 = camera rays), plus one shadow ray per hit below the last level.
    A path tracer with the same depth traces at most ``pixels * spp * depth`` path segments."""
    if branching < 1 or depth < 1:
        raise ValueError(f"ray_counts: branching and depth must be >= 1, got {branching}, {depth}")
    per_level = [pixels * spp * branching ** (k - 1) for k in range(1, depth + 1)]
    shadow = sum(per_level[:-1])
    return {"per_level": per_level, "rays": sum(per_level), "shadow_rays": shadow,
            "total": sum(per_level) + shadow, "path_tracer_segments": pixels * spp * depth}


def render_distribution(
    scene: Scene, key: PRNGKeyArray | None = None, *, branching: int = 4, depth: int | None = None,
) -> tuple[Float[Array, "H W 3"], dict]:
    """Distribution ray traced image and ``stats`` (``ray_counts`` plus ``render_s``).

    Args:
      scene: any scene the path tracer renders (``render.estimator`` is not used: this tracer
        always samples lights directly, see the module docstring); ``render.spp`` camera rays
        per pixel.
      branching: ``N``, secondary rays per hit.
      depth: path segments, counted as ``render.max_depth`` (default: it, which must then be
        bounded).

    Raises:
      ValueError: unbounded depth, ``branching < 1``, or more than :data:`MAX_RAYS` rays in
        the deepest level.
    """
    r = scene.render
    depth = r.max_depth if depth is None else depth
    if not isinstance(branching, int) or branching < 1:
        raise ValueError(f"branching: expected an integer >= 1, got {branching!r}")
    if not isinstance(depth, int) or depth < 1:
        raise ValueError(f"depth: the distribution ray tracer needs a bounded depth >= 1, got {depth!r} "
                         "(set render.max_depth or pass depth=)")
    pixels = r.width * r.height
    counts = ray_counts(pixels, r.spp, branching, depth)
    if counts["per_level"][-1] > MAX_RAYS:
        raise ValueError(f"branching={branching}, depth={depth}: the last level would hold "
                         f"{counts['per_level'][-1]:,} rays (> {MAX_RAYS:,}); lower depth, branching, "
                         "spp or the image size")
    key = jax.random.key(r.seed) if key is None else (jax.random.key(key) if isinstance(key, int) else key)
    t0 = time.perf_counter()
    img = _render_jit(scene, key, branching, depth)
    img = jax.block_until_ready(img)
    counts["render_s"] = time.perf_counter() - t0  # includes compiling on the first call
    counts["branching"], counts["depth"] = branching, depth
    return img, counts


def _levels(scene: Scene, key, branching: int, depth: int):
    sc = scene.replace_render(estimator="nee", max_depth=depth)
    sp = plan(sc)
    world = flatten(sc)
    kernel = Kernel(sp, sc, world)
    dtype = sc.dtype
    pixels = sp.height * sp.width
    seeds = S.sample_seeds(key, jnp.arange(sp.spp, dtype=jnp.uint32))

    # Level 1: camera rays, one per (sample, pixel).
    s_idx = jnp.repeat(jnp.arange(sp.spp, dtype=jnp.uint32), pixels)
    pix = jnp.tile(jnp.arange(pixels, dtype=jnp.uint32), sp.spp)

    def camera(s, p):
        stream = S.path_stream(seeds[s], p)
        u = S.sample_pad("independent", stream=stream, pixel_seed=jnp.uint32(0), sample_index=s,
                         spp=sp.spp, pad=0, dtype=dtype)
        row, col = (p // sp.width).astype(dtype), (p % sp.width).astype(dtype)
        return start(*kernel.camera_ray(row, col, u[0], u[1])), stream

    paths, streams = jax.vmap(camera)(s_idx, pix)
    total = jnp.zeros((sp.spp * pixels, 3), dtype)
    for k in range(1, depth + 1):
        last = k == depth

        def shade(st, stream, k=k, last=last):
            def random(pad, j=None):
                st_j = stream if j is None else S.hash_combine(stream, jnp.uint32(j))
                return S.sample_pad("independent", stream=st_j, pixel_seed=jnp.uint32(0),
                                    sample_index=jnp.uint32(0), spp=1, pad=pad, dtype=dtype)

            h = kernel.intersect(st.origin, st.direction)
            p, ng, mat, rad = kernel.arrive(st, h)  # emission, with the "nee" weights
            alive = st.alive & (h.obj >= 0)
            if last:
                return rad, None, None
            d = st.direction
            n, ngf = kernel.frame(h, ng, d)
            if sp.nee_lights:
                pairs = next_event(sp, kernel.lights, world, kernel.accel, mat, random(2 * k), p, n, ngf, -d,
                                   h.obj, st.beta, alive)
                rad = add_pairs(rad, pairs)
            children, child_streams = [], []
            for j in range(branching):
                sc_j = scatter(sp.estimator, sp.terms, mat, random(2 * k - 1, j), p, n, ng, d)
                beta = st.beta.times(sc_j.weight).scale(1.0 / branching)
                children.append(Path(sc_j.origin, sc_j.direction, beta, zero3(dtype), alive & sc_j.ok,
                                         sc_j.pdf, sc_j.delta, p, h.obj))
                child_streams.append(S.hash_combine(stream, jnp.uint32(1000 + j)))
            kids = jax.tree.map(lambda *xs: jnp.stack(xs), *children)
            return rad, kids, jnp.stack(child_streams)

        rad, kids, kid_streams = jax.vmap(shade)(paths, streams)
        n_rays = rad.x.shape[0]
        contrib = rad.stack().reshape(sp.spp * pixels, n_rays // (sp.spp * pixels), 3).sum(1)
        total = total + contrib
        if not last:
            # (rays, N) -> rays * N, children of one parent adjacent, so that ray r of this
            # level descends from ray r // N^(k-1)... of the camera level.
            paths = jax.tree.map(lambda a: a.reshape(-1), kids)
            streams = kid_streams.reshape(-1)
    return (total.reshape(sp.spp, pixels, 3).mean(0)).reshape(sp.height, sp.width, 3)


_render_jit = eqx.filter_jit(_levels)


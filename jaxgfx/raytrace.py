"""Whitted ray tracing (Whitted 1980; exam answers 2, "basic ray tracing").

Per pixel sample one primary ray. At each hit: the course Phong colour with one shadow ray per
shadow-casting light, plus ``mirror`` times the colour along the reflected ray and
``transmission`` times the colour along the refracted ray, recursively.

The recursion is a ray *tree*. It is evaluated as a depth-first walk with an explicit stack
inside ``lax.scan`` (a fixed number of steps, so it is reverse-differentiable, unlike
``while_loop``). Each step pops one ray segment, shades it and pushes its children.
``max_depth`` counts segments along one path (1 = primary hits only, no reflections), the way
the scene format counts path length (docs/scene-format.md). The number of steps is static and chosen from the scene:
1 when no material mirrors or refracts; ``max_depth`` when only one of the two exists (the tree
is a chain); and for both, the full tree ``2^max_depth - 1`` up to :data:`MAX_TREE_STEPS`, past
which the deepest, last-visited branches are cut (reported by :func:`tree_steps`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, PRNGKeyArray

from ._core.intersect import closest_hit, facing, occluded, offset, shading_normal, surface_point
from ._core.layout import layout, material_index
from ._core.vec import V3, sel
from .camera import camera_rays, sample_offsets
from .scene._types import Scene
from .shading import phong, reflect, refract
from .texture import apply_textures, has_textures, hit_factors, pixel_spread
from .world import World, flatten, scene_terms

__all__ = ["render_raytrace", "trace_ray", "shadow_rays", "tree_steps", "MAX_TREE_STEPS", "UNLIMITED_DEPTH"]

MAX_TREE_STEPS = 63
UNLIMITED_DEPTH = 16  # what max_depth = -1 means for the (deterministic) Whitted tracer


def _depth(scene: Scene) -> int:
    return UNLIMITED_DEPTH if scene.render.max_depth < 0 else scene.render.max_depth


def tree_steps(scene: Scene) -> tuple[int, bool]:
    """``(steps, complete)``: scan length and whether it covers the whole ray tree."""
    terms = scene_terms(scene)
    depth = _depth(scene)
    branches = ("mirror" in terms) + ("transmission" in terms)
    if branches == 0 or depth == 1:
        return 1, True
    if branches == 1:
        return depth, True
    full = 2**depth - 1
    return min(full, MAX_TREE_STEPS), full <= MAX_TREE_STEPS


def shadow_rays(scene: Scene, lay, world: World, light, p: V3, ngf: V3, found=None):
    """Visibility (1 lit, 0 blocked) of ``light`` from the surface points ``p`` with faced
    geometric normals ``ngf``: one shadow ray each, from ``p`` offset to the lit side (a ray
    started on the surface would hit it; a surface facing away from the light is dark anyway).
    Where ``found`` is false (the camera ray hit nothing) the shadow ray has length 0: no walk."""
    p_off = offset(p, ngf)
    wi, dist, _ = light.incidence(p_off)
    if found is not None:
        dist = jnp.where(found, dist, 0.0)
    blocked = occluded(lay, world, scene.accel, p_off, wi, dist)
    return jnp.where(blocked, 0.0, 1.0).astype(p.x.dtype)


def _local(scene: Scene, lay, world: World, p: V3, n, v, ngf: V3, mat, found):
    """Phong colour with shadow rays for the lights that cast shadows (``n``, ``v`` arrays,
    ``p`` and the faced geometric normal ``ngf`` in the core's layout; ``found``: the ray hit)."""
    vis = [shadow_rays(scene, lay, world, lt, p, ngf, found) if lt.ambient() is None and lt.cast_shadows else None
           for lt in scene.lights]
    return phong(mat, p.stack(), n, v, scene.lights, visibility=vis)


def trace_ray(scene: Scene, world: World, o: Float[Array, "3"], d: Float[Array, "3"]) -> Float[Array, "3"]:
    """Whitted radiance along one camera ray (unbatched; ``vmap`` over rays)."""
    dtype = o.dtype
    lay = layout(scene)
    steps, _ = tree_steps(scene)
    depth_limit = _depth(scene)
    terms = world.materials.terms
    stack_size = depth_limit + 1
    background = scene.render.background
    textured, spread = has_textures(scene), pixel_spread(scene.camera, scene.render.height)

    stack_o = jnp.zeros((stack_size, 3), dtype).at[0].set(o)
    stack_d = jnp.zeros((stack_size, 3), dtype).at[0].set(d)
    stack_w = jnp.zeros((stack_size, 3), dtype).at[0].set(1.0)
    stack_depth = jnp.zeros((stack_size,), jnp.int32).at[0].set(1)
    init = (stack_o, stack_d, stack_w, stack_depth, jnp.int32(1), jnp.zeros(3, dtype))

    def push(cond, o, d, w, dep, so, sd, sw, sdep, sp):
        """Push the child ray ``(o, d)`` with weight ``w`` at depth ``dep`` where ``cond``."""
        so = so.at[sp].set(jnp.where(cond, o, so[sp]))
        sd = sd.at[sp].set(jnp.where(cond, d, sd[sp]))
        sw = sw.at[sp].set(jnp.where(cond, w, sw[sp]))
        sdep = sdep.at[sp].set(jnp.where(cond, dep, sdep[sp]))
        return so, sd, sw, sdep, jnp.where(cond, jnp.minimum(sp + 1, stack_size - 1), sp)

    def step(state, _):
        so, sd, sw, sdep, sp, acc = state
        active = sp > 0
        top = jnp.maximum(sp - 1, 0)
        ro, rd, w, dep = so[top], sd[top], sw[top], sdep[top]
        sp = jnp.where(active, sp - 1, sp)
        o3, d3 = V3.of(ro), V3.of(rd)
        hit = closest_hit(lay, world, scene.accel, o3, d3, 0.0, jnp.inf)
        found = hit.obj >= 0
        # Double where: on a miss t = inf, and ro + inf * rd would put inf * 0 = nan in gradients.
        p, ng = surface_point(lay, world, hit, o3 + d3.scale(jnp.where(found, hit.t, 0.0)))
        ngf = facing(ng, d3)
        n = facing(shading_normal(lay, world, hit, ng), d3).stack()
        v = -rd
        mat = world.materials.at(material_index(lay, hit.obj))
        if textured:  # textures multiply the hit's diffuse and emission (jaxgfx.texture)
            mat = apply_textures(mat, *hit_factors(scene, lay, world, hit, p, cos_view=ng.dot(d3), spread=spread))
        local = _local(scene, lay, world, p, n, v, ngf, mat, found)
        colour = jnp.where(found, local, background)
        acc = acc + jnp.where(active, w * colour, 0.0)
        can_branch = active & found & (dep < depth_limit)
        if "mirror" in terms:
            wm = w * mat.mirror
            so, sd, sw, sdep, sp = push(can_branch & jnp.any(wm > 0), offset(p, ngf).stack(), reflect(v, n), wm,
                                        dep + 1, so, sd, sw, sdep, sp)
        if "transmission" in terms:
            wt = w * mat.transmission
            entering = ng.dot(d3) < 0
            eta = jnp.where(entering, 1.0 / mat.ior, mat.ior)
            tdir, _ = refract(rd, n, eta)
            side = sel(V3.of(tdir).dot(ngf) < 0, -ngf, ngf)
            so, sd, sw, sdep, sp = push(can_branch & jnp.any(wt > 0), offset(p, side).stack(), tdir, wt,
                                        dep + 1, so, sd, sw, sdep, sp)
        return (so, sd, sw, sdep, sp, acc), None

    state, _ = jax.lax.scan(step, init, None, length=steps)
    return state[-1]


def ray_batch_size(world: World, has_bvh: bool, n_rays: int) -> int:
    """Rays traced together. Brute-force intersection holds (rays x primitives) temporaries, so
    the batch shrinks as the primitive count grows (about 2^22 ray-primitive pairs at once)."""
    prims = world.sphere_radius.shape[0] + world.plane_point.shape[0] + 1
    if not has_bvh:
        prims += world.triangles.shape[0]
    # A batch of rays walks the BVH on a work queue (jaxgfx.accel): the larger the batch, the
    # smaller the share of the walk's last steps, where few lanes are still busy.
    cap = 1 << 16 if has_bvh else n_rays
    return int(max(64, min(n_rays, cap, 2**22 // prims)))


def render_raytrace(scene: Scene, key: PRNGKeyArray | None = None) -> Float[Array, "H W 3"]:
    """Render ``scene`` with the Whitted ray tracer; ``spp > 1`` jitters within each pixel."""
    r = scene.render
    if key is None:
        key = jax.random.key(r.seed)
    world = flatten(scene)
    offsets = sample_offsets(key, r.spp, r.height, r.width, dtype=scene.dtype)
    o, d = camera_rays(scene.camera, r.height, r.width, jitter=offsets)
    rays = (o.reshape(-1, 3), d.reshape(-1, 3))
    radiance = jax.lax.map(lambda od: trace_ray(scene, world, *od), rays,
                           batch_size=ray_batch_size(world, scene.accel is not None, rays[0].shape[0]))
    img = radiance.reshape(r.spp, r.height, r.width, 3).mean(0)
    return img.astype(jnp.float32) if scene.dtype == jnp.float32 else img

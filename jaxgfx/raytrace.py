"""Whitted ray tracing (Whitted 1980; exam answers 2, "basic ray tracing").

Per pixel sample one primary ray. At each hit: the course Phong colour with one shadow ray per
shadow-casting light, plus ``mirror`` times the colour along the reflected ray and
``transmission`` times the colour along the refracted ray, recursively.

The recursion is a ray *tree*. It is evaluated as a depth-first walk with an explicit stack
inside ``lax.scan`` (a fixed number of steps, so it is reverse-differentiable, unlike
``while_loop``). Each step pops one ray segment, shades it and pushes its children.
``max_depth`` counts segments along one path (1 = primary hits only, no reflections), the way
SCENES.md counts path length. The number of steps is static and chosen from the scene:
1 when no material mirrors or refracts; ``max_depth`` when only one of the two exists (the tree
is a chain); and for both, the full tree ``2^max_depth - 1`` up to :data:`MAX_TREE_STEPS`, past
which the deepest, last-visited branches are cut (reported by :func:`tree_steps`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, PRNGKeyArray

from ._core.intersect import closest_hit, facing, geometric_normal, occluded, offset, shading_normal
from ._core.layout import layout, material_index
from ._core.vec import V3, sel
from .camera import camera_rays, sample_offsets
from .scene._types import Scene
from .shading import phong, reflect, refract
from .world import World, flatten, scene_terms

__all__ = ["render_raytrace", "trace_ray", "tree_steps", "MAX_TREE_STEPS", "UNLIMITED_DEPTH"]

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


def _local(scene: Scene, lay, world: World, p: V3, n, v, ngf: V3, mat):
    """Phong colour with shadow rays for the lights that cast shadows (``n``, ``v`` arrays,
    ``p`` and the faced geometric normal ``ngf`` in the core's layout)."""
    vis = []
    p_off = offset(p, ngf)
    for light in scene.lights:
        if light.ambient() is not None or not light.cast_shadows:
            vis.append(None)
            continue
        wi, dist, _ = light.incidence(p_off)
        blocked = occluded(lay, world, scene.accel, p_off, wi, dist)
        # A surface facing away from the light is dark anyway; skipping the ray does not change
        # the image, but the shadow ray must start on the lit side to avoid self-shadowing.
        vis.append(jnp.where(blocked, 0.0, 1.0).astype(p.x.dtype))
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

    stack_o = jnp.zeros((stack_size, 3), dtype).at[0].set(o)
    stack_d = jnp.zeros((stack_size, 3), dtype).at[0].set(d)
    stack_w = jnp.zeros((stack_size, 3), dtype).at[0].set(1.0)
    stack_depth = jnp.zeros((stack_size,), jnp.int32).at[0].set(1)
    init = (stack_o, stack_d, stack_w, stack_depth, jnp.int32(1), jnp.zeros(3, dtype))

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
        p = o3 + d3.scale(jnp.where(found, hit.t, 0.0))
        ng = geometric_normal(lay, world, hit, p)
        ngf = facing(ng, d3)
        n = facing(shading_normal(lay, world, hit, ng), d3).stack()
        v = -rd
        mat = world.materials.at(material_index(lay, hit.obj))
        local = _local(scene, lay, world, p, n, v, ngf, mat)
        colour = jnp.where(found, local, background)
        acc = acc + jnp.where(active, w * colour, 0.0)
        can_branch = active & found & (dep < depth_limit)
        if "mirror" in terms:
            wm = w * mat.mirror
            push = can_branch & jnp.any(wm > 0)
            rdir = reflect(v, n)
            so = so.at[sp].set(jnp.where(push, offset(p, ngf).stack(), so[sp]))
            sd = sd.at[sp].set(jnp.where(push, rdir, sd[sp]))
            sw = sw.at[sp].set(jnp.where(push, wm, sw[sp]))
            sdep = sdep.at[sp].set(jnp.where(push, dep + 1, sdep[sp]))
            sp = jnp.where(push, jnp.minimum(sp + 1, stack_size - 1), sp)
        if "transmission" in terms:
            wt = w * mat.transmission
            push = can_branch & jnp.any(wt > 0)
            entering = ng.dot(d3) < 0
            eta = jnp.where(entering, 1.0 / mat.ior, mat.ior)
            tdir, _ = refract(rd, n, eta)
            side = sel(V3.of(tdir).dot(ngf) < 0, -ngf, ngf)
            so = so.at[sp].set(jnp.where(push, offset(p, side).stack(), so[sp]))
            sd = sd.at[sp].set(jnp.where(push, tdir, sd[sp]))
            sw = sw.at[sp].set(jnp.where(push, wt, sw[sp]))
            sdep = sdep.at[sp].set(jnp.where(push, dep + 1, sdep[sp]))
            sp = jnp.where(push, jnp.minimum(sp + 1, stack_size - 1), sp)
        return (so, sd, sw, sdep, sp, acc), None

    state, _ = jax.lax.scan(step, init, None, length=steps)
    return state[-1]


def ray_batch_size(world: World, has_bvh: bool, n_rays: int) -> int:
    """Rays traced together. Brute-force intersection holds (rays x primitives) temporaries, so
    the batch shrinks as the primitive count grows (about 2^22 ray-primitive pairs at once)."""
    prims = world.sphere_radius.shape[0] + world.plane_point.shape[0] + 1
    if not has_bvh:
        prims += world.triangles.shape[0]
    # BVH traversal is a while loop whose state (a stack per ray) is rewritten every step: keep
    # a batch small enough to stay in cache, and lanes that finish early idle less (measured at
    # 128x128 on 20k triangles: 256 rays per batch 0.42 s, 1024: 1.2 s, 4096: 1.7 s, 16384: 3.9 s).
    cap = 256 if has_bvh else n_rays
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

"""``render_raster``: the rasterization pipeline of lecture notes 3.2 for a whole scene.

1. vertex stage: world -> camera (``camera.world_to_camera()``) -> clip (``camera.projection``);
2. primitive assembly, near-plane clipping, coverage and the z-buffer: :func:`rasterize`;
3. fragment stage: perspective-correct interpolation of world position and normal, the course
   Phong model (``jaxgfx.shading.phong``, two-sided) with the winning triangle's material and,
   for lights that cast shadows, the shadow-map visibility of ``jaxgfx.shadows``;
4. misses get ``render.background``; ``spp > 1`` averages supersamples taken at the sub-pixel
   offsets of ``jaxgfx.camera.sample_offsets`` (box filter); ``render.antialias`` (with
   ``spp = 1``) blends across silhouette edges instead (``antialias``, analytic coverage, which
   gives the geometry its gradients at silhouettes). The shadow maps are built once per
   image (they do not depend on the offset), fitted to all samples' visible points.
"""

from __future__ import annotations

import importlib.util

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int, PRNGKeyArray

from .._safe import safe_normalize
from ..camera import sample_offsets
from ..scene._types import AmbientLight, Scene
from ..shading import face_forward, phong
from ..tessellate import scene_edge_neighbours, scene_normals, scene_triangles
from ..texture import apply_textures, fragment_factors, has_textures
from ..world import MaterialTable, material_table
from ._antialias import antialias
from ._fragments import Fragments, interpolate
from ._rasterize import face_survivors, rasterize

__all__ = ["render_raster", "vertex_stage", "view_projection", "shade_fragments", "casts_shadows"]


def view_projection(scene: Scene) -> Float[Array, "4 4"]:
    """World to clip space: ``projection(aspect) @ world_to_camera()``."""
    r = scene.render
    return (scene.camera.projection(r.width / r.height, width=r.width, height=r.height)
            @ scene.camera.world_to_camera())


def vertex_stage(positions: Float[Array, "V 3"], matrix: Float[Array, "4 4"]) -> Float[Array, "V 4"]:
    """Homogeneous clip-space positions ``matrix @ [p, 1]`` (the vertex shader)."""
    ones = jnp.ones(positions.shape[:-1] + (1,), positions.dtype)
    return jnp.concatenate([positions, ones], -1) @ matrix.T.astype(positions.dtype)


def casts_shadows(scene: Scene) -> bool:
    """Whether any light of the scene casts shadows (static: decides if a shadow pass exists)."""
    return any(getattr(lt, "cast_shadows", False) and not isinstance(lt, AmbientLight)
               for lt in scene.lights)


def _shadow_pass(scene: Scene):
    """``jaxgfx.shadows.shadow_visibility``, or ``None`` while that module does not exist yet."""
    if importlib.util.find_spec(f"{__package__.rsplit('.', 1)[0]}.shadows") is None:
        return None
    from ..shadows import shadow_visibility

    return shadow_visibility


def shade_fragments(
    scene: Scene,
    table: MaterialTable,
    positions: Float[Array, "V 3"],
    normals: Float[Array, "V 3"],
    faces: Int[Array, "F 3"],
    face_material: Int[Array, " F"],
    fragments: Fragments,
    *,
    visibility=None,
    shadows: bool = False,
    maps=None,
) -> tuple[Float[Array, "*S 3"], Float[Array, "*S 3"], Float[Array, "*S 3"]]:
    """Course Phong colour of each fragment (any leading shape; hard or soft fragments).

    Returns ``(colour, points, normals)``: the colour where a triangle was drawn (undefined
    elsewhere; the caller blends in the background), and the world positions and unit shading
    normals (facing the viewer) the shadow pass needs. With ``shadows`` and no ``visibility``
    the shadow-map pass of ``jaxgfx.shadows`` is run on these fragments, or, given ``maps``
    (``jaxgfx.shadows.shadow_maps``), only its lookup in them.
    """
    p = interpolate(positions, faces, fragments)
    n = safe_normalize(interpolate(normals, faces, fragments))
    v = safe_normalize(scene.camera.position - p)
    n = face_forward(n, v)
    mat = table.at(face_material[jnp.maximum(fragments.tri_id, 0)])
    if has_textures(scene):  # textures multiply the fragment's diffuse and emission
        mat = apply_textures(mat, *fragment_factors(scene, face_material, fragments))
    if shadows and visibility is None and maps is not None:
        from ..shadows import maps_visibility

        visibility = maps_visibility(scene, maps, p, n)
    elif shadows and visibility is None:
        shadow_visibility = _shadow_pass(scene)
        if shadow_visibility is not None:
            visibility = shadow_visibility(scene, positions, faces, p, n)
    return phong(mat, p, n, v, scene.lights, visibility=visibility), p, n


def render_raster(scene: Scene, key: PRNGKeyArray | None = None) -> Float[Array, "H W 3"]:
    """Render ``scene`` with the hard z-buffer rasterizer (``method = "raster"``).

    Differentiable in colours, lights, materials and (through interior fragments' barycentrics)
    geometry; visibility itself is discrete, and with ``render.antialias`` the silhouettes'
    positions get their gradient too. Runs jitted (inside ``jaxgfx.render``) or not.
    """
    r = scene.render
    if r.antialias and r.spp != 1:
        raise ValueError(f"render.antialias blends at pixel centres and needs render.spp = 1, got "
                         f"spp = {r.spp}; set spp = 1 (or antialias = false to supersample)")
    if key is None:
        key = jax.random.key(r.seed)
    positions, _, faces, face_material = scene_triangles(scene, with_normals=False)
    clip = vertex_stage(positions, view_projection(scene))
    # Normals after the camera: a mesh with no face past the trivial reject gets none computed.
    normals = scene_normals(scene, live=face_survivors(jax.lax.stop_gradient(clip), faces))
    table = material_table(scene)
    shadows = casts_shadows(scene)
    background = scene.render.background.astype(scene.dtype)

    def raster(offsets):
        # Every vertex comes from the camera's one perspective matrix: clip z orders the
        # fragments as NDC z does, and float32 keeps it apart at any near/far ratio.
        return rasterize(clip, faces, height=r.height, width=r.width,
                         cull_backfaces=r.cull_backfaces, offsets=offsets, depth_key="clip_z")

    def shade(frags, maps=None):
        colour, _, _ = shade_fragments(scene, table, positions, normals, faces, face_material,
                                       frags, shadows=shadows, maps=maps)
        return jnp.where(frags.mask[..., None], colour, background)

    if r.spp == 1:
        frags = raster(None)
        img = shade(frags)
        if r.antialias:
            img = antialias(img, frags, clip, faces, neighbours=scene_edge_neighbours(scene))
    elif not shadows or _shadow_pass(scene) is None:
        offsets = sample_offsets(key, r.spp, r.height, r.width, dtype=scene.dtype)
        img = jax.lax.map(lambda o: shade(raster(o)), offsets).mean(0)
    else:
        # The shadow maps do not depend on the sample offset: one depth pass per light for the
        # whole image, fitted to the visible points of all samples, then each sample's lookup.
        from ..shadows import shadow_maps

        offsets = sample_offsets(key, r.spp, r.height, r.width, dtype=scene.dtype)
        frags = jax.lax.map(raster, offsets)
        maps = shadow_maps(scene, positions, faces, interpolate(positions, faces, frags), mask=frags.mask)
        img = jax.lax.map(lambda fr: shade(fr, maps), frags).mean(0)
    return img.astype(jnp.float32) if scene.dtype == jnp.float32 else img

"""A scene flattened for renderers: objects grouped by type into stacked arrays.

``Scene`` keeps one small pytree per object so that key paths such as ``objects[2].radius`` are
leaves; renderers want the opposite, one array per type so a ray can be tested against all
spheres at once. :func:`flatten` does that conversion inside ``jit`` (it is differentiable: it is
only stacking), and :class:`MaterialTable` stacks materials so a hit's material is a gather.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from .scene._types import Material, Mesh, Plane, Scene, Sphere

__all__ = ["MaterialTable", "World", "flatten", "mesh_triangles", "mesh_corner_normals", "has_textures",
           "material_table", "scene_terms", "textured_materials"]


class MaterialTable(eqx.Module):
    """Materials stacked along axis 0, in ``scene.material_names`` order."""

    emission: Float[Array, "M 3"]
    ambient: Float[Array, "M 3"]
    diffuse: Float[Array, "M 3"]
    specular: Float[Array, "M 3"]
    shininess: Float[Array, " M"]
    mirror: Float[Array, "M 3"]
    transmission: Float[Array, "M 3"]
    ior: Float[Array, " M"]
    terms: frozenset = eqx.field(static=True)  # union over materials: what must be compiled

    def at(self, idx: Int[Array, "..."]) -> Material:
        """The materials of the hits ``idx`` (any shape), as a ``Material`` of arrays."""
        return Material(
            emission=self.emission[idx], ambient=self.ambient[idx], diffuse=self.diffuse[idx],
            specular=self.specular[idx], shininess=self.shininess[idx], mirror=self.mirror[idx],
            transmission=self.transmission[idx], ior=self.ior[idx], terms=self.terms,
        )


def material_table(scene: Scene) -> MaterialTable:
    mats = [scene.materials[n] for n in scene.material_names]
    stack = lambda k: jnp.stack([getattr(m, k) for m in mats])  # noqa: E731
    return MaterialTable(
        *(stack(k) for k in ("emission", "ambient", "diffuse", "specular", "shininess", "mirror",
                             "transmission", "ior")),
        terms=scene_terms(scene),
    )


def scene_terms(scene: Scene) -> frozenset:
    """The material terms used by at least one object of the scene."""
    used = {o.material for o in scene.objects}
    out: frozenset = frozenset()
    for name in used:
        out = out | scene.materials[name].terms
    return out


def has_textures(scene) -> bool:
    """Whether a material used by an object has a texture (static: decides if texture code is
    compiled at all)."""
    return bool(textured_materials(scene))


def textured_materials(scene) -> tuple[str, ...]:
    """Names of the materials in use that have a ``diffuse_texture`` or ``emission_texture``."""
    used = sorted({o.material for o in scene.objects})
    return tuple(n for n in used if scene.materials[n].diffuse_texture is not None
                 or scene.materials[n].emission_texture is not None)


class World(eqx.Module):
    """Stacked geometry. Empty groups have a leading dimension of 0."""

    sphere_center: Float[Array, "S 3"]
    sphere_radius: Float[Array, " S"]
    sphere_material: Int[Array, " S"]
    plane_point: Float[Array, "P 3"]
    plane_normal: Float[Array, "P 3"]
    plane_tangent: Float[Array, "P 3"]
    plane_size: Float[Array, " P"]
    plane_bounded: Bool[Array, " P"]
    plane_material: Int[Array, " P"]
    triangles: Float[Array, "T 3 3"]
    triangle_normals: Float[Array, "T 3 3"]  # unit shading normal per corner (``corner_normals``)
    triangle_material: Int[Array, " T"]
    materials: MaterialTable
    triangle_uvs: Float[Array, "T 3 2"] | None = None  # only for scenes with textures (jaxgfx.texture)


def mesh_triangles(scene: Scene) -> Float[Array, "T 3 3"]:
    """All mesh triangles of the scene, concatenated in object order (world space)."""
    tris = [o.vertices[o.faces] for o in scene.objects if isinstance(o, Mesh)]
    if not tris:
        return jnp.zeros((0, 3, 3), scene.dtype)
    return jnp.concatenate(tris, axis=0)


def mesh_corner_normals(mesh: Mesh) -> Float[Array, "F 3 3"]:
    """The shading normals of ``mesh`` at its face corners, by its ``shading`` rule."""
    from .geometry.mesh import corner_normals

    return corner_normals(mesh.vertices, mesh.faces, shading=mesh.shading, normals=mesh.normals)


def flatten(scene: Scene) -> World:
    dt = scene.dtype
    names = scene.material_names
    sph = [o for o in scene.objects if isinstance(o, Sphere)]
    pls = [o for o in scene.objects if isinstance(o, Plane)]
    meshes = [o for o in scene.objects if isinstance(o, Mesh)]

    def stack(items, f, shape):
        return jnp.stack([f(o) for o in items]) if items else jnp.zeros((0, *shape), dt)

    def idx(items):
        return jnp.asarray([names.index(o.material) for o in items], jnp.int32).reshape(-1)

    tri_mat = (
        jnp.concatenate([jnp.full((m.faces.shape[0],), names.index(m.material), jnp.int32) for m in meshes])
        if meshes else jnp.zeros((0,), jnp.int32)
    )
    return World(
        sphere_center=stack(sph, lambda o: o.center, (3,)),
        sphere_radius=stack(sph, lambda o: o.radius, ()),
        sphere_material=idx(sph),
        plane_point=stack(pls, lambda o: o.point, (3,)),
        plane_normal=stack(pls, lambda o: o.normal, (3,)),
        plane_tangent=stack(pls, lambda o: o.tangent, (3,)),
        plane_size=stack(pls, lambda o: o.size, ()),
        plane_bounded=jnp.asarray([o.bounded for o in pls], bool).reshape(-1),
        plane_material=idx(pls),
        triangles=mesh_triangles(scene),
        triangle_normals=(jnp.concatenate([mesh_corner_normals(m).astype(dt) for m in meshes])
                          if meshes else jnp.zeros((0, 3, 3), dt)),
        triangle_material=tri_mat,
        materials=material_table(scene),
        triangle_uvs=_triangle_uvs(scene, meshes),
    )


def _triangle_uvs(scene: Scene, meshes):
    if not has_textures(scene):
        return None
    if not meshes:
        return jnp.zeros((0, 3, 2), scene.dtype)
    return jnp.concatenate([jnp.zeros((m.faces.shape[0], 3, 2), scene.dtype) if m.uvs is None
                            else m.uvs.astype(scene.dtype) for m in meshes])

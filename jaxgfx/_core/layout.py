"""The static layout of a scene for the tracers: object ids, mesh ranges, materials in use.

Every tracer gives objects the same global ids: spheres first (in scene order), then planes,
then meshes; a hit records that id, and a hit's material is chosen by a chain of selects over
the (few) objects, not a gather. The layout is derived from the scene's static fields only, so
it is a compile-time constant of every program that uses it.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from ..scene._types import Mesh, Plane, Scene, Sphere
from ..world import scene_terms

__all__ = ["Layout", "layout", "layout_fields", "material_index"]


@dataclass(frozen=True)
class Layout:
    """Compile-time facts about a scene's geometry.

    ``emitters`` lists the objects with emission that next-event estimation can sample, as
    ``("sphere", k)``, ``("plane", k)`` (bounded planes) or ``("mesh", j)``, indexing the
    world's sphere and plane arrays and the meshes in object order.
    """

    n_spheres: int
    n_planes: int
    plane_bounded: tuple
    mesh_ranges: tuple  # (first triangle, end) per mesh object
    object_material: tuple  # material table index per object id
    materials: tuple  # the material indices used (sorted)
    emitters: tuple
    terms: frozenset
    has_accel: bool

    @property
    def n_objects(self) -> int:
        return len(self.object_material)

    @property
    def first_mesh(self) -> int:
        return self.n_spheres + self.n_planes

    def emitter_object(self, kind: str, k: int) -> int:
        """The global object id of emitter ``(kind, k)``."""
        return {"sphere": k, "plane": self.n_spheres + k, "mesh": self.first_mesh + k}[kind]


def layout_fields(scene: Scene) -> dict:
    """The fields of :class:`Layout` for ``scene`` (a dict, so that plans extending the layout
    can be built from it)."""
    names = scene.material_names
    spheres = [o for o in scene.objects if isinstance(o, Sphere)]
    planes = [o for o in scene.objects if isinstance(o, Plane)]
    meshes = [o for o in scene.objects if isinstance(o, Mesh)]
    obj_mat = tuple(names.index(o.material) for o in (*spheres, *planes, *meshes))
    ranges, start = [], 0
    for m in meshes:
        ranges.append((start, start + int(m.faces.shape[0])))
        start += int(m.faces.shape[0])

    def emits(o):
        return "emission" in scene.materials[o.material].terms

    emitters = [("sphere", k) for k, o in enumerate(spheres) if emits(o)]
    emitters += [("plane", k) for k, o in enumerate(planes) if o.bounded and emits(o)]
    emitters += [("mesh", j) for j, o in enumerate(meshes) if emits(o)]
    return dict(n_spheres=len(spheres), n_planes=len(planes), plane_bounded=tuple(o.bounded for o in planes),
                mesh_ranges=tuple(ranges), object_material=obj_mat, materials=tuple(sorted(set(obj_mat))),
                emitters=tuple(emitters), terms=scene_terms(scene), has_accel=scene.accel is not None)


def layout(scene: Scene) -> Layout:
    return Layout(**layout_fields(scene))


def material_index(lay: Layout, obj):
    """The material table index of object ``obj`` (any object id; a miss, -1, gets the first
    object's)."""
    idx = jnp.int32(lay.object_material[0]) if lay.object_material else jnp.int32(0)
    for j, m in enumerate(lay.object_material[1:], start=1):
        idx = jnp.where(obj == j, jnp.int32(m), idx)
    return jax.lax.stop_gradient(idx)

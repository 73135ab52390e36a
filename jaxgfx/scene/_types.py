"""The scene pytree: arrays are leaves (differentiable), program-shaping choices are static.

A ``Scene`` is what :func:`jaxgfx.load_scene` returns and what every renderer takes. Float arrays
(colours, positions, radii, shininess, ...) are pytree leaves, so ``jax.grad`` and
``eqx.filter_grad`` flow to them. Everything that changes the compiled program is a static field:
the method, image size, sample count, which lights cast shadows, which terms a material has.
That is how "leave out what a scene does not need" works: an unused branch is never traced.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from .. import transforms as T
from .._core.lights import AbstractLight, AmbientLight, DirectionalLight, PointLight
from ._paths import get_path, parse_path, set_path

__all__ = [
    "RenderSettings",
    "Camera",
    "PointLight",
    "DirectionalLight",
    "AmbientLight",
    "AbstractLight",
    "Light",
    "Material",
    "Sphere",
    "Plane",
    "Mesh",
    "Object",
    "Environment",
    "Scene",
    "METHODS",
    "ESTIMATORS",
    "SHADING_MODES",
]

METHODS = ("raster", "soft", "raytrace", "pathtrace")
ESTIMATORS = ("uniform", "cosine", "brdf", "nee", "mis")


class RenderSettings(eqx.Module):
    """The ``[render]`` table. Integers and strings are static; float knobs are leaves."""

    background: Float[Array, "3"]
    sigma: Float[Array, ""]
    gamma: Float[Array, ""]
    shadow_bias: Float[Array, ""]
    method: str = eqx.field(static=True, default="raytrace")
    width: int = eqx.field(static=True, default=65)
    height: int = eqx.field(static=True, default=65)
    spp: int = eqx.field(static=True, default=1)
    max_depth: int = eqx.field(static=True, default=8)
    seed: int = eqx.field(static=True, default=0)
    shadow_map_size: int = eqx.field(static=True, default=1024)
    pcf: int = eqx.field(static=True, default=3)
    # Extensions (not in the contract's example, all optional in files):
    estimator: str = eqx.field(static=True, default="mis")  # pathtrace
    sampler: str = eqx.field(static=True, default="independent")  # "independent" | "stratified" | "sobol"
    tessellation: int = eqx.field(static=True, default=3)  # default icosphere level for raster
    cull_backfaces: bool = eqx.field(static=True, default=False)
    smooth_shadows: bool = eqx.field(static=True, default=False)  # differentiable shadow test
    antialias: bool = eqx.field(static=True, default=False)  # raster: analytic edge coverage

    @property
    def aspect(self) -> float:
        return self.width / self.height


class Camera(eqx.Module):
    """A pinhole or orthographic camera. Camera space looks down -z with +y up (OpenGL).

    The pose is ``position``, ``target`` and ``up`` (an explicit matrix is converted to these at
    load, :func:`jaxgfx.camera.camera_from_matrix`). The film is given by exactly one of:

    - ``fov_y`` (degrees): a centred perspective film, the default;
    - ``fx, fy, cx, cy`` (pixels, the OpenCV convention of docs/conventions.md): camera x right,
      y down, z forward and the centre of pixel (row i, column j) at ``(u, v) = (j, i)``, with
      ``u = fx x / z + cx``, ``v = fy y / z + cy``; for an orthographic camera ``fx, fy`` are
      pixels per world unit and ``u = fx x + cx``;
    - ``ortho_height`` (world units): the full film height of an orthographic camera, centred.

    The film parameters not in use are ``None`` (so they are no leaves and cost nothing);
    ``orthographic`` is static. :meth:`film_window` is the one rule every method reads.
    """

    position: Float[Array, "3"]
    target: Float[Array, "3"]
    up: Float[Array, "3"]
    fov_y: Float[Array, ""] | None  # vertical field of view, degrees
    near: Float[Array, ""]
    far: Float[Array, ""]
    fx: Float[Array, ""] | None = None
    fy: Float[Array, ""] | None = None
    cx: Float[Array, ""] | None = None
    cy: Float[Array, ""] | None = None
    ortho_height: Float[Array, ""] | None = None
    orthographic: bool = eqx.field(static=True, default=False)

    @property
    def has_intrinsics(self) -> bool:
        return self.fx is not None

    @property
    def centred(self) -> bool:
        """Whether the film is centred on the view axis (static: no offset is computed)."""
        return self.fx is None

    def world_to_camera(self) -> Float[Array, "4 4"]:
        return T.look_at(self.position, self.target, self.up)

    def film_window(self, width: int, height: int) -> tuple[Array, Array, Array, Array]:
        """``(ax, bx, ay, by)``: the camera-space film point of NDC ``(x, y)`` is
        ``(ax x + bx, ay y + by, -1)`` for a perspective camera (at unit distance) and
        ``(ax x + bx, ay y + by, .)`` in world units for an orthographic one.

        NDC puts pixel centres at ``x = 2 (j + 0.5) / W - 1``, ``y = 1 - 2 (i + 0.5) / H``. With
        intrinsics, the pixel u = j of the OpenCV image is the film point ``(u - cx) / fx`` and
        OpenCV's y is OpenGL's -y, which gives ``ax = W / (2 fx)``,
        ``bx = (W / 2 - 0.5 - cx) / fx``, ``ay = H / (2 fy)``, ``by = -(H / 2 - 0.5 - cy) / fy``
        (docs/cameras.md derives it). A centred film has ``bx = by = 0``.
        """
        if self.fx is not None:
            ax = width / (2 * self.fx)
            bx = (width / 2 - 0.5 - self.cx) / self.fx
            ay = height / (2 * self.fy)
            by = -(height / 2 - 0.5 - self.cy) / self.fy
            return ax, bx, ay, by
        rx, ry = self.half_extents(width / height)
        zero = jnp.zeros_like(ry)
        return rx, zero, ry, zero

    def projection(self, aspect: float, *, width: int | None = None,
                   height: int | None = None) -> Float[Array, "4 4"]:
        """Camera space to clip space (lecture notes 3.1.2; glOrtho when orthographic).

        ``width`` and ``height`` (pixels) are needed by a camera with intrinsics, whose film
        depends on the image size; a camera with ``fov_y`` or ``ortho_height`` needs only
        ``aspect = width / height``.
        """
        if self.fx is None and not self.orthographic:
            return T.perspective_fov(self.fov_y, aspect, self.near, self.far)
        if self.fx is not None and (width is None or height is None):
            raise ValueError("projection: a camera with intrinsics (fx, fy, cx, cy) needs the image "
                             "size; pass width= and height= in pixels")
        if self.fx is None:  # a centred film depends on the aspect only
            ax, bx, ay, by = self.film_window(aspect, 1)
        else:
            ax, bx, ay, by = self.film_window(width, height)
        if self.orthographic:
            return T.orthographic(bx - ax, bx + ax, by - ay, by + ay, self.near, self.far)
        return T.frustum(ax, bx, ay, by, self.near, self.far)

    def half_extents(self, aspect: float) -> tuple[Array, Array]:
        """``(rx, ry)``: film half-width and half-height at unit distance (in world units for an
        orthographic camera). A camera with intrinsics has an image-size dependent, possibly
        off-centre film: use :meth:`film_window`."""
        if self.fx is not None:
            raise ValueError("half_extents: a camera with intrinsics (fx, fy, cx, cy) has an "
                             "off-centre film that depends on the image size; use "
                             "camera.film_window(width, height)")
        if self.orthographic:
            ry = self.ortho_height / 2
            return ry * aspect, ry
        ry = jnp.tan(jnp.deg2rad(self.fov_y) / 2)
        return ry * aspect, ry

    def pixel_pitch(self, height: int) -> Array:
        """The film height of one pixel at the image centre: at unit distance (an angle, for a
        ray cone) for a perspective camera, in world units for an orthographic one."""
        if self.fx is not None:
            return 1.0 / self.fy
        return 2.0 * self.half_extents(1.0)[1] / height


Light = PointLight | DirectionalLight | AmbientLight


class Material(eqx.Module):
    """Course Phong material (exam answers 1) with its physical reading for pathtrace (docs/scene-format.md).

    ``terms`` is static: the set of non-zero terms found when the scene was loaded
    (``"emission"``, ``"ambient"``, ``"diffuse"``, ``"specular"``, ``"mirror"``,
    ``"transmission"``). A term that no material has is not compiled.

    ``diffuse_texture`` and ``emission_texture`` (linear ``(H, W, 3)``, or ``None`` when the
    material has none, so that an untextured scene compiles no texture code) multiply
    ``diffuse`` and ``emission`` at each point by the texture's value there (:mod:`jaxgfx.texture`);
    ``texture_wrap`` says what lies outside ``[0, 1]^2`` (``"repeat"`` or ``"clamp"``).
    """

    emission: Float[Array, "3"]
    ambient: Float[Array, "3"]
    diffuse: Float[Array, "3"]
    specular: Float[Array, "3"]
    shininess: Float[Array, ""]
    mirror: Float[Array, "3"]
    transmission: Float[Array, "3"]
    ior: Float[Array, ""]
    terms: frozenset = eqx.field(static=True, default=frozenset({"diffuse"}))
    diffuse_texture: Float[Array, "TH TW 3"] | None = None
    emission_texture: Float[Array, "TH TW 3"] | None = None
    texture_wrap: str = eqx.field(static=True, default="repeat")  # "repeat" | "clamp"


class Sphere(eqx.Module):
    center: Float[Array, "3"]
    radius: Float[Array, ""]
    material: str = eqx.field(static=True)
    tessellation: int | None = eqx.field(static=True, default=None)  # icosphere level for raster


class Plane(eqx.Module):
    """Plane through ``point`` with ``normal``; a square of half-extent ``size`` when finite.

    ``tangent`` is a unit vector in the plane that fixes the square's orientation.
    """

    point: Float[Array, "3"]
    normal: Float[Array, "3"]
    tangent: Float[Array, "3"]
    size: Float[Array, ""]  # half-extent; ignored (and stored as 1) when ``bounded`` is False
    material: str = eqx.field(static=True)
    bounded: bool = eqx.field(static=True, default=False)


SHADING_MODES = ("smooth", "flat")


class Mesh(eqx.Module):
    """Triangle mesh in world space (any transform of the file was applied at load).

    ``shading`` (static) chooses the shading normal of every method: ``"flat"`` is the geometric
    face normal; ``"smooth"`` interpolates ``normals`` across each face when the mesh has its own
    (per corner, from OBJ ``vn`` or the scene file's ``normals`` key), otherwise area-weighted
    vertex normals (:func:`jaxgfx.geometry.corner_normals` resolves the three cases).
    ``uvs`` are texture coordinates per face corner (from the scene file's ``uvs`` or OBJ
    ``vt``), ``None`` when the mesh has none. ``edges`` is the adjacency of ``faces`` that the
    loader computes once (per face and edge ``k``: the face across and its vertex off the edge,
    as :func:`jaxgfx.raster.edge_neighbours` gives them), for ``antialias``'s silhouette test;
    a mesh built without it gets it matched in every render. It describes ``faces``:
    :meth:`Scene.with_value` renews it when it replaces them; code that swaps them with
    ``eqx.tree_at`` sets it too (or to ``None``).
    """

    vertices: Float[Array, "V 3"]
    faces: Int[Array, "F 3"]
    material: str = eqx.field(static=True)
    normals: Float[Array, "F 3 3"] | None = None  # the mesh's own unit normals, per face corner
    shading: str = eqx.field(static=True, default="smooth")
    uvs: Float[Array, "F 3 2"] | None = None  # texture coordinates per face corner
    edges: Int[Array, "F 3 2"] | None = None  # [face across, its vertex off the edge] per edge


Object = Sphere | Plane | Mesh


class Environment(eqx.Module):
    radiance: Float[Array, "3"]


def _mesh_field(scene, path: str) -> tuple[int, str] | None:
    """``(object index, "vertices" | "faces")`` where ``path`` is a mesh's vertices or faces
    (what its ``edges`` and the scene's BVH are derived from), else ``None``."""
    tokens = parse_path(path)
    if (len(tokens) == 3 and tokens[0] == "objects" and isinstance(tokens[1], int)
            and tokens[1] < len(scene.objects) and isinstance(scene.objects[tokens[1]], Mesh)
            and tokens[2] in ("vertices", "faces")):
        return tokens[1], tokens[2]
    return None


def mesh_edges(faces) -> Int[Array, "F 3 2"]:
    """``Mesh.edges`` of concrete ``faces`` (:func:`jaxgfx.geometry.mesh.face_adjacency`, in
    numpy: once per topology)."""
    import numpy as np

    from ..geometry.mesh import face_adjacency

    return jnp.asarray(np.stack(face_adjacency(np.asarray(faces)), -1))


class Scene(eqx.Module):
    """A whole scene. Build it with :func:`jaxgfx.load_scene`; change it with ``eqx.tree_at``
    or :meth:`with_value` (key paths such as ``"materials.ball.diffuse"``). ``accel`` and each
    mesh's ``edges`` are derived from the meshes at load: :meth:`with_value` renews them when it
    replaces a mesh's vertices or faces, ``eqx.tree_at`` does not (rebuild them with
    :func:`jaxgfx.accel.mesh_bvh` and :func:`jaxgfx.geometry.mesh.face_adjacency`, or set them
    to ``None``)."""

    render: RenderSettings
    camera: Camera
    lights: tuple
    materials: dict
    objects: tuple
    environment: Environment
    accel: object = None  # BVH over all mesh triangles (built at load; see jaxgfx.accel)
    source: str | None = eqx.field(static=True, default=None)

    @property
    def material_names(self) -> tuple[str, ...]:
        """Material names in table order (sorted, as in the materials dict's pytree order)."""
        return tuple(sorted(self.materials))

    def material_index(self, name: str) -> int:
        return self.material_names.index(name)

    @property
    def dtype(self):
        return self.camera.position.dtype

    def get(self, path: str):
        """The value at a key path such as ``"lights[0].position"``."""
        return get_path(self, path)

    def with_value(self, path: str, value) -> Scene:
        """A copy with the leaf at ``path`` replaced (material ``terms`` refreshed; a mesh's
        stored adjacency renewed with its faces, and the BVH with its vertices or faces: built
        again for concrete values, dropped under a trace, where the tracers then test every
        triangle rather than read a tree of the old ones)."""
        scene = set_path(self, path, value)
        mesh = _mesh_field(self, path)
        if mesh is None:
            return scene
        index, field = mesh
        traced = isinstance(value, jax.core.Tracer)
        if field == "faces":
            edges = None if traced else mesh_edges(value)
            scene = eqx.tree_at(lambda s: s.objects[index].edges, scene, edges, is_leaf=lambda x: x is None)
        if self.accel is not None:
            from ..accel import mesh_bvh

            bvh = None if traced else mesh_bvh([o for o in scene.objects if isinstance(o, Mesh)],
                                               dtype=scene.dtype)
            scene = eqx.tree_at(lambda s: s.accel, scene, bvh, is_leaf=lambda x: x is None)
        return scene

    def replace_render(self, **changes) -> Scene:
        """A copy with render settings changed, e.g. ``scene.replace_render(method="raster")``."""
        import dataclasses

        return eqx.tree_at(lambda s: s.render, self, dataclasses.replace(self.render, **changes))
